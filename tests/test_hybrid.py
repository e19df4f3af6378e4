"""The hybrid pipeline: two contexts, Shared Data copies, lag 0 and lag 1 semantics,
the trace's overlap, bytes that cross, and the fallback when the second device fails."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ssr_cl.devices import Roles
from ssr_cl.exr import read_exr
from ssr_cl.pipeline import Fault, HybridSchedule, SingleSchedule
from ssr_cl.scene import load_scene
from ssr_cl.settings import RenderSettings
from ssr_cl.trace import busy_overlap

SCENES = Path(__file__).resolve().parent.parent / "scenes"


def _roles(device):
    """Both roles on the test's device: the hybrid then opens a second context on it."""
    return Roles(device.info, device.info, "test: two contexts on one device")


def _frames(schedule, n):
    return [frame for _, frame in schedule.frames(n)]


@pytest.mark.parametrize("name", ["mirror_floor.toml", "glossy_corridor.toml"])
def test_hybrid_lag0_equals_single(device, name):
    scene = load_scene(SCENES / name).with_size(64, 40)
    single = _frames(SingleSchedule(scene, RenderSettings(mode="single"), _roles(device)), 1)[0]
    hybrid = _frames(HybridSchedule(scene, RenderSettings(mode="hybrid", lag=0), _roles(device)), 1)[0]
    assert set(single.images) == set(hybrid.images)
    for key in single.images:
        # same kernels on the same packed inputs: equal up to float rounding of the copies (none)
        np.testing.assert_allclose(hybrid.images[key], single.images[key], rtol=1e-6, atol=1e-6,
                                   err_msg=key)
    assert hybrid.images["ssr"][3].max() > 0.5  # the mirror floor reflects something


def test_lag1_merges_previous_frames_reflection(device):
    scene = load_scene(SCENES / "mirror_floor.toml").with_size(64, 40)
    assert scene.camera_path, "mirror_floor has a camera path"
    n = 4
    single = _frames(SingleSchedule(scene, RenderSettings(mode="single"), _roles(device)), n)
    hybrid = _frames(HybridSchedule(scene, RenderSettings(mode="hybrid", lag=1), _roles(device)), n)
    assert not hybrid[0].images["ssr"].any(), "the first frame of a pipelined run has no reflection"
    assert hybrid[0].extra["ssr_source_frame"] == -1
    for k in range(1, n):
        assert hybrid[k].extra["ssr_source_frame"] == k - 1
        np.testing.assert_array_equal(hybrid[k].images["ssr"], single[k - 1].images["ssr"])
        # the camera moves, so the reflection really is a different one from frame k's own
        assert not np.array_equal(single[k].images["ssr"], single[k - 1].images["ssr"])
        # everything else of frame k is frame k's own
        np.testing.assert_array_equal(hybrid[k].images["depth"], single[k].images["depth"])


