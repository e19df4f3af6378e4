"""The command line as a user runs it: subprocesses, exit statuses, one-line errors, outputs."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ssr_cl.cli import main
from ssr_cl.exr import CHANNEL_LAYOUT, read_exr

ROOT = Path(__file__).resolve().parent.parent
SCENES = ROOT / "scenes"


def run_cli(*args, cwd=None, env=None):
    return subprocess.run([sys.executable, "-m", "ssr_cl", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, env=dict(os.environ, **(env or {})), timeout=300)


def test_render_writes_every_contract_channel_and_the_header(tmp_path):
    out, png = tmp_path / "sub" / "m.exr", tmp_path / "m.png"
    r = run_cli("render", SCENES / "mirror_floor.toml", "-o", out, "--width", "80", "--height", "45",
                "--reference", "--preview", png, "-v")
    assert r.returncode == 0, r.stderr
    assert "gbuffer" in r.stderr and "ssr" in r.stderr  # -v prints per-pass times
    channels, header = read_exr(out)
    # every contract channel; emission.* only for scenes with emissive materials
    assert list(channels) == [c for c in CHANNEL_LAYOUT if not c.startswith("emission.")]
    assert channels["R"].shape == (45, 80)
    for name, plane in channels.items():
        if name != "Z":
            assert np.isfinite(plane).all(), name
    assert np.isposinf(channels["Z"][channels["id"] < 0]).all()
    assert header["worldToCamera"].shape == (4, 4) and header["ssr_method"] == "hiz"
    assert "gbuffer" in header["time_ms"] and header["devices"]["main"]
    from ssr_cl.executor import HostWaits  # where the host was blocked, beside the times

    assert set(header["time_ms"]["host_wait"]) == set(HostWaits.KINDS)
    assert png.stat().st_size > 0


def test_devices_lists_and_explains():
    r = run_cli("devices")
    assert r.returncode == 0, r.stderr
    assert "auto roles" in r.stdout and "main" in r.stdout


def test_devices_cpu_split_shows_basic_and_pthread():
    r = run_cli("devices", "--cpu-split", env={"POCL_DEVICES": ""})
    env = {k: v for k, v in os.environ.items() if not k.startswith("POCL_")}
    r = subprocess.run([sys.executable, "-m", "ssr_cl", "devices", "--cpu-split"], capture_output=True,
                       text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "basic" in r.stdout and "pthread" in r.stdout


@pytest.mark.parametrize(
    "args, status, fragment",
    [
        (["render", "missing.toml", "-o", "x.exr"], 1, "missing.toml"),
        (["render", SCENES / "mirror_floor.toml", "-o", "x.png"], 2, ".exr"),
        (["render", SCENES / "mirror_floor.toml", "-o", "x.exr", "--width", "0"], 2, "width"),
        (["render", SCENES / "mirror_floor.toml", "-o", "x.exr", "--step-length", "nan"], 2, "step-length"),
        (["render", SCENES / "mirror_floor.toml", "-o", "x.exr", "--main-device", "nosuchdevice"], 1, "nosuchdevice"),
        (["render", SCENES / "mirror_floor.toml", "-o", "x.exr", "--mode", "fast"], 2, "mode"),
        (["render", SCENES / "mirror_floor.toml", "-o", "/proc/nope/x.exr", "--width", "8", "--height", "8"], 1, "/proc/nope"),
        (["frobnicate"], 2, "frobnicate"),
    ],
)
def test_bad_input_is_one_line_and_a_status(tmp_path, args, status, fragment):
    r = run_cli(*args, cwd=tmp_path)
    assert r.returncode == status, (r.stdout, r.stderr)
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert fragment in lines[0]


def test_existing_output_survives_a_failed_run(tmp_path, capsys):
    out = tmp_path / "keep.exr"
    out.write_bytes(b"precious")
    status = main(["render", str(SCENES / "mirror_floor.toml"), "-o", str(out), "--step-length", "-1"])
    assert status == 2 and out.read_bytes() == b"precious"
    assert "step" in capsys.readouterr().err


def test_sequence_numbers_every_frame(tmp_path):
    r = run_cli("render", SCENES / "mirror_floor.toml", "-o", tmp_path / "s.exr", "--frames", "3",
                "--width", "32", "--height", "18")
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in tmp_path.glob("*.exr")) == ["s.0000.exr", "s.0001.exr", "s.0002.exr"]


def test_wheel_install_finds_the_kernels(tmp_path):
    """Build the wheel and check that the kernel sources are inside it as package data."""
    pytest.importorskip("build")
    r = subprocess.run([sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", str(tmp_path), str(ROOT)],
                       capture_output=True, text=True, timeout=300)
    if r.returncode != 0 and "No module named" in r.stderr:
        pytest.skip("wheel build backend not available offline")
    assert r.returncode == 0, r.stderr[-2000:]
    import zipfile

    (wheel,) = tmp_path.glob("ssr_cl-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    for kernel in ("gbuffer.cl", "ssr.cl", "lighting.cl", "merge.cl", "reference.cl", "common.h", "bvh.h"):
        assert f"ssr_cl/kernels/{kernel}" in names, kernel
    assert "ssr_cl/data/ssr_cost_model.json" in names
    assert "ssr_cl/graph/plan.py" in names and "ssr_cl/api.py" in names  # every subpackage
