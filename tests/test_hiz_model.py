"""bench.hiz_model, the Python model of the hiz traversal: its ``today`` rule visits the cells
the kernel visits (the debug build's ssr_steps, ray by ray), and its other rules keep every
ray's outcome (they skip only what cannot be hit)."""

from __future__ import annotations

import numpy as np
import pyopencl as cl

from bench.hiz_model import RULES, TraversalModel, compare_rules, main, sample_rays
from ssr_cl.renderer import SingleDeviceRenderer
from ssr_cl.scene import load_scene
from ssr_cl.settings import RenderSettings
from ssr_cl.ssr_params import STATUS_SKIPPED, SsrParams

SCENE = "scenes/mirror_floor.toml"
PACKED = ("ssr_depth", "ssr_normal", "ssr_material", "ssr_color")


def _frame(device, width, height):
    """The packed inputs, the camera and the debug outputs of one hiz frame."""
    r = SingleDeviceRenderer(device, load_scene(SCENE).with_size(width, height), RenderSettings(ssr_debug=True))
    frame = r.render()
    names = (*PACKED, "ssr_steps", "ssr_status")
    cl.wait_for_events(r.stage.read(names))
    host = {n: r.stage.host[n].copy() for n in names}
    return frame.camera, {n: host[n] for n in PACKED}, host["ssr_steps"], host["ssr_status"]


def test_the_model_visits_the_cells_the_kernel_visits(device):
    """Every marched ray of a 128 x 72 frame. The model is float64 and the kernel float32, so
    a ray that grazes a cell's corner may cross it on the other side: at most 1 % of the rays
    may differ (none did on a Zen 3 EPYC, 31,692 rays at 320 x 180)."""
    cam, packed, steps, status = _frame(device, 128, 72)
    model = TraversalModel(cam, packed, SsrParams())
    rays = np.argwhere(status != STATUS_SKIPPED)
    got = [model.march(int(x), int(y)) for y, x in rays]
    pairs = [(g[0], int(steps[y, x])) for g, (y, x) in zip(got, rays) if g is not None]
    assert len(pairs) > 0.9 * len(rays) > 2000
    equal = np.mean([a == b for a, b in pairs])
    assert equal >= 0.99, equal
    assert np.mean([a for a, _ in pairs]) > 5  # rays that climb, not one-step stubs


def test_the_other_rules_keep_every_outcome(device):
    cam, packed, _, _ = _frame(device, 160, 90)
    model = TraversalModel(cam, packed, SsrParams())
    rows = compare_rules(model, sample_rays(packed, SsrParams(), 400, seed=3))
    assert set(rows) == set(RULES) and rows["today"]["rays"] > 300
    for rule, r in rows.items():
        assert r["outcome_differs"] == 0, (rule, r)
    assert rows["planes+climb"]["visits"] < rows["today"]["visits"]  # what it is for


def test_main_prints_a_table(device, capsys, monkeypatch):
    import bench.ssr

    monkeypatch.setattr(bench.ssr, "open_device", lambda spec: device)
    assert main(["--width", "64", "--height", "36", "--rays", "40"]) == 0
    out = capsys.readouterr().out
    assert "| rule | visits a ray |" in out and all(f"| {rule} |" in out for rule in RULES)
