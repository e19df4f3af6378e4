/* hiz.cl: the min-max depth pyramid of the `hiz` SSR method, built on the SSR device from the
 * depth and normals it receives (so the copy between the devices does not grow).
 *
 * Layout of ssr_hiz (float, interleaved pairs): level 0 has one (zlo, zhi) pair a pixel, level
 * l > 0 one pair a cell of 2^l x 2^l pixels, ceil(W / 2^l) x ceil(H / 2^l) cells, row-major;
 * the levels follow each other (level l starts after all cells of the levels below it), up to
 * the first level of 1 x 1 cells, at most HIZ_MAX_LEVELS (ssr.cl) levels in all
 * (ssr_cl.graph.images.hiz_levels gives the sizes and offsets).
 *
 *   hiz_spans   level 0: the depth range the surface seen at a pixel covers inside the pixel's
 *               square, from its tangent plane (the depth and the octahedral normal):
 *               d in [db / (1 + rho), db / (1 - rho)], rho = the plane's depth slope over half a
 *               pixel in x plus in y, relative to n . view direction. rho is at most
 *               HIZ_SLOPE_MAX * tan(fov_y / 2) / height, the slope of a plane seen HIZ_SLOPE_MAX
 *               times foreshortened (about 7 degrees to the view ray), so that a surface seen
 *               edge-on (a silhouette) does not become a wall. A surface seen at a grazing angle
 *               changes depth by more than the thickness from one pixel centre to the next;
 *               tested at the centre only, a ray slips between the two (dotted misses); tested
 *               against its span, the surface is closed.
 *               Background (depth not in (0, inf)) is (+inf, -inf): empty, never overlapped.
 *   hiz_spans8  the same over 8 x 2 pixels a work-item in float8 lanes, for CPU devices
 *               (PoCL does not vectorise across work-items), and level 1's 4 cells above
 *               them; global size (ceil(W / 8), ceil(H / 2)). The normal is not normalised:
 *               rho is a ratio of two terms linear in it.
 *   hiz_reduce  level l from level l - 1: min of the zlo and max of the zhi of the (up to) 2x2
 *               children that exist.
 *
 * The numpy mirror is ssr_cl.passes.hiz.pyramid_reference.
 */
#include "common.h"
#include "lanes.h"
#pragma OPENCL FP_CONTRACT OFF

#ifndef HIZ_SLOPE_MAX
#define HIZ_SLOPE_MAX 8.0f
#endif

__kernel void hiz_spans(__constant const Camera *cam, const int width, const int height,
                        __global const float *ssr_depth, __global const half *ssr_normal,
                        __global float *ssr_hiz) {
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= width || y >= height) return;
    const int npix = width * height, i = y * width + x;
    const float db = ssr_depth[i];
    float lo = INFINITY, hi = -INFINITY;
    if (db > 0.0f && db < INFINITY) {
        lo = db;
        hi = db;
        float2 e = (float2)(vload_half(i, ssr_normal), vload_half(npix + i, ssr_normal));
        if (fabs(e.x) <= 1.0f && fabs(e.y) <= 1.0f) {
            float3 nw = oct_decode(e);
            __constant const float *m = cam->world_to_view;
            float3 n = (float3)(m[0] * nw.x + m[1] * nw.y + m[2] * nw.z,
                                m[4] * nw.x + m[5] * nw.y + m[6] * nw.z,
                                m[8] * nw.x + m[9] * nw.y + m[10] * nw.z);
            const float ta = cam->tan_half_fov_y * cam->aspect, tt = cam->tan_half_fov_y;
            float dx = (((float)x + 0.5f) * (2.0f / cam->width) - 1.0f) * ta;
            float dy = (1.0f - ((float)y + 0.5f) * (2.0f / cam->height)) * tt;
            float ndir = fabs(n.x * dx + n.y * dy - n.z);
            float slope = 0.5f * (fabs(n.x) * (2.0f * ta / cam->width) +
                                  fabs(n.y) * (2.0f * tt / cam->height));
            float rho_max = fmin(HIZ_SLOPE_MAX * tt / cam->height, 0.5f);
            float rho = slope < rho_max * ndir ? slope / ndir : rho_max; /* ndir = 0: the cap */
            lo = db / (1.0f + rho);
            hi = db / (1.0f - rho);
            lo = lo < db ? lo : db;
            hi = hi > db ? hi : db;
        }
    }
    ssr_hiz[2 * i] = lo;
    ssr_hiz[2 * i + 1] = hi;
}

