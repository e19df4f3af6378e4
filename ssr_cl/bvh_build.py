"""Compiled binned-SAH BVH build (numba): the inner loops of ``ssr_cl.bvh.build_bvh``.

Input: per-triangle boxes ``lo``/``hi`` and centroids ``c`` as ``(T, 3)`` float32. Output:
the flattened node arrays of ``ssr_cl.bvh`` (``NODE_DTYPE`` fields as separate arrays) and
the BVH-order permutation. Top-down, depth first, in place: a node's triangles are a
contiguous range of the working arrays; one pass computes its boxes, one bins its centroids
on all three axes, one partitions the range. So a node of ``n`` triangles costs ``O(n + B)``
and the whole build ``O(sum over nodes of n) = O(T * mean leaf depth)``; the number of node
visits (``visits``) and the triangle-visits (``work``) are returned so a test can count them.

Split rules (the same as the numpy level-by-level build this replaced):

* ``n <= leaf`` is a leaf;
* otherwise the best split over ``B`` centroid bins on each axis minimises
  ``A_L * N_L + A_R * N_R`` (half areas); with ``n <= cap`` the node stays a leaf unless
  ``TRAVERSAL_COST * A + best < n * A``;
* a node whose centroids coincide on every axis, or whose best split would break the depth
  bound ``depth + 1 + k(max(N_L, N_R)) <= max_depth`` (docstring of ``ssr_cl.bvh``), is
  split at the middle of its range.

Children are allocated as an adjacent pair after their parent (``left_first``,
``left_first + 1``); the left child is built first, so the nodes come out in depth-first
order, and ``breadth_first`` renumbers them level by level (root, its two children, their
four...: the order of the numpy build this replaced, so its top levels stay together at the
front of the array). Every loop is bounded by the triangle count or the node count.
"""

from __future__ import annotations

import numpy as np
try:
    from numba import njit
except ImportError:  # numba is a dependency (setup.cfg); where it is missing (a bare host), the
    # same loops run as plain Python: the same tree, some hundred times slower (small scenes only)
    def njit(*args, **kwargs):
        return args[0] if args and callable(args[0]) else (lambda f: f)

__all__ = ["build_arrays", "breadth_first", "median_depth"]


@njit(cache=True, inline="always")
def median_depth(n, leaf):
    """``k(n)``: median splits that bring ``n`` triangles to leaves of ``<= leaf``."""
    m = (n + leaf - 1) // leaf
    k = 0
    p = 1
    while p < m:  # at most 31 rounds for int32 counts
        p *= 2
        k += 1
    return k


@njit(cache=True, inline="always")
def _half_area(x0, y0, z0, x1, y1, z1):
    dx = x1 - x0
    dy = y1 - y0
    dz = z1 - z0
    return dx * dy + dy * dz + dz * dx


