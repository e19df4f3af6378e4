/* ssr.cl: the screen-space reflection ray march, run on the SSR device.
 *
 * Three kernels with one argument list (ssr_linear8 is ssr_linear over 8 pixels of a row per
 * work-item, float8 lanes in the march loop, bit for bit the same results; the default):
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
 * binary search between the last two samples; samples in the starting pixel are not tested and
 * the origin is pushed `start_offset` metres along the normal (self-intersection); a hit is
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
 * The numpy mirror of both marches is ssr_cl/ssr_reference.py: keep the two in step.
 */
#include "common.h"

#ifndef SSR_WRITE_DEBUG
#define SSR_WRITE_DEBUG 0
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

/* A per-pixel value in [0, 1) for the jitter (integer hash, mirrored exactly in numpy). */
inline float ssr_hash01(int x, int y) {
    uint h = ((uint)x * 0x8da6b343u) ^ ((uint)y * 0xd8163841u);
    h ^= h >> 16;
    h *= 0x7feb352du;
    h ^= h >> 15;
    h *= 0x846ca68bu;
    h ^= h >> 16;
    return (float)(h >> 8) * (1.0f / 16777216.0f);
}

inline float ssr_half_safe(float v) {
    return isnan(v) ? 0.0f : fmin(fmax(v, -SSR_HALF_MAX), SSR_HALF_MAX);
}

inline int ssr_on_screen(float2 px, int width, int height) {
    return px.x >= 0.0f && px.x < (float)width && px.y >= 0.0f && px.y < (float)height;
}

inline float ssr_smoothstep01(float v) {
    v = clamp(v, 0.0f, 1.0f);
    return v * v * (3.0f - 2.0f * v);
}

/* Per-pixel start: 0 when the pixel is skipped, else 1 with the view-space origin (pushed
 * start_offset along the normal) and the unit reflected direction. */
inline int ssr_setup(__constant const Camera *cam, int x, int y, int i, int npix,
                     __global const float *depth, __global const half *nrm,
                     __global const half *mat, float roughness_cutoff, float start_offset,
                     float3 *o, float3 *r) {
    float d = depth[i];
    if (!(d > 0.0f && d < INFINITY)) return 0; /* background, NaN */
    float rough = vload_half(i, mat);
    if (!(rough <= roughness_cutoff)) return 0; /* rough or NaN */
    float2 e = (float2)(vload_half(i, nrm), vload_half(npix + i, nrm));
    if (!(fabs(e.x) <= 1.0f && fabs(e.y) <= 1.0f)) return 0; /* not an octahedral code */
    float3 n = mat4_dir(cam->world_to_view, oct_decode(e));
    float3 p = reconstruct_view_pos(cam, x, y, d);
    float3 v = p * rsqrt(dot(p, p)); /* |p| >= d > 0 */
    float ndv = dot(n, v);
    if (!(ndv < 0.0f)) return 0; /* the normal faces away from the viewer */
    float3 rr = v - 2.0f * ndv * n;
    *r = rr * rsqrt(dot(rr, rr));
    *o = p + n * start_offset;
    return 1;
}

/* The verdict on a candidate hit at continuous pixel hp (on screen). */
inline int ssr_accept(__constant const Camera *cam, int width, int npix, float2 hp,
                      __global const float *depth, __global const half *nrm, float3 r) {
    int j = (int)hp.y * width + (int)hp.x;
    float dh = depth[j];
    if (!(dh > 0.0f && dh < INFINITY)) return SSR_REJECTED; /* background */
    float2 e = (float2)(vload_half(j, nrm), vload_half(npix + j, nrm));
    if (!(fabs(e.x) <= 1.0f && fabs(e.y) <= 1.0f)) return SSR_REJECTED;
    float3 n = mat4_dir(cam->world_to_view, oct_decode(e));
    if (dot(n, r) > 0.0f) return SSR_BACKFACE;
    return SSR_HIT;
}

