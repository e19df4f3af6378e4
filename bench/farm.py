"""Sequence and sweep throughput on Dask (``ssr_cl.farm``): 1 and 2 local workers against one process.

    python -m bench.farm [--scene scenes/mirror_floor.toml] [--width 320 --height 180]
                         [--frames 24] [--mode single] [--sweep-size 160x90] [--rounds 3]
                         [--json OUT]

Per round, side by side in one process: the sequence (``render --frames``, EXRs written) in
one process (``frames.render_to_files``), then on a local cluster of 1 and of 2 workers
(``farm.render_sequence``), then the quick sweep grid the same three ways. The clusters are
started once before the rounds (their start is timed apart) and kept, so a round's time is
what a run costs on a running cluster: scatter, the workers' renderers (devices opened,
programs built from PoCL's kernel cache), the frames and their files. A warm-up round comes
first (fresh workers import ssr_cl, skimage...: ~1.5 s here), kept apart; medians over rounds.

``2x32x24 s``: a 2-frame 32x24 sequence, the cost of a run besides its frames (connect,
scatter, renderers, files). Also measured, as the base of docs/farm.md: the bytes a run scatters (scene + BVH, pickled)
for the scene and for scenes/heavy.toml, and the scheduler's overhead on trivial tasks
(tasks/s on the 2-worker cluster).
"""

from __future__ import annotations

import argparse
import dataclasses
import pickle
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

from bench.common import host_info, print_table, write_json


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _noop(x):
    return x


def scheduler_overhead(client, n: int = 400) -> dict:
    """Trivial tasks through the scheduler: what one task costs when the work is nothing."""
    client.gather(client.map(_noop, range(20), pure=False))  # warm
    t0 = time.perf_counter()
    client.gather(client.map(_noop, range(n), pure=False))
    s = time.perf_counter() - t0
    return {"tasks": n, "seconds": s, "tasks_per_s": n / s, "ms_per_task": 1e3 * s / n}


