"""The whole frame against issue 13's budget: one device, every pass at the defaults.

    python -m bench.frame_budget [--quick] [--json OUT] [--scene S] [--width 1280 --height 720]
                                 [--device SPEC ...|all] [--frames 10] [--rounds 3] [--before REV]

Each device renders the scene (default mirror_floor at 1280x720) with ``SingleDeviceRenderer``
and ``RenderSettings()``: what ``ssr-cl render`` runs on one device (hiz, re-shading, the cone,
compaction), no file written. A run renders 2 warm-up frames and then ``frames`` timed ones in
a process of its own; per pass, the median over the run's frames of its kernels' time from
profiling events (a pass of several kernels, the pyramids, counts all of them), and the median
of the frames' sums of passes. ``rounds`` runs of each revision, interleaved in ABBA order
(after, before, before, after, ...): the machine is shared, so the figures are medians over
the rounds of the runs' medians, and the comparison is side by side.

``--before REV`` (default: none) runs the same measurement with the ``ssr_cl`` and ``kernels``
of git revision REV (``git archive`` into a temporary folder, first on ``PYTHONPATH``), so
that a change's effect on the whole frame is measured against its base in one run.

The budget (issue 13): gbuffer <= 12 ms, lighting <= 12, pack + compact <= 4, SSR (its pyramids
and the march) <= 25, merge <= 3, the frame's passes <= 66 (15 frames/s). Where the frame packs
in the lighting pass's tail (``RenderSettings.fuse_pack``, the default), the pack's work is in
the lighting row and "pack + compact" is the compaction alone; the report says so. The read-back of the
output images is reported beside them, not in the budget. ``--quick`` is for CI: 160x90,
2 frames, 1 round.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from pathlib import Path

from bench.common import archive_revision, run_in_tree, without_editable_finders

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_SCENE = ROOT / "scenes" / "mirror_floor.toml"
WARMUP = 2

#: (group, the passes it sums, budget ms): issue 13's budget for 1280x720 on one PoCL device
BUDGET = (
    ("gbuffer", ("gbuffer",), 12.0),
    ("lighting", ("lighting",), 12.0),
    ("pack + compact", ("pack", "compact"), 4.0),
    ("SSR", ("hiz", "mips", "ssr"), 25.0),
    ("merge", ("merge",), 3.0),
)
FRAME_BUDGET_MS = 66.0
NOT_PASSES = ("readback", "frame_wall", "total")


def measure(scene_path: str, width: int, height: int, spec: str | None, frames: int) -> dict:
    """One run in this process: the frames' pass times (ms) on device ``spec``."""
    import ssr_cl
    import ssr_cl.programs
    from ssr_cl.devices import Device
    from ssr_cl.renderer import SingleDeviceRenderer
    from ssr_cl.scene import load_scene
    from ssr_cl.settings import RenderSettings

    from bench.common import pick_device

    info = pick_device(spec)
    scene = load_scene(scene_path).with_size(width, height)
    renderer = SingleDeviceRenderer(Device.open(info), scene, RenderSettings())
    rows = []
    for k in range(WARMUP + frames):
        timings = renderer.render().timings_ms
        if k >= WARMUP:
            rows.append({n: float(v) for n, v in timings.items() if isinstance(v, (int, float))})
    return {"device": info.index, "device_name": info.name,
            "platform_version": info.platform_version.split("  ")[0].strip(),
            "ssr_cl": str(Path(ssr_cl.__file__).resolve().parent),
            "kernels": str(Path(str(ssr_cl.programs.kernel_dir())).resolve()), "frames": rows}


def summarise(run: dict) -> dict:
    """Per pass and per budget group, the median over the run's frames; the frame's passes."""
    frames = run["frames"]
    names = sorted({n for f in frames for n in f})
    med = {n: statistics.median(f.get(n, 0.0) for f in frames) for n in names}
    passes = [n for n in names if n not in NOT_PASSES]
    out = {"passes": {n: med[n] for n in passes}, "readback": med.get("readback"),
           "frame_wall": med.get("frame_wall"),
           "frame_passes": statistics.median(sum(f.get(n, 0.0) for n in passes) for f in frames)}
    out["groups"] = {g: statistics.median(sum(f.get(n, 0.0) for n in members) for f in frames)
                     for g, members, _ in BUDGET}
    return out