inline float ssr_confidence(float2 hp, int width, int height, float t, float max_distance,
                            float edge_fade, float distance_fade) {
    float edge = 1.0f;
    if (edge_fade > 0.0f) {
        float u = hp.x / (float)width, v = hp.y / (float)height;
        float m = fmin(fmin(u, 1.0f - u), fmin(v, 1.0f - v));
        edge = ssr_smoothstep01(m / edge_fade);
    }
    float dist = 1.0f;
    float rel = 1.0f - t / max_distance; /* max_distance may be +inf: rel = 1 */
    if (distance_fade > 0.0f) dist = ssr_smoothstep01(rel / distance_fade);
    else dist = rel >= 0.0f ? 1.0f : 0.0f;
    float c = edge * dist;
    return c >= 0.0f ? fmin(c, 1.0f) : 0.0f; /* NaN -> 0 */
}

/* 1 when the point at view-space q (in the frustum) lies behind the buffer at its pixel,
 * 0 in front or in the starting pixel (x0, y0), which is never tested, -1 off screen. */
inline int ssr_behind(__constant const Camera *cam, int width, int height,
                      __global const float *depth, float3 q, int x0, int y0) {
    float2 px = view_to_pixel(cam, q);
    if (!ssr_on_screen(px, width, height)) return -1;
    int ix = (int)px.x, iy = (int)px.y;
    if (ix == x0 && iy == y0) return 0;
    return -q.z >= depth[iy * width + ix] ? 1 : 0;
}

/* Linear march, after a hit between t_prev and *t_hit: binary refinement when the two samples
 * straddle the buffer, then the verdict. Updates *hp and *t_hit; returns the status. */
