"""Issue 18, items 4 to 9: what a fuzzing and fault-injection campaign found, one test each.

- 4: inputs that ended in "internal error" (a PLY face past its vertices, TOML nested 500
  deep, a mesh or scene name over 255 characters, a light parameter of 1e39) are SceneErrors
  that name the problem;
- 5: a value out of float32's range (environment colour 1e39) is refused at load time, and a
  camera whose float32 matrices would overflow too;
- 6: numpy RuntimeWarnings of extreme but valid input and the compiler's own "1 error
  generated." stay off stderr (one line at most);
- 7: ``--frames 100000000`` starts rendering at once (frames stream; nothing sized by the frame
  count is allocated first);
- 8: ``--resume`` removes the stale temporaries of its own run (EXR ``.NAME.tmp-XXXXXXXX.exr``,
  trace ``NAME.tmp-PID``) and nothing else;
- 9: a second run on the same sequence is refused while the first holds it; a tiny scale and a
  too-close camera say what is too small; a camera path that passes through ``look_at`` fails
  before any frame is written; a glTF that claims buffers it lacks is "inconsistent".

CLI runs go through ``main(argv)`` in-process at 8x6 except where a subprocess is the point
(stderr at the file-descriptor level, a run killed mid-way, two runs at once).
"""

from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ssr_cl.cli import main
from ssr_cl.errors import SceneError
from ssr_cl.exr import frame_path, read_exr
from ssr_cl.scene import load_scene, scene_from_dict

ROOT = Path(__file__).resolve().parent.parent
MIRROR = ROOT / "scenes" / "mirror_floor.toml"
TINY = ["--width", "8", "--height", "6"]
PLANE = '[[objects]]\nmesh = "plane"\n'


def run(argv, capsys):
    status = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return status, out, err


def one_line_error(status, err, fragment):
    assert status == 1, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("ssr-cl: error: "), err  # not "internal error"
    assert fragment in lines[0], err


def write(path: Path, text) -> Path:
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    return path


# --------------------------------------------------------------------------------------------
# item 4: no "internal error" for bad scene input
# --------------------------------------------------------------------------------------------
PLY_BAD_INDEX = (
    "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
    "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 5 1\n"
)

ITEM4 = {
    "ply_face_index": (PLY_BAD_INDEX, "face index 5 outside its 3 vertices"),
    "toml_nested_500": ("a = " + "[" * 500 + "]" * 500 + "\n", "invalid TOML: arrays or tables nested too deeply"),
    "mesh_name_300": ('[[objects]]\nmesh = "' + "x" * 300 + '.obj"\n', "File name too long"),
    "light_intensity_1e39": ('[[lights]]\nposition = [0, 3, 0]\nintensity = 1e39\n' + PLANE,
                             "lights[0].intensity: must be within float32 range"),
    "light_color_1e39": ('[[lights]]\nposition = [0, 3, 0]\ncolor = [1e39, 0, 0]\n' + PLANE,
                         "lights[0].color[0]: must be within float32 range"),
    "light_position_1e39": ('[[lights]]\nposition = [1e39, 3, 0]\n' + PLANE,
                            "lights[0].position[0]: must be within float32 range"),
    # each factor fits float32, their product does not
    "light_radiance_overflow": ('[[lights]]\nposition = [0, 3, 0]\ncolor = [1e20, 1, 1]\nintensity = 1e20\n'
                                + PLANE, "lights[0]: intensity x color overflows float32"),
}


@pytest.mark.parametrize("case", sorted(ITEM4))
def test_item4_bad_input_is_a_scene_error_not_an_internal_error(case, tmp_path, capsys):
    text, fragment = ITEM4[case]
    if case == "ply_face_index":
        write(tmp_path / "bad.ply", text)
        text = '[[objects]]\nmesh = "bad.ply"\n'
    scene = write(tmp_path / "s.toml", text)
    with pytest.raises(SceneError, match=".") as caught:
        load_scene(scene)
    assert fragment in str(caught.value)
    status, _, err = run(["render", scene, "-o", tmp_path / "o.exr", *TINY], capsys)
    one_line_error(status, err, fragment)
    assert not (tmp_path / "o.exr").exists()


