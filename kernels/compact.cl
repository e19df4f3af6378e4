/* compact.cl: which parts of the frame the SSR pass needs (leave out what a frame does not).
 *
 * One work-item per 8-pixel row segment (the unit ssr_linear8 marches), its 8 pixels in float8
 * lanes (lanes.h); work-groups of 64 segments of a row (COMPACT_GROUP_X x COMPACT_GROUP_Y, the
 * host's LOCAL). A pixel is reflective when its depth is finite and its roughness is under
 * the cut-off. Reads the packed SSR inputs (ssr_depth, ssr_normal, ssr_material) and the
 * camera; writes
 *   segments[k]  index y * ceil(width / 8) + x / 8 of each segment with a reflective pixel;
 *                a group's segments are contiguous and in local-id order (row-major within
 *                the group), the groups in the order they finish: no order is promised (each
 *                segment is marched independently);
 *   region[0]    the number of such segments,
 *   region[1,2]  first and last row holding a reflective pixel,
 *   region[3,4]  first and last row the reflected rays can reach on screen (COMPACT_REACH,
 *                the default; built with COMPACT_REACH 0, for frames that copy nothing to a
 *                second device, they stay at the reset, INT_MAX and -1).
 * The host resets region to {0, INT_MAX, -1, INT_MAX, -1} before the launch.
 *
 * Work-group reduction: each group's flags and reachable rows go to local memory; its first
 * work-item turns the flags into an exclusive prefix sum and min/max-reduces the rows, takes
 * the group's place in the list with one atomic_add on region[0] and folds the group's row
 * (it is one row) and reachable rows in with one atomic_min / atomic_max each (a group with no
 * reflective segment does nothing global); then every reflective segment writes its index at
 * base + its prefix.
 * Every work-item reaches both barriers (those past the image hold no segment).
 *
 * Reach: a ray from view-space P along R is marched at most `reach` metres (the host passes
 * min(MaxDistance, max_steps * RayStepLength) for the linear march, MaxDistance for the DDA,
 * both capped at twice the far plane), clipped to the near plane. A straight segment in front
 * of the camera projects to the straight screen segment between its projected ends, so the
 * rows between the two ends (plus a margin of two rows for refinement, jitter and rounding)
 * hold every depth and colour texel the march can read.
 */
#include "common.h"
#include "lanes.h"

#ifndef COMPACT_REACH
#define COMPACT_REACH 1
#endif
#define ROW_MARGIN 2
#define COMPACT_GROUP_X 64 /* the host's LOCAL (ssr_cl/passes/compact.py) */
#define COMPACT_GROUP_Y 1
#define COMPACT_GROUP (COMPACT_GROUP_X * COMPACT_GROUP_Y)
#if COMPACT_GROUP_Y != 1 || COMPACT_GROUP_X % 8 != 0
#error "compact.cl: a work-group is one row of a multiple of 8 segments"
#endif

/* The rows [*lo, *hi] (float, unclipped) that the reflected rays of the reflective lanes of a
 * segment can reach, with the expressions of the scalar functions of common.h
 * (reconstruct_view_pos, oct_decode, mat4_dir, view_to_pixel) lane by lane. */
LANES_INLINE void compact_reach_rows(__constant const Camera *cam, float8 pxc, float pyc, float8 d,
                                     float8 ex, float8 ey, int8 refl, float reach, float *lo,
                                     float *hi) {
    const float near = cam->near_plane;
    /* p = pixel_view_dir * d */
    float8 ndc_x = 2.0f * pxc / cam->width - 1.0f;
    float ndc_y = 1.0f - 2.0f * pyc / cam->height;
    float8 px = ndc_x * cam->tan_half_fov_y * cam->aspect * d;
    float8 py = ndc_y * cam->tan_half_fov_y * d;
    float8 pz = -1.0f * d;
    /* oct_decode, then to view space */
    float8 wz = 1.0f - lanes_abs(ex) - lanes_abs(ey);
    float8 t = -wz > 0.0f ? -wz : 0.0f;
    float8 wx = ex >= 0.0f ? ex - t : ex + t;
    float8 wy = ey >= 0.0f ? ey - t : ey + t;
    float8 il = 1.0f / sqrt(wx * wx + wy * wy + wz * wz);
    wx *= il;
    wy *= il;
    wz *= il;
    __constant const float *m = cam->world_to_view;
    float8 nx = m[0] * wx + m[1] * wy + m[2] * wz;
    float8 ny = m[4] * wx + m[5] * wy + m[6] * wz;
    float8 nz = m[8] * wx + m[9] * wy + m[10] * wz;
    float8 lp = sqrt(px * px + py * py + pz * pz);
    lp = lp > 1e-30f ? lp : 1e-30f;
    float8 vx = px / lp, vy = py / lp, vz = pz / lp;
    float8 vn2 = 2.0f * (vx * nx + vy * ny + vz * nz);
    float8 rx = vx - vn2 * nx, ry = vy - vn2 * ny, rz = vz - vn2 * nz;
    float8 len = reach;
    float8 to_near = (-near - pz) / rz * 0.999f; /* stop at the near plane */
    len = rz > 1e-12f && to_near < len ? to_near : len;
    len = len > 0.0f ? len : 0.0f;
    float8 qy = py + ry * len, qz = pz + rz * len;
    /* view_to_pixel(.).y of p and of the end q */
    float8 y0 = (1.0f - py * (1.0f / -pz) / cam->tan_half_fov_y) * 0.5f * cam->height;
    float8 y1 = (1.0f - qy * (1.0f / -qz) / cam->tan_half_fov_y) * 0.5f * cam->height;
    int8 fin = (y1 == y1) & (lanes_abs(y1) < INFINITY);
    y1 = fin ? y1 : ry > 0.0f ? (float8)(-INFINITY) : (float8)(INFINITY); /* be conservative */
    float8 a = y0 < y1 ? y0 : y1, b = y0 < y1 ? y1 : y0;
    a = refl ? a : INFINITY;
    b = refl ? b : -INFINITY;
    float4 a4 = a.lo < a.hi ? a.lo : a.hi, b4 = b.lo > b.hi ? b.lo : b.hi;
    float2 a2 = a4.lo < a4.hi ? a4.lo : a4.hi, b2 = b4.lo > b4.hi ? b4.lo : b4.hi;
    *lo = a2.x < a2.y ? a2.x : a2.y;
    *hi = b2.x > b2.y ? b2.x : b2.y;
}

