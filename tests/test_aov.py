"""--aov: the groups written equal the groups asked, their values equal the all-AOV render bit
for bit, only they are read back (counted in the executor's ledger), and the read-back ring of
sequences hands over the same pixels without a host copy, with back-pressure."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from ssr_cl import aov
from ssr_cl.errors import SsrError, UsageError
from ssr_cl.exr import GROUPS, read_exr
from ssr_cl.graph.plan import ReadBack
from ssr_cl.renderer import build_passes, compile_for
from ssr_cl.scene import load_scene
from ssr_cl.settings import RenderSettings

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "scenes" / "mirror_floor.toml"
W, H = 48, 32


# ----------------------------------------------------------------------------- no device


def test_parse_keeps_file_order_and_rejects_unknown_names():
    assert aov.parse_aov("Z,beauty") == ("beauty", "Z")
    assert aov.parse_aov("all") == tuple(aov.AOV_GROUPS)
    for bad in ("beauty,foo", "", "beauty,,Z", "z"):
        with pytest.raises(UsageError, match="--aov"):
            aov.parse_aov(bad)


def test_settings_default_is_every_group_and_ref_needs_the_reference():
    assert RenderSettings().output_groups == tuple(g for g in aov.AOV_GROUPS if g != "ref")
    assert RenderSettings(reference=True).output_groups == tuple(aov.AOV_GROUPS)
    with pytest.raises(UsageError, match="--reference"):
        RenderSettings(aov=("ref",))
    with pytest.raises(UsageError, match="compression"):
        RenderSettings(compression="lzma")


def test_every_group_names_an_exr_group():
    assert {e for _, e in aov.AOV_GROUPS.values()} == set(GROUPS)


def _plan(groups, **kw):
    scene = load_scene(SCENE).with_size(W, H)
    settings = RenderSettings(aov=groups, **kw)
    return compile_for(build_passes(scene, settings), settings)


def test_only_the_groups_asked_are_read_back_and_they_drive_culling():
    plan = _plan(("beauty",))
    assert [s.image for s in plan.steps if isinstance(s, ReadBack)] == ["beauty"]
    geometry = _plan(("Z", "N"))
    assert geometry.read_back == ("depth", "normal")
    assert geometry.passes == ("gbuffer",)  # no lighting, SSR or merge for a depth and normal pass
    assert "merge" in geometry.culled
    none = _plan(())  # the benchmark's "no output": the frame is made, nothing comes back
    assert none.read_back == () and "merge" in none.passes and "ssr" in none.passes


# ----------------------------------------------------------------------------- on a device


@pytest.fixture(scope="module")
def roles():
    from ssr_cl import devices

    found = devices.list_devices()
    if not found:
        pytest.skip("no OpenCL device")
    return devices.choose_roles(found, None, None)


@pytest.fixture(scope="module")
def scene():
    return load_scene(SCENE).with_size(W, H)


def _render(scene, roles, groups, ring=0, frames=1):
    from ssr_cl.pipeline import SingleSchedule

    schedule = SingleSchedule(scene, RenderSettings(aov=groups), roles)
    if ring:
        schedule.read_into_ring(ring)
    out = []
    for k, frame in schedule.frames(frames):
        frame.wait()
        out.append(({n: a.copy() for n, a in frame.images.items()},
                    schedule.executor.ledger.bytes_moved(k, "readback", "main"), frame))
        frame.release()
    return out


def test_groups_written_equal_the_groups_asked_bit_for_bit(scene, roles):
    from ssr_cl.frames import frame_channels

    (full, full_bytes, _), = _render(scene, roles, None)
    for groups in [("beauty",), ("Z", "id"), ("N", "P", "orm"), ("direct", "ssr")]:
        (images, nbytes, frame), = _render(scene, roles, groups)
        want = {aov.AOV_GROUPS[g][0] for g in groups}
        assert set(images) == want
        for name in want:
            assert images[name].tobytes() == full[name].tobytes(), (groups, name)  # bit for bit
        frame.images = images
        channels = frame_channels(frame, groups)
        assert list(channels) == [c for g in groups for c in GROUPS[aov.AOV_GROUPS[g][1]]]
        assert nbytes == sum(full[n].nbytes for n in want) < full_bytes
    assert full_bytes == sum(a.nbytes for a in full.values())
    (_, beauty_bytes, _), = _render(scene, roles, ("beauty",))
    assert beauty_bytes == 4 * 4 * W * H  # RGBA float32 and nothing else


def test_python_api_returns_the_exr_channels_of_the_groups(scene, roles):
    from ssr_cl.frames import render_channels

    full = render_channels(scene, RenderSettings(), roles)
    some = render_channels(scene, RenderSettings(aov=("Z", "albedo")), roles)
    assert list(some) == ["Z", "albedo.R", "albedo.G", "albedo.B"]
    for name, plane in some.items():
        assert plane.shape == (H, W) and plane.tobytes() == full[name].tobytes(), name


def test_nothing_is_read_back_in_the_no_output_mode(scene, roles):
    (images, nbytes, frame), = _render(scene, roles, ())
    assert images == {} and nbytes == 0 and "merge" in frame.passes


def test_the_ring_hands_over_the_same_pixels_without_a_copy(scene, roles):
    plain = _render(scene, roles, ("beauty", "Z"), frames=3)
    ringed = _render(scene, roles, ("beauty", "Z"), ring=2, frames=3)
    for (a, _, _), (b, _, _) in zip(plain, ringed):
        for name in a:
            assert a[name].tobytes() == b[name].tobytes(), name
    assert all("readback" in f.timings_ms for _, _, f in ringed)
    assert all(f.images == {} and f.slot is None for _, _, f in ringed)  # released


def test_half_read_back_is_numpys_float16_of_the_float_render_bit_for_bit(scene, roles):
    from ssr_cl.pipeline import SingleSchedule

    plain = _render(scene, roles, ("beauty", "N", "Z"), frames=2)
    schedule = SingleSchedule(scene, RenderSettings(aov=("beauty", "N", "Z"), half=True), roles)
    schedule.read_into_ring(2, half=("beauty", "normal"))
    for (k, frame), (want, _, _) in zip(schedule.frames(2), plain):
        frame.wait()
        assert frame.images["beauty"].dtype == np.float16 and frame.images["depth"].dtype == np.float32
        for name in ("beauty", "normal"):  # vstore_half_rte rounds as numpy does
            assert frame.images[name].tobytes() == want[name].astype(np.float16).tobytes(), name
        assert frame.images["depth"].tobytes() == want["depth"].tobytes()
        assert schedule.executor.ledger.bytes_moved(k, "readback", "main") == (8 + 6 + 4) * W * H
        frame.release()


def test_ring_back_pressure_blocks_until_a_slot_is_released(scene, roles):
    from ssr_cl.pipeline import SingleSchedule

    schedule = SingleSchedule(scene, RenderSettings(aov=("beauty",)), roles)
    schedule.read_into_ring(1)
    ring = schedule.executor.ring
    ring.acquire_timeout_s = 0.2
    gen = schedule.frames(3)
    _, first = next(gen)
    first.wait()
    assert first.images["beauty"] is first.slot.arrays["beauty"]  # the pinned array itself, no copy
    with pytest.raises(SsrError, match="read-back slot"):  # the one slot is held: no wait forever
        next(gen)
    gen.close()
    first.release()
    ring.acquire_timeout_s = 5.0
    schedule = SingleSchedule(scene, RenderSettings(aov=("beauty",)), roles)
    schedule.read_into_ring(1)
    gen = schedule.frames(2)
    _, first = next(gen)
    released = []
    threading.Timer(0.3, lambda: (released.append(time.perf_counter()), first.release())).start()
    _, second = next(gen)  # blocks until the timer gives the slot back
    assert released and time.perf_counter() >= released[0]
    second.release()
    gen.close()


def test_cli_writes_the_groups_asked_and_names_them_in_the_header(tmp_path):
    from ssr_cl.cli import main

    out = tmp_path / "b.exr"
    assert main(["render", str(SCENE), "-o", str(out), "--width", "32", "--height", "24",
                 "--aov", "beauty,Z", "--half", "--compression", "piz"]) == 0
    channels, header = read_exr(out)
    assert list(channels) == ["R", "G", "B", "A", "Z"]
    # the beauty read back as half (converted on the device), depth as float32
    assert header["aov"] == "beauty,Z" and header["readback_bytes"] == (8 + 4) * 32 * 24
    import OpenImageIO as oiio

    spec = oiio.ImageInput.open(str(out)).spec()
    assert spec.getattribute("compression") == "piz"
    formats = dict(zip(spec.channelnames, spec.channelformats))
    assert formats["Z"] == oiio.TypeFloat and formats["R"] == oiio.TypeHalf


@pytest.mark.parametrize("args, fragment", [
    (["--aov", "beauty,foo"], "foo"),
    (["--aov", "ref"], "--reference"),
    (["--aov", "Z", "--preview", "p.png"], "beauty"),
    (["--compression", "lzma"], "compression"),
])
def test_bad_aov_is_one_line_and_status_2(tmp_path, capsys, args, fragment):
    from ssr_cl.cli import main

    status = main(["render", str(SCENE), "-o", str(tmp_path / "x.exr"), "--width", "8", "--height", "8", *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1 and fragment in err[0], err
    assert not (tmp_path / "x.exr").exists()


def test_resume_knows_a_frame_without_beauty_is_complete(tmp_path, capsys):
    from ssr_cl.cli import main

    args = ["render", str(SCENE), "-o", str(tmp_path / "s.exr"), "--width", "32", "--height", "24",
            "--frames", "2", "--aov", "Z,N", "--writers", "2"]
    assert main(args) == 0
    assert sorted(p.name for p in tmp_path.glob("*.exr")) == ["s.0000.exr", "s.0001.exr"]
    channels, _ = read_exr(tmp_path / "s.0001.exr")
    assert list(channels) == ["Z", "N.X", "N.Y", "N.Z"]
    capsys.readouterr()
    assert main([*args, "--resume", "-v"]) == 0
    assert "2 of 2 frames already complete" in capsys.readouterr().err


def test_plan_lists_only_the_groups_read_back(capsys):
    from ssr_cl.cli import main

    assert main(["plan", str(SCENE), "--aov", "Z,N", "--width", "16", "--height", "8"]) == 0
    text = capsys.readouterr().out
    assert "read back on main: depth, normal (" in text
    assert "merge" in text.split("culled:")[1]


def test_a_frame_that_fails_after_its_read_back_gives_its_slot_back(scene, roles, monkeypatch):
    from ssr_cl.executor import DeviceFailure
    from ssr_cl.pipeline import SingleSchedule

    schedule = SingleSchedule(scene, RenderSettings(aov=("beauty",)), roles)
    schedule.read_into_ring(1)
    executor = schedule.executor
    executor.ring.acquire_timeout_s = 2.0
    real = executor._report
    calls = []

    def fail_once(*args):
        calls.append(1)
        if len(calls) == 1:
            raise DeviceFailure("ssr", "injected after the read-back")
        return real(*args)

    monkeypatch.setattr(executor, "_report", fail_once)
    plan = schedule.plan("single", 0)
    with pytest.raises(DeviceFailure):
        executor.render(0, scene.camera, plan)
    assert executor.ring.free_slots() == 1
    frame = executor.render(0, scene.camera, plan)  # the one slot is free again: no wait
    frame.release()
    schedule.drain()


def test_two_writers_write_every_frame_once_on_tracks_of_their_own(tmp_path):
    import json

    from ssr_cl.cli import main

    trace = tmp_path / "t.json"
    assert main(["render", str(SCENE), "-o", str(tmp_path / "s.exr"), "--width", "32", "--height", "24",
                 "--frames", "4", "--aov", "beauty", "--writers", "2", "--trace", str(trace)]) == 0
    events = json.loads(trace.read_text())["traceEvents"]
    names = {e["tid"]: e["args"]["name"] for e in events if e.get("name") == "thread_name"}
    writes = [e for e in events if e.get("name", "").startswith("write ")]
    assert sorted(e["name"] for e in writes) == [f"write s.000{i}.exr" for i in range(4)]
    assert {names[e["tid"]] for e in writes} <= {"writer 0", "writer 1"}
    for i in range(4):
        channels, _ = read_exr(tmp_path / f"s.000{i}.exr")
        assert list(channels) == ["R", "G", "B", "A"]


def test_frame_headers_follow_set_lights(scene, roles):
    """The features and build options a frame carries (its EXR header) are made once a plan,
    and made again when the lights change: the light count is a define of the lighting program."""
    import dataclasses

    from ssr_cl.pipeline import SingleSchedule

    schedule = SingleSchedule(scene, RenderSettings(aov=("beauty",)), roles)
    frames = [f for _, f in schedule.frames(2)]
    options = [f.extra["build_options"]["lighting"] for f in frames]
    assert options[0] == options[1] and f"N_LIGHTS={len(scene.lights)}" in options[0]
    frames[0].extra["build_options"]["lighting"] = "changed by a reader"  # each frame holds its own
    assert frames[1].extra["build_options"]["lighting"] == options[1]
    more = [*scene.lights, dataclasses.replace(scene.lights[0], intensity=0.5)]
    schedule.set_lights(more)
    after = [f for _, f in schedule.frames(2)][1]  # the same plan as before (lag 1)
    assert f"N_LIGHTS={len(more)}" in after.extra["build_options"]["lighting"]


def test_a_sequence_keeps_a_trace_only_when_it_writes_one(tmp_path, scene, roles, monkeypatch):
    """Without --trace the executor records no slices: a long sequence would otherwise grow
    by tens of them a frame. With it, the device commands and the writes are there."""
    from ssr_cl import schedules
    from ssr_cl.frames import render_to_files

    made = []
    real = schedules.make_renderer
    monkeypatch.setattr(schedules, "make_renderer", lambda *a, **k: made.append(real(*a, **k)) or made[-1])
    settings = RenderSettings(aov=("beauty",))
    render_to_files(scene, settings, roles, tmp_path / "a.exr", frames=3)
    assert made[0].trace.events == [] and made[0].trace.spans == []
    assert made[0].trace.tracks  # the tracks are still named
    trace = tmp_path / "t.json"
    render_to_files(scene, settings, roles, tmp_path / "b.exr", frames=3, trace=trace)
    assert len(made[1].trace.events) >= 3 * 3  # gbuffer, lighting, merge a frame at least
    assert any(s["name"].startswith("write ") for s in made[1].trace.spans) and trace.is_file()
