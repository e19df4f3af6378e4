/* ssr.cl: the screen-space reflection ray march, run on the SSR device.
 *
 * Three marches with one argument list (ssr_hiz adds its pyramid), two of them also over 8
 * pixels of a row a work-item for CPU devices, bit for bit the same results: ssr_linear8
 * (float8 lanes in the march loop) and ssr_hiz8 (8 rays stepped together, each on its own
 * pyramid level, two segments of 8 a work-item):
 *   ssr_linear  the paper's march: fixed steps of `step_length` metres in view space from the
 *               reconstructed position along R = reflect(V, N), at most
 *               min(ceil(max_distance / step_length), max_steps) steps, each sample projected
 *               with view_to_pixel and tested against the depth buffer;
 *   ssr_dda     McGuire & Mara (JCGT 2014, "Efficient GPU Screen-Space Ray Tracing"): the ray
 *               is clipped to the near and far planes (and to the frustum's reach), both ends
 *               projected, and the march steps `stride` pixels along the major screen axis
 *               with 1/w interpolated perspective-correctly (k and Q = p * k), at most
 *               max_steps steps; a step covers the ray from the previous sample to half a
 *               stride past the current one (MM's "pixels are voxels", widened back to the
 *               previous sample so that a ray slipping between the depth steps of a tilted
 *               surface is still caught when thickness is 0).
 * Both: hit when the ray's depth interval over the step overlaps the buffer's
 * [depth, depth + thickness] (thickness 0 still accepts a crossing), then `refine_steps` of
 * binary search between the last two samples; a surface at depth db is thickness +
 * thickness_depth * db thick; samples in the starting pixel are not tested, the origin is
 * pushed start_offset * depth along the normal, and a candidate on a surface less than
 * self_hit * db above the starting pixel's tangent plane is skipped, the march going on
 * (ssr_self_hit); the first sample lies (1 + jitter * noise) steps out, the noise
 * interleaved-gradient per pixel and seed (ssr_noise; dda: strides > 1 px only); a hit is
 * rejected when its pixel is background or has an invalid normal (6) or faces away from the
 * ray, dot(N_hit, R) > 0 (5); confidence = smoothstep edge fade on the hit position (edge_fade
 * of the screen) * smoothstep distance fade over the last distance_fade of max_distance.
 * Pixels that are background, rougher than roughness_cutoff, or whose normal faces away from
 * the viewer are skipped. Every loop is bounded by max_steps (<= 4096) or refine_steps (<= 16);
 * outputs are always finite.
 *
 * Reads (planar, from the pack pass): ssr_depth (float), ssr_normal (2 half, octahedral world
 *        normal), ssr_material (2 half: roughness, metalness), ssr_color (3 half), the camera.
 * Writes: ssr (4 half planes: reflected radiance rgb = lit colour at the hit pixel, confidence
 *        in [0, 1]; zero where no hit). With -DSSR_WRITE_DEBUG=1 also ssr_status (int: 0 skipped,
 *        1 hit, 2 left the screen or frustum, 3 exceeded max_distance, 4 step cap reached,
 *        5 rejected back-face, 6 rejected other), ssr_hit_px (2 float planes, continuous pixel
 *        coordinates of the hit, -1 when none) and ssr_steps (int, steps taken).
 * Re-shading (-DSSR_RESHADE=1, scenes with lights): ssr_color then holds the view-independent
 *        part of the lit colour (lighting.cl's diffuse), and a hit's colour is that plus the
 *        lights' specular reflection at the hit pixel seen along the reflected ray
 *        (specular_lights_v3 of shading.h, from the hit pixel's position, normal, roughness,
 *        Fresnel f0 (ssr_f0, 3 half planes) and, with -DSSR_LIGHT_MASK=1, its shadow mask
 *        light_mask), as the ray-traced reference shades its hit; without it a mirror shows the
 *        highlights the camera saw, which are not the ones the reflected ray sees. Built with
 *        -DN_LIGHTS and -DLIGHT_TABLE as lighting.cl; extra arguments after all others: lights,
 *        n_lights, ssr_f0, light_mask (a stand-in without SSR_LIGHT_MASK).
 * The numpy mirror of both marches is ssr_cl/ssr_reference.py: keep the two in step.
 */
#include "common.h"
#pragma OPENCL FP_CONTRACT OFF

#ifndef SSR_WRITE_DEBUG
#define SSR_WRITE_DEBUG 0
#endif
#ifndef SSR_RESHADE
#define SSR_RESHADE 0
#endif
#ifndef SSR_LIGHT_MASK
#define SSR_LIGHT_MASK 0
#endif
#if SSR_RESHADE
#include "shading.h"
#define SSR_RESHADE_ARGS                                                                      \
    , __global const float *lights, const int n_lights, __global const ushort *ssr_f0,        \
        __global const uint *light_mask
/* what ssr_hit_color takes on top: the view-space ray (origin, unit direction) and the
 * re-shading inputs */
#define SSR_RESHADE_PARAM                                                                     \
    , float3 o, float3 r, __global const float *lights, int n_lights, __global const ushort *f0s,      \
        __global const uint *masks, __global const ushort *nrm, __global const ushort *mat
#define SSR_RESHADE_ARG(o, r) , o, r, lights, n_lights, ssr_f0, light_mask, ssr_normal, ssr_material
#else
#define SSR_RESHADE_ARGS
#define SSR_RESHADE_PARAM
#define SSR_RESHADE_ARG(o, r)
#endif

#define SSR_SKIPPED 0
#define SSR_HIT 1
#define SSR_OFFSCREEN 2
#define SSR_MAX_DISTANCE 3
#define SSR_STEP_CAP 4
#define SSR_BACKFACE 5
#define SSR_REJECTED 6

#define SSR_MAX_STEPS 4096
#define SSR_MAX_REFINE 16
#define SSR_HALF_MAX 65504.0f

/* Everything is force-inlined: a call left in a loop or a lane loop stops vectorisation. */
#if defined(__clang__) || defined(__GNUC__)
#define SSR_INLINE inline __attribute__((always_inline))
#define SSR_GENERIC inline __attribute__((always_inline, overloadable))
#else
#define SSR_INLINE inline
#define SSR_GENERIC inline
#endif

/* The per-pixel jitter in [0, 1): interleaved-gradient noise (Jimenez 2014, "Next
 * generation post processing in Call of Duty: Advanced Warfare"), shifted by 5.588238 px a
 * seed (the frame index, modulo 64, as there). Neighbouring pixels get well-spread values, so
 * step aliasing averages out over a 3x3 neighbourhood instead of lining up into bands. Float
 * operations without contraction: mirrored exactly in numpy (float32). */
SSR_INLINE float ssr_noise(int x, int y, int seed) {
    float sh = 5.588238f * (float)(seed & 63);
    float a = 0.06711056f * ((float)x + sh) + 0.00583715f * ((float)y + sh);
    a = a - floor(a);
    float b = 52.9829189f * a;
    b = b - floor(b);
    return b < 1.0f ? b : 0.0f;
}

SSR_INLINE int ssr_on_screen(float2 px, int width, int height) {
    return px.x >= 0.0f && px.x < (float)width && px.y >= 0.0f && px.y < (float)height;
}

/* Projection constants: pixel x = qx / depth * SSR_SX + SSR_CX, y = SSR_CY - qy / depth *
 * SSR_SY (view_to_pixel of common.h with its three divisions folded into constants). Every
 * projection in this file uses them, evaluated by the same expressions, so that the march,
 * the refinement and the vector and scalar kernels agree bit for bit. */
#define SSR_SX(cam) (0.5f * (cam)->width / ((cam)->tan_half_fov_y * (cam)->aspect))
#define SSR_CX(cam) (0.5f * (cam)->width)
#define SSR_SY(cam) (0.5f * (cam)->height / (cam)->tan_half_fov_y)
#define SSR_CY(cam) (0.5f * (cam)->height)

SSR_INLINE float2 ssr_project(__constant const Camera *cam, float3 q) {
    float inv = 1.0f / -q.z;
    float px = q.x * inv * SSR_SX(cam) + SSR_CX(cam);
    float py = SSR_CY(cam) - q.y * inv * SSR_SY(cam);
    return (float2)(px, py);
}

/* ---- one text for float and float8 ---------------------------------------------------------
 * The per-pixel setup is written once (a macro stamped out for float / int / uint and for
 * float8 / int8 / uint8, overloaded), so that ssr_linear8 and ssr_linear compute the same
 * values with the same operations. Plain arithmetic and bit operations only: PoCL 3.0 from
 * PyPI calls builtins (rsqrt, fabs, fmax, select, vload_half...) out of line, which costs
 * more than the setup itself. Masks are comparison results (1 / 0 for scalars, -1 / 0 for
 * vectors), combined with & | and tested with ?:, which work for both. */
#define SSR_DEFINE_GENERIC(F, I, U, AS_F, AS_I, AS_U)                                          \
    /* 1/sqrt(x), finite x > 0: bit-level estimate and two Newton steps (rel. error < 5e-6) */ \
    SSR_GENERIC F ssr_rsqrt(F x) {                                                             \
        F y = AS_F(0x5f375a86 - (AS_I(x) >> 1));                                               \
        F hx = 0.5f * x;                                                                       \
        y = y * (1.5f - hx * y * y);                                                           \
        y = y * (1.5f - hx * y * y);                                                           \
        return y;                                                                              \
    }                                                                                          \
    SSR_GENERIC F ssr_abs(F x) { return AS_F(AS_U(x) & 0x7fffffffu); }                         \
    SSR_GENERIC F ssr_smoothstep01(F v) {                                                      \
        v = v > 0.0f ? (v < 1.0f ? v : 1.0f) : 0.0f; /* NaN -> 0 */                            \
        return v * v * (3.0f - 2.0f * v);                                                      \
    }                                                                                          \
    /* min / max as selects (fmin / fmax are calls on PyPI's PoCL); NaN in b gives b */         \
    SSR_GENERIC F ssr_min(F a, F b) { return a < b ? a : b; }                                  \
    SSR_GENERIC F ssr_max(F a, F b) { return a > b ? a : b; }                                  \
    /* a half (its bits, in the low 16 bits) to float, exactly: normals, subnormals, Inf, NaN */ \
    SSR_GENERIC F ssr_half_to_float(U h) {                                                     \
        U em = h & 0x7fffu;                                                                    \
        U o = (em << 13) + (U)((127 - 15) << 23);                                              \
        U e = em & 0x7c00u;                                                                    \
        o = e == 0x7c00u ? o + (U)((128 - 16) << 23) : o;                                      \
        F sub = AS_F(o + (U)(1 << 23)) - AS_F((U)(113 << 23)); /* 2^-14 * m / 1024 */          \
        F f = e == 0u ? sub : AS_F(o);                                                         \
        return AS_F(AS_U(f) | ((h & 0x8000u) << 16));                                          \
    }                                                                                          \
    /* The start of the march at pixel centres (pxc, pyc) of depth d: a mask (true where the   \
     * pixel marches: geometry, roughness <= cut-off, a valid octahedral code, the normal       \
     * facing the viewer), the view-space origin o (pushed start_offset * d along the normal),  \
     * the unit reflected direction r, the unit view-space normal n and n . p of the surface    \
     * point p (its tangent plane, for the self-hit test); o = r = (0, 0, -1) where the mask is \
     * false. */                                                                               \
    SSR_GENERIC I ssr_setup_lanes(__constant const Camera *cam, F pxc, float pyc, F d,         \
                                  F rough, F ex, F ey, float roughness_cutoff,                 \
                                  float start_offset, F *ox, F *oy, F *oz, F *rx, F *ry,       \
                                  F *rz, F *nx_, F *ny_, F *nz_, F *np_) {                     \
        F ax = ssr_abs(ex), ay = ssr_abs(ey);                                                  \
        I ok = (d > 0.0f) & (d < INFINITY) & (rough <= roughness_cutoff) & (ax <= 1.0f) &      \
               (ay <= 1.0f);                                                                   \
        /* oct_decode (common.h) */                                                            \
        F nz = 1.0f - ax - ay;                                                                 \
        F ft = nz < 0.0f ? -nz : 0.0f;                                                         \
        F nx = ex >= 0.0f ? ex - ft : ex + ft;                                                 \
        F ny = ey >= 0.0f ? ey - ft : ey + ft;                                                 \
        F il = ssr_rsqrt(nx * nx + ny * ny + nz * nz); /* >= 1/3 for a valid code */           \
        nx *= il;                                                                              \
        ny *= il;                                                                              \
        nz *= il;                                                                              \
        __constant const float *m = cam->world_to_view;                                        \
        F vnx = m[0] * nx + m[1] * ny + m[2] * nz;                                             \
        F vny = m[4] * nx + m[5] * ny + m[6] * nz;                                             \
        F vnz = m[8] * nx + m[9] * ny + m[10] * nz;                                            \
        /* pixel_view_dir (z = -1) and its unit vector v; p = dir * d */                       \
        const float ta = cam->tan_half_fov_y * cam->aspect, tt = cam->tan_half_fov_y;          \
        F dx = (pxc * (2.0f / cam->width) - 1.0f) * ta;                                        \
        float dy = (1.0f - pyc * (2.0f / cam->height)) * tt;                                   \
        F iv = ssr_rsqrt(dx * dx + (dy * dy + 1.0f));                                          \
        F vx = dx * iv, vy = dy * iv, vz = -iv;                                                \
        F ndv = vnx * vx + vny * vy + vnz * vz;                                                \
        ok &= ndv < 0.0f;                                                                      \
        F rrx = vx - 2.0f * ndv * vnx, rry = vy - 2.0f * ndv * vny, rrz = vz - 2.0f * ndv * vnz; \
        F ir = ssr_rsqrt(rrx * rrx + rry * rry + rrz * rrz);                                   \
        *rx = ok ? rrx * ir : 0.0f;                                                            \
        *ry = ok ? rry * ir : 0.0f;                                                            \
        *rz = ok ? rrz * ir : -1.0f;                                                           \
        F off = start_offset * d;                                                              \
        *ox = ok ? dx * d + vnx * off : 0.0f;                                                  \
        *oy = ok ? dy * d + vny * off : 0.0f;                                                  \
        *oz = ok ? vnz * off - d : -1.0f;                                                      \
        *nx_ = ok ? vnx : 0.0f;                                                                \
        *ny_ = ok ? vny : 0.0f;                                                                \
        *nz_ = ok ? vnz : 1.0f;                                                                \
        *np_ = ok ? (vnx * dx + vny * dy) * d - vnz * d : 0.0f;                                \
        return ok;                                                                             \
    }

SSR_DEFINE_GENERIC(float, int, uint, as_float, as_int, as_uint)
SSR_DEFINE_GENERIC(float8, int8, uint8, as_float8, as_int8, as_uint8)

/* float in [0, 65504] (no NaN) to half bits, round to nearest even (vstore_half_rte), in
 * integer arithmetic (F. Giesen's float_to_half_fast3_rtne). */
SSR_INLINE ushort ssr_float_to_half(float v) {
    uint f = as_uint(v);
    if (f < (113u << 23)) /* below 2^-14: a subnormal half or zero, rounded by the FPU */
        return (ushort)(as_uint(v + as_float(126u << 23)) - (126u << 23));
    f += ((uint)(15 - 127) << 23) + 0xfffu + ((f >> 13) & 1u);
    return (ushort)(f >> 13);
}

/* ssr_half_safe on half bits: Inf -> +-65504, NaN -> 0, else unchanged. */
SSR_INLINE ushort ssr_half_bits_safe(ushort h) {
    return (h & 0x7c00u) != 0x7c00u ? h : (h & 0x3ffu) ? (ushort)0 : (ushort)((h & 0x8000u) | 0x7bffu);
}

