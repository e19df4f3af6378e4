/* bvh.h: ray queries against the flattened BVH of ssr_cl.bvh.
 *
 * - bvh_trace: one ray, closest hit or any hit (shadow rays, the reference reflection, the
 *   G-buffer on GPUs).
 * - bvh_trace8_origin: a packet of 8 rays that share their origin (primary rays of a pinhole
 *   camera), in float8 lanes: the G-buffer on CPUs. PoCL does not vectorise a loop across
 *   work-items, so a BVH walk of one ray per work-item runs scalar; here one work-item walks
 *   the tree once for 8 rays with one shared stack, entering a node when any lane's ray
 *   reaches it, and every box and triangle test is one float8 expression (8 AVX lanes).
 * - bvh_occluded8_origin: the same walk as any-hit queries: the shadow rays of a point light
 *   to 8 surface points, traced from the light (their shared origin).
 *
 * Node layout (32 bytes, ssr_cl.bvh.NODE_DTYPE): count > 0 is a leaf holding triangles
 * [left_first, left_first + count) in BVH order; count == 0 is an inner node with children
 * left_first and left_first + 1. Triangles are three float4 corners each, in BVH order.
 *
 * Every loop is bounded: the packet walk takes at most BVH_MAX_STEPS node steps, the scalar
 * walk at most BVH_MAX_STEPS leaves and dead ends with only index-increasing descents between
 * them (a walk enters each node at most once, so both only guard against a malformed tree),
 * the stack holds
 * BVH_STACK_SIZE entries (the builder guarantees depth <= 60; both walks push at most one
 * entry a level), a leaf loop runs over its count.
 *
 * Plain arithmetic instead of builtins (fmin, fabs, cross, dot...) on the hot paths: PoCL 3.0
 * from PyPI calls builtins out of line, which made the scalar walk ~3x slower there; the
 * results are the same for the finite inputs these functions see.
 */
#ifndef SSR_CL_BVH_H
#define SSR_CL_BVH_H

/* BVH_ALPHA=1 (scenes with alphaMode MASK materials): hits on cut-out texels are skipped
 * (texture.h alpha_keep, included first); the walks then take the texture arguments, which
 * the includer names tri_uv, tri_material, mat_maps, texels and tex_info. */
#ifndef BVH_ALPHA
#define BVH_ALPHA 0
#endif
#if BVH_ALPHA
#include "texture.h"
#define BVH_ALPHA_PARAMS                                                                 \
    , __global const float *tri_uv, __global const int *tri_material,                   \
        __global const float *mat_maps, __global const half *texels,                    \
        __global const int *tex_info
#define BVH_ALPHA_ARGS , tri_uv, tri_material, mat_maps, texels, tex_info
#else
#define BVH_ALPHA_PARAMS
#define BVH_ALPHA_ARGS
#endif

#define BVH_STACK_SIZE 64
#ifndef BVH_MAX_STEPS
#define BVH_MAX_STEPS (1 << 24)
#endif

typedef struct {
    float bmin[3];
    int left_first;
    float bmax[3];
    int count;
} BvhNode;

typedef struct {
    float t;
    float u, v;
    int tri; /* BVH slot, -1 on a miss */
} Hit;

inline float bvh_min(float a, float b) { return a < b ? a : b; }
inline float bvh_max(float a, float b) { return a > b ? a : b; }

/* Reciprocal that stays finite: 1/0 would give inf and then 0*inf = NaN in the slab test. */
inline float safe_recip(float d) {
    const float tiny = 1e-20f;
    float a = d < 0.0f ? -d : d;
    return 1.0f / (a > tiny ? d : (d < 0.0f ? -tiny : tiny));
}

inline float3 safe_inverse(float3 d) {
    return (float3)(safe_recip(d.x), safe_recip(d.y), safe_recip(d.z));
}

