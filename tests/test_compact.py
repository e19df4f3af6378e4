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


@pytest.mark.parametrize("method", ["linear", "dda", "hiz"])
def test_compaction_changes_nothing_in_the_image(device, method):
    scene = growing_mirror(3.0, 61, 37)  # odd sizes: partial segments at the row ends
    params = SsrParams(step_length=0.05, max_distance=6.0, max_steps=256)
    on = _single(device, scene, ssr_method=method, ssr=params, compact=True)
    off = _single(device, scene, ssr_method=method, ssr=params, compact=False)
    assert "compact" in on.passes and "compact" not in off.passes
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
    # every pixel the SSR read for a hit lies in the rows that were declared reachable
    hit = frame.images["ssr_status"] == STATUS_HIT
    hit_rows = frame.images["ssr_hit_px"][1][hit]
    assert hit.any()
    lo, hi = region["reach_rows"]
    assert lo <= np.floor(hit_rows).min() and np.floor(hit_rows).max() < hi


def test_work_and_bytes_follow_the_reflective_area(device):
    stats = []
    for side in (0.0, 0.5, 1.5, 3.0):
        scene = growing_mirror(side)
        schedule = HybridSchedule(scene, RenderSettings(mode="hybrid", lag=0), _roles(device),
                                  warn=lambda m: None)
        _, frame = next(schedule.frames(1))
        region = frame.extra.get("ssr_region", {"segments": 0})
        stats.append((side, region["segments"], frame.extra.get("bytes_to_ssr", 0), frame.extra.get("bytes_to_main", 0)))
    segments = [s[1] for s in stats]
    to_ssr = [s[2] for s in stats]
    assert segments[0] == 0 and to_ssr[0] == 0  # no mirror: nothing marched, nothing copied
    assert segments == sorted(segments) and len(set(segments)) == len(segments)
    assert to_ssr == sorted(to_ssr) and to_ssr[1] < to_ssr[-1]
    full = 18.5 * 64 * 48
    assert to_ssr[1] < 0.5 * full  # a small mirror copies a fraction of the full frame's bytes
