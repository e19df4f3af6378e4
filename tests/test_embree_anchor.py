"""bench/embree_anchor: the C driver shoots the G-buffer's primary rays and builds what it is given.

Skipped (one line) where Embree 3 or a C compiler is missing. The reference is our float64
brute force (``ssr_cl.bvh.intersect_brute``) on the same rays: hit or miss per pixel.
"""

import numpy as np
import pytest

from bench.bvh_build import make_scene
from bench.embree_anchor import (
    Unavailable,
    compile_driver,
    embree_build,
    embree_rays,
    main,
    primary_rays,
    write_soup,
)
from ssr_cl.bvh import intersect_brute
from ssr_cl.scene import Camera


@pytest.fixture(scope="module")
def driver(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("embree")
    try:
        return compile_driver(str(tmp)), str(tmp)
    except Unavailable as e:
        pytest.skip(str(e))


def _sphere_scene():
    import trimesh

    tris = trimesh.creation.icosphere(subdivisions=2, radius=1.0).triangles.astype(np.float32)
    cam = Camera(position=(0.0, 0.5, 4.0), look_at=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0),
                 fov_y=45.0, near=0.05, far=100.0, width=40, height=30)
    return tris, cam


def test_rays_hit_where_brute_force_hits(driver):
    exe, tmp = driver
    tris, cam = _sphere_scene()
    dirs, origin = primary_rays(cam, 40, 30)
    soup = write_soup(tmp, "sphere", tris)
    r = embree_rays(exe, soup, len(tris), dirs, origin, threads=2, repeats=1, workdir=tmp)
    d = dirs.reshape(-1, 3).astype(np.float64)
    t, _, _, _ = intersect_brute(tris, np.broadcast_to(origin, d.shape), d)
    expect = int(np.isfinite(t).sum())
    assert 100 < expect < 40 * 30  # the sphere covers part of the image
    # float32 Embree against float64 brute force: rays through a shared edge or grazing the
    # silhouette may differ; allow 1% of the pixels
    assert abs(r["hits"] - expect) <= 12, (r["hits"], expect)
    assert r["mrays_s"] > 0 and r["width"] == 40 and r["height"] == 30


def test_build_reports_a_time_per_repeat(driver):
    exe, tmp = driver
    tris = make_scene("soup2000")
    soup = write_soup(tmp, "soup", tris)
    r = embree_build(exe, soup, len(tris), "medium", 1, 3)
    assert len(r["times_s"]) == 3 and len(r["cpu_times_s"]) == 3
    assert all(t > 0 for t in r["times_s"])


def test_bad_arguments_fail_with_one_line(driver):
    import subprocess

    exe, tmp = driver
    res = subprocess.run([exe, "build", "/nonexistent.f32", "10", "medium", "1", "1"],
                         capture_output=True, text=True)
    assert res.returncode == 2
    assert res.stderr.strip().count("\n") == 0 and "cannot open" in res.stderr


def test_missing_compiler_is_one_line_skip(monkeypatch, capsys):
    monkeypatch.setenv("CC", "/nonexistent/cc")
    assert main(["--scenes", "soup100", "--repeats", "1"]) == 0
    out = capsys.readouterr().out.strip()
    assert out.startswith("embree_anchor: skipped:") and "\n" not in out


def test_gbuffer_against_embree_rounds_and_section(driver, tmp_path):
    """bench.gbuffer_embree at a tiny size, 2 rounds on one PoCL device: each round's ratio is
    ours / Embree of that round, the figure is their median, the target follows the PoCL build,
    and the report section renders (no timing asserted)."""
    import json
    import statistics

    from ssr_cl.devices import build_problem, list_devices

    pocl = [d for d in list_devices() if d.is_pocl and build_problem(d) is None]
    if not pocl:
        pytest.skip("no PoCL device")
    from bench import gbuffer_embree as ge

    spec = pocl[0].index
    res = ge.run(str(ge.DEFAULT_SCENE), 64, 36, [spec], rounds=2)
    d = res["devices"][spec]
    assert len(res["embree_mrays_s"]) == 2 and len(d["ratios"]) == 2
    for e, ours, r in zip(res["embree_mrays_s"], d["mrays_s"], d["ratios"]):
        assert e > 0 and ours > 0 and r == pytest.approx(ours / e)
    assert d["ratio"] == pytest.approx(statistics.median(d["ratios"]))
    assert d["target"] == (0.75 if "debian" in d["device"]["platform_version"].lower() else 0.5)
    assert d["met"] == (d["ratio"] >= d["target"])
    (tmp_path / ge.JSON_NAME).write_text(json.dumps(res), encoding="utf-8")
    md = "\n".join(ge.report_section(tmp_path))
    assert md.startswith("## The G-buffer against native Embree 3") and f"| {spec} " in md
