"""Whole-frame times: single against hybrid (lag 0 and lag 1) on chosen devices, side by side.

    python -m bench.frames [--scene scenes/mirror_floor.toml] [--width 1280 --height 720]
                           [--frames 30] [--main SPEC] [--ssr SPEC] [--cpu-split] [--json OUT]

Each schedule renders the scene's camera path; the first frames (warm-up: kernel JIT, page
faults) are left out and the median period between frames of the rest is reported, with the stage times that the
pipelined bound is made of: main stage (passes + its copies) and SSR stage (upload + SSR +
download). ``ideal`` is max(main stage, SSR stage); the hybrid's lag-1 frame time is compared
with it. The schedules run one after another in one process, so their ratio is measured side
by side on the same machine state.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

WARMUP = 3
MAIN_KEYS = ("gbuffer", "lighting", "pack", "compact", "merge", "readback", "download_to_shared",
             "upload_from_shared")
SSR_KEYS = ("upload_to_ssr", "ssr", "download_from_ssr")


def _median(frames, key):
    values = [f.timings_ms.get(key) for f in frames[WARMUP:]]
    values = [v for v in values if v is not None]
    return statistics.median(values) if values else None


def run_schedule(make, n):
    """Frame time is the period between frames arriving (a pipelined schedule returns a frame
    while the second device still works on the next reflection, so a frame's own wall time
    would leave that out)."""
    schedule = make()
    frames, arrivals = [], [time.perf_counter()]
    for _, frame in schedule.frames(n):
        frames.append(frame)
        arrivals.append(time.perf_counter())
    periods = [(b - a) * 1e3 for a, b in zip(arrivals, arrivals[1:])]
    body = periods[WARMUP:] if len(periods) > WARMUP else periods
    out = {"frame_ms": statistics.median(body)}
    for key in set(MAIN_KEYS) | set(SSR_KEYS):
        value = _median(frames, key)
        if value is not None:
            out[key] = value
    out["main_stage_ms"] = sum(out.get(k, 0.0) for k in MAIN_KEYS)
    out["ssr_stage_ms"] = sum(out.get(k, 0.0) for k in SSR_KEYS)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="scenes/mirror_floor.toml")
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--main", help="main device SPEC (default: auto)")
    ap.add_argument("--ssr", help="SSR device SPEC (default: auto)")
    ap.add_argument("--cpu-split", action="store_true")
    ap.add_argument("--json")
    args = ap.parse_args(argv)

    from ssr_cl import devices

    if args.cpu_split:
        devices.configure_cpu_split()
    from ssr_cl.pipeline import HybridSchedule, SingleSchedule
    from ssr_cl.scene import load_scene
    from ssr_cl.settings import RenderSettings

    found = devices.list_devices()
    roles = devices.choose_roles(found, args.main, args.ssr)
    scene = load_scene(args.scene).with_size(args.width, args.height)
    print(f"main {roles.main.label}, ssr {roles.ssr.label}; {scene.n_triangles} triangles, "
          f"{args.width}x{args.height}, {args.frames} frames", file=sys.stderr)
    start = time.perf_counter()
    results = {
        "single": run_schedule(lambda: SingleSchedule(scene, RenderSettings(), roles), args.frames),
        "hybrid_lag0": run_schedule(lambda: HybridSchedule(scene, RenderSettings(mode="hybrid", lag=0), roles), args.frames),
        "hybrid_lag1": run_schedule(lambda: HybridSchedule(scene, RenderSettings(mode="hybrid", lag=1), roles), args.frames),
    }
    lag1 = results["hybrid_lag1"]
    ideal = max(lag1["main_stage_ms"], lag1["ssr_stage_ms"])
    summary = {
        "devices": {"main": roles.main.label, "ssr": roles.ssr.label, "reason": roles.reason},
        "scene": args.scene, "size": [args.width, args.height], "frames": args.frames, "warmup": WARMUP,
        "results": results,
        "ideal_pipelined_ms": ideal,
        "lag1_over_ideal": lag1["frame_ms"] / ideal if ideal else None,
        "speedup_lag1_vs_single": results["single"]["frame_ms"] / lag1["frame_ms"],
        "ideal_speedup": results["single"]["frame_ms"] / ideal if ideal else None,
        "seconds": time.perf_counter() - start,
    }
    print(f"{'schedule':<12} {'frame ms':>9} {'main stage':>11} {'ssr stage':>10}")
    for name, r in results.items():
        print(f"{name:<12} {r['frame_ms']:9.2f} {r['main_stage_ms']:11.2f} {r['ssr_stage_ms']:10.2f}")
    print(f"ideal pipelined max(main, ssr stage) = {ideal:.2f} ms; lag 1 / ideal = {summary['lag1_over_ideal']:.3f}; "
          f"speed-up over single {summary['speedup_lag1_vs_single']:.3f} (ideal {summary['ideal_speedup']:.3f})")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(summary, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