def _run_worker(path: Path, args: list[str], timeout: float) -> dict:
    """One run in a subprocess whose ``ssr_cl`` and ``kernels`` are the ones under ``path``."""
    return run_in_tree(Path(__file__), path, args, timeout)


def run(scene: str, width: int, height: int, specs: list[str], frames: int, rounds: int,
        before: str | None, timeout: float = 600.0) -> dict:
    sides = {"after": ROOT}
    tmp = None
    if before:
        tmp = tempfile.TemporaryDirectory(prefix="frame_budget_")
        sides["before"] = archive_revision(before, Path(tmp.name))
    try:
        devices = []
        for spec in specs:
            runs = {side: [] for side in sides}
            for k in range(rounds):  # ABBA: neither side always runs first
                for side, path in (list(sides.items()) if k % 2 == 0 else list(sides.items())[::-1]):
                    runs[side].append(_run_worker(path, ["--scene", str(Path(scene).resolve()), "--width",
                                                         str(width), "--height", str(height), "--device", spec,
                                                         "--frames", str(frames)], timeout))
            devices.append({"spec": spec, "device": runs["after"][0]["device_name"],
                            "platform_version": runs["after"][0]["platform_version"],
                            **{side: _rounds([summarise(r) for r in rs]) for side, rs in runs.items()},
                            "ssr_cl": {side: rs[0]["ssr_cl"] for side, rs in runs.items()},
                            "kernels": {side: rs[0]["kernels"] for side, rs in runs.items()}})
    finally:
        if tmp is not None:
            tmp.cleanup()
    return {"scene": str(scene), "width": width, "height": height, "frames": frames, "rounds": rounds,
            "before": before, "budget": [{"group": g, "passes": list(m), "ms": b} for g, m, b in BUDGET],
            "frame_budget_ms": FRAME_BUDGET_MS, "devices": devices}


def _rounds(summaries: list[dict]) -> dict:
    """The median over rounds of each figure of ``summarise``; the rounds themselves beside."""
    def med(get):
        vals = [v for v in (get(s) for s in summaries) if v is not None]
        return statistics.median(vals) if vals else None

    names = sorted({n for s in summaries for n in s["passes"]})
    return {"passes": {n: med(lambda s, n=n: s["passes"].get(n)) for n in names},
            "groups": {g: med(lambda s, g=g: s["groups"][g]) for g, _, _ in BUDGET},
            "frame_passes": med(lambda s: s["frame_passes"]),
            "frame_passes_rounds": [s["frame_passes"] for s in summaries],
            "readback": med(lambda s: s["readback"]), "frame_wall": med(lambda s: s["frame_wall"])}


def rows(device: dict) -> list[dict]:
    """The budget table of one device: a row a group, and the frame."""
    out = []
    for g, _, budget in BUDGET:
        out.append(_row(g, budget, device["after"]["groups"][g], (device.get("before") or {}).get("groups", {}).get(g)))
    out.append(_row("frame (passes)", FRAME_BUDGET_MS, device["after"]["frame_passes"],
                    (device.get("before") or {}).get("frame_passes")))
    return out


def _row(group, budget, after, before) -> dict:
    return {"group": group, "budget_ms": budget, "before_ms": before, "ms": after,
            "after_over_before": after / before if before else None, "met": after <= budget}