def test_item4_scene_file_name_over_255_characters(tmp_path, capsys):
    status, _, err = run(["render", tmp_path / ("s" * 300 + ".toml"), "-o", tmp_path / "o.exr", *TINY], capsys)
    one_line_error(status, err, "File name too long")


# --------------------------------------------------------------------------------------------
# item 5: nothing out of float32's range reaches a kernel
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("text, fragment", [
    ('[environment]\ncolor = [1e39, 0, 0]\n', "environment.color[0]: must be within float32 range"),
    ('[camera]\nfar = 1e300\n', "camera.far: must be within float32 range"),
    ('[camera]\nnear = 1e-300\n', "camera.near: must be 0 or at least 1.18e-38"),
    ('[camera]\nposition = [1e39, 1, 1]\n', "camera.position[0]: must be within float32 range"),
    ('[[materials]]\nname = "m"\nroughness = 1e-40\n', "materials[0].roughness: must be 0 or at least"),
    ('[camera]\nfar = 100000000000000000000000000000000000000000000000\n', "camera.far: must be within float32"),
    # in range one by one, but 1 / tan(fov / 2) is past float32's largest value
    ('[camera]\nfov_y = 1e-37\n', "camera: the camera's matrices overflow float32"),
    ('[camera]\n[[camera.path]]\nfov_y = 1e-37\n', "camera.path[0]: the camera's matrices overflow float32"),
])
def test_item5_float32_range_is_checked_at_load(text, fragment, tmp_path):
    with pytest.raises(SceneError) as caught:
        load_scene(write(tmp_path / "s.toml", text + PLANE))
    assert fragment in str(caught.value)


def test_item5_largest_float32_environment_renders_finite(tmp_path, capsys):
    """The edge of the range is accepted, and what comes out is finite (the kernels' float32
    arithmetic must not overflow on a value the loader lets through)."""
    scene = write(tmp_path / "s.toml", '[environment]\ncolor = [3e38, 0, 0]\n' + PLANE)
    status, _, err = run(["render", scene, "-o", tmp_path / "o.exr", *TINY], capsys)
    assert status == 0, err
    channels, _ = read_exr(tmp_path / "o.exr")
    for name in ("R", "G", "B", "direct.R"):
        assert np.isfinite(channels[name]).all(), name
    assert channels["R"].max() == pytest.approx(3e38, rel=1e-6)  # the sky, as given


