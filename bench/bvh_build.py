"""BVH build benchmark: median of N builds per scene, optionally beside a baseline and Embree.

Scenes: trimesh icosphere(subdivisions=7) (327,680 triangles), a 1M-triangle soup of small
random triangles in the unit cube, a ~1M-triangle height-field mesh, ``soup<N>[k|m]`` and
``grid<N>[k|m]`` (those two kinds at ~N triangles, e.g. ``grid5m``) and ``heavy``
(``scenes/heavy.toml``'s triangles).

    python bench/bvh_build.py [--repeats 3] [--json OUT] [--scenes icosphere7,soup1m,grid1m]
                              [--baseline REV] [--embree]

``--baseline REV`` also times ``ssr_cl/bvh.py`` as it was at git revision ``REV`` (loaded from
``git show``; e.g. ``7f1127c``, the numpy level-by-level build), in the same process, build for
build beside ours (``--baseline-repeats`` builds of it a scene). ``--embree`` adds Embree 3's ``rtcCommitScene`` (MEDIUM and HIGH quality,
1 and 2 threads; ``bench/embree_anchor.py``) on the same triangles. Every result has the SAH
cost (``ssr_cl.bvh.sah_cost``); with 2+ scenes the table ends with the growth exponent ``p``
of a least-squares fit ``time ~ T^p`` over them.
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import tempfile
import os
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from ssr_cl.bvh import build_bvh, sah_cost  # noqa: E402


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
    """Triangles of a scene name: one of ``SCENES``, ``soup<N>[k|m]`` (a soup of N small
    random triangles of the same kind as ``soup1m``, e.g. ``soup300k``, ``soup5m``) or
    ``grid<N>[k|m]`` (the height field of ``grid1m`` with ~N triangles)."""
    if name in SCENES:
        return SCENES[name]()
    for prefix in ("soup", "grid"):
        if name.startswith(prefix):
            num = name[4:].lower()
            mult = {"k": 1_000, "m": 1_000_000}.get(num[-1:], 1)
            num = num[:-1] if mult != 1 else num
            if num.isdigit() and int(num) > 0:
                n = int(num) * mult
                return soup1m(n) if prefix == "soup" else grid1m(int(round((n / 2) ** 0.5)) + 1)
    raise SystemExit(f"bvh_build: unknown scene {name!r} "
                     f"(one of {', '.join(SCENES)}, soup<N>[k|m], grid<N>[k|m])")


def load_baseline(rev: str):
    """``ssr_cl/bvh.py`` at git revision ``rev`` as a module of its own."""
    root = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
    try:
        src = subprocess.run(["git", "-C", root, "show", f"{rev}:ssr_cl/bvh.py"],
                             capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError) as e:
        raise SystemExit(f"bvh_build: cannot read ssr_cl/bvh.py at {rev!r}: {e}")
    tmp = tempfile.NamedTemporaryFile("w", suffix=".py", prefix="bvh_baseline_", delete=False)
    with tmp:
        tmp.write(src)
    spec = importlib.util.spec_from_file_location(f"bvh_baseline_{rev}", tmp.name)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    os.unlink(tmp.name)
    return mod


def _time_builds(build, tris, repeats, **kw):
    """Median wall seconds, every wall time, median process CPU seconds, the last BVH."""
    times, cpu = [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        bvh = build(tris, **kw)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(times), times, statistics.median(cpu), bvh


def growth_exponent(sizes, seconds) -> float:
    """Least-squares slope of log(seconds) against log(sizes)."""
    return float(np.polyfit(np.log(sizes), np.log(seconds), 1)[0])


def _triangles(name):
    if name == "heavy":
        from ssr_cl.scene import load_scene

        root = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
        return load_scene(os.path.join(root, "scenes", "heavy.toml")).triangles.astype(np.float32)
    return make_scene(name)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", metavar="OUT", help="write results as JSON")
    ap.add_argument("--scenes", default=",".join(SCENES))
    ap.add_argument("--max-leaf-size", type=int, default=4)
    ap.add_argument("--bins", type=int, default=16)
    ap.add_argument("--baseline", metavar="REV", help="also time ssr_cl/bvh.py at git REV")
    ap.add_argument("--baseline-repeats", type=int, default=None, metavar="N",
                    help="builds of the baseline a scene (default --repeats; it is the slow one)")
    ap.add_argument("--embree", action="store_true", help="also time Embree 3 (bench/embree_anchor)")
    args = ap.parse_args(argv)
    base = load_baseline(args.baseline) if args.baseline else None
    kw = {"max_leaf_size": args.max_leaf_size, "bins": args.bins}
    build_bvh(make_scene("soup1000"), **kw)  # load the compiled builder before timing

    embree_exe = None
    tmpdir = tempfile.TemporaryDirectory(prefix="bvh_build.")
    if args.embree:
        from bench.embree_anchor import Unavailable, compile_driver

        try:
            embree_exe = compile_driver(tmpdir.name)
        except Unavailable as e:
            print(f"bvh_build: Embree skipped: {e}")

    results = []
    for name in args.scenes.split(","):
        tris = _triangles(name)
        T = int(tris.shape[0])
        med, times, cpu, bvh = _time_builds(build_bvh, tris, args.repeats, **kw)
        r = {
            "scene": name,
            "triangles": T,
            "median_s": med,
            "times_s": times,
            "cpu_s": cpu,
            "sah_cost": sah_cost(bvh),
            "nodes": bvh.node_count,
            "depth": bvh.depth,
            "leaves": bvh.leaf_count,
            "leaf_size_mean": bvh.leaf_size_mean,
            "leaf_size_max": bvh.leaf_size_max,
            "triangle_visits": bvh.triangle_visits,
        }
        if base is not None:
            bmed, btimes, bcpu, bb = _time_builds(base.build_bvh, tris,
                                                  args.baseline_repeats or args.repeats, **kw)
            r.update(baseline_s=bmed, baseline_times_s=btimes, baseline_cpu_s=bcpu,
                     baseline_sah_cost=sah_cost(bb),
                     baseline_nodes=int(bb.nodes.shape[0]))
        if embree_exe:
            from bench.embree_anchor import embree_build, write_soup

            soup = write_soup(tmpdir.name, name, tris)
            for q in ("medium", "high"):
                for th in (1, 2):
                    e = embree_build(embree_exe, soup, T, q, th, args.repeats)
                    r[f"embree_{q}_{th}t_s"] = e["median_s"]
                    r[f"embree_{q}_{th}t_cpu"] = e["cpu_s"]
            os.unlink(soup)
            r["ours_over_embree_medium_2t"] = med / r["embree_medium_2t_s"]
        results.append(r)
        line = (f"{name:12s} {T:>9,d} tris  ours {med:.3f} s (cpu {cpu:.3f})  SAH {r['sah_cost']:.2f}  "
                f"nodes {r['nodes']:,d}  depth {r['depth']}  leaf mean {r['leaf_size_mean']:.2f}")
        if base is not None:
            line += f"  | baseline {r['baseline_s']:.3f} s (cpu {bcpu:.3f})  SAH {r['baseline_sah_cost']:.2f}"
        if embree_exe:
            line += ("  | Embree medium 1t/2t {embree_medium_1t_s:.3f}/{embree_medium_2t_s:.3f} s"
                     " (cpu {embree_medium_1t_cpu:.3f}/{embree_medium_2t_cpu:.3f})"
                     "  high 1t/2t {embree_high_1t_s:.3f}/{embree_high_2t_s:.3f} s"
                     " (cpu {embree_high_1t_cpu:.3f}/{embree_high_2t_cpu:.3f})").format(**r)
        print(line, flush=True)
    tmpdir.cleanup()

    fits = {}
    if len(results) >= 2:
        sizes = [r["triangles"] for r in results]
        keys = ["median_s"] + (["baseline_s"] if base is not None else [])
        keys += ["cpu_s"] + (["baseline_cpu_s"] if base is not None else [])
        keys += [k for k in results[0] if k.startswith("embree_") and k.endswith(("_s", "_cpu"))]
        fits = {k: growth_exponent(sizes, [r[k] for r in results]) for k in keys}
        print("growth exponent p (time ~ T^p): " + ", ".join(f"{k} {v:.2f}" for k, v in fits.items()))
    if args.json:
        from bench.common import host_info, write_json

        meta = {
            **host_info(),
            "numpy": np.__version__,
            "max_leaf_size": args.max_leaf_size,
            "bins": args.bins,
            "repeats": args.repeats,
            "baseline": args.baseline,
            "baseline_repeats": args.baseline_repeats or args.repeats,
            "scenes": args.scenes,
            "embree": bool(args.embree),
        }
        write_json(args.json, {"meta": meta, "results": results, "growth_exponent": fits})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
