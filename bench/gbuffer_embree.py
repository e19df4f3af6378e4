"""The G-buffer against native Embree 3 on the same primary rays, in alternating rounds.

    python -m bench.gbuffer_embree [--rounds 5] [--device SPEC ...|all] [--width 1280 --height 720]
                                   [--scene scenes/heavy.toml] [--quick] [--json OUT]

Issue 13's peer target: our G-buffer on heavy.toml at >= 0.75x native Embree with Debian's PoCL
and >= 0.5x with PyPI's, on the same cores. Each round runs, one after the other:

- Embree 3 through ``bench/embree_anchor.c`` (``rtcIntersect16`` in 4x4 pixel tiles, 2 threads,
  the median wall time of 5 launches; it returns the triangle index only);
- our ``gbuffer`` kernel on each device (``bench.gbuffer.bench_device``: the median of 7
  profiling-event times after 2 warm-up launches; it writes the whole G-buffer).

A round's ratio is ours / Embree in rays a second, so a shared machine's load changes fall on
both sides of it. The figure is the median of the rounds' ratios. Without Embree (Debian:
``apt-get install libembree-dev``) or a C compiler it prints one line saying which and exits 0.
``--quick`` (CI): 256x144, 1 round.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_SCENE = ROOT / "scenes" / "heavy.toml"
JSON_NAME = "gbuffer_embree.json"
#: (substring of the PoCL platform version, target ratio): Debian's build and PyPI's
TARGETS = (("debian", 0.75), ("", 0.5))


def target_for(platform_version: str) -> float:
    v = platform_version.lower()
    return next(t for key, t in TARGETS if key in v)


def run(scene_path: str, width: int, height: int, specs: list[str], rounds: int) -> dict:
    from bench.common import host_info
    from bench.embree_anchor import compile_driver, embree_rays, primary_rays, write_soup
    from bench.gbuffer import _load, bench_device

    scene, bvh, _ = _load(scene_path, width, height)
    tris = scene.triangles.astype("float32")
    out = {"scene": str(scene_path), "width": width, "height": height, "triangles": int(tris.shape[0]),
           "rounds": rounds, "embree_mrays_s": [], "devices": {}}
    with tempfile.TemporaryDirectory(prefix="gbuffer_embree.") as tmp:
        exe = compile_driver(tmp)  # Unavailable: the caller says so
        soup = write_soup(tmp, "scene", tris)
        dirs, origin = primary_rays(scene.camera, width, height)
        for _ in range(rounds):
            e = embree_rays(exe, soup, int(tris.shape[0]), dirs, origin, 2, 5, tmp)["mrays_s"]
            out["embree_mrays_s"].append(e)
            for spec in specs:
                r = bench_device(spec, scene, bvh, warmup=2, repeats=7)
                d = out["devices"].setdefault(spec, {"device": r["device"], "mrays_s": [], "ratios": []})
                d["mrays_s"].append(r["mrays_per_s"])
                d["ratios"].append(r["mrays_per_s"] / e)
    for spec, d in out["devices"].items():
        d["ratio"] = statistics.median(d["ratios"])
        d["target"] = target_for(d["device"].get("platform_version", ""))
        d["met"] = d["ratio"] >= d["target"]
    out["host"] = host_info()
    return out


def rows(res: dict) -> list[dict]:
    out = []
    for spec, d in res["devices"].items():
        out.append({"device": f"{spec} {d['device'].get('name', '')}",
                    "pocl": d["device"].get("platform_version", "").split("  ")[0],
                    "ours Mrays/s": statistics.median(d["mrays_s"]),
                    "Embree Mrays/s": statistics.median(res["embree_mrays_s"]),
                    "rounds' ratios": " ".join(f"{x:.2f}" for x in d["ratios"]),
                    "ratio (median)": d["ratio"], "target": d["target"], "met": "yes" if d["met"] else "no"})
    return out


COLUMNS = ("device", "pocl", "ours Mrays/s", "Embree Mrays/s", "rounds' ratios", "ratio (median)", "target", "met")


def report_section(out_dir) -> list[str]:
    """The "G-buffer against native Embree" section of docs/results.md from ``gbuffer_embree.json``
    beside the page (``python -m bench.gbuffer_embree --json docs/gbuffer_embree.json``)."""
    import json

    path = Path(out_dir) / JSON_NAME
    if not path.is_file():
        return []
    res = json.loads(path.read_text(encoding="utf-8"))
    host = res.get("host", {})
    load = ", ".join(f"{x:.2f}" for x in host.get("load_average") or [])

    def cell(v):
        return f"{v:.3g}" if isinstance(v, float) else str(v)

    md = ["## The G-buffer against native Embree 3 (issue 13)", "",
          f"`python -m bench.gbuffer_embree --rounds {res['rounds']} --json docs/{JSON_NAME}`, finished at {host.get('time', '?')} on "
          f"{host.get('cpu', '?')} ({host.get('cpu_count', '?')} logical cores; load average {load} at the end). "
          f"{Path(res['scene']).name} ({res['triangles']:,} triangles) at {res['width']}x{res['height']}, "
          f"{res['rounds']} rounds, each Embree 3 (`rtcIntersect16`, 4x4 tiles, 2 threads, median of 5, "
          "the triangle index only) and then our `gbuffer` kernel on each device (median of 7 profiling "
          "times, the whole G-buffer written); the ratio is ours / Embree in rays a second within a round, "
          "and the figure the median of the rounds' ratios.", "",
          "| " + " | ".join(COLUMNS) + " |", "| " + " | ".join("---" for _ in COLUMNS) + " |"]
    md += ["| " + " | ".join(cell(r[c]) for c in COLUMNS) + " |" for r in rows(res)]
    return md + [""]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.gbuffer_embree", description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(DEFAULT_SCENE))
    ap.add_argument("--width", type=int)
    ap.add_argument("--height", type=int)
    ap.add_argument("--device", action="append", metavar="SPEC",
                    help="P:D or 'all' (default: every device listed)")
    ap.add_argument("--rounds", type=int)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", metavar="OUT")
    a = ap.parse_args(argv)
    from bench.common import all_device_specs, print_table, write_json
    from bench.embree_anchor import Unavailable

    width, height = a.width or (256 if a.quick else 1280), a.height or (144 if a.quick else 720)
    rounds = a.rounds or (1 if a.quick else 5)
    specs = all_device_specs() if not a.device or a.device == ["all"] else a.device
    try:
        res = run(a.scene, width, height, specs, rounds)
    except Unavailable as e:
        print(f"gbuffer_embree: skipped: {e}")
        return 0
    print_table(rows(res), COLUMNS)
    if a.json:
        write_json(a.json, res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
