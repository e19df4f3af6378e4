"""Tree quality of the BVH build against a baseline build: SAH cost and G-buffer Mrays/s.

    python -m bench.bvh_quality [--baseline 7f1127c] [--scene scenes/heavy.toml]
                                [--device 0:0] [--rounds 3] [--json OUT]

Builds the scene's BVH with ``ssr_cl.bvh.build_bvh`` and with ``ssr_cl/bvh.py`` at git
revision ``--baseline`` (``bench/bvh_build.py``'s ``load_baseline``), then times our G-buffer
kernel (``bench.gbuffer.bench_device``: median of 5 profiled launches after 2 warm-ups) on
each tree, alternating baseline and ours for ``--rounds`` rounds so that both see the same
load; the figure is the median over rounds. Also: SAH cost (``ssr_cl.bvh.sah_cost``), node
count, depth, whether the two node arrays are byte-identical and whether both trees give every
pixel the same triangle.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.bvh_quality",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default="7f1127c", metavar="REV")
    ap.add_argument("--scene", default=str(ROOT / "scenes" / "heavy.toml"))
    ap.add_argument("--device", default=None, metavar="SPEC", help="default: the first listed")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", metavar="OUT")
    args = ap.parse_args(argv)

    from bench.bvh_build import load_baseline
    from bench.common import host_info, print_table, write_json
    from bench.gbuffer import bench_device
    from ssr_cl.bvh import build_bvh, sah_cost
    from ssr_cl.scene import load_scene

    scene = load_scene(args.scene)
    base = load_baseline(args.baseline)
    builds = {}
    for name, build in (("baseline", base.build_bvh), ("ours", build_bvh)):
        t0 = time.perf_counter()
        bvh = build(scene.triangles)
        builds[name] = {"bvh": bvh, "build_s": time.perf_counter() - t0}
    samples = {k: [] for k in builds}
    prims = {}
    device = None
    for _ in range(args.rounds):
        for name, b in builds.items():
            r = bench_device(args.device, scene, b["bvh"], warmup=2, repeats=5)
            samples[name].append(r["mrays_per_s"])
            prims[name] = r.pop("_prim")
            device = r["device"]
    rows = []
    for name, b in builds.items():
        bvh = b["bvh"]
        rows.append({"build": name, "build_s": b["build_s"], "sah_cost": sah_cost(bvh),
                     "nodes": int(bvh.nodes.shape[0]), "depth": bvh.depth,
                     "gbuffer_mrays_s": statistics.median(samples[name]),
                     "gbuffer_mrays_s_samples": samples[name]})
    same = float((prims["baseline"] == prims["ours"]).mean())
    same_nodes = builds["baseline"]["bvh"].nodes.tobytes() == builds["ours"]["bvh"].nodes.tobytes()
    w, h = scene.camera.width, scene.camera.height
    print(f"{Path(args.scene).name}: {len(scene.triangles):,} triangles, {w}x{h}; device "
          f"{device.get('index')} {device.get('name')} (PoCL {device.get('pocl_version')}); "
          f"baseline = ssr_cl/bvh.py at {args.baseline}; same triangle on {same:.4%} of pixels; "
          f"node arrays {'byte-identical' if same_nodes else 'differ'}")
    print_table(rows, ["build", "build_s", "sah_cost", "nodes", "depth", "gbuffer_mrays_s"])
    if args.json:
        write_json(args.json, {"meta": host_info(), "device": device, "scene": args.scene,
                               "width": w, "height": h, "baseline": args.baseline,
                               "rows": rows, "same_triangle_fraction": same,
                               "nodes_identical": same_nodes, "rounds": args.rounds})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
