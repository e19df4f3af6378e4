"""The output-path benchmarks in their CI size: they run, their JSON has the figures
docs/results.md "Output path" is written from, and those figures agree with one another.
No timing is asserted (the machine is shared)."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(autouse=True)
def _in_root(monkeypatch):
    monkeypatch.chdir(ROOT)


def test_stage_split_puts_every_pass_and_copy_half_on_its_device():
    """The pipelined ideal's two stages: a pass by its placement (the SSR device's pyramids
    too), a copy's halves by the device they run on, the read-back on home only when asked, the
    frame's wall time nowhere."""
    from bench.common import stage_split_ms

    timings = {"gbuffer": 1.0, "lighting": 2.0, "compact": 0.5, "hiz": 4.0, "mips": 8.0, "ssr": 16.0,
               "merge": 0.25, "download_to_shared": 32.0, "upload_to_ssr": 64.0, "download_from_ssr": 128.0,
               "upload_from_shared": 256.0, "readback": 512.0, "frame_wall": 1024.0}
    hybrid = {"gbuffer": "main", "lighting": "main", "compact": "main", "hiz": "ssr", "mips": "ssr",
              "ssr": "ssr", "merge": "main"}
    assert stage_split_ms(timings, hybrid) == (1.0 + 2.0 + 0.5 + 0.25 + 32.0 + 256.0, 4.0 + 8.0 + 16.0 + 64.0 + 128.0)
    assert stage_split_ms(timings, hybrid, readback=True)[0] == 291.75 + 512.0
    single = {"gbuffer": "main", "ssr": "main"}  # a pass not listed ran on home
    assert stage_split_ms({k: timings[k] for k in ("gbuffer", "hiz", "ssr", "frame_wall")}, single) == (21.0, 0.0)
    placed = dict(hybrid, hiz="main")  # --place hiz=main: its time moves with it
    assert stage_split_ms(timings, placed) == (291.75 + 4.0, 216.0)


def test_frames_output_modes(tmp_path):
    from bench import frames

    out = tmp_path / "frames.json"
    assert frames.main(["--quick", "--outputs", "none,beauty,all", "--schedules", "single,lag1",
                        "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    w, h = data["size"]
    results = data["results"]
    assert set(results) == {f"{o} {s}" for o in ("none", "beauty", "all") for s in ("single", "lag1")}
    for name, r in results.items():
        assert r["period_ms"] > 0 and len(r["periods_ms"]) == data["frames"], name
        assert r["ideal_ms"] == max(r["main_stage_ms"], r["ssr_stage_ms"]) > 0
        assert math.isclose(r["over_ideal"], r["period_ms"] / r["ideal_ms"])
    assert results["none single"]["readback_bytes"] == 0 and results["none single"].get("readback", 0) == 0
    assert results["beauty lag1"]["readback_bytes"] == 16 * w * h  # RGBA float32 only
    assert results["all lag1"]["readback_bytes"] > results["beauty lag1"]["readback_bytes"]
    assert results["beauty lag1"]["ssr_stage_ms"] > 0 and results["beauty single"]["ssr_stage_ms"] == 0
    assert data["device_info"]["main"]["name"] and data["host"]["cpu_count"] >= 1


def test_exr_anchor(tmp_path):
    from bench import exr_anchor

    out = tmp_path / "anchor.json"
    assert exr_anchor.main(["--quick", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    writes = data["writes"]
    for groups in ("all", "beauty"):
        for fmt in ("float", "half"):
            assert writes[f"{groups} zip {fmt}"]["bytes"] < writes[f"{groups} none {fmt}"]["bytes"]
        assert writes[f"{groups} none half"]["bytes"] < writes[f"{groups} none float"]["bytes"]
    assert all(v["frames_per_s"] > 0 for v in data["anchor"].values())