/* The spans of the 8 pixels of row y from x0 (nl of them in the image) in float8 lanes:
 * hiz_spans' arithmetic, lane by lane. */
LANES_INLINE void hiz_span_lanes(__constant const Camera *cam, int width, int npix, int x0, int y,
                                 int nl, __global const float *ssr_depth,
                                 __global const ushort *ssr_normal, float8 *lo_out, float8 *hi_out) {
    const int i0 = y * width + x0;
    const float8 db = LANES_LOAD(float8, ssr_depth + i0, nl);
    const float8 ex = lanes_half_to_float(convert_uint8(LANES_LOAD(ushort8, ssr_normal + i0, nl)));
    const float8 ey = lanes_half_to_float(convert_uint8(LANES_LOAD(ushort8, ssr_normal + npix + i0, nl)));
    const int8 geo = (db > 0.0f) & (db < INFINITY);
    const float8 ax = lanes_abs(ex), ay = lanes_abs(ey);
    const int8 valid = geo & (ax <= 1.0f) & (ay <= 1.0f);
    /* oct_decode without its normalisation */
    const float8 nz = 1.0f - ax - ay;
    const float8 t = nz < 0.0f ? -nz : 0.0f;
    const float8 nx = ex >= 0.0f ? ex - t : ex + t, ny = ey >= 0.0f ? ey - t : ey + t;
    __constant const float *m = cam->world_to_view;
    const float8 vx = m[0] * nx + m[1] * ny + m[2] * nz;
    const float8 vy = m[4] * nx + m[5] * ny + m[6] * nz;
    const float8 vz = m[8] * nx + m[9] * ny + m[10] * nz;
    const float ta = cam->tan_half_fov_y * cam->aspect, tt = cam->tan_half_fov_y;
    const float8 px = (float8)((float)x0) + (float8)(0.5f, 1.5f, 2.5f, 3.5f, 4.5f, 5.5f, 6.5f, 7.5f);
    const float8 dx = (px * (2.0f / cam->width) - 1.0f) * ta;
    const float dy = (1.0f - ((float)y + 0.5f) * (2.0f / cam->height)) * tt;
    const float8 ndir = lanes_abs(vx * dx + vy * dy - vz);
    const float8 slope = 0.5f * (lanes_abs(vx) * (2.0f * ta / cam->width) +
                                 lanes_abs(vy) * (2.0f * tt / cam->height));
    const float rho_max = fmin(HIZ_SLOPE_MAX * tt / cam->height, 0.5f);
    const float8 rho = slope < rho_max * ndir ? slope / ndir : (float8)(rho_max);
    float8 lo = db / (1.0f + rho), hi = db / (1.0f - rho);
    lo = valid & (lo < db) ? lo : db;
    hi = valid & (hi > db) ? hi : db;
    *lo_out = geo ? lo : (float8)(INFINITY);
    *hi_out = geo ? hi : (float8)(-INFINITY);
}

/* The first n of the (lo, hi) pairs of 8 lanes, interleaved, at out. */
LANES_INLINE void hiz_store_pairs(__global float *out, float8 lo, float8 hi, int n) {
    union {
        float16 v;
        float a[16];
    } pair;
    pair.v = (float16)(lo.s0, hi.s0, lo.s1, hi.s1, lo.s2, hi.s2, lo.s3, hi.s3, lo.s4, hi.s4, lo.s5, hi.s5,
                       lo.s6, hi.s6, lo.s7, hi.s7);
    if (n == 8)
        for (int k = 0; k < 16; ++k) out[k] = pair.a[k];
    else
        for (int k = 0; k < 2 * n; ++k) out[k] = pair.a[k];
}

