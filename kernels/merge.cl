/* merge.cl: the merge pass. Adds the specular reflection of the environment or of the SSR
 * result to the lit image:
 *
 *   geometry pixel (weight.a >= 0):
 *     if HAS_SSR and roughness < roughness_cutoff:
 *         reflection = conf * ssr.rgb + (1 - conf) * env      conf = clamp(ssr.a, 0, 1)
 *     else
 *         reflection = env
 *     beauty.rgb = direct + weight.rgb * reflection,   beauty.a = 1
 *     (direct holds the emission of emissive surfaces: the lighting pass adds it)
 *   background pixel (weight.a < 0):
 *     beauty.rgb = env (what the lighting pass wrote as direct),   beauty.a = 0
 *
 * weight is reflect_weight, which the lighting pass writes as it shades the pixel (shading.h
 * LightParts.reflect): rgb = F_schlick(mix(0.04, albedo, metalness), n.v) x occlusion, with v
 * the direction from the surface point to the camera and n the normal turned towards it (as
 * the BRDF has them), and a = the roughness clamped to [0, 1] (NaN -> 1), -1 on the
 * background; 4 planes of half. Reading it instead of normal, depth, albedo and orm (float32)
 * takes the pass from 76 to 44 bytes a pixel, and the lighting pass has every term of it in
 * registers already.
 *
 * Reads:  env colour, roughness cut-off, the planar images direct (3, f32), reflect_weight
 *         (4, half) and, with -DHAS_SSR=1 (the default), ssr (4 planes of half: reflected
 *         radiance rgb, confidence), both read with vload_half.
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
#define LOAD_HALF(buf, c) vload_half((c) * npix + i0, (buf))
#else
inline float8 gather_half8(__global const half *p, int n) {
    int m = n - 1;
#define LANE(k) vload_half((k) < m ? (k) : m, p)
    return (float8)(LANE(0), LANE(1), LANE(2), LANE(3), LANE(4), LANE(5), LANE(6), LANE(7));
#undef LANE
}
#define LOAD_HALF(buf, c)                                                                        \
    (full ? vload_half8(0, (buf) + (c) * npix + i0) : gather_half8((buf) + (c) * npix + i0, n))
#endif

__kernel void merge(const float env_r, const float env_g, const float env_b,
                    const float roughness_cutoff,
                    const int width, const int height,
                    __global const float *direct,
                    __global const half *reflect_weight,
#if HAS_SSR
                    __global const half *ssr,
#endif
                    __global float *beauty) {
    SHADE_BLOCK_BEGIN;

    const sfloat roughness = LOAD_HALF(reflect_weight, 3);
    const sint geometry = roughness >= 0.0f;
    const Vec3 env = v3(env_r, env_g, env_b);
    const Vec3 weight = v3(LOAD_HALF(reflect_weight, 0), LOAD_HALF(reflect_weight, 1),
                           LOAD_HALF(reflect_weight, 2));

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
                    v3_mul(weight, reflection));
    c = v3_select(geometry, v3(sh_finite_pos(c.x), sh_finite_pos(c.y), sh_finite_pos(c.z)), env);
    STORE(beauty, 0, c.x);
    STORE(beauty, 1, c.y);
    STORE(beauty, 2, c.z);
    STORE(beauty, 3, sh_sel(geometry, (sfloat)(1.0f), (sfloat)(0.0f)));
}