inline int ssr_linear_finish(__constant const Camera *cam, int width, int height, int npix,
                             int x, int y, float3 o, float3 r, float t_prev, float *t_hit,
                             float2 *hp, int refine_steps, __global const float *depth,
                             __global const half *nrm) {
    float lo = t_prev, hi = *t_hit;
    int s_hi = ssr_behind(cam, width, height, depth, o + r * hi, x, y);
    int s_lo = ssr_behind(cam, width, height, depth, o + r * lo, x, y);
    if (s_lo >= 0 && s_hi >= 0 && s_lo != s_hi) {
        int nref = clamp(refine_steps, 0, SSR_MAX_REFINE);
        for (int k = 0; k < nref; ++k) {
            float mid = 0.5f * (lo + hi);
            if (ssr_behind(cam, width, height, depth, o + r * mid, x, y) == s_hi) hi = mid;
            else lo = mid;
        }
        float2 rp = view_to_pixel(cam, o + r * hi);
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
        const int refine_steps, const float start_offset,                                     \
        __global const float *ssr_depth, __global const ushort *ssr_normal,                   \
        __global const ushort *ssr_material, __global const ushort *ssr_color,                \
        __global ushort *ssr SSR_DEBUG_ARGS

#if SSR_WRITE_DEBUG
#define SSR_DEBUG_ARGS , __global int *ssr_status, __global float *ssr_hit_px, __global int *ssr_steps
#else
#define SSR_DEBUG_ARGS
#endif

/* Writes the outputs of pixel i; colour from the hit pixel when status is a hit. */
inline void ssr_write(int i, int npix, int width, int status, float2 hp, float conf, int steps,
                      __global const half *col, __global ushort *ssr
#if SSR_WRITE_DEBUG
                      , __global int *ssr_status, __global float *ssr_hit_px, __global int *ssr_steps
#endif
) {
    float3 c = (float3)(0.0f);
    if (status == SSR_HIT) {
        int j = (int)hp.y * width + (int)hp.x;
        c = (float3)(vload_half(j, col), vload_half(npix + j, col), vload_half(2 * npix + j, col));
    } else {
        conf = 0.0f;
    }
    __global half *out = (__global half *)ssr;
    vstore_half_rte(ssr_half_safe(c.x), i, out);
    vstore_half_rte(ssr_half_safe(c.y), npix + i, out);
    vstore_half_rte(ssr_half_safe(c.z), 2 * npix + i, out);
    vstore_half_rte(conf, 3 * npix + i, out);
#if SSR_WRITE_DEBUG
    ssr_status[i] = status;
    int hit = status == SSR_HIT;
    ssr_hit_px[i] = hit ? hp.x : -1.0f;
    ssr_hit_px[npix + i] = hit ? hp.y : -1.0f;
    ssr_steps[i] = steps;
#endif
}

#if SSR_WRITE_DEBUG
#define SSR_WRITE(status, hp, conf, steps) \
    ssr_write(i, npix, width, status, hp, conf, steps, col, ssr, ssr_status, ssr_hit_px, ssr_steps)
#else
#define SSR_WRITE(status, hp, conf, steps) ssr_write(i, npix, width, status, hp, conf, steps, col, ssr)
#endif

__kernel void ssr_linear(SSR_KERNEL_ARGS) {
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= width || y >= height) return;
    const int npix = width * height;
    const int i = y * width + x;
    __global const half *nrm = (__global const half *)ssr_normal;
    __global const half *mat = (__global const half *)ssr_material;
    __global const half *col = (__global const half *)ssr_color;
    const float near = cam->near_plane, far = cam->far_plane;

    float3 o, r;
    if (!ssr_setup(cam, x, y, i, npix, ssr_depth, nrm, mat, roughness_cutoff, start_offset, &o, &r)) {
        SSR_WRITE(SSR_SKIPPED, (float2)(-1.0f), 0.0f, 0);
        return;
    }

    /* n = min(ceil(max_distance / step_length), max_steps), in float: the ratio may be huge */
    const int cap = min(max_steps, SSR_MAX_STEPS);
    const float n_dist = ceil(max_distance / step_length);
    const int capped = !(n_dist <= (float)cap);
    const int n = capped ? cap : (int)n_dist;
    const float jit = jitter * ssr_hash01(x, y);

    int status = capped ? SSR_STEP_CAP : SSR_MAX_DISTANCE;
    int steps = n;
    float t_prev = 0.0f, d_prev = -o.z, t_hit = 0.0f;
    float2 hp = (float2)(-1.0f);
    for (int s = 1; s <= n; ++s) {
        float t = fmin(((float)s + jit) * step_length, max_distance);
        float3 q = o + r * t;
        float dq = -q.z;
        if (!(dq >= near && dq <= far)) { status = SSR_OFFSCREEN; steps = s; break; }
        float2 px = view_to_pixel(cam, q);
        if (!ssr_on_screen(px, width, height)) { status = SSR_OFFSCREEN; steps = s; break; }
        int ix = (int)px.x, iy = (int)px.y;
        if (ix != x || iy != y) {
            float db = ssr_depth[iy * width + ix];
            if (fmax(d_prev, dq) >= db && fmin(d_prev, dq) <= db + thickness) {
                status = SSR_HIT; steps = s; t_hit = t; hp = px;
                break;
            }
        }
        t_prev = t;
        d_prev = dq;
    }

    if (status == SSR_HIT)
        status = ssr_linear_finish(cam, width, height, npix, x, y, o, r, t_prev, &t_hit, &hp,
                                   refine_steps, ssr_depth, nrm);
    float conf = status == SSR_HIT
                     ? ssr_confidence(hp, width, height, t_hit, max_distance, edge_fade, distance_fade)
                     : 0.0f;
    SSR_WRITE(status, hp, conf, steps);
}

__kernel void ssr_dda(SSR_KERNEL_ARGS) {
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= width || y >= height) return;
    const int npix = width * height;
    const int i = y * width + x;
    __global const half *nrm = (__global const half *)ssr_normal;
    __global const half *mat = (__global const half *)ssr_material;
    __global const half *col = (__global const half *)ssr_color;
    const float near = cam->near_plane, far = cam->far_plane;

    float3 o, r;
    if (!ssr_setup(cam, x, y, i, npix, ssr_depth, nrm, mat, roughness_cutoff, start_offset, &o, &r)) {
        SSR_WRITE(SSR_SKIPPED, (float2)(-1.0f), 0.0f, 0);
        return;
    }
    const float d0 = -o.z;
    if (!(d0 >= near && d0 <= far)) { /* the start offset left the frustum */
        SSR_WRITE(SSR_OFFSCREEN, (float2)(-1.0f), 0.0f, 0);
        return;
    }

    /* Ray length: max_distance, clipped to the near and far planes and to the frustum's reach
     * (no point of the frustum is farther than far * |corner ray| from the camera). */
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
    float k0 = 1.0f / d0, k1 = 1.0f / fmax(-e.z, near);
    float2 p0 = view_to_pixel(cam, o), p1 = view_to_pixel(cam, e);
    float2 delta = p1 - p0;
    if (dot(delta, delta) < 1e-4f) { /* degenerate screen ray: cover at least 0.01 px */
        p1 += (float2)(0.01f);
        delta = p1 - p0;
    }
    const float len = fmax(fabs(delta.x), fabs(delta.y)); /* pixels along the major axis */
    const float inv_len = 1.0f / len;
    const float3 q0 = o * k0, dq = e * k1 - q0;
    const float dk = k1 - k0;
    const float jit = jitter * ssr_hash01(x, y);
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
            if (fmax(za, zb) >= db && fmin(za, zb) <= db + thickness) {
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
              : (1.0f / (k0 + dk * (uu)) >= ssr_depth[(int)pp.y * width + (int)pp.x]);     \
    }
        int s_hi, s_lo;
        DDA_STATE(hi, s_hi);
        DDA_STATE(lo, s_lo);
        if (s_lo >= 0 && s_hi >= 0 && s_lo != s_hi) {
            int nref = clamp(refine_steps, 0, SSR_MAX_REFINE);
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
        status = ssr_accept(cam, width, npix, hp, ssr_depth, nrm, r);
    }
    float conf = status == SSR_HIT
                     ? ssr_confidence(hp, width, height, t_hit, max_distance, edge_fade, distance_fade)
                     : 0.0f;
    SSR_WRITE(status, hp, conf, steps);
}

