/* pack.cl: the SSR input pack, run on the main device. Turns the G-buffer and the lit image
 * into the compact planar buffers that are the only data crossing to the SSR device
 * (18 bytes a pixel, 24 with PACK_F0; see ssr_cl/passes/pack.py and docs/architecture.md).
 *
 * Reads (planar float32): depth (1, view-axis, +inf on a miss), normal (3, world unit normal),
 *         orm (3: occlusion, roughness, metalness; occlusion is not read), direct (3, lit colour).
 * Writes: ssr_depth    1 x float32  depth; +inf kept; NaN, zero or negative depth -> +inf
 *         ssr_normal   2 x half     octahedral world normal (oct_encode of common.h) in
 *                                   [-1, 1]^2: of the 4 half codes around the exact code the
 *                                   one that decodes closest to the normal (< 7e-4 rad); a zero
 *                                   or non-finite normal -> (0, 0) (= +Z)
 *         ssr_material 2 x half     roughness, metalness, clamped to [0, 1]; NaN roughness ->
 *                                   1 (never reflects), NaN metalness -> 0
 *         ssr_color    3 x half     lit colour clamped to the finite half range
 *                                   [-65504, 65504], NaN -> 0
 *         ssr_f0       3 x half     with -DPACK_F0=1 (SSR re-shades its hits): Fresnel f0 =
 *                                   mix(0.04, albedo, metalness), inputs clamped to [0, 1]
 *                                   (NaN albedo -> 0); the colour input is then the lighting
 *                                   pass's diffuse (view-independent) part, not direct
 * Half planes live in ushort buffers; the half bits are made in integer arithmetic, rounded
 * to nearest even as vstore_half_rte and numpy's float16 conversion do (lanes.h).
 *
 * One work-item packs 8 consecutive pixels of a row in float8 lanes (global size
 * (ceil(width / 8), height)): PoCL 3.0 from PyPI calls builtins out of line, and neither PoCL
 * vectorises the candidate search across work-items, so the lanes are explicit; a row's last
 * work-item may hold fewer than 8 pixels (it repeats the last pixel's loads, stores only its
 * own).
 */
#include "common.h"
#include "lanes.h"

#define PACK_HALF_MAX 65504.0f
#ifndef PACK_F0
#define PACK_F0 0
#endif

/* Octahedral code of the normals (nx, ny, nz) (finite, L1 norm l1 > 0) as half bits (hx, hy),
 * the best of the 4 half codes around the float code (Cigolle et al. 2014, "precise"
 * encoding): each coordinate's magnitude truncated to half and one half ulp above it; the
 * candidate whose decoded vector m makes the smallest angle with n wins (first one on a tie).
 * The angle is compared through sin^2 = |m x n|^2 / (|m|^2 |n|^2), cross-multiplied: the
 * cosine of angles ~1e-4 rad rounds to 1 in float32 and cannot tell the candidates apart,
 * the cross product can. Plain rounding to nearest gives up to ~1.03e-3 rad, this ~6.9e-4. */
LANES_INLINE void pack_oct_encode_half(float8 nx, float8 ny, float8 nz, float8 l1, uint8 *hx,
                                       uint8 *hy) {
    /* oct_encode (common.h), then clamped to [-1, 1] */
    float8 px = nx / l1, py = ny / l1, pz = nz / l1;
    float8 fx = (1.0f - lanes_abs(py)) * (px >= 0.0f ? (float8)(1.0f) : (float8)(-1.0f));
    float8 fy = (1.0f - lanes_abs(px)) * (py >= 0.0f ? (float8)(1.0f) : (float8)(-1.0f));
    float8 ex = nz < 0.0f ? fx : px, ey = nz < 0.0f ? fy : py;
    ex = ex > 1.0f ? 1.0f : ex < -1.0f ? -1.0f : ex;
    ey = ey > 1.0f ? 1.0f : ey < -1.0f ? -1.0f : ey;
    /* the brackets, as half bits of the magnitudes: lo and lo + 1 (the next half up) */
    uint8 bx = lanes_half_trunc_abs(ex), by = lanes_half_trunc_abs(ey);
    float8 sx = ex < 0.0f ? (float8)(-1.0f) : (float8)(1.0f);
    float8 sy = ey < 0.0f ? (float8)(-1.0f) : (float8)(1.0f);
    float8 cx0 = sx * lanes_half_to_float(bx), cx1 = sx * lanes_half_to_float(bx + 1u);
    float8 cy0 = sy * lanes_half_to_float(by), cy1 = sy * lanes_half_to_float(by + 1u);
    int8 x1_ok = bx < 0x3c00u, y1_ok = by < 0x3c00u; /* one ulp above stays <= 1 */

    float8 best_x, best_l; /* |m x n|^2 and |m|^2 of the best so far */
    uint8 best_hx = bx, best_hy = by;
#define PACK_CANDIDATE(CX, CY, HX, HY, OK)                                                    \
    {                                                                                         \
        /* oct_decode (common.h) without its normalisation */                                 \
        float8 mz = 1.0f - lanes_abs(CX) - lanes_abs(CY);                                     \
        float8 t = mz < 0.0f ? -mz : 0.0f;                                                    \
        float8 mx = CX >= 0.0f ? CX - t : CX + t;                                             \
        float8 my = CY >= 0.0f ? CY - t : CY + t;                                             \
        float8 qx = my * pz - mz * py, qy = mz * px - mx * pz, qz = mx * py - my * px;        \
        float8 cr = qx * qx + qy * qy + qz * qz, ln = mx * mx + my * my + mz * mz;            \
        int8 better = (OK) & (cr * best_l < best_x * ln);                                     \
        best_x = better ? cr : best_x;                                                        \
        best_l = better ? ln : best_l;                                                        \
        best_hx = better ? (HX) : best_hx;                                                    \
        best_hy = better ? (HY) : best_hy;                                                    \
    }
    {   /* the first candidate is always valid: it sets the best */
        float8 mz = 1.0f - lanes_abs(cx0) - lanes_abs(cy0);
        float8 t = mz < 0.0f ? -mz : 0.0f;
        float8 mx = cx0 >= 0.0f ? cx0 - t : cx0 + t;
        float8 my = cy0 >= 0.0f ? cy0 - t : cy0 + t;
        float8 qx = my * pz - mz * py, qy = mz * px - mx * pz, qz = mx * py - my * px;
        best_x = qx * qx + qy * qy + qz * qz;
        best_l = mx * mx + my * my + mz * mz;
    }
    PACK_CANDIDATE(cx1, cy0, bx + 1u, by, x1_ok)
    PACK_CANDIDATE(cx0, cy1, bx, by + 1u, y1_ok)
    PACK_CANDIDATE(cx1, cy1, bx + 1u, by + 1u, x1_ok & y1_ok)
#undef PACK_CANDIDATE
    *hx = best_hx | (ex < 0.0f ? (uint8)(0x8000u) : (uint8)(0u));
    *hy = best_hy | (ey < 0.0f ? (uint8)(0x8000u) : (uint8)(0u));
}

