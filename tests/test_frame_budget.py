"""bench.frame_budget: the whole frame against issue 13's budget. The budget logic on made-up
frames (no device), and one quick run end to end on one device (no timing asserted)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from bench import frame_budget as fb

ROOT = Path(__file__).resolve().parent.parent


def _frame(**ms):
    base = dict(gbuffer=10.0, lighting=11.0, pack=2.0, compact=1.0, hiz=3.0, mips=2.0, ssr=15.0,
                merge=2.0, readback=9.0, frame_wall=70.0)
    return {**base, **ms}


def test_groups_sum_their_passes_and_the_budget_says_which_are_over():
    run = {"frames": [_frame(), _frame(ssr=30.0), _frame(ssr=16.0, merge=4.0)]}
    s = fb.summarise(run)
    assert s["passes"]["ssr"] == 16.0 and s["readback"] == 9.0
    assert "readback" not in s["passes"] and "frame_wall" not in s["passes"]
    assert s["groups"]["pack + compact"] == 3.0
    assert s["groups"]["SSR"] == 3.0 + 2.0 + 16.0  # the median frame's pyramids and march
    assert s["frame_passes"] == 49.0  # the sums are 46, 61 and 49
    device = {"after": fb._rounds([s, s]), "before": fb._rounds([fb.summarise({"frames": [_frame(ssr=40.0)]})])}
    table = {r["group"]: r for r in fb.rows(device)}
    assert table["SSR"]["met"] and table["merge"]["met"]  # 21 <= 25, 2.0 <= 3
    assert table["SSR"]["after_over_before"] == 21.0 / 45.0
    over = {"after": fb._rounds([fb.summarise({"frames": [_frame(merge=3.5, gbuffer=40.0)]})])}
    t2 = {r["group"]: r for r in fb.rows(over)}
    assert not t2["merge"]["met"] and not t2["gbuffer"]["met"] and not t2["frame (passes)"]["met"]
    assert t2["lighting"]["met"] and t2["SSR"]["before_ms"] is None


def test_quick_run_writes_its_json_and_a_results_section(tmp_path):
    from ssr_cl.devices import build_problem, list_devices

    pocl = [d.index for d in list_devices() if d.is_pocl and build_problem(d) is None]  # not a simulator (Oclgrind) CI may list
    if not pocl:
        pytest.skip("no PoCL device")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))
    out = tmp_path / "frame_budget.json"
    proc = subprocess.run([sys.executable, "-m", "bench.frame_budget", "--quick", "--device", pocl[0], "--json",
                           str(out)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    data = json.loads(out.read_text(encoding="utf-8"))
    dev = data["devices"][0]
    assert data["before"] is None and dev["spec"] == pocl[0]
    # the pack is lighting's tail (RenderSettings.fuse_pack): no pass of its own
    assert {"gbuffer", "lighting", "compact", "ssr", "merge"} <= set(dev["after"]["passes"])
    assert "pack" not in dev["after"]["passes"]
    assert all(v > 0 for v in dev["after"]["passes"].values())
    assert abs(dev["after"]["frame_passes"] - sum(dev["after"]["passes"].values())) <= 0.5 * dev["after"]["frame_passes"]
    md = "\n".join(fb.report_section(tmp_path))
    assert "## The frame against its budget" in md and "| SSR | 25 |" in md


#: ``_kernel_files_root`` as revisions before the fix had it: the installed ``ssr_cl.kernels``
#: first, which an editable install maps to *its* checkout's ``kernels/``
OLD_KERNEL_ROOT = '''
def _kernel_files_root():
    try:
        return resources.files(KERNEL_PACKAGE)
    except ModuleNotFoundError:
        checkout = Path(__file__).resolve().parent.parent / "kernels"
        if (checkout / "common.h").is_file():
            return checkout
        raise
'''


def test_a_before_run_builds_its_own_revisions_kernels(tmp_path):
    """A worker on another tree (``--before REV``) runs that tree's Python *and* kernels, even a
    revision whose ``ssr_cl.programs`` looks for the installed package's kernels first."""
    import re
    import shutil

    from ssr_cl.devices import build_problem, list_devices

    pocl = [d.index for d in list_devices() if d.is_pocl and build_problem(d) is None]
    if not pocl:
        pytest.skip("no PoCL device")
    tree = tmp_path / "rev"
    shutil.copytree(ROOT / "ssr_cl", tree / "ssr_cl", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(ROOT / "kernels", tree / "kernels")
    programs = tree / "ssr_cl" / "programs.py"
    text, n = re.subn(r"def _kernel_files_root\(\):.*?\n\n\n", OLD_KERNEL_ROOT.lstrip() + "\n\n", programs.read_text(),
                      count=1, flags=re.S)
    assert n == 1
    programs.write_text(text)
    res = fb._run_worker(tree, ["--width", "64", "--height", "36", "--device", pocl[0], "--frames", "1"], 300)
    assert Path(res["ssr_cl"]).is_relative_to(tree.resolve())
    assert Path(res["kernels"]) == (tree / "kernels").resolve()
    assert res["frames"] and res["frames"][0]["ssr"] > 0