/* Per-pixel start of the scalar kernels: 0 when the pixel is skipped, else 1 with the
 * view-space origin and the unit reflected direction (ssr_setup_lanes). */
SSR_INLINE int ssr_setup(__constant const Camera *cam, int x, int y, int i, int npix,
                         __global const float *depth, __global const ushort *nrm,
                         __global const ushort *mat, float roughness_cutoff, float start_offset,
                         float3 *o, float3 *r, float4 *plane) {
    float ox, oy, oz, rx, ry, rz, nx, ny, nz, np;
    int ok = ssr_setup_lanes(cam, (float)x + 0.5f, (float)y + 0.5f, depth[i],
                             ssr_half_to_float((uint)mat[i]), ssr_half_to_float((uint)nrm[i]),
                             ssr_half_to_float((uint)nrm[npix + i]), roughness_cutoff,
                             start_offset, &ox, &oy, &oz, &rx, &ry, &rz, &nx, &ny, &nz, &np);
    *o = (float3)(ox, oy, oz);
    *r = (float3)(rx, ry, rz);
    *plane = (float4)(nx, ny, nz, np);
    return ok;
}

/* Float32 rounding of the height above a tangent plane, relative to depth: a surface within
 * it of the plane is on the plane (with self_hit 0, rounding alone would decide). */
#define SSR_PLANE_EPS 1e-5f

/* Self-hit test: 1 when the surface seen at pixel (ix, iy), depth db, lies less than
 * (self_hit + SSR_PLANE_EPS) * db above the tangent plane (n, n . p) of the march's own pixel, or below it. A
 * ray that leaves a plane can never hit that plane, and the neighbours of a convex surface lie
 * below its tangent plane; measured as a height, not as a depth gap, the test is the same at
 * every angle: a fixed depth gap (or a fixed 5 mm offset) is crossed by the depth buffer's
 * pixel staircase when the surface is seen at a grazing angle, which gave streaks there. */
SSR_INLINE int ssr_self_hit(__constant const Camera *cam, float4 plane, int ix, int iy, float db,
                            float self_hit) {
    const float ta = cam->tan_half_fov_y * cam->aspect, tt = cam->tan_half_fov_y;
    float dx = (((float)ix + 0.5f) * (2.0f / cam->width) - 1.0f) * ta;
    float dy = (1.0f - ((float)iy + 0.5f) * (2.0f / cam->height)) * tt;
    float h = (plane.x * dx + plane.y * dy) * db - plane.z * db - plane.w;
    return !(h > (self_hit + SSR_PLANE_EPS) * db);
}

/* The verdict on a candidate hit and its confidence, written once for a lane and for 8 (as
 * SSR_DEFINE_GENERIC; ssr_hiz8 finishes its hits in lanes).
 * ssr_accept_lanes: from the buffer's depth dh and octahedral normal (ex, ey) at the hit pixel
 * and the ray's direction r: background or no valid normal -> rejected, a back face (the
 * hit's normal along r; it is not normalised, only the sign of dot(N_hit, R) is used) ->
 * backface, else a hit.
 * ssr_confidence_lanes: the fade towards the screen edges (over edge_fade of the width or
 * height) times the fade over the last distance_fade of max_distance, in [0, 1] (NaN -> 0). */
#define SSR_DEFINE_VERDICT(F, I)                                                               \
    SSR_GENERIC I ssr_accept_lanes(__constant const Camera *cam, F dh, F ex, F ey, F rx, F ry,  \
                                   F rz) {                                                     \
        F ax = ssr_abs(ex), ay = ssr_abs(ey);                                                  \
        I ok = (dh > 0.0f) & (dh < INFINITY) & (ax <= 1.0f) & (ay <= 1.0f);                    \
        F nz = 1.0f - ax - ay;                                                                 \
        F ft = nz < 0.0f ? -nz : 0.0f;                                                         \
        F nx = ex >= 0.0f ? ex - ft : ex + ft;                                                 \
        F ny = ey >= 0.0f ? ey - ft : ey + ft;                                                 \
        __constant const float *m = cam->world_to_view;                                        \
        F vnx = m[0] * nx + m[1] * ny + m[2] * nz;                                             \
        F vny = m[4] * nx + m[5] * ny + m[6] * nz;                                             \
        F vnz = m[8] * nx + m[9] * ny + m[10] * nz;                                            \
        I back = vnx * rx + vny * ry + vnz * rz > 0.0f;                                        \
        return ok ? (back ? (I)(SSR_BACKFACE) : (I)(SSR_HIT)) : (I)(SSR_REJECTED);             \
    }                                                                                          \
    SSR_GENERIC F ssr_confidence_lanes(F hx, F hy, int width, int height, F t,                 \
                                       float max_distance, float edge_fade,                    \
                                       float distance_fade) {                                  \
        F edge = 1.0f;                                                                         \
        if (edge_fade > 0.0f) {                                                                \
            F u = hx / (float)width, v = hy / (float)height;                                   \
            F mu = u < 1.0f - u ? u : 1.0f - u, mv = v < 1.0f - v ? v : 1.0f - v;              \
            edge = ssr_smoothstep01((mu < mv ? mu : mv) / edge_fade);                          \
        }                                                                                      \
        F dist;                                                                                \
        F rel = 1.0f - t / max_distance; /* max_distance may be +inf: rel = 1 */               \
        if (distance_fade > 0.0f) dist = ssr_smoothstep01(rel / distance_fade);                \
        else dist = rel >= 0.0f ? (F)(1.0f) : (F)(0.0f);                                       \
        F c = edge * dist;                                                                     \
        return c >= 0.0f ? (c < 1.0f ? c : 1.0f) : 0.0f; /* NaN -> 0 */                        \
    }

SSR_DEFINE_VERDICT(float, int)
SSR_DEFINE_VERDICT(float8, int8)

/* The verdict on a candidate hit at continuous pixel hp (on screen), for the scalar kernels. */
SSR_INLINE int ssr_accept(__constant const Camera *cam, int width, int npix, float2 hp,
                          __global const float *depth, __global const ushort *nrm, float3 r) {
    int j = (int)hp.y * width + (int)hp.x;
    return ssr_accept_lanes(cam, depth[j], ssr_half_to_float((uint)nrm[j]),
                            ssr_half_to_float((uint)nrm[npix + j]), r.x, r.y, r.z);
}

SSR_INLINE float ssr_confidence(float2 hp, int width, int height, float t, float max_distance,
                                float edge_fade, float distance_fade) {
    return ssr_confidence_lanes(hp.x, hp.y, width, height, t, max_distance, edge_fade, distance_fade);
}

/* 1 when the point at view-space q (in the frustum) lies behind the buffer at its pixel,
 * 0 in front, in the starting pixel (x0, y0), which is never tested, or on the march's own
 * surface (ssr_self_hit), -1 off screen. */
SSR_INLINE int ssr_behind(__constant const Camera *cam, int width, int height,
                          __global const float *depth, float3 q, int x0, int y0, float4 plane,
                          float self_hit) {
    float2 px = ssr_project(cam, q);
    if (!ssr_on_screen(px, width, height)) return -1;
    int ix = (int)px.x, iy = (int)px.y;
    if (ix == x0 && iy == y0) return 0;
    float db = depth[iy * width + ix];
    return -q.z >= db && !ssr_self_hit(cam, plane, ix, iy, db, self_hit) ? 1 : 0;
}

/* Sample s >= 1 of the linear march: t = min((s + jit) * step_length, max_distance), the
 * expression of the float8 loop. */
SSR_INLINE float ssr_linear_t(int s, float jit, float step_length, float max_distance) {
    float t = ((float)s + jit) * step_length;
    return t < max_distance ? t : max_distance;
}

/* Linear march, after a hit between t_prev and *t_hit: binary refinement when the two samples
 * straddle the buffer, then the verdict. Updates *hp and *t_hit; returns the status. */
SSR_INLINE int ssr_linear_finish(__constant const Camera *cam, int width, int height, int npix,
                                 int x, int y, float3 o, float3 r, float4 plane, float self_hit,
                                 float t_prev, float *t_hit, float2 *hp, int refine_steps,
                                 __global const float *depth, __global const ushort *nrm) {
    float lo = t_prev, hi = *t_hit;
    int s_hi = ssr_behind(cam, width, height, depth, o + r * hi, x, y, plane, self_hit);
    int s_lo = ssr_behind(cam, width, height, depth, o + r * lo, x, y, plane, self_hit);
    if (s_lo >= 0 && s_hi >= 0 && s_lo != s_hi) {
        int nref = refine_steps < SSR_MAX_REFINE ? refine_steps : SSR_MAX_REFINE;
        for (int k = 0; k < nref; ++k) {
            float mid = 0.5f * (lo + hi);
            if (ssr_behind(cam, width, height, depth, o + r * mid, x, y, plane, self_hit) == s_hi)
                hi = mid;
            else lo = mid;
        }
        float2 rp = ssr_project(cam, o + r * hi);
        if (ssr_on_screen(rp, width, height) && ((int)rp.x != x || (int)rp.y != y)) {
            *hp = rp;
            *t_hit = hi;
        }
    }
    return ssr_accept(cam, width, npix, *hp, depth, nrm, r);
}

#define SSR_KERNEL_ARGS                                                                       \
    __constant const Camera *cam, const int width, const int height,                          \
        const float step_length, const float max_distance, const int max_steps,               \
        const float thickness, const float roughness_cutoff, const float edge_fade,           \
        const float distance_fade, const float stride, const float jitter,                    \
        const int refine_steps, const float start_offset, const float self_hit,               \
        const float thickness_depth, const int seed, const int n_segments,                    \
        __global const float *ssr_depth, __global const ushort *ssr_normal,                   \
        __global const ushort *ssr_material, __global const ushort *ssr_color,                \
        __global const int *ssr_segments, __global ushort *ssr SSR_DEBUG_ARGS SSR_CONE_ARGS

/* Which pixels a work-item marches. Without -DSSR_COMPACT=1: the 2D grid over the image
 * (pixel x, y; ssr_linear8: 8 pixels from x = 8 * id0). With it: a 1D grid over the
 * n_segments reflective 8-pixel row segments that compact.cl listed in ssr_segments (8
 * work-items a segment for the one-pixel kernels, one for ssr_linear8); the pixels of other
 * segments are never visited, and the host has zero-filled their outputs. A listed index
 * outside the image (a broken list) is no segment: nothing is marched or written for it. */
#ifndef SSR_COMPACT
#define SSR_COMPACT 0
#endif
#if SSR_COMPACT
#define SSR_SEGMENT_ORIGIN(item, x0, y)                                                      \
    if ((item) >= n_segments) return;                                                        \
    const int seg_ = ssr_segments[item], spr_ = (width + 7) / 8;                             \
    if (seg_ < 0 || seg_ >= spr_ * height) return; /* no segment of this image */            \
    const int y = seg_ / spr_, x0 = (seg_ - y * spr_) * 8
#define SSR_PIXEL_OF_ITEM(x, y)                                                              \
    const int item_ = get_global_id(0);                                                      \
    SSR_SEGMENT_ORIGIN(item_ / 8, sx_, y);                                                   \
    const int x = sx_ + item_ % 8
#define SSR_SEGMENT_OF_ITEM(x0, y) SSR_SEGMENT_ORIGIN((int)get_global_id(0), x0, y)
#else
#define SSR_PIXEL_OF_ITEM(x, y) const int x = get_global_id(0), y = get_global_id(1)
#define SSR_SEGMENT_OF_ITEM(x0, y) const int x0 = 8 * (int)get_global_id(0), y = get_global_id(1)
#endif

#if SSR_WRITE_DEBUG
#define SSR_DEBUG_ARGS , __global int *ssr_status, __global float *ssr_hit_px, __global int *ssr_steps
#else
#define SSR_DEBUG_ARGS
#endif

/* The pyramids of hiz.cl: levels and cells (ssr_cl.graph.images.hiz_levels). */
#define HIZ_MAX_LEVELS 14 /* ssr_cl.graph.images.HIZ_MAX_LEVELS */

/* Cells across at a level: ceil(width / 2^level) (ceil of ceil of halves). */
SSR_INLINE int hiz_cells(int n, int level) { return (n + (1 << level) - 1) >> level; }

/* Levels of the pyramids: up to the first of 1 x 1 cells, at most HIZ_MAX_LEVELS. */
SSR_INLINE int hiz_level_count(int width, int height) {
    int n = 1;
    while (n < HIZ_MAX_LEVELS && (hiz_cells(width, n - 1) > 1 || hiz_cells(height, n - 1) > 1)) ++n;
    return n;
}

#ifndef SSR_CONE
#define SSR_CONE 0
#endif
#if SSR_CONE
#define SSR_CONE_ARGS , __global const float *ssr_color_mips
#define SSR_MIPS_ARG , ssr_color_mips
#define SSR_MIPS_PARAM , __global const float *mips
#define SSR_MIPS_FWD , mips /* a function with SSR_MIPS_PARAM passing it on */
#else
#define SSR_MIPS_FWD
#define SSR_CONE_ARGS
#define SSR_MIPS_ARG
#define SSR_MIPS_PARAM
#endif
/* tan of the glossy cone's half angle per unit of GGX alpha (= roughness^2). GGX falls to half
 * its peak at tan(theta_h) = 0.64 alpha (the reflected lobe is about twice that wide), but the
 * pyramid's trilinear lookup already spreads over about two cells of the level it picks, so
 * the level is chosen at the half-vector width. Measured against a GGX reference on
 * glossy_corridor's pixels of roughness 0.2-0.6 (tone-mapped RMSE): 320x180, 64 rays: tan
 * 0.35 -> 0.130, 0.65 -> 0.133 (mean colour 0.184 against the reference's 0.185), mirror-ray
 * colour 0.144; 160x90, 128 rays: 0.5 -> 0.131, 1.3 -> 0.164, 2.5 -> 0.203, mirror 0.141. */
#define SSR_CONE_TAN 0.65f

#if SSR_CONE
/* Texel j of level 0 of the colour pyramid: the pixel's lit colour (colour_half_range, as
 * hiz.cl's mips_texel: the pyramid does not store level 0). */
SSR_INLINE float3 ssr_color_texel(__global const ushort *col, int npix, int j) {
    return colour_half_range((float3)(ssr_half_to_float((uint)col[j]), ssr_half_to_float((uint)col[npix + j]),
                                      ssr_half_to_float((uint)col[2 * npix + j])));
}

/* Bilinear lookup of level l of the colour pyramid at continuous pixel hp: level 0 from the
 * colour itself (col), the others from mips, which starts at level 1 (pyramid_levels(W, H, 1)). */
SSR_INLINE float3 ssr_mips_bilinear(__global const float *mips, __global const ushort *col, int width,
                                    int height, int l, float2 hp) {
    int off = 0;
    for (int k = 1; k < l; ++k) off += hiz_cells(width, k) * hiz_cells(height, k);
    const int lw = hiz_cells(width, l), lh = hiz_cells(height, l);
    const float sc = 1.0f / (float)(1 << l);
    float u = hp.x * sc - 0.5f, v = hp.y * sc - 0.5f;
    u = fmin(fmax(u, 0.0f), (float)(lw - 1));
    v = fmin(fmax(v, 0.0f), (float)(lh - 1));
    int x0 = (int)u, y0 = (int)v;
    int x1 = min(x0 + 1, lw - 1), y1 = min(y0 + 1, lh - 1);
    float fx = u - (float)x0, fy = v - (float)y0;
    float3 a, b, c, d;
    if (l == 0) {
        const int npix = width * height;
        a = ssr_color_texel(col, npix, y0 * lw + x0);
        b = ssr_color_texel(col, npix, y0 * lw + x1);
        c = ssr_color_texel(col, npix, y1 * lw + x0);
        d = ssr_color_texel(col, npix, y1 * lw + x1);
    } else {
        __global const float *m = mips + 3 * off;
        a = vload3(y0 * lw + x0, m);
        b = vload3(y0 * lw + x1, m);
        c = vload3(y1 * lw + x0, m);
        d = vload3(y1 * lw + x1, m);
    }
    return mix(mix(a, b, fx), mix(c, d, fx), fy);
}
#endif