__kernel __attribute__((reqd_work_group_size(COMPACT_GROUP_X, COMPACT_GROUP_Y, 1)))
void ssr_compact(__constant const Camera *cam, const int width, const int height,
                 const float roughness_cutoff, const float reach,
                 __global const float *ssr_depth, __global const ushort *ssr_normal,
                 __global const ushort *ssr_material, __global int *segments,
                 __global int *region) {
    const int sx = get_global_id(0), y = get_global_id(1);
    const int lid = get_local_id(0);
    const int segs_per_row = (width + 7) / 8;
    const int npix = width * height;

    /* this work-item's segment: reflective or not, and its row bounds */
    int flag = 0, r_lo = INT_MAX, r_hi = -1;
    if (sx < segs_per_row && y < height) {
        const int x0 = sx * 8, i0 = y * width + x0;
        const int nl = width - x0 < 8 ? width - x0 : 8;
        const int8 lane = (int8)(0, 1, 2, 3, 4, 5, 6, 7);
        float8 d = LANES_LOAD(float8, ssr_depth + i0, nl);
        float8 rough = lanes_half_to_float(LANES_LOAD(uint8, ssr_material + i0, nl));
        int8 refl = (lane < nl) & (d > 0.0f) & (d < INFINITY) & (rough < roughness_cutoff);
        if (lanes_any(refl)) {
            flag = 1;
            r_lo = r_hi = y;
#if COMPACT_REACH
            float8 ex = lanes_half_to_float(LANES_LOAD(uint8, ssr_normal + i0, nl));
            float8 ey = lanes_half_to_float(LANES_LOAD(uint8, ssr_normal + npix + i0, nl));
            const float8 pxc = (float8)((float)x0) + (float8)(0.5f, 1.5f, 2.5f, 3.5f, 4.5f, 5.5f, 6.5f, 7.5f);
            float row_lo, row_hi;
            compact_reach_rows(cam, pxc, (float)y + 0.5f, d, ex, ey, refl, reach, &row_lo, &row_hi);
            int lo = (int)clamp(floor(row_lo) - ROW_MARGIN, 0.0f, (float)(height - 1));
            int hi = (int)clamp(ceil(row_hi) + ROW_MARGIN, 0.0f, (float)(height - 1));
            r_lo = min(lo, y);
            r_hi = max(hi, y);
#endif
        }
    }

    /* the group's exclusive prefix sum of the flags and min / max of the reachable rows, in
     * local memory: one work-item walks the group's 64 flags (a serial walk of 64 costs less
     * on a CPU device than the 6 barrier rounds of a tree scan, and is short on a GPU) and
     * reduces the bounds 8 at a time; the group is one row, so its reflective rows are y. */
    __local int s_cnt[COMPACT_GROUP];
    __local int8 s_rlo[COMPACT_GROUP / 8], s_rhi[COMPACT_GROUP / 8];
    __local int s_base;
    s_cnt[lid] = flag;
    ((__local int *)s_rlo)[lid] = r_lo;
    ((__local int *)s_rhi)[lid] = r_hi;
    barrier(CLK_LOCAL_MEM_FENCE);
    if (lid == 0) {
        int c = 0;
        for (int k = 0; k < COMPACT_GROUP; ++k) {
            const int fk = s_cnt[k];
            s_cnt[k] = c; /* exclusive prefix */
            c += fk;
        }
        if (c > 0) { /* the group's place in the list, and its rows folded in */
            s_base = atomic_add(&region[0], c);
            atomic_min(&region[1], y);
            atomic_max(&region[2], y);
#if COMPACT_REACH
            int8 lo8 = s_rlo[0], hi8 = s_rhi[0];
            for (int k = 1; k < COMPACT_GROUP / 8; ++k) {
                lo8 = s_rlo[k] < lo8 ? s_rlo[k] : lo8;
                hi8 = s_rhi[k] > hi8 ? s_rhi[k] : hi8;
            }
            int4 lo4 = lo8.lo < lo8.hi ? lo8.lo : lo8.hi, hi4 = hi8.lo > hi8.hi ? hi8.lo : hi8.hi;
            int2 lo2 = lo4.lo < lo4.hi ? lo4.lo : lo4.hi, hi2 = hi4.lo > hi4.hi ? hi4.lo : hi4.hi;
            atomic_min(&region[3], lo2.x < lo2.y ? lo2.x : lo2.y);
            atomic_max(&region[4], hi2.x > hi2.y ? hi2.x : hi2.y);
#endif
        }
    }
    barrier(CLK_LOCAL_MEM_FENCE);
    if (flag) segments[s_base + s_cnt[lid]] = y * segs_per_row + sx;
}