/* The body of hiz_spans8 for the nl pixels of its rows from x0 (nl = 8 passed as a constant
 * for a full block: with nl unknown, LLVM merges the full and the partial loads into gathers
 * of clamped indices, as in pack.cl). */
LANES_INLINE void hiz_spans8_block(__constant const Camera *cam, const int width, const int height,
                                   const int x0, const int y0, const int nl,
                                   __global const float *ssr_depth, __global const ushort *ssr_normal,
                                   __global float *ssr_hiz) {
    const int npix = width * height;
    float8 lo0, hi0, lo1, hi1;
    hiz_span_lanes(cam, width, npix, x0, y0, nl, ssr_depth, ssr_normal, &lo0, &hi0);
    hiz_store_pairs(ssr_hiz + 2 * (y0 * width + x0), lo0, hi0, nl);
    if (y0 + 1 < height) {
        hiz_span_lanes(cam, width, npix, x0, y0 + 1, nl, ssr_depth, ssr_normal, &lo1, &hi1);
        hiz_store_pairs(ssr_hiz + 2 * ((y0 + 1) * width + x0), lo1, hi1, nl);
    } else { /* no second row: the child below repeats the one above */
        lo1 = lo0;
        hi1 = hi0;
    }
    if (width == 1 && height == 1) return;
    const int4 odd_in = (int4)(1, 3, 5, 7) < (int4)(nl); /* else the child beside repeats */
    const float4 la = lo0.even, lb = odd_in ? lo0.odd : lo0.even;
    const float4 lc = lo1.even, ld = odd_in ? lo1.odd : lo1.even;
    const float4 ha = hi0.even, hb = odd_in ? hi0.odd : hi0.even;
    const float4 hc = hi1.even, hd = odd_in ? hi1.odd : hi1.even;
    const float4 lab = la < lb ? la : lb, lcd = lc < ld ? lc : ld;
    const float4 hab = ha > hb ? ha : hb, hcd = hc > hd ? hc : hd;
    union {
        float8 v;
        float a[8];
    } pair;
    pair.v.even = lab < lcd ? lab : lcd;
    pair.v.odd = hab > hcd ? hab : hcd;
    __global float *out = ssr_hiz + 2 * (npix + (y0 / 2) * ((width + 1) / 2) + x0 / 2);
    for (int k = 0; k < 2 * ((nl + 1) / 2); ++k) out[k] = pair.a[k];
}

/* hiz_spans over 8 x 2 pixels a work-item (rows 2 gy and 2 gy + 1 from x0 = 8 gx) in float8
 * lanes, for CPU devices, and from them the 4 cells of level 1 above them (hiz_reduce's min
 * and max of the 2 x 2 children that exist), so that level 1 is not read back from level 0;
 * global size (ceil(W / 8), ceil(H / 2)). A 1 x 1 image has no level 1. */
__kernel void hiz_spans8(__constant const Camera *cam, const int width, const int height,
                         __global const float *ssr_depth, __global const ushort *ssr_normal,
                         __global float *ssr_hiz) {
    const int x0 = 8 * get_global_id(0), y0 = 2 * get_global_id(1);
    if (x0 >= width || y0 >= height) return;
    if (width - x0 >= 8)
        hiz_spans8_block(cam, width, height, x0, y0, 8, ssr_depth, ssr_normal, ssr_hiz);
    else
        hiz_spans8_block(cam, width, height, x0, y0, width - x0, ssr_depth, ssr_normal, ssr_hiz);
}

/* Cell (x, y) of a level from the (up to) 2x2 cells below it, src_w x src_h cells at src_off:
 * (lowest, highest); a missing child repeats the one beside or above it. */
inline void hiz_reduce_cell(int src_w, int src_h, int src_off, int dst_w, int dst_off, int x, int y,
                            __global float *ssr_hiz) {
    const int x0 = 2 * x, y0 = 2 * y;
    const int x1 = x0 + 1 < src_w ? x0 + 1 : x0, y1 = y0 + 1 < src_h ? y0 + 1 : y0;
    __global const float *s = ssr_hiz + 2 * src_off;
    float2 a = vload2(y0 * src_w + x0, s), b = vload2(y0 * src_w + x1, s);
    float2 c = vload2(y1 * src_w + x0, s), d = vload2(y1 * src_w + x1, s);
    float lo = fmin(fmin(a.x, b.x), fmin(c.x, d.x));
    float hi = fmax(fmax(a.y, b.y), fmax(c.y, d.y));
    vstore2((float2)(lo, hi), y * dst_w + x, ssr_hiz + 2 * dst_off);
}