/* The colour a hit at hp shows, as half bits: the lit colour of the hit pixel (Inf clamped to
 * +-65504, NaN to 0, as ssr_half_safe would). With SSR_CONE, a glossy pixel (roughness rough)
 * whose reflection cone is wider than a pixel where it meets the hit (t_hit metres away) gets
 * the mean colour over the cone's footprint instead: the colour pyramid read trilinearly at
 * the level of the footprint's diameter (Uludag's cone tracing, without its occlusion steps). */
#if SSR_RESHADE
/* The lights' specular reflection at the ray's hit point o + t r (view space) seen along -r,
 * with the hit pixel's octahedral normal (ex, ey), f0, roughness and shadow mask: one text for
 * a lane and for the 8 lanes of a vector kernel (sfloat of shading.h, -DSHADE_LANES). The
 * point is the ray's, not the pixel centre's: a sharp highlight on a surface seen at a grazing
 * angle changes within a pixel, and the pixel centre would draw it as steps. The normal is
 * decoded without normalising it: specular_lights_v3 normalises. */
SSR_INLINE Vec3 ssr_reshade_lanes(__constant const Camera *cam, sfloat ox, sfloat oy, sfloat oz,
                                  sfloat rx, sfloat ry, sfloat rz, sfloat t, sfloat ex, sfloat ey,
                                  Vec3 f0, sfloat rough, sint mask, __global const float *lights,
                                  int n_lights) {
    __constant const float *m = cam->view_to_world;
    const sfloat px = ox + rx * t, py = oy + ry * t, pz = oz + rz * t;
    const Vec3 pw = v3(m[0] * px + m[1] * py + m[2] * pz + m[3], m[4] * px + m[5] * py + m[6] * pz + m[7],
                       m[8] * px + m[9] * py + m[10] * pz + m[11]);
    const Vec3 vw = v3(-(m[0] * rx + m[1] * ry + m[2] * rz), -(m[4] * rx + m[5] * ry + m[6] * rz),
                       -(m[8] * rx + m[9] * ry + m[10] * rz));
    const sfloat nz = 1.0f - sh_abs(ex) - sh_abs(ey);
    const sfloat ft = sh_max(-nz, (sfloat)(0.0f));
    const Vec3 n = v3(ex + sh_sel(ex >= 0.0f, -ft, ft), ey + sh_sel(ey >= 0.0f, -ft, ft), nz);
    return specular_lights_v3(pw, n, vw, f0, rough, mask, lights, n_lights);
}

/* ssr_reshade_lanes for one hit, of hit pixel j (in a -DSHADE_LANES=8 build, the build of the
 * vector kernels, the scalar kernels' hits go through lane 0 of it). */
SSR_INLINE float3 ssr_reshade(__constant const Camera *cam, int npix, int j, float t
                              SSR_RESHADE_PARAM) {
#if SSR_LIGHT_MASK
    const int mask = (int)masks[j];
#else
    const int mask = -1;
#endif
    const Vec3 s = ssr_reshade_lanes(cam, (sfloat)(o.x), (sfloat)(o.y), (sfloat)(o.z), (sfloat)(r.x),
                                     (sfloat)(r.y), (sfloat)(r.z), (sfloat)(t),
                                     (sfloat)(ssr_half_to_float((uint)nrm[j])),
                                     (sfloat)(ssr_half_to_float((uint)nrm[npix + j])),
                                     v3((sfloat)(ssr_half_to_float((uint)f0s[j])),
                                        (sfloat)(ssr_half_to_float((uint)f0s[npix + j])),
                                        (sfloat)(ssr_half_to_float((uint)f0s[2 * npix + j]))),
                                     (sfloat)(ssr_half_to_float((uint)mat[j])), (sint)(mask), lights,
                                     n_lights);
#if SHADE_LANES == 1
    return (float3)(s.x, s.y, s.z);
#else
    return (float3)(s.x.s0, s.y.s0, s.z.s0);
#endif
}

#endif

#if SSR_CONE
/* The cone's colour of a glossy hit (roughness rough, t_hit metres away) at hp: the colour
 * pyramid read trilinearly at the level of the footprint's diameter, when it is wider than a
 * pixel (returns 1, *c set); else 0 (a NaN diameter too): the mirror lookup. */
SSR_INLINE int ssr_hit_cone(__constant const Camera *cam, int width, int height, float2 hp, float rough,
                            float t_hit, float depth_hit, __global const float *mips,
                            __global const ushort *col, float3 *c) {
    const float a = rough * rough;
    const float diam = 2.0f * SSR_CONE_TAN * a * t_hit * SSR_SY(cam) / depth_hit; /* pixels */
    if (!(diam > 1.0f)) return 0;
    const int top = hiz_level_count(width, height) - 1;
    float lev = fmin(log2(diam), (float)top);
    int l0 = (int)lev;
    int l1 = min(l0 + 1, top);
    *c = mix(ssr_mips_bilinear(mips, col, width, height, l0, hp),
             ssr_mips_bilinear(mips, col, width, height, l1, hp), lev - (float)l0);
    return 1;
}
#endif

/* The colour of a hit at hp before the lights' highlights: the cone's mean (SSR_CONE) or the
 * hit pixel's colour (ssr_color: with re-shading its view-independent part). */
SSR_INLINE float3 ssr_hit_base(__constant const Camera *cam, int width, int height, int npix, float2 hp,
                               float rough, float t_hit, __global const float *depth,
                               __global const ushort *col SSR_MIPS_PARAM) {
    const int j = (int)hp.y * width + (int)hp.x;
#if SSR_CONE
    float3 c;
    if (ssr_hit_cone(cam, width, height, hp, rough, t_hit, depth[j], mips, col, &c)) return c;
#endif
    return (float3)(ssr_half_to_float((uint)col[j]), ssr_half_to_float((uint)col[npix + j]),
                    ssr_half_to_float((uint)col[2 * npix + j]));
}

SSR_INLINE ushort3 ssr_hit_color(__constant const Camera *cam, int width, int height, int npix,
                                 float2 hp, float rough, float t_hit, __global const float *depth,
                                 __global const ushort *col SSR_MIPS_PARAM SSR_RESHADE_PARAM) {
    const int j = (int)hp.y * width + (int)hp.x;
#if SSR_RESHADE
    /* ssr_color holds the view-independent part; the lights' highlights are shaded here */
    float3 c = ssr_hit_base(cam, width, height, npix, hp, rough, t_hit, depth, col SSR_MIPS_FWD) +
               ssr_reshade(cam, npix, j, t_hit, o, r, lights, n_lights, f0s, masks, nrm, mat);
    c = fmin(fmax(c, 0.0f), 65504.0f); /* NaN -> 0; a negative colour is not light */
    return (ushort3)(ssr_float_to_half(c.x), ssr_float_to_half(c.y), ssr_float_to_half(c.z));
#else
#if SSR_CONE
    float3 c;
    if (ssr_hit_cone(cam, width, height, hp, rough, t_hit, depth[j], mips, col, &c)) {
        c = fmin(fmax(c + (float3)(0.0f), 0.0f), 65504.0f); /* -0 -> +0, NaN -> 0 */
        return (ushort3)(ssr_float_to_half(c.x), ssr_float_to_half(c.y), ssr_float_to_half(c.z));
    }
#endif
    /* the pixel's lit colour as it is (Inf clamped to +-65504, NaN to 0) */
    return (ushort3)(ssr_half_bits_safe(col[j]), ssr_half_bits_safe(col[npix + j]),
                     ssr_half_bits_safe(col[2 * npix + j]));
#endif
}

/* Writes the outputs of pixel i: colour c (half bits) and confidence when status is a hit. */
SSR_INLINE void ssr_write(int i, int npix, int status, float2 hp, float conf, int steps, ushort3 c,
                          __global ushort *ssr
#if SSR_WRITE_DEBUG
                          , __global int *ssr_status, __global float *ssr_hit_px, __global int *ssr_steps
#endif
) {
    const int hit = status == SSR_HIT;
    ssr[i] = hit ? c.x : (ushort)0;
    ssr[npix + i] = hit ? c.y : (ushort)0;
    ssr[2 * npix + i] = hit ? c.z : (ushort)0;
    ssr[3 * npix + i] = hit ? ssr_float_to_half(conf) : (ushort)0;
#if SSR_WRITE_DEBUG
    ssr_status[i] = status;
    ssr_hit_px[i] = hit ? hp.x : -1.0f;
    ssr_hit_px[npix + i] = hit ? hp.y : -1.0f;
    ssr_steps[i] = steps;
#endif
}

#if SSR_WRITE_DEBUG
#define SSR_DEBUG_OUT , ssr_status, ssr_hit_px, ssr_steps
#else
#define SSR_DEBUG_OUT
#endif
/* The outputs of pixel i with no hit (status skipped or a miss). */
#define SSR_WRITE_NONE(status) ssr_write(i, npix, status, (float2)(-1.0f), 0.0f, 0, (ushort3)(0), ssr SSR_DEBUG_OUT)
/* The outputs of pixel i after its march: the hit's colour when it is one (t: its distance). */
#define SSR_WRITE(status, hp, conf, steps, t)                                                   \
    ssr_write(i, npix, status, hp, conf, steps,                                                 \
              (status) == SSR_HIT ? ssr_hit_color(cam, width, height, npix, hp,                 \
                                                  ssr_half_to_float((uint)ssr_material[i]), t,  \
                                                  ssr_depth, ssr_color SSR_MIPS_ARG             \
                                                  SSR_RESHADE_ARG(o, r))                           \
                                  : (ushort3)(0),                                               \
              ssr SSR_DEBUG_OUT)

/* Steps of the linear march, n = min(ceil(max_distance / step_length), max_steps), in float
 * (the ratio may be huge); *capped when max_steps (not max_distance) ends it. */
SSR_INLINE int ssr_linear_count(float max_distance, float step_length, int max_steps, int *capped) {
    const int cap = max_steps < SSR_MAX_STEPS ? max_steps : SSR_MAX_STEPS;
    const float n_dist = ceil(max_distance / step_length);
    *capped = !(n_dist <= (float)cap);
    return *capped ? cap : (int)n_dist;
}

__kernel void ssr_linear(SSR_KERNEL_ARGS SSR_RESHADE_ARGS) {
    SSR_PIXEL_OF_ITEM(x, y);
    if (x >= width || y >= height) return;
    const int npix = width * height;
    const int i = y * width + x;
    const float near = cam->near_plane, far = cam->far_plane;

    float3 o, r;
    float4 plane;
    if (!ssr_setup(cam, x, y, i, npix, ssr_depth, ssr_normal, ssr_material, roughness_cutoff,
                   start_offset, &o, &r, &plane)) {
        SSR_WRITE_NONE(SSR_SKIPPED);
        return;
    }

    int capped;
    const int n = ssr_linear_count(max_distance, step_length, max_steps, &capped);
    const float jit = jitter * ssr_noise(x, y, seed);
    const float sx = SSR_SX(cam), cx = SSR_CX(cam), sy = SSR_SY(cam), cy = SSR_CY(cam);

    int status = capped ? SSR_STEP_CAP : SSR_MAX_DISTANCE;
    int steps = n;
    float t_prev = 0.0f, d_prev = -o.z, t_hit = 0.0f;
    float2 hp = (float2)(-1.0f);
    for (int s = 1; s <= n; ++s) {
        float t = ssr_linear_t(s, jit, step_length, max_distance);
        float qx = o.x + r.x * t, qy = o.y + r.y * t, dq = -(o.z + r.z * t);
        if (!(dq >= near && dq <= far)) { status = SSR_OFFSCREEN; steps = s; break; }
        float inv = 1.0f / dq;
        float2 px = (float2)(qx * inv * sx + cx, cy - qy * inv * sy); /* ssr_project */
        if (!ssr_on_screen(px, width, height)) { status = SSR_OFFSCREEN; steps = s; break; }
        int ix = (int)px.x, iy = (int)px.y;
        if (ix != x || iy != y) {
            float db = ssr_depth[iy * width + ix];
            float zmax = d_prev > dq ? d_prev : dq, zmin = d_prev > dq ? dq : d_prev;
            if (zmax >= db && zmin <= db + (thickness + thickness_depth * db) &&
                !ssr_self_hit(cam, plane, ix, iy, db, self_hit)) {
                status = SSR_HIT; steps = s; t_hit = t; hp = px;
                break;
            }
        }
        t_prev = t;
        d_prev = dq;
    }

    if (status == SSR_HIT)
        status = ssr_linear_finish(cam, width, height, npix, x, y, o, r, plane, self_hit, t_prev,
                                   &t_hit, &hp, refine_steps, ssr_depth, ssr_normal);
    float conf = status == SSR_HIT
                     ? ssr_confidence(hp, width, height, t_hit, max_distance, edge_fade, distance_fade)
                     : 0.0f;
    SSR_WRITE(status, hp, conf, steps, t_hit);
}

/* ssr_dda is a scalar loop that LLVM does not vectorise: contracted a*b+c (FMA) is worth
 * ~10% there, and it needs no bit-identity with another kernel. */
#pragma OPENCL FP_CONTRACT ON
/* The screen-space ray of ssr_dda and ssr_hiz from view-space origin o (depth d0 = -o.z, in
 * the frustum) along unit r: max_distance, clipped to the near and far planes and to the
 * frustum's reach (no point of the frustum is farther than far * |corner ray| from the
 * camera), both ends projected (p0, delta = p1 - p0, at least 0.01 px long), 1/w at both
 * ends (k0, k1) and the homogeneous point q = p * k at the start and its change (q0, dq).
 * Returns 1 when a clip (not max_distance) ends the ray. */
SSR_INLINE int ssr_screen_ray(__constant const Camera *cam, float3 o, float3 r, float max_distance,
                              float2 *p0, float2 *delta, float *k0, float *k1, float3 *q0,
                              float3 *dq) {
    const float near = cam->near_plane, far = cam->far_plane, d0 = -o.z;
    float len3 = max_distance;
    int clipped = 0;
    if (r.z > 0.0f) {
        float l = (d0 - near) / r.z;
        if (l < len3) { len3 = l; clipped = 1; }
    } else if (r.z < 0.0f) {
        float l = (far - d0) / -r.z;
        if (l < len3) { len3 = l; clipped = 1; }
    }
    float th = cam->tan_half_fov_y, ta = th * cam->aspect;
    float reach = length(o) + far * sqrt(1.0f + th * th + ta * ta);
    if (reach < len3) { len3 = reach; clipped = 1; }
    len3 = fmax(len3, 0.0f);

    float3 e = o + r * len3;
    *k0 = 1.0f / d0;
    *k1 = 1.0f / fmax(-e.z, near);
    *p0 = ssr_project(cam, o);
    float2 p1 = ssr_project(cam, e);
    *delta = p1 - *p0;
    if (dot(*delta, *delta) < 1e-4f) { /* degenerate screen ray: cover at least 0.01 px */
        p1 += (float2)(0.01f);
        *delta = p1 - *p0;
    }
    *q0 = o * *k0;
    *dq = e * *k1 - *q0;
    return clipped;
}

