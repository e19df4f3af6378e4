"""BVH build (structure, depth bound, degenerate inputs) and traversal against brute force."""

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ssr_cl.bvh import (
    MAX_DEPTH,
    NODE_DTYPE,
    STACK_SIZE,
    BVH,
    build_bvh,
    intersect_brute,
    intersect_bvh_numpy,
    validate,
)


# ---------------------------------------------------------------------------------------
# helpers


def soup(seed, n, size=0.05, scale=1.0, offset=0.0):
    rng = np.random.default_rng(seed)
    c = rng.random((n, 1, 3))
    tris = c + rng.normal(0.0, size, (n, 3, 3))
    return (tris * scale + offset).astype(np.float32)


def rays_at(tris, seed, n=200, spread=0.3):
    """Rays from a sphere around the scene aimed at random points of its box."""
    rng = np.random.default_rng(seed)
    v = tris.reshape(-1, 3).astype(np.float64)
    lo, hi = v.min(0), v.max(0)
    centre = (lo + hi) / 2
    radius = max(float(np.linalg.norm(hi - lo)), 1e-30)
    dirs0 = rng.normal(size=(n, 3))
    dirs0 /= np.linalg.norm(dirs0, axis=1, keepdims=True)
    origins = centre + 1.5 * radius * dirs0
    target = lo + rng.random((n, 3)) * (hi - lo)
    target += rng.normal(0.0, spread * radius, (n, 3)) * (rng.random((n, 1)) < 0.2)
    return origins, target - origins


def assert_same_hits(bvh, tris, origins, dirs, min_hit_fraction=0.0):
    tb, ib, ub, vb = intersect_brute(tris, origins, dirs)
    tv, iv, uv, vv = intersect_bvh_numpy(bvh, tris, origins, dirs)
    hit = np.isfinite(tb)
    assert np.array_equal(hit, np.isfinite(tv)), "hit/miss differs"
    assert np.array_equal(ib[~hit], iv[~hit]) and (iv[~hit] == -1).all()
    np.testing.assert_allclose(tv[hit], tb[hit], rtol=1e-5)
    differ = np.flatnonzero(hit & (ib != iv))
    for r in differ:  # only exact ties may pick another triangle
        one = slice(iv[r], iv[r] + 1)
        t_other = intersect_brute(tris[one], origins[r : r + 1], dirs[r : r + 1])[0]
        assert t_other[0] == pytest.approx(tb[r], rel=1e-9), (r, ib[r], iv[r])
    same = hit & (ib == iv)
    np.testing.assert_allclose(uv[same], ub[same], atol=1e-9)
    np.testing.assert_allclose(vv[same], vb[same], atol=1e-9)
    assert hit.mean() >= min_hit_fraction, hit.mean()
    return hit.mean()


def build_checked(tris, **kw):
    bvh = build_bvh(tris, **kw)
    validate(bvh, tris)
    return bvh


# ---------------------------------------------------------------------------------------
# layout


def test_node_dtype_matches_c_struct():
    assert NODE_DTYPE.itemsize == 32
    assert NODE_DTYPE.names == ("bmin", "left_first", "bmax", "count")
    assert [NODE_DTYPE.fields[k][1] for k in NODE_DTYPE.names] == [0, 12, 16, 28]
    assert NODE_DTYPE["bmin"].base == np.float32 and NODE_DTYPE["left_first"] == np.int32
    assert MAX_DEPTH + 1 <= STACK_SIZE == 64


def test_bvh_fields_and_stats():
    tris = soup(0, 500)
    bvh = build_checked(tris)
    assert isinstance(bvh, BVH)
    assert bvh.order.dtype == np.int32 and bvh.order.shape == (500,)
    assert bvh.build_seconds > 0
    counts = bvh.nodes["count"]
    assert bvh.leaf_count == int((counts > 0).sum())
    assert bvh.node_count == 2 * bvh.leaf_count - 1
    assert bvh.leaf_size_max == counts.max() <= 16
    assert bvh.leaf_size_mean == pytest.approx(500 / bvh.leaf_count)
    with pytest.raises(Exception):
        bvh.depth = 3  # frozen


def test_root_box_is_scene_box():
    tris = soup(1, 300)
    bvh = build_checked(tris)
    np.testing.assert_array_equal(bvh.nodes["bmin"][0], tris.reshape(-1, 3).min(0))
    np.testing.assert_array_equal(bvh.nodes["bmax"][0], tris.reshape(-1, 3).max(0))


