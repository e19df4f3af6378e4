/* lighting.cl: the lighting pass. Direct light of every G-buffer pixel from the scene's point
 * and directional lights (BRDF and light loop in shading.h), plus the ambient environment term
 * env * base_color * (1 - metalness) * occlusion. Background pixels (depth +inf, also NaN or
 * <= 0) get the environment colour.
 *
 * Reads:  camera (its position gives the view direction), lights (LIGHT_FLOATS = 16 floats a
 *         light, layout in shading.h / ssr_cl.passes.lighting.pack_lights), the environment
 *         colour, BVH nodes and triangles (only with -DHAS_SHADOWS=1), and the planar G-buffer
 *         images depth (1), normal (3), position (3), albedo (3), orm (3).
 * Writes: direct (3 planes, float32): outgoing radiance towards the camera; finite, >= 0;
 *         with -DHAS_EMISSION=1 it adds the G-buffer's emission image (emissive surfaces).
 *         reflect_weight (4 planes, half): what the merge multiplies the reflection by, and
 *         the roughness it compares with its cut-off (kernels/merge.cl), so that the merge
 *         reads 8 bytes a pixel of it instead of 40 of the G-buffer.
 *         With -DSHADE_SPLIT=1 (SSR re-shades its hits, kernels/ssr.cl SSR_RESHADE) also
 *         diffuse (3 planes, float32): direct without the lights' specular reflection, the
 *         part of it that does not depend on the view (environment on the background); and
 *         with -DHAS_SHADOWS=1 light_mask (uint32): bit k set when light k < 32 is not
 *         shadowed at the pixel (shading.h LightParts; without shadows every bit would be).
 *         With -DLIGHT_PACK=1 the pass also does the SSR input pack (kernels/pack.cl, the same
 *         maths: kernels/pack.h) on the values it has in registers: ssr_depth, ssr_normal,
 *         ssr_material, ssr_color (from direct, or from diffuse with SHADE_SPLIT) and, with
 *         SHADE_SPLIT, ssr_f0; the diffuse planes are then not written (only the pack read
 *         them). This saves the pack pass's 48 bytes a pixel of reads.
 * Build options: -DN_LIGHTS=<count> (light loop with a constant trip count, unrolled),
 *         -DHAS_SHADOWS=0|1, -DSHADE_LANES=1|8, -DBVH_ALPHA=1 (shadow rays pass through the
 *         cut-out texels of alphaMode MASK materials: the texture arguments are read).
 *
 * Work-items: with SHADE_LANES = L, work-item (xb, y) shades pixels x = L*xb ... L*xb + L-1 of
 * row y (the host launches ceil(width / L) x height items); L = 8 on CPU devices (block
 * access: LOAD / STORE in shading.h; a point light's shadow rays go as one packet). The body has no branch apart from the bounds guard, the partial block and
 * the shadow rays: every pixel is shaded (inputs are sanitised in shade_point_v3) and the
 * background is a select.
 */
#include "common.h"
#include "shading.h"

#ifndef LIGHT_PACK
#define LIGHT_PACK 0
#endif
#define LANES_WIDTH SHADE_LANES
#include "pack.h" /* half conversions for reflect_weight; with LIGHT_PACK, the pack's maths */

#ifndef HAS_EMISSION
#define HAS_EMISSION 0
#endif
#ifndef SHADE_SPLIT
#define SHADE_SPLIT 0
#endif
#ifndef SHADE_MASK
#define SHADE_MASK 1
#endif
/* the mask is written when the host asks for it (-DSHADE_MASK, the port exists) and shadow rays run */
#define SHADE_MASK_OUT (SHADE_SPLIT && HAS_SHADOWS && SHADE_MASK)
/* the diffuse planes are written for the separate pack pass only */
#define SHADE_DIFFUSE_OUT (SHADE_SPLIT && !LIGHT_PACK)

/* a half plane's value of this block of pixels */
#if SHADE_LANES == 1
#define STORE_HALF(buf, c, v) ((buf)[(c) * npix + i0] = (ushort)(v))
#else
#define STORE_HALF(buf, c, v) LANES_STORE(ushort, (buf) + (c) * npix + i0, (v), n)
#endif
/* The merge's reflection weight of this block (merge.cl): LightParts.reflect on geometry, 0
 * on the background, and the roughness (pack_roughness: [0, 1], NaN -> 1), -1 on the
 * background; weights are in [0, 1], so the half conversion needs no clamp. */
#define LIGHT_REFLECT_WEIGHT(geometry, w, roughness)                                         \
    do {                                                                                     \
        Vec3 w_ = v3_select(geometry, (w), v3s(0.0f));                                       \
        STORE_HALF(reflect_weight, 0, lanes_float_to_half(w_.x));                            \
        STORE_HALF(reflect_weight, 1, lanes_float_to_half(w_.y));                            \
        STORE_HALF(reflect_weight, 2, lanes_float_to_half(w_.z));                            \
        lanef r_ = pack_roughness(roughness);                                                \
        STORE_HALF(reflect_weight, 3, lanes_float_to_half(sh_sel(geometry, r_, (sfloat)(-1.0f)))); \
    } while (0)
#if LIGHT_PACK
/* The pack of this block (the SSR inputs), from the G-buffer values as read and the colour
 * that the pack would read (direct, or diffuse when SSR re-shades). */
