/* reference.cl: the ray-traced reference reflection, ground truth for the SSR pass.
 *
 * For every reflective pixel (geometry, roughness < roughness_cutoff): V points from the
 * surface to the camera, N is the G-buffer normal (flipped towards V: two-sided), and the
 * mirror ray R = reflect(-V, N) = -V + 2 (N.V) N starts at the position offset along N by
 * REF_BIAS * (1 + max|p|). Its nearest hit in the BVH is shaded with shade_point (shading.h),
 * viewed along -R, with the hit triangle's material and interpolated corner normals; a miss
 * sees the environment colour.
 *
 * Reads:  camera, lights (16 floats a light, shading.h), env colour, roughness cut-off, BVH
 *         nodes, triangles, corner normals, per-triangle material, material table (8 floats:
 *         base_color.rgb, roughness, metalness, occlusion, 0, 0), and the planar G-buffer
 *         images depth (1), normal (3), position (3), orm (3).
 * Glossy (spp > 1, roughness > 0.01): the reflected radiance is the GGX lobe's average instead:
 * spp directions sampled from the distribution of visible normals (Heitz, "Sampling the GGX
 * Distribution of Visible Normals", JCGT 2018; alpha = roughness^2 as in glTF) with a
 * deterministic hash of the pixel and the sample, each traced and shaded as the mirror ray
 * is, weighted by the Smith masking of the reflected direction G1(l) (the estimator's weight
 * f (n.l) / pdf without the Fresnel term, which the merge pass applies); rgb is the weighted
 * mean, A the weighted share of the samples whose hit is visible on screen. spp <= 1 or a
 * smoother surface: the mirror ray alone, as before.
 * Writes: ref (4 planes, f32): rgb = reflected radiance; A = 1 when the hit point is visible on
 *         screen (in front of the near plane, inside the image, and its view depth matches,
 *         within 1% + 1e-3 m, either the G-buffer depth of the pixel it projects to or the
 *         depth interpolated (bilinear in 1/depth, exact on a plane) from the four pixel
 *         centres around it: on oblique faces depth changes by more than 1% within a pixel),
 *         else 0 (misses too).
 *         Non-reflective and background pixels: rgb 0, A 0.
 * Build options: -DN_LIGHTS, -DHAS_SHADOWS as for the lighting pass; -DHAS_TEXTURES, -DHAS_EMISSION,
 *         -DBVH_ALPHA: reflected hits shaded with their textures and emission, rays through
 *         cut-out texels.
 */
#include "common.h"
#ifndef HAS_TEXTURES
#define HAS_TEXTURES 0
#endif
#ifndef HAS_EMISSION
#define HAS_EMISSION 0
#endif
#if HAS_TEXTURES || HAS_EMISSION
#include "texture.h"
#endif
#include "shading.h"

#define REF_BIAS 1e-4f
#define REF_DEPTH_REL 0.01f
#define REF_DEPTH_ABS 1e-3f

#define REF_MAX_SPP 1024

/* The radiance seen along the ray (o, r) and whether its hit is visible on screen; path0:
 * the distance from the camera to o (the ray cone of textured hits, RT Gems 2019 ch. 20). */
#define REF_TEX_PARAMS                                                                     \
    __global const float *tri_uv, __global const float4 *tri_tangent,                      \
        __global const float *mat_maps, __global const half *texels, __global const int *tex_info
