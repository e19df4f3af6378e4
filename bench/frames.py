"""Frame period: single against hybrid (lag 0 and lag 1), in three output modes, side by side.

    python -m bench.frames [--scene scenes/mirror_floor.toml] [--width 1280 --height 720]
                           [--frames 30] [--outputs none,beauty,all] [--schedules single,lag0,lag1]
                           [--main-device SPEC] [--ssr-device SPEC] [--device SPEC] [--cpu-split]
                           [--writers N] [--compression NAME] [--half] [--exr-threads N]
                           [--rounds R] [--quick] [--json OUT]

Output modes: ``none`` renders every pass and copy but reads nothing back; ``beauty`` and
``all`` run the output path of ``ssr-cl render --frames`` (``--aov beauty`` / every group):
non-blocking read-back into the ring of pinned host images, the EXR writers (``--writers``,
``--compression``), files into a temporary folder. Each (output, schedule) renders the
scene's camera path; the period is the median time between frames arriving at the renderer's
loop (after the hand-over to the writers, which blocks under back-pressure, so in a steady
state it is the sequence's throughput), the first ``WARMUP`` periods left out; ``total_ms``
is the whole sequence, writers drained, over the frames. ``--rounds R`` repeats every run R
times, interleaved, and reports medians across the rounds (a loaded machine drifts).

The pipelined ideal of a run is max(main stage, SSR stage): each stage is every timed
command of its device, its passes and its halves of the copies (``bench.common.stage_split_ms``:
no read-back, no writing), the median of the frames' sums of the run's own profiling times; the
SSR stage holds its pyramids (``hiz``, ``mips``) and the fills of the SSR outputs, which
figures before 2026-12-21 left out (the ideal was too low by their time). A single run has one
stage, all of its passes. ``over_ideal`` is the
period over that bound. Every run happens in one process, one after another, on the same
machine state.

``host_wait_ms``: the medians of the frames' blocked host time by kind (``executor.HostWaits``:
the record read, copy gates, staging slots, read-back, the report's wait).

``--device SPEC`` puts both roles on one device (two contexts: the GPU alone); JSON keeps the
devices (``bench.common.device_info``), the host and every figure. The two stages then share
one device's time, so a run also reports ``one_device_ms`` = main stage + SSR stage and the
period over it (``over_one_device``): the bound where the device runs one context's commands at
a time (NVIDIA time-slices contexts; a device each of whose kernels fills it can do no better
either), which max() does not see.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

from bench.common import stage_split_ms

WARMUP = 3
MAIN_KEYS = ("gbuffer", "lighting", "pack", "compact", "merge", "download_to_shared", "upload_from_shared")
SSR_KEYS = ("upload_to_ssr", "hiz", "mips", "ssr", "download_from_ssr")  # reported; stages: stage_split_ms
OTHER_KEYS = ("readback", "frame_wall")
OUTPUTS = {"none": (), "beauty": ("beauty",), "all": None}  # --aov groups of each mode
SCHEDULES = {"single": ("single", 0), "lag0": ("hybrid", 0), "lag1": ("hybrid", 1)}


def _median(frames, key):
    values = [f.timings_ms.get(key) for f in frames[WARMUP:]] or [f.timings_ms.get(key) for f in frames]
    values = [v for v in values if v is not None]
    return statistics.median(values) if values else None


def run_schedule(scene, settings, roles, n, folder=None, writers=2, exr_threads=0):
    """One sequence: the period between frame arrivals, the stage times and the ideal."""
    from ssr_cl.frames import FrameWriter, half_images, ring_slots
    from ssr_cl.schedules import make_renderer

    schedule = make_renderer(scene, settings, roles)
    schedule.trace.record = False  # as ssr-cl render without --trace
    writer = None
    if settings.output_groups:
        depth = 1
        schedule.read_into_ring(ring_slots(writers, depth), half_images(settings))
        writer = FrameWriter(settings, roles, None, depth=depth, writers=writers, exr_threads=exr_threads)
    frames, arrivals = [], [time.perf_counter()]
    try:
        for k, frame in schedule.frames(n):
            if writer is not None:
                writer.submit(k, Path(folder) / f"f{k:04d}.exr", frame)
            frames.append(frame)
            arrivals.append(time.perf_counter())
    finally:
        if writer is not None:
            writer.close()
    end = time.perf_counter()
    periods = [(b - a) * 1e3 for a, b in zip(arrivals, arrivals[1:])]
    body = periods[WARMUP:] if len(periods) > WARMUP else periods
    out = {"period_ms": statistics.median(body), "total_ms": (end - arrivals[0]) * 1e3 / n,
           "periods_ms": periods}
    for key in (*MAIN_KEYS, *SSR_KEYS, *OTHER_KEYS):
        value = _median(frames, key)
        if value is not None:
            out[key] = value
    # every pass on the device it ran on (the SSR device's pyramids too), medians of the frames'
    # sums; single: all on main, one after another, no second stage
    stages = [stage_split_ms(f.timings_ms, f.extra.get("placement", {})) for f in frames[WARMUP:] or frames]
    out["main_stage_ms"] = statistics.median(s[0] for s in stages) if stages else 0.0
    out["ssr_stage_ms"] = statistics.median(s[1] for s in stages) if stages else 0.0
    out["ideal_ms"] = max(out["main_stage_ms"], out["ssr_stage_ms"])
    out["over_ideal"] = out["period_ms"] / out["ideal_ms"] if out["ideal_ms"] else None
    if roles.main.index == roles.ssr.index and settings.mode == "hybrid":  # one device, two contexts
        out["one_device_ms"] = out["main_stage_ms"] + out["ssr_stage_ms"]
        out["over_one_device"] = out["period_ms"] / out["one_device_ms"] if out["one_device_ms"] else None
    out["readback_bytes"] = frames[-1].extra.get("readback_bytes", 0) if frames else 0
    # where the host thread was blocked, medians of the frames (executor.HostWaits)
    body_frames = frames[WARMUP:] or frames
    kinds = body_frames[0].extra.get("host_wait_ms", {}) if body_frames else {}
    out["host_wait_ms"] = {k: statistics.median(f.extra["host_wait_ms"][k] for f in body_frames) for k in kinds}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="scenes/mirror_floor.toml")
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--outputs", default=",".join(OUTPUTS), help="comma list of none, beauty, all")
    ap.add_argument("--schedules", default=",".join(SCHEDULES), help="comma list of single, lag0, lag1")
    ap.add_argument("--main-device", "--main", dest="main", help="main device SPEC (default: auto)")
    ap.add_argument("--ssr-device", "--ssr", dest="ssr", help="SSR device SPEC (default: auto)")
    ap.add_argument("--device", help="both roles on this one device SPEC (two contexts)")
    ap.add_argument("--cpu-split", action="store_true")
    ap.add_argument("--writers", type=int, default=None, help="EXR writer threads (default: ssr-cl's)")
    ap.add_argument("--compression", default=None, help="EXR compression (default: ssr-cl's)")
    ap.add_argument("--half", action="store_true", help="EXR colour groups as half (converted on the device)")
    ap.add_argument("--exr-threads", type=int, default=0, help="OpenEXR's thread pool (0: none)")
    ap.add_argument("--rounds", type=int, default=1,
                    help="run every (output, schedule) this many times, interleaved; medians across rounds")
    ap.add_argument("--loads", default="1",
                    help="comma list of light multipliers K (the paper's load knob: every light K "
                         "times at intensity / K, shadows on; bench.hybrid_load.loaded_scene)")
    ap.add_argument("--quick", action="store_true", help="CI: 96x54, 6 frames")
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    if args.quick:
        args.width, args.height, args.frames = 96, 54, 6
    if args.device:
        args.main = args.ssr = args.device
    outputs = [o for o in args.outputs.split(",") if o]
    schedules = [s for s in args.schedules.split(",") if s]
    for name in outputs:
        if name not in OUTPUTS:
            ap.error(f"--outputs: unknown mode {name!r} (choose from {', '.join(OUTPUTS)})")
    for name in schedules:
        if name not in SCHEDULES:
            ap.error(f"--schedules: unknown schedule {name!r} (choose from {', '.join(SCHEDULES)})")

    from ssr_cl import devices

    if args.cpu_split:
        devices.configure_cpu_split()
    from bench.common import device_info, host_info, write_json
    from ssr_cl.cli import DEFAULT_WRITERS
    from ssr_cl.scene import load_scene
    from ssr_cl.settings import RenderSettings

    writers = args.writers or DEFAULT_WRITERS
    compression = args.compression or RenderSettings.compression
    found = devices.list_devices()
    roles = devices.choose_roles(found, args.main, args.ssr)
    from bench.hybrid_load import loaded_scene

    loads = [int(k) for k in args.loads.split(",") if k.strip()]
    if not loads or min(loads) < 1:
        ap.error(f"--loads {args.loads!r}: positive whole numbers")
    base = load_scene(args.scene).with_size(args.width, args.height)
    scenes = {k: base if k == 1 else loaded_scene(base, k) for k in loads}
    scene = base
    print(f"main {roles.main.label}, ssr {roles.ssr.label}; {scene.n_triangles} triangles, "
          f"{args.width}x{args.height}, {args.frames} frames, {writers} writers, {compression}", file=sys.stderr)
    start = time.perf_counter()
    results: dict = {}
    rounds: dict = {}
    with tempfile.TemporaryDirectory(prefix="bench_frames") as folder:
        for _ in range(max(1, args.rounds)):
            for k, scene in scenes.items():
                for output in outputs:
                    for name in schedules:
                        mode, lag = SCHEDULES[name]
                        settings = RenderSettings(mode=mode, lag=lag, aov=OUTPUTS[output], compression=compression,
                                                  half=args.half)
                        key = f"{output} {name}" if len(loads) == 1 else f"K={k} {output} {name}"
                        rounds.setdefault(key, []).append(
                            run_schedule(scene, settings, roles, args.frames, folder, writers, args.exr_threads))
    for key, runs in rounds.items():  # medians across rounds; the ratio of the medians
        r = dict(runs[0])
        for field in [f for f, v in runs[0].items() if isinstance(v, (int, float))
                      and f not in ("over_ideal", "over_one_device")]:
            r[field] = statistics.median(run[field] for run in runs)
        r["over_ideal"] = r["period_ms"] / r["ideal_ms"] if r["ideal_ms"] else None
        if "one_device_ms" in r:
            r["over_one_device"] = r["period_ms"] / r["one_device_ms"] if r["one_device_ms"] else None
        r["rounds_over_ideal"] = [run["over_ideal"] for run in runs]
        r["host_wait_ms"] = {k: statistics.median(run["host_wait_ms"][k] for run in runs)
                             for k in runs[0]["host_wait_ms"]}
        results[key] = r
    info = {}
    for role, dev in (("main", roles.main), ("ssr", roles.ssr)):
        try:
            info[role] = device_info(devices.Device.open(dev))
        except Exception as error:  # a description is not worth failing a run
            info[role] = {"label": dev.label, "error": str(error)}
    summary = {
        "devices": {"main": roles.main.label, "ssr": roles.ssr.label, "reason": roles.reason},
        "device_info": info, "cpu_split": args.cpu_split,
        "scene": args.scene, "size": [args.width, args.height], "frames": args.frames, "warmup": WARMUP,
        "rounds": max(1, args.rounds), "loads": loads, "writers": writers, "compression": compression, "half": args.half, "exr_threads": args.exr_threads,
        "results": results,
        "seconds": time.perf_counter() - start, "host": host_info(),
    }
    one = any("one_device_ms" in r for r in results.values())
    print(f"{'run':<22} {'period':>8} {'total':>8} {'main':>8} {'ssr':>8} {'readback':>9} {'ideal':>8} {'/ideal':>7}"
          + (f" {'/sum':>7}" if one else ""))
    for name, r in results.items():
        print(f"{name:<22} {r['period_ms']:8.2f} {r['total_ms']:8.2f} {r['main_stage_ms']:8.2f} "
              f"{r['ssr_stage_ms']:8.2f} {r.get('readback', 0.0):9.2f} {r['ideal_ms']:8.2f} "
              f"{(r['over_ideal'] or float('nan')):7.3f}"
              + (f" {(r.get('over_one_device') or float('nan')):7.3f}" if one else ""))
    if args.json:
        write_json(args.json, summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
