/* lighting.cl: the lighting pass. Direct light of every G-buffer pixel from the scene's point
 * and directional lights (BRDF and light loop in shading.h), plus the ambient environment term
 * env * base_color * (1 - metalness) * occlusion. Background pixels (depth +inf, also NaN or
 * <= 0) get the environment colour.
 *
 * Reads:  camera (its position gives the view direction), lights (LIGHT_FLOATS = 12 floats a
 *         light, layout in shading.h / ssr_cl.passes.lighting.pack_lights), the environment
 *         colour, BVH nodes and triangles (only with -DHAS_SHADOWS=1), and the planar G-buffer
 *         images depth (1), normal (3), position (3), albedo (3), orm (3).
 * Writes: direct (3 planes, float32): outgoing radiance towards the camera; finite, >= 0.
 * Build options: -DN_LIGHTS=<count> (light loop with a constant trip count, unrolled),
 *         -DHAS_SHADOWS=0|1, -DSHADE_LANES=1|8.
 *
 * Work-items: with SHADE_LANES = L, work-item (xb, y) shades pixels x = L*xb ... L*xb + L-1 of
 * row y (the host launches ceil(width / L) x height items). L = 8 (CPU devices, no shadows)
 * loads and stores 8 consecutive floats of each plane at once, and the last block
 * of a row, which may be partial, gathers lanes with clamped indices and stores only the lanes
 * inside the image. The body has no branch apart from the bounds guard, the partial block and
 * the shadow rays: every pixel is shaded (inputs are sanitised in shade_point_v3) and the
 * background is a select.
 */
#include "common.h"
#include "shading.h"

#if SHADE_LANES == 1
#define LOAD(buf, c) PLANE(buf, c, i0, npix)
#else
/* 8 consecutive floats. Written as scalar accesses, which LLVM merges into one unaligned
 * vector load / store: vload8, vstore8 and min are out-of-line calls in PoCL 3.0 from PyPI. */
inline float8 load8(__global const float *p) {
    return (float8)(p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7]);
}
inline void store8(__global float *p, float8 v) {
    p[0] = v.s0; p[1] = v.s1; p[2] = v.s2; p[3] = v.s3;
    p[4] = v.s4; p[5] = v.s5; p[6] = v.s6; p[7] = v.s7;
}
/* lanes [0, n) of a plane from pixel i0; lanes past n repeat the last pixel of the row */
inline float8 gather8(__global const float *p, int n) {
    int m = n - 1;
#define LANE(k) p[(k) < m ? (k) : m]
    return (float8)(LANE(0), LANE(1), LANE(2), LANE(3), LANE(4), LANE(5), LANE(6), LANE(7));
#undef LANE
}
inline void scatter8(__global float *p, int n, float8 v) {
    float t[8] = {v.s0, v.s1, v.s2, v.s3, v.s4, v.s5, v.s6, v.s7};
    for (int k = 0; k < n; ++k) p[k] = t[k];
}
#define LOAD(buf, c) (full ? load8((buf) + (c) * npix + i0) : gather8((buf) + (c) * npix + i0, n))
#endif

__kernel void lighting(__constant const Camera *cam,
                       __global const float *lights, const int n_lights,
                       const float env_r, const float env_g, const float env_b,
                       __global const BvhNode *nodes, __global const float4 *tris,
                       const int width, const int height,
                       __global const float *depth,
                       __global const float *normal,
                       __global const float *position,
                       __global const float *albedo,
                       __global const float *orm,
                       __global float *direct) {
    const int xb = get_global_id(0), y = get_global_id(1);
    const int x0 = xb * SHADE_LANES;
    if (x0 >= width || y >= height) return;
    const int npix = width * height;
    const int i0 = y * width + x0;
#if SHADE_LANES != 1
    const int n = width - x0 < SHADE_LANES ? width - x0 : SHADE_LANES;
    const int full = n == SHADE_LANES;
#endif

    const sfloat z = LOAD(depth, 0);
    const sint geometry = (z > 0.0f) & (z <= SHADING_MAX_FLOAT);
    Vec3 p = v3(LOAD(position, 0), LOAD(position, 1), LOAD(position, 2));
    Vec3 nrm = v3(LOAD(normal, 0), LOAD(normal, 1), LOAD(normal, 2));
    Vec3 base = v3(LOAD(albedo, 0), LOAD(albedo, 1), LOAD(albedo, 2));
    sfloat occlusion = LOAD(orm, 0);
    sfloat roughness = LOAD(orm, 1);
    sfloat metalness = LOAD(orm, 2);
    Vec3 eye = v3(cam->position[0], cam->position[1], cam->position[2]);
    Vec3 env = v3(env_r, env_g, env_b);
#if HAS_SHADOWS
    if (!geometry) { /* no shadow rays for the background */
        PLANE(direct, 0, i0, npix) = env.x;
        PLANE(direct, 1, i0, npix) = env.y;
        PLANE(direct, 2, i0, npix) = env.z;
        return;
    }
#endif

    Vec3 c = shade_point_v3(p, nrm, v3_sub(eye, p), base, roughness, metalness, occlusion, lights,
                            n_lights, env, nodes, tris);
    c = v3_select(geometry, c, env);
#if SHADE_LANES == 1
    PLANE(direct, 0, i0, npix) = c.x;
    PLANE(direct, 1, i0, npix) = c.y;
    PLANE(direct, 2, i0, npix) = c.z;
#else
    if (full) {
        store8(direct + i0, c.x);
        store8(direct + npix + i0, c.y);
        store8(direct + 2 * npix + i0, c.z);
    } else {
        scatter8(direct + i0, n, c.x);
        scatter8(direct + npix + i0, n, c.y);
        scatter8(direct + 2 * npix + i0, n, c.z);
    }
#endif
}
