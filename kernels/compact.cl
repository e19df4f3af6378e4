/* compact.cl: which parts of the frame the SSR pass needs (leave out what a frame does not).
 *
 * One work-item per 8-pixel row segment (the unit ssr_linear8 marches). A pixel is reflective
 * when its depth is finite and its roughness is under the cut-off. Reads the packed SSR inputs
 * (ssr_depth, ssr_normal, ssr_material) and the camera; writes
 *   segments[k]  index y * ceil(width / 8) + x / 8 of each segment with a reflective pixel,
 *                in no particular order (each segment is marched independently);
 *   region[0]    the number of such segments,
 *   region[1,2]  first and last row holding a reflective pixel,
 *   region[3,4]  first and last row the reflected rays can reach on screen.
 * The host resets region to {0, INT_MAX, -1, INT_MAX, -1} before the launch.
 *
 * Reach: a ray from view-space P along R is marched at most `reach` metres (the host passes
 * min(MaxDistance, max_steps * RayStepLength) for the linear march, MaxDistance for the DDA,
 * both capped at twice the far plane), clipped to the near plane. A straight segment in front
 * of the camera projects to the straight screen segment between its projected ends, so the
 * rows between the two ends (plus a margin of two rows for refinement, jitter and rounding)
 * hold every depth and colour texel the march can read.
 */
#include "common.h"

#define ROW_MARGIN 2

__kernel void ssr_compact(__constant const Camera *cam, const int width, const int height,
                          const float roughness_cutoff, const float reach,
                          __global const float *ssr_depth, __global const ushort *ssr_normal,
                          __global const ushort *ssr_material, __global int *segments,
                          __global int *region) {
    const int sx = get_global_id(0), y = get_global_id(1);
    const int segs_per_row = (width + 7) / 8;
    if (sx >= segs_per_row || y >= height) return;
    const int npix = width * height;
    __global const half *nrm = (__global const half *)ssr_normal;
    __global const half *mat = (__global const half *)ssr_material;
    const float near = cam->near_plane;

    int any = 0;
    float row_lo = INFINITY, row_hi = -INFINITY;
    for (int k = 0; k < 8; ++k) {
        const int x = sx * 8 + k;
        if (x >= width) break;
        const int i = y * width + x;
        const float d = ssr_depth[i];
        const float rough = vload_half(i, mat);
        if (!(isfinite(d) && d > 0.0f && rough < roughness_cutoff)) continue;
        any = 1;
        float3 p = reconstruct_view_pos(cam, x, y, d);
        float3 n = mat4_dir(cam->world_to_view, oct_decode((float2)(vload_half(i, nrm), vload_half(npix + i, nrm))));
        float3 v = p / fmax(length(p), 1e-30f);
        float3 r = v - 2.0f * dot(v, n) * n;
        float len = reach;
        if (r.z > 1e-12f) len = fmin(len, (-near - p.z) / r.z * 0.999f); /* stop at the near plane */
        len = fmax(len, 0.0f);
        float3 e = p + r * len;
        float y0 = view_to_pixel(cam, p).y, y1 = view_to_pixel(cam, e).y;
        if (!isfinite(y1)) y1 = r.y > 0.0f ? -INFINITY : INFINITY; /* degenerate end: be conservative */
        row_lo = fmin(row_lo, fmin(y0, y1));
        row_hi = fmax(row_hi, fmax(y0, y1));
    }
    if (!any) return;
    const int k = atomic_inc(&region[0]);
    segments[k] = y * segs_per_row + sx;
    atomic_min(&region[1], y);
    atomic_max(&region[2], y);
    int lo = (int)clamp(floor(row_lo) - ROW_MARGIN, 0.0f, (float)(height - 1));
    int hi = (int)clamp(ceil(row_hi) + ROW_MARGIN, 0.0f, (float)(height - 1));
    atomic_min(&region[3], min(lo, y));
    atomic_max(&region[4], max(hi, y));
}