def test_inner_box_is_union_of_children():
    tris = soup(2, 800)
    n = build_checked(tris).nodes
    inner = np.flatnonzero(n["count"] == 0)
    c = n["left_first"][inner]
    np.testing.assert_array_equal(n["bmin"][inner], np.minimum(n["bmin"][c], n["bmin"][c + 1]))
    np.testing.assert_array_equal(n["bmax"][inner], np.maximum(n["bmax"][c], n["bmax"][c + 1]))


# ---------------------------------------------------------------------------------------
# traversal equals brute force


def test_brute_force_known_hit():
    tri = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]], np.float32)
    t, i, u, v = intersect_brute(tri, [[0.25, 0.5, 2.0], [2, 2, 2]], [[0, 0, -1], [0, 0, -1]])
    assert t[0] == pytest.approx(2.0) and i[0] == 0
    assert u[0] == pytest.approx(0.25) and v[0] == pytest.approx(0.5)
    assert t[1] == np.inf and i[1] == -1
    # tmin / tmax window
    assert intersect_brute(tri, [[0.2, 0.2, 2]], [[0, 0, -1]], tmax=1.5)[1][0] == -1
    assert intersect_brute(tri, [[0.2, 0.2, 2]], [[0, 0, -1]], tmin=2.5)[1][0] == -1


@pytest.mark.parametrize(
    "seed,n,leaf", [(10, 1, 4), (11, 7, 1), (12, 300, 4), (13, 3000, 4), (14, 2000, 8)]
)
def test_random_soup_traversal(seed, n, leaf):
    tris = soup(seed, n)
    bvh = build_checked(tris, max_leaf_size=leaf)
    frac = 0.1 if n > 100 else 0.0
    assert_same_hits(bvh, tris, *rays_at(tris, seed + 100), min_hit_fraction=frac)


def test_big_triangle_soup_traversal():
    """Long overlapping triangles: SAH leaves and deep overlap."""
    tris = soup(20, 400, size=0.4)
    bvh = build_checked(tris)
    assert_same_hits(bvh, tris, *rays_at(tris, 21), min_hit_fraction=0.3)


def test_icosphere_and_box():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    box = trimesh.creation.box(extents=(3.0, 0.5, 0.5))
    box.apply_translation((0.5, 0.0, 0.0))
    tris = np.concatenate([sphere.triangles, box.triangles]).astype(np.float32)
    bvh = build_checked(tris)
    frac = assert_same_hits(bvh, tris, *rays_at(tris, 30), min_hit_fraction=0.5)
    assert frac > 0.5
    # rays from inside the sphere always hit
    rng = np.random.default_rng(31)
    d = rng.normal(size=(100, 3))
    o = np.zeros((100, 3)) + [0.0, 0.7, 0.0]
    t, i, _, _ = intersect_bvh_numpy(bvh, tris, o, d)
    assert (i >= 0).all()
    assert_same_hits(bvh, tris, o, d)


def test_matches_embree():
    """Brute force itself agrees with Embree (float32) on a mesh."""
    pytest.importorskip("embreex")
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    mesh = trimesh.creation.icosphere(subdivisions=3)
    tris = mesh.triangles.astype(np.float32)
    o, d = rays_at(tris, 40, n=100)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    t, i, _, _ = intersect_brute(tris, o, d)
    tri_e = RayMeshIntersector(mesh).intersects_first(o, d)
    hit = (i >= 0) & (tri_e >= 0)
    assert hit.sum() > 50
    assert (i[hit] == tri_e[hit]).mean() > 0.97


# ---------------------------------------------------------------------------------------
# degenerate inputs


def test_single_triangle_is_root_leaf():
    tris = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]], np.float32)
    bvh = build_checked(tris)
    assert bvh.node_count == 1 and bvh.depth == 0
    n = bvh.nodes[0]
    assert n["count"] == 1 and n["left_first"] == 0
    assert bvh.order.tolist() == [0]
    t, i, _, _ = intersect_bvh_numpy(bvh, tris, [[0.2, 0.2, 1]], [[0, 0, -1]])
    assert i[0] == 0 and t[0] == pytest.approx(1.0)