/* Entry distance of the ray into the node's box, or INFINITY if it misses within (tmin, tmax). */
inline float node_entry(__global const BvhNode *node, float3 o, float3 inv_d, float tmin, float tmax) {
    float tx0 = (node->bmin[0] - o.x) * inv_d.x, tx1 = (node->bmax[0] - o.x) * inv_d.x;
    float ty0 = (node->bmin[1] - o.y) * inv_d.y, ty1 = (node->bmax[1] - o.y) * inv_d.y;
    float tz0 = (node->bmin[2] - o.z) * inv_d.z, tz1 = (node->bmax[2] - o.z) * inv_d.z;
    float t_near = bvh_max(bvh_max(bvh_min(tx0, tx1), bvh_min(ty0, ty1)),
                           bvh_max(bvh_min(tz0, tz1), tmin));
    float t_far = bvh_min(bvh_min(bvh_max(tx0, tx1), bvh_max(ty0, ty1)),
                          bvh_min(bvh_max(tz0, tz1), tmax));
    return t_near <= t_far ? t_near : INFINITY;
}

/* Moller-Trumbore, two-sided. Updates `hit` when the triangle is hit nearer than hit->t. */
inline void intersect_triangle(__global const float4 *tris, int slot, float3 o, float3 d,
                               float tmin, Hit *hit BVH_ALPHA_PARAMS) {
    float4 a = tris[3 * slot], b = tris[3 * slot + 1], c = tris[3 * slot + 2];
    float e1x = b.x - a.x, e1y = b.y - a.y, e1z = b.z - a.z;
    float e2x = c.x - a.x, e2y = c.y - a.y, e2z = c.z - a.z;
    /* p = d x e2 */
    float px = d.y * e2z - d.z * e2y, py = d.z * e2x - d.x * e2z, pz = d.x * e2y - d.y * e2x;
    float det = e1x * px + e1y * py + e1z * pz;
    if (!(det > 1e-30f || det < -1e-30f)) return;
    float inv_det = 1.0f / det;
    float sx = o.x - a.x, sy = o.y - a.y, sz = o.z - a.z;
    float u = (sx * px + sy * py + sz * pz) * inv_det;
    if (u < 0.0f || u > 1.0f) return;
    /* q = s x e1 */
    float qx = sy * e1z - sz * e1y, qy = sz * e1x - sx * e1z, qz = sx * e1y - sy * e1x;
    float v = (d.x * qx + d.y * qy + d.z * qz) * inv_det;
    if (v < 0.0f || u + v > 1.0f) return;
    float t = (e2x * qx + e2y * qy + e2z * qz) * inv_det;
#if BVH_ALPHA
    if (t > tmin && t < hit->t && !alpha_keep(slot, u, v BVH_ALPHA_ARGS)) return;
#endif
    if (t > tmin && t < hit->t) {
        hit->t = t;
        hit->u = u;
        hit->v = v;
        hit->tri = slot;
    }
}

