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
 *         -DHAS_SHADOWS=0|1.
 *
 * The body is branch-free apart from the bounds guard and the shadow rays: every pixel is
 * shaded (inputs are sanitised in shade_point_v3) and the background is a select; the maths is
 * scalar (Vec3 structs, no float3), so PoCL vectorises the work-group over pixels.
 */
#include "common.h"
#include "shading.h"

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
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= width || y >= height) return;
    const int npix = width * height;
    const int i = y * width + x;

    const float z = depth[i];
    const int geometry = z > 0.0f && z <= SHADING_MAX_FLOAT;
    Vec3 p = v3(PLANE(position, 0, i, npix), PLANE(position, 1, i, npix), PLANE(position, 2, i, npix));
    Vec3 n = v3(PLANE(normal, 0, i, npix), PLANE(normal, 1, i, npix), PLANE(normal, 2, i, npix));
    Vec3 base = v3(PLANE(albedo, 0, i, npix), PLANE(albedo, 1, i, npix), PLANE(albedo, 2, i, npix));
    float occlusion = PLANE(orm, 0, i, npix);
    float roughness = PLANE(orm, 1, i, npix);
    float metalness = PLANE(orm, 2, i, npix);
    Vec3 eye = v3(cam->position[0], cam->position[1], cam->position[2]);
    Vec3 env = v3(env_r, env_g, env_b);
#if HAS_SHADOWS
    if (!geometry) { /* no shadow rays for the background; the BVH walk stops vectorising anyway */
        PLANE(direct, 0, i, npix) = env.x;
        PLANE(direct, 1, i, npix) = env.y;
        PLANE(direct, 2, i, npix) = env.z;
        return;
    }
#endif

    Vec3 c = shade_point_v3(p, n, v3_sub(eye, p), base, roughness, metalness, occlusion, lights,
                            n_lights, env, nodes, tris);
    PLANE(direct, 0, i, npix) = geometry ? c.x : env.x;
    PLANE(direct, 1, i, npix) = geometry ? c.y : env.y;
    PLANE(direct, 2, i, npix) = geometry ? c.z : env.z;
}
