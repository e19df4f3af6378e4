"""``--place``: any pass on any listed device, through the one executor, and ``ssr-cl plan``.

Three PoCL devices (``POCL_DEVICES="pthread pthread pthread"``, set before PoCL loads, hence
the subprocesses): SSR on the second and the reference on the third give the same image as
one device, and the EXR header lists the placement and the copies."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ssr_cl.exr import read_exr

SCENES = Path(__file__).resolve().parent.parent / "scenes"
THREE = {"POCL_DEVICES": "pthread pthread pthread", "POCL_MAX_PTHREAD_COUNT": "1"}


def _cli(tmp_path, *args, env=None):
    return subprocess.run([sys.executable, "-m", "ssr_cl", *args], capture_output=True, text=True,
                          env=dict(os.environ, **(env or {})), cwd=tmp_path, timeout=600)


def _three_devices(tmp_path) -> list[str]:
    run = _cli(tmp_path, "devices", "--json", env=THREE)
    if run.returncode != 0:
        pytest.skip(f"no OpenCL devices: {run.stderr.strip()}")
    listed = json.loads(run.stdout)["devices"]
    platform = listed[0]["index"].split(":")[0]
    same = [d["index"] for d in listed if d["index"].split(":")[0] == platform]
    if len(same) < 3:
        pytest.skip("POCL_DEVICES did not give three devices on one platform")
    return same[:3]


def test_three_devices_render_the_image_of_one(tmp_path):
    main, second, third = _three_devices(tmp_path)
    key2, key3 = ("p{}d{}".format(*i.split(":")) for i in (second, third))
    scene = str(SCENES / "mirror_floor.toml")
    size = ["--width", "48", "--height", "30", "--reference"]
    one = _cli(tmp_path, "render", scene, "-o", "one.exr", "--main-device", main, *size, env=THREE)
    assert one.returncode == 0, one.stderr
    three = _cli(tmp_path, "render", scene, "-o", "three.exr", "--main-device", main,
                 "--place", f"ssr={second}", "--place", f"reference={third}", *size, env=THREE)
    assert three.returncode == 0, three.stderr
    a, _ = read_exr(tmp_path / "one.exr")
    b, header = read_exr(tmp_path / "three.exr")
    assert set(a) == set(b)
    for name in a:
        np.testing.assert_array_equal(b[name], a[name], err_msg=name)
    assert b["ssr.A"].max() > 0.5 and b["ref.A"].max() > 0.5  # both moved passes did their work
    assert header["placement"]["ssr"] == key2 and header["placement"]["reference"] == key3
    assert header["placement"]["gbuffer"] == "main"
    copies = header["copies"]
    assert f"ssr_depth main->{key2}" in copies and f"ssr {key2}->main" in copies
    assert f"depth main->{key3}" in copies and f"ref {key3}->main" in copies
    assert copies[f"ref {key3}->main"] == 4 * 4 * 48 * 30  # the whole reference, float32 rgba
    assert header["devices"][key3].startswith(third)


def test_place_errors_are_one_line(tmp_path):
    scene = str(SCENES / "mirror_floor.toml")
    for place, word in (("blur=0:0", "unknown pass"), ("ssr", "PASS=SPEC"), ("ssr=9:9", "no device 9:9")):
        run = _cli(tmp_path, "render", scene, "-o", "x.exr", "--width", "8", "--height", "6", "--place", place)
        assert run.returncode == 2 if word != "no device 9:9" else run.returncode != 0, run.stderr
        lines = run.stderr.strip().splitlines()
        assert len(lines) == 1 and word in lines[0], run.stderr
    assert not (tmp_path / "x.exr").exists()


def test_plan_command_prints_steps_and_dot(tmp_path):
    scene = str(SCENES / "mirror_floor.toml")
    run = _cli(tmp_path, "plan", scene, "--mode", "hybrid", "--lag", "1", "--dot", "plan.dot")
    assert run.returncode == 0, run.stderr
    out = run.stdout
    assert "run  ssr          on ssr" in out and "copy ssr          ssr -> main" in out
    assert "of the previous frame (lag 1)" in out
    dot = (tmp_path / "plan.dot").read_text()
    assert dot.startswith("digraph plan") and "cluster_1" in dot
    single = _cli(tmp_path, "plan", scene)
    assert single.returncode == 0 and "copies: none" in single.stdout