__kernel void pack(const int width, const int height,
                   __global const float *depth,
                   __global const float *normal,
                   __global const float *orm,
                   __global const float *direct,
#if PACK_F0
                   __global const float *albedo,
#endif
                   __global float *ssr_depth,
                   __global ushort *ssr_normal,
                   __global ushort *ssr_material,
                   __global ushort *ssr_color
#if PACK_F0
                   , __global ushort *ssr_f0
#endif
                   ) {
    const int x0 = 8 * (int)get_global_id(0), y = get_global_id(1);
    if (x0 >= width || y >= height) return;
    const int npix = width * height;
    const int i0 = y * width + x0;
    const int nl = width - x0 < 8 ? width - x0 : 8; /* pixels of this work-item */

    float8 d = LANES_LOAD(float8, depth + i0, nl);
    d = d > 0.0f ? d : INFINITY; /* NaN compares false */
    LANES_STORE(float, ssr_depth + i0, d, nl);

    float8 nx = LANES_LOAD(float8, normal + i0, nl);
    float8 ny = LANES_LOAD(float8, normal + npix + i0, nl);
    float8 nz = LANES_LOAD(float8, normal + 2 * npix + i0, nl);
    float8 l1 = lanes_abs(nx) + lanes_abs(ny) + lanes_abs(nz);
    int8 ok = (l1 > 0.0f) & (l1 < INFINITY); /* NaN compares false */
    nx = ok ? nx : 0.0f;
    ny = ok ? ny : 0.0f;
    nz = ok ? nz : 1.0f;
    l1 = ok ? l1 : 1.0f;
    uint8 hx, hy;
    pack_oct_encode_half(nx, ny, nz, l1, &hx, &hy);
    hx = ok ? hx : 0u;
    hy = ok ? hy : 0u;
    LANES_STORE(ushort, ssr_normal + i0, hx, nl);
    LANES_STORE(ushort, ssr_normal + npix + i0, hy, nl);

    float8 rough = LANES_LOAD(float8, orm + npix + i0, nl);
    float8 metal = LANES_LOAD(float8, orm + 2 * npix + i0, nl);
    rough = rough != rough ? 1.0f : rough < 0.0f ? 0.0f : rough > 1.0f ? 1.0f : rough;
    metal = metal != metal ? 0.0f : metal < 0.0f ? 0.0f : metal > 1.0f ? 1.0f : metal;
    LANES_STORE(ushort, ssr_material + i0, lanes_float_to_half(rough), nl);
    LANES_STORE(ushort, ssr_material + npix + i0, lanes_float_to_half(metal), nl);

    for (int c = 0; c < 3; ++c) {
        float8 v = LANES_LOAD(float8, direct + c * npix + i0, nl);
        v = v != v ? 0.0f : v < -PACK_HALF_MAX ? -PACK_HALF_MAX : v > PACK_HALF_MAX ? PACK_HALF_MAX : v;
        LANES_STORE(ushort, ssr_color + c * npix + i0, lanes_float_to_half(v), nl);
    }
#if PACK_F0
    for (int c = 0; c < 3; ++c) {
        float8 b = LANES_LOAD(float8, albedo + c * npix + i0, nl);
        b = b != b ? 0.0f : b < 0.0f ? 0.0f : b > 1.0f ? 1.0f : b;
        float8 f0 = 0.04f + (b - 0.04f) * metal;
        LANES_STORE(ushort, ssr_f0 + c * npix + i0, lanes_float_to_half(f0), nl);
    }
#endif
}
