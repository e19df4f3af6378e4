/* merge.cl: the merge pass. Adds the specular reflection of the environment or of the SSR
 * result to the lit image:
 *
 *   geometry pixel (0 < depth < inf):
 *     n.v       = cos of the angle between the (two-sided) normal and the direction to the camera
 *     f0        = mix(0.04, albedo, metalness)
 *     if HAS_SSR and roughness < roughness_cutoff:
 *         reflection = conf * ssr.rgb + (1 - conf) * env      conf = clamp(ssr.a, 0, 1)
 *     else
 *         reflection = env
 *     beauty.rgb = direct + F_schlick(f0, n.v) * occlusion * reflection,   beauty.a = 1
 *   background pixel (depth +inf, NaN or <= 0):
 *     beauty.rgb = env (what the lighting pass wrote as direct),   beauty.a = 0
 *
 * Reads:  camera (view direction per pixel), env colour, roughness cut-off, the planar images
 *         direct (3, f32), normal (3, f32), depth (1, f32), albedo (3, f32), orm (3, f32) and,
 *         with -DHAS_SSR=1 (the default), ssr (4 planes of half: reflected radiance rgb,
 *         confidence) read with vload_half.
 * Writes: beauty (4 planes, f32): RGB and A (1 on geometry, 0 on the background).
 * Build options: -DHAS_SSR=0 merges without SSR (first frame of the pipelined hybrid, scenes
 *         without reflective surfaces): no ssr argument, reflection = env everywhere.
 * Non-finite or negative inputs (SSR colour, direct) are replaced by 0 / the environment, so
 * the output is finite.
 */
#include "common.h"
#include "shading.h"

#ifndef HAS_SSR
#define HAS_SSR 1
#endif

__kernel void merge(__constant const Camera *cam,
                    const float env_r, const float env_g, const float env_b,
                    const float roughness_cutoff,
                    const int width, const int height,
                    __global const float *direct,
                    __global const float *normal,
                    __global const float *depth,
                    __global const float *albedo,
                    __global const float *orm,
#if HAS_SSR
                    __global const half *ssr,
#endif
                    __global float *beauty) {
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= width || y >= height) return;
    const int npix = width * height;
    const int i = y * width + x;

    const float z = depth[i];
    const int geometry = z > 0.0f && z <= SHADING_MAX_FLOAT;
    const Vec3 env = v3(env_r, env_g, env_b);

    /* direction to the camera through the pixel centre, in scalar form (float3 maths stops
     * PoCL's vectoriser): the view-space ray (ndc_x t a, ndc_y t, -1) rotated to world */
    __constant const float *m = cam->view_to_world;
    float ndc_x = 2.0f * ((float)x + 0.5f) / cam->width - 1.0f;
    float ndc_y = 1.0f - 2.0f * ((float)y + 0.5f) / cam->height;
    float dx = ndc_x * cam->tan_half_fov_y * cam->aspect, dy = ndc_y * cam->tan_half_fov_y;
    Vec3 d = v3(m[0] * dx + m[1] * dy - m[2], m[4] * dx + m[5] * dy - m[6], m[8] * dx + m[9] * dy - m[10]);
    Vec3 v = v3_normalize_or(v3_neg(d), v3(0.0f, 0.0f, 1.0f));
    Vec3 n = v3_normalize_or(v3(PLANE(normal, 0, i, npix), PLANE(normal, 1, i, npix),
                                PLANE(normal, 2, i, npix)), v);
    float n_dot_v = v3_dot(n, v);
    n_dot_v = n_dot_v < 0.0f ? -n_dot_v : n_dot_v; /* two-sided, as in shading.h */

    Vec3 base = v3(sh_sat(PLANE(albedo, 0, i, npix)), sh_sat(PLANE(albedo, 1, i, npix)),
                   sh_sat(PLANE(albedo, 2, i, npix)));
    float occlusion = sh_sat(PLANE(orm, 0, i, npix));
    float roughness = PLANE(orm, 1, i, npix);
    float metal = sh_sat(PLANE(orm, 2, i, npix));
    Vec3 f0 = v3_add(v3s(0.04f), v3_scale(v3_sub(base, v3s(0.04f)), metal));
    Vec3 fresnel = v3_fresnel(f0, n_dot_v);

    Vec3 reflection = env;
#if HAS_SSR
    /* conf = 0 where the pixel is too rough: reflection = env, without a branch */
    float conf = roughness < roughness_cutoff ? sh_sat(vload_half(3 * npix + i, ssr)) : 0.0f;
    Vec3 s = v3(sh_finite_pos(vload_half(i, ssr)), sh_finite_pos(vload_half(npix + i, ssr)),
                sh_finite_pos(vload_half(2 * npix + i, ssr)));
    reflection = v3_add(v3_scale(s, conf), v3_scale(env, 1.0f - conf));
#endif
    Vec3 c = v3_add(v3(sh_finite_pos(PLANE(direct, 0, i, npix)),
                       sh_finite_pos(PLANE(direct, 1, i, npix)),
                       sh_finite_pos(PLANE(direct, 2, i, npix))),
                    v3_scale(v3_mul(fresnel, reflection), occlusion));
    PLANE(beauty, 0, i, npix) = geometry ? sh_finite_pos(c.x) : env.x;
    PLANE(beauty, 1, i, npix) = geometry ? sh_finite_pos(c.y) : env.y;
    PLANE(beauty, 2, i, npix) = geometry ? sh_finite_pos(c.z) : env.z;
    PLANE(beauty, 3, i, npix) = geometry ? 1.0f : 0.0f;
}
