"""Binned-SAH BVH build (compiled), flattened nodes, and a numpy reference traversal.

Node layout (docs/architecture.md, "BVH"): ``NODE_DTYPE`` is 32 bytes, matching
``struct BvhNode { float bmin[3]; int left_first; float bmax[3]; int count; }``.
``count > 0`` is a leaf holding the BVH-order triangles ``[left_first, left_first + count)``;
``count == 0`` is an inner node whose children are ``left_first`` and ``left_first + 1``.
The root is node 0; a one-triangle scene is a single root leaf.

The build (``ssr_cl.bvh_build``, compiled with numba) is top-down and depth first, in place
over contiguous triangle ranges: a node of ``n`` triangles costs one bounds pass, one binning
pass over the three axes and one partition pass, ``O(n)``; the whole build is
``O(T * mean leaf depth)``, which ``BVH.triangle_visits`` counts. Nodes are then numbered
breadth first (root, its children, theirs...), children adjacent, after their parent.

Depth bound
-----------
Let ``L = max_leaf_size`` and ``k(n) = ceil(log2(ceil(n / L)))`` (``0`` for ``n <= L``): the
number of median splits that bring ``n`` triangles down to leaves of at most ``L``. The build
keeps the invariant ``depth(node) + k(count(node)) <= MAX_DEPTH`` for every node it creates:

* it holds at the root, since ``k(T) <= 31 < MAX_DEPTH`` for any ``T < 2**31``;
* an SAH split is taken only when ``depth + 1 + k(max(n_left, n_right)) <= MAX_DEPTH``;
  otherwise the node is split at the median of its range, and ``k(ceil(n / 2)) = k(n) - 1``
  for ``n > L``, so both children keep the invariant;
* a node with ``n <= L`` (``k = 0``) is always a leaf.

So no leaf is deeper than ``MAX_DEPTH`` (root depth 0), which the build also asserts. A
traversal that pushes at most one node a level (visit the near child, push the far one) needs
at most ``MAX_DEPTH`` stack entries, one that pushes both children at most ``MAX_DEPTH + 1``;
both fit ``STACK_SIZE = 64``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

__all__ = [
    "NODE_DTYPE",
    "MAX_DEPTH",
    "STACK_SIZE",
    "BVH",
    "build_bvh",
    "sah_cost",
    "validate",
    "intersect_brute",
    "intersect_bvh_numpy",
]

NODE_DTYPE = np.dtype(
    [
        ("bmin", np.float32, (3,)),
        ("left_first", np.int32),
        ("bmax", np.float32, (3,)),
        ("count", np.int32),
    ]
)
assert NODE_DTYPE.itemsize == 32

#: Deepest leaf the build creates (root depth 0).
MAX_DEPTH = 60
#: Traversal stack entries (ints) a kernel needs; ``MAX_DEPTH + 1 <= STACK_SIZE``.
STACK_SIZE = 64
assert MAX_DEPTH + 1 <= STACK_SIZE

#: SAH cost of one traversal step, in units of one ray-triangle test.
TRAVERSAL_COST = 1.0


@dataclass(frozen=True)
class BVH:
    """A flattened BVH over ``(T, 3, 3)`` triangles (see the module docstring for layout)."""

    nodes: np.ndarray  # (N,) NODE_DTYPE
    order: np.ndarray  # (T,) int32: original triangle index of each BVH slot
    build_seconds: float
    depth: int  # depth of the deepest leaf (root = 0)
    leaf_count: int
    leaf_size_max: int
    leaf_size_mean: float
    node_visits: int = 0  # nodes the build processed (every node once)
    triangle_visits: int = 0  # sum over processed nodes of their triangle count: the work

    @property
    def node_count(self) -> int:
        return int(self.nodes.shape[0])

    @property
    def triangle_count(self) -> int:
        return int(self.order.shape[0])


def _as_triangles(triangles) -> np.ndarray:
    tris = np.ascontiguousarray(triangles, dtype=np.float32)
    if tris.ndim != 3 or tris.shape[1:] != (3, 3):
        raise ValueError(f"triangles must have shape (T, 3, 3), got {tris.shape}")
    return tris


def build_bvh(
    triangles,
    max_leaf_size: int = 4,
    bins: int = 16,
    max_sah_leaf: int | None = None,
) -> BVH:
    """Build a binned-SAH BVH over ``(T, 3, 3)`` float32 triangles.

    A node becomes a leaf when it holds ``<= max_leaf_size`` triangles, or when it holds
    ``<= max_sah_leaf`` (default ``4 * max_leaf_size``) and no binned split beats the SAH cost
    of a leaf. Splits are searched on all three axes over ``bins`` centroid bins; a node whose
    centroids all coincide, or whose best split would break the depth bound, is split at the
    middle of its range. The loops run compiled (``ssr_cl.bvh_build``, numba).
    """
    from ssr_cl.bvh_build import breadth_first, build_arrays

    t0 = time.perf_counter()
    tris = _as_triangles(triangles)
    T = tris.shape[0]
    if T == 0:
        raise ValueError("cannot build a BVH over zero triangles")
    if T >= 2**30:
        raise ValueError("too many triangles for int32 node indices")
    L = int(max_leaf_size)
    B = int(bins)
    if L < 1:
        raise ValueError("max_leaf_size must be >= 1")
    if B < 2:
        raise ValueError("bins must be >= 2")
    cap = 4 * L if max_sah_leaf is None else max(int(max_sah_leaf), L)

    lo = tris.min(axis=1)
    hi = tris.max(axis=1)
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        raise ValueError("triangles contain NaN or infinite coordinates")
    c = ((lo.astype(np.float64) + hi) * 0.5).astype(np.float32)

    bmin, bmax, lf, cnt, order, N, depth, visits, work = build_arrays(
        lo, hi, c, L, cap, B, int(MAX_DEPTH), float(TRAVERSAL_COST)
    )
    assert depth <= MAX_DEPTH, depth
    bmin, bmax, lf, cnt = breadth_first(bmin, bmax, lf, cnt, N)
    nodes = np.empty(N, NODE_DTYPE)
    nodes["bmin"] = bmin
    nodes["bmax"] = bmax
    nodes["left_first"] = lf
    nodes["count"] = cnt
    sizes = nodes["count"][nodes["count"] > 0]
    return BVH(
        nodes=nodes,
        order=order,
        build_seconds=time.perf_counter() - t0,
        depth=int(depth),
        leaf_count=int(sizes.size),
        leaf_size_max=int(sizes.max()),
        leaf_size_mean=float(sizes.mean()),
        node_visits=int(visits),
        triangle_visits=int(work),
    )


def sah_cost(bvh: BVH) -> float:
    """SAH cost of the tree relative to its root box, in units of one ray-triangle test:
    ``sum over inner nodes of TRAVERSAL_COST * A(n) / A(root) + sum over leaves of
    count * A(n) / A(root)`` (half areas; the usual tree-quality measure, lower is better)."""
    nodes = bvh.nodes
    d = nodes["bmax"].astype(np.float64) - nodes["bmin"]
    a = d[:, 0] * d[:, 1] + d[:, 1] * d[:, 2] + d[:, 2] * d[:, 0]
    root = a[0]
    if not root > 0:
        return float("nan")
    cnt = nodes["count"].astype(np.float64)
    per = np.where(cnt > 0, cnt, TRAVERSAL_COST) * a
    return float(per.sum() / root)


# ---------------------------------------------------------------------------------------
# structure check


def validate(bvh: BVH, triangles) -> None:
    """Raise ``AssertionError`` unless ``bvh`` is a well-formed BVH over ``triangles``.

    Checks: node dtype, every node reachable from the root exactly once with adjacent
    children, leaves partition the BVH slots ``[0, T)``, ``order`` is a permutation, every
    leaf box holds its triangles, child boxes lie inside their parent, and depth bounds.
    """
    tris = _as_triangles(triangles)
    T = tris.shape[0]
    nodes = bvh.nodes
    assert nodes.dtype == NODE_DTYPE, nodes.dtype
    N = nodes.shape[0]
    assert N >= 1
    order = bvh.order
    assert order.dtype == np.int32 and order.shape == (T,)
    assert np.array_equal(np.sort(order), np.arange(T)), "order is not a permutation"
    lf = nodes["left_first"].astype(np.int64)
    cnt = nodes["count"].astype(np.int64)
    bmin = nodes["bmin"]
    bmax = nodes["bmax"]
    assert (cnt >= 0).all()
    assert (bmin <= bmax).all(), "inverted node box"

    seen = np.zeros(N, np.int64)
    covered = np.zeros(T + 1, np.int64)  # difference array of leaf slot coverage
    level = np.zeros(1, np.int64)
    depth = 0
    max_leaf_depth = 0
    while level.size:
        seen[level] += 1
        c = cnt[level]
        leaf = level[c > 0]
        inner = level[c == 0]
        if leaf.size:
            max_leaf_depth = depth
            a = lf[leaf]
            b = a + cnt[leaf]
            assert (a >= 0).all() and (b <= T).all(), "leaf range out of bounds"
            np.add.at(covered, a, 1)
            np.add.at(covered, b, -1)
            slot_leaf = np.repeat(leaf, cnt[leaf])
            slots = np.concatenate([np.arange(x, y) for x, y in zip(a, b)])
            v = tris[order[slots]]  # (m, 3, 3)
            assert (v.min(axis=1) >= bmin[slot_leaf]).all(), "triangle outside leaf box"
            assert (v.max(axis=1) <= bmax[slot_leaf]).all(), "triangle outside leaf box"
        if inner.size:
            ch = lf[inner]
            assert (ch >= 1).all() and (ch + 1 < N).all(), "child index out of bounds"
            assert (ch > inner).all(), "child before parent"
            for k in (0, 1):
                assert (bmin[ch + k] >= bmin[inner]).all(), "child box outside parent"
                assert (bmax[ch + k] <= bmax[inner]).all(), "child box outside parent"
            level = np.concatenate([ch, ch + 1])
        else:
            level = inner
        depth += 1
        assert depth <= MAX_DEPTH + 1, "tree deeper than MAX_DEPTH"
    assert (seen == 1).all(), "node unreachable or reached twice"
    assert (np.cumsum(covered)[:T] == 1).all(), "BVH slot not in exactly one leaf"
    assert max_leaf_depth <= MAX_DEPTH
    assert max_leaf_depth == bvh.depth, (max_leaf_depth, bvh.depth)


# ---------------------------------------------------------------------------------------
# reference traversal


def _moller_trumbore(o, d, v0, e1, e2, tmin, tmax):
    """Möller–Trumbore, broadcasting rays ``(..., 3)`` against triangles ``(..., 3)``.

    Returns ``(t, u, v)`` with ``t = inf`` where there is no hit in ``(tmin, tmax)``.
    """
    p = np.cross(d, e2)
    det = np.sum(e1 * p, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        s = o - v0
        u = np.sum(s * p, axis=-1) * inv
        q = np.cross(s, e1)
        v = np.sum(d * q, axis=-1) * inv
        t = np.sum(e2 * q, axis=-1) * inv
        hit = (det != 0) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > tmin) & (t < tmax)
    return np.where(hit, t, np.inf), u, v


def _rays(origins, dirs):
    o = np.asarray(origins, np.float64).reshape(-1, 3)
    d = np.asarray(dirs, np.float64).reshape(-1, 3)
    if o.shape != d.shape:
        raise ValueError("origins and dirs must have the same shape (R, 3)")
    return o, d


def intersect_brute(triangles, origins, dirs, tmin=0.0, tmax=np.inf):
    """Closest hit of every ray against every triangle (float64 Möller–Trumbore).

    Returns ``(t, tri, u, v)``: ``(R,)`` float64 ``t`` (``inf`` on a miss), int64 original
    triangle index (``-1`` on a miss; the lowest index on an exact tie), barycentrics.
    """
    tris = np.asarray(triangles, np.float64).reshape(-1, 3, 3)
    o, d = _rays(origins, dirs)
    R = o.shape[0]
    v0 = tris[:, 0]
    e1 = tris[:, 1] - v0
    e2 = tris[:, 2] - v0
    t_out = np.full(R, np.inf)
    i_out = np.full(R, -1, np.int64)
    u_out = np.zeros(R)
    v_out = np.zeros(R)
    if tris.shape[0] == 0 or R == 0:
        return t_out, i_out, u_out, v_out
    chunk = max(1, 2_000_000 // tris.shape[0])
    for r0 in range(0, R, chunk):
        sl = slice(r0, min(R, r0 + chunk))
        t, u, v = _moller_trumbore(
            o[sl, None, :], d[sl, None, :], v0[None], e1[None], e2[None], tmin, tmax
        )
        k = np.argmin(t, axis=1)
        rows = np.arange(k.size)
        tk = t[rows, k]
        hit = np.isfinite(tk)
        t_out[sl] = tk
        i_out[sl] = np.where(hit, k, -1)
        u_out[sl] = np.where(hit, u[rows, k], 0.0)
        v_out[sl] = np.where(hit, v[rows, k], 0.0)
    return t_out, i_out, u_out, v_out


def _slab(o, inv_d, bmin, bmax, tmax):
    """Entry distance of a ray into box ``[bmin, bmax]`` or ``inf`` (``bmin`` etc. (k, 3))."""
    with np.errstate(invalid="ignore"):
        t1 = (bmin - o) * inv_d
        t2 = (bmax - o) * inv_d
    tnear = np.fmax.reduce(np.fmin(t1, t2), axis=-1)
    tfar = np.fmin.reduce(np.fmax(t1, t2), axis=-1)
    tnear = np.maximum(tnear, 0.0)
    tfar = np.minimum(tfar * (1 + 1e-12), tmax)
    return np.where(tnear <= tfar, tnear, np.inf)


def intersect_bvh_numpy(bvh: BVH, triangles, origins, dirs, tmin=0.0, tmax=np.inf):
    """Closest hit through the flattened BVH, walked as the OpenCL kernel does.

    Stack of ``STACK_SIZE`` node indices; at an inner node both children are box-tested, the
    near one is visited next and the far one pushed. Returns the same tuple as
    :func:`intersect_brute`, with original triangle indices.
    """
    tris = np.asarray(triangles, np.float64).reshape(-1, 3, 3)[bvh.order]  # BVH order
    v0 = tris[:, 0]
    e1 = tris[:, 1] - v0
    e2 = tris[:, 2] - v0
    o_all, d_all = _rays(origins, dirs)
    R = o_all.shape[0]
    nodes = bvh.nodes
    bmin = nodes["bmin"].astype(np.float64)
    bmax = nodes["bmax"].astype(np.float64)
    lf = nodes["left_first"].astype(np.int64)
    cnt = nodes["count"].astype(np.int64)
    t_out = np.full(R, np.inf)
    i_out = np.full(R, -1, np.int64)
    u_out = np.zeros(R)
    v_out = np.zeros(R)
    for r in range(R):
        o = o_all[r]
        d = d_all[r]
        with np.errstate(divide="ignore"):
            inv_d = 1.0 / d
        best_t, best_i, best_u, best_v = tmax, -1, 0.0, 0.0
        if _slab(o, inv_d, bmin[0:1], bmax[0:1], best_t)[0] == np.inf:
            continue
        stack = []
        node = 0
        while True:
            if cnt[node] > 0:
                a = lf[node]
                b = a + cnt[node]
                t, u, v = _moller_trumbore(o, d, v0[a:b], e1[a:b], e2[a:b], tmin, best_t)
                k = int(np.argmin(t))
                if t[k] < best_t:
                    best_t, best_i, best_u, best_v = t[k], a + k, u[k], v[k]
                node = -1
            else:
                c = lf[node]
                tn = _slab(o, inv_d, bmin[c : c + 2], bmax[c : c + 2], best_t)
                if tn[0] == np.inf and tn[1] == np.inf:
                    node = -1
                elif tn[1] == np.inf:
                    node = c
                elif tn[0] == np.inf:
                    node = c + 1
                else:
                    near, far = (c, c + 1) if tn[0] <= tn[1] else (c + 1, c)
                    stack.append((far, max(tn[0], tn[1])))
                    assert len(stack) <= STACK_SIZE
                    node = near
            while node < 0 and stack:
                far, tfar_entry = stack.pop()
                if tfar_entry < best_t:
                    node = far
            if node < 0:
                break
        if best_i >= 0:
            t_out[r] = best_t
            i_out[r] = int(bvh.order[best_i])
            u_out[r] = best_u
            v_out[r] = best_v
    return t_out, i_out, u_out, v_out