__kernel void ssr_dda(SSR_KERNEL_ARGS SSR_RESHADE_ARGS) {
    SSR_PIXEL_OF_ITEM(x, y);
    if (x >= width || y >= height) return;
    const int npix = width * height;
    const int i = y * width + x;
    const float near = cam->near_plane, far = cam->far_plane;

    float3 o, r;
    float4 plane;
    if (!ssr_setup(cam, x, y, i, npix, ssr_depth, ssr_normal, ssr_material, roughness_cutoff,
                   start_offset, &o, &r, &plane)) {
        SSR_WRITE_NONE(SSR_SKIPPED);
        return;
    }
    const float d0 = -o.z;
    if (!(d0 >= near && d0 <= far)) { /* the start offset left the frustum */
        SSR_WRITE_NONE(SSR_OFFSCREEN);
        return;
    }

    float2 p0, delta;
    float k0, k1;
    float3 q0, dq;
    int clipped = ssr_screen_ray(cam, o, r, max_distance, &p0, &delta, &k0, &k1, &q0, &dq);
    const float len = fmax(fabs(delta.x), fabs(delta.y)); /* pixels along the major axis */
    const float inv_len = 1.0f / len;
    const float dk = k1 - k0;
    /* stride 1 visits every pixel already: jittering it would only dither silhouettes */
    const float jit = stride > 1.0f ? jitter * ssr_noise(x, y, seed) : 0.0f;
    const float half_u = 0.5f * stride * inv_len;
    const int cap = min(max_steps, SSR_MAX_STEPS);

    int status = SSR_STEP_CAP;
    int steps = cap;
    float u_prev = 0.0f, u_hit = 0.0f;
    float2 hp = (float2)(-1.0f);
    for (int s = 1; s <= cap; ++s) {
        float u = ((float)s + jit) * stride * inv_len;
        if (u > 1.0f) { status = clipped ? SSR_OFFSCREEN : SSR_MAX_DISTANCE; steps = s - 1; break; }
        float2 px = p0 + delta * u;
        if (!ssr_on_screen(px, width, height)) { status = SSR_OFFSCREEN; steps = s; break; }
        int ix = (int)px.x, iy = (int)px.y;
        if (ix != x || iy != y) {
            float za = 1.0f / (k0 + dk * u_prev); /* from the previous sample: a crossing */
            float zb = 1.0f / (k0 + dk * fmin(u + half_u, 1.0f));
            float db = ssr_depth[iy * width + ix];
            if (fmax(za, zb) >= db && fmin(za, zb) <= db + (thickness + thickness_depth * db) &&
                !ssr_self_hit(cam, plane, ix, iy, db, self_hit)) {
                status = SSR_HIT; steps = s; u_hit = u; hp = px;
                break;
            }
        }
        u_prev = u;
    }
    if (status == SSR_STEP_CAP && ((float)(cap + 1) + jit) * stride * inv_len > 1.0f)
        status = clipped ? SSR_OFFSCREEN : SSR_MAX_DISTANCE; /* the cap and the end coincide */

    float t_hit = 0.0f;
    if (status == SSR_HIT) {
        /* the step covered the ray up to half a stride past the sample: search all of it */
        float lo = u_prev, hi = fmin(u_hit + half_u, 1.0f);
        /* state at parameter u: ray depth 1/k(u) against the buffer at p(u) */
#define DDA_STATE(uu, out)                                                                  \
    {                                                                                       \
        float2 pp = p0 + delta * (uu);                                                      \
        out = !ssr_on_screen(pp, width, height)        ? -1                                 \
              : ((int)pp.x == x && (int)pp.y == y)     ? 0                                  \
              : (1.0f / (k0 + dk * (uu)) >= ssr_depth[(int)pp.y * width + (int)pp.x] &&   \
                 !ssr_self_hit(cam, plane, (int)pp.x, (int)pp.y,                            \
                               ssr_depth[(int)pp.y * width + (int)pp.x], self_hit));        \
    }
        int s_hi, s_lo;
        DDA_STATE(hi, s_hi);
        DDA_STATE(lo, s_lo);
        if (s_lo >= 0 && s_hi >= 0 && s_lo != s_hi) {
            int nref = refine_steps < SSR_MAX_REFINE ? refine_steps : SSR_MAX_REFINE;
            for (int k = 0; k < nref; ++k) {
                float mid = 0.5f * (lo + hi);
                int sm;
                DDA_STATE(mid, sm);
                if (sm == s_hi) hi = mid;
                else lo = mid;
            }
            float2 rp = p0 + delta * hi;
            if (ssr_on_screen(rp, width, height) && ((int)rp.x != x || (int)rp.y != y)) {
                hp = rp;
                u_hit = hi;
            }
        }
#undef DDA_STATE
        float kh = k0 + dk * u_hit;
        float3 ph = (q0 + dq * u_hit) / kh; /* perspective-correct view-space hit point */
        t_hit = length(ph - o);
        status = ssr_accept(cam, width, npix, hp, ssr_depth, ssr_normal, r);
    }
    float conf = status == SSR_HIT
                     ? ssr_confidence(hp, width, height, t_hit, max_distance, edge_fade, distance_fade)
                     : 0.0f;
    SSR_WRITE(status, hp, conf, steps, t_hit);
}

/* ssr_hiz: the screen-space ray of ssr_dda (clipped to the near and far planes, the frustum's
 * reach and here also the screen, 1/w interpolated perspective-correctly), traversed through the
 * min-max depth pyramid of hiz.cl (Uludag, "Hi-Z Screen-Space Cone-Traced Reflections", GPU
 * Pro 5; AMD FidelityFX SSSR) instead of in fixed strides. Each step visits one cell of the
 * current level: the ray's depth interval from where it is to where it leaves the cell is
 * tested against the cell's [lowest, highest + thickness] depth; no overlap: the ray jumps past
 * the cell, and goes up a level when the boundary it crossed is also one of the parent level's
 * cells (empty space is crossed in few steps; a ray that crossed into the second half of a
 * parent it was just sent down from stays, rather than testing the parent again and coming
 * back down: 18-24 % fewer visits on the bundled scenes, the same cells tested at level 0),
 * overlap: it goes down a level at the same place; at level 0 an overlap is a candidate hit
 * in that pixel (not the starting pixel, and not on the march's own surface: ssr_self_hit),
 * placed where the ray
 * meets the pixel's depth. Level 0 holds each pixel's tangent-plane depth range, so a ray that
 * crosses a surface seen at a grazing angle cannot slip between two pixel centres. A ray
 * behind a surface by more than its thickness passes on; one that passes behind it by less is
 * a hit whose confidence falls with how far behind (a smoothstep over the thickness). At most max_steps cell visits (the
 * step cap); no jitter: the traversal visits every pixel the ray crosses, so there is no step
 * aliasing to hide. ssr_steps counts cell visits. */

/* The depth of the tangent plane of pixel (ix, iy) (depth db, octahedral normal e) at the
 * continuous pixel position p: n . q = n . p_centre on the view ray through p. 0 when the
 * normal is not valid or the ray through p runs along the plane. */
#define HIZ_SILHOUETTE_NV 0.15f

SSR_INLINE float hiz_plane_depth(__constant const Camera *cam, float3 n, float np, float2 p) {
    const float ta = cam->tan_half_fov_y * cam->aspect, tt = cam->tan_half_fov_y;
    float dx = (p.x * (2.0f / cam->width) - 1.0f) * ta;
    float dy = (1.0f - p.y * (2.0f / cam->height)) * tt;
    float nd = n.x * dx + n.y * dy - n.z;
    float d = np / nd;
    return d > 0.0f && d < INFINITY ? d : 0.0f;
}

/* The level-0 test of ssr_hiz for a pixel whose span the ray's depth interval overlaps: the
 * ray from pa (depth za) to pb (depth zb) inside the pixel against the pixel's tangent plane
 * along the same screen segment. A hit when the ray crosses the plane there, or runs behind it
 * by at most th (the thickness); *behind: how far behind, as a share of th (0 on a crossing).
 * A pixel without a valid normal, or whose plane the segment's rays run along, is tested by
 * its span alone (the caller's overlap). */
SSR_INLINE int hiz_plane_hit(__constant const Camera *cam, int ix, int iy, float db, float ex,
                             float ey, float2 pa, float2 pb, float za, float zb, float th,
                             float *behind, float *facing) {
    *behind = 0.0f;
    *facing = 1.0f;
    float ax = ssr_abs(ex), ay = ssr_abs(ey);
    if (!(ax <= 1.0f && ay <= 1.0f)) return 1;
    float nz = 1.0f - ax - ay;
    float ft = nz < 0.0f ? -nz : 0.0f;
    float nx = ex >= 0.0f ? ex - ft : ex + ft;
    float ny = ey >= 0.0f ? ey - ft : ey + ft;
    __constant const float *m = cam->world_to_view;
    float3 n = (float3)(m[0] * nx + m[1] * ny + m[2] * nz, m[4] * nx + m[5] * ny + m[6] * nz,
                        m[8] * nx + m[9] * ny + m[10] * nz);
    const float ta = cam->tan_half_fov_y * cam->aspect, tt = cam->tan_half_fov_y;
    float cx = (((float)ix + 0.5f) * (2.0f / cam->width) - 1.0f) * ta;
    float cy = (1.0f - ((float)iy + 0.5f) * (2.0f / cam->height)) * tt;
    float np = (n.x * cx + n.y * cy - n.z) * db;
    float da = hiz_plane_depth(cam, n, np, pa), dbb = hiz_plane_depth(cam, n, np, pb);
    if (da == 0.0f || dbb == 0.0f) return 1; /* edge-on: the span decides */
    /* how squarely the pixel faces the camera: near a silhouette (n . v -> 0) the depth
     * buffer says little about what lies behind; such hits fade out below SILHOUETTE_NV */
    float nv = -(n.x * cx + n.y * cy - n.z) * rsqrt(cx * cx + cy * cy + 1.0f);
    *facing = ssr_smoothstep01(nv / HIZ_SILHOUETTE_NV);
    float fa = za - da, fb = zb - dbb; /* > 0: the ray is behind the plane */
    if ((fa <= 0.0f) != (fb <= 0.0f)) return 1; /* it crosses the plane in this pixel */
    float f = fmin(fa, fb);
    if (f < 0.0f) return 0; /* in front of the plane all the way */
    *behind = f / th;
    return f <= th;
}

/* The per-pixel state of a hiz march: the screen-space ray (ssr_screen_ray, clipped to the
 * screen), 1/w along it (k0 + dk u), a hundredth of a pixel in u (eps), 1 / delta, and the
 * view-space ray and tangent plane (for the finish and the self-hit test). */
typedef struct {
    float3 o, r, q0, dq;
    float4 plane;
    float2 p0, delta;
    float k0, dk, eps, idx, idy;
    int clipped;
} HizRay;

#define HIZ_RUNNING (-1)

/* Whether the cell boundary b (in cells of the current level; the one the ray leaves through,
 * on the axis it leaves by: x when ux <= uy) is also a boundary of the parent level's cells. */
#define HIZ_PARENT_EDGE(b) (((b) & 1) == 0)

/* The screen-space ray of a hiz march, written once for float and for float8 (as
 * ssr_setup_lanes, so that ssr_hiz8 sets its 8 rays up in lanes and still finds what ssr_hiz
 * finds, bit for bit): ssr_screen_ray's clip to the near and far planes and the frustum's
 * reach, both ends projected, 1/w at both ends, and here also the clip to the screen (u = 1
 * is then on its border, and a step of 0.01 px stays a step). From the view-space origin o
 * (its depth -oz in the frustum) and unit direction r: p0, delta = p1 - p0 (at least 0.01 px
 * long), k0 and dk (1/w = k0 + dk u), q0 and dq (q = p * k), eps (a hundredth of a pixel in u
 * along the major axis), 1 / delta (+-inf on an axis-parallel ray); the mask of the rays that
 * a clip (not max_distance) ends. Plain arithmetic and selects: no float3 builtins. */
#define HIZ_DEFINE_RAY(F, I)                                                                   \
    SSR_GENERIC I hiz_ray_lanes(__constant const Camera *cam, int width, int height,           \
                                float max_distance, F ox, F oy, F oz, F rx, F ry, F rz,        \
                                F *p0x, F *p0y, F *dx, F *dy, F *k0, F *dk, F *q0x, F *q0y,    \
                                F *q0z, F *dqx, F *dqy, F *dqz, F *eps, F *idx, F *idy) {      \
        const float near = cam->near_plane, far = cam->far_plane;                              \
        const F d0 = -oz;                                                                      \
        F len3 = (F)(max_distance);                                                            \
        /* to the near plane (rz > 0) or the far one (rz < 0): one division; rz = 0 gives   \
         * inf (d0 is inside), or NaN on the plane itself, and neither clips */                \
        const F l = (rz > 0.0f ? d0 - near : far - d0) / ssr_abs(rz);                          \
        I clipped = l < len3;                                                                  \
        len3 = clipped ? l : len3;                                                             \
        const float th = cam->tan_half_fov_y, ta = th * cam->aspect;                           \
        const F reach = sqrt(ox * ox + oy * oy + oz * oz) + far * sqrt(1.0f + th * th + ta * ta); \
        clipped |= reach < len3;                                                               \
        len3 = reach < len3 ? reach : len3;                                                    \
        len3 = fmax(len3, 0.0f);                                                               \
        const F ex = ox + rx * len3, ey = oy + ry * len3, ez = oz + rz * len3;                 \
        const F kk0 = 1.0f / d0, ib = 1.0f / -ez; /* 1/w at both ends, for ssr_project too */ \
        F kk1 = -ez >= near ? ib : (F)(1.0f / near);                                            \
        const F px0 = ox * kk0 * SSR_SX(cam) + SSR_CX(cam), py0 = -oy * kk0 * SSR_SY(cam) + SSR_CY(cam); \
        F px1 = ex * ib * SSR_SX(cam) + SSR_CX(cam), py1 = -ey * ib * SSR_SY(cam) + SSR_CY(cam); \
        F ddx = px1 - px0, ddy = py1 - py0;                                                    \
        const I tiny = ddx * ddx + ddy * ddy < 1e-4f; /* degenerate: cover at least 0.01 px */ \
        px1 = tiny ? px1 + 0.01f : px1;                                                        \
        py1 = tiny ? py1 + 0.01f : py1;                                                        \
        ddx = px1 - px0;                                                                       \
        ddy = py1 - py0;                                                                       \
        const F qx = ox * kk0, qy = oy * kk0, qz = oz * kk0;                                   \
        F ux = ex * kk1 - qx, uy = ey * kk1 - qy, uz = ez * kk1 - qz;                          \
        /* and to the screen */                                                                \
        const F ucx = ddx != 0.0f ? (ddx > 0.0f ? (float)width - px0 : -px0) / ddx : (F)(INFINITY); \
        const F ucy = ddy != 0.0f ? (ddy > 0.0f ? (float)height - py0 : -py0) / ddy : (F)(INFINITY); \
        const F uc = fmin(ucx, ucy);                                                           \
        const I screen = uc < 1.0f;                                                            \
        kk1 = screen ? kk0 + (kk1 - kk0) * uc : kk1;                                           \
        ddx = screen ? ddx * uc : ddx;                                                         \
        ddy = screen ? ddy * uc : ddy;                                                         \
        ux = screen ? ux * uc : ux;                                                            \
        uy = screen ? uy * uc : uy;                                                            \
        uz = screen ? uz * uc : uz;                                                            \
        *p0x = px0;                                                                            \
        *p0y = py0;                                                                            \
        *dx = ddx;                                                                             \
        *dy = ddy;                                                                             \
        *k0 = kk0;                                                                             \
        *dk = kk1 - kk0;                                                                       \
        *q0x = qx;                                                                             \
        *q0y = qy;                                                                             \
        *q0z = qz;                                                                             \
        *dqx = ux;                                                                             \
        *dqy = uy;                                                                             \
        *dqz = uz;                                                                             \
        *eps = 0.01f / fmax(ssr_abs(ddx), ssr_abs(ddy));                                       \
        *idx = 1.0f / ddx;                                                                     \
        *idy = 1.0f / ddy;                                                                     \
        return clipped | screen;                                                               \
    }