/* Nearest hit in (tmin, tmax); any_hit stops at the first one (shadow rays). */
inline Hit bvh_trace(__global const BvhNode *nodes, __global const float4 *tris, float3 o,
                     float3 d, float tmin, float tmax, int any_hit BVH_ALPHA_PARAMS) {
    Hit hit = {tmax, 0.0f, 0.0f, -1};
    float3 inv_d = safe_inverse(d);
    int stack[BVH_STACK_SIZE];
    int sp = 0;
    int node_index = 0;
    if (node_entry(&nodes[0], o, inv_d, tmin, hit.t) == INFINITY) return hit;
    /* Bound: every leaf or dead end spends one of BVH_MAX_STEPS, and in between the walk only
     * descends to children numbered above their parent (the builder numbers children after
     * their parent), so it cannot cycle even in a malformed tree. An explicit step counter in
     * the loop condition made this walk 25-30% slower on both PoCL builds. */
    int budget = BVH_MAX_STEPS;
    for (;;) {
        __global const BvhNode *node = &nodes[node_index];
        if (node->count > 0) {
            for (int i = 0; i < node->count; ++i)
                intersect_triangle(tris, node->left_first + i, o, d, tmin, &hit BVH_ALPHA_ARGS);
            if (any_hit && hit.tri >= 0) return hit;
        } else {
            int a = node->left_first, b = a + 1;
            float ta = node_entry(&nodes[a], o, inv_d, tmin, hit.t);
            float tb = node_entry(&nodes[b], o, inv_d, tmin, hit.t);
            if (ta > tb) {
                float tt = ta; ta = tb; tb = tt;
                int ti = a; a = b; b = ti;
            }
            if (ta != INFINITY && a > node_index) {
                if (tb != INFINITY && sp < BVH_STACK_SIZE) stack[sp++] = b;
                node_index = a;
                continue;
            }
        }
        /* pop until a node that can still hold a nearer hit; the stack only shrinks here */
        if (--budget <= 0) break;
        node_index = -1;
        while (sp > 0) {
            int candidate = stack[--sp];
            if (node_entry(&nodes[candidate], o, inv_d, tmin, hit.t) != INFINITY) {
                node_index = candidate;
                break;
            }
        }
        if (node_index < 0) break;
    }
    return hit;
}

/* ---------------------------------------------------------------------------------------
 * Packets of 8 rays with a common origin. */

typedef struct {
    float8 t;
    float8 u, v;
    int8 tri; /* BVH slot, -1 on a miss */
} Hit8;

/* Vector ternaries compile to blends; fmin/fmax would be calls under PoCL 3.0. */
inline float8 bvh_min8(float8 a, float8 b) { return a < b ? a : b; }
inline float8 bvh_max8(float8 a, float8 b) { return a > b ? a : b; }

/* Whether any lane of a comparison result is set (any() is a call under PoCL 3.0). */
inline int bvh_any8(int8 m) {
    int4 a = m.lo | m.hi;
    int2 b = a.lo | a.hi;
    return (b.x | b.y) != 0;
}

inline float8 safe_recip8(float8 d) {
    const float tiny = 1e-20f;
    float8 a = d < 0.0f ? -d : d;
    float8 s = d < 0.0f ? (float8)(-tiny) : (float8)(tiny);
    return 1.0f / (a > tiny ? d : s);
}

/* Lanes whose ray enters the box (lo.xyz, hi.xyz) within (tmin, tmax). With the origin's
 * o * inv_d precomputed (oix...), a slab distance (b - o) * inv_d is one fma, b * inv_d - oi:
 * ~5% faster than sub + mul here; the rounding differs by an ulp of o * inv_d, which for
 * camera rays (|o| of the order of t) is of the order of the subtraction's own rounding. */
inline int8 box_lanes8(float4 lo, float4 hi, float8 ix, float8 iy, float8 iz, float8 oix,
                       float8 oiy, float8 oiz, float tmin, float8 tmax) {
    float8 tx0 = lo.x * ix - oix, tx1 = hi.x * ix - oix;
    float8 ty0 = lo.y * iy - oiy, ty1 = hi.y * iy - oiy;
    float8 tz0 = lo.z * iz - oiz, tz1 = hi.z * iz - oiz;
    float8 t_near = bvh_max8(bvh_max8(bvh_min8(tx0, tx1), bvh_min8(ty0, ty1)),
                             bvh_max8(bvh_min8(tz0, tz1), (float8)(tmin)));
    float8 t_far = bvh_min8(bvh_min8(bvh_max8(tx0, tx1), bvh_max8(ty0, ty1)),
                            bvh_min8(bvh_max8(tz0, tz1), tmax));
    return t_near <= t_far;
}

/* Moller-Trumbore for 8 rays from one origin o, two-sided. With s = o - v0 shared, the
 * triple products become d . (e2 x e1), d . (e2 x s), d . (s x e1): three scalar vectors a
 * triangle and three float8 dot products. Updates the lanes hit nearer than h->t. */
