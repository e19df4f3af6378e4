"""Bad input never crashes, and nothing is lost (issue 6, parts 2 and 3).

Through ``ssr_cl.cli.main(argv)`` in-process (capsys for the streams), at 4x4 pixels:

- a table of every kind of bad input: scene-file errors (unknown key, wrong type, missing
  file, NaN in a mesh, degenerate triangles, an empty scene, an unknown material, invalid
  TOML, not UTF-8), flag errors, unknown device SPECs, an unwritable output, preview or trace
  path, a kernel build failure (its log kept in a file the message names): one line on stderr
  that names the problem, exit status 2 for usage and 1 for runtime errors, no traceback;
  ``--debug`` shows the traceback instead;
- hypothesis fuzzing of scene files (TOML text built from valid and invalid keys and values,
  NaN and Inf included, and raw text) and of flag lists: the status is 0, 1 or 2 and stderr
  holds at most one line, never "Traceback";
- ``--resume``: a sequence interrupted by a failure keeps every finished frame (and no torn
  file); resuming writes only the missing frames, and they equal an uninterrupted run's.

Renders share two contexts per device and their programs (as in test_extremes.py), so a
valid fuzzed scene costs its frame, not ten program loads.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import ssr_cl.frames as frames_mod
from ssr_cl import programs
from ssr_cl.cli import main
from ssr_cl.devices import Device
from ssr_cl.errors import SsrError
from ssr_cl.exr import frame_path, read_exr
from ssr_cl.programs import ProgramCache

ROOT = Path(__file__).resolve().parent.parent
MIRROR = ROOT / "scenes" / "mirror_floor.toml"
TINY = ["--width", "4", "--height", "4"]

_POOL: dict[str, list] = {}
_PROGRAMS: dict[tuple, tuple] = {}


@pytest.fixture(autouse=True)
def shared_contexts(monkeypatch):
    """Device.open hands out one of two pooled contexts per device (alternately: a hybrid run
    still gets two), and programs built in a context are reused."""
    real_open = Device.open.__func__
    real_build = ProgramCache._build
    turn = [0]

    def open_pooled(cls, info):
        pool = _POOL.setdefault(f"{info.index} {info.platform_name} {info.name}", [])
        k = turn[0] % 2
        turn[0] += 1
        while len(pool) <= k:
            pool.append(real_open(cls, info))
        return pool[k]

    def build_once(self, name, options):
        if self._fail_builds or os.environ.get("SSR_CL_TEST_BREAK_KERNEL"):
            return real_build(self, name, options)
        key = (self.context.int_ptr, name, options)
        if key not in _PROGRAMS:  # kept with its context, whose address is then never reused
            _PROGRAMS[key] = (self.context, real_build(self, name, options))
        return _PROGRAMS[key][1]

    monkeypatch.setattr(Device, "open", classmethod(open_pooled))
    monkeypatch.setattr(ProgramCache, "_build", build_once)
    yield


def run(argv, capsys):
    """``main(argv)`` -> (status, stdout, stderr)."""
    status = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return status, out, err


# what a run may print on stderr besides its error: -v lines, the progress bar of a sequence,
# warnings (a fallback, a scene with no reflective surface)
INFO = re.compile(r"^(times: |main device |resume: |frames: |ssr-cl: warning: )")


def assert_one_line(status, err, expected_status=None, fragment=None):
    assert status in (0, 1, 2), status
    if expected_status is not None:
        assert status == expected_status, err
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.strip() and not INFO.match(line.split("\r")[-1])]
    assert len(lines) <= 1, err
    if status:
        assert len(lines) == 1 and lines[0].startswith("ssr-cl: "), err
    if fragment:
        assert re.search(fragment, err), err


# --------------------------------------------------------------------------------------------
# the table of bad input
# --------------------------------------------------------------------------------------------
GOOD_OBJECTS = '[[objects]]\nmesh = "plane"\n'
SCENE_ERRORS = {
    "unknown_key": ('[camera]\nfov = 40\n' + GOOD_OBJECTS, r"camera\.fov: unknown key"),
    "unknown_top_key": ('[lighting]\nx = 1\n' + GOOD_OBJECTS, r"lighting: unknown key"),
    "wrong_type": ('[camera]\nfov_y = "wide"\n' + GOOD_OBJECTS, r"camera\.fov_y: must be a number"),
    "wrong_type_vector": ('[camera]\nposition = [1, 2]\n' + GOOD_OBJECTS, r"camera\.position: must be a list of 3"),
    "nan_value": ('[camera]\nfov_y = nan\n' + GOOD_OBJECTS, r"camera\.fov_y: must be finite"),
    "missing_mesh_file": ('[[objects]]\nmesh = "nothere.obj"\n', r"objects\[0\]\.mesh: file not found"),
    "nan_in_mesh": ('[[objects]]\nmesh = "nan.obj"\n', r"non-finite"),
    "degenerate_mesh": ('[[objects]]\nmesh = "flat.obj"\n', r"degenerate"),
    "empty_scene": ("", r"no objects"),
    "no_objects": ('[camera]\nfov_y = 40\n', r"no objects"),
    "unknown_material": ('[[objects]]\nmesh = "box"\nmaterial = "gold"\n', r"unknown material 'gold'"),
    "duplicate_material": ('[[materials]]\nname = "a"\n[[materials]]\nname = "a"\n' + GOOD_OBJECTS,
                           r"duplicate material"),
    "bad_primitive": ('[[objects]]\nmesh = "torus"\n', r"neither a primitive"),
    "zero_scale": ('[[objects]]\nmesh = "box"\nscale = 0\n', r"scale: must not be zero"),
    "overflow": ('[[objects]]\nmesh = "box"\nscale = 1e20\nextents = [1e20, 1, 1]\n', r"non-finite vertex"),
    "out_of_float32": ('[[objects]]\nmesh = "box"\nscale = 1e39\n', r"scale\[0\]: must be within float32 range"),
    "bad_light": ('[[lights]]\ntype = "spot"\n' + GOOD_OBJECTS, r"lights\[0\]\.type"),
    "up_parallel": ('[camera]\nposition = [0, 5, 0]\nlook_at = [0, 0, 0]\nup = [0, 1, 0]\n' + GOOD_OBJECTS,
                    r"up is parallel"),
    "invalid_toml": ("this = = not toml", r"invalid TOML"),
    "not_utf8": (b"\xff\xfe[camera]", r"not UTF-8"),
}


@pytest.mark.parametrize("case", sorted(SCENE_ERRORS))
def test_scene_file_errors(case, tmp_path, capsys):
    text, fragment = SCENE_ERRORS[case]
    (tmp_path / "nan.obj").write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    (tmp_path / "flat.obj").write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n")
    scene = tmp_path / "s.toml"
    scene.write_bytes(text if isinstance(text, bytes) else text.encode())
    status, _, err = run(["render", scene, "-o", tmp_path / "o.exr", *TINY], capsys)
    assert_one_line(status, err, 1, fragment)
    assert str(scene) in err, "the message names the file"
    assert not (tmp_path / "o.exr").exists()


def test_missing_scene_file_and_folder(tmp_path, capsys):
    for path, fragment in ((tmp_path / "none.toml", "file not found"), (tmp_path, "is a directory")):
        status, _, err = run(["render", path, "-o", tmp_path / "o.exr"], capsys)
        assert_one_line(status, err, 1, fragment)


FLAG_ERRORS = [
    ([], "required: command"),
    (["render"], "required"),
    (["render", MIRROR], "-o/--output"),
    (["frobnicate"], "invalid choice"),
    (["render", MIRROR, "-o", "x.exr", "--bogus"], "unrecognized arguments: --bogus"),
    (["render", MIRROR, "-o", "x.exr", "--width", "0"], "--width: 0 must be at least 1"),
    (["render", MIRROR, "-o", "x.exr", "--width", "abc"], "not an integer"),
    (["render", MIRROR, "-o", "x.exr", "--height", "2.5"], "not an integer"),
    (["render", MIRROR, "-o", "x.exr", "--step-length", "nan"], "not finite"),
    (["render", MIRROR, "-o", "x.exr", "--max-distance", "inf"], "not finite"),
    (["render", MIRROR, "-o", "x.exr", "--step-length", "0", *TINY], "step_length must be > 0"),
    (["render", MIRROR, "-o", "x.exr", "--max-distance", "-1", *TINY], "max_distance must be > 0"),
    (["render", MIRROR, "-o", "x.exr", "--max-steps", "99999", *TINY], "max_steps"),
    (["render", MIRROR, "-o", "x.exr", "--thickness", "-0.1", *TINY], "thickness"),
    (["render", MIRROR, "-o", "x.exr", "--mode", "warp"], "invalid choice: 'warp'"),
    (["render", MIRROR, "-o", "x.exr", "--lag", "2"], "invalid choice: 2"),
    (["render", MIRROR, "-o", "x.exr", "--ssr-method", "cone"], "invalid choice: 'cone'"),
    (["render", MIRROR, "-o", "x.exr", "--frames", "0"], "at least 1"),
    (["render", MIRROR, "-o", "x.png"], "must be an .exr file"),
    (["render", MIRROR, "-o", "x.exr", "--preview", "p.jpg"], "must be a .png file"),
]


@pytest.mark.parametrize("argv, fragment", FLAG_ERRORS, ids=[" ".join(map(str, a[0][1:]))[-40:] or "none"
                                                              for a in FLAG_ERRORS])
def test_flag_errors_exit_2(argv, fragment, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    status, _, err = run(argv, capsys)
    assert_one_line(status, err, 2, re.escape(fragment))


@pytest.mark.parametrize("flag, spec, fragment", [
    ("--main-device", "9:9", "no device 9:9"),
    ("--main-device", "nosuchdevice", "matches no device"),
    ("--ssr-device", "dgpu", "no (discrete )?GPU"),
    ("--main-device", "", "empty device spec"),
    ("--main-device", ":", "matches no device"),
])
def test_unknown_device_spec(flag, spec, fragment, tmp_path, capsys):
    status, _, err = run(["render", MIRROR, "-o", tmp_path / "o.exr", flag, spec, "--mode", "hybrid", *TINY],
                         capsys)
    assert_one_line(status, err, None, fragment)
    assert status in (1, 2) and spec in err
    status, _, err = run(["devices", flag, spec], capsys)
    assert status in (1, 2)
    assert_one_line(status, err)


def test_unwritable_outputs(tmp_path, capsys):
    blocker = tmp_path / "afile"
    blocker.write_text("not a folder")
    cases = [
        (["-o", blocker / "x.exr"], "cannot create the folder"),
        (["-o", "/proc/ssr-cl-x.exr"], "cannot write EXR"),
        (["-o", tmp_path / "o.exr", "--preview", "/proc/ssr-cl-p.png"], "cannot write PNG"),
        (["-o", tmp_path / "o2.exr", "--trace", "/proc/ssr-cl-t.json"], "cannot write the trace"),
    ]
    for extra, fragment in cases:
        status, _, err = run(["render", MIRROR, *extra, *TINY], capsys)
        assert_one_line(status, err, 1, fragment)
    assert not list(tmp_path.glob("*.tmp*")), "no temporary file left behind"


def test_kernel_build_failure_keeps_its_log(tmp_path, capsys, monkeypatch):
    real = programs.kernel_source
    monkeypatch.setattr(programs, "kernel_source",
                        lambda name: real(name) + ("\nthis is not OpenCL;\n" if name == "merge" else ""))
    monkeypatch.setenv("SSR_CL_TEST_BREAK_KERNEL", "1")  # past the shared program cache
    status, _, err = run(["render", MIRROR, "-o", tmp_path / "o.exr", *TINY], capsys)
    assert_one_line(status, err, 1, r"kernels/merge\.cl failed to build on .*; build log: ")
    log = Path(err.split("build log: ")[1].strip())
    assert log.is_file() and "error" in log.read_text().lower()
    with pytest.raises(Exception):  # --debug: the exception itself, with its traceback
        main(["render", str(MIRROR), "-o", str(tmp_path / "o.exr"), *TINY, "--debug"])


def test_debug_shows_the_traceback(tmp_path, capsys):
    scene = tmp_path / "s.toml"
    scene.write_text('[camera]\nfov = 1\n' + GOOD_OBJECTS)
    with pytest.raises(Exception, match="unknown key"):
        main(["render", str(scene), "-o", str(tmp_path / "o.exr"), "--debug"])


# --------------------------------------------------------------------------------------------
# fuzzing
# --------------------------------------------------------------------------------------------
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
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def to_toml(scene: dict) -> str:
    lines = []
    for key, value in scene.items():
        if isinstance(value, dict):
            lines.append(f"[{key}]")
            lines += [f"{k} = {toml_value(v)}" for k, v in value.items()]
        elif isinstance(value, list) and value and all(isinstance(x, dict) for x in value):
            for table in value:
                lines.append(f"[[{key}]]")
                lines += [f"{k} = {toml_value(v)}" for k, v in table.items()]
        else:
            lines.insert(0, f"{key} = {toml_value(value)}")
    return "\n".join(lines) + "\n"


numbers = st.one_of(
    st.floats(-1e3, 1e3, allow_nan=False), st.integers(-5, 10),
    st.sampled_from([0.0, -0.0, 1e-30, 1e30, 1e39, -1e39, math.nan, math.inf, -math.inf, 1e-4, 1e5]),
)
printable = st.text(st.characters(min_codepoint=32, max_codepoint=126), max_size=6)
scalars = st.one_of(numbers, st.booleans(), printable, st.sampled_from(["box", "plane", "mirror"]))
values = st.one_of(scalars, st.lists(numbers, min_size=0, max_size=4), st.lists(scalars, max_size=3))
vec3 = st.one_of(st.lists(numbers, min_size=3, max_size=3), values)

CAMERA_KEYS = {"position": vec3, "look_at": vec3, "up": vec3, "fov_y": numbers, "near": numbers,
               "far": numbers, "width": st.integers(-1, 6), "height": st.integers(-1, 6)}
MATERIAL_KEYS = {"name": st.sampled_from(["m", "mirror", "", "x"]), "base_color": vec3,
                 "roughness": numbers, "metalness": numbers, "occlusion": numbers}
OBJECT_KEYS = {"mesh": st.sampled_from(["box", "sphere", "plane", "cylinder", "torus", "none.obj", "x.glb"]),
               "material": st.sampled_from(["m", "mirror", "gold"]), "scale": st.one_of(numbers, vec3),
               "rotate": vec3, "translate": vec3, "extents": vec3, "radius": numbers,
               "subdivisions": st.integers(-1, 3), "size": st.lists(numbers, min_size=2, max_size=2),
               "height": numbers, "sections": st.integers(-1, 12)}
# a few fixed lights: each distinct light table is a program build (lights are baked in)
LIGHTS = st.sampled_from([
    {"type": "point", "position": [1.0, 3.0, 2.0], "intensity": 10.0},
    {"type": "directional", "direction": [0.0, -1.0, 0.0]},
    {"type": "spot"}, {"type": "point"}, {"type": "directional", "direction": [0.0, 0.0, 0.0]},
])


def table(keys: dict, unknown=True):
    """A table with any subset of ``keys`` (values of their own strategies), now and then an
    unknown key too."""
    base = st.fixed_dictionaries({}, optional=dict(keys))
    if not unknown:
        return base
    return st.tuples(base, st.integers(0, 9)).map(lambda t: {**t[0], "bogus": 1} if t[1] == 7 else t[0])


MESH = OBJECT_KEYS.pop("mesh")
objects = st.tuples(st.fixed_dictionaries({"mesh": MESH}, optional=OBJECT_KEYS), st.integers(0, 9)).map(
    lambda t: {k: v for k, v in t[0].items() if k != "mesh"} if t[1] == 7 else t[0])  # 1 in 10: no mesh
scenes = st.tuples(
    st.fixed_dictionaries({"objects": st.lists(objects, min_size=0, max_size=2)}, optional={
        "camera": table(CAMERA_KEYS),
        "environment": st.fixed_dictionaries({}, optional={"color": vec3}),
        "lights": st.lists(LIGHTS, max_size=2),
        "materials": st.lists(table(MATERIAL_KEYS, unknown=False), max_size=2),
    }),
    st.integers(0, 9), values,
).map(lambda t: {**t[0], "extra": t[2]} if t[1] == 7 else t[0])  # 1 in 10: an unknown top key


@settings(max_examples=200, deadline=None, suppress_health_check=list(HealthCheck))
@given(scene=scenes, mode=st.sampled_from(["single", "hybrid"]))
def test_fuzzed_scene_files(scene, mode, tmp_path_factory, capsys):
    folder = tmp_path_factory.mktemp("fuzz")
    path = folder / "s.toml"
    path.write_text(to_toml(scene))
    status, _, err = run(["render", path, "-o", folder / "o.exr", *TINY, "--mode", mode], capsys)
    assert_one_line(status, err)
    if status == 0:
        channels, _ = read_exr(folder / "o.exr")
        for name, plane in channels.items():
            assert name == "Z" or np.isfinite(plane).all(), name


@settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
@given(text=st.one_of(st.text(max_size=80), st.binary(max_size=40).map(lambda b: b.decode("latin-1"))))
def test_fuzzed_raw_scene_text(text, tmp_path_factory, capsys):
    folder = tmp_path_factory.mktemp("raw")
    path = folder / "s.toml"
    path.write_bytes(text.encode("utf-8", "surrogatepass"))
    status, _, err = run(["render", path, "-o", folder / "o.exr", *TINY], capsys)
    assert_one_line(status, err)


FLAGS = {
    "--width": st.sampled_from(["0", "3", "-1", "x", "2.5", ""]),
    "--height": st.sampled_from(["1", "4", "0", "nan"]),
    "--mode": st.sampled_from(["single", "hybrid", "auto", "x"]),
    "--step-length": st.sampled_from(["0.05", "0", "-1", "1e-9", "1e9", "inf", "nan", "x"]),
    "--max-distance": st.sampled_from(["10", "0", "1e30", "-5", "inf"]),
    "--max-steps": st.sampled_from(["1", "4096", "4097", "0", "-3", "1.5"]),
    "--thickness": st.sampled_from(["0", "0.1", "-1", "1e30"]),
    "--ssr-method": st.sampled_from(["linear", "dda", "cone"]),
    "--lag": st.sampled_from(["0", "1", "2", "x"]),
    "--frames": st.sampled_from(["1", "2", "0", "-1"]),
    "--main-device": st.sampled_from(["0:0", "9:9", "cpu", "gpu", "", "pthread"]),
    "--ssr-device": st.sampled_from(["0:0", "igpu", "zzz", "1:0"]),
}
SWITCHES = ["--reference", "--half", "-v", "--resume", "--bogus", "-x"]


@st.composite
def flag_lists(draw):
    argv = ["render", str(MIRROR), "-o", "OUT"]
    if draw(st.booleans()):
        argv = draw(st.sampled_from([["render"], ["devices"], ["render", "OUT"], [], ["sweep"]]))
    for flag in draw(st.lists(st.sampled_from(sorted(FLAGS)), max_size=4, unique=True)):
        argv += [flag] if draw(st.integers(0, 9)) == 0 else [flag, draw(FLAGS[flag])]
    argv += draw(st.lists(st.sampled_from(SWITCHES), max_size=2, unique=True))
    if "--width" not in argv:
        argv += ["--width", "4"]
    if "--height" not in argv:
        argv += ["--height", "4"]
    return argv


@settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
@given(argv=flag_lists())
def test_fuzzed_flags(argv, tmp_path_factory, capsys):
    folder = tmp_path_factory.mktemp("flags")
    argv = [str(folder / "o.exr") if a == "OUT" else a for a in argv]
    status, out, err = run(argv, capsys)
    assert_one_line(status, err)


# --------------------------------------------------------------------------------------------
# nothing lost: an interrupted sequence, then --resume
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["single", "hybrid"])
def test_interrupted_sequence_keeps_frames_and_resume_writes_only_the_missing(mode, tmp_path, capsys,
                                                                              monkeypatch):
    n = 5
    out = tmp_path / "seq" / "m.exr"
    argv = ["render", MIRROR, "-o", out, "--frames", n, "--mode", mode, "--width", "8", "--height", "6"]
    # the uninterrupted run, for comparison
    full = tmp_path / "full" / "m.exr"
    assert run([a if a != out else full for a in argv], capsys)[0] == 0
    real_write = frames_mod.write_frame
    calls = []

    def failing_write(path, *args, **kwargs):
        calls.append(Path(path).name)
        if len(calls) == 3:
            raise SsrError(f"cannot write EXR {path}: No space left on device")  # the third frame
        return real_write(path, *args, **kwargs)

    monkeypatch.setattr(frames_mod, "write_frame", failing_write)
    status, _, err = run(argv, capsys)
    assert_one_line(status, err, 1, "No space left on device")
    done = sorted(p.name for p in out.parent.iterdir())
    assert done == ["m.0000.exr", "m.0001.exr"], "every finished frame kept, nothing torn"
    # a torn file (from a crash of another writer) is not complete: resume redoes it
    torn = Path(frame_path(out, 3, n))
    torn.write_bytes(Path(frame_path(out, 0, n)).read_bytes()[:100])
    mtimes = {p.name: p.stat().st_mtime_ns for p in out.parent.iterdir()}

    calls.clear()
    monkeypatch.setattr(frames_mod, "write_frame",
                        lambda path, *a, **k: (calls.append(Path(path).name), real_write(path, *a, **k)))
    status, _, err = run([*argv, "--resume"], capsys)
    assert status == 0, err
    assert calls == ["m.0002.exr", "m.0003.exr", "m.0004.exr"], calls
    for name in ("m.0000.exr", "m.0001.exr"):
        assert (out.parent / name).stat().st_mtime_ns == mtimes[name], "finished frames untouched"
    for k in range(n):
        got, _ = read_exr(frame_path(out, k, n))
        want, _ = read_exr(frame_path(full, k, n))
        for ch in ("R", "G", "B", "Z", "ssr.A"):
            np.testing.assert_array_equal(got[ch], want[ch], err_msg=f"frame {k} {ch}")

    calls.clear()  # everything complete: nothing rendered, nothing written
    assert run([*argv, "--resume"], capsys)[0] == 0
    assert calls == []