def test_all_triangles_identical():
    tri = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    tris = np.repeat(tri[None], 1000, axis=0)
    bvh = build_checked(tris)
    assert bvh.leaf_size_max <= 16
    assert bvh.depth <= 10  # median splits: ceil(log2(1000 / 4)) levels at most
    o = np.array([[0.2, 0.2, 1.0], [0.1, 0.3, -2.0], [5, 5, 1]])
    d = np.array([[0, 0, -1.0], [0.05, 0, 1.0], [0, 0, -1]])
    assert_same_hits(bvh, tris, o, d)  # every hit is a 1000-way tie


def test_zero_area_triangles():
    rng = np.random.default_rng(50)
    p = rng.random((300, 1, 3)).astype(np.float32)
    tris = np.repeat(p, 3, axis=1)  # points
    tris[:100, 2] += 0.1  # segments
    bvh = build_checked(tris)
    t, i, _, _ = intersect_bvh_numpy(bvh, tris, *rays_at(tris, 51, n=50))
    assert (i == -1).all()


def test_coplanar_grid():
    n = 40
    x, y = np.meshgrid(np.arange(n + 1, dtype=np.float64), np.arange(n + 1, dtype=np.float64))
    v = np.stack([x, y, np.zeros_like(x)], -1)
    a, b, c, d = v[:-1, :-1], v[:-1, 1:], v[1:, :-1], v[1:, 1:]
    tris = np.concatenate(
        [np.stack([a, b, d], -2).reshape(-1, 3, 3), np.stack([a, d, c], -2).reshape(-1, 3, 3)]
    ).astype(np.float32)
    bvh = build_checked(tris)
    assert (bvh.nodes["bmin"][:, 2] == 0).all() and (bvh.nodes["bmax"][:, 2] == 0).all()
    rng = np.random.default_rng(60)
    o = np.column_stack([rng.random((200, 2)) * n, np.full(200, 5.0)])
    d = np.column_stack([rng.normal(0, 0.3, (200, 2)), -np.ones(200)])
    assert_same_hits(bvh, tris, o, d, min_hit_fraction=0.9)
    # rays in the plane of the grid never hit (det == 0)
    t, i, _, _ = intersect_bvh_numpy(bvh, tris, [[-1, 0.5, 0]], [[1, 0, 0]])
    assert i[0] == -1


@pytest.mark.parametrize("scale,offset", [(1e5, 0.0), (1.0, 1e5), (1e-4, 0.0), (1e-4, 1e-4)])
def test_extreme_coordinates(scale, offset):
    tris = soup(70, 600, size=0.03, scale=scale, offset=offset)
    bvh = build_checked(tris)
    assert_same_hits(bvh, tris, *rays_at(tris, 71), min_hit_fraction=0.2)


@pytest.mark.parametrize("max_depth", [None, 12, 8])
def test_depth_bound_on_adversarial_input(monkeypatch, max_depth):
    """Exponentially spaced triangles make binned SAH peel a few off per level (natural depth
    ~43 with 2 bins); a lowered MAX_DEPTH forces median splits and the bound still holds."""
    import ssr_cl.bvh as bvh_mod

    if max_depth is not None:
        monkeypatch.setattr(bvh_mod, "MAX_DEPTH", max_depth)
    x = 2.0 ** np.arange(120, dtype=np.float64)  # up to ~1e36, still float32
    base = np.array([[1, 0, 0], [1.1, 0, 0], [1, 0.1, 0]])
    tris = (x[:, None, None] * base[None]).astype(np.float32)
    bvh = build_checked(tris, max_leaf_size=1, bins=2)
    limit = bvh_mod.MAX_DEPTH
    assert bvh.depth <= limit
    if max_depth is None:
        assert bvh.depth > 12  # the adversarial input really is deep
    assert bvh.leaf_size_max <= 4
    xs = x[::6]
    o = np.column_stack([xs * 1.02, xs * 0.02, xs])
    t, idx, _, _ = intersect_bvh_numpy(bvh, tris, o, np.tile([0, 0, -1.0], (20, 1)))
    assert idx.tolist() == list(range(0, 120, 6))


def test_leaf_size_is_hard_when_sah_leaves_disabled():
    tris = soup(80, 1000, size=0.3)
    bvh = build_checked(tris, max_leaf_size=2, max_sah_leaf=2)
    assert bvh.leaf_size_max <= 2