def _f(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"


def table_md(device: dict, with_before: bool) -> list[str]:
    cols = [("group", "group"), ("budget_ms", "budget ms")]
    cols += [("before_ms", "before ms"), ("ms", "now ms"), ("after_over_before", "now / before")] if with_before \
        else [("ms", "ms")]
    cols += [("met", "met")]
    md = ["| " + " | ".join(h for _, h in cols) + " |", "| " + " | ".join("---" for _ in cols) + " |"]
    for r in rows(device):
        md.append("| " + " | ".join(r["group"] if k == "group" else _f(r[k]) for k, _ in cols) + " |")
    return md


def print_results(res: dict) -> None:
    for d in res["devices"]:
        print(f"\n{d['spec']} {d['device']} ({d['platform_version']}), {Path(res['scene']).name} "
              f"{res['width']}x{res['height']}, {res['frames']} frames x {res['rounds']} rounds")
        print("\n".join(table_md(d, res["before"] is not None)))
        if "pack" not in d["after"]["passes"]:
            print("(the pack runs in lighting's tail: its work is in the lighting row)")
        passes = d["after"]["passes"]
        print("passes now: " + ", ".join(f"{n} {_f(v)}" for n, v in passes.items())
              + f"; read-back {_f(d['after']['readback'])} ms (not in the budget)")


def report_section(out_dir) -> list[str]:
    """The "The frame against its budget" section of docs/results.md from ``frame_budget.json``
    beside the page (``python -m bench.frame_budget --before REV --json docs/frame_budget.json``)."""
    path = Path(out_dir) / "frame_budget.json"
    if not path.is_file():
        return []
    data = json.loads(path.read_text(encoding="utf-8"))
    host = data.get("host", {})
    load = ", ".join(f"{x:.2f}" for x in host.get("load_average") or [])
    before = data.get("before")
    md = ["## The frame against its budget (issue 13)", "",
          f"`python -m bench.frame_budget{' --before ' + before if before else ''} --json docs/frame_budget.json`, "
          f"finished at {host.get('time', '?')} on {host.get('cpu', '?')} ({host.get('cpu_count', '?')} logical "
          f"cores; load average {load} at the end). {Path(data['scene']).name} at {data['width']}x{data['height']} "
          "on one device, `RenderSettings()` (hiz, re-shading, the cone, compaction), no file written; "
          f"{data['frames']} frames a run after 2 warm-up, {data['rounds']} runs of each revision interleaved, "
          "each in a process of its own; medians of the runs' medians of the kernels' profiling times. "
          + (f"Before = the `ssr_cl` and `kernels` of revision `{before}`, run the same way in the same "
             "session." if before else ""), ""]
    for d in data["devices"]:
        md += [f"**{d['spec']} {d['device']}** ({d['platform_version']})", ""]
        md += table_md(d, before is not None) + [""]
        if "pack" not in d["after"]["passes"]:
            md += ["The pack runs in the lighting pass's tail (`RenderSettings.fuse_pack`): its work is in "
                   "the lighting row, and pack + compact is the compaction alone"
                   + (" (before: the pack as a pass of its own)." if "pack" in (d.get("before") or {}).get("passes", {})
                      else "."), ""]
        prev = (d.get("before") or {}).get("passes")
        if prev:
            names = sorted(set(prev) | set(d["after"]["passes"]))
            md += ["Passes before -> now (ms): " + ", ".join(
                f"{n} {_f(prev.get(n))} -> {_f(d['after']['passes'].get(n))}" for n in names)
                   + f"; the read-back of the output images {_f(d['after']['readback'])} ms now (not in the budget).", ""]
        else:
            md += ["Passes now (ms): " + ", ".join(f"{n} {_f(v)}" for n, v in d["after"]["passes"].items())
                   + f"; the read-back of the output images {_f(d['after']['readback'])} ms (not in the budget).", ""]
    return md


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.frame_budget", description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(DEFAULT_SCENE))
    ap.add_argument("--width", type=int)
    ap.add_argument("--height", type=int)
    ap.add_argument("--device", metavar="SPEC", action="append",
                    help="P:D, a name substring, cpu..., repeatable; all (the default): every device")
    ap.add_argument("--frames", type=int)
    ap.add_argument("--rounds", type=int)
    ap.add_argument("--before", metavar="REV", help="also run the ssr_cl and kernels of this git revision")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", metavar="OUT")
    ap.add_argument("--worker", metavar="OUT", help=argparse.SUPPRESS)  # one run, its JSON to OUT
    a = ap.parse_args(argv)
    w, h = a.width or (160 if a.quick else 1280), a.height or (90 if a.quick else 720)
    frames = a.frames or (2 if a.quick else 10)
    if a.worker:
        without_editable_finders()
        spec = a.device[0] if a.device else None
        Path(a.worker).write_text(json.dumps(measure(a.scene, w, h, spec, frames)), encoding="utf-8")
        return 0
    sys.path.insert(0, str(ROOT))
    from bench.common import all_device_specs, host_info, write_json

    specs = all_device_specs() if not a.device or "all" in a.device else a.device
    res = run(a.scene, w, h, specs, frames, a.rounds or (1 if a.quick else 3), a.before)
    print_results(res)
    if a.json:
        write_json(a.json, {"benchmark": "frame_budget", "host": host_info(), **res})
    return 0


if __name__ == "__main__":
    sys.exit(main())