inline void intersect_triangle8(__global const float4 *tris, int slot, float3 o, float8 dx,
                                float8 dy, float8 dz, float tmin, Hit8 *h BVH_ALPHA_PARAMS) {
    float4 a = tris[3 * slot], b = tris[3 * slot + 1], c = tris[3 * slot + 2];
    float e1x = b.x - a.x, e1y = b.y - a.y, e1z = b.z - a.z;
    float e2x = c.x - a.x, e2y = c.y - a.y, e2z = c.z - a.z;
    float sx = o.x - a.x, sy = o.y - a.y, sz = o.z - a.z;
    float nx = e2y * e1z - e2z * e1y, ny = e2z * e1x - e2x * e1z, nz = e2x * e1y - e2y * e1x;
    float ax = e2y * sz - e2z * sy, ay = e2z * sx - e2x * sz, az = e2x * sy - e2y * sx;
    float qx = sy * e1z - sz * e1y, qy = sz * e1x - sx * e1z, qz = sx * e1y - sy * e1x;
    float tq = e2x * qx + e2y * qy + e2z * qz;
    float8 det = dx * nx + dy * ny + dz * nz;   /* = e1 . (d x e2) */
    float8 un = dx * ax + dy * ay + dz * az;    /* = s . (d x e2) */
    float8 vn = dx * qx + dy * qy + dz * qz;    /* = d . (s x e1) */
    float8 inv = 1.0f / det;
    float8 u = un * inv, v = vn * inv, t = tq * inv;
    int8 ok = ((det > 1e-30f) | (det < -1e-30f)) & (u >= 0.0f) & (u <= 1.0f) & (v >= 0.0f) &
              (u + v <= 1.0f) & (t > tmin) & (t < h->t);
#if BVH_ALPHA
    if (bvh_any8(ok) && mat_maps[MAPS_FLOATS * tri_material[slot] + 7] >= 0.0f) {
        float ul[8], vl[8];
        int kl[8];
        vstore8(u, 0, ul);
        vstore8(v, 0, vl);
        vstore8(ok, 0, kl);
        for (int l = 0; l < 8; ++l)
            if (kl[l]) kl[l] = alpha_keep(slot, ul[l], vl[l] BVH_ALPHA_ARGS) ? -1 : 0;
        ok = vload8(0, kl);
    }
#endif
    h->t = ok ? t : h->t;
    h->u = ok ? u : h->u;
    h->v = ok ? v : h->v;
    h->tri = ok ? (int8)(slot) : h->tri;
}

/* Nearest hits of 8 rays o + t d (d per lane in dx, dy, dz) in (tmin, tmax[lane]). A lane
 * with tmax <= tmin takes no part (tiles that overhang the image). Inner nodes: both
 * children are tested for the packet; when both are wanted the one nearer along the packet's
 * mean direction is entered first and the other pushed; a popped node is tested again
 * against the hits found since. The walk is bound by load latency more than by arithmetic
 * (float16 packets, sign-specialised slabs and branch-free steps measured no faster): the
 * child's two rows loaded for its test are carried into the next step instead of loading
 * the node again (~7%). */