def test_bins_parameter():
    tris = soup(90, 500)
    for bins in (2, 3, 8, 32):
        bvh = build_checked(tris, bins=bins)
        assert_same_hits(bvh, tris, *rays_at(tris, 91, n=40))


def test_bad_input():
    with pytest.raises(ValueError):
        build_bvh(np.zeros((0, 3, 3), np.float32))
    with pytest.raises(ValueError):
        build_bvh(np.zeros((4, 3), np.float32))
    bad = soup(1, 10)
    bad[3, 1, 2] = np.nan
    with pytest.raises(ValueError):
        build_bvh(bad)
    bad[3, 1, 2] = np.inf
    with pytest.raises(ValueError):
        build_bvh(bad)


def test_validate_catches_corruption():
    tris = soup(3, 200)
    bvh = build_bvh(tris)
    nodes = bvh.nodes.copy()
    leaf = np.flatnonzero(nodes["count"] > 0)[0]
    nodes["bmax"][leaf] = nodes["bmin"][leaf]
    with pytest.raises(AssertionError):
        validate(BVH(nodes, bvh.order, 0.0, bvh.depth, 0, 0, 0.0), tris)
    order = bvh.order.copy()
    order[0] = order[1]
    with pytest.raises(AssertionError):
        validate(BVH(bvh.nodes, order, 0.0, bvh.depth, 0, 0, 0.0), tris)


# ---------------------------------------------------------------------------------------
# property test

coord = st.floats(-10, 10, allow_nan=False, width=32)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    tris=st.lists(
        st.lists(st.lists(coord, min_size=3, max_size=3), min_size=3, max_size=3),
        min_size=1,
        max_size=40,
    ),
    leaf=st.integers(1, 5),
    bins=st.integers(2, 16),
    seed=st.integers(0, 2**16),
)
def test_property_small_soups(tris, leaf, bins, seed):
    tris = np.array(tris, np.float32)
    bvh = build_checked(tris, max_leaf_size=leaf, bins=bins)
    assert bvh.depth <= MAX_DEPTH
    o, d = rays_at(tris, seed, n=16)
    assert_same_hits(bvh, tris, o, d)


# ---------------------------------------------------------------------------------------
# build work and split choice (counted, never timed)


def test_build_work_grows_like_t_log_t():
    """Every node is processed once (node visits == nodes <= 2T - 1, linear), and a node of
    n triangles costs O(n), so the triangle visits are sum over leaves of count * (depth + 1).
    From 2,000 to 16,000 triangles (8x) the per-triangle work may grow only by the ~3 extra
    levels of a balanced tree: exponent log(work ratio) / log(8) <= 1.15 (a balanced tree
    gives ~1.10; a builder that rescanned ancestors' ranges, or visited nodes twice, would
    exceed it)."""
    work = {}
    for n in (2000, 16000):
        tris = soup(120, n, size=0.01)
        bvh = build_checked(tris)
        assert bvh.node_visits == bvh.node_count <= 2 * n - 1
        leaves = bvh.nodes["count"] > 0
        # depth of every node from the parent links (children follow their parent)
        depth = np.zeros(bvh.node_count, np.int64)
        inner = np.flatnonzero(~leaves)
        for i in inner:  # parents come before children, so one pass in index order works
            c = bvh.nodes["left_first"][i]
            depth[c] = depth[c + 1] = depth[i] + 1
        expect = int((bvh.nodes["count"][leaves] * (depth[leaves] + 1)).sum())
        assert bvh.triangle_visits == expect
        work[n] = bvh.triangle_visits
    exponent = np.log(work[16000] / work[2000]) / np.log(8)
    assert 1.0 <= exponent <= 1.15, exponent


def _subtree_slots(nodes, root):
    """Number of BVH slots under node ``root``."""
    stack, total = [int(root)], 0
    while stack:
        i = stack.pop()
        if nodes["count"][i] > 0:
            total += int(nodes["count"][i])
        else:
            c = int(nodes["left_first"][i])
            stack += [c, c + 1]
    return total


