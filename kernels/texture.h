/* texture.h: lookups in the one texture store of a scene (ssr_cl.textures builds it; its
 * docstring gives the layout, and its numpy functions are the references of these).
 *
 * - texels: RGBA float16, every level of every texture, read with vload_half4 (no extension);
 * - tex_info: TEX_INFO_INTS ints a texture: levels, wrap_s, wrap_t, 0.5 log2(width x height)
 *   as float bits, then (offset, width, height) a level, offsets in texels;
 * - UVs are glTF's: (0, 0) the upper-left corner of the image, texel (i, j) centred at
 *   ((i + 0.5) / width, (j + 0.5) / height);
 * - wrap codes: 0 repeat, 1 clamp to edge, 2 mirrored repeat;
 * - tex_sample: trilinear, bilinear in the two levels around `lod` (clamped to the chain).
 *
 * Only built into programs of scenes that have textures (HAS_TEXTURES=1).
 */
#ifndef SSR_CL_TEXTURE_H
#define SSR_CL_TEXTURE_H

#define TEX_INFO_INTS 52
#define MAPS_FLOATS 56 /* ssr_cl.geometry.pack_maps: a material's row of the map table */

/* The uv of texture slot k (0 base, 1 metal-rough, 2 normal, 3 occlusion, 4 emissive) of a
 * material row: its KHR_texture_transform applied; SLOT_LOD is the level offset it brings. */
inline float2 slot_uv(__global const float *maps, int k, float u, float v) {
    __global const float *m = maps + 16 + 8 * k;
    return (float2)(m[0] * u + m[1] * v + m[2], m[3] * u + m[4] * v + m[5]);
}
#define SLOT_LOD(maps, k) ((maps)[16 + 8 * (k) + 6])

inline int tex_wrap(int i, int n, int mode) {
    if (mode == 1) return i < 0 ? 0 : (i >= n ? n - 1 : i);
    if (mode == 2) {
        int m = i % (2 * n);
        m = m < 0 ? m + 2 * n : m;
        return m < n ? m : 2 * n - 1 - m;
    }
    int m = i % n;
    return m < 0 ? m + n : m;
}

/* Bilinear lookup in one level; (u, v) are kept finite and within +-1e6 (so that the texel
 * indices fit an int). */
inline float4 tex_bilinear(__global const half *texels, __global const int *info, int level,
                           float u, float v) {
    const int off = info[4 + 3 * level], w = info[5 + 3 * level], h = info[6 + 3 * level];
    const int ws = info[1], wt = info[2];
    u = isfinite(u) ? clamp(u, -1e6f, 1e6f) : 0.0f;
    v = isfinite(v) ? clamp(v, -1e6f, 1e6f) : 0.0f;
    float x = u * (float)w - 0.5f, y = v * (float)h - 0.5f;
    float fx0 = floor(x), fy0 = floor(y);
    float fx = x - fx0, fy = y - fy0;
    int x0 = (int)fx0, y0 = (int)fy0;
    int xa = tex_wrap(x0, w, ws), xb = tex_wrap(x0 + 1, w, ws);
    int ya = tex_wrap(y0, h, wt), yb = tex_wrap(y0 + 1, h, wt);
    float4 a = vload_half4(off + ya * w + xa, texels), b = vload_half4(off + ya * w + xb, texels);
    float4 c = vload_half4(off + yb * w + xa, texels), d = vload_half4(off + yb * w + xb, texels);
    return (a * (1.0f - fx) + b * fx) * (1.0f - fy) + (c * (1.0f - fx) + d * fx) * fy;
}

/* Trilinear lookup of texture `tex` at level of detail `lod` (level 0 = full size). */
inline float4 tex_sample(__global const half *texels, __global const int *tex_info, int tex,
                         float u, float v, float lod) {
    __global const int *info = tex_info + TEX_INFO_INTS * tex;
    const int levels = info[0];
    lod = isfinite(lod) ? clamp(lod, 0.0f, (float)(levels - 1)) : 0.0f;
    int l0 = (int)floor(lod);
    int l1 = l0 + 1 < levels ? l0 + 1 : l0;
    float f = lod - (float)l0;
    float4 a = tex_bilinear(texels, info, l0, u, v);
    if (f <= 0.0f || l1 == l0) return a;
    return a * (1.0f - f) + tex_bilinear(texels, info, l1, u, v) * f;
}

/* 0.5 log2(width * height) of level 0: the texture's part of the ray-cone level of detail
 * (kept by the host in the info row's slot 3, as float bits). */
inline float tex_lod_size(__global const int *tex_info, int tex) {
    return as_float(tex_info[TEX_INFO_INTS * tex + 3]);
}

/* Texture `tex` in slot k of material row `maps` at the interpolated uv (tu, tv) and the
 * hit's ray-cone level `lod` (without the texture's own terms, added here). */
