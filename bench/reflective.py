"""SSR time and bytes copied against the reflective fraction of the screen (issue: leave out
what a scene does not need).

    python -m bench.reflective [--quick] [--json OUT] [--width 640 --height 360] [--cpu-split]

A mirror grows on a rough floor (``ssr_cl.testscenes.growing_mirror``) until it covers about
0, 1, 10, 50 and 100 % of the image (the side is found by bisection on a small render). For
each: the single-device SSR kernel time and the whole single frame, and a hybrid (lag 0)
frame's SSR stage (upload + SSR + download) and the bytes it copied, medians of several frames
after warm-up. Ratios are to the 100 % row, measured in the same run; the 0 % row compares the
hybrid frame with the single frame.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys

TARGETS = (0.0, 0.01, 0.10, 0.50, 1.00)


def reflective_fraction(frame, cutoff: float) -> float:
    import numpy as np

    reflective = np.isfinite(frame.images["depth"]) & (frame.images["orm"][1] < cutoff)
    return float(reflective.mean())


def side_for(target: float, device_roles, probe_size=(96, 54)) -> float:
    """The mirror side (metres) whose reflective fraction is about ``target``."""
    from ssr_cl.pipeline import SingleSchedule
    from ssr_cl.settings import RenderSettings
    from ssr_cl.testscenes import growing_mirror

    if target <= 0:
        return 0.0
    if target >= 1:
        return 40.0
    settings = RenderSettings(reference=False)

    def fraction(side):
        scene = growing_mirror(side, *probe_size, fill=True)
        frame = next(SingleSchedule(scene, settings, device_roles).frames(1))[1]
        return reflective_fraction(frame, settings.roughness_cutoff)

    lo, hi = 0.0, 12.0
    for _ in range(14):
        mid = 0.5 * (lo + hi)
        if fraction(mid) < target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def measure(side: float, roles, width: int, height: int, frames: int) -> dict:
    from ssr_cl.pipeline import HybridSchedule, SingleSchedule
    from ssr_cl.settings import RenderSettings
    from ssr_cl.testscenes import growing_mirror

    scene = growing_mirror(side, width, height, fill=True)
    single = [f for _, f in SingleSchedule(scene, RenderSettings(), roles).frames(frames)][2:]
    hybrid_schedule = HybridSchedule(scene, RenderSettings(mode="hybrid", lag=0), roles, warn=lambda m: None)
    hybrid = [f for _, f in hybrid_schedule.frames(frames, lag=0)][2:]

    def med(fs, key):
        return statistics.median(f.timings_ms.get(key, 0.0) for f in fs)

    row = {
        "side_m": side,
        "fraction": reflective_fraction(single[0], RenderSettings().roughness_cutoff),
        "segments": single[0].extra.get("ssr_region", {}).get("segments", 0),
        "single_ssr_ms": med(single, "ssr"),
        "single_frame_ms": med(single, "frame_wall"),
        "hybrid_frame_ms": med(hybrid, "frame_wall"),
        "hybrid_ssr_stage_ms": statistics.median(
            f.timings_ms.get("upload_to_ssr", 0) + f.timings_ms.get("ssr", 0) + f.timings_ms.get("download_from_ssr", 0)
            + f.timings_ms.get("download_to_shared", 0) + f.timings_ms.get("upload_from_shared", 0) for f in hybrid),
        "bytes_to_ssr": statistics.median(f.extra.get("bytes_to_ssr", 0) for f in hybrid),
        "bytes_to_main": statistics.median(f.extra.get("bytes_to_main", 0) for f in hybrid),
        "passes": ",".join(single[0].passes),
    }
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=360)
    ap.add_argument("--frames", type=int, default=7)
    ap.add_argument("--quick", action="store_true", help="160x90, 4 frames")
    ap.add_argument("--cpu-split", action="store_true")
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    if args.quick:
        args.width, args.height, args.frames = 160, 90, 4

    from ssr_cl import devices

    if args.cpu_split:
        devices.configure_cpu_split()
    roles = devices.choose_roles(devices.list_devices())
    rows = []
    for target in TARGETS:
        side = side_for(target, roles)
        row = measure(side, roles, args.width, args.height, args.frames)
        row["target"] = target
        rows.append(row)
        print(f"target {target:5.0%}: measured {row['fraction']:6.1%}, SSR {row['single_ssr_ms']:7.2f} ms, "
              f"hybrid SSR stage {row['hybrid_ssr_stage_ms']:7.2f} ms, to SSR {row['bytes_to_ssr'] / 1e3:8.1f} kB",
              file=sys.stderr)
    full = rows[-1]
    ten = next(r for r in rows if r["target"] == 0.10)
    zero = rows[0]
    summary = {
        "devices": {"main": roles.main.label, "ssr": roles.ssr.label},
        "size": [args.width, args.height], "frames": args.frames, "rows": rows,
        "ten_percent_stage_over_full": ten["hybrid_ssr_stage_ms"] / full["hybrid_ssr_stage_ms"],
        "ten_percent_bytes_over_full": ten["bytes_to_ssr"] / full["bytes_to_ssr"],
        "ten_percent_ssr_over_full": ten["single_ssr_ms"] / full["single_ssr_ms"],
        "zero_percent_hybrid_over_single": zero["hybrid_frame_ms"] / zero["single_frame_ms"],
    }
    print(f"{'target':>6} {'fraction':>8} {'segments':>8} {'SSR ms':>8} {'stage ms':>9} {'to SSR kB':>10} {'back kB':>8}")
    for r in rows:
        print(f"{r['target']:6.0%} {r['fraction']:8.1%} {r['segments']:8d} {r['single_ssr_ms']:8.2f} "
              f"{r['hybrid_ssr_stage_ms']:9.2f} {r['bytes_to_ssr'] / 1e3:10.1f} {r['bytes_to_main'] / 1e3:8.1f}")
    print(f"10 % / 100 %: SSR kernel {summary['ten_percent_ssr_over_full']:.3f}, SSR stage with copies "
          f"{summary['ten_percent_stage_over_full']:.3f}, bytes {summary['ten_percent_bytes_over_full']:.3f}; "
          f"0 %: hybrid / single frame {summary['zero_percent_hybrid_over_single']:.3f}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(summary, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
