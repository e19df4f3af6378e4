"""Binned-SAH BVH build in numpy, flattened nodes, and a numpy reference traversal.

Node layout (docs/architecture.md, "BVH"): ``NODE_DTYPE`` is 32 bytes, matching
``struct BvhNode { float bmin[3]; int left_first; float bmax[3]; int count; }``.
``count > 0`` is a leaf holding the BVH-order triangles ``[left_first, left_first + count)``;
``count == 0`` is an inner node whose children are ``left_first`` and ``left_first + 1``.
The root is node 0; a one-triangle scene is a single root leaf.

The build is breadth-first: every node of one level is processed at once with segmented
numpy operations (``reduceat`` over the contiguous triangle ranges of the nodes,
``bincount`` / ``minimum.at`` over ``(node, bin)`` keys), so the Python loop runs once a
level, never once a node.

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


def _median_depth(n: np.ndarray, leaf: int) -> np.ndarray:
    """``k(n)``: median splits needed to bring ``n`` triangles to leaves of ``<= leaf``."""
    m = (n.astype(np.int64) + leaf - 1) // leaf
    k = np.zeros(m.shape, np.int64)
    big = m > 1
    k[big] = np.floor(np.log2((m[big] - 1).astype(np.float64))).astype(np.int64) + 1
    return k


def _half_area(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    d = hi.astype(np.float64) - lo.astype(np.float64)
    return d[..., 0] * d[..., 1] + d[..., 1] * d[..., 2] + d[..., 2] * d[..., 0]


def _half_area32(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Half surface area of boxes stored as ``(3, ...)`` float32 component planes."""
    d = hi - lo
    return d[0] * d[1] + d[1] * d[2] + d[2] * d[0]


def _sweeps(op, x: np.ndarray):
    """Prefix and suffix ``op``-scans of ``(3, B, A)`` bin boxes for the ``B - 1`` splits.

    ``left[:, s]`` combines bins ``[0, s]``, ``right[:, s]`` bins ``[s + 1, B)``. A loop over
    bins of whole-plane ufunc calls: ``ufunc.accumulate`` along a middle axis is ~10x slower.
    """
    nb = x.shape[1]
    left = np.empty((3, nb - 1) + x.shape[2:], x.dtype)
    right = np.empty_like(left)
    left[:, 0] = x[:, 0]
    for i in range(1, nb - 1):
        op(left[:, i - 1], x[:, i], out=left[:, i])
    right[:, nb - 2] = x[:, nb - 1]
    for i in range(nb - 3, -1, -1):
        op(right[:, i + 1], x[:, i + 1], out=right[:, i])
    return left, right


def _binned_sah(W, seg, cnt, cmin, cmax, B):
    """Best binned-SAH split of every node of a level, searched on all three axes.

    ``W`` is the ``(9, n)`` working set of the nodes' triangles (grouped by node, ``seg`` the
    node of each), ``cnt``/``cmin``/``cmax`` per node. Returns per node the SAH cost
    ``A_L * N_L + A_R * N_R`` of the best split (``inf`` when no axis separates the
    centroids), its axis, its bin ``s`` (left = bins ``[0, s]``), ``N_L``; and the ``(3, n)``
    bin of every triangle on every axis.
    """
    A = cnt.size
    n = seg.size
    ext = cmax.astype(np.float64) - cmin
    scale = np.where(ext > 0, B / ext, 0.0)
    scale[~np.isfinite(scale) | (scale > 1e37)] = 0.0
    scale32 = scale.astype(np.float32)
    best_cost = np.full(A, np.inf)
    best_axis = np.zeros(A, np.int64)
    best_split = np.zeros(A, np.int64)
    best_nl = np.zeros(A, np.int64)
    bins = np.empty((3, n), np.int16 if B < 2**15 else np.int32)
    ar = np.arange(A)
    segB = seg * B
    for a in range(3):
        b = (W[6 + a] - np.repeat(cmin[:, a], cnt)) * np.repeat(scale32[:, a], cnt)
        bi = b.astype(np.intp)
        np.minimum(bi, B - 1, out=bi)
        np.maximum(bi, 0, out=bi)
        bins[a] = bi
        # node-major keys: the working set is grouped by node, so the scatters below walk
        # the tables in order (cache friendly); the sweeps then want bin-major planes.
        key = segB + bi
        bc = np.bincount(key, minlength=A * B).reshape(A, B).T
        blo = np.full((3, A * B), np.inf, np.float32)
        bhi = np.full((3, A * B), -np.inf, np.float32)
        for j in range(3):
            np.minimum.at(blo[j], key, W[j])
            np.maximum.at(bhi[j], key, W[3 + j])
        blo = np.ascontiguousarray(blo.reshape(3, A, B).transpose(0, 2, 1))
        bhi = np.ascontiguousarray(bhi.reshape(3, A, B).transpose(0, 2, 1))
        lc = np.cumsum(bc, axis=0)[:-1]  # (B - 1, A)
        rc = cnt - lc
        llo, rlo = _sweeps(np.minimum, blo)
        lhi, rhi = _sweeps(np.maximum, bhi)
        cost = _half_area32(llo, lhi) * lc + _half_area32(rlo, rhi) * rc
        cost[(lc == 0) | (rc == 0) | ~np.isfinite(cost)] = np.inf
        s = np.argmin(cost, axis=0)
        c = cost[s, ar]
        better = c < best_cost
        best_cost[better] = c[better]
        best_axis[better] = a
        best_split[better] = s[better]
        best_nl[better] = lc[s, ar][better]
    return best_cost, best_axis, best_split, best_nl, bins


