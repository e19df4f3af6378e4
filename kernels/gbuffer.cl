/* gbuffer.cl: the geometry pass. One primary ray per pixel through its centre, traced
 * against the scene BVH between the near and far planes.
 *
 * Reads:  camera, BVH nodes, triangles (corners and corner normals, BVH order), per-triangle
 *         material and original index, the material table (8 floats a material:
 *         base_color.rgb, roughness, metalness, occlusion, 0, 0).
 * Writes (planar, see docs/architecture.md): depth (view-axis, +inf on a miss), normal
 *         (world, interpolated, as the mesh orients it), position (world), albedo, orm,
 *         material (-1 on a miss), prim (original triangle index, -1 on a miss).
 *
 * Textures (HAS_TEXTURES=1, only for scenes that have any; kernels/texture.h): per-triangle
 *         UVs and ray-cone LOD bias (8 floats: uv0, uv1, uv2, bias, 0), tangents (tangent.xyz,
 *         handedness), the texture store and a map table of MAPS_FLOATS floats a material
 *         (ssr_cl.geometry.pack_maps). The textured values replace the constants: albedo =
 *         base colour x baseColorTexture, roughness x G and metalness x B of the
 *         metallic-roughness map, occlusion x (1 + strength (R - 1)), and the normal tilted
 *         by the normal map in the triangle's tangent frame. The mip level comes from the
 *         primary ray's cone (ssr_cl.textures.ray_cone_lod). Textured tiles are shaded one
 *         pixel at a time.
 *
 * GBUFFER_LANES (build option, ssr_cl.passes.gbuffer):
 *   8 (default; CPU devices): one work-item traces a 4x2 tile of pixels, pixel
 *     (4*gx + l % 4, 2*gy + l / 4) in lane l, as one packet (bvh_trace8_origin); the global
 *     size is (ceil(W/4), ceil(H/2)) rounded up to the local size.
 *   1 (GPU devices): one work-item a pixel, global size (W, H) rounded up.
 */
#include "common.h"

#ifndef HAS_TEXTURES
#define HAS_TEXTURES 0
#endif
#ifndef HAS_EMISSION
#define HAS_EMISSION 0
#endif
#if HAS_TEXTURES || BVH_ALPHA || HAS_EMISSION
#include "texture.h"
#endif

/* The arguments of both variants of the kernel (passes/gbuffer.py sets them in this order). */
#define GBUFFER_KERNEL_ARGS                                                                \
    __constant const Camera *cam, __global const BvhNode *nodes, __global const float4 *tris, \
        __global const float4 *tri_normals, __global const int *tri_material,              \
        __global const int *tri_prim, __global const float *materials, const int width,    \
        const int height, __global float *depth, __global float *normal,                   \
        __global float *position, __global float *albedo, __global float *orm,             \
        __global int *material, __global int *prim, __global const float *tri_uv,           \
        __global const float4 *tri_tangent, __global const half *texels,                   \
        __global const int *tex_info, __global const float *mat_maps,                      \
        __global float *emission

/* The texture arguments handed on to gbuffer_write. */
#define GBUFFER_TEX_ARGS tri_uv, tri_tangent, texels, tex_info, mat_maps, emission
#include "bvh.h"


#ifndef GBUFFER_LANES
#define GBUFFER_LANES 8
#endif

#if HAS_TEXTURES
/* Textured albedo, orm and normal of the hit (s, u, v) at ray parameter t along o + t d
 * (d with view z = -1); `mat` is the material row, `maps` its map row. */