def payload_bytes(path: str, w: int, h: int) -> dict:
    from ssr_cl.bvh import build_bvh
    from ssr_cl.scene import load_scene

    scene = load_scene(path).with_size(w, h)
    t0 = time.perf_counter()
    bvh = build_bvh(scene.triangles)
    build_s = time.perf_counter() - t0
    return {"scene": path, "triangles": int(scene.n_triangles), "bvh_build_s": build_s,
            "scene_bytes": len(pickle.dumps(scene)), "bvh_bytes": len(pickle.dumps(bvh))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="scenes/mirror_floor.toml")
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=180)
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--mode", default="single", choices=("single", "hybrid"))
    ap.add_argument("--sweep-size", default="160x90")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json")
    args = ap.parse_args(argv)

    from ssr_cl import devices, farm
    from ssr_cl.frames import render_to_files
    from ssr_cl.scene import load_scene
    from ssr_cl.settings import RenderSettings
    from ssr_cl.sweep import SweepGrid, run_sweep

    scene = load_scene(args.scene).with_size(args.width, args.height)
    sw, sh = (int(v) for v in args.sweep_size.lower().split("x"))
    sweep_scene = load_scene(args.scene).with_size(sw, sh)
    grid = SweepGrid.quick()
    methods = ("linear", "dda")
    points = sum(len(grid.points(m)) + 1 for m in methods)
    settings = RenderSettings(mode=args.mode)
    roles = devices.choose_roles(devices.list_devices())
    out = Path(tempfile.mkdtemp(prefix="ssr-cl-bench-farm-"))
    quiet = lambda s: None  # noqa: E731
    clusters, start_s, overhead = {}, {}, None
    seq = {k: [] for k in ("one process", "1 worker", "2 workers")}
    swp = {k: [] for k in seq}
    fixed = {k: [] for k in seq}  # a 2-frame 32x24 sequence: what a run costs besides its frames
    tiny = load_scene(args.scene).with_size(32, 24)
    try:
        for n in (1, 2):
            t0 = time.perf_counter()
            clusters[n] = farm.local_cluster(n)
            start_s[n] = time.perf_counter() - t0
        import distributed

        with distributed.Client(clusters[2]) as client:
            overhead = scheduler_overhead(client)
        for r in range(args.rounds + 1):  # round 0 warms up: fresh workers import ssr_cl then
            print(f"round {r}/{args.rounds}{' (warm-up, not in the medians)' if r == 0 else ''}", file=sys.stderr)
            for name in seq:
                target = out / name.replace(" ", "_") / "f.exr"
                shutil.rmtree(target.parent, ignore_errors=True)
                small = target.with_name("small.exr")
                if name == "one process":
                    fixed[name].append(_timed(lambda: render_to_files(tiny, settings, roles, small, 2)))
                    seq[name].append(_timed(lambda: render_to_files(scene, settings, roles, target, args.frames)))
                    dev = devices.Device.open(roles.main)
                    swp[name].append(_timed(lambda: run_sweep(sweep_scene, dev, grid, methods)))
                else:
                    opts = farm.FarmOptions(scheduler=clusters[int(name[0])].scheduler_address)
                    fixed[name].append(_timed(lambda: farm.render_sequence(
                        tiny, settings, farm.DeviceFlags(), small, 2, opts, say=quiet)))
                    seq[name].append(_timed(lambda: farm.render_sequence(
                        scene, settings, farm.DeviceFlags(), target, args.frames, opts, say=quiet)))
                    swp[name].append(_timed(lambda: farm.sweep_on_cluster(
                        sweep_scene, farm.DeviceFlags(), grid, methods, opts, say=quiet)))
    finally:
        for c in clusters.values():
            c.close()
        shutil.rmtree(out, ignore_errors=True)

    first = {"sequence_s": {k: v.pop(0) for k, v in seq.items()}, "sweep_s": {k: v.pop(0) for k, v in swp.items()},
             "fixed_s": {k: v.pop(0) for k, v in fixed.items()}}
    rows = []
    base_seq, base_swp = statistics.median(seq["one process"]), statistics.median(swp["one process"])
    for name in seq:
        s, p = statistics.median(seq[name]), statistics.median(swp[name])
        rows.append({"run": name, "2x32x24 s": statistics.median(fixed[name]), "sequence s": s, "frames/s": args.frames / s, "vs one": base_seq / s,
                     "sweep s": p, "points/s": points / p, "sweep vs one": base_swp / p})
    print(f"{args.scene} {args.width}x{args.height} {args.mode}, {args.frames} frames; sweep {sw}x{sh} quick grid "
          f"({points} points); median of {args.rounds} rounds; cluster start 1 worker {start_s[1]:.2f} s, "
          f"2 workers {start_s[2]:.2f} s; first run on fresh workers (imports): sequence "
          f"{first['sequence_s']['2 workers']:.2f} s, sweep {first['sweep_s']['2 workers']:.2f} s (2 workers); scheduler {overhead['ms_per_task']:.2f} ms a trivial task")
    print_table(rows, ["run", "2x32x24 s", "sequence s", "frames/s", "vs one", "sweep s", "points/s", "sweep vs one"])
    payloads = [payload_bytes(args.scene, args.width, args.height), payload_bytes("scenes/heavy.toml", 1280, 720)]
    for p in payloads:
        print(f"scatter {p['scene']}: {p['triangles']} triangles, scene {p['scene_bytes'] / 1e6:.2f} MB + "
              f"BVH {p['bvh_bytes'] / 1e6:.2f} MB pickled; BVH build {p['bvh_build_s']:.2f} s")
    if args.json:
        write_json(args.json, {
            "host": host_info(), "args": vars(args), "devices": {"main": roles.main.label},
            "pocl_threads_per_worker": {n: farm.pocl_thread_env(n) for n in (1, 2)},
            "cluster_start_s": start_s, "scheduler_overhead": overhead, "payloads": payloads,
            "sequence_s": seq, "sweep_s": swp, "fixed_s": fixed, "warm_up_round": first, "sweep_points": points, "table": rows,
            "grid": dataclasses.asdict(grid),
        })
    return 0


if __name__ == "__main__":
    sys.exit(main())
