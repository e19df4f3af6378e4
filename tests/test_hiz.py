"""The hiz method: its depth pyramid (kernels/hiz.cl) against numpy and against the exact depth
of a plane at the pixel corners, the march (ssr_hiz in kernels/ssr.cl) on a corridor whose
mirror wall reflects a wall seen at a grazing angle (the dotted misses of the other methods),
and its place in the frame graph (on the SSR device, no extra copy).

The kernel-against-reference tests of every method (tests/test_ssr.py, test_mirror.py,
test_extremes.py, test_compact.py) include hiz; its numpy reference visits every pixel the ray
crosses (``ssr_reference._Frame.pixels``), so those tests also check that the hierarchy skips
nothing that a pixel-by-pixel march would hit.
"""

from __future__ import annotations

import numpy as np
import pyopencl as cl
import pytest
from test_ssr import Plane, make_camera, run_ssr, scene, trace_gbuffer

from ssr_cl.graph import compile_graph
from ssr_cl.graph.images import HIZ_MAX_LEVELS, IMAGES, hiz_levels
from ssr_cl.graph.placement import policy_placement
from ssr_cl.passes.base import PassContext, allocate
from ssr_cl.passes.hiz import SLOPE_MAX, TOP_CELLS, HizPass, pixel_spans, pyramid_reference, unpack_pyramid
from ssr_cl.passes.pack import pack_reference
from ssr_cl.passes.ssr import STATUS_HIT, SsrParams

MF = cl.mem_flags


def build_pyramid(env, cam, packed, lanes=None, top_cells=TOP_CELLS):
    W, H = cam.width, cam.height
    p = HizPass(lanes, top_cells)
    cbuf = cl.Buffer(env.context, MF.READ_ONLY | MF.COPY_HOST_PTR, hostbuf=cam.pack())
    ctx = PassContext(env.queue, env.programs, W, H, cbuf)
    images = allocate(env.context, p.inputs + p.outputs, W, H)
    for port in p.inputs:
        cl.enqueue_copy(env.queue, images[port.name], np.ascontiguousarray(packed[port.name], port.dtype))
    p.run(ctx, images).wait()
    flat = IMAGES["ssr_hiz"].empty(W, H)
    cl.enqueue_copy(env.queue, flat, images["ssr_hiz"])
    return unpack_pyramid(flat, W, H)


def test_levels_and_size():
    assert hiz_levels(1, 1) == ((1, 1, 0),)
    assert hiz_levels(5, 3) == ((5, 3, 0), (3, 2, 15), (2, 1, 21), (1, 1, 23))
    assert len(hiz_levels(1 << 20, 1)) == HIZ_MAX_LEVELS  # capped: the top cells are wider
    w, h = 1280, 720
    cells = sum(a * b for a, b, _ in hiz_levels(w, h))
    assert IMAGES["ssr_hiz"].nbytes(w, h) == cells * 8 and cells < 1.34 * w * h


@pytest.mark.parametrize("top_cells", [0, TOP_CELLS], ids=["a-launch-a-level", "top-levels-at-once"])
@pytest.mark.parametrize("lanes", [1, 8], ids=["hiz_spans", "hiz_spans8"])
@pytest.mark.parametrize("size", [(32, 24), (17, 5), (3, 1), (1, 1), (300, 130)])
def test_pyramid_matches_numpy(cl_env, size, lanes, top_cells):
    """Every level, odd sizes included (the last cell of a row has one child column; 17 and 3
    leave hiz_spans8 a partial group of lanes), on the analytic room and on garbage bits (NaN,
    Inf, negative depths: background, never a span), by both level-0 kernels; the levels a
    launch each and the top ones in one launch (300 x 130: the levels of more than 4096 cells a
    launch each, the rest at once)."""
    W, H = size
    cam = make_camera(width=W, height=H)
    _, _, packed = scene("room") if size == (32, 24) else (None, None, None)
    if packed is None:
        from test_ssr import mirror_room

        packed = pack_reference(**trace_gbuffer(cam, mirror_room()))
    rng = np.random.default_rng(7)
    garbage = dict(packed, ssr_depth=rng.integers(0, 2**32, (H, W), dtype=np.uint32).view(np.float32),
                   ssr_normal=rng.integers(0, 2**16, (2, H, W), dtype=np.uint16).view(np.float16))
    for inputs in (packed, garbage):
        got = build_pyramid(cl_env, cam, inputs, lanes, top_cells)
        ref = pyramid_reference(cam, inputs["ssr_depth"], inputs["ssr_normal"])
        assert len(got) == len(ref) == len(hiz_levels(W, H))
        for (glo, ghi), (rlo, rhi) in zip(got, ref):
            assert np.isfinite(glo).sum() == np.isfinite(rlo).sum()
            # background cells are exactly (+inf, -inf); spans agree to float32 rounding
            np.testing.assert_array_equal(np.isposinf(glo), np.isposinf(rlo))
            np.testing.assert_array_equal(np.isneginf(ghi), np.isneginf(rhi))
            fin = np.isfinite(rlo)
            np.testing.assert_allclose(glo[fin], rlo[fin], rtol=2e-6)
            np.testing.assert_allclose(ghi[fin], rhi[fin], rtol=2e-6)
            assert not np.isnan(glo).any() and not np.isnan(ghi).any()