inline void gbuffer_textures(int s, float u, float v, float t, float3 d, __constant const Camera *cam,
                             __global const float4 *tris, __global const float *tri_uv,
                             __global const float4 *tri_tangent, __global const half *texels,
                             __global const int *tex_info, __global const float *maps,
                             float3 *albedo, float3 *orm, float3 *n, float3 *emit) {
    __global const float *tuv = tri_uv + 8 * s;
    const float w0 = 1.0f - u - v;
    const float tu = w0 * tuv[0] + u * tuv[2] + v * tuv[4];
    const float tv = w0 * tuv[1] + u * tuv[3] + v * tuv[5];
    /* ray cone (RT Gems 2019, ch. 20): width 2 dist tan(spread / 2) at the hit, spread one
     * pixel's angle; the level grows as the cone meets the triangle's plane more obliquely */
    const float3 v0 = tris[3 * s].xyz;
    float3 ng = cross(tris[3 * s + 1].xyz - v0, tris[3 * s + 2].xyz - v0);
    const float dlen = length(d);
    const float ng_len = length(ng);
    const float cos_t = ng_len > 0.0f ? fabs(dot(ng, d)) / (ng_len * dlen) : 1.0f;
    /* spread = atan(x) with x = 2 tan(fov_y / 2) / H, and 2 tan(atan(x) / 2) =
     * 2x / (1 + sqrt(1 + x^2)): no atan or tan (PoCL calls them out of line) */
    const float x = 2.0f * cam->tan_half_fov_y / cam->height;
    const float cone = t * dlen * (2.0f * x / (1.0f + sqrt(1.0f + x * x)));
    const float lod = tuv[6] + log2(fmax(cone, 1e-30f) / fmax(cos_t, 1e-6f));

    surface_maps(tu, tv, lod, hit_tangent(tri_tangent, s, u, v), texels, tex_info, maps, albedo, orm,
                 n, emit);
}
#endif

/* Shading of one pixel from its hit: shared by both paths (the packet path uses it only for
 * tiles that overhang the image and for lanes whose corner normals cancel). */
inline void gbuffer_write(int i, int npix, int s, float t, float u, float v, float3 o, float3 d,
                          __constant const Camera *cam,
                          __global const float4 *tris, __global const float4 *tri_normals,
                          __global const int *tri_material, __global const int *tri_prim,
                          __global const float *materials, __global float *depth,
                          __global float *normal, __global float *position, __global float *albedo,
                          __global float *orm, __global int *material, __global int *prim,
                          __global const float *tri_uv, __global const float4 *tri_tangent,
                          __global const half *texels, __global const int *tex_info,
                          __global const float *mat_maps, __global float *emission) {
    if (s < 0) {
        depth[i] = INFINITY;
        for (int c = 0; c < 3; ++c) {
            PLANE(normal, c, i, npix) = 0.0f;
            PLANE(position, c, i, npix) = 0.0f;
            PLANE(albedo, c, i, npix) = 0.0f;
            PLANE(orm, c, i, npix) = 0.0f;
        }
        material[i] = -1;
        prim[i] = -1;
#if HAS_EMISSION
        for (int c = 0; c < 3; ++c) PLANE(emission, c, i, npix) = 0.0f;
#endif
        return;
    }
    float w0 = 1.0f - u - v;
    float3 n = w0 * tri_normals[3 * s].xyz + u * tri_normals[3 * s + 1].xyz +
               v * tri_normals[3 * s + 2].xyz;
    float len = length(n);
    if (!(len > 1e-12f)) { /* corner normals that cancel: fall back to the face normal */
        float3 v0 = tris[3 * s].xyz;
        n = cross(tris[3 * s + 1].xyz - v0, tris[3 * s + 2].xyz - v0);
        len = length(n);
    }
    n = len > 0.0f ? n / len : (float3)(0.0f, 1.0f, 0.0f);
    float3 p = o + t * d;
    const int m = tri_material[s];
    __global const float *mat = materials + 8 * m;
    float3 base = (float3)(mat[0], mat[1], mat[2]);
    float3 om = (float3)(mat[5], mat[3], mat[4]); /* occlusion, roughness, metalness */
#if HAS_EMISSION
    __global const float *mrow = mat_maps + MAPS_FLOATS * m;
    float3 emit = (float3)(mrow[8], mrow[9], mrow[10]); /* emissiveFactor */
#else
    float3 emit = (float3)(0.0f);
#endif
#if HAS_TEXTURES
    gbuffer_textures(s, u, v, t, d, cam, tris, tri_uv, tri_tangent, texels, tex_info,
                     mat_maps + MAPS_FLOATS * m, &base, &om, &n, &emit);
#endif
#if HAS_EMISSION
    PLANE(emission, 0, i, npix) = finite_or(emit.x, 0.0f);
    PLANE(emission, 1, i, npix) = finite_or(emit.y, 0.0f);
    PLANE(emission, 2, i, npix) = finite_or(emit.z, 0.0f);
#endif

    depth[i] = t;
    PLANE(normal, 0, i, npix) = n.x;
    PLANE(normal, 1, i, npix) = n.y;
    PLANE(normal, 2, i, npix) = n.z;
    PLANE(position, 0, i, npix) = p.x;
    PLANE(position, 1, i, npix) = p.y;
    PLANE(position, 2, i, npix) = p.z;
    PLANE(albedo, 0, i, npix) = base.x;
    PLANE(albedo, 1, i, npix) = base.y;
    PLANE(albedo, 2, i, npix) = base.z;
    PLANE(orm, 0, i, npix) = om.x;
    PLANE(orm, 1, i, npix) = om.y;
    PLANE(orm, 2, i, npix) = om.z;
    material[i] = m;
    prim[i] = tri_prim[s];
}

