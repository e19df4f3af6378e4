"""CLI fuzz in real processes (issue 18, "Done when"): random flag sets and broken scenes at
8x6 pixels, each ``python -m ssr_cl`` run bounded by a subprocess timeout.

Every run must end by itself (no hang: the timeout is a failure), with a status in
{0, 1, 2, 130, 143} (never killed by a signal), no "Traceback", and at most one line on
stderr besides the sequence progress bar (``frames: ...``). tests/test_fuzz.py fuzzes
``main(argv)`` in-process; this one sees what a terminal sees: file descriptor 2 (the
compiler's own output, C-level warnings) and the exit status of the process.

Kept to ~30 runs (about a minute on 2 loaded cores): half broken scenes (the loader fuzz's
mutated scenes written as TOML; most fail fast), half flag sets on the bundled mirror scene.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from test_scene_fuzz import FILES, mutated_scenes

ROOT = Path(__file__).resolve().parent.parent
MIRROR = ROOT / "scenes" / "mirror_floor.toml"
TIMEOUT_S = 180  # one tiny render on a loaded 2-core machine takes 1-7 s; a hang never ends
STATUSES = {0, 1, 2, 130, 143}


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def to_toml(scene: dict) -> str:
    """Tables as [name] / [[name]] sections, everything below them inline."""
    head, body = [], []
    for key, value in scene.items():
        name = json.dumps(key)
        if isinstance(value, dict):
            body.append(f"[{name}]")
            body += [f"{json.dumps(k)} = {toml_value(v)}" for k, v in value.items()]
        elif isinstance(value, list) and value and all(isinstance(x, dict) for x in value):
            for t in value:
                body.append(f"[[{name}]]")
                body += [f"{json.dumps(k)} = {toml_value(v)}" for k, v in t.items()]
        else:
            head.append(f"{name} = {toml_value(value)}")
    return "\n".join(head + body) + "\n"


FLAG_VALUES = {
    "--mode": ["single", "hybrid", "auto", "x"],
    "--ssr-method": ["linear", "dda", "hiz", "cone"],
    "--lag": ["0", "1", "2"],
    "--frames": ["1", "2", "3", "0"],
    "--step-length": ["0.05", "1e-9", "1e9", "nan", "-1"],
    "--max-distance": ["10", "1e30", "0"],
    "--max-steps": ["1", "4096", "4097"],
    "--thickness": ["0", "0.1", "1e30"],
    "--ssr-device": ["0:0", "1:0", "cpu", "zzz", ""],
    "--main-device": ["0:0", "cpu", "9:9"],
    "--width": ["1", "3", "8", "0", "x"],
    "--height": ["1", "2", "6", "-1"],
    "--place": ["ssr=0:0", "merge=cpu", "bogus=0:0", "ssr"],
}
SWITCHES = ["--reference", "--half", "--resume", "--cpu-split", "--adapt", "--bogus", "PREVIEW", "TRACE"]


@st.composite
def flag_sets(draw):
    argv = ["render", str(MIRROR), "-o", "OUT"]
    for flag in draw(st.lists(st.sampled_from(sorted(FLAG_VALUES)), max_size=4, unique=True)):
        argv += [flag, draw(st.sampled_from(FLAG_VALUES[flag]))]
    for switch in draw(st.lists(st.sampled_from(SWITCHES), max_size=3, unique=True)):
        argv += {"PREVIEW": ["--preview", "PNG"], "TRACE": ["--trace", "JSON"]}.get(switch, [switch])
    for flag, default in (("--width", "8"), ("--height", "6")):
        if flag not in argv:
            argv += [flag, default]
    return argv


def run_cli(argv, folder: Path) -> subprocess.CompletedProcess:
    names = {"OUT": folder / "o.exr", "PNG": folder / "p.png", "JSON": folder / "t.json"}
    argv = [str(names.get(a, a)) for a in argv]
    env = {k: v for k, v in os.environ.items() if not k.startswith("SSR_CL_")}
    try:
        return subprocess.run([sys.executable, "-m", "ssr_cl", *argv], capture_output=True, text=True,
                              timeout=TIMEOUT_S, cwd=folder, env=env)
    except subprocess.TimeoutExpired:  # the process is killed by subprocess.run
        raise AssertionError(f"no exit within {TIMEOUT_S} s (a hang?): ssr-cl {' '.join(argv)}") from None


def check(result) -> None:
    what = f"ssr-cl {' '.join(result.args[3:])}\n{result.stderr[-3000:]}"
    assert result.returncode in STATUSES, f"status {result.returncode}: {what}"
    assert "Traceback" not in result.stderr, what
    lines = [line for line in result.stderr.splitlines()
             if line.strip() and not line.split("\r")[-1].startswith("frames:")]
    # a scene may earn several warnings (no lights, and no reflective surface), each one line
    # and said once; anything else is at most one line, the error of a failed run
    warnings = [line for line in lines if line.startswith("ssr-cl: warning: ")]
    others = [line for line in lines if not line.startswith("ssr-cl: warning: ")]
    assert len(set(warnings)) == len(warnings), what
    assert len(others) <= 1, what
    if result.returncode:
        assert len(others) == 1 and others[0].startswith("ssr-cl: "), what


FUZZ = dict(deadline=None, suppress_health_check=list(HealthCheck), database=None)


@settings(max_examples=15, **FUZZ)
@given(argv=flag_sets())
def test_random_flag_sets(argv, tmp_path_factory):
    check(run_cli(argv, tmp_path_factory.mktemp("flags")))


# found by this test: two warnings (no lights; nothing reflects, so nothing crosses devices)
NO_LIGHTS_NO_MIRROR = {
    "objects": [{"mesh": "box", "material": "m", "translate": [0.0, 0.0, 0.0]}],
    "materials": [{"name": "m", "roughness": 1.0, "occlusion": 0.0, "base_color": [0.0, 0.0, 0.0]},
                  {"name": "mirror", "base_color": [0.0, 0.0, 0.0]}],
    "camera": {"position": [0.0, 0.0, 1.0]},
}


@settings(max_examples=15, **FUZZ)
@given(scene=mutated_scenes, mode=st.sampled_from(["single", "hybrid"]))
@example(scene=NO_LIGHTS_NO_MIRROR, mode="hybrid")
def test_broken_scenes(scene, mode, tmp_path_factory):
    folder = tmp_path_factory.mktemp("scene")
    for name in ("ok.glb", "ok.ply", "badindex.ply", "huge.glb"):
        (folder / name).write_bytes(FILES[name])
    (folder / "s.toml").write_text(to_toml(scene))
    check(run_cli(["render", "s.toml", "-o", "OUT", "--width", "8", "--height", "6", "--mode", mode], folder))