inline Hit8 bvh_walk8_origin(__global const BvhNode *nodes, __global const float4 *tris,
                             float3 o, float8 dx, float8 dy, float8 dz, float tmin,
                             float8 tmax, int any_hit BVH_ALPHA_PARAMS) {
    Hit8 h;
    const int8 idle = tmax <= tmin; /* lanes that take no part */
    h.t = tmax;
    h.u = (float8)(0.0f);
    h.v = (float8)(0.0f);
    h.tri = (int8)(-1);
    float8 ix = safe_recip8(dx), iy = safe_recip8(dy), iz = safe_recip8(dz);
    float8 oix = o.x * ix, oiy = o.y * iy, oiz = o.z * iz;
    float mx = dx.s0 + dx.s7, my = dy.s0 + dy.s7, mz = dz.s0 + dz.s7; /* packet direction */
    __global const float4 *nb = (__global const float4 *)nodes; /* bmin|left_first, bmax|count */
    int stack[BVH_STACK_SIZE];
    int sp = 0;
    /* the node being visited, as its two float4 rows (bmin|left_first, bmax|count): carried
     * over from its parent's test, so a step does not load it again */
    float4 lo = nb[0], hi = nb[1];
    if (!bvh_any8(box_lanes8(lo, hi, ix, iy, iz, oix, oiy, oiz, tmin, h.t))) return h;
    for (int step = 0; step < BVH_MAX_STEPS; ++step) {
        int first = as_int(lo.w), count = as_int(hi.w);
        if (count > 0) {
            for (int k = 0; k < count; ++k)
                intersect_triangle8(tris, first + k, o, dx, dy, dz, tmin, &h BVH_ALPHA_ARGS);
            /* any-hit (shadow rays): done when every lane taking part is blocked */
            if (any_hit && !bvh_any8(~idle & (h.tri < 0))) break;
        } else {
            float4 alo = nb[2 * first], ahi = nb[2 * first + 1];
            float4 blo = nb[2 * first + 2], bhi = nb[2 * first + 3];
            int ha = bvh_any8(box_lanes8(alo, ahi, ix, iy, iz, oix, oiy, oiz, tmin, h.t));
            int hb = bvh_any8(box_lanes8(blo, bhi, ix, iy, iz, oix, oiy, oiz, tmin, h.t));
            if (ha && hb) {
                float ca = (alo.x + ahi.x) * mx + (alo.y + ahi.y) * my + (alo.z + ahi.z) * mz;
                float cb = (blo.x + bhi.x) * mx + (blo.y + bhi.y) * my + (blo.z + bhi.z) * mz;
                int near_a = ca <= cb;
                if (sp < BVH_STACK_SIZE) stack[sp++] = near_a ? first + 1 : first;
                lo = near_a ? alo : blo;
                hi = near_a ? ahi : bhi;
                continue;
            }
            if (ha || hb) {
                lo = ha ? alo : blo;
                hi = ha ? ahi : bhi;
                continue;
            }
        }
        /* pop until a node some lane can still reach nearer than its hit */
        int found = 0;
        while (sp > 0) {
            int c = stack[--sp];
            lo = nb[2 * c];
            hi = nb[2 * c + 1];
            if (bvh_any8(box_lanes8(lo, hi, ix, iy, iz, oix, oiy, oiz, tmin, h.t))) {
                found = 1;
                break;
            }
        }
        if (!found) break;
    }
    return h;
}

/* Nearest hits of 8 rays from one origin (module header): the G-buffer's primary rays. */
inline Hit8 bvh_trace8_origin(__global const BvhNode *nodes, __global const float4 *tris,
                              float3 o, float8 dx, float8 dy, float8 dz, float tmin,
                              float8 tmax BVH_ALPHA_PARAMS) {
    return bvh_walk8_origin(nodes, tris, o, dx, dy, dz, tmin, tmax, 0 BVH_ALPHA_ARGS);
}

/* Whether each of 8 rays from one origin hits anything in (tmin, tmax[lane]) (-1 / 0 a lane):
 * the shadow rays of a point light, traced from the light towards 8 points, as a packet.
 * Stops at the first leaf after which every lane taking part is blocked. */
inline int8 bvh_occluded8_origin(__global const BvhNode *nodes, __global const float4 *tris,
                                 float3 o, float8 dx, float8 dy, float8 dz, float tmin,
                                 float8 tmax BVH_ALPHA_PARAMS) {
    return bvh_walk8_origin(nodes, tris, o, dx, dy, dz, tmin, tmax, 1 BVH_ALPHA_ARGS).tri >= 0;
}

#endif
