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
 *     (direct holds the emission of emissive surfaces: the lighting pass adds it)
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
 *         -DSHADE_LANES=1|8: pixels a work-item (8 on CPU devices, explicit float8, as in
 *         lighting.cl; the host launches ceil(width / lanes) x height items).
 * Non-finite or negative inputs (SSR colour, direct) are replaced by 0 / the environment, so
 * the output is finite. Branch-free apart from the bounds guard and partial blocks.
 */
#include "common.h"
#include "shading.h"

#ifndef HAS_SSR
#define HAS_SSR 1
#endif


#if SHADE_LANES == 1
#define LANE_OFFSETS 0.0f
#define LOAD_HALF(buf, c) vload_half((c) * npix + i0, (buf))
#else
#define LANE_OFFSETS ((float8)(0.0f, 1.0f, 2.0f, 3.0f, 4.0f, 5.0f, 6.0f, 7.0f))
inline float8 gather_half8(__global const half *p, int n) {
    int m = n - 1;
#define LANE(k) vload_half((k) < m ? (k) : m, p)
    return (float8)(LANE(0), LANE(1), LANE(2), LANE(3), LANE(4), LANE(5), LANE(6), LANE(7));
#undef LANE
}
#define LOAD_HALF(buf, c)                                                                        \
    (full ? vload_half8(0, (buf) + (c) * npix + i0) : gather_half8((buf) + (c) * npix + i0, n))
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
    SHADE_BLOCK_BEGIN;

    const sfloat z = LOAD(depth, 0);
    const sint geometry = (z > 0.0f) & (z <= SHADING_MAX_FLOAT);
    const Vec3 env = v3(env_r, env_g, env_b);

    /* direction to the camera through the pixel centre: the view-space ray
     * (ndc_x t a, ndc_y t, -1) rotated to world */
    __constant const float *m = cam->view_to_world;
    sfloat ndc_x = 2.0f * ((float)x0 + 0.5f + LANE_OFFSETS) / cam->width - 1.0f;
    float ndc_y = 1.0f - 2.0f * ((float)y + 0.5f) / cam->height;
    sfloat dx = ndc_x * (cam->tan_half_fov_y * cam->aspect);
    float dy = ndc_y * cam->tan_half_fov_y;
    Vec3 d = v3(m[0] * dx + (m[1] * dy - m[2]), m[4] * dx + (m[5] * dy - m[6]),
                m[8] * dx + (m[9] * dy - m[10]));
    Vec3 v = v3_normalize_or(v3_neg(d), v3(0.0f, 0.0f, 1.0f));
    Vec3 nrm = v3_normalize_or(v3(LOAD(normal, 0), LOAD(normal, 1), LOAD(normal, 2)), v);
    sfloat n_dot_v = v3_dot(nrm, v);
    n_dot_v = sh_sel(n_dot_v < 0.0f, -n_dot_v, n_dot_v); /* two-sided, as in shading.h */

    Vec3 base = v3(sh_sat(LOAD(albedo, 0)), sh_sat(LOAD(albedo, 1)), sh_sat(LOAD(albedo, 2)));
    sfloat occlusion = sh_sat(LOAD(orm, 0));
    sfloat roughness = LOAD(orm, 1);
    sfloat metal = sh_sat(LOAD(orm, 2));
    Vec3 f0 = v3_add(v3s(0.04f), v3_scale(v3_sub(base, v3s(0.04f)), metal));
    Vec3 fresnel = v3_fresnel(f0, n_dot_v);

    Vec3 reflection = env;
#if HAS_SSR
    /* conf = 0 where the pixel is too rough: reflection = env, without a branch */
    sfloat conf = sh_sel(roughness < roughness_cutoff, sh_sat(LOAD_HALF(ssr, 3)), (sfloat)(0.0f));
    Vec3 s = v3(sh_finite_pos(LOAD_HALF(ssr, 0)), sh_finite_pos(LOAD_HALF(ssr, 1)),
                sh_finite_pos(LOAD_HALF(ssr, 2)));
    reflection = v3_add(v3_scale(s, conf), v3_scale(env, 1.0f - conf));
#endif
    Vec3 c = v3_add(v3(sh_finite_pos(LOAD(direct, 0)), sh_finite_pos(LOAD(direct, 1)),
                       sh_finite_pos(LOAD(direct, 2))),
                    v3_scale(v3_mul(fresnel, reflection), occlusion));
    c = v3_select(geometry, v3(sh_finite_pos(c.x), sh_finite_pos(c.y), sh_finite_pos(c.z)), env);
    STORE(beauty, 0, c.x);
    STORE(beauty, 1, c.y);
    STORE(beauty, 2, c.z);
    STORE(beauty, 3, sh_sel(geometry, (sfloat)(1.0f), (sfloat)(0.0f)));
}