#define REF_TEX_ARGS tri_uv, tri_tangent, mat_maps, texels, tex_info
inline float3 ref_trace(__constant const Camera *cam, float3 o, float3 r, float bias, float path0,
                        __global const float *lights, const int n_lights, float3 env,
                        __global const BvhNode *nodes, __global const float4 *tris,
                        __global const float4 *tri_normals, __global const int *tri_material,
                        __global const float *materials, REF_TEX_PARAMS, const int width,
                        const int height, __global const float *depth, float *visible_out) {
    Hit hit = bvh_trace(nodes, tris, o, r, bias, 1e30f, 0 BVH_ALPHA_ARGS);
    float3 color = env;
    float visible = 0.0f;
    if (hit.tri >= 0) {
        const int s = hit.tri;
        float3 hp = o + hit.t * r;
        float w0 = 1.0f - hit.u - hit.v;
        float3 hn = w0 * tri_normals[3 * s].xyz + hit.u * tri_normals[3 * s + 1].xyz +
                    hit.v * tri_normals[3 * s + 2].xyz;
        float3 v0 = tris[3 * s].xyz;
        float3 face = cross(tris[3 * s + 1].xyz - v0, tris[3 * s + 2].xyz - v0);
        hn = sh_normalize_or(hn, sh_normalize_or(face, (float3)(0.0f, 1.0f, 0.0f)));
        __global const float *mat = materials + 8 * tri_material[s];
        float3 base = (float3)(mat[0], mat[1], mat[2]);
        float3 om = (float3)(mat[5], mat[3], mat[4]); /* occlusion, roughness, metalness */
        float3 emit = (float3)(0.0f);
#if HAS_TEXTURES || HAS_EMISSION
        __global const float *mrow = mat_maps + MAPS_FLOATS * tri_material[s];
#if HAS_EMISSION
        emit = (float3)(mrow[8], mrow[9], mrow[10]);
#endif
#if HAS_TEXTURES
        {
            /* the primary ray's cone carried on by the mirror reflection (RT Gems 2019, ch.
             * 20: a planar reflector keeps the spread): width = one pixel's angle x the
             * whole path length, its level against this triangle's plane */
            __global const float *tuv = tri_uv + 8 * s;
            const float tu = w0 * tuv[0] + hit.u * tuv[2] + hit.v * tuv[4];
            const float tv = w0 * tuv[1] + hit.u * tuv[3] + hit.v * tuv[5];
            const float fl = length(face);
            const float cos_t = fl > 0.0f ? fabs(dot(face, r)) / fl : 1.0f;
            const float px = 2.0f * cam->tan_half_fov_y / cam->height;
            const float cone = (path0 + hit.t) * (2.0f * px / (1.0f + sqrt(1.0f + px * px)));
            const float lod = tuv[6] + log2(fmax(cone, 1e-30f) / fmax(cos_t, 1e-6f));
            surface_maps(tu, tv, lod, hit_tangent(tri_tangent, s, hit.u, hit.v), texels, tex_info,
                         mrow, &base, &om, &hn, &emit);
        }
#endif
#endif
        color = shade_point(hp, hn, -r, base, om.y, om.z, om.x, lights, n_lights, env, nodes,
                            tris BVH_ALPHA_ARGS) + emit;


        float3 hv = mat4_point(cam->world_to_view, hp);
        float hz = -hv.z;
        if (hz > cam->near_plane) {
            float2 px = view_to_pixel(cam, hv);
            if (px.x >= 0.0f && px.y >= 0.0f && px.x < (float)width && px.y < (float)height) {
                float tol = REF_DEPTH_REL * hz + REF_DEPTH_ABS;
                int qx = min((int)px.x, width - 1), qy = min((int)px.y, height - 1);
                float gz = depth[qy * width + qx];
                int ok = fabs(gz - hz) <= tol;
                /* oblique surfaces: the depth changes within a pixel by more than the tolerance,
                 * so also interpolate 1/depth (linear in screen space on a plane) between the
                 * four pixel centres around the point, where all four see geometry */
                float fx = clamp(px.x - 0.5f, 0.0f, (float)(width - 1));
                float fy = clamp(px.y - 0.5f, 0.0f, (float)(height - 1));
                int x0 = min((int)fx, max(width - 2, 0)), y0 = min((int)fy, max(height - 2, 0));
                int x1 = min(x0 + 1, width - 1), y1 = min(y0 + 1, height - 1);
                float wx = clamp(fx - (float)x0, 0.0f, 1.0f), wy = clamp(fy - (float)y0, 0.0f, 1.0f);
                float z00 = depth[y0 * width + x0], z10 = depth[y0 * width + x1];
                float z01 = depth[y1 * width + x0], z11 = depth[y1 * width + x1];
                int all = z00 > 0.0f && z10 > 0.0f && z01 > 0.0f && z11 > 0.0f &&
                          z00 < INFINITY && z10 < INFINITY && z01 < INFINITY && z11 < INFINITY;
                if (all) {
                    float inv = (1.0f - wy) * ((1.0f - wx) / z00 + wx / z10) +
                                wy * ((1.0f - wx) / z01 + wx / z11);
                    ok = ok || fabs(1.0f / inv - hz) <= tol;
                }
                visible = ok ? 1.0f : 0.0f;
            }
        }
    }
    *visible_out = visible;
    return color;
}

/* A 32-bit hash (the PCG output permutation; Jarzynski and Olano, "Hash Functions for GPU
 * Rendering", JCGT 2020) to [0, 1). */
inline float ref_rand(uint v) {
    uint state = v * 747796405u + 2891336453u;
    uint word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (float)(((word >> 22u) ^ word) >> 8) * (1.0f / 16777216.0f);
}

/* A GGX visible normal (Heitz 2018) in the frame (t, b, n) for the view v, alpha a. */
inline float3 ref_sample_vndf(float3 v, float3 t, float3 b, float3 n, float a, float u1, float u2) {
    float3 vl = (float3)(sh_dot(v, t), sh_dot(v, b), sh_dot(v, n));
    float3 vh = sh_normalize_or((float3)(a * vl.x, a * vl.y, vl.z), (float3)(0.0f, 0.0f, 1.0f));
    float lensq = vh.x * vh.x + vh.y * vh.y;
    float3 t1 = lensq > 0.0f ? (float3)(-vh.y, vh.x, 0.0f) * rsqrt(lensq) : (float3)(1.0f, 0.0f, 0.0f);
    float3 t2 = cross(vh, t1);
    float rr = sqrt(u1), phi = 6.28318531f * u2;
    float p1 = rr * cos(phi), p2 = rr * sin(phi);
    float sm = 0.5f * (1.0f + vh.z);
    p2 = (1.0f - sm) * sqrt(fmax(1.0f - p1 * p1, 0.0f)) + sm * p2;
    float3 nh = p1 * t1 + p2 * t2 + sqrt(fmax(1.0f - p1 * p1 - p2 * p2, 0.0f)) * vh;
    float3 ne = sh_normalize_or((float3)(a * nh.x, a * nh.y, fmax(nh.z, 0.0f)), (float3)(0.0f, 0.0f, 1.0f));
    return ne.x * t + ne.y * b + ne.z * n;
}