def _chosen_bin(bins, axis, seg):
    """The bin of each triangle on its node's chosen axis."""
    ax = axis[seg]
    return np.where(ax == 0, bins[0], np.where(ax == 1, bins[1], bins[2]))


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
    median of its range.
    """
    t0 = time.perf_counter()
    tris = _as_triangles(triangles)
    T = tris.shape[0]
    if T == 0:
        raise ValueError("cannot build a BVH over zero triangles")
    if T >= 2**31 - 1:
        raise ValueError("too many triangles for int32 indices")
    L = int(max_leaf_size)
    B = int(bins)
    if L < 1:
        raise ValueError("max_leaf_size must be >= 1")
    if B < 2:
        raise ValueError("bins must be >= 2")
    cap = 4 * L if max_sah_leaf is None else max(int(max_sah_leaf), L)

    # Working set, structure of arrays: rows 0-2 box min, 3-5 box max, 6-8 box centre.
    W = np.empty((9, T), np.float32)
    for j in range(3):
        x = tris[:, :, j]
        np.minimum(np.minimum(x[:, 0], x[:, 1]), x[:, 2], out=W[j])
        np.maximum(np.maximum(x[:, 0], x[:, 1]), x[:, 2], out=W[3 + j])
    if not (np.isfinite(W[0:3]).all() and np.isfinite(W[3:6]).all()):
        raise ValueError("triangles contain NaN or infinite coordinates")
    for j in range(3):
        W[6 + j] = (W[j].astype(np.float64) + W[3 + j]) * 0.5
    tid = np.arange(T, dtype=np.int32)

    max_nodes = 2 * T - 1
    n_bmin = np.empty((max_nodes, 3), np.float32)
    n_bmax = np.empty((max_nodes, 3), np.float32)
    n_lf = np.empty(max_nodes, np.int32)
    n_cnt = np.empty(max_nodes, np.int32)
    order = np.empty(T, np.int32)

    # Active nodes of the current level: ids, first BVH slot, offsets into the working set.
    ids = np.zeros(1, np.int64)
    start = np.zeros(1, np.int64)
    off = np.array([0, T], np.int64)
    next_id = 1
    level = 0
    depth = 0
    leaf_sizes = []

    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        while ids.size:
            A = ids.size
            n = int(off[-1])
            cnt = np.diff(off)
            starts = off[:-1]
            seg = np.repeat(np.arange(A, dtype=np.int64), cnt)
            local = np.arange(n, dtype=np.int64) - off[seg]

            lo = np.stack([np.minimum.reduceat(W[j], starts) for j in range(3)], axis=1)
            hi = np.stack([np.maximum.reduceat(W[3 + j], starts) for j in range(3)], axis=1)
            cmin = np.stack([np.minimum.reduceat(W[6 + j], starts) for j in range(3)], axis=1)
            cmax = np.stack([np.maximum.reduceat(W[6 + j], starts) for j in range(3)], axis=1)
            n_bmin[ids] = lo
            n_bmax[ids] = hi

            # ---- SAH over (node, axis, bin), candidate nodes only -----------------------
            cand = cnt > L
            best_cost = np.full(A, np.inf)
            best_axis = np.zeros(A, np.int64)
            best_split = np.zeros(A, np.int64)
            best_nl = np.zeros(A, np.int64)
            ci = np.flatnonzero(cand)
            if ci.size == A:
                cel = None
                res = _binned_sah(W, seg, cnt, cmin, cmax, B)
            elif ci.size:
                cel = cand[seg]
                ccnt = cnt[ci]
                cseg = np.repeat(np.arange(ci.size, dtype=np.int64), ccnt)
                res = _binned_sah(W[:, cel], cseg, ccnt, cmin[ci], cmax[ci], B)
            if ci.size:
                best_cost[ci], best_axis[ci], best_split[ci], best_nl[ci], cbins = res

            parea = _half_area(lo, hi)
            split_cost = TRAVERSAL_COST * parea + best_cost
            leaf = ~cand | ((cnt <= cap) & ~(split_cost < cnt * parea))
            split = ~leaf
            big = np.maximum(best_nl, cnt - best_nl)
            median = split & (
                ~np.isfinite(best_cost) | (level + 1 + _median_depth(big, L) > MAX_DEPTH)
            )
            nl = np.where(median, cnt // 2, best_nl)

            # ---- leaves ------------------------------------------------------------------
            if leaf.any():
                lf = np.flatnonzero(leaf)
                n_lf[ids[lf]] = start[lf]
                n_cnt[ids[lf]] = cnt[lf]
                leaf_sizes.append(cnt[lf])
                depth = level
                el = leaf[seg]
                order[(start[seg] + local)[el]] = tid[el]

            if not split.any():
                break

            # ---- partition the ranges of the split nodes --------------------------------
            if cel is None:
                is_left = _chosen_bin(cbins, best_axis, seg) <= best_split[seg]
            else:
                is_left = np.zeros(n, bool)
                is_left[cel] = _chosen_bin(cbins, best_axis[ci], cseg) <= best_split[ci][cseg]
            med_el = median[seg]
            is_left[med_el] = (local < nl[seg])[med_el]
            il = is_left.astype(np.int64)
            excl = np.cumsum(il) - il
            lrank = excl - excl[starts][seg]
            newlocal = np.where(is_left, lrank, nl[seg] + (local - lrank))

            sp = np.flatnonzero(split)
            S = sp.size
            child = next_id + 2 * np.arange(S, dtype=np.int64)
            n_lf[ids[sp]] = child
            n_cnt[ids[sp]] = 0
            next_id += 2 * S

            pcnt = cnt[sp]
            pbase = np.zeros(A, np.int64)
            pbase[sp] = np.cumsum(pcnt) - pcnt
            keep = split[seg]
            dest = (pbase[seg] + newlocal)[keep]
            inv = np.empty(dest.size, np.int64)
            inv[dest] = np.flatnonzero(keep)
            W = np.take(W, inv, axis=1)
            tid = tid[inv]

            ccnt = np.empty(2 * S, np.int64)
            ccnt[0::2] = nl[sp]
            ccnt[1::2] = pcnt - nl[sp]
            cstart = np.empty(2 * S, np.int64)
            cstart[0::2] = start[sp]
            cstart[1::2] = start[sp] + nl[sp]
            ids = np.arange(child[0], child[0] + 2 * S, dtype=np.int64)
            start = cstart
            off = np.concatenate([[0], np.cumsum(ccnt)])
            level += 1

    N = next_id
    assert depth <= MAX_DEPTH, depth
    nodes = np.empty(N, NODE_DTYPE)
    nodes["bmin"] = n_bmin[:N]
    nodes["bmax"] = n_bmax[:N]
    nodes["left_first"] = n_lf[:N]
    nodes["count"] = n_cnt[:N]
    sizes = np.concatenate(leaf_sizes)
    return BVH(
        nodes=nodes,
        order=order,
        build_seconds=time.perf_counter() - t0,
        depth=int(depth),
        leaf_count=int(sizes.size),
        leaf_size_max=int(sizes.max()),
        leaf_size_mean=float(sizes.mean()),
    )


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