def test_pixel_spans_are_the_plane_depth_at_the_pixel_corners():
    """A floor seen at a grazing angle: each pixel's span is the exact depth range of the plane
    over the pixel's square (its corners), up to the steepest slope it follows; so neighbouring pixels' spans meet
    and a ray cannot pass between them."""
    W, H = 64, 48
    cam = make_camera(position=(0.0, 0.3, 4.0), look_at=(0.0, 0.25, -10.0), width=W, height=H, far=200.0)
    g = trace_gbuffer(cam, [Plane((0, 0, 0), (0, 1, 0))])
    packed = pack_reference(**g)
    lo, hi = pixel_spans(cam, packed["ssr_depth"], packed["ssr_normal"])
    # the plane's depth at the corners: rays through (x, y) in pixel units, z_view = -1
    tt = cam.tan_half_fov_y
    xs, ys = np.meshgrid(np.arange(W + 1), np.arange(H + 1))
    d_view = np.stack([(2 * xs / W - 1) * tt * W / H, (1 - 2 * ys / H) * tt, -np.ones(xs.shape)], -1)
    d_world = d_view @ cam.world_to_view[:3, :3]
    with np.errstate(divide="ignore"):
        t = -cam.position[1] / d_world[..., 1]  # plane y = 0; t = view depth
    t = np.where(t > 0, t, np.inf)
    corners = np.stack([t[:-1, :-1], t[:-1, 1:], t[1:, :-1], t[1:, 1:]])
    floor = np.isfinite(packed["ssr_depth"]) & np.isfinite(corners).all(axis=0)
    depth = packed["ssr_depth"].astype(np.float64)
    exact_lo, exact_hi = corners.min(axis=0), corners.max(axis=0)  # inf above the horizon
    rho_max = SLOPE_MAX * tt / H  # the steepest slope a span follows (kernels/hiz.cl)
    uncapped = floor & (exact_lo > depth / (1 + rho_max)) & (exact_hi < depth / (1 - rho_max))
    assert uncapped.sum() > 1000 and (floor & ~uncapped).sum() > 20  # both cases occur
    # the octahedral normal is stored in half: the slope is within ~1e-3 of its own size
    span = np.where(floor, exact_hi, 0.0) - np.where(floor, exact_lo, 0.0)
    tol = 2e-3 * span[uncapped].max() + 1e-5 * depth[floor].max()
    assert np.abs(lo[uncapped] - exact_lo[uncapped]).max() <= tol
    assert np.abs(hi[uncapped] - exact_hi[uncapped]).max() <= tol
    # and spans of vertical neighbours meet (the grazing direction)
    both = uncapped[1:] & uncapped[:-1]
    gap = np.maximum(lo[1:], lo[:-1]) - np.minimum(hi[1:], hi[:-1])
    assert (gap[both] <= 1e-4 * depth[1:][both]).all()


def corridor(W, H):
    """A mirror wall (x = -1) and a rough wall (x = 1) seen down a corridor, a floor and a
    ceiling: the mirror shows the far wall at a grazing angle, whose depth changes by more than
    the thickness from one pixel centre to the next."""
    cam = make_camera(position=(0.0, 1.0, 6.0), look_at=(0.0, 0.9, -10.0), fov_y=60.0, width=W,
                      height=H, far=100.0)
    planes = [((1, 0, 0), (-1, 0, 0)), ((0, 0, 0), (0, 1, 0)), ((0, 2.5, 0), (0, -1, 0))]
    objects = [Plane((-1, 0, 0), (1, 0, 0), 0.0, (0.9, 0.9, 0.9)),
               *(Plane(pt, n, 0.9, c) for (pt, n), c in zip(planes, [(0.9, 0.3, 0.2), (0.3, 0.8, 0.3),
                                                                     (0.3, 0.3, 0.9)]))]
    g = trace_gbuffer(cam, objects)
    # the exact reflection: reflect the view ray off x = -1, meet the first other plane
    p = cam.position + cam.primary_directions() * g["depth"][..., None]
    r = (p - cam.position) * np.array([-1.0, 1.0, 1.0])
    best = np.full((H, W), np.inf)
    with np.errstate(all="ignore"):
        for pt, n in planes:
            n = np.asarray(n, float)
            t = ((np.asarray(pt) - p) @ n) / (r @ n)
            best = np.minimum(best, np.where(t > 1e-6, t, np.inf))
        q = p + r * best[..., None]
        clip = np.concatenate([q, np.ones((H, W, 1))], -1) @ cam.world_to_clip.T
        ex, ey = (clip[..., 0] / clip[..., 3] + 1) * 0.5 * W, (1 - clip[..., 1] / clip[..., 3]) * 0.5 * H
        inside = (ex > 2) & (ex < W - 2) & (ey > 2) & (ey < H - 2) & (clip[..., 3] > 0)
        ix, iy = np.where(inside, ex, 0).astype(int), np.where(inside, ey, 0).astype(int)
        visible = inside & (np.abs(g["depth"][iy, ix] - clip[..., 3]) < 0.02 * clip[..., 3])
    check = np.isfinite(g["depth"]) & (g["normal"][0] > 0.5) & visible & np.isfinite(best)
    return cam, pack_reference(**g), check, ex, ey


