"""Sequences and sweeps on Dask (``ssr_cl.farm``): the pure parts, the flags, and small runs on
a 2-worker local cluster compared with the one-process run (frames bit for bit, sweep rows in
everything but the times), and a worker killed mid-sequence.

Images are tiny (48x32 .. 96x64) and every wait is bounded: these run in CI on 2 cores."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from ssr_cl import farm, farm_tasks
from ssr_cl.errors import UsageError

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "scenes" / "mirror_floor.toml"
TIMING_KEYS = {"time_ms", "time_min_ms", "samples_ms", "msteps_per_s", "pareto", "meta"}


# --------------------------------------------------------------------------------------------
# pure parts (no Dask, no device)


def test_chunk_ranges_cover_the_frames_in_consecutive_runs():
    assert farm.chunk_ranges(range(10), 4) == [(0, 4), (4, 8), (8, 10)]
    assert farm.chunk_ranges([0, 1, 2, 5, 6, 9], 2) == [(0, 2), (2, 3), (5, 7), (9, 10)]
    assert farm.chunk_ranges([3, 1, 2, 2], 16) == [(1, 4)]
    assert farm.chunk_ranges([], 3) == []
    for size in (1, 3, 7):
        frames = [0, 2, 3, 4, 8, 9, 10, 11, 12]
        got = [i for a, b in farm.chunk_ranges(frames, size) for i in range(a, b)]
        assert got == frames  # every frame once, in order
        assert all(b - a <= size for a, b in farm.chunk_ranges(frames, size))


def test_default_chunk_is_about_two_tasks_a_worker_and_bounded():
    assert farm.default_chunk(24, 2) == 6
    assert farm.default_chunk(3, 8) == 1
    assert farm.default_chunk(10_000, 2) == farm.MAX_CHUNK


def test_pocl_threads_are_split_between_local_workers():
    env = farm.pocl_thread_env(2, cores=2)
    assert env == {"POCL_MAX_PTHREAD_COUNT": "1", "POCL_CPU_MAX_CU_NUM": "1"}
    assert farm.pocl_thread_env(3, cores=16)["POCL_MAX_PTHREAD_COUNT"] == "5"
    assert farm.pocl_thread_env(4, cores=2)["POCL_MAX_PTHREAD_COUNT"] == "1"  # never 0
    split = farm.pocl_thread_env(2, cores=2, cpu_split=True)
    assert split["POCL_DEVICES"] == "basic pthread" and split["POCL_MAX_PTHREAD_COUNT"] == "1"


def test_lost_worker_note_counts_unexpected_removals_after_the_start():
    events = [(5.0, {"action": "remove-worker", "expected": False, "processing-tasks": ["a"]}),
              (15.0, {"action": "add-worker"}),
              (20.0, {"action": "remove-worker", "expected": True, "processing-tasks": []}),
              (25.0, {"action": "remove-worker", "expected": False, "processing-tasks": ["b", "c"]})]
    note = farm.lost_worker_note(events, since=10.0)
    assert note.startswith("1 Dask worker was lost") and "2 tasks ran again" in note
    assert farm.lost_worker_note(events[1:3], since=0.0) is None


def test_farm_options_reject_contradictions():
    with pytest.raises(UsageError, match="give one"):
        farm.FarmOptions(workers=2, scheduler="tcp://x:8786")
    with pytest.raises(UsageError, match="--chunk 0"):
        farm.FarmOptions(workers=2, chunk=0)


def _cli(*argv, timeout=120):
    return subprocess.run([sys.executable, "-m", "ssr_cl", *argv], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


@pytest.mark.parametrize("argv, message", [
    (["--frames", "4", "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "give one"),
    (["--workers", "2"], "--frames N with N >= 2"),
    (["--frames", "4", "--workers", "2", "--mode", "auto"], "--adapt and --mode auto"),
    (["--frames", "4", "--chunk", "2"], "--chunk: only with"),
    (["--frames", "4", "--workers", "2", "--trace", "t.json"], "--trace"),
])
def test_bad_farm_flags_are_one_line_usage_errors(tmp_path, argv, message):
    from ssr_cl.cli import main

    out = tmp_path / "f.exr"
    proc_argv = ["render", str(SCENE), "-o", str(out), "--width", "16", "--height", "16", *argv]
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        status = main(proc_argv)
    assert status == 2, err.getvalue()
    lines = err.getvalue().strip().splitlines()
    assert len(lines) == 1 and message in lines[0]
    assert not list(tmp_path.iterdir())


def test_sweep_refuses_chunk(tmp_path):
    import contextlib
    import io

    from ssr_cl.cli import main

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        status = main(["sweep", str(SCENE), "--quick", "-o", str(tmp_path / "sw"), "--workers", "2", "--chunk", "3"])
    assert status == 2 and "--chunk: frames a task" in err.getvalue()
    assert not list(tmp_path.iterdir())


def test_without_the_flags_dask_is_not_imported(tmp_path):
    code = (
        "import sys\n"
        "from ssr_cl.cli import main\n"
        f"status = main(['render', {str(SCENE)!r}, '-o', {str(tmp_path / 'f.exr')!r}, '--frames', '2',"
        " '--width', '16', '--height', '16'])\n"
        "loaded = sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed'))\n"
        "print('LOADED', loaded, status)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert "LOADED [] 0" in proc.stdout, proc.stdout + proc.stderr
    assert (tmp_path / "f.0001.exr").is_file()


# --------------------------------------------------------------------------------------------
# on a local cluster

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def cluster():
    """Two worker processes, one PoCL thread each (as ``--workers 2`` starts them)."""
    with farm.local_cluster(2) as c:
        yield c


def _one_process(scene, settings, output, frames):
    from ssr_cl import devices
    from ssr_cl.frames import render_to_files

    roles = devices.choose_roles(devices.list_devices())
    return render_to_files(scene, settings, roles, output, frames=frames)


def _same_frames(a_paths, b_paths):
    """Channels bit for bit, and the header but the per-pass times."""
    from ssr_cl.exr import read_exr

    assert len(a_paths) == len(b_paths) and a_paths
    for pa, pb in zip(a_paths, b_paths):
        a, ha = read_exr(pa)
        b, hb = read_exr(pb)
        assert sorted(a) == sorted(b), pa
        for name in a:
            assert a[name].tobytes() == b[name].tobytes(), f"{pb}: channel {name} differs"
        differ = [k for k in set(ha) | set(hb)
                  if k != "time_ms" and not np.array_equal(np.asarray(ha.get(k)), np.asarray(hb.get(k)))]
        assert not differ, f"{pb}: header {differ} differ"


def _scene(w, h):
    from ssr_cl.scene import load_scene

    return load_scene(SCENE).with_size(w, h)


@pytest.mark.parametrize("mode", ["single", "hybrid"])
def test_sequence_on_two_workers_equals_one_process(cluster, tmp_path, mode):
    from ssr_cl.exr import frame_path, read_exr
    from ssr_cl.settings import RenderSettings

    scene, n = _scene(48, 32), 6
    # an explicit lag 1: six frames of the path move the view ~10 % a frame, which the default
    # lag renders at lag 0 (camera.CUT_SHIFT), and a chunk's lead frame is what this checks
    lag = 1 if mode == "hybrid" else None
    settings = RenderSettings(mode=mode, lag=lag)
    one = _one_process(scene, settings, tmp_path / "one" / "f.exr", n)
    # complete frames of other settings already in the output: rewritten, as one process does
    _one_process(scene, RenderSettings(mode=mode, ssr_method="dda", lag=lag), tmp_path / "two" / "f.exr", n)
    said = []
    opts = farm.FarmOptions(scheduler=cluster.scheduler_address, chunk=2, verbose=True)
    two = farm.render_sequence(scene, settings, farm.DeviceFlags(), tmp_path / "two" / "f.exr", n, opts,
                               say=said.append)
    assert [p.name for p in two] == [Path(p).name for p in one]
    _same_frames(one, two)
    assert not any("warning" in s for s in said)
    # 3 chunks on 2 workers: a renderer a worker at most (scene and BVH shipped, not rebuilt a
    # task); a lead frame for each chunk but the first where the plan has a history edge
    summary = next(s for s in said if "renderers made" in s)
    made = int(summary.split("; ")[1].split()[0])
    assert 1 <= made <= 2, summary
    assert summary.endswith(f"{2 if mode == 'hybrid' else 0} frames rendered and not written (lead frames)")
    if mode == "hybrid":
        # frame 2 opens the second chunk: at lag 1 it merges frame 1's reflection, which that
        # chunk rendered first and did not write (without it, its confidence would be all 0)
        channels, header = read_exr(frame_path(tmp_path / "two" / "f.exr", 2, n))
        assert header["ssr_source_frame"] == 1 and channels["ssr.A"].max() > 0


def test_only_a_plan_with_a_history_edge_needs_a_lead_frame():
    from ssr_cl import devices
    from ssr_cl.schedules import make_renderer
    from ssr_cl.settings import RenderSettings

    roles = devices.choose_roles(devices.list_devices())
    scene = _scene(16, 16)
    single = make_renderer(scene, RenderSettings(mode="single"), roles)
    hybrid = make_renderer(scene, RenderSettings(mode="hybrid"), roles)
    assert not farm_tasks._takes_history(single, 1)
    assert farm_tasks._takes_history(hybrid, 1) and not farm_tasks._takes_history(hybrid, 0)


def test_waiting_is_bounded_when_the_cluster_has_no_worker(cluster, monkeypatch):
    from types import SimpleNamespace

    from ssr_cl.errors import SsrError

    monkeypatch.setattr(farm, "WAIT_POLL_S", 0.1)
    monkeypatch.setattr(farm, "NO_WORKER_TIMEOUT_S", 0.5)
    with distributed.Client(cluster) as client:
        done = []
        quick = client.submit(time.sleep, 0.3, pure=False)  # outlasts a few polls, then arrives
        farm._wait_all(client, [quick], done.append, "render")
        assert done == [quick]
        never = client.submit(time.sleep, 0, resources={"no-such-resource": 1}, pure=False)
        nobody = SimpleNamespace(scheduler_info=lambda: {"workers": {}})  # as after the last one died
        t0 = time.monotonic()
        with pytest.raises(SsrError, match="no worker for 0.5 s"):
            farm._wait_all(nobody, [never], done.append, "render")
        assert time.monotonic() - t0 < 10
        client.cancel([never])


def test_a_cancelled_task_is_submitted_again_a_bounded_number_of_times(cluster, monkeypatch):
    """A future the scheduler cancels (as when a killed worker held its only input: "already
    forgotten") is replaced by the resubmit callback's, and the wait goes on; past the bound,
    or without a callback, the cancellation is raised."""
    from concurrent.futures import CancelledError

    monkeypatch.setattr(farm, "WAIT_POLL_S", 0.1)
    with distributed.Client(cluster) as client:
        gate = distributed.Event("farm-test-gate", client=client)

        def blocked():
            return client.submit(lambda: gate.wait(30) and 1, pure=False)

        done, again = [], []

        def resubmit(future):
            again.append(future.key)
            return client.submit(lambda: 2, pure=False)

        first = blocked()
        killer = threading.Timer(0.3, lambda: client.cancel([first]))
        killer.start()
        farm._wait_all(client, [first], done.append, "render", resubmit)
        assert again == [first.key] and [f.result() for f in done] == [2]
        for hook, retries in ((None, 4), (resubmit, 0)):
            doomed = blocked()
            threading.Timer(0.3, lambda d=doomed: client.cancel([d])).start()
            with pytest.raises(CancelledError):
                farm._wait_all(client, [doomed], done.append, "render", hook, retries)
        gate.set()


def test_a_bad_device_flag_fails_on_the_worker_as_one_error(cluster, tmp_path):
    from ssr_cl.errors import SsrError
    from ssr_cl.settings import RenderSettings

    opts = farm.FarmOptions(scheduler=cluster.scheduler_address)
    with pytest.raises(SsrError, match="--main-device 'no-such-device'"):
        farm.render_sequence(_scene(16, 16), RenderSettings(), farm.DeviceFlags(main_device="no-such-device"),
                             tmp_path / "f.exr", 4, opts, say=lambda s: None)
    assert not list(tmp_path.glob("*.exr"))


def test_sweep_rows_on_two_workers_equal_one_process(cluster):
    import dataclasses

    from ssr_cl import devices
    from ssr_cl.sweep import SweepGrid, run_sweep

    scene = _scene(40, 24)
    grid = dataclasses.replace(SweepGrid.quick(), repeats=1, warmup=0)
    dev = devices.Device.open(devices.choose_roles(devices.list_devices()).main)
    one = run_sweep(scene, dev, grid, ("linear", "dda"))
    opts = farm.FarmOptions(scheduler=cluster.scheduler_address)
    two = farm.sweep_on_cluster(scene, farm.DeviceFlags(), grid, ("linear", "dda"), opts, say=lambda s: None)
    assert len(two) == len(one) == 2 * (1 + len(grid.points("linear")))
    for a, b in zip(one, two):
        assert {k: v for k, v in a.items() if k not in TIMING_KEYS} == \
               {k: v for k, v in b.items() if k not in TIMING_KEYS}
    assert two[0]["meta"]["farm"]["workers"] == 2
    assert two[0]["meta"]["reflective_pixels"] == one[0]["meta"]["reflective_pixels"] > 0


def test_cli_workers_two_writes_the_sequence_and_prints_the_dashboard(tmp_path):
    from ssr_cl.settings import RenderSettings

    out = tmp_path / "cli" / "f.exr"
    proc = _cli("render", str(SCENE), "-o", str(out), "--frames", "4", "--width", "48", "--height", "32",
                "--workers", "2", "-v", timeout=240)
    assert proc.returncode == 0, proc.stderr
    assert "dask: 2 workers at tcp://" in proc.stderr and "dashboard" in proc.stderr
    assert "Traceback" not in proc.stderr
    one = _one_process(_scene(48, 32), RenderSettings(), tmp_path / "one" / "f.exr", 4)
    _same_frames(one, [out.parent / Path(p).name for p in one])


def test_cli_sweep_on_the_cluster_writes_the_same_files(cluster, tmp_path):
    import csv

    from ssr_cl.cli import main

    stem = tmp_path / "sw"
    status = main(["sweep", str(SCENE), "--quick", "--width", "40", "--height", "24", "--repeats", "1",
                   "--methods", "linear", "-o", str(stem), "--scheduler", cluster.scheduler_address])
    assert status == 0
    data = json.loads(stem.with_suffix(".json").read_text())
    with open(stem.with_suffix(".csv"), newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(data["rows"]) == len(rows) == 9 and data["rows"][0]["converged"]
    assert "linear" in data["targets"] and stem.with_suffix(".png").is_file()


def test_without_dask_the_flags_say_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    with pytest.raises(UsageError, match=r"pip install 'ssr-cl\[dask\]'"):
        farm.local_cluster(2)


def test_unreachable_scheduler_is_one_line(tmp_path, monkeypatch):
    monkeypatch.setattr(farm, "CONNECT_TIMEOUT_S", 2.0)
    from ssr_cl.cli import main

    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        status = main(["render", str(SCENE), "-o", str(tmp_path / "f.exr"), "--frames", "3",
                       "--width", "16", "--height", "16", "--scheduler", "tcp://127.0.0.1:9"])
    assert status == 1
    lines = err.getvalue().strip().splitlines()
    assert len(lines) == 1 and "cannot reach the Dask scheduler" in lines[0], err.getvalue()


def test_a_worker_killed_mid_sequence_loses_nothing(tmp_path):
    """Two workers render 24 frames in 2 chunks; when both chunks have written a frame, the
    process of a worker that is running a chunk is killed. Its chunk runs again on a worker
    (skipping the frames already written), every frame equals the one-process run, none is
    replaced after it appeared, one warning line says so; --resume then has nothing to do."""
    from ssr_cl.exr import frame_path
    from ssr_cl.settings import RenderSettings

    scene, n = _scene(96, 64), 24
    settings = RenderSettings(mode="hybrid")
    out = tmp_path / "farm" / "f.exr"
    paths = [Path(frame_path(out, i, n)) for i in range(n)]
    said, box = [], {}
    with farm.local_cluster(2) as cluster, distributed.Client(cluster) as client:
        opts = farm.FarmOptions(scheduler=cluster.scheduler_address, chunk=12)

        def run():
            try:
                box["written"] = farm.render_sequence(scene, settings, farm.DeviceFlags(), out, n, opts,
                                                      say=said.append)
            except BaseException as error:  # re-raised below
                box["error"] = error

        pids = client.run(os.getpid)
        thread = threading.Thread(target=run, daemon=True)
        thread.start()
        seen: dict[Path, int] = {}
        killed = None
        deadline = time.monotonic() + 180
        while thread.is_alive() and time.monotonic() < deadline:
            for p in paths:
                if p not in seen and p.is_file():
                    seen[p] = p.stat().st_ino
            halves = (any(p in seen for p in paths[:12]), any(p in seen for p in paths[12:]))
            if killed is None and all(halves) and len(seen) < n:
                busy = [w for w, keys in client.processing().items() if keys and w in pids]
                if busy:
                    killed = busy[0]
                    os.kill(pids[killed], signal.SIGKILL)
            time.sleep(0.005)
        thread.join(timeout=5)
        assert not thread.is_alive(), "the farm run did not finish in time"
    if "error" in box:
        raise box["error"]
    assert killed is not None, "no worker was running a chunk when both chunks had written a frame"
    for p in paths:
        assert p.is_file(), f"{p.name} missing"
        if p in seen:
            assert p.stat().st_ino == seen[p], f"{p.name} was written again"
    warnings = [s for s in said if s.startswith("warning:")]
    assert len(warnings) == 1 and "lost" in warnings[0], said
    one = _one_process(scene, settings, tmp_path / "one" / "f.exr", n)
    _same_frames(one, paths)
    # --resume on top: every frame is complete, nothing is rendered or written again
    opts = farm.FarmOptions(workers=2)
    before = [p.stat().st_ino for p in paths]
    assert farm.render_sequence(scene, settings, farm.DeviceFlags(), out, n, opts, resume=True) == []
    assert [p.stat().st_ino for p in paths] == before