HIZ_DEFINE_RAY(float, int)
HIZ_DEFINE_RAY(float8, int8)

/* The start of pixel (x, y)'s march: HIZ_RUNNING with *ray set, or the final status
 * (skipped; offscreen when the start offset left the frustum). */
SSR_INLINE int hiz_ray(__constant const Camera *cam, int x, int y, int i, int npix, int width,
                       int height, __global const float *ssr_depth, __global const ushort *ssr_normal,
                       __global const ushort *ssr_material, float roughness_cutoff,
                       float start_offset, float max_distance, HizRay *ray) {
    const float near = cam->near_plane, far = cam->far_plane;
    if (!ssr_setup(cam, x, y, i, npix, ssr_depth, ssr_normal, ssr_material, roughness_cutoff,
                   start_offset, &ray->o, &ray->r, &ray->plane))
        return SSR_SKIPPED;
    const float d0 = -ray->o.z;
    if (!(d0 >= near && d0 <= far)) return SSR_OFFSCREEN;
    const float3 o = ray->o, r = ray->r;
    float p0x, p0y, dx, dy, q0x, q0y, q0z, dqx, dqy, dqz;
    ray->clipped = hiz_ray_lanes(cam, width, height, max_distance, o.x, o.y, o.z, r.x, r.y, r.z, &p0x,
                                 &p0y, &dx, &dy, &ray->k0, &ray->dk, &q0x, &q0y, &q0z, &dqx, &dqy,
                                 &dqz, &ray->eps, &ray->idx, &ray->idy);
    ray->p0 = (float2)(p0x, p0y);
    ray->delta = (float2)(dx, dy);
    ray->q0 = (float3)(q0x, q0y, q0z);
    ray->dq = (float3)(dqx, dqy, dqz);
    return HIZ_RUNNING;
}

/* Offsets (in cells) of the pyramid's levels in off[], and the number of levels. */
SSR_INLINE int hiz_offsets(int width, int height, int *off) {
    int nlev = 0, acc = 0;
    for (int l = 0; l < HIZ_MAX_LEVELS; ++l) {
        off[l] = acc;
        nlev = l + 1;
        int cw = hiz_cells(width, l), ch = hiz_cells(height, l);
        if (cw == 1 && ch == 1) break;
        acc += cw * ch;
    }
    return nlev;
}

/* The level-0 test of a march at pixel (ix, iy) whose span the ray's depth interval [za, zb]
 * over u .. ub overlaps: 1 on a hit, with where (u_hit, hp) and its fades (behind, facing). */
SSR_INLINE int hiz_level0(__constant const Camera *cam, const HizRay *ray, int ix, int iy, float u,
                          float ub, float za, float zb, int width, int npix,
                          __global const float *ssr_depth, __global const ushort *ssr_normal,
                          float self_hit, float th0, float thickness_depth, float *u_hit,
                          float *behind, float *facing, float2 *hp) {
    const int j = iy * width + ix;
    const float db = ssr_depth[j];
    float bh, fc;
    const float2 p = ray->p0 + ray->delta * u;
    if (ssr_self_hit(cam, ray->plane, ix, iy, db, self_hit) ||
        !hiz_plane_hit(cam, ix, iy, db, ssr_half_to_float((uint)ssr_normal[j]),
                       ssr_half_to_float((uint)ssr_normal[npix + j]), p, ray->p0 + ray->delta * ub,
                       za, zb, th0 + thickness_depth * db, &bh, &fc))
        return 0;
    /* where the ray meets the pixel's depth, kept inside the pixel's part of it */
    float uh = (1.0f / db - ray->k0) / ray->dk;
    uh = fmax(u, fmin(uh, ub - ray->eps)); /* NaN (dk = 0) -> u */
    *u_hit = uh;
    *behind = bh;
    *facing = fc;
    float2 h = ray->p0 + ray->delta * uh;
    h.x = fmin(fmax(h.x, (float)ix), (float)ix + 0.99990f);
    h.y = fmin(fmax(h.y, (float)iy), (float)iy + 0.99990f);
    *hp = h;
    return 1;
}

/* The end of a hiz march that hit at u_hit, written once for a lane and for 8 (ssr_hiz8
 * finishes its hits in lanes): the hit's distance along the ray (*t_hit), the verdict on it
 * (ssr_accept_lanes, from the buffer's depth dh and normal (ex, ey) at the hit pixel) and its
 * confidence (*conf, 0 unless a hit). A ray that passes behind a surface (rather than through
 * its depth span) is a guess that fades out over the thickness, so that the edge of what rays
 * behind an object "hit" is a ramp, not a ragged line of pixels. The ray: 1/w = k0 + dk u,
 * q = q0 + dq u (q = p / w), origin o, direction r. */
#define HIZ_DEFINE_FINISH(F, I)                                                                \
    SSR_GENERIC I hiz_finish_lanes(__constant const Camera *cam, int width, int height, F k0,  \
                                   F dk, F q0x, F q0y, F q0z, F dqx, F dqy, F dqz, F ox, F oy,  \
                                   F oz, F rx, F ry, F rz, F u_hit, F hx, F hy, F behind,       \
                                   F facing, F dh, F ex, F ey, float max_distance,              \
                                   float edge_fade, float distance_fade, F *t_hit, F *conf) {   \
        F kh = k0 + dk * u_hit;                                                                \
        /* the perspective-correct view-space hit point, less the origin */                    \
        F dx = (q0x + dqx * u_hit) / kh - ox, dy = (q0y + dqy * u_hit) / kh - oy;              \
        F dz = (q0z + dqz * u_hit) / kh - oz;                                                  \
        *t_hit = sqrt(dx * dx + dy * dy + dz * dz);                                            \
        I status = ssr_accept_lanes(cam, dh, ex, ey, rx, ry, rz);                              \
        F c = ssr_confidence_lanes(hx, hy, width, height, *t_hit, max_distance, edge_fade,     \
                                   distance_fade) * (1.0f - ssr_smoothstep01(behind)) * facing; \
        *conf = status == SSR_HIT ? c : 0.0f;                                                  \
        return status;                                                                         \
    }

HIZ_DEFINE_FINISH(float, int)
HIZ_DEFINE_FINISH(float8, int8)

/* hiz_finish_lanes for one ray of the scalar kernel, hit at hp. */
SSR_INLINE int hiz_finish(__constant const Camera *cam, const HizRay *ray, int width, int height,
                          int npix, float2 hp, float u_hit, float behind, float facing,
                          float max_distance, float edge_fade, float distance_fade,
                          __global const float *ssr_depth, __global const ushort *ssr_normal,
                          float *t_hit, float *conf) {
    const int j = (int)hp.y * width + (int)hp.x;
    return hiz_finish_lanes(cam, width, height, ray->k0, ray->dk, ray->q0.x, ray->q0.y, ray->q0.z,
                            ray->dq.x, ray->dq.y, ray->dq.z, ray->o.x, ray->o.y, ray->o.z, ray->r.x,
                            ray->r.y, ray->r.z, u_hit, hp.x, hp.y, behind, facing, ssr_depth[j],
                            ssr_half_to_float((uint)ssr_normal[j]),
                            ssr_half_to_float((uint)ssr_normal[npix + j]), max_distance, edge_fade,
                            distance_fade, t_hit, conf);
}

__kernel void ssr_hiz(SSR_KERNEL_ARGS, __global const float *ssr_hiz SSR_RESHADE_ARGS) {
    SSR_PIXEL_OF_ITEM(x, y);
    if (x >= width || y >= height) return;
    const int npix = width * height;
    const int i = y * width + x;

    HizRay ray;
    const int start = hiz_ray(cam, x, y, i, npix, width, height, ssr_depth, ssr_normal, ssr_material,
                              roughness_cutoff, start_offset, max_distance, &ray);
    if (start != HIZ_RUNNING) {
        SSR_WRITE_NONE(start);
        return;
    }
    const float2 p0 = ray.p0, delta = ray.delta;
    const float k0 = ray.k0, dk = ray.dk, eps = ray.eps, idx = ray.idx, idy = ray.idy;
    int off[HIZ_MAX_LEVELS];
    const int nlev = hiz_offsets(width, height, off);

    const int cap = min(max_steps, SSR_MAX_STEPS);
    const float th0 = thickness;
    int status = SSR_STEP_CAP;
    int steps = cap;
    float u = 0.0f, u_hit = 0.0f, behind = 0.0f, facing = 1.0f;
    int level = 0;
    float2 hp = (float2)(-1.0f);
    for (int s = 1; s <= cap; ++s) {
        if (u > 1.0f) { status = ray.clipped ? SSR_OFFSCREEN : SSR_MAX_DISTANCE; steps = s - 1; break; }
        float2 p = p0 + delta * u;
        if (!ssr_on_screen(p, width, height)) { status = SSR_OFFSCREEN; steps = s; break; }
        const int ix = (int)p.x, iy = (int)p.y;
        const int cx = ix >> level, cy = iy >> level;
        const float size = (float)(1 << level);
        const int bx = delta.x > 0.0f ? cx + 1 : cx, by = delta.y > 0.0f ? cy + 1 : cy; /* exits */
        float ux = ((float)bx * size - p0.x) * idx;
        float uy = ((float)by * size - p0.y) * idy;
        ux = delta.x != 0.0f ? ux : INFINITY;
        uy = delta.y != 0.0f ? uy : INFINITY;
        const float ue = ssr_max(ssr_min(ux, uy), u); /* where the ray leaves the cell */
        const float ub = ssr_min(ue, 1.0f);
        const float za = 1.0f / (k0 + dk * u), zb = 1.0f / (k0 + dk * ub);
        const float zlo = ssr_min(za, zb), zhi = ssr_max(za, zb);
        const float2 c = vload2(off[level] + cy * hiz_cells(width, level) + cx, ssr_hiz);
        const int own = level == 0 && ix == x && iy == y; /* the starting pixel: never tested */
        const int overlap = !own && zhi >= c.x && zlo <= c.y + (th0 + thickness_depth * c.y);
        if (overlap && level > 0) { --level; continue; }
        if (overlap && hiz_level0(cam, &ray, ix, iy, u, ub, za, zb, width, npix, ssr_depth, ssr_normal,
                                  self_hit, th0, thickness_depth, &u_hit, &behind, &facing, &hp)) {
            status = SSR_HIT;
            steps = s;
            break;
        }
        u = ue + eps;
        level = level + 1 < nlev && HIZ_PARENT_EDGE(ux <= uy ? bx : by) ? level + 1 : level;
    }

    float t_hit = 0.0f, conf = 0.0f;
    if (status == SSR_HIT)
        status = hiz_finish(cam, &ray, width, height, npix, hp, u_hit, behind, facing, max_distance,
                            edge_fade, distance_fade, ssr_depth, ssr_normal, &t_hit, &conf);
    const float3 o = ray.o, r = ray.r;
    SSR_WRITE(status, hp, conf, steps, t_hit);
}

#pragma OPENCL FP_CONTRACT OFF

/* ssr_linear8: ssr_linear over 8 consecutive pixels of a row per work-item, in float8 lanes,
 * because PoCL does not vectorise a loop across work-items (docs/pocl.md); the results are those
 * of ssr_linear bit for bit (same operations, lane by lane). Global size (ceil(width / 8),
 * height); the last group of a row may have fewer than 8 pixels (its other lanes are off).
 *
 * Setup in float8 (ssr_setup_lanes: 8 pixels' loads, decode, reconstruct and reflect at once),
 * a group whose 8 pixels are all skipped writes zeros and ends; the march keeps, per lane,
 * only the status, the step it stopped at and the previous depth (the hit's t, its pixel and
 * the previous sample are recomputed from the step afterwards, by the same expressions); the
 * refinement, the verdict and the confidence run lane by lane for the (few) hits; the outputs
 * are written 8 pixels at a time (half bits: the colour is a copy of the lit colour's bits). */
#define SSR_LOAD8(p) ((p)[0], (p)[1], (p)[2], (p)[3], (p)[4], (p)[5], (p)[6], (p)[7])
#define SSR_LOADN(p, m)                                                                       \
    ((p)[0], (p)[1 < (m) ? 1 : (m)], (p)[2 < (m) ? 2 : (m)], (p)[3 < (m) ? 3 : (m)],          \
     (p)[4 < (m) ? 4 : (m)], (p)[5 < (m) ? 5 : (m)], (p)[6 < (m) ? 6 : (m)], (p)[7 < (m) ? 7 : (m)])
#define SSR_STORE8(p, v)                                                                      \
    do {                                                                                      \
        (p)[0] = (v).s0; (p)[1] = (v).s1; (p)[2] = (v).s2; (p)[3] = (v).s3;                   \
        (p)[4] = (v).s4; (p)[5] = (v).s5; (p)[6] = (v).s6; (p)[7] = (v).s7;                   \
    } while (0)

/* Lane-wise conversions by casts (convert_int8 / convert_float8 are calls on PyPI's PoCL);
 * float to int truncates, as convert_int8 does. */
#define SSR_TO_INT8(v)                                                                        \
    ((int8)((int)(v).s0, (int)(v).s1, (int)(v).s2, (int)(v).s3, (int)(v).s4, (int)(v).s5,     \
            (int)(v).s6, (int)(v).s7))
#define SSR_TO_FLOAT8(v)                                                                      \
    ((float8)((float)(v).s0, (float)(v).s1, (float)(v).s2, (float)(v).s3, (float)(v).s4,      \
              (float)(v).s5, (float)(v).s6, (float)(v).s7))

typedef union {
    int8 v;
    int a[8];
} SsrInt8;
typedef union {
    float8 v;
    float a[8];
} SsrFloat8;
typedef union {
    ushort8 v;
    ushort a[8];
} SsrHalf8;

/* Stores vector v of 8 lanes at p (nl lanes valid: all 8 when full). */
#define SSR_STORE_LANES(T, p, val)                                                            \
    do {                                                                                      \
        if (full) {                                                                           \
            SSR_STORE8(p, val);                                                               \
        } else {                                                                              \
            T u_;                                                                             \
            u_.v = (val);                                                                     \
            for (int k_ = 0; k_ < nl; ++k_) (p)[k_] = u_.a[k_];                               \
        }                                                                                     \
    } while (0)

/* The outputs of a vector kernel's 8 pixels (nl of them in the image): the 4 half planes of
 * ssr (rgb, confidence) and, in a debug build, status, steps and the hit pixel. */
#if SSR_WRITE_DEBUG
#define SSR_STORE_DEBUG8(status, steps, hx, hy)                                               \
    do {                                                                                      \
        SSR_STORE_LANES(SsrInt8, ssr_status + i0, status);                                    \
        SSR_STORE_LANES(SsrInt8, ssr_steps + i0, steps);                                      \
        SSR_STORE_LANES(SsrFloat8, ssr_hit_px + i0, hx);                                      \
        SSR_STORE_LANES(SsrFloat8, ssr_hit_px + npix + i0, hy);                               \
    } while (0)
#else
#define SSR_STORE_DEBUG8(status, steps, hx, hy) do { } while (0)
#endif
#define SSR_STORE_OUT8(cr, cg, cb, cf, status, steps, hx, hy)                                 \
    do {                                                                                      \
        SSR_STORE_LANES(SsrHalf8, ssr + i0, cr);                                              \
        SSR_STORE_LANES(SsrHalf8, ssr + npix + i0, cg);                                       \
        SSR_STORE_LANES(SsrHalf8, ssr + 2 * npix + i0, cb);                                   \
        SSR_STORE_LANES(SsrHalf8, ssr + 3 * npix + i0, cf);                                   \
        SSR_STORE_DEBUG8(status, steps, hx, hy);                                              \
    } while (0)