#if SHADE_SPLIT
#define LIGHT_PACK_F0(base, metal)                                                           \
    do {                                                                                     \
        laneu f0r = pack_f0((base).x, metal), f0g = pack_f0((base).y, metal);                \
        laneu f0b = pack_f0((base).z, metal);                                                \
        STORE_HALF(ssr_f0, 0, f0r);                                                          \
        STORE_HALF(ssr_f0, 1, f0g);                                                          \
        STORE_HALF(ssr_f0, 2, f0b);                                                          \
    } while (0)
#else
#define LIGHT_PACK_F0(base, metal) do { } while (0)
#endif
#define LIGHT_PACK_TAIL(z, nrm, base, roughness, metalness, col)                             \
    do {                                                                                     \
        STORE(ssr_depth, 0, pack_depth(z));                                                  \
        laneu hx, hy;                                                                        \
        pack_normal((nrm).x, (nrm).y, (nrm).z, &hx, &hy);                                    \
        STORE_HALF(ssr_normal, 0, hx);                                                       \
        STORE_HALF(ssr_normal, 1, hy);                                                       \
        lanef pm = pack_metalness(metalness);                                                \
        laneu hr = lanes_float_to_half(pack_roughness(roughness)), hm = lanes_float_to_half(pm); \
        STORE_HALF(ssr_material, 0, hr);                                                     \
        STORE_HALF(ssr_material, 1, hm);                                                     \
        laneu cr = pack_color((col).x), cg = pack_color((col).y), cb = pack_color((col).z);  \
        STORE_HALF(ssr_color, 0, cr);                                                        \
        STORE_HALF(ssr_color, 1, cg);                                                        \
        STORE_HALF(ssr_color, 2, cb);                                                        \
        LIGHT_PACK_F0(base, pm);                                                             \
    } while (0)
#endif

__kernel void lighting(__constant const Camera *cam,
                       __global const float *lights, const int n_lights,
                       const float env_r, const float env_g, const float env_b,
                       __global const BvhNode *nodes, __global const float4 *tris,
                       /* alpha-masked shadow casters (read only with -DBVH_ALPHA=1) */
                       __global const float *tri_uv, __global const int *tri_material,
                       __global const float *mat_maps, __global const half *texels,
                       __global const int *tex_info,
                       const int width, const int height,
                       __global const float *depth,
                       __global const float *normal,
                       __global const float *position,
                       __global const float *albedo,
                       __global const float *orm,
#if HAS_EMISSION
                       __global const float *emission,
#endif
                       __global float *direct, __global ushort *reflect_weight
#if SHADE_DIFFUSE_OUT
                       , __global float *diffuse
#endif
#if SHADE_MASK_OUT
                       , __global uint *light_mask
#endif
#if LIGHT_PACK
                       , __global float *ssr_depth, __global ushort *ssr_normal,
                       __global ushort *ssr_material, __global ushort *ssr_color
#if SHADE_SPLIT
                       , __global ushort *ssr_f0
#endif
#endif
                       ) {
    SHADE_BLOCK_BEGIN;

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
#if HAS_SHADOWS && SHADE_LANES == 1
    if (!geometry) { /* no shadow rays for the background */
        STORE(direct, 0, env.x);
        STORE(direct, 1, env.y);
        STORE(direct, 2, env.z);
        LIGHT_REFLECT_WEIGHT(geometry, v3s(0.0f), roughness);
#if SHADE_DIFFUSE_OUT
        STORE(diffuse, 0, env.x);
        STORE(diffuse, 1, env.y);
        STORE(diffuse, 2, env.z);
#endif
#if SHADE_MASK_OUT
        light_mask[i0] = 0xffffffffu;
#endif
#if LIGHT_PACK
        LIGHT_PACK_TAIL(z, nrm, base, roughness, metalness, env);
#endif
        return;
    }
#endif

    LightParts parts = shade_point_parts_v3(p, nrm, v3_sub(eye, p), base, roughness, metalness,
                                            occlusion, lights, n_lights, env, nodes, tris,
                                            geometry BVH_ALPHA_ARGS);
    Vec3 c = parts.total;
#if SHADE_SPLIT
    Vec3 dif = parts.diffuse;
#endif
#if HAS_EMISSION
    Vec3 emit = v3(sh_finite_pos(LOAD(emission, 0)), sh_finite_pos(LOAD(emission, 1)),
                   sh_finite_pos(LOAD(emission, 2)));
    c = v3_add(c, emit);
#if SHADE_SPLIT
    dif = v3_add(dif, emit);
#endif
#endif
    c = v3_select(geometry, c, env);
    STORE(direct, 0, c.x);
    STORE(direct, 1, c.y);
    STORE(direct, 2, c.z);
    LIGHT_REFLECT_WEIGHT(geometry, parts.reflect, roughness);
#if SHADE_SPLIT
    dif = v3_select(geometry, dif, env);
#endif
#if SHADE_DIFFUSE_OUT
    STORE(diffuse, 0, dif.x);
    STORE(diffuse, 1, dif.y);
    STORE(diffuse, 2, dif.z);
#endif
#if SHADE_MASK_OUT
#if SHADE_LANES == 1
    light_mask[i0] = geometry ? (uint)parts.mask : 0xffffffffu;
#else /* the mask's bits through the float block store */
    STORE((__global float *)light_mask, 0, as_float8(sh_seli(geometry, parts.mask, (int8)(-1))));
#endif
#endif
#if LIGHT_PACK
#if SHADE_SPLIT
    LIGHT_PACK_TAIL(z, nrm, base, roughness, metalness, dif);
#else
    LIGHT_PACK_TAIL(z, nrm, base, roughness, metalness, c);
#endif
#endif
}