__kernel void reference(__constant const Camera *cam,
                        __global const float *lights, const int n_lights,
                        const float env_r, const float env_g, const float env_b,
                        const float roughness_cutoff, const int spp,
                        __global const BvhNode *nodes,
                        __global const float4 *tris,
                        __global const float4 *tri_normals,
                        __global const int *tri_material,
                        __global const float *materials,
                        /* textures, emission, alpha masks (read only with -DHAS_TEXTURES=1,
                         * -DHAS_EMISSION=1, -DBVH_ALPHA=1) */
                        REF_TEX_PARAMS,
                        const int width, const int height,
                        __global const float *depth,
                        __global const float *normal,
                        __global const float *position,
                        __global const float *orm,
                        __global float *ref) {
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= width || y >= height) return;
    const int npix = width * height;
    const int i = y * width + x;

    const float z = depth[i];
    const float roughness = PLANE(orm, 1, i, npix);
    const int reflective = z > 0.0f && z <= SHADING_MAX_FLOAT && roughness < roughness_cutoff;
    float3 p = (float3)(PLANE(position, 0, i, npix), PLANE(position, 1, i, npix),
                        PLANE(position, 2, i, npix));
    float pmax = fmax(fmax(fabs(p.x), fabs(p.y)), fabs(p.z));
    if (!reflective || !(pmax <= SHADING_MAX_FLOAT)) {
        for (int c = 0; c < 4; ++c) PLANE(ref, c, i, npix) = 0.0f;
        return;
    }
    const float3 env = (float3)(env_r, env_g, env_b);
    float3 eye = (float3)(cam->position[0], cam->position[1], cam->position[2]);
    float3 v = sh_normalize_or(eye - p, (float3)(0.0f, 1.0f, 0.0f));
    float3 n = sh_normalize_or((float3)(PLANE(normal, 0, i, npix), PLANE(normal, 1, i, npix),
                                        PLANE(normal, 2, i, npix)), v);
    float n_dot_v = sh_dot(n, v);
    if (n_dot_v < 0.0f) { n = -n; n_dot_v = -n_dot_v; }
    float bias = REF_BIAS * (1.0f + pmax);
    float3 o = p + n * bias;
    const float path0 = length(p - eye);

    float3 color;
    float visible;
    const int samples = min(spp, REF_MAX_SPP);
    if (samples <= 1 || !(roughness > 0.01f)) {
        float3 r = sh_normalize_or(2.0f * n_dot_v * n - v, n);
        color = ref_trace(cam, o, r, bias, path0, lights, n_lights, env, nodes, tris, tri_normals,
                          tri_material, materials, REF_TEX_ARGS, width, height, depth, &visible);
    } else {
        const float a = roughness * roughness, a2 = a * a;
        float3 t = fabs(n.y) < 0.999f ? (float3)(0.0f, 1.0f, 0.0f) : (float3)(1.0f, 0.0f, 0.0f);
        t = sh_normalize_or(cross(t, n), (float3)(1.0f, 0.0f, 0.0f));
        float3 b = cross(n, t);
        float3 sum = (float3)(0.0f);
        float wsum = 0.0f, vsum = 0.0f;
        const uint key = (uint)i * 0x9E3779B9u;
        for (int k = 0; k < samples; ++k) {
            float u1 = ref_rand(key ^ (uint)(2 * k)), u2 = ref_rand(key ^ (uint)(2 * k + 1) ^ 0x68E31DA4u);
            float3 h = ref_sample_vndf(v, t, b, n, a, u1, u2);
            float3 l = 2.0f * sh_dot(v, h) * h - v;
            float nl = sh_dot(n, l);
            if (!(nl > 0.0f)) continue; /* below the surface: weight 0 */
            float g1 = 2.0f * nl / (nl + sqrt(a2 + (1.0f - a2) * nl * nl));
            float vis;
            float3 c = ref_trace(cam, o, sh_normalize_or(l, n), bias, path0, lights, n_lights, env,
                                 nodes, tris, tri_normals, tri_material, materials, REF_TEX_ARGS,
                                 width, height, depth, &vis);
            sum += g1 * c;
            wsum += g1;
            vsum += g1 * vis;
        }
        color = wsum > 0.0f ? sum / wsum : env;
        visible = wsum > 0.0f ? vsum / wsum : 0.0f;
    }
    PLANE(ref, 0, i, npix) = sh_finite_pos(color.x);
    PLANE(ref, 1, i, npix) = sh_finite_pos(color.y);
    PLANE(ref, 2, i, npix) = sh_finite_pos(color.z);
    PLANE(ref, 3, i, npix) = visible;
}