inline float4 slot_sample(__global const half *texels, __global const int *tex_info,
                          __global const float *maps, int k, int tex, float tu, float tv,
                          float lod) {
    float2 st = slot_uv(maps, k, tu, tv);
    return tex_sample(texels, tex_info, tex, st.x, st.y,
                      lod + SLOT_LOD(maps, k) + tex_lod_size(tex_info, tex));
}

/* Interpolated tangent (xyz) and handedness (w) of a hit (u, v) on triangle s: its corners'
 * tangents (ssr_cl.textures.corner_tangents, 3 float4 a triangle). */
inline float4 hit_tangent(__global const float4 *tri_tangent, int s, float u, float v) {
    float4 a = tri_tangent[3 * s], b = tri_tangent[3 * s + 1], c = tri_tangent[3 * s + 2];
    float4 t = (1.0f - u - v) * a + u * b + v * c;
    t.w = a.w;
    return t;
}

/* The maps of material row `maps` at texture coordinates (tu, tv), level `lod` (the hit's
 * ray-cone level without the textures' own terms) and tangent `tg`: base colour x texture,
 * roughness x G and metalness x B of the metallic-roughness map, occlusion x (1 + strength
 * (R - 1)), emission x the emissive texture, and the normal tilted by the normal map in the
 * hit's tangent frame (glTF: T made perpendicular to n, B = handedness x n x T, x and y
 * times the scale). albedo and orm come back clamped to [0, 1]. Shared by the G-buffer and the
 * reference's reflected hits. */
inline void surface_maps(float tu, float tv, float lod, float4 tg, __global const half *texels, __global const int *tex_info,
                         __global const float *maps, float3 *albedo, float3 *orm, float3 *n,
                         float3 *emit) {
    const int base_tex = (int)maps[0], mr_tex = (int)maps[1], normal_tex = (int)maps[2];
    const int occl_tex = (int)maps[3], emissive_tex = (int)maps[4];
    if (emissive_tex >= 0) {
        float4 c = slot_sample(texels, tex_info, maps, 4, emissive_tex, tu, tv, lod);
        *emit *= c.xyz;
    }
    if (base_tex >= 0) {
        float4 c = slot_sample(texels, tex_info, maps, 0, base_tex, tu, tv, lod);
        *albedo *= c.xyz;
    }
    if (mr_tex >= 0) {
        float4 c = slot_sample(texels, tex_info, maps, 1, mr_tex, tu, tv, lod);
        (*orm).y *= c.y;
        (*orm).z *= c.z;
    }
    if (occl_tex >= 0) {
        float4 c = slot_sample(texels, tex_info, maps, 3, occl_tex, tu, tv, lod);
        (*orm).x *= 1.0f + maps[6] * (c.x - 1.0f);
    }
    if (normal_tex >= 0) {
        float4 c = slot_sample(texels, tex_info, maps, 2, normal_tex, tu, tv, lod);
        float3 tt = tg.xyz - *n * dot(*n, tg.xyz);
        float tl = length(tt);
        if (tl > 1e-12f) { /* a tangent along the normal: keep the interpolated normal */
            tt /= tl;
            float3 b = tg.w * cross(*n, tt);
            float3 m = 2.0f * c.xyz - 1.0f;
            float3 p = tt * (m.x * maps[5]) + b * (m.y * maps[5]) + *n * m.z;
            float pl = length(p);
            if (pl > 1e-12f && isfinite(pl)) *n = p / pl;
        }
    }
    *albedo = clamp(*albedo, 0.0f, 1.0f);
    *orm = clamp(*orm, 0.0f, 1.0f);
}

/* alphaMode MASK: whether the hit (u, v) of triangle `slot` is kept (alpha = base alpha x
 * the base colour texture's A at level 0, kept where alpha >= alphaCutoff); materials that
 * are not masked keep every hit. */
inline int alpha_keep(int slot, float u, float v, __global const float *tri_uv,
                      __global const int *tri_material, __global const float *mat_maps,
                      __global const half *texels, __global const int *tex_info) {
    __global const float *maps = mat_maps + MAPS_FLOATS * tri_material[slot];
    const float cutoff = maps[7];
    if (cutoff < 0.0f) return 1;
    float alpha = maps[11];
    const int base_tex = (int)maps[0];
    if (base_tex >= 0) {
        __global const float *tuv = tri_uv + 8 * slot;
        const float w0 = 1.0f - u - v;
        float2 st = slot_uv(maps, 0, w0 * tuv[0] + u * tuv[2] + v * tuv[4],
                            w0 * tuv[1] + u * tuv[3] + v * tuv[5]);
        alpha *= tex_sample(texels, tex_info, base_tex, st.x, st.y, 0.0f).w;
    }
    return alpha >= cutoff;
}

#endif
