/* pack.cl: the SSR input pack, run on the main device. Turns the G-buffer and the lit image
 * into the compact planar buffers that are the only data crossing to the SSR device
 * (18 bytes a pixel, see ssr_cl/passes/pack.py and docs/architecture.md).
 *
 * Reads (planar float32): depth (1, view-axis, +inf on a miss), normal (3, world unit normal),
 *         orm (3: occlusion, roughness, metalness), direct (3, lit colour).
 * Writes: ssr_depth    1 x float32  depth; +inf kept; NaN, zero or negative depth -> +inf
 *         ssr_normal   2 x half     octahedral world normal (oct_encode of common.h) in
 *                                   [-1, 1]^2, of the 4 half codes around it the one that
 *                                   decodes closest to the normal (< 1e-3 rad); a zero or
 *                                   non-finite normal -> (0, 0) (= +Z)
 *         ssr_material 2 x half     roughness, metalness, clamped to [0, 1]; NaN roughness ->
 *                                   1 (never reflects), NaN metalness -> 0
 *         ssr_color    3 x half     lit colour clamped to the finite half range
 *                                   [-65504, 65504], NaN -> 0
 * Half planes live in ushort buffers, written with vstore_half_rte (round to nearest even, as
 * numpy's float16 conversion).
 */
#include "common.h"

#define PACK_HALF_MAX 65504.0f

/* The two half-representable magnitudes around |v| (|v| <= 1): |v| truncated to half, and one
 * half ulp above it. Exact float arithmetic: clearing the 13 low mantissa bits keeps the 10 of
 * a half; below 2^-14 halves are subnormal with a fixed spacing of 2^-24. */
inline float2 pack_half_bracket(float v) {
    float a = fabs(v);
    if (a < 6.103515625e-05f) {
        const float s = 5.9604644775390625e-08f;
        float t = floor(a / s) * s;
        return (float2)(t, t + s);
    }
    uint b = as_uint(a) & 0xFFFFE000u;
    float ulp = as_float(((b >> 23) - 10u) << 23);
    return (float2)(as_float(b), as_float(b) + ulp);
}

/* Octahedral code of n that is best after rounding to half: of the 4 half pairs around the
 * float code, the one whose decoded normal is closest to n (Cigolle et al. 2014, "precise"
 * encoding). Plain rounding to nearest gives up to ~1.03e-3 rad, this ~6e-4 rad. */
inline float2 pack_oct_encode_half(float3 n) {
    float2 e = clamp(oct_encode(n), -1.0f, 1.0f);
    float2 bx = pack_half_bracket(e.x), by = pack_half_bracket(e.y);
    float sx = e.x < 0.0f ? -1.0f : 1.0f, sy = e.y < 0.0f ? -1.0f : 1.0f;
    float3 nn = n / (fabs(n.x) + fabs(n.y) + fabs(n.z));
    float2 best = (float2)(sx * bx.x, sy * by.x);
    float best_dot = -2.0f;
    for (int k = 0; k < 4; ++k) {
        float cx = (k & 1) ? bx.y : bx.x, cy = (k & 2) ? by.y : by.x;
        if (cx > 1.0f || cy > 1.0f) continue;
        float2 c = (float2)(sx * cx, sy * cy);
        float d = dot(oct_decode(c), nn);
        if (d > best_dot) { best_dot = d; best = c; }
    }
    return best;
}

/* Clamp to the finite half range, NaN -> 0 (fmin/fmax return the other operand on NaN). */
inline float pack_half_safe(float v) {
    return isnan(v) ? 0.0f : fmin(fmax(v, -PACK_HALF_MAX), PACK_HALF_MAX);
}

__kernel void pack(const int width, const int height,
                   __global const float *depth,
                   __global const float *normal,
                   __global const float *orm,
                   __global const float *direct,
                   __global float *ssr_depth,
                   __global ushort *ssr_normal,
                   __global ushort *ssr_material,
                   __global ushort *ssr_color) {
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= width || y >= height) return;
    const int npix = width * height;
    const int i = y * width + x;

    float d = depth[i];
    ssr_depth[i] = d > 0.0f ? d : INFINITY; /* NaN compares false */

    float3 n = (float3)(PLANE(normal, 0, i, npix), PLANE(normal, 1, i, npix),
                        PLANE(normal, 2, i, npix));
    float l1 = fabs(n.x) + fabs(n.y) + fabs(n.z);
    float2 e = (float2)(0.0f, 0.0f);
    if (l1 > 0.0f && isfinite(l1)) e = pack_oct_encode_half(n);
    __global half *hn = (__global half *)ssr_normal;
    vstore_half_rte(e.x, i, hn);
    vstore_half_rte(e.y, npix + i, hn);

    float rough = PLANE(orm, 1, i, npix), metal = PLANE(orm, 2, i, npix);
    rough = isnan(rough) ? 1.0f : clamp(rough, 0.0f, 1.0f);
    metal = isnan(metal) ? 0.0f : clamp(metal, 0.0f, 1.0f);
    __global half *hm = (__global half *)ssr_material;
    vstore_half_rte(rough, i, hm);
    vstore_half_rte(metal, npix + i, hm);

    __global half *hc = (__global half *)ssr_color;
    for (int c = 0; c < 3; ++c) vstore_half_rte(pack_half_safe(PLANE(direct, c, i, npix)), c * npix + i, hc);
}
