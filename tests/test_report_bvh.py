"""bench.report's "BVH build" section, written from the JSON files the BVH benchmarks save."""

import json
import shutil
from pathlib import Path

from bench.bvh_build import growth_exponent
from bench.report import bvh_section

DOCS = Path(__file__).resolve().parent.parent / "docs"


def test_section_from_committed_json():
    md = "\n".join(bvh_section(DOCS))
    data = json.loads((DOCS / "bvh_build.json").read_text())
    assert md.startswith("## BVH build")
    for r in data["results"]:
        row = next(line for line in md.splitlines() if line.startswith(f"| {r['scene']} |"))
        assert f"{r['triangles']:,}" in row
    # the fitted exponent is the least-squares slope of the saved medians
    sizes = [r["triangles"] for r in data["results"]]
    p = growth_exponent(sizes, [r["cpu_s"] for r in data["results"]])
    assert f"ours_cpu {p:.2f}" in md


def test_growth_exponent_of_power_laws():
    sizes = [1e5, 1e6, 1e7]
    assert abs(growth_exponent(sizes, [s**1.0 for s in sizes]) - 1.0) < 1e-9
    assert abs(growth_exponent(sizes, [3 * s**1.5 for s in sizes]) - 1.5) < 1e-9


def test_section_is_empty_without_data(tmp_path):
    assert bvh_section(tmp_path) == []
    shutil.copy(DOCS / "embree_anchor.json", tmp_path)
    md = "\n".join(bvh_section(tmp_path))
    assert md.startswith("## BVH build") and "rtcIntersect16" in md and "before s" not in md