#if GBUFFER_LANES == 8

/* Two rows of four: lanes 0-3 go to row i0, lanes 4-7 to row i0 + width. */
inline void store_tile(__global float *buf, int i0, int width, float8 v) {
    vstore4(v.lo, 0, buf + i0);
    vstore4(v.hi, 0, buf + i0 + width);
}

inline void store_tile_int(__global int *buf, int i0, int width, int8 v) {
    vstore4(v.lo, 0, buf + i0);
    vstore4(v.hi, 0, buf + i0 + width);
}

__kernel void gbuffer(GBUFFER_KERNEL_ARGS) {
    const int x0 = 4 * (int)get_global_id(0), y0 = 2 * (int)get_global_id(1);
    if (x0 >= width || y0 >= height) return;
    const int npix = width * height;

    /* Pixel centres of the tile; view-space directions with z = -1 (so t is view-axis
     * depth), as pixel_view_dir computes them, then rotated to world space. */
    const float8 px = (float)x0 + (float8)(0.5f, 1.5f, 2.5f, 3.5f, 0.5f, 1.5f, 2.5f, 3.5f);
    const float8 py = (float)y0 + (float8)(0.5f, 0.5f, 0.5f, 0.5f, 1.5f, 1.5f, 1.5f, 1.5f);
    float8 vx = (2.0f * px / cam->width - 1.0f) * cam->tan_half_fov_y * cam->aspect;
    float8 vy = (1.0f - 2.0f * py / cam->height) * cam->tan_half_fov_y;
    __constant const float *m = cam->view_to_world;
    float8 dx = m[0] * vx + m[1] * vy - m[2];
    float8 dy = m[4] * vx + m[5] * vy - m[6];
    float8 dz = m[8] * vx + m[9] * vy - m[10];
    float3 o = (float3)(cam->position[0], cam->position[1], cam->position[2]);
    const float near_plane = cam->near_plane;

    int8 inside = (px < (float)width) & (py < (float)height);
    float8 tmax = inside ? (float8)(cam->far_plane) : (float8)(-1.0f);
    Hit8 h = bvh_trace8_origin(nodes, tris, o, dx, dy, dz, near_plane, tmax BVH_ALPHA_ARGS);

    const int full = x0 + 4 <= width && y0 + 2 <= height;
    int8 hit = h.tri >= 0;
    if (full && !bvh_any8(hit)) { /* nothing hit in the tile (sky): constants */
        const int i0 = y0 * width + x0;
        const float8 zero = (float8)(0.0f);
        store_tile(depth, i0, width, (float8)(INFINITY));
        for (int c = 0; c < 3; ++c) {
            store_tile(normal + c * npix, i0, width, zero);
            store_tile(position + c * npix, i0, width, zero);
            store_tile(albedo + c * npix, i0, width, zero);
            store_tile(orm + c * npix, i0, width, zero);
        }
        store_tile_int(material, i0, width, (int8)(-1));
        store_tile_int(prim, i0, width, (int8)(-1));
#if HAS_EMISSION
        for (int c = 0; c < 3; ++c) store_tile(emission + c * npix, i0, width, zero);
#endif
        return;
    }
    int8 s = hit ? h.tri : (int8)(0); /* a valid slot to gather from; masked below */

    /* gather the corner normals and materials of the 8 hits */
    float n0[8], n1[8], n2[8], mat[6][8], ua[8], va[8];
    int mi[8], pi[8], sa[8];
    vstore8(s, 0, sa);
    vstore8(h.u, 0, ua);
    vstore8(h.v, 0, va);
    /* the 8 hits' corner normals first, so that their cache misses overlap */
    float4 na[8], nb[8], nc[8];
    for (int l = 0; l < 8; ++l) {
        na[l] = tri_normals[3 * sa[l]];
        nb[l] = tri_normals[3 * sa[l] + 1];
        nc[l] = tri_normals[3 * sa[l] + 2];
    }
    for (int l = 0; l < 8; ++l) {
        int k = sa[l];
        float4 a = na[l], b = nb[l], c = nc[l];
        float u = ua[l], v = va[l], w0 = 1.0f - u - v;
        n0[l] = w0 * a.x + u * b.x + v * c.x;
        n1[l] = w0 * a.y + u * b.y + v * c.y;
        n2[l] = w0 * a.z + u * b.z + v * c.z;
        /* material and original index ride in the corners' w (ssr_cl.geometry.pack_triangles):
         * lines the hit test has just read, where tri_material and tri_prim would miss */
        int mm = as_int(tris[3 * k].w);
        __global const float *row = materials + 8 * mm;
        mat[0][l] = row[0];
        mat[1][l] = row[1];
        mat[2][l] = row[2];
        mat[3][l] = row[5]; /* occlusion */
        mat[4][l] = row[3]; /* roughness */
        mat[5][l] = row[4]; /* metalness */
        mi[l] = mm;
        pi[l] = as_int(tris[3 * k + 1].w);
    }
    float8 nx = vload8(0, n0), ny = vload8(0, n1), nz = vload8(0, n2);
    float8 len2 = nx * nx + ny * ny + nz * nz;
    int8 degenerate = hit & !(len2 > 1e-24f);
    float8 len = sqrt(len2);

    /* image edge, cancelling normals or textures: one pixel at a time */
    if (!full || HAS_TEXTURES || HAS_EMISSION || bvh_any8(degenerate)) {
        float ta[8], dxa[8], dya[8], dza[8];
        int tri[8];
        vstore8(h.t, 0, ta);
        vstore8(h.tri, 0, tri);
        vstore8(dx, 0, dxa);
        vstore8(dy, 0, dya);
        vstore8(dz, 0, dza);
        for (int l = 0; l < 8; ++l) {
            int x = x0 + (l & 3), y = y0 + (l >> 2);
            if (x >= width || y >= height) continue;
            gbuffer_write(y * width + x, npix, tri[l], ta[l], ua[l], va[l], o,
                          (float3)(dxa[l], dya[l], dza[l]), cam, tris, tri_normals, tri_material,
                          tri_prim, materials, depth, normal, position, albedo, orm, material,
                          prim, GBUFFER_TEX_ARGS);
        }
        return;
    }

    const float8 zero = (float8)(0.0f);
    const int i0 = y0 * width + x0;
    store_tile(depth, i0, width, hit ? h.t : (float8)(INFINITY));
    store_tile(normal, i0, width, hit ? nx / len : zero);
    store_tile(normal + npix, i0, width, hit ? ny / len : zero);
    store_tile(normal + 2 * npix, i0, width, hit ? nz / len : zero);
    store_tile(position, i0, width, hit ? o.x + h.t * dx : zero);
    store_tile(position + npix, i0, width, hit ? o.y + h.t * dy : zero);
    store_tile(position + 2 * npix, i0, width, hit ? o.z + h.t * dz : zero);
    for (int c = 0; c < 3; ++c) {
        store_tile(albedo + c * npix, i0, width, hit ? vload8(0, mat[c]) : zero);
        store_tile(orm + c * npix, i0, width, hit ? vload8(0, mat[3 + c]) : zero);
    }
    store_tile_int(material, i0, width, hit ? vload8(0, mi) : (int8)(-1));
    store_tile_int(prim, i0, width, hit ? vload8(0, pi) : (int8)(-1));
}

#else /* GBUFFER_LANES == 1 */

__kernel void gbuffer(GBUFFER_KERNEL_ARGS) {
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= width || y >= height) return;
    /* The view-space direction has z = -1, so t is view-axis depth and the near and far
     * planes are t = near and t = far. */
    float3 d_view = pixel_view_dir(cam, (float)x + 0.5f, (float)y + 0.5f);
    float3 d = mat4_dir(cam->view_to_world, d_view);
    float3 o = (float3)(cam->position[0], cam->position[1], cam->position[2]);
    Hit hit = bvh_trace(nodes, tris, o, d, cam->near_plane, cam->far_plane, 0 BVH_ALPHA_ARGS);
    gbuffer_write(y * width + x, width * height, hit.tri, hit.t, hit.u, hit.v, o, d, cam, tris,
                  tri_normals, tri_material, tri_prim, materials, depth, normal, position,
                  albedo, orm, material, prim, GBUFFER_TEX_ARGS);
}

#endif
