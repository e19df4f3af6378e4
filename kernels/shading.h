/* shading.h: the metallic-roughness BRDF and the light loop shared by the lighting pass
 * (kernels/lighting.cl) and the ray-traced reference (kernels/reference.cl).
 * ssr_cl/shading_reference.py is an independent numpy version of every function here.
 *
 * BRDF (all vectors unit, world space; n the normal, v towards the viewer, l towards the light,
 * h = normalize(v + l)):
 *   f(v, l) = f_diffuse + f_specular
 *   f_diffuse  = base_color * (1 - metalness) / pi          Lambert. NOT multiplied by (1 - F):
 *                                                           Filament's convention, and the same
 *                                                           diffuse albedo the ambient term uses.
 *   f_specular = D(n.h) * V(n.v, n.l) * F(v.h)
 *   D = GGX / Trowbridge-Reitz, alpha = roughness^2:
 *       D = alpha^2 / (pi * ((n.h)^2 (alpha^2 - 1) + 1)^2)
 *     the denominator is evaluated as (1 - n.h)(1 + n.h) + (n.h)^2 alpha^2, which is >= 0 for
 *     n.h <= 1 and does not cancel near n.h = 1. Roughness is clamped to >= SHADING_MIN_ROUGHNESS
 *     (0.02, alpha >= 4e-4): a perfect mirror would turn a point light into a delta lobe
 *     (D -> infinity on one direction, 0 elsewhere); at 0.02 the peak D = 1/(pi alpha^2) ~ 2e6
 *     stays finite in float. Mirror reflections of the scene come from SSR / the merge pass,
 *     not from this term.
 *   V = Smith height-correlated visibility (Heitz 2014, eq. 99; Filament's V_SmithGGXCorrelated):
 *       V = 0.5 / (n.l sqrt((n.v)^2 (1 - alpha^2) + alpha^2) + n.v sqrt((n.l)^2 (1 - alpha^2) + alpha^2))
 *     (V = G2 / (4 n.l n.v)), denominator clamped to >= 1e-8.
 *   F = Schlick with f0 = mix(0.04, base_color, metalness) (common.h).
 *
 * Lights (packed by ssr_cl.passes.lighting.pack_lights, LIGHT_FLOATS = 16 floats a light):
 *   [0] type: 0 point (and spot), 1 directional      [1..3] position (point, spot)
 *   [4..6] direction, unit, pointing from the light (directional; the axis of a spot; 0 for
 *          a point light)
 *   [7..9] radiance scale = colour * intensity: radiant intensity (W/sr) of a point light,
 *          irradiance at normal incidence (W/m^2) of a directional light
 *   [10] shadows: 1 casts shadow rays
 *   [11] spot angle scale s, [12] spot angle offset o (0 and 1 for point and directional
 *        lights)      [13..15] unused (0)
 *   Point light: E = I / d^2 with d the distance to the light. Directional: E = I.
 *   Spot (KHR_lights_punctual): E = I / d^2 * a^2, a = clamp(cd s + o, 0, 1), cd the cosine
 *   between the axis and the direction from the light, s = 1 / max(1e-3, cos inner - cos
 *   outer), o = -cos outer * s: full inside the inner cone, none outside the outer one.
 *   Outgoing radiance: Lo = sum_lights f(v, l) * E * visibility * max(n.l, 0)
 *                         + env_color * base_color * (1 - metalness) * occlusion   (ambient)
 *   Occlusion (orm.r) only scales the ambient term (glTF: it is indirect-light occlusion).
 *   The specular part of the environment is added by the merge pass (F * occlusion * env/SSR).
 *
 * The light loop has no branch on the light type (point and directional are blended with the
 * type as a 0/1 weight); building with -DN_LIGHTS=<count> makes its trip count a constant,
 * which is unrolled.
 *
 * Shadows: only compiled when -DHAS_SHADOWS=1. For a light with shadows = 1 and n.l > 0, an
 * any-hit ray goes from the point, offset along the normal by SHADOW_BIAS * (1 + max|p|), to
 * the light (point lights: stops 0.1% short of it) or to infinity (directional).
 *
 * Two-sided: the G-buffer normal is as the mesh orients it, so a back face (n.v < 0) is shaded
 * with -n, as the intersection is two-sided. A zero or non-finite normal shades as +Y; inputs
 * are clamped to [0, 1] (which also maps NaN to 0); the result of shade_point is finite and
 * >= 0 for finite lights and environment.
 *
 * Lanes: the maths is written once over `sfloat` / `sint`, which are float / int by default
 * and float8 / int8 with -DSHADE_LANES=8: the lighting pass then shades 8 pixels of a row per
 * work-item with explicit vectors (PoCL, CPU devices). Why: PoCL vectorises scalar code across
 * work-items only when nothing in the body is a vector already, and its pipeline runs LLVM's
 * SLP vectoriser first, which bundles the isomorphic RGB and per-light arithmetic of a shading
 * kernel into <2 x float> pieces, after which the work-item loop stays scalar (measured: 20
 * Mpix/s with one light). Explicit float8 does not depend on either vectoriser. Selects are bit
 * operations (sh_sel), clamps are comparisons, and square roots use sh_rsqrt, a bit-level
 * estimate with two Newton steps (relative error < 5e-6) in plain arithmetic: PoCL 3.0 from
 * PyPI calls sqrt, rsqrt, fmax, clamp, select ... out of line. With shadows, SHADE_LANES = 8
 * traces a point light's 8 shadow rays as one packet from the light (shadow_blocked).
 *
 * Per light the BRDF costs 3 sh_rsqrt and one division (the view part of V is per pixel): D and V are fused into one quotient,
 * and the half vector is never normalised: with H = v + l, (n.h)^2 = (n.H)^2 / H.H and
 * 1 - (n.h)^2 = |n x H|^2 / H.H (no cancellation near the peak), so
 * D * V = 0.5 alpha^2 (H.H)^2 / (pi q^2 (g_v + g_l)) with q = |n x H|^2 + (n.H)^2 alpha^2, and
 * v.h = (1 + v.l) / sqrt(H.H). ggx_d and smith_ggx_correlated_v are the plain definitions
 * (scalar builds), used by the tests.
 */