/* No ray in any of the 8 pixels: zeros, and status `status`. */
#define SSR_STORE_NONE8(status)                                                               \
    SSR_STORE_OUT8((ushort8)(0), (ushort8)(0), (ushort8)(0), (ushort8)(0), status, (int8)(0), \
                   (float8)(-1.0f), (float8)(-1.0f))

/* The set-up inputs of the 8 pixels at i0 (nl in the image; lanes past the row's end get
 * depth 0, so they are skipped): depth, and the half bits of roughness and the normal. */
#define SSR_LOAD_SEGMENT8(d, hr, hx, hy)                                                      \
    do {                                                                                      \
        if (nl == 8) {                                                                        \
            d = (float8)SSR_LOAD8(ssr_depth + i0);                                            \
            hr = convert_uint8((ushort8)SSR_LOAD8(ssr_material + i0));                        \
            hx = convert_uint8((ushort8)SSR_LOAD8(ssr_normal + i0));                          \
            hy = convert_uint8((ushort8)SSR_LOAD8(ssr_normal + npix + i0));                   \
        } else {                                                                              \
            const int m_ = nl - 1;                                                            \
            d = (float8)SSR_LOADN(ssr_depth + i0, m_);                                        \
            d = lane < nl ? d : 0.0f;                                                         \
            hr = convert_uint8((ushort8)SSR_LOADN(ssr_material + i0, m_));                    \
            hx = convert_uint8((ushort8)SSR_LOADN(ssr_normal + i0, m_));                      \
            hy = convert_uint8((ushort8)SSR_LOADN(ssr_normal + npix + i0, m_));               \
        }                                                                                     \
    } while (0)

/* Lanes j of a half plane, as floats; of a float plane. */
SSR_INLINE float8 ssr_gather_half8(__global const ushort *p, int8 j) {
    return ssr_half_to_float(convert_uint8((ushort8)(p[j.s0], p[j.s1], p[j.s2], p[j.s3], p[j.s4], p[j.s5],
                                                     p[j.s6], p[j.s7])));
}

SSR_INLINE float8 ssr_gather8(__global const float *p, int8 j) {
    return (float8)(p[j.s0], p[j.s1], p[j.s2], p[j.s3], p[j.s4], p[j.s5], p[j.s6], p[j.s7]);
}

/* Re-shading of a vector kernel's hits in lanes (-DSHADE_LANES=8 with SSR_RESHADE: the build
 * SsrPass makes for CPU devices): the hit lanes' base colours (ssr_hit_base), pixels and
 * distances are collected lane by lane, then all 8 get the lights' highlights at once
 * (ssr_reshade_lanes) and are converted as ssr_hit_color converts one. */
#if SSR_RESHADE && SHADE_LANES == 8
#define SSR_RESHADE_LANES 1
typedef struct {
    SsrInt8 hit, j;
    SsrFloat8 t, br, bg, bb;
} SsrReshade8;

SSR_INLINE void ssr_reshade8(__constant const Camera *cam, int npix, const SsrReshade8 *rh, float8 ox,
                             float8 oy, float8 oz, float8 rx, float8 ry, float8 rz,
                             __global const float *lights, int n_lights, __global const ushort *f0s,
                             __global const uint *masks, __global const ushort *nrm,
                             __global const ushort *mat, SsrHalf8 *cr, SsrHalf8 *cg, SsrHalf8 *cb) {
    const int8 j = rh->hit.v ? rh->j.v : (int8)(0); /* lanes without a hit read pixel 0 */
#if SSR_LIGHT_MASK
    const int8 mask = as_int8((uint8)(masks[j.s0], masks[j.s1], masks[j.s2], masks[j.s3], masks[j.s4],
                                      masks[j.s5], masks[j.s6], masks[j.s7]));
#else
    const int8 mask = (int8)(-1);
#endif
    const Vec3 f0 = v3(ssr_gather_half8(f0s, j), ssr_gather_half8(f0s + npix, j),
                       ssr_gather_half8(f0s + 2 * npix, j));
    const Vec3 spec = ssr_reshade_lanes(cam, ox, oy, oz, rx, ry, rz, rh->t.v, ssr_gather_half8(nrm, j),
                                        ssr_gather_half8(nrm + npix, j), f0, ssr_gather_half8(mat, j),
                                        mask, lights, n_lights);
    SsrFloat8 c[3];
    c[0].v = fmin(fmax(rh->br.v + spec.x, 0.0f), 65504.0f); /* NaN -> 0; negative is not light */
    c[1].v = fmin(fmax(rh->bg.v + spec.y, 0.0f), 65504.0f);
    c[2].v = fmin(fmax(rh->bb.v + spec.z, 0.0f), 65504.0f);
    for (int k = 0; k < 8; ++k) {
        if (!rh->hit.a[k]) continue;
        cr->a[k] = ssr_float_to_half(c[0].a[k]);
        cg->a[k] = ssr_float_to_half(c[1].a[k]);
        cb->a[k] = ssr_float_to_half(c[2].a[k]);
    }
}
#else
#define SSR_RESHADE_LANES 0
#endif

#pragma OPENCL FP_CONTRACT ON
/* ssr_hiz over the 8 pixels of a row segment a work-item, for CPU devices (PoCL runs one
 * pixel's march per work-item scalar). Set-up, level-0 tests and finishes are the scalar
 * kernel's functions, a lane at a time; the march's steps are float8 expressions over the 8
 * rays (float16 over two bundles' 16: HIZ_BUNDLES), each lane on its own level and cell, and
 * the pyramid reads are gathers. A step
 * costs the packet as much as its slowest lane, so the loop runs while any lane marches.
 * The arithmetic is the scalar kernel's, operation for operation, so that both find the same
 * hits; fmin / fmax / division are the same builtins in float8, and it is built with
 * contraction on, as the scalar kernel is. */
SSR_INLINE int ssr_any8(int8 m) {
    int4 a = m.lo | m.hi;
    int2 b = a.lo | a.hi;
    return (b.x | b.y) != 0;
}

/* One bundle of ssr_hiz8: the 8 rays of a row segment (nl of its pixels in the image), from
 * the set-up to the outputs. The lanes that do not march hold rays that reach no cell
 * (p0 = 0, delta = 1, 1/w = 1), so the step's arithmetic stays finite on them. */
typedef struct {
    int x0, y, i0, nl, valid; /* valid: the segment exists (a work-item's last may not) */
    SsrFloat8 o_x, o_y, o_z, r_x, r_y, r_z, n_x, n_y, n_z, n_p;
    SsrFloat8 rp0x, rp0y, rdx, rdy, rk0, rdk, q0x, q0y, q0z, dqx, dqy, dqz, reps, ridx, ridy;
    SsrInt8 clip;
    int8 st; /* HIZ_RUNNING, or the final status of a lane that does not march */
    float8 p0x, p0y, dx, dy, k0, dk, idx, idy, eps; /* the march's constants */
    int8 status, steps, level, base;                /* its state (base: off[level], in lanes) */
    float8 u;
    float u_hit[8], behind[8], facing[8]; /* the level-0 hit of each lane */
    float2 hps[8];
} Hiz8Bundle;

/* the ray of lane k of bundle b, for the scalar level-0 tests and finishes */
#define HIZ_LANE_RAY(ray, b, k)                                                               \
    do {                                                                                      \
        (ray).o = (float3)((b)->o_x.a[k], (b)->o_y.a[k], (b)->o_z.a[k]);                      \
        (ray).r = (float3)((b)->r_x.a[k], (b)->r_y.a[k], (b)->r_z.a[k]);                      \
        (ray).plane = (float4)((b)->n_x.a[k], (b)->n_y.a[k], (b)->n_z.a[k], (b)->n_p.a[k]);   \
        (ray).p0 = (float2)((b)->rp0x.a[k], (b)->rp0y.a[k]);                                  \
        (ray).delta = (float2)((b)->rdx.a[k], (b)->rdy.a[k]);                                 \
        (ray).q0 = (float3)((b)->q0x.a[k], (b)->q0y.a[k], (b)->q0z.a[k]);                     \
        (ray).dq = (float3)((b)->dqx.a[k], (b)->dqy.a[k], (b)->dqz.a[k]);                     \
        (ray).k0 = (b)->rk0.a[k];                                                             \
        (ray).dk = (b)->rdk.a[k];                                                             \
        (ray).eps = (b)->reps.a[k];                                                           \
        (ray).idx = (b)->ridx.a[k];                                                           \
        (ray).idy = (b)->ridy.a[k];                                                           \
        (ray).clipped = (b)->clip.a[k];                                                       \
    } while (0)

/* The set-up of the segment at (x0, y), 8 rays at once (ssr_setup_lanes, hiz_ray_lanes:
 * hiz_ray's arithmetic); 1 when some lane marches. */
SSR_INLINE int hiz8_setup(Hiz8Bundle *b, int x0, int y, int valid, __constant const Camera *cam,
                          int width, int height, int cap, float max_distance,
                          float roughness_cutoff, float start_offset,
                          __global const float *ssr_depth, __global const ushort *ssr_normal,
                          __global const ushort *ssr_material) {
    const int npix = width * height;
    const int8 lane = (int8)(0, 1, 2, 3, 4, 5, 6, 7);
    b->valid = valid && x0 < width && y < height;
    b->x0 = x0;
    b->y = y;
    b->i0 = y * width + x0;
    b->nl = width - x0 < 8 ? width - x0 : 8;
    b->st = b->status = (int8)(SSR_SKIPPED);
    if (!b->valid) return 0;
    const int nl = b->nl, i0 = b->i0;
    float8 d;
    uint8 hr, hx, hy;
    SSR_LOAD_SEGMENT8(d, hr, hx, hy);
    const float8 pxc = (float8)((float)x0) + (float8)(0.5f, 1.5f, 2.5f, 3.5f, 4.5f, 5.5f, 6.5f, 7.5f);
    const int8 act = ssr_setup_lanes(cam, pxc, (float)y + 0.5f, d, ssr_half_to_float(hr),
                                     ssr_half_to_float(hx), ssr_half_to_float(hy), roughness_cutoff,
                                     start_offset, &b->o_x.v, &b->o_y.v, &b->o_z.v, &b->r_x.v,
                                     &b->r_y.v, &b->r_z.v, &b->n_x.v, &b->n_y.v, &b->n_z.v, &b->n_p.v);
    const float8 d0 = -b->o_z.v;
    const int8 inside = (d0 >= cam->near_plane) & (d0 <= cam->far_plane);
    b->st = act ? (inside ? (int8)(HIZ_RUNNING) : (int8)(SSR_OFFSCREEN)) : (int8)(SSR_SKIPPED);
    b->status = b->st;
    const int8 go = b->st == (int8)(HIZ_RUNNING);
    if (!ssr_any8(go)) return 0; /* no ray starts here (outside a compacted run: no reflector) */
    b->clip.v = hiz_ray_lanes(cam, width, height, max_distance, b->o_x.v, b->o_y.v, b->o_z.v,
                              b->r_x.v, b->r_y.v, b->r_z.v, &b->rp0x.v, &b->rp0y.v, &b->rdx.v,
                              &b->rdy.v, &b->rk0.v, &b->rdk.v, &b->q0x.v, &b->q0y.v, &b->q0z.v,
                              &b->dqx.v, &b->dqy.v, &b->dqz.v, &b->reps.v, &b->ridx.v, &b->ridy.v);
    for (int k = 0; k < 8; ++k) {
        b->u_hit[k] = b->behind[k] = 0.0f;
        b->facing[k] = 1.0f;
        b->hps[k] = (float2)(-1.0f);
    }
    b->p0x = go ? b->rp0x.v : 0.0f;
    b->p0y = go ? b->rp0y.v : 0.0f;
    b->dx = go ? b->rdx.v : 1.0f;
    b->dy = go ? b->rdy.v : 1.0f;
    b->k0 = go ? b->rk0.v : 1.0f;
    b->dk = go ? b->rdk.v : 0.0f;
    b->idx = go ? b->ridx.v : 1.0f;
    b->idy = go ? b->ridy.v : 1.0f;
    b->eps = go ? b->reps.v : 1.0f;
    b->steps = go ? (int8)(cap) : (int8)(0);
    b->level = b->base = (int8)(0);
    b->u = (float8)(0.0f);
    return 1;
}

/* Step s of a march of W lanes (one bundle, or two bundles' lanes side by side in 16): every
 * running lane tests its cell, then goes down a level, moves on to the next cell (and up a
 * level at its parent's boundary), or stops. 0 when no lane was running (nothing done). M: the
 * march's state (Hiz8Bundle itself, or Hiz16March); F / I: its float and int vectors, UF / UI
 * their unions with lane arrays; ANY, TO_I, TO_F: a mask's any, the lane-wise casts; CELLS:
 * the cell's (lowest, highest) gathers; OWN: the lanes whose level-0 cell is their own pixel.
 * Lane k's ray and level-0 hit are lane k & 7 of bun[k >> 3]. */
