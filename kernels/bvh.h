/* bvh.h: closest-hit and any-hit ray queries against the flattened BVH of ssr_cl.bvh.
 *
 * Node layout (32 bytes, ssr_cl.bvh.NODE_DTYPE): count > 0 is a leaf holding triangles
 * [left_first, left_first + count) in BVH order; count == 0 is an inner node with children
 * left_first and left_first + 1. Triangles are three float4 corners each, in BVH order.
 * Every loop is bounded: the stack holds BVH_STACK_SIZE entries (the builder guarantees the
 * depth) and the walk visits each node at most once.
 */
#ifndef SSR_CL_BVH_H
#define SSR_CL_BVH_H

#define BVH_STACK_SIZE 64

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

/* Reciprocal that stays finite: 1/0 would give inf and then 0*inf = NaN in the slab test. */
inline float3 safe_inverse(float3 d) {
    const float tiny = 1e-20f;
    return (float3)(1.0f / (fabs(d.x) > tiny ? d.x : copysign(tiny, d.x)),
                    1.0f / (fabs(d.y) > tiny ? d.y : copysign(tiny, d.y)),
                    1.0f / (fabs(d.z) > tiny ? d.z : copysign(tiny, d.z)));
}

/* Entry distance of the ray into the node's box, or INFINITY if it misses within (tmin, tmax). */
inline float node_entry(__global const BvhNode *node, float3 o, float3 inv_d, float tmin, float tmax) {
    float tx0 = (node->bmin[0] - o.x) * inv_d.x, tx1 = (node->bmax[0] - o.x) * inv_d.x;
    float ty0 = (node->bmin[1] - o.y) * inv_d.y, ty1 = (node->bmax[1] - o.y) * inv_d.y;
    float tz0 = (node->bmin[2] - o.z) * inv_d.z, tz1 = (node->bmax[2] - o.z) * inv_d.z;
    float t_near = fmax(fmax(fmin(tx0, tx1), fmin(ty0, ty1)), fmax(fmin(tz0, tz1), tmin));
    float t_far = fmin(fmin(fmax(tx0, tx1), fmax(ty0, ty1)), fmin(fmax(tz0, tz1), tmax));
    return t_near <= t_far ? t_near : INFINITY;
}

/* Moller-Trumbore, two-sided. Updates `hit` when the triangle is hit nearer than hit->t. */
inline void intersect_triangle(__global const float4 *tris, int slot, float3 o, float3 d,
                               float tmin, Hit *hit) {
    float3 v0 = tris[3 * slot].xyz;
    float3 e1 = tris[3 * slot + 1].xyz - v0;
    float3 e2 = tris[3 * slot + 2].xyz - v0;
    float3 p = cross(d, e2);
    float det = dot(e1, p);
    if (fabs(det) < 1e-30f) return;
    float inv_det = 1.0f / det;
    float3 s = o - v0;
    float u = dot(s, p) * inv_det;
    if (u < 0.0f || u > 1.0f) return;
    float3 q = cross(s, e1);
    float v = dot(d, q) * inv_det;
    if (v < 0.0f || u + v > 1.0f) return;
    float t = dot(e2, q) * inv_det;
    if (t > tmin && t < hit->t) {
        hit->t = t;
        hit->u = u;
        hit->v = v;
        hit->tri = slot;
    }
}

/* Nearest hit in (tmin, tmax); any_hit stops at the first one (shadow rays). */
inline Hit bvh_trace(__global const BvhNode *nodes, __global const float4 *tris, float3 o,
                     float3 d, float tmin, float tmax, int any_hit) {
    Hit hit = {tmax, 0.0f, 0.0f, -1};
    float3 inv_d = safe_inverse(d);
    int stack[BVH_STACK_SIZE];
    int sp = 0;
    int node_index = 0;
    if (node_entry(&nodes[0], o, inv_d, tmin, hit.t) == INFINITY) return hit;
    for (;;) {
        __global const BvhNode *node = &nodes[node_index];
        if (node->count > 0) {
            for (int i = 0; i < node->count; ++i)
                intersect_triangle(tris, node->left_first + i, o, d, tmin, &hit);
            if (any_hit && hit.tri >= 0) return hit;
        } else {
            int a = node->left_first, b = a + 1;
            float ta = node_entry(&nodes[a], o, inv_d, tmin, hit.t);
            float tb = node_entry(&nodes[b], o, inv_d, tmin, hit.t);
            if (ta > tb) {
                float tt = ta; ta = tb; tb = tt;
                int ti = a; a = b; b = ti;
            }
            if (ta != INFINITY) {
                if (tb != INFINITY && sp < BVH_STACK_SIZE) stack[sp++] = b;
                node_index = a;
                continue;
            }
        }
        /* pop until a node that can still hold a nearer hit; the stack only shrinks here */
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

#endif