#ifndef SSR_CL_SHADING_H
#define SSR_CL_SHADING_H

#include "common.h"
#include "bvh.h"

#ifndef HAS_SHADOWS
#define HAS_SHADOWS 0
#endif
#ifndef SHADE_LANES
#define SHADE_LANES 1
#endif

#define SHADING_PI 3.14159265358979323846f
#define SHADING_INV_PI 0.31830988618379067154f
#define SHADING_MIN_ROUGHNESS 0.02f
#define SHADOW_BIAS 1e-4f
#define LIGHT_FLOATS 16
#define SHADING_MAX_FLOAT 3.0e38f

/* -DLIGHT_TABLE=<12 * N_LIGHTS float literals> bakes the packed lights into the program (the
 * host does so for up to 16 lights): the loop is then unrolled over constants, types and
 * values fold, and nothing is loaded per pixel (measured 3x faster with one light on PoCL
 * than the same table read from a buffer). Otherwise the `lights` buffer is read. */
#if defined(LIGHT_TABLE) && defined(N_LIGHTS)
__constant float SHADING_LIGHT_TABLE[LIGHT_FLOATS * N_LIGHTS + 1] = {LIGHT_TABLE, 0.0f};
#define LIGHT_AT(lights, k, j) SHADING_LIGHT_TABLE[LIGHT_FLOATS * (k) + (j)]
#else
#define LIGHT_AT(lights, k, j) (lights)[LIGHT_FLOATS * (k) + (j)]
#endif

/* Everything is force-inlined: a call left in the body stops PoCL's vectoriser. A build may
 * define SH_INLINE itself: tests/oclgrind_run.py builds with -DSH_INLINE=inline at
 * -cl-opt-disable, where Oclgrind 21.10 cannot run force-inlined calls (the inliner leaves
 * llvm.experimental.noalias.scope.decl, which it does not implement). */
#ifndef SH_INLINE
#if defined(__clang__) || defined(__GNUC__)
#define SH_INLINE inline __attribute__((always_inline))
#else
#define SH_INLINE inline
#endif
#endif

#if SHADE_LANES == 1
typedef float sfloat;
typedef int sint; /* comparisons give 1 / 0 */
#define SH_AS_FLOAT as_float
#define SH_AS_INT as_int
SH_INLINE sfloat sh_sel(sint c, sfloat a, sfloat b) { return c ? a : b; }
#elif SHADE_LANES == 8
typedef float8 sfloat;
typedef int8 sint; /* comparisons give -1 / 0 per lane */
#define SH_AS_FLOAT as_float8
#define SH_AS_INT as_int8
SH_INLINE sfloat sh_sel(sint c, sfloat a, sfloat b) {
    return as_float8((as_int8(a) & c) | (as_int8(b) & ~c));
}
#else
#error "SHADE_LANES must be 1 or 8"
#endif

