"""Where a frame's time goes, device by device: busy and idle time from the profiling counters.

    python -m bench.gaps [--scene scenes/mirror_floor.toml] [--width 1280 --height 720]
                         [--mode single|hybrid] [--lag 0|1] [--frames 40] [--load K]
                         [--main-device SPEC] [--ssr-device SPEC] [--device SPEC] [--cpu-split]
                         [--before REV] [--rounds 1] [--trace OUT.json] [--json OUT]

Renders ``frames`` frames of the scene's camera path with no output (the executor's own trace
holds every timed command, on the host clock) and reports, from the third frame to the one
before the last: the period between frame arrivals; the two pipelined stages
(``bench.common.stage_split_ms``: every timed command of a device, its halves of the copies)
and the period over the larger one; and per device, the commands a frame, the time it was
busy (the union of its commands) within its window, and the idle stretches before each
command, summed a frame, longest first. An idle stretch is time the device had nothing timed
to run: host time between frames, an untimed command, or a wait on the other device. ``--load
K``: every light K times at intensity / K, shadows on (``bench.hybrid_load.loaded_scene``).
With both roles on one device (``--device``: two contexts, which take turns on it) it also
reports the device as a whole: its busy time a frame, the switches between the contexts a
frame and the idle time at them (``one_device_gaps``; docs/gpu.md, 2026-12-25).

``--before REV`` runs the same measurement with the ``ssr_cl`` and ``kernels`` of git revision
REV as well, ``--rounds`` times each, alternated (ABBA), each in a process of its own.
``--trace`` writes the Chrome trace of the (last) run of the current tree.
"""

from __future__ import annotations

import argparse
import collections
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

from bench.common import archive_revision, run_in_tree, stage_split_ms, without_editable_finders

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_SCENE = ROOT / "scenes" / "mirror_floor.toml"
WARMUP = 3  # frames left out at the start (and the last one, whose late work is not reported)


def _merged(spans):
    """Sorted (start, end, name) spans merged where they overlap: (start, end, first name)."""
    out = []
    for a, b, name in sorted(spans):
        if out and a <= out[-1][1]:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b, name])
    return out


def device_gaps(trace, first: int, last: int) -> dict:
    """Per device clock of ``trace`` (``ssr_cl.trace.Trace``): commands, busy and idle time a
    frame over frames ``first`` .. ``last - 1`` (ms), and the idle time before each command."""
    clock_of = {offset: name for name, offset in trace.offsets.items()}
    spans = collections.defaultdict(list)
    for _, name, start, end, offset, args in trace.events:
        frame = args.get("frame")
        if frame is not None and first <= frame < last:
            spans[clock_of.get(offset, "?")].append(((start + offset) / 1e6, (end + offset) / 1e6, name))
    frames = max(last - first, 1)
    out = {}
    for device, ev in sorted(spans.items()):
        merged = _merged(ev)
        idle = collections.defaultdict(list)
        for (_, end, _), (start, _, name) in zip(merged, merged[1:]):
            idle[name].append(start - end)
        window = merged[-1][1] - merged[0][0]
        out[device] = {
            "commands_per_frame": len(ev) / frames,
            "busy_ms_per_frame": sum(b - a for a, b, _ in merged) / frames,
            "window_ms_per_frame": window / frames,
            "idle_before": sorted(({"command": name, "ms_per_frame": sum(g) / frames, "median_ms": statistics.median(g),
                                    "per_frame": len(g) / frames} for name, g in idle.items()),
                                  key=lambda r: -r["ms_per_frame"]),
        }
    return out