__kernel void hiz_reduce(const int src_w, const int src_h, const int src_off, const int dst_w,
                         const int dst_h, const int dst_off, __global float *ssr_hiz) {
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= dst_w || y >= dst_h) return;
    hiz_reduce_cell(src_w, src_h, src_off, dst_w, dst_off, x, y, ssr_hiz);
}

/* The top levels of a pyramid in one launch of one work-group: n levels, each from the one
 * below (src_w x src_h cells at src_off, the next right after it: hiz_levels), the group's
 * work-items striding over a level's cells, a barrier between levels. A launch a level costs
 * more host and driver time than these small levels' work (PoCL: ~30 us a command). */
#define HIZ_TOP_MAX_LEVELS 16
#define HIZ_REDUCE_TOP(NAME, CELL)                                                             \
    __kernel void NAME(int src_w, int src_h, int src_off, const int n, __global float *pyramid) { \
        const int levels = n < HIZ_TOP_MAX_LEVELS ? n : HIZ_TOP_MAX_LEVELS;                   \
        for (int l = 0; l < levels; ++l) {                                                    \
            const int dst_w = (src_w + 1) / 2, dst_h = (src_h + 1) / 2;                       \
            const int dst_off = src_off + src_w * src_h;                                      \
            for (int c = get_local_id(0); c < dst_w * dst_h; c += get_local_size(0))          \
                CELL(src_w, src_h, src_off, dst_w, dst_off, c % dst_w, c / dst_w, pyramid);   \
            barrier(CLK_GLOBAL_MEM_FENCE);                                                    \
            src_w = dst_w;                                                                    \
            src_h = dst_h;                                                                    \
            src_off = dst_off;                                                                \
        }                                                                                     \
    }
HIZ_REDUCE_TOP(hiz_reduce_top, hiz_reduce_cell)

/* The colour pyramid of cone-traced glossy reflections (SSR_CONE in ssr.cl), laid out as the
 * depth pyramid (hiz_levels) with 3 floats a cell but from level 1 on (pyramid_levels(W, H, 1):
 * level 1 at offset 0): its level 0 would be the lit colour itself, which the cone reads from
 * ssr_color (half; Inf clamped to +-65504 and NaN to 0, as the mirror lookup does), so it is
 * not copied. Each level is the mean of the (up to) 2x2 cells below it. */

/* One pixel of ssr_color as level 0 of the pyramid (colour_half_range of common.h). */
inline float3 mips_texel(__global const half *ssr_color, int npix, int j) {
    return colour_half_range((float3)(vload_half(j, ssr_color), vload_half(npix + j, ssr_color),
                                      vload_half(2 * npix + j, ssr_color)));
}

/* colour_half_range over 8 lanes. */
LANES_INLINE float8 mips_half_range8(float8 v) {
    v = v == v ? v : 0.0f;
    return v < -65504.0f ? -65504.0f : v > 65504.0f ? 65504.0f : v;
}

/* Level 1 (dst_w x dst_h cells at offset 0) straight from ssr_color: mips_reduce's sum of the
 * 2x2 children in its order (a missing child repeats the one beside or above it), times 1/4. */
__kernel void mips_level1(const int width, const int height, const int dst_w, const int dst_h,
                          __global const half *ssr_color, __global float *ssr_color_mips) {
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= dst_w || y >= dst_h) return;
    const int npix = width * height;
    const int x0 = 2 * x, y0 = 2 * y;
    const int x1 = x0 + 1 < width ? x0 + 1 : x0, y1 = y0 + 1 < height ? y0 + 1 : y0;
    float3 c = mips_texel(ssr_color, npix, y0 * width + x0) + mips_texel(ssr_color, npix, y0 * width + x1) +
               mips_texel(ssr_color, npix, y1 * width + x0) + mips_texel(ssr_color, npix, y1 * width + x1);
    vstore3(0.25f * c, y * dst_w + x, ssr_color_mips);
}