#define HIZ_DEFINE_STEP(W, M, F, I, UF, UI, ANY, TO_I, TO_F, CELLS, OWN)                          \
SSR_INLINE int hiz_step##W(M *m, Hiz8Bundle *bun, int s, __constant const Camera *cam, int width,  \
                           int height, int nlev, float th0, float thickness_depth, float self_hit, \
                           __global const float *ssr_hiz, __global const float *ssr_depth,         \
                           __global const ushort *ssr_normal) {                                    \
    I run = m->status == (I)(HIZ_RUNNING);                                                         \
    if (!ANY(run)) return 0;                                                                       \
    const int npix = width * height;                                                               \
    const F p0x = m->p0x, p0y = m->p0y, dx = m->dx, dy = m->dy, k0 = m->k0, dk = m->dk;            \
    const F idx = m->idx, idy = m->idy, eps = m->eps;                                              \
    I status = m->status, steps = m->steps, level = m->level, base = m->base;                      \
    F u = m->u;                                                                                    \
    /* past the end of the ray */                                                                  \
    const I over = run & (u > 1.0f);                                                               \
    status = over ? (m->clip.v ? (I)(SSR_OFFSCREEN) : (I)(SSR_MAX_DISTANCE)) : status;             \
    steps = over ? (I)(s - 1) : steps;                                                             \
    run &= ~over;                                                                                  \
    const F px = p0x + dx * u, py = p0y + dy * u;                                                  \
    const I on = (px >= 0.0f) & (px < (float)width) & (py >= 0.0f) & (py < (float)height);         \
    const I left = run & ~on;                                                                      \
    status = left ? (I)(SSR_OFFSCREEN) : status;                                                   \
    steps = left ? (I)(s) : steps;                                                                 \
    run &= on;                                                                                     \
    m->status = status;                                                                            \
    m->steps = steps;                                                                              \
    if (!ANY(run)) return 1;                                                                       \
    const I ix = run ? TO_I(px) : (I)(0), iy = run ? TO_I(py) : (I)(0);                            \
    const I cx = ix >> level, cy = iy >> level;                                                    \
    const I isz = (I)(1) << level;                                                                 \
    const I cw = ((I)(width) + isz - 1) >> level, ch = ((I)(height) + isz - 1) >> level;           \
    const F size = TO_F(isz);                                                                      \
    const I bx = dx > 0.0f ? cx + 1 : cx, by = dy > 0.0f ? cy + 1 : cy; /* exits */                \
    F ux = (TO_F(bx) * size - p0x) * idx;                                                          \
    F uy = (TO_F(by) * size - p0y) * idy;                                                          \
    ux = dx != 0.0f ? ux : (F)(INFINITY);                                                          \
    uy = dy != 0.0f ? uy : (F)(INFINITY);                                                          \
    const F ue = ssr_max(ssr_min(ux, uy), u); /* where the ray leaves the cell */                  \
    const F ub = ssr_min(ue, (F)(1.0f));                                                           \
    const F za = 1.0f / (k0 + dk * u), zb = 1.0f / (k0 + dk * ub);                                 \
    const F zlo = ssr_min(za, zb), zhi = ssr_max(za, zb);                                          \
    CELLS(run, base, cy, cw, cx, clo, chi);                                                        \
    clo = run ? clo : (F)(INFINITY);                                                               \
    chi = run ? chi : (F)(-INFINITY);                                                              \
    const I own = (level == 0) & OWN(m, ix, iy);                                                   \
    const I overlap = run & ~own & (zhi >= clo) & (zlo <= chi + (th0 + thickness_depth * chi));    \
    const I down = overlap & (level > 0);                                                          \
    I hit = (I)(0);                                                                                \
    const I test0 = overlap & (level == 0);                                                        \
    if (ANY(test0)) {                                                                              \
        UI t0, ixs, iys, h;                                                                        \
        UF us, ubs, zas, zbs;                                                                      \
        t0.v = test0; ixs.v = ix; iys.v = iy; us.v = u; ubs.v = ub; zas.v = za; zbs.v = zb;        \
        for (int k = 0; k < W; ++k) {                                                              \
            h.a[k] = 0;                                                                            \
            if (!t0.a[k]) continue;                                                                \
            Hiz8Bundle *b = &bun[k >> 3]; /* lane k & 7 of bundle k >> 3 */                        \
            const int kb = k & 7;                                                                  \
            HizRay ray;                                                                            \
            HIZ_LANE_RAY(ray, b, kb);                                                              \
            if (hiz_level0(cam, &ray, ixs.a[k], iys.a[k], us.a[k], ubs.a[k], zas.a[k], zbs.a[k],   \
                           width, npix, ssr_depth, ssr_normal, self_hit, th0, thickness_depth,     \
                           &b->u_hit[kb], &b->behind[kb], &b->facing[kb], &b->hps[kb]))            \
                h.a[k] = -1;                                                                       \
        }                                                                                          \
        hit = h.v;                                                                                 \
    }                                                                                              \
    status = hit ? (I)(SSR_HIT) : status;                                                          \
    steps = hit ? (I)(s) : steps;                                                                  \
    /* down a level: its cells are half the size; up: past this level's cells */                   \
    const I lm = down ? level - 1 : (I)(0), hsz = isz >> 1;                                        \
    base = down ? base - (((I)(width) + hsz - 1) >> lm) * (((I)(height) + hsz - 1) >> lm) : base;  \
    level = down ? level - 1 : level;                                                              \
    const I on_ = run & ~down & ~hit; /* the lanes that move on to the next cell */                \
    u = on_ ? ue + eps : u;                                                                        \
    const I up = on_ & (level + 1 < nlev) & HIZ_PARENT_EDGE(ux <= uy ? bx : by);                   \
    m->base = up ? base + cw * ch : base;                                                          \
    m->level = up ? level + 1 : level;                                                             \
    m->u = u;                                                                                      \
    m->status = status;                                                                            \
    m->steps = steps;                                                                              \
    return 1;                                                                                      \
}

/* The cell's (lowest, highest) of 8 lanes: two gathers (lanes that do not run read cell 0)
 * through one address a lane, unsigned: on AVX2, which has no fast gather, LLVM loads each lane
 * on its own, and the highest is then 4 bytes past the lowest instead of a second index to
 * sign-extend and move out of the vector (bench.kernel_ab on a Zen 3 EPYC, Debian PoCL: 0.94x
 * mirror_floor, 0.96x glossy_corridor and heavy; the same outputs bit for bit). */
#define HIZ_CELLS8(run, base, cy, cw, cx, clo, chi)                                           \
    const uint8 j = as_uint8(run ? 2 * (base + cy * cw + cx) : (int8)(0));                    \
    const __global float *c0 = ssr_hiz + j.s0, *c1 = ssr_hiz + j.s1, *c2 = ssr_hiz + j.s2,    \
                         *c3 = ssr_hiz + j.s3, *c4 = ssr_hiz + j.s4, *c5 = ssr_hiz + j.s5,    \
                         *c6 = ssr_hiz + j.s6, *c7 = ssr_hiz + j.s7;                          \
    float8 clo = (float8)(c0[0], c1[0], c2[0], c3[0], c4[0], c5[0], c6[0], c7[0]);            \
    float8 chi = (float8)(c0[1], c1[1], c2[1], c3[1], c4[1], c5[1], c6[1], c7[1])
#define HIZ_OWN8(m, ix, iy) \
    ((ix == (int8)((m)->x0) + (int8)(0, 1, 2, 3, 4, 5, 6, 7)) & (iy == (int8)((m)->y)))

HIZ_DEFINE_STEP(8, Hiz8Bundle, float8, int8, SsrFloat8, SsrInt8, ssr_any8, SSR_TO_INT8,
                SSR_TO_FLOAT8, HIZ_CELLS8, HIZ_OWN8)

/* The end of a bundle: the finish (verdict, confidence) and colour of its hits, lane by lane,
 * and its outputs, 8 pixels at a time. */
SSR_INLINE void hiz8_finish(const Hiz8Bundle *b, __constant const Camera *cam, int width, int height,
                            float max_distance, float edge_fade, float distance_fade,
                            __global const float *ssr_depth, __global const ushort *ssr_normal,
                            __global const ushort *ssr_material, __global const ushort *ssr_color,
                            __global ushort *ssr SSR_DEBUG_ARGS SSR_CONE_ARGS SSR_RESHADE_ARGS) {
    if (!b->valid) return;
    const int npix = width * height, i0 = b->i0, nl = b->nl, full = nl == 8;
    const int8 go = b->st == (int8)(HIZ_RUNNING);
    if (!ssr_any8(go)) {
        SSR_STORE_NONE8(b->st);
        return;
    }
    SsrInt8 fs, fsteps;
    fs.v = b->status == (int8)(HIZ_RUNNING) ? (int8)(SSR_STEP_CAP) : b->status;
    fs.v = go ? fs.v : b->st; /* skipped, or the start left the frustum */
    fsteps.v = go ? b->steps : (int8)(0);
    SsrHalf8 cr, cg, cb, cf;
    cr.v = cg.v = cb.v = cf.v = (ushort8)(0);
#if SSR_WRITE_DEBUG
    SsrFloat8 hx8, hy8;
    hx8.v = hy8.v = (float8)(-1.0f);
#endif
    if (ssr_any8(fs.v == (int8)(SSR_HIT))) {
#if SSR_RESHADE_LANES
        SsrReshade8 rh;
        rh.hit.v = rh.j.v = (int8)(0);
        rh.t.v = rh.br.v = rh.bg.v = rh.bb.v = (float8)(0.0f);
#endif
        /* the verdicts and confidences of the 8 lanes at once (lanes without a hit read pixel
         * 0 and keep their status), then each hit's colour */
        const int8 hit0 = fs.v == (int8)(SSR_HIT);
        SsrFloat8 hx, hy, uh, bh, fc, tl, cl;
        for (int k = 0; k < 8; ++k) {
            hx.a[k] = b->hps[k].x;
            hy.a[k] = b->hps[k].y;
            uh.a[k] = b->u_hit[k];
            bh.a[k] = b->behind[k];
            fc.a[k] = b->facing[k];
        }
        const int8 jh = hit0 ? SSR_TO_INT8(hy.v) * width + SSR_TO_INT8(hx.v) : (int8)(0);
        const int8 verdict = hiz_finish_lanes(
            cam, width, height, b->rk0.v, b->rdk.v, b->q0x.v, b->q0y.v, b->q0z.v, b->dqx.v, b->dqy.v,
            b->dqz.v, b->o_x.v, b->o_y.v, b->o_z.v, b->r_x.v, b->r_y.v, b->r_z.v, uh.v, hx.v, hy.v,
            bh.v, fc.v, ssr_gather8(ssr_depth, jh), ssr_gather_half8(ssr_normal, jh),
            ssr_gather_half8(ssr_normal + npix, jh), max_distance, edge_fade, distance_fade, &tl.v,
            &cl.v);
        fs.v = hit0 ? verdict : fs.v;
        for (int k = 0; k < 8; ++k) {
            if (fs.a[k] != SSR_HIT) continue;
            const int i = i0 + k;
            const float t_hit = tl.a[k], conf = cl.a[k];
#if SSR_RESHADE_LANES
            const float3 c = ssr_hit_base(cam, width, height, npix, b->hps[k],
                                          ssr_half_to_float((uint)ssr_material[i]), t_hit, ssr_depth,
                                          ssr_color SSR_MIPS_ARG);
            rh.hit.a[k] = -1;
            rh.j.a[k] = (int)b->hps[k].y * width + (int)b->hps[k].x;
            rh.t.a[k] = t_hit;
            rh.br.a[k] = c.x;
            rh.bg.a[k] = c.y;
            rh.bb.a[k] = c.z;
#else
            const float3 o = (float3)(b->o_x.a[k], b->o_y.a[k], b->o_z.a[k]);
            const float3 r = (float3)(b->r_x.a[k], b->r_y.a[k], b->r_z.a[k]);
            const ushort3 c = ssr_hit_color(cam, width, height, npix, b->hps[k],
                                            ssr_half_to_float((uint)ssr_material[i]), t_hit, ssr_depth,
                                            ssr_color SSR_MIPS_ARG SSR_RESHADE_ARG(o, r));
            cr.a[k] = c.x;
            cg.a[k] = c.y;
            cb.a[k] = c.z;
#endif
            cf.a[k] = ssr_float_to_half(conf);
#if SSR_WRITE_DEBUG
            hx8.a[k] = b->hps[k].x;
            hy8.a[k] = b->hps[k].y;
#endif
        }
#if SSR_RESHADE_LANES
        ssr_reshade8(cam, npix, &rh, b->o_x.v, b->o_y.v, b->o_z.v, b->r_x.v, b->r_y.v, b->r_z.v,
                     lights, n_lights, ssr_f0, light_mask, ssr_normal, ssr_material, &cr, &cg, &cb);
#endif
    }
    SSR_STORE_OUT8(cr.v, cg.v, cb.v, cf.v, fs.v, fsteps.v, hx8.v, hy8.v);
}

/* The segments of a work-item: HIZ_BUNDLES of them, stepped together so that one bundle's
 * arithmetic runs while the other waits on its gathers (a step is a chain of dependent
 * operations, a gather in its middle); on AMD CPUs two as one march of 16 lanes. Without
 * compaction the 8 * HIZ_BUNDLES pixels from x = 8 * HIZ_BUNDLES * id0 of row id1; with it, the
 * listed segments HIZ_BUNDLES * id0 on. */
#ifndef HIZ_BUNDLES /* SsrPass passes the hiz entry's vector_segments (2) */
#define HIZ_BUNDLES 1
#endif
#if HIZ_BUNDLES != 1 && HIZ_BUNDLES != 2
#error "HIZ_BUNDLES is 1 or 2 (three and four measured no faster than two: docs/architecture.md)"
#endif
#ifndef HIZ_WIDE_MARCH /* SsrPass.wide_march_for: 1 on AMD CPUs that step two bundles */
#define HIZ_WIDE_MARCH 0
#endif
#if HIZ_BUNDLES == 2 && HIZ_WIDE_MARCH
/* Two bundles marched as one of 16 lanes (-DHIZ_WIDE_MARCH=1): float16, one 512-bit register a
 * value where two float8 steps take two 256-bit operations each; the cell's gathers through
 * signed indices, which AVX-512 gathers 16 at a time (vgatherdps; the unsigned form of
 * HIZ_CELLS8 takes two 64-bit-index gathers a vector). The same arithmetic, lane for lane, as
 * two hiz_step8 (tests/test_ssr.py, bit for bit). bench.kernel_ab, against two float8 marches:
 * 0.88x the pass on mirror_floor, 0.94x glossy_corridor, 0.89x heavy on a 2-core Zen 5 EPYC
 * (Debian PoCL 3.1); 1.19-1.31x, 1.07x and 1.12x on a 16-core Intel Xeon (PoCL 5.0), so only
 * AMD CPUs get it (docs/architecture.md). */
typedef union {
    int16 v;
    int a[16];
} SsrInt16;
typedef union {
    float16 v;
    float a[16];
} SsrFloat16;
/* Its halves by element, not .lo / .hi: Oclgrind's uninitialised-value plugin (21.10) reports
 * the .hi half of an initialised 16-lane vector as uninitialised (LLVM makes one shuffle of
 * either form). */
SSR_INLINE int ssr_any16(int16 m) {
    const int8 lo = (int8)(m.s0, m.s1, m.s2, m.s3, m.s4, m.s5, m.s6, m.s7);
    const int8 hi = (int8)(m.s8, m.s9, m.sa, m.sb, m.sc, m.sd, m.se, m.sf);
    return ssr_any8(lo | hi);
}
SSR_GENERIC float16 ssr_min(float16 a, float16 b) { return a < b ? a : b; }
SSR_GENERIC float16 ssr_max(float16 a, float16 b) { return a > b ? a : b; }
#define SSR_TO_INT16(v)                                                                       \
    ((int16)((int)(v).s0, (int)(v).s1, (int)(v).s2, (int)(v).s3, (int)(v).s4, (int)(v).s5,    \
             (int)(v).s6, (int)(v).s7, (int)(v).s8, (int)(v).s9, (int)(v).sa, (int)(v).sb,    \
             (int)(v).sc, (int)(v).sd, (int)(v).se, (int)(v).sf))
#define SSR_TO_FLOAT16(v)                                                                     \
    ((float16)((float)(v).s0, (float)(v).s1, (float)(v).s2, (float)(v).s3, (float)(v).s4,    \
               (float)(v).s5, (float)(v).s6, (float)(v).s7, (float)(v).s8, (float)(v).s9,    \
               (float)(v).sa, (float)(v).sb, (float)(v).sc, (float)(v).sd, (float)(v).se,    \
               (float)(v).sf))

/* The march of bundles b[0] and b[1], lanes 0-7 and 8-15 (their constants, state and pixel). */
typedef struct {
    float16 p0x, p0y, dx, dy, k0, dk, idx, idy, eps, u;
    int16 status, steps, level, base, ownx, owny;
    SsrInt16 clip;
} Hiz16March;

#define HIZ_CELLS16(run, base, cy, cw, cx, clo, chi)                                          \
    const int16 j = run ? 2 * (base + cy * cw + cx) : (int16)(0);                             \
    float16 clo = (float16)(ssr_hiz[j.s0], ssr_hiz[j.s1], ssr_hiz[j.s2], ssr_hiz[j.s3],       \
                            ssr_hiz[j.s4], ssr_hiz[j.s5], ssr_hiz[j.s6], ssr_hiz[j.s7],       \
                            ssr_hiz[j.s8], ssr_hiz[j.s9], ssr_hiz[j.sa], ssr_hiz[j.sb],       \
                            ssr_hiz[j.sc], ssr_hiz[j.sd], ssr_hiz[j.se], ssr_hiz[j.sf]);      \
    const int16 j1 = j + 1;                                                                   \
    float16 chi = (float16)(ssr_hiz[j1.s0], ssr_hiz[j1.s1], ssr_hiz[j1.s2], ssr_hiz[j1.s3],   \
                            ssr_hiz[j1.s4], ssr_hiz[j1.s5], ssr_hiz[j1.s6], ssr_hiz[j1.s7],   \
                            ssr_hiz[j1.s8], ssr_hiz[j1.s9], ssr_hiz[j1.sa], ssr_hiz[j1.sb],   \
                            ssr_hiz[j1.sc], ssr_hiz[j1.sd], ssr_hiz[j1.se], ssr_hiz[j1.sf])
