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
#include "pack.h"

#ifndef PACK_F0
#define PACK_F0 0
#endif

/* The pack of the nl pixels from i0 (the body of the kernel). The kernel calls it with nl = 8
 * for a full block, so that its copy of the body has constant loads: with nl unknown, LLVM
 * merges the full and the partial load into one gather of clamped indices (1.2x slower). */
LANES_INLINE void pack_block(const int npix, const int i0, const int nl,
                             __global const float *depth, __global const float *normal,
                             __global const float *orm, __global const float *direct,
                             __global const float *albedo, __global float *ssr_depth,
                             __global ushort *ssr_normal, __global ushort *ssr_material,
                             __global ushort *ssr_color, __global ushort *ssr_f0) {
    LANES_STORE(float, ssr_depth + i0, pack_depth(LANES_LOAD(float8, depth + i0, nl)), nl);

    uint8 hx, hy;
    pack_normal(LANES_LOAD(float8, normal + i0, nl), LANES_LOAD(float8, normal + npix + i0, nl),
                LANES_LOAD(float8, normal + 2 * npix + i0, nl), &hx, &hy);
    LANES_STORE(ushort, ssr_normal + i0, hx, nl);
    LANES_STORE(ushort, ssr_normal + npix + i0, hy, nl);

    float8 rough = pack_roughness(LANES_LOAD(float8, orm + npix + i0, nl));
    float8 metal = pack_metalness(LANES_LOAD(float8, orm + 2 * npix + i0, nl));
    LANES_STORE(ushort, ssr_material + i0, lanes_float_to_half(rough), nl);
    LANES_STORE(ushort, ssr_material + npix + i0, lanes_float_to_half(metal), nl);

    for (int c = 0; c < 3; ++c) {
        uint8 h = pack_color(LANES_LOAD(float8, direct + c * npix + i0, nl));
        LANES_STORE(ushort, ssr_color + c * npix + i0, h, nl);
    }
#if PACK_F0
    for (int c = 0; c < 3; ++c) {
        uint8 h = pack_f0(LANES_LOAD(float8, albedo + c * npix + i0, nl), metal);
        LANES_STORE(ushort, ssr_f0 + c * npix + i0, h, nl);
    }
#endif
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
#if !PACK_F0
    __global const float *albedo = 0; /* not read */
    __global ushort *ssr_f0 = 0;
#endif
    const int x0 = 8 * (int)get_global_id(0), y = get_global_id(1);
    if (x0 >= width || y >= height) return;
    const int npix = width * height;
    const int i0 = y * width + x0;
    const int nl = width - x0 < 8 ? width - x0 : 8; /* pixels of this work-item */
    if (nl == 8)
        pack_block(npix, i0, 8, depth, normal, orm, direct, albedo, ssr_depth, ssr_normal,
                   ssr_material, ssr_color, ssr_f0);
    else
        pack_block(npix, i0, nl, depth, normal, orm, direct, albedo, ssr_depth, ssr_normal,
                   ssr_material, ssr_color, ssr_f0);
}