def test_a_grazing_wall_seen_in_a_mirror_has_no_gaps(cl_env):
    """At 256x144 the far wall's depth jumps by more than the default thickness between pixel
    centres; tested at centres, rays slip through (measured at the defaults: linear finds
    93.0 %, dda 95.6 % of these reflections). hiz tests each pixel's tangent-plane span: it
    finds them all but the few whose march the step cap ends, within a pixel of the truth."""
    cam, packed, check, ex, ey = corridor(256, 144)
    assert check.sum() > 10000
    for params, need in ((SsrParams(), 0.99), (SsrParams(max_steps=4096, max_distance=float("inf")), 0.999)):
        got = run_ssr(cl_env, cam, packed, "hiz", params)
        hit = got["ssr_status"][check] == STATUS_HIT
        assert hit.mean() >= need, hit.mean()
        err = np.hypot(got["ssr_hit_px"][0] - ex, got["ssr_hit_px"][1] - ey)[check][hit]
        assert np.median(err) <= 0.25 and err.max() <= 1.0, (np.median(err), err.max())


def test_the_pyramid_is_built_on_the_ssr_device():
    """In a hybrid plan the hiz pass runs where the march runs, from the depth and normals the
    SSR device receives anyway: no copy of the pyramid, the same copies as the dda method."""
    from ssr_cl.passes.ssr import SsrPass

    def plan(method):
        passes = {"pack": (IMAGES["depth"],), "ssr": SsrPass(method)}
        table = {
            "gbuffer": ((), [IMAGES[n] for n in ("depth", "normal", "position", "albedo", "orm", "material")]),
            "lighting": ([IMAGES["depth"]], [IMAGES["direct"]]),
            "pack": ([IMAGES[n] for n in ("depth", "normal", "orm", "direct")],
                     [IMAGES[n] for n in ("ssr_depth", "ssr_normal", "ssr_material", "ssr_color")]),
            "ssr": (passes["ssr"].inputs, passes["ssr"].outputs),
            "merge": ([IMAGES["direct"], IMAGES["ssr"]], [IMAGES["beauty"]]),
        }
        if method == "hiz":
            table["hiz"] = (HizPass.inputs, HizPass.outputs)
        return compile_graph(table, ["beauty"], policy_placement(True), lag=1)

    hiz, dda = plan("hiz"), plan("dda")
    assert hiz.devices["hiz"] == hiz.devices["ssr"] == "ssr"
    assert "ssr_hiz" not in {c.image for c in hiz.copies}
    assert [(c.image, c.src, c.dst, c.lag) for c in hiz.copies] == \
        [(c.image, c.src, c.dst, c.lag) for c in dda.copies]
    order = hiz.passes
    assert order.index("hiz") < order.index("ssr")


def test_bound_reductions_follow_the_buffer_and_the_size(cl_env):
    """``reduce_levels`` sets each launch's arguments once, in a kernel object of its own kept by
    pyramid buffer and size: one context building two pyramids in turn (two buffers, two sizes,
    each twice) gets each one right every time."""
    from test_ssr import mirror_room

    p = HizPass(None, TOP_CELLS)
    cases = []
    for W, H in ((300, 130), (37, 21)):
        cam = make_camera(width=W, height=H)
        packed = pack_reference(**trace_gbuffer(cam, mirror_room()))
        cbuf = cl.Buffer(cl_env.context, MF.READ_ONLY | MF.COPY_HOST_PTR, hostbuf=cam.pack())
        ctx = PassContext(cl_env.queue, cl_env.programs, W, H, cbuf)
        images = allocate(cl_env.context, p.inputs + p.outputs, W, H)
        for port in p.inputs:
            cl.enqueue_copy(cl_env.queue, images[port.name], np.ascontiguousarray(packed[port.name], port.dtype))
        cases.append((ctx, images, build_pyramid(cl_env, cam, packed), W, H))  # a fresh context's
    shared = {}  # one stage's memo for both
    for _ in range(2):
        for ctx, images, want, W, H in cases:
            ctx.memo = shared
            cl.enqueue_fill_buffer(cl_env.queue, images["ssr_hiz"], np.float32(np.nan), 0, images["ssr_hiz"].size)
            p.run(ctx, images).wait()
            flat = IMAGES["ssr_hiz"].empty(W, H)
            cl.enqueue_copy(cl_env.queue, flat, images["ssr_hiz"])
            got = unpack_pyramid(flat, W, H)
            assert len(got) == len(want) == len(hiz_levels(W, H))
            for level, (g, w) in enumerate(zip(got, want)):
                np.testing.assert_array_equal(g[0], w[0], err_msg=f"{W}x{H} level {level}")
                np.testing.assert_array_equal(g[1], w[1], err_msg=f"{W}x{H} level {level}")
    assert len([k for k in shared if k[0] == "reduce_levels"]) == 2
