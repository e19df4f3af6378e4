"""Per-pixel pruning: the compact pass against numpy, its reach bound against where SSR really
reads, identical images with and without compaction, and work and bytes that follow the
reflective area of a scene whose mirror grows."""

import numpy as np
import pytest

from ssr_cl.devices import Roles
from ssr_cl.passes.ssr import STATUS_HIT, SsrParams
from ssr_cl.pipeline import HybridSchedule, SingleSchedule
from ssr_cl.settings import RenderSettings
from ssr_cl.testscenes import growing_mirror


def _roles(device):
    return Roles(device.info, device.info, "test")


def _single(device, scene, **kw):
    settings = RenderSettings(ssr_debug=True, **kw)
    return next(SingleSchedule(scene, settings, _roles(device)).frames(1))[1]


@pytest.mark.parametrize("method, side, segments", [
    ("linear", 3.0, 53), ("dda", 3.0, 53), ("hiz", 3.0, 53),
    ("hiz", 2.4, 34),  # ssr_hiz8 marches two listed segments a work-item: an odd and an even count
])
def test_compaction_changes_nothing_in_the_image(device, method, side, segments):
    scene = growing_mirror(side, 61, 37)  # odd sizes: partial segments at the row ends
    params = SsrParams(step_length=0.05, max_distance=6.0, max_steps=256)
    on = _single(device, scene, ssr_method=method, ssr=params, compact=True)
    off = _single(device, scene, ssr_method=method, ssr=params, compact=False)
    assert "compact" in on.passes and "compact" not in off.passes
    assert on.extra["ssr_region"]["segments"] == segments
    for key in ("ssr", "ssr_status", "ssr_hit_px", "ssr_steps", "beauty"):
        np.testing.assert_array_equal(on.images[key], off.images[key], err_msg=key)
    assert (on.images["ssr_status"] == STATUS_HIT).sum() > 10  # the boxes are seen in the mirror


