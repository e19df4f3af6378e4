"""BVH build benchmark: median of N builds per scene.

Scenes: trimesh icosphere(subdivisions=7) (327,680 triangles), a 1M-triangle soup of small
random triangles in the unit cube, and a ~1M-triangle height-field mesh.

    python bench/bvh_build.py [--repeats 3] [--json OUT] [--scenes icosphere7,soup1m,grid1m]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from ssr_cl.bvh import build_bvh  # noqa: E402


def icosphere7() -> np.ndarray:
    import trimesh

    return trimesh.creation.icosphere(subdivisions=7).triangles.astype(np.float32)


def soup1m(n: int = 1_000_000) -> np.ndarray:
    rng = np.random.default_rng(1)
    c = rng.random((n, 1, 3), dtype=np.float32)
    return c + rng.normal(0.0, 0.003, (n, 3, 3)).astype(np.float32)


def grid1m(side: int = 708) -> np.ndarray:
    x, y = np.meshgrid(np.linspace(0, 1, side), np.linspace(0, 1, side))
    z = 0.05 * np.sin(20 * x) * np.cos(15 * y)
    v = np.stack([x, y, z], -1).reshape(-1, 3).astype(np.float32)
    i = np.arange(side * side).reshape(side, side)
    a, b, c, d = (i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel())
    faces = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    return v[faces]


SCENES = {"icosphere7": icosphere7, "soup1m": soup1m, "grid1m": grid1m}


def make_scene(name: str) -> np.ndarray:
    """Triangles of a scene name: one of ``SCENES``, or ``soup<N>[k|m]`` (a soup of N small
    random triangles of the same kind as ``soup1m``, e.g. ``soup300k``, ``soup5m``)."""
    if name in SCENES:
        return SCENES[name]()
    if name.startswith("soup"):
        num = name[4:].lower()
        mult = {"k": 1_000, "m": 1_000_000}.get(num[-1:], 1)
        num = num[:-1] if mult != 1 else num
        if num.isdigit() and int(num) > 0:
            return soup1m(int(num) * mult)
    raise SystemExit(f"bvh_build: unknown scene {name!r} (one of {', '.join(SCENES)}, soup<N>[k|m])")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", metavar="OUT", help="write results as JSON")
    ap.add_argument("--scenes", default=",".join(SCENES))
    ap.add_argument("--max-leaf-size", type=int, default=4)
    ap.add_argument("--bins", type=int, default=16)
    args = ap.parse_args(argv)

    results = []
    for name in args.scenes.split(","):
        tris = make_scene(name)
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            bvh = build_bvh(tris, max_leaf_size=args.max_leaf_size, bins=args.bins)
            times.append(time.perf_counter() - t0)
        r = {
            "scene": name,
            "triangles": int(tris.shape[0]),
            "median_s": statistics.median(times),
            "times_s": times,
            "nodes": bvh.node_count,
            "depth": bvh.depth,
            "leaves": bvh.leaf_count,
            "leaf_size_mean": bvh.leaf_size_mean,
            "leaf_size_max": bvh.leaf_size_max,
        }
        results.append(r)
        print(
            f"{name:12s} {r['triangles']:>9,d} tris  median {r['median_s']:.3f} s "
            f"(of {args.repeats})  nodes {r['nodes']:,d}  depth {r['depth']}  "
            f"leaf mean {r['leaf_size_mean']:.2f} max {r['leaf_size_max']}",
            flush=True,
        )
    if args.json:
        meta = {
            "python": platform.python_version(),
            "numpy": np.__version__,
            "cpus": os.cpu_count(),
            "max_leaf_size": args.max_leaf_size,
            "bins": args.bins,
        }
        with open(args.json, "w") as f:
            json.dump({"meta": meta, "results": results}, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
