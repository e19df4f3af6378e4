/* gbuffer.cl: the geometry pass. One primary ray per pixel through its centre, traced
 * against the scene BVH between the near and far planes.
 *
 * Reads:  camera, BVH nodes, triangles (corners and corner normals, BVH order), per-triangle
 *         material and original index, the material table (8 floats a material:
 *         base_color.rgb, roughness, metalness, occlusion, 0, 0).
 * Writes (planar, see docs/architecture.md): depth (view-axis, +inf on a miss), normal
 *         (world, interpolated, as the mesh orients it), position (world), albedo, orm,
 *         material (-1 on a miss), prim (original triangle index, -1 on a miss).
 */
#include "common.h"
#include "bvh.h"

__kernel void gbuffer(__constant const Camera *cam,
                      __global const BvhNode *nodes,
                      __global const float4 *tris,
                      __global const float4 *tri_normals,
                      __global const int *tri_material,
                      __global const int *tri_prim,
                      __global const float *materials,
                      const int width, const int height,
                      __global float *depth,
                      __global float *normal,
                      __global float *position,
                      __global float *albedo,
                      __global float *orm,
                      __global int *material,
                      __global int *prim) {
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= width || y >= height) return;
    const int npix = width * height;
    const int i = y * width + x;

    /* The view-space direction has z = -1, so t is view-axis depth and the near and far
     * planes are t = near and t = far. */
    float3 d_view = pixel_view_dir(cam, (float)x + 0.5f, (float)y + 0.5f);
    float3 d = mat4_dir(cam->view_to_world, d_view);
    float3 o = (float3)(cam->position[0], cam->position[1], cam->position[2]);
    Hit hit = bvh_trace(nodes, tris, o, d, cam->near_plane, cam->far_plane, 0);

    if (hit.tri < 0) {
        depth[i] = INFINITY;
        for (int c = 0; c < 3; ++c) {
            PLANE(normal, c, i, npix) = 0.0f;
            PLANE(position, c, i, npix) = 0.0f;
            PLANE(albedo, c, i, npix) = 0.0f;
            PLANE(orm, c, i, npix) = 0.0f;
        }
        material[i] = -1;
        prim[i] = -1;
        return;
    }

    const int s = hit.tri;
    float w0 = 1.0f - hit.u - hit.v;
    float3 n = w0 * tri_normals[3 * s].xyz + hit.u * tri_normals[3 * s + 1].xyz +
               hit.v * tri_normals[3 * s + 2].xyz;
    float len = length(n);
    if (!(len > 1e-12f)) { /* corner normals that cancel: fall back to the face normal */
        float3 v0 = tris[3 * s].xyz;
        n = cross(tris[3 * s + 1].xyz - v0, tris[3 * s + 2].xyz - v0);
        len = length(n);
    }
    n = len > 0.0f ? n / len : (float3)(0.0f, 1.0f, 0.0f);
    float3 p = o + hit.t * d;
    const int m = tri_material[s];
    __global const float *mat = materials + 8 * m;

    depth[i] = hit.t;
    PLANE(normal, 0, i, npix) = n.x;
    PLANE(normal, 1, i, npix) = n.y;
    PLANE(normal, 2, i, npix) = n.z;
    PLANE(position, 0, i, npix) = p.x;
    PLANE(position, 1, i, npix) = p.y;
    PLANE(position, 2, i, npix) = p.z;
    PLANE(albedo, 0, i, npix) = mat[0];
    PLANE(albedo, 1, i, npix) = mat[1];
    PLANE(albedo, 2, i, npix) = mat[2];
    PLANE(orm, 0, i, npix) = mat[5]; /* occlusion */
    PLANE(orm, 1, i, npix) = mat[3]; /* roughness */
    PLANE(orm, 2, i, npix) = mat[4]; /* metalness */
    material[i] = m;
    prim[i] = tri_prim[s];
}