def test_segments_and_rows_match_numpy(device):
    scene = growing_mirror(2.0, 61, 37)
    frame = _single(device, scene)
    w = 61
    rough = frame.images["orm"][1]
    reflective = np.isfinite(frame.images["depth"]) & (rough < RenderSettings().roughness_cutoff)
    seg = np.zeros((37, -(-w // 8)), bool)
    ys, xs = np.nonzero(reflective)
    seg[ys, xs // 8] = True
    region = frame.extra["ssr_region"]
    assert region["segments"] == seg.sum()
    assert region["rows"] == [ys.min(), ys.max() + 1]
    assert region["reach_rows"] is None  # one device: no copy for the rows to bound
    # a hybrid frame finds them: every pixel the SSR read for a hit lies in the rows that were
    # declared reachable, and the rest of the record is the single frame's
    settings = RenderSettings(mode="hybrid", lag=0, ssr_debug=True)
    hybrid = next(HybridSchedule(scene, settings, _roles(device)).frames(1))[1]
    both = hybrid.extra["ssr_region"]
    assert both["segments"] == region["segments"] and both["rows"] == region["rows"]
    hit = hybrid.images["ssr_status"] == STATUS_HIT
    hit_rows = hybrid.images["ssr_hit_px"][1][hit]
    assert hit.any()
    lo, hi = both["reach_rows"]
    assert lo <= np.floor(hit_rows).min() and np.floor(hit_rows).max() < hi
    np.testing.assert_array_equal(hybrid.images["ssr"], frame.images["ssr"])


def test_work_and_bytes_follow_the_reflective_area(device):
    stats = []
    for side in (0.0, 0.5, 1.5, 3.0):
        scene = growing_mirror(side)
        schedule = HybridSchedule(scene, RenderSettings(mode="hybrid", lag=0), _roles(device),
                                  warn=lambda m: None)
        _, frame = next(schedule.frames(1))
        region = frame.extra.get("ssr_region", {"segments": 0})
        stats.append((side, region["segments"], frame.extra.get("bytes_to_ssr", 0), frame.extra.get("bytes_to_main", 0),
                      schedule.bytes_per_frame["to_ssr"]))
    segments = [s[1] for s in stats]
    to_ssr = [s[2] for s in stats]
    assert segments[0] == 0 and to_ssr[0] == 0  # no mirror: nothing marched, nothing copied
    assert segments == sorted(segments) and len(set(segments)) == len(segments)
    assert to_ssr == sorted(to_ssr) and to_ssr[1] < to_ssr[-1]
    full = stats[1][4]  # the whole frame's inputs (24.5 bytes a pixel with re-shading)
    # a small mirror copies a fraction of them: the rows its rays can reach (61 % of the image
    # for this one, whose rays rise to the top of the frame; every input is read at the hit
    # pixel, so all of them cross for those rows; test_hybrid checks the exact count)
    assert to_ssr[1] < 0.7 * full


def _run_compact(env, cam, packed, params):
    """The compact pass alone on numpy planes: (region record, segment list)."""
    import pyopencl as cl

    from ssr_cl.passes.base import PassContext, allocate
    from ssr_cl.passes.compact import CompactPass

    w, h = cam.width, cam.height
    p = CompactPass("linear", params, cam.far)
    cbuf = cl.Buffer(env.context, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR, hostbuf=cam.pack())
    ctx = PassContext(env.queue, env.programs, w, h, cbuf)
    images = allocate(env.context, p.inputs + p.outputs, w, h)
    for port in p.inputs:
        cl.enqueue_copy(env.queue, images[port.name], np.ascontiguousarray(packed[port.name]))
    p.run(ctx, images).wait()
    region = np.empty(8, np.int32)
    cl.enqueue_copy(env.queue, region, images["ssr_region"])
    seg = np.empty(h * -(-w // 8), np.int32)
    cl.enqueue_copy(env.queue, seg, images["ssr_segments"])
    return region, seg[: region[0]], p.reach(ctx)


@pytest.mark.parametrize("size", [(61, 37), (96, 64)])  # 61x37: partial segments and groups
def test_compact_kernel_against_numpy(cl_env, size):
    """The work-group reduction's list and region record against the float64 numpy mirror:
    the segment set and the reflective rows exactly; the reachable rows within one row (float32
    against float64 projection can fall on either side of a floor/ceil boundary). A short
    reach (0.3 m), so that those rows are not the whole frame."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_pack import gbuffer

    from ssr_cl.camera import CameraMatrices
    from ssr_cl.graph.region import REGION_RESET
    from ssr_cl.passes.compact import compact_reference
    from ssr_cl.passes.pack import pack_reference
    from types import SimpleNamespace

    w, h = size
    rng = np.random.default_rng(17)
    g = gbuffer(rng, w, h)
    g["depth"] = rng.uniform(4.0, 6.0, (h, w)).astype(np.float32)
    g["depth"][rng.random((h, w)) < 0.2] = np.inf  # misses
    # smooth pixels only in a band of rows, right of a rough third: 0.3 m at >= 4 m moves a
    # reflected ray by at most ~0.1 h rows, so the reachable rows are a band too
    band = slice(h // 2 - 2, h // 2 + 3)
    smooth = g["orm"][1][band].copy()
    g["orm"][1][:] = 0.9
    g["orm"][1][band] = smooth
    g["orm"][1][:, : w // 3] = 0.9
    packed = pack_reference(**g)
    cam = CameraMatrices.from_camera(SimpleNamespace(position=[0.0, 1.5, 5.0], look_at=[0.0, 0.5, 0.0],
                                                     up=[0.0, 1.0, 0.0], fov_y=45.0, near=0.05, far=100.0), w, h)
    params = SsrParams(step_length=0.01, max_distance=0.3, max_steps=64)
    region, seg, reach = _run_compact(cl_env, cam, packed, params)
    assert reach == pytest.approx(0.3)
    ref = compact_reference(cam, packed["ssr_depth"], packed["ssr_normal"], packed["ssr_material"],
                            params.roughness_cutoff, reach)
    assert len(seg) == len(set(seg.tolist()))  # each segment once
    assert set(seg.tolist()) == ref["segments"]
    assert region[:3].tolist() == ref["region"][:3]
    assert abs(region[3] - ref["region"][3]) <= 1 and abs(region[4] - ref["region"][4]) <= 1
    assert 0 < region[3] and region[4] < h - 1  # the short reach bounds the rows
    assert region[5:].tolist() == [0, 0, 0]

    # nothing reflective: the record stays as the host reset it, no segment
    g["orm"][1][:] = 1.0
    region, seg, _ = _run_compact(cl_env, cam, pack_reference(**g), params)
    assert region.tolist() == REGION_RESET.tolist() and len(seg) == 0


def test_a_record_without_reach_rows_bounds_no_copy():
    """COMPACT_REACH 0 leaves region[3,4] at the reset: the record says None, and a copy that
    the reachable rows would bound carries the whole image instead."""
    from ssr_cl.graph.region import REGION_RESET, Region

    skipped = REGION_RESET.copy()
    skipped[:3] = (12, 4, 9)
    r = Region.from_array(skipped)
    assert r.reach_rows is None and r.rows == (4, 10) and r.segments == 12
    assert r.span("reach_rows") is None and r.span("rows") == (4, 10) and r.span("segments") == (0, 12)
    assert r.as_header()["reach_rows"] is None
    found = skipped.copy()
    found[3:5] = (0, 20)
    assert Region.from_array(found).span("reach_rows") == (0, 21)


@pytest.mark.parametrize("method, lanes", [("linear", 1), ("linear", 8), ("dda", 1), ("hiz", 1), ("hiz", 8)])
def test_segment_indices_outside_the_image_are_skipped(cl_env, method, lanes):
    """A broken segment list (negative indices, indices past the image, a count past the
    list's room) marches what its valid entries name and nothing else: the same outputs, bit
    for bit, as the clean list. Before the kernels checked the index, the negative ones made
    the process crash (reads and writes before the images)."""
    from test_ssr import run_ssr, scene

    cam, _, packed = scene("room")

    def run(segments, count):
        return run_ssr(cl_env, cam, packed, method, SsrParams(), lanes=lanes, segments=segments, count=count)

    W, H = cam.width, cam.height
    n = H * -(-W // 8)
    clean = np.arange(0, n, 2, dtype=np.int32)  # every other segment
    bad = np.array([-1, -10**6, n, 2**31 - 1], np.int32)
    broken = np.insert(clean, np.arange(len(bad)), bad)  # the bad ones among the first entries
    want, got = run(clean, len(clean)), run(broken, len(broken))
    for name in want:
        np.testing.assert_array_equal(got[name].view(np.uint8), want[name].view(np.uint8), err_msg=name)
    assert (want["ssr_status"] != 0).any()  # the clean list marched something
    # a count past the list's room: the whole list, no more
    full, ref = run(np.arange(n, dtype=np.int32), n + 1000), run(np.arange(n, dtype=np.int32), n)
    for name in ref:
        np.testing.assert_array_equal(full[name].view(np.uint8), ref[name].view(np.uint8), err_msg=name)