def one_device_gaps(trace, first: int, last: int) -> dict:
    """Where the device keys of ``trace`` are contexts of one device (both roles on one GPU),
    which take turns on it: every command of frames ``first`` .. ``last - 1`` on one clock (the
    host's), merged; the device's busy and idle time a frame, the switches from one context's
    command to the other's a frame and the idle time at them, the idle time between two
    commands of one context, and the idle stretches before each command as in ``device_gaps``."""
    clock_of = {offset: name for name, offset in trace.offsets.items()}
    ev = sorted(((start + offset) / 1e6, (end + offset) / 1e6, name, clock_of.get(offset, "?"))
                for _, name, start, end, offset, args in trace.events
                if args.get("frame") is not None and first <= args["frame"] < last)
    frames = max(last - first, 1)
    if not ev:
        return {}
    busy, switches, at_switch, within = 0.0, 0, 0.0, 0.0
    idle = collections.defaultdict(list)
    cur_start, cur_end, cur_device = ev[0][0], ev[0][1], ev[0][3]
    for a, b, name, device in ev[1:]:
        if a <= cur_end:  # overlaps the merged span: its device is the later command's
            cur_end, cur_device = max(cur_end, b), device
            continue
        busy += cur_end - cur_start
        gap = a - cur_end
        idle[name].append(gap)
        if device != cur_device:
            switches += 1
            at_switch += gap
        else:
            within += gap
        cur_start, cur_end, cur_device = a, b, device
    busy += cur_end - cur_start
    window = ev[-1][1] - ev[0][0]
    return {
        "busy_ms_per_frame": busy / frames,
        "window_ms_per_frame": window / frames,
        "switches_per_frame": switches / frames,
        "idle_at_switches_ms_per_frame": at_switch / frames,
        "idle_within_a_context_ms_per_frame": within / frames,
        "idle_before": sorted(({"command": name, "ms_per_frame": sum(g) / frames, "median_ms": statistics.median(g),
                                "per_frame": len(g) / frames} for name, g in idle.items()),
                              key=lambda r: -r["ms_per_frame"]),
    }


def measure(scene_path: str, width: int, height: int, mode: str, lag: int, frames: int, load: int,
            main: str | None, ssr: str | None, trace_path: str | None = None) -> dict:
    """One run in this process."""
    import ssr_cl
    import ssr_cl.programs
    from ssr_cl.devices import choose_roles, list_devices
    from ssr_cl.scene import load_scene
    from ssr_cl.schedules import make_renderer
    from ssr_cl.settings import RenderSettings

    from bench.hybrid_load import loaded_scene

    scene = load_scene(scene_path).with_size(width, height)
    if load != 1:
        scene = loaded_scene(scene, load)
    roles = choose_roles(list_devices(), main, ssr)
    renderer = make_renderer(scene, RenderSettings(mode=mode, lag=lag, aov=()), roles)
    arrivals, stages = [time.perf_counter()], []
    for _, frame in renderer.frames(frames):
        arrivals.append(time.perf_counter())
        stages.append(stage_split_ms(frame.timings_ms, frame.extra.get("placement", {})))
    body = slice(WARMUP, frames - 1) if frames > WARMUP + 1 else slice(0, frames)
    periods = [(b - a) * 1e3 for a, b in zip(arrivals, arrivals[1:])][body]
    first_stage = statistics.median(s[0] for s in stages[body])
    second_stage = statistics.median(s[1] for s in stages[body])
    if trace_path:
        renderer.write_trace(trace_path)
    return {"ssr_cl": str(Path(ssr_cl.__file__).resolve().parent),
            "kernels": str(Path(str(ssr_cl.programs.kernel_dir())).resolve()),
            "roles": {"main": roles.main.label, "ssr": roles.ssr.label},
            "period_ms": statistics.median(periods), "main_stage_ms": first_stage, "ssr_stage_ms": second_stage,
            "ideal_ms": max(first_stage, second_stage),
            "over_ideal": statistics.median(periods) / max(first_stage, second_stage, 1e-9),
            "devices": device_gaps(renderer.trace, body.start, body.stop),
            "one_device": (one_device_gaps(renderer.trace, body.start, body.stop) if roles.same_device else None)}