@njit(cache=True)
def build_arrays(lo, hi, c, leaf, cap, nbins, max_depth, traversal_cost):
    """Build over ``T`` triangles; returns ``(bmin, bmax, left_first, count, order, N, depth,
    visits, work)``: node arrays sized ``2T - 1`` of which the first ``N`` are used."""
    T = lo.shape[0]
    max_nodes = 2 * T - 1
    bmin = np.empty((max_nodes, 3), np.float32)
    bmax = np.empty((max_nodes, 3), np.float32)
    lf = np.empty(max_nodes, np.int32)
    cnt = np.empty(max_nodes, np.int32)
    order = np.arange(T).astype(np.int32)
    # working copies, permuted with ``order`` so a node's data stays contiguous
    wlo = lo.copy()
    whi = hi.copy()
    wc = c.copy()

    B = nbins
    bin_n = np.zeros((3, B), np.int64)
    bin_lo = np.empty((3, B, 3), np.float32)
    bin_hi = np.empty((3, B, 3), np.float32)
    right_area = np.empty(B, np.float64)
    right_n = np.empty(B, np.int64)
    scale = np.zeros(3, np.float32)

    # depth-first task stack: node id, first slot, count, depth (<= max_depth + 2 entries)
    stack = np.empty((max_depth + 2, 4), np.int64)
    sp = 0
    stack[0, 0] = 0
    stack[0, 1] = 0
    stack[0, 2] = T
    stack[0, 3] = 0
    sp = 1
    next_id = 1
    deepest = 0
    visits = 0
    work = 0
    inf = np.float32(np.inf)

    while sp > 0:
        sp -= 1
        node = stack[sp, 0]
        s0 = stack[sp, 1]
        n = stack[sp, 2]
        d = stack[sp, 3]
        e0 = s0 + n
        visits += 1
        work += n

        # ---- node box and centroid box --------------------------------------------------
        bx0 = inf
        by0 = inf
        bz0 = inf
        bx1 = -inf
        by1 = -inf
        bz1 = -inf
        cx0 = inf
        cy0 = inf
        cz0 = inf
        cx1 = -inf
        cy1 = -inf
        cz1 = -inf
        for i in range(s0, e0):
            bx0 = min(bx0, wlo[i, 0])
            by0 = min(by0, wlo[i, 1])
            bz0 = min(bz0, wlo[i, 2])
            bx1 = max(bx1, whi[i, 0])
            by1 = max(by1, whi[i, 1])
            bz1 = max(bz1, whi[i, 2])
            cx0 = min(cx0, wc[i, 0])
            cy0 = min(cy0, wc[i, 1])
            cz0 = min(cz0, wc[i, 2])
            cx1 = max(cx1, wc[i, 0])
            cy1 = max(cy1, wc[i, 1])
            cz1 = max(cz1, wc[i, 2])
        bmin[node, 0] = bx0
        bmin[node, 1] = by0
        bmin[node, 2] = bz0
        bmax[node, 0] = bx1
        bmax[node, 1] = by1
        bmax[node, 2] = bz1

        if n <= leaf:
            lf[node] = s0
            cnt[node] = n
            deepest = max(deepest, d)
            continue

        # ---- binned SAH on three axes ---------------------------------------------------
        cmin = (cx0, cy0, cz0)
        ext = (np.float64(cx1) - cx0, np.float64(cy1) - cy0, np.float64(cz1) - cz0)
        for a in range(3):
            scale[a] = 0.0
            if ext[a] > 0.0:
                sc = B / ext[a]
                if np.isfinite(sc) and sc <= 1e37:
                    scale[a] = np.float32(sc)
        for a in range(3):
            for b in range(B):
                bin_n[a, b] = 0
                for j in range(3):
                    bin_lo[a, b, j] = inf
                    bin_hi[a, b, j] = -inf
        c0 = np.float32(cmin[0])
        c1 = np.float32(cmin[1])
        c2 = np.float32(cmin[2])
        s0x = scale[0]
        s1x = scale[1]
        s2x = scale[2]
        for i in range(s0, e0):
            l0 = wlo[i, 0]
            l1 = wlo[i, 1]
            l2 = wlo[i, 2]
            h0 = whi[i, 0]
            h1 = whi[i, 1]
            h2 = whi[i, 2]
            b0 = min(max(int((wc[i, 0] - c0) * s0x), 0), B - 1)
            b1 = min(max(int((wc[i, 1] - c1) * s1x), 0), B - 1)
            b2 = min(max(int((wc[i, 2] - c2) * s2x), 0), B - 1)
            for a in range(3):
                bi = b0 if a == 0 else (b1 if a == 1 else b2)
                bin_n[a, bi] += 1
                bin_lo[a, bi, 0] = min(bin_lo[a, bi, 0], l0)
                bin_lo[a, bi, 1] = min(bin_lo[a, bi, 1], l1)
                bin_lo[a, bi, 2] = min(bin_lo[a, bi, 2], l2)
                bin_hi[a, bi, 0] = max(bin_hi[a, bi, 0], h0)
                bin_hi[a, bi, 1] = max(bin_hi[a, bi, 1], h1)
                bin_hi[a, bi, 2] = max(bin_hi[a, bi, 2], h2)

        best = np.inf
        best_axis = -1
        best_split = 0
        best_nl = 0
        for a in range(3):
            if scale[a] == 0.0:
                continue
            # suffix sweep: right_*[s] covers bins [s + 1, B)
            rx0 = inf
            ry0 = inf
            rz0 = inf
            rx1 = -inf
            ry1 = -inf
            rz1 = -inf
            rn = 0
            for s in range(B - 2, -1, -1):
                b = s + 1
                rx0 = min(rx0, bin_lo[a, b, 0])
                ry0 = min(ry0, bin_lo[a, b, 1])
                rz0 = min(rz0, bin_lo[a, b, 2])
                rx1 = max(rx1, bin_hi[a, b, 0])
                ry1 = max(ry1, bin_hi[a, b, 1])
                rz1 = max(rz1, bin_hi[a, b, 2])
                rn += bin_n[a, b]
                right_n[s] = rn
                right_area[s] = _half_area(rx0, ry0, rz0, rx1, ry1, rz1) if rn > 0 else 0.0
            lx0 = inf
            ly0 = inf
            lz0 = inf
            lx1 = -inf
            ly1 = -inf
            lz1 = -inf
            ln = 0
            for s in range(B - 1):
                lx0 = min(lx0, bin_lo[a, s, 0])
                ly0 = min(ly0, bin_lo[a, s, 1])
                lz0 = min(lz0, bin_lo[a, s, 2])
                lx1 = max(lx1, bin_hi[a, s, 0])
                ly1 = max(ly1, bin_hi[a, s, 1])
                lz1 = max(lz1, bin_hi[a, s, 2])
                ln += bin_n[a, s]
                if ln == 0 or right_n[s] == 0:
                    continue
                cost = _half_area(lx0, ly0, lz0, lx1, ly1, lz1) * ln + right_area[s] * right_n[s]
                if cost < best:  # a NaN or inf cost is never taken
                    best = cost
                    best_axis = a
                    best_split = s
                    best_nl = ln

        parea = _half_area(np.float64(bx0), np.float64(by0), np.float64(bz0),
                           np.float64(bx1), np.float64(by1), np.float64(bz1))
        if n <= cap and not (traversal_cost * parea + best < n * parea):
            lf[node] = s0
            cnt[node] = n
            deepest = max(deepest, d)
            continue

        # ---- partition ------------------------------------------------------------------
        median = best_axis < 0
        if not median:
            big = max(best_nl, n - best_nl)
            median = d + 1 + median_depth(big, leaf) > max_depth
        if median:
            nl = n // 2  # the range as it stands: left half, right half
        else:
            a = best_axis
            ca = np.float32(cmin[a])
            sa = scale[a]
            i = s0
            j = e0 - 1
            while True:  # Hoare: i only rises, j only falls, so at most n + 1 steps
                while i <= j and min(max(int((wc[i, a] - ca) * sa), 0), B - 1) <= best_split:
                    i += 1
                while i < j and min(max(int((wc[j, a] - ca) * sa), 0), B - 1) > best_split:
                    j -= 1
                if i >= j:
                    break
                for k in range(3):
                    t = wlo[i, k]
                    wlo[i, k] = wlo[j, k]
                    wlo[j, k] = t
                    t = whi[i, k]
                    whi[i, k] = whi[j, k]
                    whi[j, k] = t
                    t = wc[i, k]
                    wc[i, k] = wc[j, k]
                    wc[j, k] = t
                ti = order[i]
                order[i] = order[j]
                order[j] = ti
                i += 1
                j -= 1
            nl = i - s0

        child = next_id
        next_id += 2
        lf[node] = child
        cnt[node] = 0
        # push right, then left: the left subtree is built (and numbered) first
        stack[sp, 0] = child + 1
        stack[sp, 1] = s0 + nl
        stack[sp, 2] = n - nl
        stack[sp, 3] = d + 1
        sp += 1
        stack[sp, 0] = child
        stack[sp, 1] = s0
        stack[sp, 2] = nl
        stack[sp, 3] = d + 1
        sp += 1

    return bmin, bmax, lf, cnt, order, next_id, deepest, visits, work


@njit(cache=True)
def breadth_first(bmin, bmax, lf, cnt, n):
    """The first ``n`` nodes renumbered in breadth-first order (children stay adjacent)."""
    ob = np.empty((n, 3), np.float32)
    oB = np.empty((n, 3), np.float32)
    olf = np.empty(n, np.int32)
    ocnt = np.empty(n, np.int32)
    queue = np.empty(n, np.int64)  # old id of each new id
    queue[0] = 0
    tail = 1
    for new in range(n):  # every node is enqueued once, by its parent
        old = queue[new]
        for k in range(3):
            ob[new, k] = bmin[old, k]
            oB[new, k] = bmax[old, k]
        ocnt[new] = cnt[old]
        if cnt[old] > 0:
            olf[new] = lf[old]
        else:
            olf[new] = tail
            queue[tail] = lf[old]
            queue[tail + 1] = lf[old] + 1
            tail += 2
    return ob, oB, olf, ocnt
