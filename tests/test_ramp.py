"""bench.ramp at a tiny size: the structure of its data, summary, plot and page (not its numbers)."""

import json

import pytest

from bench import ramp


def test_load_sequence_and_steps():
    ks = ramp.load_sequence([1, 4, 1], 2)
    assert ks == [1, 1, 4, 4, 1, 1]
    steps = ramp.steps_of(ks)
    assert [(s["load"], s["start"], s["stop"]) for s in steps] == [(1, 0, 2), (4, 2, 4), (1, 4, 6)]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    data = ramp.measure(ramp.DEFAULT_SCENE, 48, 27, [1, 2, 1], 2, 1, cpu_split=False)
    return data, ramp.summarize(data), tmp_path_factory.mktemp("ramp")


def test_every_schedule_renders_the_whole_ramp(tiny):
    data, _, _ = tiny
    n = len(data["loads"])
    assert n == 6 and set(data["runs"]) == set(ramp.SCHEDULES)
    for name, runs in data["runs"].items():
        (run,) = runs
        assert len(run["periods_ms"]) == n and all(p > 0 for p in run["periods_ms"])
        assert len(run["error_reflective"]) == n and len(run["error_all"]) == n
        assert not run["fell_back"]
    single = data["runs"]["single"][0]
    assert single["error_reflective"] == [0.0] * n  # the reference against itself
    assert all(p > 0 for p in single["reflective_pixels"])
    for name in ("adapt", "auto"):
        recs = data["runs"][name][0]["records"]
        assert all(r["mode"] in ("single", "hybrid") for r in recs)
    assert all(r["mode"] == "hybrid" for r in data["runs"]["adapt"][0]["records"])
    # lag 1: the plain hybrid's first frame has no reflection, so it differs from single's
    assert data["runs"]["hybrid"][0]["error_reflective"][0] > 0


def test_summary_targets_plot_and_page(tiny):
    data, summary, tmp = tiny
    rows = summary["steps"]
    assert [r["load"] for r in rows] == [1, 2, 1]
    for r in rows:
        for name in ramp.SCHEDULES:
            assert r[f"{name}_ms"] > 0
        assert r["auto_mode"] in ("single", "hybrid") and r["adapt_setting"]
    assert set(summary["targets"]) == {"auto_within_5pct", "adapt_not_slower", "adapt_not_slower_beyond_noise",
                                       "adapt_error"}
    for t in summary["targets"].values():
        assert isinstance(t["pass"], bool) and len(t["steps"]) == 3
    for step in summary["targets"]["adapt_not_slower"]["steps"]:
        low, high = step["ci95"]
        assert low <= high and step["pass_noise"] == (low <= 1.0)
    json.dumps(summary)  # JSON-worthy
    png = ramp.plot(data, summary, tmp / "images" / "ramp.png")
    assert png.stat().st_size > 1000
    page = ramp.write_page(data, summary, {"cpu": "test", "packages": {}}, "python -m bench.ramp", tmp / "ramp.md")
    text = page.read_text()
    assert "| step | load |" in text and "images/ramp.png" in text
    assert text.count("PASS") + text.count("FAIL") >= 3


def test_median_ratio_interval_covers_the_true_ratio():
    import numpy as np

    rng = np.random.default_rng(3)
    a, b = 110 * (1 + 0.05 * rng.standard_normal(54)), 100 * (1 + 0.05 * rng.standard_normal(54))
    low, high = ramp.median_ratio_ci(a, b)
    assert low < 1.1 < high and low > 1.0  # 10 % slower with 5 % noise and 54 frames: resolved
    low, high = ramp.median_ratio_ci(b, b)
    assert low <= 1.0 <= high