def print_run(label: str, r: dict, top: int = 5, file=None) -> None:
    file = file or sys.stdout
    print(f"{label}: period {r['period_ms']:.3f} ms; stages {r['main_stage_ms']:.3f} (main) and "
          f"{r['ssr_stage_ms']:.3f} (second); period / ideal {r['over_ideal']:.3f}", file=file)
    for device, d in r["devices"].items():
        print(f"  {device}: {d['commands_per_frame']:.1f} commands a frame, busy {d['busy_ms_per_frame']:.3f} ms "
              f"of {d['window_ms_per_frame']:.3f} ms a frame", file=file)
        for g in d["idle_before"][:top]:
            print(f"    idle before {g['command']}: {g['ms_per_frame']:.3f} ms a frame "
                  f"({g['per_frame']:.1f} a frame, median {g['median_ms']:.3f} ms)", file=file)
    one = r.get("one_device")
    if one:
        print(f"  the one device (both contexts): busy {one['busy_ms_per_frame']:.3f} ms of "
              f"{one['window_ms_per_frame']:.3f} ms a frame; {one['switches_per_frame']:.1f} switches between "
              f"the contexts a frame, idle {one['idle_at_switches_ms_per_frame']:.3f} ms at them and "
              f"{one['idle_within_a_context_ms_per_frame']:.3f} ms within a context", file=file)
        for g in one["idle_before"][:top]:
            print(f"    idle before {g['command']}: {g['ms_per_frame']:.3f} ms a frame "
                  f"({g['per_frame']:.1f} a frame, median {g['median_ms']:.3f} ms)", file=file)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.gaps", description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(DEFAULT_SCENE))
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--mode", choices=("single", "hybrid"), default="hybrid")
    ap.add_argument("--lag", type=int, choices=(0, 1), default=1)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--load", type=int, default=1, help="light multiplier K (bench.hybrid_load.loaded_scene)")
    ap.add_argument("--main-device", "--main", dest="main", help="main device SPEC (default: auto)")
    ap.add_argument("--ssr-device", "--ssr", dest="ssr", help="SSR device SPEC (default: auto)")
    ap.add_argument("--device", help="both roles on this one device SPEC (two contexts)")
    ap.add_argument("--cpu-split", action="store_true", help="a CPU as two PoCL devices (ssr_cl.devices)")
    ap.add_argument("--before", metavar="REV", help="also run the ssr_cl and kernels of this git revision")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--trace", metavar="OUT", help="the Chrome trace of the current tree's last run")
    ap.add_argument("--json", metavar="OUT")
    ap.add_argument("--worker", metavar="OUT", help=argparse.SUPPRESS)  # one run, its JSON to OUT
    a = ap.parse_args(argv)
    if a.device:
        a.main = a.ssr = a.device
    if a.frames < 2 or a.load < 1 or a.rounds < 1:
        ap.error("--frames >= 2, --load >= 1 and --rounds >= 1")
    if a.mode == "single" and a.lag:
        a.lag = 0
    spec = [a.scene, a.width, a.height, a.mode, a.lag, a.frames, a.load, a.main, a.ssr]
    if a.worker:
        without_editable_finders()
        Path(a.worker).write_text(json.dumps(measure(*spec, a.trace)), encoding="utf-8")
        return 0
    from bench.common import host_info, write_json

    if a.cpu_split:  # the environment PoCL reads when a run loads it
        from ssr_cl.devices import configure_cpu_split

        configure_cpu_split()
    args = ["--scene", str(Path(a.scene).resolve()), "--width", str(a.width), "--height", str(a.height),
            "--mode", a.mode, "--lag", str(a.lag), "--frames", str(a.frames), "--load", str(a.load),
            *(["--main-device", a.main] if a.main else []), *(["--ssr-device", a.ssr] if a.ssr else [])]
    sides = {"now": ROOT}
    runs: dict[str, list] = {"now": []}
    with tempfile.TemporaryDirectory(prefix="gaps_") as tmp:
        if a.before:
            sides["before"] = archive_revision(a.before, Path(tmp))
            runs["before"] = []
        for k in range(a.rounds):  # ABBA: neither side always runs first
            for side in (list(sides) if k % 2 == 0 else list(sides)[::-1]):
                extra = ["--trace", str(Path(a.trace).resolve())] if a.trace and side == "now" else []
                r = run_in_tree(Path(__file__), sides[side], [*args, *extra], 900.0)
                runs[side].append(r)
                print_run(f"[{side}{' ' + a.before if side == 'before' else ''}, round {k + 1}] {a.mode} lag {a.lag}, "
                          f"K {a.load}, main {r['roles']['main']}, ssr {r['roles']['ssr']}", r)
    summary = {side: {key: statistics.median(r[key] for r in rs) for key in
                      ("period_ms", "main_stage_ms", "ssr_stage_ms", "ideal_ms", "over_ideal")}
               for side, rs in runs.items()}
    if a.before:
        print(f"period now / before: {summary['now']['period_ms'] / summary['before']['period_ms']:.3f} "
              f"(medians of {a.rounds} rounds)")
    if a.json:
        write_json(a.json, {"benchmark": "gaps", "host": host_info(), "scene": a.scene, "size": [a.width, a.height],
                            "mode": a.mode, "lag": a.lag, "frames": a.frames, "load": a.load, "before": a.before,
                            "rounds": a.rounds, "summary": summary, "runs": runs})
    return 0


if __name__ == "__main__":
    sys.exit(main())