#define HIZ_OWN16(m, ix, iy) ((ix == (m)->ownx) & (iy == (m)->owny))

HIZ_DEFINE_STEP(16, Hiz16March, float16, int16, SsrFloat16, SsrInt16, ssr_any16, SSR_TO_INT16,
                SSR_TO_FLOAT16, HIZ_CELLS16, HIZ_OWN16)

/* b[0] and b[1] as one march; m0 / m1: that bundle's set-up found a marching lane (one that
 * did not has only its status: its lanes take the constants of a lane that does not march).
 * Halves go through the lane arrays (vstore8 / vload8), not as (float16)(lo, hi), on which
 * Oclgrind's uninitialised-value plugin (21.10) crashes. */
SSR_INLINE void hiz16_join(Hiz16March *m, const Hiz8Bundle *b, int m0, int m1) {
    const int8 lane = (int8)(0, 1, 2, 3, 4, 5, 6, 7);
    SsrFloat16 f;
    SsrInt16 i;
/* field f_ of the march from two 8-lane values, through the lane array of union arr (f or i) */
#define HIZ16_PUT(f_, arr, v0, v1)                                                            \
    do {                                                                                      \
        vstore8(v0, 0, arr.a);                                                                \
        vstore8(v1, 1, arr.a);                                                                \
        m->f_ = arr.v;                                                                        \
    } while (0)
#define HIZ16_JOIN(f_, arr, idle) HIZ16_PUT(f_, arr, m0 ? b[0].f_ : (idle), m1 ? b[1].f_ : (idle))
    HIZ16_JOIN(p0x, f, (float8)(0.0f));
    HIZ16_JOIN(p0y, f, (float8)(0.0f));
    HIZ16_JOIN(dx, f, (float8)(1.0f));
    HIZ16_JOIN(dy, f, (float8)(1.0f));
    HIZ16_JOIN(k0, f, (float8)(1.0f));
    HIZ16_JOIN(dk, f, (float8)(0.0f));
    HIZ16_JOIN(idx, f, (float8)(1.0f));
    HIZ16_JOIN(idy, f, (float8)(1.0f));
    HIZ16_JOIN(eps, f, (float8)(1.0f));
    HIZ16_JOIN(u, f, (float8)(0.0f));
    HIZ16_JOIN(steps, i, (int8)(0));
    HIZ16_JOIN(level, i, (int8)(0));
    HIZ16_JOIN(base, i, (int8)(0));
    HIZ16_JOIN(clip.v, i, (int8)(0));
    HIZ16_PUT(status, i, b[0].status, b[1].status); /* set by every set-up */
    HIZ16_PUT(ownx, i, (int8)(b[0].x0) + lane, (int8)(b[1].x0) + lane);
    HIZ16_PUT(owny, i, (int8)(b[0].y), (int8)(b[1].y));
#undef HIZ16_JOIN
#undef HIZ16_PUT
}

/* The march's outcome (status, steps) back into the two bundles. */
SSR_INLINE void hiz16_split(const Hiz16March *m, Hiz8Bundle *b) {
    SsrInt16 i;
    i.v = m->status;
    b[0].status = vload8(0, i.a);
    b[1].status = vload8(1, i.a);
    i.v = m->steps;
    b[0].steps = vload8(0, i.a);
    b[1].steps = vload8(1, i.a);
}
#endif

#if SSR_COMPACT
#define HIZ_BUNDLE_ORIGIN(k, x0, y, valid)                                                    \
    const int item_##k = HIZ_BUNDLES * (int)get_global_id(0) + (k);                           \
    const int spr_##k = (width + 7) / 8;                                                      \
    const int seg_##k = item_##k < n_segments ? ssr_segments[item_##k] : -1;                  \
    const int valid = seg_##k >= 0 && seg_##k < spr_##k * height; /* else none of this image */ \
    const int y = valid ? seg_##k / spr_##k : 0, x0 = valid ? (seg_##k - y * spr_##k) * 8 : 0
#else
#define HIZ_BUNDLE_ORIGIN(k, x0, y, valid)                                                    \
    const int x0 = 8 * (HIZ_BUNDLES * (int)get_global_id(0) + (k)), y = get_global_id(1);     \
    const int valid = 1
#endif

#if SSR_WRITE_DEBUG
#define SSR_DEBUG_NAMES , ssr_status, ssr_hit_px, ssr_steps
#else
#define SSR_DEBUG_NAMES
#endif
#if SSR_RESHADE
#define SSR_RESHADE_NAMES , lights, n_lights, ssr_f0, light_mask
#else
#define SSR_RESHADE_NAMES
#endif

__kernel void ssr_hiz8(SSR_KERNEL_ARGS, __global const float *ssr_hiz SSR_RESHADE_ARGS) {
    const int nlev = hiz_level_count(width, height);
    const int cap = min(max_steps, SSR_MAX_STEPS);
    Hiz8Bundle bun[HIZ_BUNDLES];
    int marching = 0;
#define HIZ_SETUP(k)                                                                          \
    do {                                                                                      \
        HIZ_BUNDLE_ORIGIN(k, x0, y, valid);                                                   \
        marching |= hiz8_setup(&bun[k], x0, y, valid, cam, width, height, cap, max_distance,  \
                               roughness_cutoff, start_offset, ssr_depth, ssr_normal,         \
                               ssr_material);                                                 \
    } while (0)
#define HIZ_STEP(W, m, b)                                                                     \
    hiz_step##W(m, b, s, cam, width, height, nlev, thickness, thickness_depth, self_hit,      \
              ssr_hiz, ssr_depth, ssr_normal)
#define HIZ_FINISH(k)                                                                         \
    hiz8_finish(&bun[k], cam, width, height, max_distance, edge_fade, distance_fade, ssr_depth, \
                ssr_normal, ssr_material, ssr_color, ssr SSR_DEBUG_NAMES SSR_MIPS_ARG         \
                SSR_RESHADE_NAMES)
    HIZ_SETUP(0);
#if HIZ_BUNDLES == 2 && HIZ_WIDE_MARCH
    const int marching0 = marching;
    marching = 0;
    HIZ_SETUP(1);
    if (marching0 | marching) { /* both bundles' lanes, 16 at a time */
        Hiz16March m;
        hiz16_join(&m, bun, marching0, marching);
        for (int s = 1; s <= cap; ++s)
            if (!HIZ_STEP(16, &m, bun)) break;
        hiz16_split(&m, bun);
    }
#elif HIZ_BUNDLES == 2
    HIZ_SETUP(1);
    if (marching) {
        for (int s = 1; s <= cap; ++s) {
            const int m0 = HIZ_STEP(8, &bun[0], &bun[0]), m1 = HIZ_STEP(8, &bun[1], &bun[1]);
            if (!(m0 | m1)) break; /* both bundles' steps, then the test */
        }
    }
#else
    if (marching) {
        for (int s = 1; s <= cap; ++s)
            if (!HIZ_STEP(8, &bun[0], &bun[0])) break;
    }
#endif
    HIZ_FINISH(0);
#if HIZ_BUNDLES == 2
    HIZ_FINISH(1);
#endif
#undef HIZ_SETUP
#undef HIZ_STEP
#undef HIZ_FINISH
}

#pragma OPENCL FP_CONTRACT OFF

__kernel void ssr_linear8(SSR_KERNEL_ARGS SSR_RESHADE_ARGS) {
    SSR_SEGMENT_OF_ITEM(x0, y);
    if (x0 >= width || y >= height) return;
    const int npix = width * height;
    const int i0 = y * width + x0;
    const int nl = width - x0 < 8 ? width - x0 : 8; /* lanes in the image */
    const int full = nl == 8;
    const int8 lane = (int8)(0, 1, 2, 3, 4, 5, 6, 7);

    /* ---- setup, 8 pixels at once */
    float8 d;
    uint8 hr, hx, hy;
    SSR_LOAD_SEGMENT8(d, hr, hx, hy);
    const float8 pxc = (float8)((float)x0) + (float8)(0.5f, 1.5f, 2.5f, 3.5f, 4.5f, 5.5f, 6.5f, 7.5f);
    float8 o_x, o_y, o_z, r_x, r_y, r_z;
    SsrFloat8 n_x, n_y, n_z, n_p;
    const int8 act = ssr_setup_lanes(cam, pxc, (float)y + 0.5f, d, ssr_half_to_float(hr),
                                     ssr_half_to_float(hx), ssr_half_to_float(hy),
                                     roughness_cutoff, start_offset, &o_x, &o_y, &o_z, &r_x,
                                     &r_y, &r_z, &n_x.v, &n_y.v, &n_z.v, &n_p.v);
    int4 a4 = act.lo | act.hi;
    int2 a2 = a4.lo | a4.hi;
    if (!(a2.x | a2.y)) { /* every pixel skipped */
        SSR_STORE_NONE8((int8)(SSR_SKIPPED));
        return;
    }

    int capped;
    const int n = ssr_linear_count(max_distance, step_length, max_steps, &capped);
    SsrFloat8 jt;
    jt.v = (float8)(0.0f);
    if (jitter != 0.0f)
        for (int k = 0; k < 8; ++k) jt.a[k] = jitter * ssr_noise(x0 + k, y, seed);
    const float8 jit = jt.v;
    const float near = cam->near_plane, far = cam->far_plane;
    const float sx = SSR_SX(cam), cx = SSR_CX(cam), sy = SSR_SY(cam), cy = SSR_CY(cam);
    const float fw = (float)width, fh = (float)height;
    const int8 xs = (int8)(x0) + lane;
    const float8 tmax = (float8)(max_distance);

    /* ---- the march. Operators only: PoCL 3.0 from PyPI calls builtins (fmin, select, any,
     * convert_int8...) out of line, which cost more than the rest of the step (docs/pocl.md). */
    /* Per lane, only what the verdicts need: active (still marching), the step it stopped at
     * and whether that was a hit; a lane that stopped without a hit left the frustum. */
    int8 active = act, hits = (int8)(0);
    int8 steps = (int8)(n);
    float8 d_prev = -o_z;
    const int8 own = (int8)(i0) + lane; /* the starting pixel: never tested */
    for (int s = 1; s <= n; ++s) {
        a4 = active.lo | active.hi;
        a2 = a4.lo | a4.hi;
        if (!(a2.x | a2.y)) break;
        float8 t = ((float8)((float)s) + jit) * step_length; /* ssr_linear_t */
        t = t < tmax ? t : tmax;
        float8 qx = o_x + r_x * t, qy = o_y + r_y * t, dq = -(o_z + r_z * t);
        float8 inv = 1.0f / dq;
        float8 px = qx * inv * sx + cx, py = cy - qy * inv * sy; /* ssr_project */
        int8 inside = (dq >= near) & (dq <= far) & (px >= 0.0f) & (px < fw) & (py >= 0.0f) & (py < fh);
        int8 leave = active & ~inside;
        active &= inside;
        /* the depth under each lane (lanes that are done read pixel 0). Measured: clamping the
         * pixel instead, so that the load need not wait for the inside test, was slower */
        float8 gx = active ? px : 0.0f, gy = active ? py : 0.0f;
        const int8 ix = SSR_TO_INT8(gx), iy = SSR_TO_INT8(gy);
        int8 j = iy * width + ix;
        float8 db = ssr_gather8(ssr_depth, j);
        float8 zmax = d_prev > dq ? d_prev : dq, zmin = d_prev > dq ? dq : d_prev;
        int8 hit = active & (j != own) /* not the starting pixel */ & (zmax >= db) &
                   (zmin <= db + (thickness + thickness_depth * db));
        a4 = hit.lo | hit.hi;
        a2 = a4.lo | a4.hi;
        if (a2.x | a2.y) { /* candidates: the self-hit test, lane by lane (rare) */
            SsrInt8 h8, ix8, iy8;
            SsrFloat8 db8;
            h8.v = hit; ix8.v = ix; iy8.v = iy; db8.v = db;
            for (int k = 0; k < 8; ++k)
                if (h8.a[k] && ssr_self_hit(cam, (float4)(n_x.a[k], n_y.a[k], n_z.a[k], n_p.a[k]),
                                            ix8.a[k], iy8.a[k], db8.a[k], self_hit))
                    h8.a[k] = 0;
            hit = h8.v;
        }
        int8 stop = leave | hit;
        steps = stop ? (int8)(s) : steps;
        hits |= hit;
        active &= ~hit;
        d_prev = dq;
    }
    int8 status = (int8)(capped ? SSR_STEP_CAP : SSR_MAX_DISTANCE);
    status = act & ~active ? (int8)(SSR_OFFSCREEN) : status; /* stopped, not by the end */
    status = hits ? (int8)(SSR_HIT) : status;
    status = act ? status : (int8)(SSR_SKIPPED);
    steps = act ? steps : (int8)(0);

    /* ---- hits, lane by lane: refinement, verdict, confidence, colour */
    SsrInt8 st, sp;
    st.v = status;
    sp.v = steps;
    SsrHalf8 cr, cg, cb, cf;
    cr.v = cg.v = cb.v = cf.v = (ushort8)(0);
#if SSR_WRITE_DEBUG
    SsrFloat8 hx8, hy8;
    hx8.v = hy8.v = (float8)(-1.0f);
#endif
    int8 is_hit = status == (int8)(SSR_HIT);
    a4 = is_hit.lo | is_hit.hi;
    a2 = a4.lo | a4.hi;
    if (a2.x | a2.y) {
        SsrFloat8 uox, uoy, uoz, urx, ury, urz;
        uox.v = o_x; uoy.v = o_y; uoz.v = o_z;
        urx.v = r_x; ury.v = r_y; urz.v = r_z;
        for (int k = 0; k < 8; ++k) {
            if (st.a[k] != SSR_HIT) continue;
            const int x = x0 + k, s = sp.a[k];
            const float3 o = (float3)(uox.a[k], uoy.a[k], uoz.a[k]);
            const float3 r = (float3)(urx.a[k], ury.a[k], urz.a[k]);
            float t_hit = ssr_linear_t(s, jt.a[k], step_length, max_distance);
            float t_prev = s > 1 ? ssr_linear_t(s - 1, jt.a[k], step_length, max_distance) : 0.0f;
            float2 hp = ssr_project(cam, o + r * t_hit);
            const float4 plane = (float4)(n_x.a[k], n_y.a[k], n_z.a[k], n_p.a[k]);
            int stat = ssr_linear_finish(cam, width, height, npix, x, y, o, r, plane, self_hit,
                                         t_prev, &t_hit, &hp, refine_steps, ssr_depth, ssr_normal);
            st.a[k] = stat;
            if (stat != SSR_HIT) continue;
            float conf = ssr_confidence(hp, width, height, t_hit, max_distance, edge_fade, distance_fade);
            ushort3 c = ssr_hit_color(cam, width, height, npix, hp,
                                      ssr_half_to_float((uint)ssr_material[i0 + k]), t_hit,
                                      ssr_depth, ssr_color SSR_MIPS_ARG SSR_RESHADE_ARG(o, r));
            cr.a[k] = c.x;
            cg.a[k] = c.y;
            cb.a[k] = c.z;
            cf.a[k] = ssr_float_to_half(conf);
#if SSR_WRITE_DEBUG
            hx8.a[k] = hp.x;
            hy8.a[k] = hp.y;
#endif
        }
    }
    SSR_STORE_OUT8(cr.v, cg.v, cb.v, cf.v, st.v, sp.v, hx8.v, hy8.v);
}
