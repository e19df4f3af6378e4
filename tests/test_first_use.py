"""What a new user trips over (issue 16): a closed pipe, SIGTERM during a sequence, -v with a
progress bar, --lag 1 without a second device, a scene with no lights, a corrupt mesh or a
directory given as the scene."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ssr_cl.cli import main
from ssr_cl.exr import read_exr

SCENES = Path(__file__).resolve().parent.parent / "scenes"
MIRROR = SCENES / "mirror_floor.toml"


def _cli(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "ssr_cl", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def test_a_closed_pipe_ends_quietly():
    p = _cli("devices", "--json")
    p.stdout.close()  # the reader is gone before the first write (`| head -0`)
    err = p.stderr.read()
    assert p.wait(timeout=120) == 128 + signal.SIGPIPE
    assert err == ""


def test_sigterm_during_frames_is_an_interrupt_and_leaves_nothing_half_written(tmp_path):
    out = tmp_path / "s.exr"
    p = _cli("render", MIRROR, "-o", out, "--frames", "400", "--width", "48", "--height", "32")
    deadline = time.monotonic() + 120
    while not list(tmp_path.glob("s.0001.exr")) and time.monotonic() < deadline and p.poll() is None:
        time.sleep(0.02)
    assert p.poll() is None, p.stderr.read()  # still rendering: 400 frames take far longer
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 143, err
    assert err.strip().endswith("ssr-cl: terminated"), err
    assert [f.name for f in tmp_path.iterdir() if f.name.startswith(".")] == []  # no temporaries
    done = sorted(tmp_path.glob("s.*.exr"))
    assert 2 <= len(done) < 400
    for f in done:  # every file that is there is complete
        channels, _ = read_exr(f)
        assert channels["R"].shape == (32, 48)


def test_verbose_times_go_above_the_progress_bar(tmp_path):
    p = _cli("render", MIRROR, "-o", tmp_path / "v.exr", "--frames", "3", "--width", "24", "--height", "16", "-v")
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    pieces = re.split(r"[\r\n]", err)
    times = [s for s in pieces if "times:" in s]
    assert len(times) == 3
    assert all(s.startswith("times:") for s in times), times  # none glued onto the bar


def test_lag_1_without_a_second_device_is_refused_like_adapt(tmp_path, capsys):
    for flag in (["--lag", "1"], ["--adapt"]):
        status = main(["render", str(MIRROR), "-o", str(tmp_path / "x.exr"), "--width", "16",
                       "--height", "8", *flag])
        err = capsys.readouterr().err
        assert status == 2 and err.count("\n") == 1 and "--mode hybrid or auto" in err, (flag, err)
    assert not (tmp_path / "x.exr").exists()


def test_a_scene_with_no_lights_warns(tmp_path, capsys):
    scene = tmp_path / "dark.toml"
    scene.write_text('[[objects]]\nmesh = "box"\n')
    assert main(["render", str(scene), "-o", str(tmp_path / "d.exr"), "--width", "16", "--height", "8"]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "no [[lights]]" in err and "dark" in err


@pytest.mark.parametrize("content, fragment", [
    (b"not a glb file at all", "not a readable GLB file (corrupt or truncated?): incorrect header"),
    (b"glTF\x02\x00\x00\x00\x40\x00\x00\x00", "not a readable GLB file (corrupt or truncated?)"),
])
def test_a_corrupt_mesh_given_as_the_scene_is_named_as_such(tmp_path, capsys, content, fragment):
    bad = tmp_path / "bad.glb"
    bad.write_bytes(content)
    assert main(["render", str(bad), "-o", str(tmp_path / "x.exr")]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"ssr-cl: error: {bad}: not a readable GLB file"), err
    assert fragment in err and "objects[0]" not in err and err.count("\n") == 1
    # inside a TOML scene the key is named, and the file
    scene = tmp_path / "s.toml"
    scene.write_text('[[objects]]\nmesh = "bad.glb"\n')
    assert main(["render", str(scene), "-o", str(tmp_path / "x.exr")]) == 1
    assert f"{scene}: objects[0].mesh: bad.glb: not a readable GLB file" in capsys.readouterr().err


def test_a_directory_given_as_the_scene(tmp_path, capsys):
    assert main(["render", str(tmp_path), "-o", str(tmp_path / "x.exr")]) == 1
    err = capsys.readouterr().err
    assert f"{tmp_path}: is a directory; give a scene file (.toml) or a mesh file" in err
    assert "not found" not in err