def test_root_split_is_the_best_binned_sah_split():
    """numpy reference of the root's binned SAH: 16 centroid bins an axis, every split,
    cost A_L * N_L + A_R * N_R with boxes from the triangles themselves. The tree's root
    children are one of these splits and their cost equals the minimum (float32 areas:
    rtol 1e-5)."""
    tris = soup(130, 3000, size=0.02)
    bvh = build_checked(tris)
    nodes, B = bvh.nodes, 16
    lo, hi = tris.min(axis=1), tris.max(axis=1)
    c = ((lo.astype(np.float64) + hi) * 0.5).astype(np.float32)
    cmin = c.min(0)
    scale = (B / (c.max(0).astype(np.float64) - cmin)).astype(np.float32)
    bins = np.clip(((c - cmin) * scale).astype(np.int64), 0, B - 1)

    def area(m):
        d = hi[m].max(0).astype(np.float64) - lo[m].min(0)
        return d[0] * d[1] + d[1] * d[2] + d[2] * d[0]

    costs = {}
    for a in range(3):
        for s in range(B - 1):
            m = bins[:, a] <= s
            if 0 < m.sum() < len(m):
                costs[(a, s)] = area(m) * m.sum() + area(~m) * (~m).sum()
    best = min(costs.values())
    ch = int(nodes["left_first"][0])
    nl = _subtree_slots(nodes, ch)
    left = np.zeros(len(tris), bool)
    left[bvh.order[:nl]] = True
    assert any(np.array_equal(left, bins[:, a] <= s) for a, s in costs), "not a bin split"
    got = area(left) * nl + area(~left) * (len(tris) - nl)
    assert got == pytest.approx(best, rel=1e-5)


def test_sah_cost_of_hand_built_trees():
    """One leaf: cost = count. Root with two leaves: TRAVERSAL_COST + sum count * A / A_root."""
    from ssr_cl.bvh import TRAVERSAL_COST, sah_cost

    one = build_bvh(soup(140, 3), max_leaf_size=4)
    assert one.node_count == 1 and sah_cost(one) == pytest.approx(3.0)
    # two unit-cube-ish clusters far apart on x: root box 10 x 1 x 1, leaves 1 x 1 x 1
    t = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 1]], [[1, 1, 1], [0, 1, 0], [1, 0, 0]],
                  [[9, 0, 0], [10, 0, 0], [9, 1, 1]], [[10, 1, 1], [9, 1, 0], [10, 0, 0]]],
                 np.float32)
    bvh = build_checked(t, max_leaf_size=2, max_sah_leaf=2)
    assert bvh.node_count == 3
    a_root, a_leaf = 10 + 1 + 10, 3.0
    assert sah_cost(bvh) == pytest.approx(TRAVERSAL_COST + 2 * (2 * a_leaf / a_root))


def test_nodes_are_numbered_breadth_first():
    """Root, then its two children, then theirs: the depth of node i never decreases with i,
    and the children of inner nodes come in the order of their parents (left_first rises by 2
    from 1)."""
    tris = soup(150, 3000, size=0.02)
    nodes = build_checked(tris).nodes
    inner = np.flatnonzero(nodes["count"] == 0)
    ch = nodes["left_first"][inner]
    np.testing.assert_array_equal(ch, 1 + 2 * np.arange(inner.size))
    depth = np.zeros(len(nodes), np.int64)
    for i, c in zip(inner, ch):
        depth[c] = depth[c + 1] = depth[i] + 1
    assert (np.diff(depth) >= 0).all()


def test_the_build_without_numba_gives_the_same_tree(tmp_path):
    """numba is a dependency; where it is missing, ssr_cl.bvh_build's loops run as plain Python
    (a bare GPU host): the node array must be the same, byte for byte."""
    import subprocess
    import sys

    code = (
        "import sys, numpy as np\n"
        "if sys.argv[1] == 'off': sys.modules['numba'] = None\n"
        "from ssr_cl.bvh import build_bvh\n"
        "rng = np.random.default_rng(5)\n"
        "c = rng.random((600, 1, 3), dtype=np.float32)\n"
        "tris = c + rng.normal(0.0, 0.02, (600, 3, 3)).astype(np.float32)\n"
        "np.save(sys.argv[2], build_bvh(tris).nodes)\n"
    )
    for mode in ("on", "off"):
        r = subprocess.run([sys.executable, "-c", code, mode, str(tmp_path / f"{mode}.npy")],
                           capture_output=True, text=True, timeout=240)
        assert r.returncode == 0, r.stderr[-2000:]
    assert np.load(tmp_path / "on.npy").tobytes() == np.load(tmp_path / "off.npy").tobytes()