# --------------------------------------------------------------------------------------------
# item 6: no stray stderr lines
# --------------------------------------------------------------------------------------------
def subprocess_render(args, env=None, timeout=240):
    return subprocess.run([sys.executable, "-m", "ssr_cl", "render", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT, env={**os.environ, **(env or {})})


def test_item6_extreme_scale_raises_no_numpy_warning(tmp_path, capsys):
    """A scene scaled by 1e30: the host's face normals (scene_features) were float32 cross
    products that overflowed with a RuntimeWarning. Now none is raised (warnings as errors),
    and the render's output is finite."""
    import warnings

    from ssr_cl.features import scene_features

    scene_file = write(tmp_path / "s.toml", '[[lights]]\ntype = "directional"\ndirection = [0.0, -1.0, 0.0]\n'
                                            '[[objects]]\nmesh = "box"\nscale = 1e30\n')  # a light: no warning
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        scene_features(load_scene(scene_file), 0.6)
    status, _, err = run(["render", scene_file, "-o", tmp_path / "o.exr", *TINY], capsys)
    assert status == 0 and err == "", err
    channels, _ = read_exr(tmp_path / "o.exr")
    assert all(np.isfinite(v).all() for k, v in channels.items() if k != "Z")


WARN_THEN_RENDER = """
import sys, warnings
import ssr_cl.scene as scene
from ssr_cl.cli import main
real = scene.load_scene
def load(path, *args, **kwargs):
    warnings.warn("overflow encountered in multiply", RuntimeWarning)
    return real(path, *args, **kwargs)
scene.load_scene = load
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize("debug", [False, True])
def test_item6_runtime_warnings_do_not_reach_stderr(debug, tmp_path):
    """Any numpy RuntimeWarning raised during a command (one is planted in the scene load)
    stays off stderr, in a real process (pytest's own warning capture is not there); with
    --debug it shows."""
    argv = ["render", str(MIRROR), "-o", str(tmp_path / "o.exr"), *TINY] + (["--debug"] if debug else [])
    r = subprocess.run([sys.executable, "-c", WARN_THEN_RENDER, *argv], capture_output=True, text=True,
                       timeout=240, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert ("RuntimeWarning" in r.stderr) == debug, r.stderr
    if not debug:
        assert r.stderr == "", r.stderr


def test_item6_compiler_output_stays_off_stderr(tmp_path):
    """PoCL's clang prints "1 error generated." on file descriptor 2 itself: a subprocess sees
    what a terminal would. The fallback warning is the one line; the build log keeps the rest."""
    r = subprocess_render([MIRROR, "-o", tmp_path / "o.exr", *TINY, "--mode", "hybrid"],
                          env={"SSR_CL_FAULT": "build"})
    assert r.returncode == 0, r.stderr
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("ssr-cl: warning: "), r.stderr
    log = Path(lines[0].split("build log: ")[1].split(")")[0])
    assert "error generated" in log.read_text()


# --------------------------------------------------------------------------------------------
# item 7: frames stream
# --------------------------------------------------------------------------------------------
def test_item7_a_huge_frame_count_starts_at_once(tmp_path):
    """``--frames 100000000`` at 4x4: the first frame is on disk within seconds and the process
    stays small (before, 7.3 GB went to a list and a set of frame numbers first)."""
    out = tmp_path / "m.exr"
    proc = subprocess.Popen([sys.executable, "-m", "ssr_cl", "render", str(MIRROR), "-o", str(out), "--frames",
                             "100000000", "--width", "4", "--height", "4"], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    first = Path(frame_path(out, 0, 100000000))
    try:
        deadline = time.monotonic() + 120  # startup (imports, kernel builds) on a loaded machine
        while not first.exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
        assert first.exists(), "no frame written"
        rss_kb = int(next(line.split()[1] for line in Path(f"/proc/{proc.pid}/status").read_text().splitlines()
                          if line.startswith("VmRSS")))
        assert rss_kb < 2_000_000, f"{rss_kb} kB resident"  # a list of 1e8 ints alone is 3.6 GB
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        proc.stderr.close()
    assert read_exr(first)[0]["R"].shape == (4, 4)


# --------------------------------------------------------------------------------------------
# item 8: --resume removes its own stale temporaries
# --------------------------------------------------------------------------------------------
def test_item8_resume_removes_its_own_stale_temporaries(tmp_path, capsys):
    out = tmp_path / "m.exr"
    trace = tmp_path / "t.json"
    n = 3
    argv = ["render", MIRROR, "-o", out, "--frames", n, *TINY, "--trace", trace]
    # what killed runs leave: a hidden EXR temporary (empty or torn), a PNG one, a trace one
    stale = [tmp_path / ".m.0001.exr.tmp-0a1b2c3d.exr", tmp_path / ".m.0002.exr.tmp-deadbeef.exr",
             tmp_path / "t.json.tmp-99999999"]
    write(stale[0], b"")
    write(stale[1], b"\x76\x2f\x31\x01 torn")
    write(stale[2], '{"traceEvents": [')
    # not ours: another stem, another pattern, a user's file
    others = [tmp_path / ".other.0001.exr.tmp-0a1b2c3d.exr", tmp_path / ".m.0001.exr.tmp-short.exr",
              tmp_path / "m.0001.exr.bak", tmp_path / "t.json.tmp-notapid"]
    for p in others:
        write(p, b"keep")
    status, _, err = run([*argv, "--resume"], capsys)
    assert status == 0, err
    for p in stale:
        assert not p.exists(), p
    for p in others:
        assert p.read_bytes() == b"keep", p
    for i in range(n):
        assert read_exr(frame_path(out, i, n))[0]["R"].shape == (6, 8)
    assert json.loads(trace.read_text())["traceEvents"]


def test_item8_without_resume_temporaries_are_left_alone(tmp_path, capsys):
    """Only --resume cleans up: a plain run does not touch files it did not make."""
    stale = write(tmp_path / ".m.0001.exr.tmp-0a1b2c3d.exr", b"")
    status, _, err = run(["render", MIRROR, "-o", tmp_path / "m.exr", "--frames", 2, *TINY], capsys)
    assert status == 0, err
    assert stale.exists()


# --------------------------------------------------------------------------------------------
# item 9
# --------------------------------------------------------------------------------------------
def test_item9_second_run_on_the_same_sequence_is_refused(tmp_path, capsys):
    from ssr_cl.output_lock import OutputLock

    out = tmp_path / "seq" / "m.exr"
    out.parent.mkdir()
    with OutputLock(out):  # as another process would hold it (flock is per open file)
        status, _, err = run(["render", MIRROR, "-o", out, "--frames", 2, *TINY], capsys)
        one_line_error(status, err, "another ssr-cl run is writing")
        assert str(out) in err
        assert not list(out.parent.glob("m.*.exr"))
    status, _, err = run(["render", MIRROR, "-o", out, "--frames", 2, *TINY], capsys)
    assert status == 0, err
    assert sorted(p.name for p in out.parent.iterdir()) == ["m.0000.exr", "m.0001.exr"]  # the lock is gone


def test_item9_lock_is_refused_from_another_process(tmp_path):
    """The lock holds between processes: a subprocess holding it makes a second render fail."""
    out = tmp_path / "m.exr"
    holder = subprocess.Popen([sys.executable, "-c", (
        "import sys, time\nfrom ssr_cl.output_lock import OutputLock\n"
        f"with OutputLock({str(out)!r}):\n    print('held', flush=True)\n    time.sleep(60)\n")],
        cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        r = subprocess_render([MIRROR, "-o", out, "--frames", 2, *TINY])
        assert r.returncode == 1 and "another ssr-cl run is writing" in r.stderr, r.stderr
    finally:
        holder.kill()
        holder.wait()
        holder.stdout.close()


@pytest.mark.parametrize("text, fragment", [
    ('[[objects]]\nmesh = "box"\nscale = 1e-30\n', "objects[0].scale: 1e-30 is too small"),
    ('[[objects]]\nmesh = "box"\nscale = 0\n', "objects[0].scale: must not be zero"),
    ('[camera]\nposition = [0, 1e-30, 1e-30]\nlook_at = [0, 0, 0]\n' + PLANE,
     "camera: position and look_at are 1.41e-30 m apart: too close"),
    ('[camera]\nposition = [0, 1, 1]\nlook_at = [0, 1, 1]\n' + PLANE, "camera: position and look_at coincide"),
])
def test_item9_too_small_says_what(text, fragment, tmp_path):
    with pytest.raises(SceneError) as caught:
        load_scene(write(tmp_path / "s.toml", text))
    assert fragment in str(caught.value)


PATH_THROUGH_LOOK_AT = """
[camera]
position = [0.0, 1.0, 4.0]
look_at = [0.0, 0.0, 0.0]
[[camera.path]]
position = [0.0, 0.0, 2.0]
[[camera.path]]
position = [0.0, 0.0, -2.0]
""" + PLANE


def test_item9_camera_path_is_validated_before_any_frame(tmp_path, capsys):
    """Frame 2 of 5 sits on look_at: the run fails before writing frames 0 and 1."""
    scene = write(tmp_path / "s.toml", PATH_THROUGH_LOOK_AT)
    s = load_scene(scene)  # every key is valid by itself
    with pytest.raises(SceneError, match=r"frame 2 of 5\).*coincide"):
        s.check_path(5)
    s.check_path(4)  # frames at t = 0, 1/3, 2/3, 1 miss the origin
    status, _, err = run(["render", scene, "-o", tmp_path / "m.exr", "--frames", 5, *TINY], capsys)
    one_line_error(status, err, "frame 2 of 5")
    assert not list(tmp_path.glob("*.exr"))


def test_item9_path_check_agrees_with_camera_at():
    """check_path is vectorised; it must refuse exactly the frames camera_at refuses (an
    independent per-frame loop), for paths that pass near look_at and near the up axis."""
    rng = np.random.default_rng(18)
    for trial in range(40):
        keys = [{"position": [float(x) for x in rng.integers(-2, 3, 3)],
                 "up": [0.0, 1.0, 0.0] if trial % 2 else [float(x) for x in rng.integers(-1, 2, 3)]}
                for _ in range(rng.integers(2, 5))]
        data = {"camera": {"position": [0.0, 1.0, 4.0], "look_at": [0.0, 0.0, 0.0], "path": keys},
                "objects": [{"mesh": "plane"}]}
        try:
            scene = scene_from_dict(data)
        except SceneError:
            continue  # a key alone is invalid
        for n in (2, 3, 5, 9):
            expected = None
            for k in range(n):
                try:
                    scene.camera_at(k, n)
                except SceneError as e:
                    expected = str(e)
                    break
            try:
                scene.check_path(n)
                got = None
            except SceneError as e:
                got = str(e)
            assert got == expected, (keys, n)


def test_item9_path_check_of_long_sequences_agrees_with_camera_at(monkeypatch):
    """Beyond PATH_EXACT_FRAMES frames, check_path searches each segment for its minima instead
    of testing every frame; lowered to 4 here, it must refuse the same paths as a loop over
    every frame with camera_at (the first bad frame may differ: any bad frame is an error)."""
    import ssr_cl.scene as scene_mod

    monkeypatch.setattr(scene_mod, "PATH_EXACT_FRAMES", 4)
    rng = np.random.default_rng(9)
    refused = 0
    for trial in range(60):
        keys = [{"position": [float(x) for x in rng.integers(-2, 3, 3)],
                 "up": [0.0, 1.0, 0.0] if trial % 2 else [float(x) for x in rng.integers(-1, 2, 3)]}
                for _ in range(rng.integers(2, 5))]
        data = {"camera": {"position": [0.0, 1.0, 4.0], "look_at": [0.0, 0.0, 0.0], "path": keys},
                "objects": [{"mesh": "plane"}]}
        try:
            scene = scene_from_dict(data)
        except SceneError:
            continue
        for n in (5, 9, 31, 101):
            bad = []
            for k in range(n):
                try:
                    scene.camera_at(k, n)
                except SceneError:
                    bad.append(k)
            try:
                scene.check_path(n)
                assert not bad, (keys, n, bad)
            except SceneError as e:
                assert bad, (keys, n, str(e))
                assert int(str(e).split("(frame ")[1].split(" ")[0]) in bad
                refused += 1
    assert refused >= 5  # the random paths do pass through look_at or along up


def test_item9_path_check_of_100000000_frames_is_quick():
    """--frames 100000000 on a scene with a path: the check searches segments, it does not
    walk 1e8 frames (that took minutes). Bound: generous for a loaded machine."""
    scene = load_scene(MIRROR)
    assert len(scene.camera_path) >= 2
    start = time.perf_counter()
    scene.check_path(100_000_000)
    assert time.perf_counter() - start < 20


def glb(byte_length: int, count: int) -> bytes:
    """A one-triangle GLB whose buffer claims ``byte_length`` bytes and whose accessor claims
    ``count`` vertices (36 bytes are really there)."""
    data = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32).tobytes()
    gltf = {"asset": {"version": "2.0"}, "scenes": [{"nodes": [0]}], "scene": 0, "nodes": [{"mesh": 0}],
            "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
            "buffers": [{"byteLength": byte_length}],
            "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": byte_length}],
            "accessors": [{"bufferView": 0, "componentType": 5126, "count": count, "type": "VEC3",
                           "min": [0, 0, 0], "max": [1, 1, 0]}]}
    text = json.dumps(gltf).encode()
    text += b" " * (-len(text) % 4)
    body = struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(data), 0x004E4942) + data
    return struct.pack("<III", 0x46546C67, 2, 12 + len(body)) + body


@pytest.mark.parametrize("byte_length, count", [(10**12, 3), (36, 10**9), (10**12, 10**11)])
def test_item9_gltf_claiming_huge_buffers_is_inconsistent(byte_length, count, tmp_path):
    write(tmp_path / "ok.glb", glb(36, 3))
    assert load_scene(write(tmp_path / "ok.toml", '[[objects]]\nmesh = "ok.glb"\n')).n_triangles == 1
    write(tmp_path / "bad.glb", glb(byte_length, count))
    with pytest.raises(SceneError, match=r"bad\.glb: the file is inconsistent"):
        load_scene(write(tmp_path / "s.toml", '[[objects]]\nmesh = "bad.glb"\n'))


def test_item9_full_kernel_cache_disk_moves_the_cache_or_says_so(tmp_path):
    """PoCL on a full (or unwritable) kernel-cache file system died with "LLVM ERROR: IO
    failure on output stream". ``ensure_room`` decides before PoCL loads: room here -> nothing
    changes; no room here but in the fallback -> the cache moves, with a warning; no room
    anywhere -> one DeviceError line."""
    from ssr_cl.errors import DeviceError
    from ssr_cl.pocl_cache import MIN_FREE_BYTES, PoclCacheWarning, ensure_room, fallback_dir

    env = {"POCL_CACHE_DIR": str(tmp_path / "kcache")}
    ensure_room(env, free=lambda p: MIN_FREE_BYTES)
    assert env == {"POCL_CACHE_DIR": str(tmp_path / "kcache")}
    with pytest.warns(PoclCacheWarning, match=r"kcache has 1 MiB free"):
        ensure_room(env, free=lambda p: MIN_FREE_BYTES if p == fallback_dir() else 2**20)
    assert env["POCL_CACHE_DIR"] == str(fallback_dir())
    env = {"POCL_CACHE_DIR": str(tmp_path / "kcache")}
    with pytest.raises(DeviceError, match=r"no room for PoCL's kernel cache: .*kcache has 0 MiB free"):
        ensure_room(env, free=lambda p: 0)
    ensure_room({"POCL_KERNEL_CACHE": "0"}, free=lambda p: 0)  # no cache, nothing to check


def test_item9_unwritable_kernel_cache_still_renders(tmp_path):
    """The real thing in a process: a cache folder PoCL cannot write (before: "Context failed:
    INVALID_VALUE") renders, with one warning line naming the folder used instead."""
    r = subprocess_render([MIRROR, "-o", tmp_path / "o.exr", *TINY], env={"POCL_CACHE_DIR": "/proc/ssr-cl-no-cache"})
    assert r.returncode == 0, r.stderr
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "ssr-cl: warning: PoCL's kernel cache /proc/ssr-cl-no-cache" in lines[0], r.stderr
    assert read_exr(tmp_path / "o.exr")[0]["R"].shape == (6, 8)