/* The body of mips_level1_8 for the nl pixels of its rows from x0 (nl = 8 a constant for a
 * full block, as in hiz_spans8). */
LANES_INLINE void mips_level1_8_block(const int width, const int height, const int dst_w,
                                      const int x0, const int y0, const int nl,
                                      __global const ushort *ssr_color, __global float *ssr_color_mips) {
    const int npix = width * height;
    const int ya = y0 * width + x0, yb = (y0 + 1 < height ? y0 + 1 : y0) * width + x0;
    const int4 odd_in = (int4)(1, 3, 5, 7) < (int4)(nl); /* else the child beside repeats */
    union {
        float4 v;
        float a[4];
    } m[3];
    for (int ch = 0; ch < 3; ++ch) {
        const float8 r0 = mips_half_range8(
            lanes_half_to_float(convert_uint8(LANES_LOAD(ushort8, ssr_color + ch * npix + ya, nl))));
        const float8 r1 = mips_half_range8(
            lanes_half_to_float(convert_uint8(LANES_LOAD(ushort8, ssr_color + ch * npix + yb, nl))));
        const float4 s = r0.even + (odd_in ? r0.odd : r0.even) + r1.even + (odd_in ? r1.odd : r1.even);
        m[ch].v = 0.25f * s;
    }
    __global float *out = ssr_color_mips + 3 * ((y0 / 2) * dst_w + x0 / 2);
    const int n = (nl + 1) / 2;
    for (int k = 0; k < n; ++k) {
        out[3 * k] = m[0].a[k];
        out[3 * k + 1] = m[1].a[k];
        out[3 * k + 2] = m[2].a[k];
    }
}

/* mips_level1 for CPU devices: the 4 cells over 8 x 2 pixels a work-item (the rows 2 gy and
 * 2 gy + 1 from x0 = 8 gx), in float8 lanes (PoCL does not vectorise across work-items);
 * global size (ceil(W / 8), ceil(H / 2)); the same sums, bit for bit. */
__kernel void mips_level1_8(const int width, const int height, const int dst_w, const int dst_h,
                            __global const ushort *ssr_color, __global float *ssr_color_mips) {
    const int x0 = 8 * get_global_id(0), y0 = 2 * get_global_id(1);
    if (x0 >= width || y0 >= height) return;
    if (width - x0 >= 8)
        mips_level1_8_block(width, height, dst_w, x0, y0, 8, ssr_color, ssr_color_mips);
    else
        mips_level1_8_block(width, height, dst_w, x0, y0, width - x0, ssr_color, ssr_color_mips);
}

/* Cell (x, y) of a colour level: the mean of the (up to) 2x2 cells below it. */
inline void mips_reduce_cell(int src_w, int src_h, int src_off, int dst_w, int dst_off, int x, int y,
                             __global float *ssr_color_mips) {
    const int x0 = 2 * x, y0 = 2 * y;
    const int x1 = x0 + 1 < src_w ? x0 + 1 : x0, y1 = y0 + 1 < src_h ? y0 + 1 : y0;
    __global const float *s = ssr_color_mips + 3 * src_off;
    float3 c = vload3(y0 * src_w + x0, s) + vload3(y0 * src_w + x1, s) +
               vload3(y1 * src_w + x0, s) + vload3(y1 * src_w + x1, s);
    vstore3(0.25f * c, y * dst_w + x, ssr_color_mips + 3 * dst_off);
}

__kernel void mips_reduce(const int src_w, const int src_h, const int src_off, const int dst_w,
                          const int dst_h, const int dst_off, __global float *ssr_color_mips) {
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= dst_w || y >= dst_h) return;
    mips_reduce_cell(src_w, src_h, src_off, dst_w, dst_off, x, y, ssr_color_mips);
}

HIZ_REDUCE_TOP(mips_reduce_top, mips_reduce_cell)