/* ---- 3-vectors of sfloat ------------------------------------------------------------------ */
typedef struct {
    sfloat x, y, z;
} Vec3;

SH_INLINE Vec3 v3(sfloat x, sfloat y, sfloat z) { Vec3 r = {x, y, z}; return r; }
SH_INLINE Vec3 v3s(sfloat s) { Vec3 r = {s, s, s}; return r; }
SH_INLINE Vec3 v3_add(Vec3 a, Vec3 b) { return v3(a.x + b.x, a.y + b.y, a.z + b.z); }
SH_INLINE Vec3 v3_sub(Vec3 a, Vec3 b) { return v3(a.x - b.x, a.y - b.y, a.z - b.z); }
SH_INLINE Vec3 v3_mul(Vec3 a, Vec3 b) { return v3(a.x * b.x, a.y * b.y, a.z * b.z); }
SH_INLINE Vec3 v3_scale(Vec3 a, sfloat s) { return v3(a.x * s, a.y * s, a.z * s); }
SH_INLINE Vec3 v3_neg(Vec3 a) { return v3(-a.x, -a.y, -a.z); }
SH_INLINE sfloat v3_dot(Vec3 a, Vec3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
SH_INLINE Vec3 v3_cross(Vec3 a, Vec3 b) {
    return v3(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
}
SH_INLINE Vec3 v3_select(sint c, Vec3 a, Vec3 b) {
    return v3(sh_sel(c, a.x, b.x), sh_sel(c, a.y, b.y), sh_sel(c, a.z, b.z));
}

/* 1/sqrt(x) for finite x > 0 (x = 0 gives a large finite value, so x * sh_rsqrt(x) = 0):
 * the classic bit-level estimate (constant 0x5f375a86, error < 0.18%) refined by two Newton
 * steps; relative error < 5e-6 (one more step would give ~1e-7 at 30% more cost; 5e-6 moves
 * a colour by far less than an 8-bit or half-float step). Plain arithmetic: it vectorises. */
SH_INLINE sfloat sh_rsqrt(sfloat x) {
    sfloat y = SH_AS_FLOAT(0x5f375a86 - (SH_AS_INT(x) >> 1));
    sfloat hx = 0.5f * x;
    y = y * (1.5f - hx * y * y);
    y = y * (1.5f - hx * y * y);
    return y;
}

SH_INLINE sfloat sh_sqrt(sfloat x) { return sh_sel(x > 0.0f, x * sh_rsqrt(x), (sfloat)(0.0f)); }

/* x clamped to [0, 1]; NaN -> 0. */
SH_INLINE sfloat sh_sat(sfloat x) {
    return sh_sel(x > 0.0f, sh_sel(x < 1.0f, x, (sfloat)(1.0f)), (sfloat)(0.0f));
}

/* x if it is finite and >= 0, else 0 (NaN, Inf and negatives -> 0). */
SH_INLINE sfloat sh_finite_pos(sfloat x) {
    return sh_sel((x >= 0.0f) & (x <= SHADING_MAX_FLOAT), x, (sfloat)(0.0f));
}

/* v / |v|, or `fallback` when v is zero, tiny or not finite. */
SH_INLINE Vec3 v3_normalize_or(Vec3 v, Vec3 fallback) {
    sfloat l2 = v3_dot(v, v);
    sint ok = (l2 > 1e-30f) & (l2 <= SHADING_MAX_FLOAT);
    return v3_select(ok, v3_scale(v, sh_rsqrt(sh_sel(ok, l2, (sfloat)(1.0f)))), fallback);
}

SH_INLINE sfloat ggx_alpha(sfloat roughness) {
    sfloat r = sh_sel(roughness > SHADING_MIN_ROUGHNESS,
                      sh_sel(roughness < 1.0f, roughness, (sfloat)(1.0f)),
                      (sfloat)(SHADING_MIN_ROUGHNESS));
    return r * r;
}

/* Schlick, RGB (common.h's fresnel_schlick calls clamp out of line). */
SH_INLINE Vec3 v3_fresnel(Vec3 f0, sfloat cos_theta) {
    sfloat m = 1.0f - sh_sat(cos_theta);
    sfloat m2 = m * m;
    sfloat m5 = m2 * m2 * m;
    return v3(f0.x + (1.0f - f0.x) * m5, f0.y + (1.0f - f0.y) * m5, f0.z + (1.0f - f0.z) * m5);
}

/* The per-pixel part of the BRDF: n.v clamped to >= 1e-4 (grazing view: keeps V finite)
 * and the view term sqrt((n.v)^2 (1 - alpha^2) + alpha^2) of V, shared by all lights. */
typedef struct {
    sfloat nv, lambda_v;
} ViewTerms;

SH_INLINE ViewTerms view_terms(Vec3 n, Vec3 v, sfloat alpha) {
    sfloat a2 = alpha * alpha;
    sfloat nv = sh_sat(v3_dot(n, v));
    nv = sh_sel(nv > 1e-4f, nv, (sfloat)(1e-4f));
    ViewTerms t = {nv, sh_sqrt(nv * nv * (1.0f - a2) + a2)};
    return t;
}

/* f(v, l) * n.l for one light direction: the BRDF times the cosine; n, v, l unit, n.v >= 0
 * (shade_point flips n), vt = view_terms(n, v, alpha). 0 where n.l <= 0. */
SH_INLINE Vec3 v3_brdf_cos_vt(Vec3 n, Vec3 v, Vec3 l, Vec3 diffuse_albedo, Vec3 f0, sfloat alpha,
                              ViewTerms vt) {
    sfloat a2 = alpha * alpha;
    sfloat n_dot_l = v3_dot(n, l);
    sfloat nl = sh_sat(n_dot_l);
    sfloat nv = vt.nv;
    Vec3 h = v3_add(v, l); /* unnormalised half vector */
    sfloat hh = v3_dot(h, h);
    sfloat nh = v3_dot(n, h);
    Vec3 nxh = v3_cross(n, h);
    sfloat q = v3_dot(nxh, nxh) + nh * nh * a2; /* H.H * ((1 - c^2) + c^2 alpha^2) */
    sfloat gv = nl * vt.lambda_v;
    sfloat gl = nv * sh_sqrt(nl * nl * (1.0f - a2) + a2);
    sfloat den = SHADING_PI * q * q * (gv + gl);
    sfloat spec = 0.5f * a2 * hh * hh / sh_sel(den > 1e-30f, den, (sfloat)(1e-30f)); /* D * V */
    sfloat v_dot_h = (1.0f + v3_dot(v, l)) * sh_rsqrt(sh_sel(hh > 1e-30f, hh, (sfloat)(1e-30f)));
    Vec3 f = v3_fresnel(f0, v_dot_h);
    Vec3 r = v3_scale(v3_add(v3_scale(diffuse_albedo, SHADING_INV_PI), v3_scale(f, spec)), nl);
    return v3_select(n_dot_l > 0.0f, r, v3s(0.0f));
}

SH_INLINE Vec3 v3_brdf_cos(Vec3 n, Vec3 v, Vec3 l, Vec3 diffuse_albedo, Vec3 f0, sfloat alpha) {
    return v3_brdf_cos_vt(n, v, l, diffuse_albedo, f0, alpha, view_terms(n, v, alpha));
}

/* ---- planar image access by blocks of SHADE_LANES pixels of a row --------------------------
 * A kernel starts with SHADE_BLOCK_BEGIN: its bounds guard, and `y`, `x0`, `npix`, `i0` (first
 * pixel of the block), and with 8 lanes `n` (lanes inside the image) and `full` (n == 8);
 * LOAD(buf, c) reads channel c of the block, STORE(buf, c, v) writes it. 8 lanes: scalar accesses that LLVM merges into one unaligned vector load / store
 * (vload8, vstore8 and min are out-of-line calls in PoCL 3.0 from PyPI); the partial last
 * block of a row repeats its last pixel in the spare lanes and stores only the first n. */
#if SHADE_LANES == 1
#define SHADE_BLOCK_REST
#else
#define SHADE_BLOCK_REST                                                                    \
    const int n = width - x0 < SHADE_LANES ? width - x0 : SHADE_LANES;                      \
    const int full = n == SHADE_LANES
#endif
#define SHADE_BLOCK_BEGIN                                                                   \
    const int xb = get_global_id(0), y = get_global_id(1);                                  \
    const int x0 = xb * SHADE_LANES;                                                        \
    if (x0 >= width || y >= height) return;                                                 \
    const int npix = width * height;                                                        \
    const int i0 = y * width + x0;                                                          \
    SHADE_BLOCK_REST

#if SHADE_LANES == 1
#define LOAD(buf, c) PLANE(buf, c, i0, npix)
#define STORE(buf, c, v) (PLANE(buf, c, i0, npix) = (v))
#else
SH_INLINE float8 load8(__global const float *p) {
    return (float8)(p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7]);
}
SH_INLINE void store8(__global float *p, float8 v) {
    p[0] = v.s0; p[1] = v.s1; p[2] = v.s2; p[3] = v.s3;
    p[4] = v.s4; p[5] = v.s5; p[6] = v.s6; p[7] = v.s7;
}
SH_INLINE float8 gather8(__global const float *p, int n) {
    int m = n - 1;
#define LANE(k) p[(k) < m ? (k) : m]
    return (float8)(LANE(0), LANE(1), LANE(2), LANE(3), LANE(4), LANE(5), LANE(6), LANE(7));
#undef LANE
}
SH_INLINE void scatter8(__global float *p, int n, float8 v) {
    float t[8] = {v.s0, v.s1, v.s2, v.s3, v.s4, v.s5, v.s6, v.s7};
    for (int k = 0; k < n; ++k) p[k] = t[k];
}
#define LOAD(buf, c) (full ? load8((buf) + (c) * npix + i0) : gather8((buf) + (c) * npix + i0, n))
#define STORE(buf, c, v)                                                                         \
    do {                                                                                         \
        if (full) store8((buf) + (c) * npix + i0, (v));                                          \
        else scatter8((buf) + (c) * npix + i0, n, (v));                                          \
    } while (0)
#endif

/* ---- shadow rays --------------------------------------------------------------------------- */
SH_INLINE sfloat sh_abs(sfloat x) { return sh_sel(x < 0.0f, -x, x); }
SH_INLINE sfloat sh_max(sfloat a, sfloat b) { return sh_sel(a > b, a, b); }
/* a where c, else b (c: a comparison result, 1 / 0 for scalars, -1 / 0 a lane) */
#if SHADE_LANES == 1
SH_INLINE sint sh_seli(sint c, sint a, sint b) { return c ? a : b; }
#else
SH_INLINE sint sh_seli(sint c, sint a, sint b) { return (a & c) | (b & ~c); }
#endif

#if HAS_SHADOWS
/* Whether the light at `lpos` (a point light; is_dir: directional, along l) is blocked from
 * the surface point(s) p with normal n (true: 1 scalar, -1 a lane), for the lanes in `want`
 * (n.l > 0). The ray leaves p + n bias and stops 0.1 % short of a point light (directional:
 * at infinity), ignoring hits closer than bias to its start.
 * Scalar: one any-hit ray a pixel (bvh_trace). 8 lanes: a point light's 8 rays share the
 * light as their origin, so they are traced from it as one packet (bvh_occluded8_origin): the
 * segment from the light to q = p + n bias, without its first 0.1 % and its last `bias`
 * metres; a directional light's rays share no point and go one at a time. */
SH_INLINE sint shadow_blocked(__global const BvhNode *nodes, __global const float4 *tris, Vec3 p,
                              Vec3 n, Vec3 l, sfloat d2, sfloat inv_d, sfloat bias, int is_dir,
                              Vec3 lpos, sint want BVH_ALPHA_PARAMS) {
    Vec3 q = v3_add(p, v3_scale(n, bias));
#if SHADE_LANES == 1
    if (!want) return 0;
    float dist = is_dir ? 1e30f : d2 * inv_d * 0.999f - bias;
    Hit hit = bvh_trace(nodes, tris, (float3)(q.x, q.y, q.z), (float3)(l.x, l.y, l.z), bias, dist,
                        1 BVH_ALPHA_ARGS);
    return hit.tri >= 0;
#else
    if (!bvh_any8(want)) return (sint)(0);
    if (!is_dir) {
        Vec3 d = v3_sub(q, lpos); /* light -> surface, t in (0.001, 1 - bias / |d|) */
        sfloat len = v3_dot(d, d) * sh_rsqrt(sh_sel(v3_dot(d, d) > 1e-30f, v3_dot(d, d), (sfloat)(1.0f)));
        sfloat tmax = 1.0f - bias / sh_sel(len > 1e-30f, len, (sfloat)(1.0f));
        tmax = sh_sel(want, tmax, (sfloat)(0.0f)); /* lanes that do not take part */
        return bvh_occluded8_origin(nodes, tris, (float3)(lpos.x.s0, lpos.y.s0, lpos.z.s0), d.x, d.y,
                                    d.z, 0.001f, tmax BVH_ALPHA_ARGS) & want;
    }
    float qx[8], qy[8], qz[8], lx[8], ly[8], lz[8], bs[8];
    int wl[8], out[8];
    vstore8(q.x, 0, qx); vstore8(q.y, 0, qy); vstore8(q.z, 0, qz);
    vstore8(l.x, 0, lx); vstore8(l.y, 0, ly); vstore8(l.z, 0, lz);
    vstore8(bias, 0, bs);
    vstore8(want, 0, wl);
    for (int j = 0; j < 8; ++j) {
        out[j] = 0;
        if (!wl[j]) continue;
        Hit hit = bvh_trace(nodes, tris, (float3)(qx[j], qy[j], qz[j]), (float3)(lx[j], ly[j], lz[j]),
                            bs[j], 1e30f, 1 BVH_ALPHA_ARGS);
        out[j] = hit.tri >= 0 ? -1 : 0;
    }
    return vload8(0, out);
#endif
}
#endif

/* ---- the light loop ----------------------------------------------------------------------- */
/* Light k's unit direction l from `position` and its irradiance e at normal incidence there
 * (falloff and spot cone applied; 0 for a light at the point); *d2, *inv_d: the squared
 * distance and 1 / distance (point lights; directional lights measure 1). */
#define LIGHT_INCIDENCE(lights, k, position, n, l, e, d2, inv_d)                                  \
    {                                                                                          \
        float is_dir_ = LIGHT_AT(lights, k, 0); /* 0 point, 1 directional */                   \
        float is_point_ = 1.0f - is_dir_;                                                      \
        Vec3 to_light_ = v3_sub(v3_scale(v3_sub(v3(LIGHT_AT(lights, k, 1), LIGHT_AT(lights, k, 2), \
                                                   LIGHT_AT(lights, k, 3)), (position)), is_point_), \
                                v3_scale(v3(LIGHT_AT(lights, k, 4), LIGHT_AT(lights, k, 5),    \
                                            LIGHT_AT(lights, k, 6)), is_dir_));                \
        d2 = v3_dot(to_light_, to_light_);                                                     \
        sint ok_ = (d2 > 1e-24f) & (d2 <= SHADING_MAX_FLOAT);                                  \
        inv_d = sh_rsqrt(sh_sel(ok_, d2, (sfloat)(1.0f)));                                     \
        l = v3_select(ok_, v3_scale(to_light_, inv_d), (n));                                   \
        /* spot cone: cd = axis . (-l); point and directional lights have s = 0, o = 1 */     \
        sfloat cd_ = -(LIGHT_AT(lights, k, 4) * l.x + LIGHT_AT(lights, k, 5) * l.y +           \
                       LIGHT_AT(lights, k, 6) * l.z);                                          \
        sfloat cone_ = sh_sat(cd_ * LIGHT_AT(lights, k, 11) + LIGHT_AT(lights, k, 12));        \
        sfloat falloff_ = sh_sel(ok_, (is_dir_ + is_point_ * inv_d * inv_d) * (cone_ * cone_), \
                                 (sfloat)(0.0f));                                              \
        e = v3_scale(v3(LIGHT_AT(lights, k, 7), LIGHT_AT(lights, k, 8), LIGHT_AT(lights, k, 9)), \
                     falloff_);                                                                \
    }

/* The light loop of shading and re-shading: with -DN_LIGHTS a constant trip count, unrolled;
 * else the n_lights argument. */
#ifdef N_LIGHTS
#define SHADE_FOR_EACH_LIGHT(k) _Pragma("unroll") for (int k = 0; k < N_LIGHTS; ++k)
#else
#define SHADE_FOR_EACH_LIGHT(k) for (int k = 0; k < n_lights; ++k)
#endif

/* Light bits of the shadow mask (LightParts.mask): lights 0 .. SHADE_MASK_LIGHTS - 1. */
#define SHADE_MASK_LIGHTS 32

/* What shade_point_parts_v3 returns: the outgoing radiance (total), its view-independent part
 * (diffuse: ambient + the Lambert term of every light; total minus the lights' specular), and
 * the shadow mask: bit k set when light k (k < SHADE_MASK_LIGHTS) is not shadowed at the point
 * (always set for a light without shadows, and for every light in a build without
 * -DHAS_SHADOWS). The SSR pass re-shades a reflected hit from diffuse, mask and
 * specular_lights_v3 (kernels/ssr.cl, SSR_RESHADE). */
typedef struct {
    Vec3 total, diffuse;
    sint mask;
    Vec3 reflect; /* F_schlick(f0, n.v) x occlusion: what the merge weights a reflection by */
} LightParts;

/* Outgoing radiance towards the viewer of a surface point lit by `n_lights` packed lights
 * (see the header; -DN_LIGHTS fixes the count at build time and n_lights is then ignored)
 * and the ambient environment, with its parts (LightParts) and the weight of the point's
 * specular reflection of its surroundings (LightParts.reflect, the merge's). view_dir points from the surface
 * towards the viewer; only `active` points (pixels that see geometry) cast shadow rays. */
SH_INLINE LightParts shade_point_parts_v3(Vec3 position, Vec3 normal, Vec3 view_dir, Vec3 base_color,
                                          sfloat roughness, sfloat metalness, sfloat occlusion,
                                          __global const float *lights, int n_lights, Vec3 env,
                                          __global const BvhNode *nodes, __global const float4 *tris,
                                          sint active BVH_ALPHA_PARAMS) {
    Vec3 v = v3_normalize_or(view_dir, v3(0.0f, 1.0f, 0.0f));
    Vec3 n = v3_normalize_or(normal, v3(0.0f, 1.0f, 0.0f));
    n = v3_select(v3_dot(n, v) < 0.0f, v3_neg(n), n); /* two-sided */
    Vec3 base = v3(sh_sat(base_color.x), sh_sat(base_color.y), sh_sat(base_color.z));
    sfloat metal = sh_sat(metalness);
    sfloat alpha = ggx_alpha(roughness);
    Vec3 diffuse_albedo = v3_scale(base, 1.0f - metal);
    Vec3 f0 = v3_add(v3s(0.04f), v3_scale(v3_sub(base, v3s(0.04f)), metal));

    ViewTerms vt = view_terms(n, v, alpha);

    Vec3 lo = v3_scale(v3_mul(env, diffuse_albedo), sh_sat(occlusion));
    Vec3 dif = lo;
    sint mask = (sint)(-1);
#if HAS_SHADOWS
    sfloat pmax = sh_max(sh_max(sh_abs(position.x), sh_abs(position.y)), sh_abs(position.z));
    sfloat bias = SHADOW_BIAS * (1.0f + sh_sel(pmax <= SHADING_MAX_FLOAT, pmax, (sfloat)(0.0f)));
#endif
    SHADE_FOR_EACH_LIGHT(k) {
        Vec3 l, e;
        sfloat d2, inv_d;
        LIGHT_INCIDENCE(lights, k, position, n, l, e, d2, inv_d);
        Vec3 contrib = v3_mul(v3_brdf_cos_vt(n, v, l, diffuse_albedo, f0, alpha, vt), e);
        Vec3 lambert = v3_mul(v3_scale(diffuse_albedo, sh_sat(v3_dot(n, l)) * SHADING_INV_PI), e);
#if HAS_SHADOWS
        if (LIGHT_AT(lights, k, 10) > 0.5f) {
            /* with BVH_ALPHA, cut-out texels of alphaMode MASK materials cast no shadow */
            sint blocked = shadow_blocked(nodes, tris, position, n, l, d2, inv_d, bias,
                                          LIGHT_AT(lights, k, 0) > 0.5f,
                                          v3(LIGHT_AT(lights, k, 1), LIGHT_AT(lights, k, 2),
                                             LIGHT_AT(lights, k, 3)),
                                          (v3_dot(n, l) > 0.0f) & active BVH_ALPHA_ARGS);
            contrib = v3_select(blocked, v3s(0.0f), contrib);
            lambert = v3_select(blocked, v3s(0.0f), lambert);
            if (k < SHADE_MASK_LIGHTS) mask = sh_seli(blocked, mask & ~(1 << k), mask);
        }
#endif
        lo = v3_add(lo, contrib);
        dif = v3_add(dif, lambert);
    }
    /* n is two-sided towards v: n.v >= 0; f0, occlusion and the result are in [0, 1] */
    Vec3 reflect = v3_scale(v3_fresnel(f0, v3_dot(n, v)), sh_sat(occlusion));
    LightParts parts = {v3(sh_finite_pos(lo.x), sh_finite_pos(lo.y), sh_finite_pos(lo.z)),
                        v3(sh_finite_pos(dif.x), sh_finite_pos(dif.y), sh_finite_pos(dif.z)), mask,
                        reflect};
    return parts;
}

/* The outgoing radiance alone (shade_point_parts_v3's total). */
SH_INLINE Vec3 shade_point_v3(Vec3 position, Vec3 normal, Vec3 view_dir, Vec3 base_color,
                              sfloat roughness, sfloat metalness, sfloat occlusion,
                              __global const float *lights, int n_lights, Vec3 env,
                              __global const BvhNode *nodes, __global const float4 *tris
                              BVH_ALPHA_PARAMS) {
    return shade_point_parts_v3(position, normal, view_dir, base_color, roughness, metalness,
                                occlusion, lights, n_lights, env, nodes, tris, (sint)(-1) BVH_ALPHA_ARGS).total;
}

/* The lights' specular reflection towards view_dir (from the surface to the viewer) of a
 * point with normal `normal`, Fresnel f0 and `roughness`: sum over lights k with bit k of
 * `mask` set (a mask a lane; lights from SHADE_MASK_LIGHTS on count as unshadowed) of F D V (n.l) E, the part
 * of shade_point_parts_v3's total that its diffuse leaves out. No shadow rays: `mask` says
 * which lights the point sees. */
SH_INLINE Vec3 specular_lights_v3(Vec3 position, Vec3 normal, Vec3 view_dir, Vec3 f0, sfloat roughness,
                                  sint mask, __global const float *lights, int n_lights) {
    Vec3 v = v3_normalize_or(view_dir, v3(0.0f, 1.0f, 0.0f));
    Vec3 n = v3_normalize_or(normal, v3(0.0f, 1.0f, 0.0f));
    n = v3_select(v3_dot(n, v) < 0.0f, v3_neg(n), n); /* two-sided */
    sfloat alpha = ggx_alpha(roughness);
    ViewTerms vt = view_terms(n, v, alpha);
    Vec3 f = v3(sh_sat(f0.x), sh_sat(f0.y), sh_sat(f0.z));
    Vec3 lo = v3s(0.0f);
    SHADE_FOR_EACH_LIGHT(k) {
        Vec3 l, e;
        sfloat d2, inv_d;
        LIGHT_INCIDENCE(lights, k, position, n, l, e, d2, inv_d);
        const sfloat lit = k >= SHADE_MASK_LIGHTS ? (sfloat)(1.0f)
                                                  : sh_sel(((mask >> k) & 1) != 0, (sfloat)(1.0f), (sfloat)(0.0f));
        lo = v3_add(lo, v3_scale(v3_mul(v3_brdf_cos_vt(n, v, l, v3s(0.0f), f, alpha, vt), e), lit));
    }
    return v3(sh_finite_pos(lo.x), sh_finite_pos(lo.y), sh_finite_pos(lo.z));
}

#if SHADE_LANES == 1
/* ---- scalar float3 forms, for ray-tracing kernels and the tests ---------------------------- */
SH_INLINE Vec3 v3_from(float3 a) { return v3(a.x, a.y, a.z); }
SH_INLINE float3 v3_to(Vec3 a) { return (float3)(a.x, a.y, a.z); }
SH_INLINE float sh_dot(float3 a, float3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
SH_INLINE float3 sh_normalize_or(float3 v, float3 fallback) {
    return v3_to(v3_normalize_or(v3_from(v), v3_from(fallback)));
}

/* GGX / Trowbridge-Reitz normal distribution, n_dot_h in [0, 1]. */
SH_INLINE float ggx_d(float n_dot_h, float alpha) {
    float a2 = alpha * alpha;
    float c = sh_sat(n_dot_h);
    float d = (1.0f - c) * (1.0f + c) + c * c * a2;
    return a2 / (SHADING_PI * d * d);
}

/* Smith height-correlated visibility G2 / (4 n.l n.v), n_dot_v and n_dot_l in [0, 1]. */
SH_INLINE float smith_ggx_correlated_v(float n_dot_v, float n_dot_l, float alpha) {
    float a2 = alpha * alpha;
    float gv = n_dot_l * sh_sqrt(n_dot_v * n_dot_v * (1.0f - a2) + a2);
    float gl = n_dot_v * sh_sqrt(n_dot_l * n_dot_l * (1.0f - a2) + a2);
    float s = gv + gl;
    return 0.5f / (s > 1e-8f ? s : 1e-8f);
}

SH_INLINE float3 sh_fresnel(float3 f0, float cos_theta) {
    return v3_to(v3_fresnel(v3_from(f0), cos_theta));
}

SH_INLINE float3 brdf_cos(float3 n, float3 v, float3 l, float3 diffuse_albedo, float3 f0, float alpha) {
    return v3_to(v3_brdf_cos(v3_from(n), v3_from(v), v3_from(l), v3_from(diffuse_albedo),
                             v3_from(f0), alpha));
}

SH_INLINE float3 shade_point(float3 position, float3 normal, float3 view_dir, float3 base_color,
                             float roughness, float metalness, float occlusion,
                             __global const float *lights, int n_lights, float3 env,
                             __global const BvhNode *nodes, __global const float4 *tris
                             BVH_ALPHA_PARAMS) {
    return v3_to(shade_point_v3(v3_from(position), v3_from(normal), v3_from(view_dir),
                                v3_from(base_color), roughness, metalness, occlusion, lights,
                                n_lights, v3_from(env), nodes, tris BVH_ALPHA_ARGS));
}
#endif

#endif
