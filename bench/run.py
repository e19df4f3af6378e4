"""The ssr-cl benchmark suite: one command for every figure of docs/results.md.

    python -m bench.run [--quick] [--json OUT] [--compare OLD.json] [--out docs/]
                        [--only SECTION,...] [--device SPEC|all]

Sections, in this order (``--only`` picks some):

- ``limits``   measured copy, stream and gather bandwidth of each device (bench.limits);
- ``kernels``  every pass kernel and every copy of a frame, median of N after warm-up from
               profiling events, build time apart (bench.kernels), each device;
- ``peers``    the G-buffer against Embree through trimesh (bench.gbuffer's functions) and the
               single-device frame beside the sum of its passes (in ``kernels``);
- ``sweep``    SSR error against run time over RayStepLength / stride, MaxDistance and max
               steps, for each method, against the ray-traced and the converged reference
               (ssr_cl.sweep), per scene;
- ``hybrid``   the paper's experiment, single against pipelined hybrid as the main device's
               load grows, on the split CPU and two PoCL pthread devices (bench.hybrid_load);
- ``lag``      the price of the lag in a moving sequence (bench.lag).

Writes one JSON (``--json``, default ``out/bench/suite.json``; every sample, the machine, the
devices and PoCL versions, the commands), prints a table a section, and with ``--compare
OLD.json`` the ratios new / old of the headline figures. ``--out DIR`` then runs bench.report:
``DIR/results.md`` and the plots in ``DIR/images/``. ``--quick`` is the CI size (160x90
images, tiny grids, few frames; well under 2 minutes); the full suite takes under 15 minutes
on the 2-core machine of docs/results.md.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from bench.common import device_info, host_info, print_table, write_json  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SECTIONS = ("limits", "kernels", "peers", "sweep", "hybrid", "lag")
DEFAULT_JSON = ROOT / "out" / "bench" / "suite.json"


def config(quick: bool) -> dict:
    """Every size of the suite in one place (recorded in the JSON)."""
    if quick:
        return {
            "limits": {"mib": 8, "warmup": 1, "repeats": 3},
            "kernels": {"scene": "scenes/mirror_floor.toml", "width": 160, "height": 90, "warmup": 1,
                        "repeats": 3, "copy_frames": 3},
            "peers": {"scene": "scenes/mirror_floor.toml", "width": 160, "height": 90, "warmup": 1, "repeats": 3},
            "sweep": {"scenes": ["scenes/mirror_floor.toml"], "width": 160, "height": 90, "grid": "quick"},
            "hybrid": {"scene": "scenes/mirror_floor.toml", "width": 160, "height": 90, "loads": [1, 4],
                       "frames": 4, "rounds": 1, "setups": ["split", "pthread2"]},
            "lag": {"scene": "scenes/mirror_floor.toml", "width": 160, "height": 90, "sequences": [6]},
        }
    return {
        "limits": {"mib": 64, "warmup": 2, "repeats": 5},
        "kernels": {"scene": "scenes/mirror_floor.toml", "width": 640, "height": 360, "warmup": 2,
                    "repeats": 5, "copy_frames": 6},
        "peers": {"scene": "scenes/heavy.toml", "width": 1280, "height": 720, "warmup": 2, "repeats": 5},
        "sweep": {"scenes": ["scenes/mirror_floor.toml", "scenes/glossy_corridor.toml"], "width": 480,
                  "height": 270, "grid": "full"},
        "hybrid": {"scene": "scenes/mirror_floor.toml", "width": 640, "height": 360, "loads": [1, 2, 4, 8, 16, 32],
                   "frames": 10, "rounds": 3, "setups": ["split", "pthread2"]},
        "lag": {"scene": "scenes/mirror_floor.toml", "width": 640, "height": 360, "sequences": [10, 30]},
    }


def _say(msg: str) -> None:
    print(f"bench: {msg}", file=sys.stderr, flush=True)


def _devices(spec: str | None):
    from ssr_cl.devices import choose_roles, list_devices, resolve_spec

    from ssr_cl.devices import buildable

    found = list_devices()
    if spec == "all":
        return buildable(found)[0]
    if spec:
        return [resolve_spec(spec, found, "--device")]
    return [choose_roles(found).main]


def section_limits(cfg, infos) -> dict:
    from bench.limits import measure_limits
    from ssr_cl.devices import Device

    return {"devices": [measure_limits(Device.open(i), cfg["mib"], cfg["warmup"], cfg["repeats"]) for i in infos]}


def section_kernels(cfg, infos, limits=None) -> dict:
    from bench.kernels import bench_copies, bench_passes
    from ssr_cl.devices import Device
    from ssr_cl.scene import load_scene

    scene = load_scene(str(ROOT / cfg["scene"])).with_size(cfg["width"], cfg["height"])
    stream = {d["device"]["index"]: d["stream_copy"]["gb_s"] for d in (limits or {}).get("devices", [])}
    out = []
    for info in infos:
        dev = Device.open(info)
        r = bench_passes(dev, scene, cfg["warmup"], cfg["repeats"])
        r["copies"] = bench_copies(info, scene, cfg["copy_frames"])
        s = stream.get(info.index)
        if s:
            r["stream_gb_s"] = s
            for row in r["passes"]:
                row["fraction_of_stream"] = row["gb_s"] / s
            for row in r["copies"]["copies"]:
                row["fraction_of_stream"] = (row["gb_s"] or 0) / s
        out.append(r)
    return {"devices": out}


def section_peers(cfg, infos) -> dict:
    from bench.gbuffer import bench_device
    from ssr_cl.bvh import build_bvh
    from ssr_cl.scene import load_scene

    scene = load_scene(str(ROOT / cfg["scene"])).with_size(cfg["width"], cfg["height"])
    t0 = time.perf_counter()
    bvh = build_bvh(scene.triangles)
    bvh_s = time.perf_counter() - t0
    runs = []
    for info in infos:
        r = bench_device(info.index, scene, bvh, cfg["warmup"], cfg["repeats"])
        runs.append(r)
    embree = None
    try:
        from bench.gbuffer import bench_embree

        embree = bench_embree(scene, cfg["warmup"], cfg["repeats"])
    except ImportError as e:
        embree = {"error": f"Embree not available ({e}); pip install embreex"}
    for r in runs:
        prim = r.pop("_prim", None)
        if embree and "error" not in embree:
            r["ratio_vs_embree_trimesh"] = r["mrays_per_s"] / embree["trimesh_mrays_per_s"]
            r["ratio_vs_embree_direct"] = r["mrays_per_s"] / embree["embreex_direct_mrays_per_s"]
            r["same_triangle_fraction"] = float((prim == embree["_prim"]).mean()) if prim is not None else None
    if embree:
        embree.pop("_prim", None)
    return {"scene": cfg["scene"], "width": cfg["width"], "height": cfg["height"],
            "triangles": int(len(scene.triangles)), "bvh_build_s": bvh_s, "runs": runs, "embree": embree}


def section_sweep(cfg, infos) -> dict:
    from ssr_cl.devices import Device
    from ssr_cl.scene import load_scene
    from ssr_cl.sweep import SweepGrid, run_sweep, target_check

    grid = SweepGrid.quick() if cfg["grid"] == "quick" else SweepGrid()
    dev = Device.open(infos[0])
    out = {}
    for path in cfg["scenes"]:
        scene = load_scene(str(ROOT / path)).with_size(cfg["width"], cfg["height"])
        t0 = time.perf_counter()
        rows = run_sweep(scene, dev, grid, progress=lambda s: _say(f"sweep {Path(path).stem}: {s}"))
        out[Path(path).stem] = {"scene": path, "rows": rows, "targets": target_check(rows),
                                "wall_s": time.perf_counter() - t0}
    return {"device": device_info(dev), "scenes": out}


def section_hybrid(cfg) -> dict:
    from bench.hybrid_load import run

    return run(str(ROOT / cfg["scene"]), cfg["width"], cfg["height"], cfg["loads"], cfg["setups"], cfg["frames"],
               cfg["rounds"], progress=_say)


def section_lag(cfg) -> dict:
    from bench.lag import run

    return run(str(ROOT / cfg["scene"]), cfg["width"], cfg["height"], cfg["sequences"], "split", progress=_say)


# --------------------------------------------------------------------------------------------
# headline figures, tables and --compare


def headline(data: dict) -> dict[str, float]:
    """Flat ``name -> value`` of the figures worth comparing between runs (lower-is-better
    times in ms, higher-is-better rates in GB/s, Mpix/s, speed-ups)."""
    h: dict[str, float] = {}
    s = data.get("sections", {})
    for d in s.get("limits", {}).get("devices", []):
        for k in ("host_to_device", "device_to_host", "stream_copy", "gather_random", "gather_local"):
            h[f"limits {d['device']['index']} {k} GB/s"] = d[k]["gb_s"]
    for d in s.get("kernels", {}).get("devices", []):
        idx = d["device"]["index"]
        for r in d["passes"]:
            h[f"kernel {idx} {r['pass']} ms"] = r["ms"]
        for r in d["copies"]["copies"]:
            h[f"copy {idx} {r['copy']} ms"] = r["ms"]
        h[f"frame {idx} single wall ms"] = d["frame"]["wall_ms"]
    for r in s.get("peers", {}).get("runs", []):
        h[f"peers {r['device']['index']} gbuffer Mrays/s"] = r["mrays_per_s"]
    e = s.get("peers", {}).get("embree") or {}
    if "trimesh_mrays_per_s" in e:
        h["peers embree trimesh Mrays/s"] = e["trimesh_mrays_per_s"]
    for name, sc in s.get("sweep", {}).get("scenes", {}).items():
        for m, t in sc["targets"].items():
            h[f"sweep {name} {m} converged ms"] = t["converged"]["time_ms"]
            h[f"sweep {name} {m} converged rmse"] = t["converged"]["ref_rmse"]
            if t["best_within_tolerance"]:
                h[f"sweep {name} {m} best-within-1% ms"] = t["best_within_tolerance"]["time_ms"]
    for setup, r in s.get("hybrid", {}).get("setups", {}).items():
        for p in r.get("points", []):
            h[f"hybrid {setup} K={p['load']} single ms"] = p["single_ms"]
            h[f"hybrid {setup} K={p['load']} hybrid ms"] = p["hybrid_ms"]
            h[f"hybrid {setup} K={p['load']} speed-up"] = p["speedup"]
    for q in s.get("lag", {}).get("sequences", []):
        h[f"lag {q['frames']} frames rmse"] = q["lag_rmse"]
        h[f"lag {q['frames']} frames lag1 ms"] = q["lag1_ms"]
    return {k: v for k, v in h.items() if isinstance(v, (int, float)) and v is not None}


def compare(new: dict, old: dict, file=None) -> list[dict]:
    a, b = headline(new), headline(old)
    rows = []
    for k in a:
        if k in b and b[k] not in (0, None) and math.isfinite(a[k]) and math.isfinite(b[k]):
            rows.append({"figure": k, "old": b[k], "new": a[k], "new/old": a[k] / b[k]})
    print(f"compare with {old.get('json_path', 'the old run')} ({old.get('host', {}).get('time', '?')}): "
          f"{len(rows)} figures in both", file=file)
    print_table(rows, ["figure", "old", "new", "new/old"], file=file)
    missing = sorted(set(b) - set(a))
    if missing:
        print(f"  {len(missing)} old figures absent now, e.g. {missing[0]}", file=file)
    return rows


def print_suite(data: dict, file=None) -> None:
    s = data["sections"]
    if "limits" in s:
        from bench.limits import rows_of

        for d in s["limits"]["devices"]:
            print(f"\n== limits: {d['device']['index']} {d['device']['name']} (PoCL {d['device']['pocl_version']})",
                  file=file)
            print_table(rows_of(d), ["limit", "ms", "min_ms", "MB", "GB/s"], file=file)
    if "kernels" in s:
        from bench.kernels import print_kernels

        for d in s["kernels"]["devices"]:
            print("\n== kernels", file=file)
            print_kernels(d, file=file)
    if "peers" in s:
        p = s["peers"]
        print(f"\n== peers: G-buffer of {p['scene']} {p['width']}x{p['height']} ({p['triangles']:,} triangles)", file=file)
        rows = [{"who": f"ours {r['device']['index']} {r['device']['name']}", "ms": r["kernel_ms"],
                 "Mrays/s": r["mrays_per_s"], "vs embree": r.get("ratio_vs_embree_trimesh"),
                 "same_tri": r.get("same_triangle_fraction")} for r in p["runs"]]
        e = p.get("embree") or {}
        if "trimesh_ms" in e:
            rows.append({"who": "Embree via trimesh", "ms": e["trimesh_ms"], "Mrays/s": e["trimesh_mrays_per_s"],
                         "vs embree": 1.0})
            rows.append({"who": "Embree (embreex direct)", "ms": e["embreex_direct_ms"],
                         "Mrays/s": e["embreex_direct_mrays_per_s"]})
        elif "error" in e:
            print(f"  {e['error']}", file=file)
        print_table(rows, ["who", "ms", "Mrays/s", "vs embree", "same_tri"], file=file)
    if "sweep" in s:
        from ssr_cl.sweep import print_summary

        for name, sc in s["sweep"]["scenes"].items():
            print(f"\n== sweep: {name} ({len(sc['rows'])} points, {sc['wall_s']:.0f} s)", file=file)
            print_summary(sc["rows"], sc["targets"], file=file)
    if "hybrid" in s:
        from bench.hybrid_load import print_hybrid

        print("\n== hybrid against single as the main device's load grows", file=file)
        print_hybrid(s["hybrid"], file=file)
    if "lag" in s:
        from bench.lag import print_lag

        print("\n== the price of the lag", file=file)
        print_lag(s["lag"], file=file)
    print(f"\nsuite wall time {data['wall_s']['total']:.0f} s: "
          + ", ".join(f"{k} {v:.0f} s" for k, v in data["wall_s"].items() if k != "total"), file=file)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.run", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="CI size: tiny images and grids (< 2 min)")
    ap.add_argument("--json", metavar="OUT", help=f"results JSON (default {DEFAULT_JSON.relative_to(ROOT)})")
    ap.add_argument("--compare", metavar="OLD.json", help="print new/old ratios of the headline figures")
    ap.add_argument("--out", metavar="DIR", help="write DIR/results.md and DIR/images/*.png (bench.report)")
    ap.add_argument("--only", help=f"comma-separated sections of {','.join(SECTIONS)}")
    ap.add_argument("--device", metavar="SPEC",
                    help="device of limits/kernels/peers/sweep: P:D, a name substring, or all "
                         "(default: all for the full suite, the auto main device with --quick)")
    a = ap.parse_args(argv)
    only = SECTIONS if not a.only else tuple(x.strip() for x in a.only.split(","))
    bad = [x for x in only if x not in SECTIONS]
    if bad:
        ap.error(f"--only: unknown section {bad[0]!r} (choose from {', '.join(SECTIONS)})")
    old = None
    if a.compare:
        try:
            old = json.loads(Path(a.compare).read_text(encoding="utf-8"))
            old["json_path"] = a.compare
        except (OSError, ValueError) as e:
            print(f"bench: --compare {a.compare}: {e}", file=sys.stderr)
            return 2
    cfg = config(a.quick)
    spec = a.device or (None if a.quick else "all")
    infos = _devices(spec)
    data = {
        "suite": "ssr-cl bench",
        "quick": a.quick,
        "argv": sys.argv[1:] if argv is None else list(argv),
        "command": "python -m bench.run" + (" --quick" if a.quick else "") + (f" --out {a.out}" if a.out else ""),
        "config": cfg,
        "host": host_info(),
        "devices": [device_info(_open_info(i)) for i in infos],
        "sections": {},
        "wall_s": {},
    }
    t_all = time.perf_counter()
    runners = {
        "limits": lambda: section_limits(cfg["limits"], infos),
        "kernels": lambda: section_kernels(cfg["kernels"], infos, data["sections"].get("limits")),
        "peers": lambda: section_peers(cfg["peers"], infos),
        "sweep": lambda: section_sweep(cfg["sweep"], infos),
        "hybrid": lambda: section_hybrid(cfg["hybrid"]),
        "lag": lambda: section_lag(cfg["lag"]),
    }
    for name in SECTIONS:
        if name not in only:
            continue
        _say(f"{name} ...")
        t0 = time.perf_counter()
        data["sections"][name] = runners[name]()
        data["wall_s"][name] = time.perf_counter() - t0
        _say(f"{name} done in {data['wall_s'][name]:.0f} s")
    data["wall_s"]["total"] = time.perf_counter() - t_all
    path = write_json(a.json or DEFAULT_JSON, data)
    print_suite(data)
    print(f"wrote {path}")
    if old is not None:
        print()
        compare(data, old)
    if a.out:
        from bench.report import write_report

        md = write_report(data, a.out, json_path=path)
        print(f"wrote {md}")
    return 0


def _open_info(info):
    from ssr_cl.devices import Device

    return Device.open(info)


if __name__ == "__main__":
    sys.exit(main())
