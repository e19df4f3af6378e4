"""The benchmark suite in its CI size (``python -m bench.run --quick``): it runs end to end,
and its JSON and report have the structure docs/results.md is written from. No timing is
asserted (the machine is shared); only shapes, keys and internal consistency."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from ssr_cl.ssr_methods import METHODS

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def suite(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    for k in ("POCL_DEVICES", "POCL_MAX_PTHREAD_COUNT"):
        env.pop(k, None)
    cmd = [sys.executable, "-m", "bench.run", "--quick", "--json", str(out / "suite.json"), "--out", str(out / "docs")]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    data = json.loads((out / "suite.json").read_text(encoding="utf-8"))
    return data, out, proc


def test_sections_and_machine(suite):
    data, _, proc = suite
    assert data["quick"] is True
    assert set(data["sections"]) == {"limits", "kernels", "peers", "sweep", "hybrid", "lag"}
    assert data["host"]["cpu_count"] >= 1 and data["host"]["cpu"]
    assert data["devices"] and all("platform_version" in d for d in data["devices"])
    assert data["wall_s"]["total"] > 0
    assert "suite wall time" in proc.stdout  # the printed table


def test_kernels_and_copies(suite):
    data, _, _ = suite
    dev = data["sections"]["kernels"]["devices"][0]
    names = {r["pass"] for r in dev["passes"]}
    assert {"gbuffer", "lighting", "pack", "merge", "reference", "ssr (linear)", "ssr (dda)"} <= names
    for r in dev["passes"]:
        assert r["ms"] > 0 and r["mpix_s"] > 0 and len(r["timing"]["samples_ms"]) >= 1
    copies = {c["copy"]: c for c in dev["copies"]["copies"]}
    assert {"download_to_shared", "upload_to_ssr", "download_from_ssr", "upload_from_shared", "readback"} <= set(copies)
    px = dev["width"] * dev["height"]
    # to the SSR device: depth 4, normal 4, material 4, colour 6 bytes, and for re-shading f0 6
    # and the shadow mask 4 (the bench scene's light casts shadows), plus the segment list (at
    # most 4 bytes an 8-pixel segment); back: 4 half planes
    assert copies["upload_to_ssr"]["bytes"] / px <= 28.5 and copies["download_from_ssr"]["bytes"] / px <= 8
    lim = data["sections"]["limits"]["devices"][0]
    for k in ("host_to_device", "device_to_host", "stream_copy", "gather_random", "gather_local"):
        assert lim[k]["gb_s"] > 0


def test_sweep_rows(suite):
    data, _, _ = suite
    scenes = data["sections"]["sweep"]["scenes"]
    assert scenes
    for sc in scenes.values():
        rows = sc["rows"]
        assert {r["method"] for r in rows} == set(METHODS)
        assert sum(r["converged"] for r in rows) == len(METHODS)
        assert any(r["pareto"] for r in rows)
        for r in rows:
            assert r["time_ms"] > 0
            for k in ("hit_rate", "false_hit_rate", "step_cap_rate"):
                assert 0.0 <= r[k] <= 1.0
            assert r["ref"]["rmse"] >= 0 and "psnr" in r["ref"] and -1 <= r["ref"]["ssim"] <= 1
            assert "conv" in r
        for method, t in sc["targets"].items():
            assert t["converged"]["method"] == method and isinstance(t["met"], bool)


def test_hybrid_and_lag(suite):
    data, _, _ = suite
    hyb = data["sections"]["hybrid"]["setups"]
    assert set(hyb) == {"split", "pthread2"}
    for setup, r in hyb.items():
        assert "error" not in r, r.get("error")
        assert [p["load"] for p in r["points"]] == data["config"]["hybrid"]["loads"]
        for p in r["points"]:
            assert p["ideal_ms"] == pytest.approx(max(p["main_stage_ms"], p["second_stage_ms"]))
            assert p["speedup"] == pytest.approx(p["single_ms"] / p["hybrid_ms"])
            assert p["serial_ms"] == pytest.approx(p["main_stage_ms"] + p["second_stage_ms"])
            assert p["over_serial"] == pytest.approx(p["hybrid_ms"] / p["serial_ms"])
            assert not p["fell_back"]
        assert "text" in r["crossover"]
    assert "basic" in hyb["split"]["roles"]["main"]
    lag = data["sections"]["lag"]
    assert "error" not in lag, lag.get("error")
    for s in lag["sequences"]:
        assert len(s["per_frame"]) == s["frames"]
        assert s["per_frame"][0]["ssr_source_frame"] < 0  # the first frame has no reflection
        assert s["lag0_max_abs_diff"] < 1e-3  # lag 0 equals single
        assert math.isfinite(s["lag_rmse"])


def test_report_and_compare(suite, tmp_path):
    data, out, _ = suite
    md = (out / "docs" / "results.md").read_text(encoding="utf-8")
    for heading in ("## The machine", "## Single against hybrid", "## SSR error against run time",
                    "## The price of the lag", "## Every kernel and every copy", "## Limits", "## Peers"):
        assert heading in md
    assert "python -m bench.run --quick" in md
    assert "held against main stage + second stage" in md  # pthread2's bound, one worker pool
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        pass
    else:
        for img in ("hybrid_load.png", "lag.png", "sweep_mirror_floor.png"):
            assert (out / "docs" / "images" / img).stat().st_size > 0
    from bench.run import compare, headline

    h = headline(data)
    assert h and all(isinstance(v, (int, float)) for v in h.values())
    rows = compare(data, data, file=open(os.devnull, "w"))
    assert rows and all(r["new/old"] == pytest.approx(1.0) for r in rows)


def test_pack_compact_bench_runs_and_compares(tmp_path):
    """bench.pack_compact at a tiny size on one device: before and after both ran, the outputs
    it compares agree where they must (no timing asserted), and the report section renders."""
    if subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--verify", "-q", "7f1127c^{commit}"],
                      capture_output=True).returncode != 0:
        pytest.skip("not a git checkout with the revision the bench compares against")
    from ssr_cl.devices import build_problem, list_devices

    pocl = [d for d in list_devices() if d.is_pocl and build_problem(d) is None]
    if not pocl:
        pytest.skip("no PoCL device")
    from bench import pack_compact

    res = pack_compact.run(sizes=[(40, 24)], specs=[pocl[0].index], warmup=0, repeats=1)
    s = res["devices"][0]["sizes"][0]
    c = s["checks"]
    assert c["pack_ssr_depth_bit_identical"] and c["pack_ssr_material_bit_identical"]
    assert c["pack_ssr_color_bit_identical"] and c["pack_normal_max_diff_half_ulps"] <= 1
    assert c["compact_scene_reach_region_identical"] and c["compact_scene_reach_segments_identical"]
    assert c["compact_short_reach_region_identical"] and c["compact_short_reach_segments_identical"]
    assert [r["kernel"] for r in s["rows"]] == ["pack", "compact", "pack + compact"]
    assert all(r["before_ms"] > 0 and r["after_ms"] > 0 and r["floor_ms"] > 0 for r in s["rows"])
    (tmp_path / "pack_compact.json").write_text(json.dumps({"host": {}, **res}), encoding="utf-8")
    md = "\n".join(pack_compact.report_section(tmp_path))
    assert md.startswith("## Pack and compact") and "| pack + compact |" in md