@pytest.mark.parametrize("reshade", [True, False])
def test_bytes_that_cross_match_the_packed_layout(device, reshade):
    w, h = 48, 30
    scene = load_scene(SCENES / "mirror_floor.toml").with_size(w, h)
    schedule = HybridSchedule(scene, RenderSettings(mode="hybrid", reshade=reshade), _roles(device))
    pixels, segments = w * h, h * -(-w // 8)
    # at most: depth f32 + octahedral normal 2xf16 + roughness/metalness 2xf16 + colour 3xf16,
    # and one int per 8-pixel segment: 18.5 bytes a pixel out; re-shading adds f0 3xf16 and
    # (mirror_floor's light casts shadows) the shadow mask u32: 28.5; rgb + confidence in f16 back
    per_pixel = 28 if reshade else 18
    assert schedule.bytes_per_frame == {"to_ssr": per_pixel * pixels + 4 * segments, "to_main": 8 * pixels}
    frames = _frames(schedule, 3)
    for frame in frames:
        r = frame.extra["ssr_region"]
        reach = r["reach_rows"][1] - r["reach_rows"][0]
        rows = r["rows"][1] - r["rows"][0]
        # only the rows the rays can read (every input is read at the hit pixel: depth, colour,
        # normal for the hit test, material, f0 and mask for re-shading); the reflection comes
        # back for the reflective rows
        assert frame.extra["bytes_to_ssr"] == per_pixel * w * reach + 4 * r["segments"]
        assert frame.extra["bytes_to_main"] == 8 * w * rows
        assert 0 < r["segments"] <= segments and rows <= reach <= h
    # what the SSR device uploaded is what the main device put into Shared Data, frame by frame
    for k, frame in enumerate(frames):
        assert schedule.shared.bytes_moved(k, "upload", "ssr") == frame.extra["bytes_to_ssr"]


def test_no_reflective_surface_copies_nothing(device):
    scene = load_scene(SCENES / "no_reflections.toml").with_size(32, 20)
    warnings = []
    schedule = HybridSchedule(scene, RenderSettings(mode="hybrid"), _roles(device), warn=warnings.append)
    frames = _frames(schedule, 2)
    assert schedule.bytes_per_frame == {"to_ssr": 0, "to_main": 0}
    assert "ssr" not in frames[0].passes and warnings


@pytest.mark.parametrize("fault", [Fault("build"), Fault("copy", 2)])
def test_injected_fault_falls_back_and_keeps_every_frame(device, fault):
    scene = load_scene(SCENES / "mirror_floor.toml").with_size(40, 24)
    warnings = []
    schedule = HybridSchedule(scene, RenderSettings(mode="hybrid", lag=1), _roles(device),
                              fault=fault, warn=warnings.append)
    frames = _frames(schedule, 4)
    assert len(frames) == 4 and len(warnings) == 1
    assert "single mode" in warnings[0]
    single = _frames(SingleSchedule(scene, RenderSettings(), _roles(device)), 4)
    first_fallback = 0 if fault.kind == "build" else fault.frame
    for k in range(first_fallback, 4):  # from the fault on, frames are single-mode frames
        np.testing.assert_array_equal(frames[k].images["beauty"], single[k].images["beauty"])


def _cli(tmp_path, *args, env=None):
    full_env = dict(os.environ, **(env or {}))
    return subprocess.run([sys.executable, "-m", "ssr_cl", *args], capture_output=True, text=True,
                          env=full_env, cwd=tmp_path, timeout=300)


OVERLAP_RUN = """
import sys
from ssr_cl import devices
devices.configure_cpu_split()
from ssr_cl.pipeline import HybridSchedule
from ssr_cl.scene import load_scene
from ssr_cl.settings import RenderSettings
from ssr_cl.ssr_params import SsrParams
scene = load_scene(sys.argv[1]).with_size(160, 90)
roles = devices.choose_roles(devices.list_devices())
# a deliberately long SSR stage (the linear march at 5 mm steps, tens of ms against the main
# stage's few): if the host does not wait for it, frame N+1's G-buffer starts while it runs
slow = SsrParams(step_length=0.005, max_distance=float("inf"), max_steps=4096)
schedule = HybridSchedule(scene, RenderSettings(mode="hybrid", lag=1, ssr_method="linear", ssr=slow), roles)
for _ in schedule.frames(10):
    pass
schedule.write_trace(sys.argv[2])
print(roles.main.pocl_driver, roles.ssr.pocl_driver)
"""


def _busy(trace_path):
    data = json.loads(Path(trace_path).read_text())
    names = {e["args"]["name"]: e["tid"] for e in data["traceEvents"] if e["name"] == "thread_name"}
    slices = [e for e in data["traceEvents"] if e["ph"] == "X"]
    busy = {n: sum(s["dur"] for s in slices if s["tid"] == names[n]) for n in ("main device", "ssr device")}
    return busy, busy_overlap(slices, names["main device"], names["ssr device"])


def _frame_spans(trace_path, track, name):
    """frame -> (first start, last end) of the slices called ``name`` on ``track``."""
    data = json.loads(Path(trace_path).read_text())
    tid = {e["args"]["name"]: e["tid"] for e in data["traceEvents"] if e["name"] == "thread_name"}[track]
    spans = {}
    for e in data["traceEvents"]:
        if e["ph"] == "X" and e["tid"] == tid and e["name"] == name:
            lo, hi = spans.get(e["args"]["frame"], (float("inf"), float("-inf")))
            spans[e["args"]["frame"]] = (min(lo, e["ts"]), max(hi, e["ts"] + e["dur"]))
    return spans


def test_cpu_split_pipelined_run_interleaves_devices_in_the_trace(tmp_path):
    """basic + pthread on separate cores, lag 1: the order of events, not how much they overlap
    (that depends on the machine's load; ``python -m bench.lag`` measures the gain).
    Causality holds on any machine: the SSR of frame N starts after frame N's compaction (its
    inputs) and ends before the merge of frame N+1 (which uses it). And the host does not wait
    for it before the next frame: in at least one frame the SSR of frame N is still running when
    the main device starts the G-buffer of frame N+1 (in a synchronous run, never); the SSR
    stage is made much longer than the main one, so that this does not depend on how fast
    either is. Slack: the
    two devices' clocks are aligned to tens of microseconds (trace.clock_offset_ns), kernels here
    take milliseconds. Run without writing files (the writer thread would compete for the cores)."""
    trace = tmp_path / "t.json"
    env = {k: v for k, v in os.environ.items() if not k.startswith("POCL_")}
    r = subprocess.run([sys.executable, "-c", OVERLAP_RUN, str(SCENES / "mirror_floor.toml"), str(trace)],
                       capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["basic", "pthread"]
    ssr = _frame_spans(trace, "ssr device", "ssr")
    gbuffer = _frame_spans(trace, "main device", "gbuffer")
    compact = _frame_spans(trace, "main device", "compact")
    merge = _frame_spans(trace, "main device", "merge")
    assert set(range(9)) <= set(ssr) and sorted(gbuffer) == list(range(10))  # frame 9's is drained
    slack = 50.0  # microseconds
    for n in range(9):
        assert ssr[n][0] >= compact[n][1] - slack, n
        assert ssr[n][1] <= merge[n + 1][0] + slack, n
    assert any(ssr[n][1] > gbuffer[n + 1][0] + slack for n in range(9)), (ssr, gbuffer)


def test_trace_from_the_command_line(tmp_path):
    out, trace = tmp_path / "seq.exr", tmp_path / "t.json"
    r = _cli(tmp_path, "render", str(SCENES / "mirror_floor.toml"), "-o", str(out), "--mode", "hybrid",
             "--frames", "4", "--width", "64", "--height", "36", "--cpu-split", "--trace", str(trace))
    assert r.returncode == 0, r.stderr
    assert len(list(tmp_path.glob("seq.*.exr"))) == 4
    busy, _ = _busy(trace)
    assert busy["main device"] > 0 and busy["ssr device"] > 0
    _, header = read_exr(tmp_path / "seq.0003.exr")
    assert header["mode"] == "hybrid"


def test_cpu_split_fault_env_keeps_all_frames(tmp_path):
    out = tmp_path / "f.exr"
    r = _cli(tmp_path, "render", str(SCENES / "mirror_floor.toml"), "-o", str(out), "--mode", "hybrid",
             "--frames", "4", "--width", "64", "--height", "36", "--cpu-split",
             env={"SSR_CL_FAULT": "copy:1"})
    assert r.returncode == 0, r.stderr
    assert len(list(tmp_path.glob("f.*.exr"))) == 4
    warning = [line for line in r.stderr.splitlines() if "warning" in line]
    assert len(warning) == 1 and "single mode" in warning[0]


def test_debug_outputs_come_home_in_hybrid_mode(device):
    """Images read back that only the SSR device makes (the debug planes) cross back too."""
    scene = load_scene(SCENES / "mirror_floor.toml").with_size(48, 27)
    single = _frames(SingleSchedule(scene, RenderSettings(ssr_debug=True), _roles(device)), 3)
    hybrid = _frames(HybridSchedule(scene, RenderSettings(mode="hybrid", lag=1, ssr_debug=True),
                                    _roles(device)), 3)
    assert (hybrid[0].images["ssr_status"] == 0).all()  # first pipelined frame: nothing marched
    for k in (1, 2):
        for key in ("ssr_status", "ssr_hit_px", "ssr_steps"):
            np.testing.assert_array_equal(hybrid[k].images[key], single[k - 1].images[key], err_msg=key)


def test_a_frame_with_nothing_to_reflect_is_a_normal_frame(device):
    """Issue 18: a hybrid frame whose compaction finds no reflective pixel (the camera looks at
    the sky) copies nothing, waits for nothing and is no device failure; the next frames,
    looking at the mirror floor, reflect as in single mode."""
    import dataclasses

    from ssr_cl.scene import CameraKey

    scene = load_scene(SCENES / "mirror_floor.toml").with_size(40, 24)
    sky = CameraKey(position=(0.0, 1.0, 4.0), look_at=(0.0, 5.0, 0.0), up=(0.0, 0.0, -1.0), fov_y=45.0)
    floor = CameraKey(position=(0.0, 1.6, 5.5), look_at=(0.0, 0.5, 0.0), up=(0.0, 1.0, 0.0), fov_y=45.0)
    scene = dataclasses.replace(scene, camera_path=(sky, floor, floor, floor))
    warnings = []
    for lag in (0, 1):
        schedule = HybridSchedule(scene, RenderSettings(mode="hybrid", lag=lag), _roles(device),
                                  warn=warnings.append)
        frames = _frames(schedule, 4)
        assert frames[0].extra["ssr_region"]["segments"] == 0
        assert frames[0].extra["bytes_to_ssr"] == 0 and frames[0].extra["bytes_to_main"] == 0
        assert "fallback" not in frames[-1].extra and schedule.ssr_stage is not None
        single = _frames(SingleSchedule(scene, RenderSettings(), _roles(device)), 4)
        np.testing.assert_array_equal(frames[3].images["ssr"], single[3 - lag].images["ssr"])
        assert frames[3].images["ssr"][3].max() > 0.5
    assert warnings == []


def test_basic_device_as_the_ssr_device_does_not_hang(tmp_path):
    """Issue 18: with the split CPU, the PoCL basic device as the SSR device (it must not wait
    on a user event) renders a pipelined sequence instead of deadlocking: its copies are
    ordered on the host."""
    listed = _cli(tmp_path, "devices", "--cpu-split", "--json")
    assert listed.returncode == 0, listed.stderr
    found = json.loads(listed.stdout)["devices"]
    platform = found[0]["index"].split(":")[0]
    drivers = {d["name"].split("-")[0]: d["index"] for d in found if d["index"].startswith(platform + ":")}
    if not {"basic", "pthread"} <= set(drivers):
        pytest.skip(f"--cpu-split gave no basic and pthread device on one platform: {drivers}")
    run = _cli(tmp_path, "render", str(SCENES / "mirror_floor.toml"), "-o", "h.exr", "--width", "32",
               "--height", "24", "--mode", "hybrid", "--cpu-split", "--frames", "3",
               "--main-device", drivers["pthread"], "--ssr-device", drivers["basic"])
    assert run.returncode == 0, run.stderr
    assert "single mode" not in run.stderr
    channels, header = read_exr(tmp_path / "h.0002.exr")
    assert "basic" in header["devices"]["ssr"] and channels["ssr.A"].max() > 0.5


@pytest.mark.parametrize("lag", [0, 1])
def test_one_gate_an_edge_a_frame_and_the_same_images(device, lag, monkeypatch):
    """The copies of a frame along an edge are downloaded together and their uploads wait on
    one gate (a bridge costs a runtime callback that needs the GIL): 1 gate a frame from main
    to the SSR device for its 7 images, where there was one a copy, and the frames are those
    of one gate a copy, bit for bit."""
    from ssr_cl import executor

    scene = load_scene(SCENES / "mirror_floor.toml").with_size(64, 40)
    settings = RenderSettings(mode="hybrid", lag=lag)
    gates = []
    real = executor.FrameExecutor._gate
    monkeypatch.setattr(executor.FrameExecutor, "_gate",
                        lambda self, step, plan, d: gates.append((step.src, step.dst)) or real(self, step, plan, d))
    batched = _frames(HybridSchedule(scene, settings, _roles(device)), 4)
    copies = [c for c in batched[-1].extra["copies"] if c["src"] == "main"]
    assert len(copies) >= 6  # the packed inputs, the segments (and f0, mask with re-shading)
    assert gates.count(("main", "ssr")) == 4  # one a frame
    # one gate a copy, as before: the batch off (and the packs, which copy several images
    # with one command and so gate them once)
    monkeypatch.setattr(executor, "_same_edge_copies", lambda steps, index: [])
    monkeypatch.setattr(executor, "common_groups", lambda plans: {})
    gates.clear()
    each = _frames(HybridSchedule(scene, settings, _roles(device)), 4)
    assert gates.count(("main", "ssr")) == 4 * len(copies)
    for a, b in zip(batched, each):
        for key in a.images:
            np.testing.assert_array_equal(a.images[key], b.images[key], err_msg=key)


def test_host_waits_count_the_time_the_host_is_blocked():
    import time

    from ssr_cl.executor import HostWaits

    waits = HostWaits()
    with waits.on("gate"):
        time.sleep(0.02)
    with pytest.raises(RuntimeError):  # a wait that fails still counts
        with waits.on("report"):
            time.sleep(0.01)
            raise RuntimeError("a failed command")
    assert waits.ms["gate"] >= 19.0 and waits.ms["report"] >= 9.0
    assert waits.as_dict() == waits.ms and set(waits.ms) == set(HostWaits.KINDS)
    assert waits.ms["record"] == waits.ms["slot"] == waits.ms["readback"] == 0.0


def test_every_frame_says_where_its_host_waited(device):
    """``Frame.extra["host_wait_ms"]``: each kind of blocking wait, the ones inside the frame's
    enqueueing within its wall time (the report's wait comes after it)."""
    from ssr_cl.executor import HostWaits

    scene = load_scene(SCENES / "mirror_floor.toml").with_size(48, 27)
    for schedule in (SingleSchedule(scene, RenderSettings(), _roles(device)),
                     HybridSchedule(scene, RenderSettings(mode="hybrid", lag=1), _roles(device))):
        for frame in _frames(schedule, 3):
            waited = frame.extra["host_wait_ms"]
            assert set(waited) == set(HostWaits.KINDS) and min(waited.values()) >= 0.0
            inside = sum(v for k, v in waited.items() if k != "report")
            assert inside <= frame.timings_ms["frame_wall"] + 1e-3


def test_copies_out_of_a_gpu_wait_on_the_host_with_the_same_images(device, monkeypatch):
    """``transfer.orders_on_host``: out of a GPU the executor orders a copy by a host wait, not
    a bridge. The main device is made to say it is a GPU, and its downloads are held back
    300 ms (a user event a timer completes) so that they are still running at the gate: no
    bridge is made from main then (one a frame otherwise), the host's gate wait shows the hold,
    and the frames are those of the bridged run, bit for bit. (How long the bridged run's host
    waits depends on when its report absorbs the hold: not asserted.)"""
    import dataclasses
    import threading

    import pyopencl as cl

    from ssr_cl import executor, transfer

    if device.info.pocl_driver == "basic":
        pytest.skip("PoCL's basic device must not wait on a user event")
    scene = load_scene(SCENES / "mirror_floor.toml").with_size(64, 40)
    settings = RenderSettings(mode="hybrid", lag=1)
    real_download = transfer.Staging.download
    timers = []

    def held_download(self, name, frame, wait_for=None, span=None):
        hold = cl.UserEvent(self.src.device.context)
        timer = threading.Timer(0.3, hold.set_status, (cl.command_execution_status.COMPLETE,))
        timers.append(timer)
        timer.start()
        return real_download(self, name, frame, [*(wait_for or []), hold], span)

    monkeypatch.setattr(transfer.Staging, "download", held_download)
    bridges = []
    real_bridge = executor.bridge
    monkeypatch.setattr(executor, "bridge", lambda events, ctx: bridges.append(ctx) or real_bridge(events, ctx))
    try:
        bridged = _frames(HybridSchedule(scene, settings, _roles(device)), 3)
        made = len(bridges)
        real_rule = executor.orders_on_host
        monkeypatch.setattr(executor, "orders_on_host",
                            lambda src, dst, into_home: real_rule(dataclasses.replace(src, type="gpu"), dst,
                                                                  into_home))
        bridges.clear()
        waited = _frames(HybridSchedule(scene, settings, _roles(device)), 3)
    finally:
        for timer in timers:
            timer.join()
    assert made >= 3 and bridges == []  # a bridge a frame from main, then none
    assert all(f.extra["host_wait_ms"]["gate"] > 150 for f in waited)  # the hold, less the enqueueing
    for a, b in zip(bridged, waited):
        for key in a.images:
            np.testing.assert_array_equal(a.images[key], b.images[key], err_msg=key)


@pytest.mark.parametrize("lag", [0, 1])
def test_the_ssr_inputs_cross_as_one_pack_with_the_same_images(device, lag, monkeypatch):
    """The SSR inputs are sub-buffers of one buffer on both devices and cross with one download
    and one upload a frame (a command costs the host tens of microseconds); the frames are
    those of one copy an image, bit for bit, and the bytes counted are the same."""
    from ssr_cl import executor, transfer

    scene = load_scene(SCENES / "mirror_floor.toml").with_size(64, 40)
    settings = RenderSettings(mode="hybrid", lag=lag)
    calls = []
    for name in ("download", "upload", "download_pack", "upload_pack"):
        real = getattr(transfer.Staging, name)
        monkeypatch.setattr(transfer.Staging, name,
                            lambda self, *a, _n=name, _r=real, **kw: calls.append((_n, self.src is self.dst)) or
                            _r(self, *a, **kw))
    schedule = HybridSchedule(scene, settings, _roles(device))
    pack = schedule.executor.packs[("main", "ssr")]
    assert {"ssr_depth", "ssr_normal", "ssr_color", "ssr_material", "ssr_f0", "light_mask"} == set(pack.names)
    packed = _frames(schedule, 4)
    per_frame = {n: calls.count((n, False)) / 4 for n in ("download", "upload", "download_pack", "upload_pack")}
    # main -> ssr: the pack and the segment list; ssr -> main: the reflection (lag 1: the
    # first frame uploads no reflection, there is none yet)
    assert per_frame["download_pack"] == 1 and per_frame["download"] == 2
    assert per_frame["upload_pack"] == 1 and per_frame["upload"] == (2 if lag == 0 else 1.75)
    monkeypatch.setattr(executor, "common_groups", lambda plans: {})
    calls.clear()
    each = _frames(HybridSchedule(scene, settings, _roles(device)), 4)
    assert calls.count(("download_pack", False)) == 0 and calls.count(("download", False)) == 4 * (len(pack.names) + 2)
    for a, b in zip(packed, each):
        assert a.extra["bytes_to_ssr"] == b.extra["bytes_to_ssr"] > 0
        for key in a.images:
            np.testing.assert_array_equal(a.images[key], b.images[key], err_msg=key)


def test_a_frame_that_carries_part_of_the_rows_copies_each_image(device, monkeypatch):
    """Where the rays reach only some rows, each SSR input carries those rows on its own (a pack
    goes whole): no frame moves more bytes for the pack, and the images are the same.

    The cut to rows [10, end) is made up (rays of mirror_floor reach rows above 10), so the
    rows it leaves out hold, on the SSR device, what frame 0 (not cut, its pack whole) put
    there, in both runs alike: without that first frame they would be whatever the fresh
    buffers held, which differs between a pack's sub-buffers and images of their own."""
    from ssr_cl import executor, transfer
    from ssr_cl.graph.region import Region

    scene = load_scene(SCENES / "mirror_floor.toml").with_size(64, 40)
    real_from = Region.from_array
    records = []

    def region_of(a):  # frame 0's region as found, the later ones cut
        records.append(1)
        return real_from(a) if len(records) == 1 else _cut_reach(real_from(a))

    monkeypatch.setattr(executor, "RECORDS", {"ssr_region": region_of})
    packs = []
    real = transfer.Staging.download_pack
    monkeypatch.setattr(transfer.Staging, "download_pack", lambda self, *a: packs.append(1) or real(self, *a))
    part = _frames(HybridSchedule(scene, RenderSettings(mode="hybrid"), _roles(device)), 3)
    assert len(packs) == 1  # frame 0's whole pack; frames 1 and 2 copy each image's rows
    assert [f.extra["ssr_region"]["reach_rows"][0] for f in part] == [0, 10, 10]
    records.clear()
    monkeypatch.setattr(executor, "common_groups", lambda plans: {})
    each = _frames(HybridSchedule(scene, RenderSettings(mode="hybrid"), _roles(device)), 3)
    assert len(packs) == 1
    for a, b in zip(part, each):
        assert a.extra["bytes_to_ssr"] == b.extra["bytes_to_ssr"]
        for key in a.images:
            np.testing.assert_array_equal(a.images[key], b.images[key], err_msg=key)


def _cut_reach(region):
    """``region`` with its reachable rows cut to [10, end): a frame whose copies carry part."""
    import dataclasses

    return dataclasses.replace(region, reach_rows=(10, region.reach_rows[1]))


def test_two_contexts_of_one_device_run_each_contexts_work_together(device, monkeypatch):
    """Both roles on one device: its two contexts take turns, so the lag-1 plan orders the home
    context's work of a frame together (the previous frame's reflection and the merge right
    after the main passes, before the SSR device's), and each frame is bit for bit what the
    plan in graph order makes; the SSR device's image of frame k is stashed right after its
    pass and merged in frame k + 1 as before."""
    import ssr_cl.renderer
    from ssr_cl.graph.describe import format_plan
    from ssr_cl.graph.plan import Copy, RunPass, Stash

    scene = load_scene(SCENES / "mirror_floor.toml").with_size(64, 40)
    settings = RenderSettings(mode="hybrid", lag=1, aov=("beauty", "ssr", "direct"))
    grouped = HybridSchedule(scene, settings, _roles(device))
    plan = grouped.plan("hybrid", 1)
    assert plan.grouped and "each device's work of a frame together" in format_plan(plan, 64, 40)
    runs = [s.pass_name for s in plan.steps if isinstance(s, RunPass)]
    assert runs.index("merge") < runs.index("hiz") < runs.index("ssr")
    steps = list(plan.steps)
    stash = next(i for i, s in enumerate(steps) if isinstance(s, Stash))
    assert steps[stash - 1] == RunPass("ssr", "ssr") and steps[stash].copy.lag == 1
    upload = next(i for i, s in enumerate(steps) if isinstance(s, Copy) and s.lag)
    assert upload < steps.index(RunPass("merge", "main")) < stash
    a = _frames(grouped, 5)
    monkeypatch.setattr(ssr_cl.renderer, "one_physical_device", lambda keys, roles: False)
    graph_order = HybridSchedule(scene, settings, _roles(device))
    assert not graph_order.plan("hybrid", 1).grouped
    runs = [s.pass_name for s in graph_order.plan("hybrid", 1).steps if isinstance(s, RunPass)]
    assert runs.index("ssr") < runs.index("merge")
    b = _frames(graph_order, 5)
    assert not a[0].images["ssr"].any() and a[3].images["ssr"].any()
    for k, (fa, fb) in enumerate(zip(a, b)):
        assert fa.extra["ssr_source_frame"] == fb.extra["ssr_source_frame"] == k - 1
        for name in fb.images:
            np.testing.assert_array_equal(fa.images[name], fb.images[name], err_msg=f"frame {k} {name}")


def test_a_device_gets_the_camera_right_before_its_first_pass_of_the_frame(device):
    """Each stage's camera upload of a frame is enqueued just before its first pass there, not
    with the frame's start: on two contexts of one GPU, the SSR context's upload between the
    main context's passes made the GPU switch contexts twice more a frame (docs/gpu.md)."""
    scene = load_scene(SCENES / "mirror_floor.toml").with_size(64, 40)
    schedule = HybridSchedule(scene, RenderSettings(mode="hybrid", lag=1), _roles(device))
    log = []
    for key, stage in schedule.executor.stages.items():
        def wrap(fn, what, key=key):
            def inner(*args, **kw):
                log.append((what, key, args[0] if what == "run" else ""))
                return fn(*args, **kw)
            return inner
        stage.set_camera = wrap(stage.set_camera, "camera")
        stage.run = wrap(stage.run, "run")
    _frames(schedule, 3)
    frames = [i for i, e in enumerate(log) if e == ("camera", "main", "")]
    assert len(frames) == 3
    for start, end in zip(frames, frames[1:] + [len(log)]):
        one = log[start:end]
        for key in ("main", "ssr"):
            at = one.index(("camera", key, ""))
            assert one[at + 1][:2] == ("run", key), one  # right before that device's first pass
            assert not any(e[:2] == ("run", key) for e in one[:at])
        assert one.index(("run", "main", "merge")) < one.index(("camera", "ssr", ""))


def test_no_program_is_built_in_frame_time(device):
    """Every program a frame uses is built when the schedule is made (``DeviceStage.build_all``):
    the fill kernel of the SSR outputs and of a copy's rows not carried was built at the first
    frame's first fill, inside that frame's time."""
    scene = load_scene(SCENES / "mirror_floor.toml").with_size(64, 40)
    schedule = HybridSchedule(scene, RenderSettings(mode="hybrid", lag=1), _roles(device))
    built = {key: set(stage.programs.build_seconds) for key, stage in schedule.executor.stages.items()}
    _frames(schedule, 3)
    assert {key: set(stage.programs.build_seconds) for key, stage in schedule.executor.stages.items()} == built


def test_a_blocking_gate_first_reports_the_previous_frames_late_work_and_makes_the_next_camera(device, monkeypatch):
    """Where the host is about to block (the record's read while the compaction runs, or a gate
    whose copies, ordered on the host, still run: out of a GPU), it first reports frame k-1's
    finished SSR commands and makes frame k+1's camera matrices: host work while the device
    runs, not after it, where the device would wait for the next enqueue (docs/gpu.md). The
    gate is made to block here by saying the copies are still running; the frames and their
    times are those of the unpatched run."""
    import pyopencl as cl

    import ssr_cl.executor as executor_module

    scene = load_scene(SCENES / "mirror_floor.toml").with_size(64, 40)
    plain = _frames(HybridSchedule(scene, RenderSettings(mode="hybrid", lag=1), _roles(device)), 4)
    monkeypatch.setattr(executor_module, "orders_on_host", lambda *a: True)
    real_finished = executor_module._finished
    log, gate_look = [], [False]

    def finished(events):
        if gate_look[0]:  # the gate's own look: its copies are still running
            gate_look[0] = False
            return False
        return real_finished(events)

    monkeypatch.setattr(executor_module, "_finished", finished)
    schedule = HybridSchedule(scene, RenderSettings(mode="hybrid", lag=1), _roles(device))
    ex = schedule.executor
    report, gate, matrices = ex._report, ex._gate, ex._matrices
    monkeypatch.setattr(ex, "_report", lambda items, frame, t: log.append(("report", frame)) or report(items, frame, t))
    def logged_gate(*args):
        log.append(("gate", None))
        gate_look[0] = True
        return gate(*args)

    monkeypatch.setattr(ex, "_gate", logged_gate)
    monkeypatch.setattr(ex, "_matrices", lambda camera: log.append(("camera", camera)) or matrices(camera))
    monkeypatch.setattr(executor_module, "_wait", lambda events: log.append(("wait", None)) or cl.wait_for_events(list(events)) if events else None)
    frames = []
    for k, frame in schedule.frames(4):
        frames.append(frame)
        for stage in ex.stages.values():
            stage.queue.finish()  # frame k's SSR commands have finished before frame k + 1 starts
        log.append(("frame done", k))
    for k in (1, 2):
        one = log[log.index(("frame done", k - 1)) + 1:log.index(("frame done", k))]
        first_wait = one.index(("wait", None), one.index(("gate", None)))
        assert ("report", k - 1) in one[:first_wait], one
        upcoming = scene.camera_at(k + 1, 4)
        made = [i for i, e in enumerate(one) if e[0] == "camera" and e[1] == upcoming]
        assert made and made[0] < first_wait, one
    for a, b in zip(plain, frames):
        for key in a.images:
            np.testing.assert_array_equal(a.images[key], b.images[key], err_msg=key)
        assert set(a.timings_ms) == set(b.timings_ms)


def test_every_copy_into_the_ssr_device_comes_before_its_first_pass_of_the_frame(device):
    """The uploads of an edge's batch are enqueued together, at its first copy: the SSR
    device's frame starts with all of its inputs' copies (the segment list too, whose step comes
    after the pyramids'), not with a copy between its kernels, where a GPU shared by two
    contexts went over to the other context's work (docs/gpu.md). The frames are unchanged."""
    scene = load_scene(SCENES / "mirror_floor.toml").with_size(64, 40)
    schedule = HybridSchedule(scene, RenderSettings(mode="hybrid", lag=1), _roles(device))
    log = []
    edge = schedule.executor.staging[("main", "ssr")]
    for name in ("upload", "upload_pack"):
        def wrap(fn, what=name):
            def inner(*args, **kw):
                log.append(("copy", what))
                return fn(*args, **kw)
            return inner
        setattr(edge, name, wrap(getattr(edge, name)))
    stage = schedule.executor.stages["ssr"]
    run = stage.run
    stage.run = lambda name, *a, **kw: log.append(("run", name)) or run(name, *a, **kw)
    frames = _frames(schedule, 3)
    starts = [i for i, e in enumerate(log) if e == ("run", "hiz")]
    assert len(starts) == 3
    for start in starts:  # from the first pass (hiz) to the march: passes only, no copy between
        end = log.index(("run", "ssr"), start)
        assert all(e[0] == "run" for e in log[start:end]), log[start:end + 1]
    assert ("copy", "upload") in log and ("copy", "upload_pack") in log  # the segments, the pack
    assert frames[2].images["ssr"].any()


def test_a_default_lag_sequence_renders_a_cut_at_lag_0_and_a_smooth_path_pipelined(device):
    """At the default lag, a frame whose view moved more than ``CUT_SHIFT`` from the previous
    one merges its own reflection (lag 0: the image of single mode), where lag 1 would show the
    previous view's reflection out of place; a smooth path stays pipelined, and ``--lag 1``
    pipelines every frame whatever the camera does."""
    from ssr_cl.camera import CUT_SHIFT, view_shift

    scene = load_scene(SCENES / "mirror_floor.toml").with_size(64, 40)
    assert view_shift(scene.camera_at(0, 3), scene.camera_at(1, 3)) > CUT_SHIFT
    assert view_shift(scene.camera_at(0, 60), scene.camera_at(1, 60)) < CUT_SHIFT
    fast = _frames(HybridSchedule(scene, RenderSettings(mode="hybrid"), _roles(device)), 3)
    assert [f.extra["lag"] for f in fast] == [1, 0, 0]
    single = SingleSchedule(scene, RenderSettings(mode="single"), _roles(device))
    for k in (1, 2):
        alone = single.render(scene.camera_at(k, 3))
        np.testing.assert_allclose(fast[k].images["beauty"], alone.images["beauty"], rtol=1e-6, atol=1e-6)
    smooth = HybridSchedule(scene, RenderSettings(mode="hybrid"), _roles(device))
    assert [f.extra["lag"] for _, f in smooth.frames(60, stop=4)] == [1, 1, 1, 1]
    forced = _frames(HybridSchedule(scene, RenderSettings(mode="hybrid", lag=1), _roles(device)), 3)
    assert [f.extra["lag"] for f in forced] == [1, 1, 1]
    assert [f.extra["ssr_source_frame"] for f in forced] == [-1, 0, 1]


class _Holds:
    """Every download out of one stage held back behind a user event (``install``), each
    released with ``status`` (COMPLETE, or negative: a failed copy) by its own timer after
    ``after`` seconds, or earlier by ``release_later``; ``log`` gets ("released", None) at the
    release of each hold. ``join`` releases what is left and ends the timers."""

    def __init__(self, main_stage, status: int, after: float, log: list):
        import threading

        self.main_stage, self.status, self.after, self.log = main_stage, status, after, log
        self.lock = threading.Lock()
        self.pending: list = []
        self.timers: list = []

    def install(self, monkeypatch) -> None:
        from ssr_cl import transfer

        download, download_pack = transfer.Staging.download, transfer.Staging.download_pack
        monkeypatch.setattr(transfer.Staging, "download", lambda staging, name, frame, wait_for=None, span=None:
                            download(staging, name, frame, self._held(staging, wait_for), span))
        monkeypatch.setattr(transfer.Staging, "download_pack", lambda staging, frame, wait_for=None:
                            download_pack(staging, frame, self._held(staging, wait_for)))

    def _held(self, staging, wait_for):
        import pyopencl as cl

        if staging.src is not self.main_stage:
            return wait_for
        event = cl.UserEvent(self.main_stage.device.context)
        with self.lock:
            self.pending.append(event)
        self._timer(self.after, [event])
        return [*(wait_for or []), event]

    def release_later(self, seconds: float) -> None:
        """Release the holds made so far ``seconds`` from now."""
        with self.lock:
            events = list(self.pending)
        self._timer(seconds, events)

    def _timer(self, seconds, events) -> None:
        import threading

        timer = threading.Timer(seconds, self._release, (events,))
        self.timers.append(timer)
        timer.start()

    def _release(self, events) -> None:
        with self.lock:
            events = [e for e in events if e in self.pending]
            for e in events:
                self.pending.remove(e)
        for e in events:
            self.log.append(("released", None))
            e.set_status(self.status)

    def join(self) -> None:
        """Release what is still held (a failed test's), stop the timers, wait for them."""
        with self.lock:
            events = list(self.pending)
        self._release(events)
        for timer in list(self.timers):
            timer.cancel()
            timer.join()


@pytest.mark.parametrize("lag", [0, 1])
def test_a_host_gate_lets_the_ssr_device_enqueue_before_its_inputs_have_crossed(device, lag, monkeypatch):
    """Out of a GPU a copy is ordered on the host (``transfer.orders_on_host``); into a device
    other than home its upload waits on a ``transfer.HostGate`` that the host completes once the
    downloads have ended, so that the SSR device's passes of the frame are enqueued while they
    still run (on one GPU the host's enqueues otherwise came after the gate's wait, and the GPU
    waited for them, docs/gpu.md). The main device is made to say it is a GPU and its downloads
    are held back until 300 ms after the SSR pass's enqueue (or 5 s, where the host waits at the
    gate first, as it did before): the SSR pass is enqueued before the hold ends, the host's
    gate wait shows the hold, and the frames are those of the unpatched run, bit for bit. No
    figure depends on how fast the machine runs: a loaded one only waits longer."""
    import dataclasses

    from ssr_cl import executor, stage
    from ssr_cl.transfer import COMPLETE

    if device.info.pocl_driver == "basic":
        pytest.skip("PoCL's basic device must not wait on a user event")
    scene = load_scene(SCENES / "mirror_floor.toml").with_size(64, 40)
    settings = RenderSettings(mode="hybrid", lag=lag)
    plain = _frames(HybridSchedule(scene, settings, _roles(device)), 3)
    real_rule = executor.orders_on_host
    monkeypatch.setattr(executor, "orders_on_host",
                        lambda src, dst, into_home: real_rule(dataclasses.replace(src, type="gpu"), dst, into_home))
    schedule = HybridSchedule(scene, settings, _roles(device))
    log = []
    holds = _Holds(schedule.executor.stages["main"], COMPLETE, 5.0, log)
    holds.install(monkeypatch)
    real_run = stage.DeviceStage.run

    def run(self, name, wait_for=None):
        log.append(("run", name))
        event = real_run(self, name, wait_for)
        if name == "ssr":
            holds.release_later(0.3)
        return event

    monkeypatch.setattr(stage.DeviceStage, "run", run)
    try:
        gated = _frames(schedule, 3)
    finally:
        holds.join()
    assert schedule.executor._open_gates == []
    for k in range(3):
        assert gated[k].extra["host_wait_ms"]["gate"] > 150  # the hold, less the enqueueing
    first_release = log.index(("released", None))
    assert ("run", "ssr") in log[:first_release], log[:first_release + 1]
    for a, b in zip(plain, gated):
        for key in a.images:
            np.testing.assert_array_equal(a.images[key], b.images[key], err_msg=key)


def test_a_failed_download_behind_a_host_gate_falls_back_without_a_hang(device, monkeypatch):
    """A download that fails behind a host gate fails the gate (the SSR device's commands behind
    it are cut off, none waits for ever): the frame is the SSR device's failure, the schedule
    warns once and goes on in single mode, and every frame comes."""
    import dataclasses

    from ssr_cl import executor

    if device.info.pocl_driver == "basic":
        pytest.skip("PoCL's basic device must not wait on a user event")
    scene = load_scene(SCENES / "mirror_floor.toml").with_size(40, 24)
    real_rule = executor.orders_on_host
    monkeypatch.setattr(executor, "orders_on_host",
                        lambda src, dst, into_home: real_rule(dataclasses.replace(src, type="gpu"), dst, into_home))
    warnings = []
    schedule = HybridSchedule(scene, RenderSettings(mode="hybrid", lag=1), _roles(device), warn=warnings.append)
    holds = _Holds(schedule.executor.stages["main"], -1, 0.05, [])
    holds.install(monkeypatch)
    try:
        frames = _frames(schedule, 3)
    finally:
        holds.join()
    assert len(frames) == 3 and len(warnings) == 1 and "single mode" in warnings[0]
    single = _frames(SingleSchedule(scene, RenderSettings(), _roles(device)), 3)
    for a, b in zip(single, frames):
        np.testing.assert_array_equal(a.images["beauty"], b.images["beauty"])