/* ssr_linear8: ssr_linear with the march loop written over 8 pixels of a row per work-item
 * (float8 lanes), because PoCL does not vectorise a loop across work-items (DESIGN.md). The
 * per-pixel setup, the refinement and the verdict are the scalar code above, lane by lane;
 * the results are those of ssr_linear. Global size: (ceil(width / 8), height). */
__kernel void ssr_linear8(SSR_KERNEL_ARGS) {
    const int xg = get_global_id(0), y = get_global_id(1);
    const int x0 = xg * 8;
    if (x0 >= width || y >= height) return;
    const int npix = width * height;
    __global const half *nrm = (__global const half *)ssr_normal;
    __global const half *mat = (__global const half *)ssr_material;
    __global const half *col = (__global const half *)ssr_color;
    const float near = cam->near_plane, far = cam->far_plane;

    float ox[8], oy[8], oz[8], rx[8], ry[8], rz[8], jt[8];
    int act[8];
    for (int k = 0; k < 8; ++k) {
        float3 o = (float3)(0.0f, 0.0f, -1.0f), r = (float3)(0.0f, 0.0f, -1.0f);
        int x = x0 + k;
        act[k] = x < width ? -ssr_setup(cam, x, y, y * width + x, npix, ssr_depth, nrm, mat,
                                        roughness_cutoff, start_offset, &o, &r)
                           : 0;
        if (!act[k]) { o = (float3)(0.0f, 0.0f, -1.0f); r = (float3)(0.0f, 0.0f, -1.0f); }
        ox[k] = o.x; oy[k] = o.y; oz[k] = o.z;
        rx[k] = r.x; ry[k] = r.y; rz[k] = r.z;
        jt[k] = jitter * ssr_hash01(x, y);
    }
    const float8 o_x = vload8(0, ox), o_y = vload8(0, oy), o_z = vload8(0, oz);
    const float8 r_x = vload8(0, rx), r_y = vload8(0, ry), r_z = vload8(0, rz);
    const float8 jit = vload8(0, jt);
    const int8 xs = (int8)(x0) + (int8)(0, 1, 2, 3, 4, 5, 6, 7);
    int8 active = vload8(0, act);

    const int cap = min(max_steps, SSR_MAX_STEPS);
    const float n_dist = ceil(max_distance / step_length);
    const int capped = !(n_dist <= (float)cap);
    const int n = capped ? cap : (int)n_dist;
    /* projection constants of view_to_pixel */
    const float ta = cam->tan_half_fov_y * cam->aspect, tt = cam->tan_half_fov_y;
    const float cw = cam->width, ch = cam->height;
    const float fw = (float)width, fh = (float)height;

    int8 status = (int8)(capped ? SSR_STEP_CAP : SSR_MAX_DISTANCE);
    int8 steps = (int8)(n);
    float8 t_prev = (float8)(0.0f), d_prev = -o_z, t_hit = (float8)(0.0f);
    float8 hpx = (float8)(-1.0f), hpy = (float8)(-1.0f);
    /* Operators only in this loop: PoCL 3.0 from PyPI calls builtins (fmin, select, any,
     * convert_int8...) out of line, which cost more than the rest of the step (DESIGN.md). */
    const float8 xlo = convert_float8(xs), xhi = xlo + 1.0f;
    const float ylo = (float)y, yhi = ylo + 1.0f;
    const float8 tmax = (float8)(max_distance);
    for (int s = 1; s <= n; ++s) {
        int4 a4 = active.lo | active.hi;
        int2 a2 = a4.lo | a4.hi;
        if (!(a2.x | a2.y)) break;
        float8 t = ((float8)((float)s) + jit) * step_length;
        t = t < tmax ? t : tmax;
        float8 qx = o_x + r_x * t, qy = o_y + r_y * t, dq = -(o_z + r_z * t);
        float8 inv = 1.0f / dq;
        /* the operations of view_to_pixel, so that lanes match ssr_linear bit for bit */
        float8 px = (qx * inv / ta + 1.0f) * 0.5f * cw, py = (1.0f - qy * inv / tt) * 0.5f * ch;
        int8 inside = (dq >= near) & (dq <= far) & (px >= 0.0f) & (px < fw) & (py >= 0.0f) & (py < fh);
        int8 leave = active & ~inside;
        status = leave ? (int8)(SSR_OFFSCREEN) : status;
        steps = leave ? (int8)(s) : steps;
        active &= inside;
        /* gather the depth under each lane (lanes that are done read pixel 0) */
        float8 gx = active ? px : 0.0f, gy = active ? py : 0.0f;
        float8 db = (float8)(
            ssr_depth[(int)gy.s0 * width + (int)gx.s0], ssr_depth[(int)gy.s1 * width + (int)gx.s1],
            ssr_depth[(int)gy.s2 * width + (int)gx.s2], ssr_depth[(int)gy.s3 * width + (int)gx.s3],
            ssr_depth[(int)gy.s4 * width + (int)gx.s4], ssr_depth[(int)gy.s5 * width + (int)gx.s5],
            ssr_depth[(int)gy.s6 * width + (int)gx.s6], ssr_depth[(int)gy.s7 * width + (int)gx.s7]);
        int8 in_origin = (px >= xlo) & (px < xhi) & (py >= ylo) & (py < yhi);
        float8 zmax = d_prev > dq ? d_prev : dq, zmin = d_prev > dq ? dq : d_prev;
        int8 hit = active & ~in_origin & (zmax >= db) & (zmin <= db + thickness);
        status = hit ? (int8)(SSR_HIT) : status;
        steps = hit ? (int8)(s) : steps;
        t_hit = hit ? t : t_hit;
        hpx = hit ? px : hpx;
        hpy = hit ? py : hpy;
        active &= ~hit;
        t_prev = active ? t : t_prev;
        d_prev = active ? dq : d_prev;
    }

    int st[8], sp[8];
    float tp[8], th[8], hx[8], hy[8];
    vstore8(status, 0, st); vstore8(steps, 0, sp);
    vstore8(t_prev, 0, tp); vstore8(t_hit, 0, th);
    vstore8(hpx, 0, hx); vstore8(hpy, 0, hy);
    for (int k = 0; k < 8; ++k) {
        const int x = x0 + k;
        if (x >= width) break;
        const int i = y * width + x;
        int stat = act[k] ? st[k] : SSR_SKIPPED;
        int nsteps = act[k] ? sp[k] : 0;
        float2 hp = (float2)(hx[k], hy[k]);
        float thit = th[k];
        float3 o = (float3)(ox[k], oy[k], oz[k]), r = (float3)(rx[k], ry[k], rz[k]);
        if (stat == SSR_HIT)
            stat = ssr_linear_finish(cam, width, height, npix, x, y, o, r, tp[k], &thit, &hp,
                                     refine_steps, ssr_depth, nrm);
        float conf = stat == SSR_HIT
                         ? ssr_confidence(hp, width, height, thit, max_distance, edge_fade, distance_fade)
                         : 0.0f;
        SSR_WRITE(stat, hp, conf, nsteps);
    }
}
