"""The price of the lag: the error that merging frame N with frame N-1's reflection adds, beside
the time that pipelining saves.

    python -m bench.lag [--quick] [--json OUT] [--scene S] [--sequences 10,30] [--setup split]

In a moving sequence along the scene's camera path (mirror_floor's orbit; fewer frames = a
faster camera), on the split CPU (a subprocess, as bench.hybrid_load), three runs of the same
frames:

- ``single``: every pass on the main device (the image without lag);
- ``hybrid lag 0``: SSR on the second device, synchronous (equals single: checked, max |diff|);
- ``hybrid lag 1``: pipelined, frame N merged with the reflection of frame N-1 (frame 0 has
  none: reported apart, left out of the lag error).

Error of lag 1's beauty against single's beauty of the same frame, over the reflective pixels
(geometry, roughness < cut-off) of that frame: RMSE, PSNR, SSIM (``ssr_cl.metrics.compare``,
data range of single's image over the mask), per frame and the median over frames 1..N-1.
``camera_step``: how far the camera moves a frame (metres, and degrees of view direction).
Time: steady-state frame time (median period between frame arrivals, first 2 frames out,
``bench.hybrid_load.frame_periods``) over ``rounds`` interleaved runs of each; pipelining saves
``lag0_ms - lag1_ms`` against the synchronous hybrid and ``single_ms - lag1_ms`` against single.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys

import numpy as np

from bench.hybrid_load import ROOT, frame_periods, open_roles, run_worker, setup_environment, watchdog

DEFAULT_SCENE = ROOT / "scenes" / "mirror_floor.toml"


def _camera_step(scene, n: int) -> dict:

    pos, fwd = [], []
    for k in range(n):
        c = scene.camera_at(k, n)
        p, t = np.asarray(c.position, float), np.asarray(c.look_at, float)
        pos.append(p)
        fwd.append((t - p) / np.linalg.norm(t - p))
    d = [float(np.linalg.norm(b - a)) for a, b in zip(pos, pos[1:])]
    ang = [math.degrees(math.acos(float(np.clip(np.dot(a, b), -1, 1)))) for a, b in zip(fwd, fwd[1:])]
    return {"metres_per_frame": statistics.median(d) if d else 0.0,
            "degrees_per_frame": statistics.median(ang) if ang else 0.0}


def _collect(frames, out: list):
    """Pass frames through, keeping (index, beauty, source frame) for after the timed run."""
    for k, f in frames:
        out.append((k, _Lite(f.images["beauty"][:3].copy(), f.extra.get("ssr_source_frame"))))
        yield k, f


class _Lite:
    def __init__(self, beauty, source):
        self.images = {"beauty": beauty}
        self.extra = {"ssr_source_frame": source}


def measure_sequence(scene, settings, roles, n: int, bvh=None, rounds: int = 2) -> dict:
    import dataclasses

    from ssr_cl.metrics import compare
    from ssr_cl.pipeline import HybridSchedule, SingleSchedule

    single = SingleSchedule(scene, settings, roles, bvh)
    hyb_settings = dataclasses.replace(settings, mode="hybrid")
    warn = lambda m: print(f"lag: {m}", file=sys.stderr)  # noqa: E731
    cutoff = settings.roughness_cutoff
    ref, masks = [], []

    def keep(frames):
        for k, f in frames:
            img = f.images
            ref.append(img["beauty"][:3].copy())
            masks.append(np.isfinite(img["depth"]) & (img["depth"] > 0) & (img["orm"][1] < cutoff))
            yield k, f

    single_ms = frame_periods(keep(single.frames(n)))
    lag0 = HybridSchedule(scene, hyb_settings, roles, bvh, warn=warn)
    lag0_frames = []
    lag0_ms = frame_periods(_collect(lag0.frames(n, lag=0), lag0_frames))
    lag0_diff = max(float(np.abs(f.images["beauty"] - ref[k]).max()) for k, f in lag0_frames)
    lag1 = HybridSchedule(scene, hyb_settings, roles, bvh, warn=warn)
    per_frame, lag1_frames = [], []
    lag1_ms = frame_periods(_collect(lag1.frames(n, lag=1), lag1_frames))
    for _ in range(rounds - 1):  # timing only: more runs of each, interleaved, against neighbours' noise
        single_ms += frame_periods(single.frames(n))
        lag0_ms += frame_periods(lag0.frames(n, lag=0))
        lag1_ms += frame_periods(lag1.frames(n, lag=1))
    for k, f in lag1_frames:
        m = masks[k]
        dr = float(ref[k][:, m].max() - ref[k][:, m].min()) if m.any() else 1.0
        c = compare(f.images["beauty"][:3], ref[k], m, dr or 1.0)
        c.pop("flip", None)
        c["frame"] = k
        c["ssr_source_frame"] = f.extra.get("ssr_source_frame")
        per_frame.append(c)
    body = [c for c in per_frame if c["frame"] >= 1]

    def med(key):
        vals = [c[key] for c in body if math.isfinite(c[key])]
        return statistics.median(vals) if vals else None

    s, l0, l1 = (statistics.median(x) for x in (single_ms, lag0_ms, lag1_ms))
    return {
        "frames": n,
        "rounds": rounds,
        "camera_step": _camera_step(scene, n),
        "single_ms": s, "lag0_ms": l0, "lag1_ms": l1,
        "saved_vs_lag0_ms": l0 - l1, "saved_vs_single_ms": s - l1,
        "saved_vs_single_fraction": (s - l1) / s,
        "lag0_max_abs_diff": lag0_diff,
        "lag_rmse": med("rmse"), "lag_psnr": med("psnr"), "lag_ssim": med("ssim"),
        "lag_rmse_max": max((c["rmse"] for c in body), default=None),
        "first_frame": per_frame[0] if per_frame else None,
        "per_frame": per_frame,
        "samples_ms": {"single": single_ms, "lag0": lag0_ms, "lag1": lag1_ms},
    }


def worker(a) -> int:
    watchdog(a.worker_timeout)
    setup_environment(a.worker)
    from ssr_cl.bvh import build_bvh
    from ssr_cl.scene import load_scene
    from ssr_cl.settings import RenderSettings

    roles, roles_info = open_roles()
    scene = load_scene(a.scene).with_size(a.width, a.height)
    if not scene.camera_path:
        raise SystemExit(f"{a.scene}: no [[camera.path]]: the lag needs a moving camera")
    bvh = build_bvh(scene.triangles)
    settings = RenderSettings()
    seqs = []
    for n in [int(x) for x in a.sequences.split(",")]:
        r = measure_sequence(scene, settings, roles, n, bvh)
        print(f"lag[{a.worker}] {n} frames: lag rmse {r['lag_rmse']}, single {r['single_ms']:.1f}, "
              f"lag0 {r['lag0_ms']:.1f}, lag1 {r['lag1_ms']:.1f} ms", file=sys.stderr)
        seqs.append(r)
    with open(a.worker_out, "w", encoding="utf-8") as f:
        json.dump({"setup": a.worker, "roles": roles_info, "scene": a.scene, "width": a.width,
                   "height": a.height, "sequences": seqs}, f, default=float)
    return 0


def run(scene=DEFAULT_SCENE, width=640, height=360, sequences=(10, 30), setup="split", progress=None) -> dict:
    import time

    t0 = time.perf_counter()
    res = run_worker("bench.lag", setup, ["--scene", str(scene), "--width", str(width), "--height", str(height),
                                          "--sequences", ",".join(map(str, sequences))])
    res["wall_s"] = time.perf_counter() - t0
    if progress:
        progress(f"lag {setup}: " + (res.get("error") or f"{len(res['sequences'])} sequences") +
                 f" ({res['wall_s']:.0f} s)")
    return res


def print_lag(res: dict, file=None) -> None:
    from bench.common import print_table

    if "error" in res:
        print(f"lag: {res['error']}", file=file)
        return
    rows = []
    for s in res["sequences"]:
        rows.append({"frames": s["frames"], "m/frame": s["camera_step"]["metres_per_frame"],
                     "deg/frame": s["camera_step"]["degrees_per_frame"], "lag_rmse": s["lag_rmse"],
                     "lag_psnr": s["lag_psnr"], "lag_ssim": s["lag_ssim"], "single_ms": s["single_ms"],
                     "lag0_ms": s["lag0_ms"], "lag1_ms": s["lag1_ms"], "saved_vs_lag0": s["saved_vs_lag0_ms"],
                     "saved_vs_single": s["saved_vs_single_ms"], "lag0=single": s["lag0_max_abs_diff"]})
    print(f"price of the lag ({res['setup']}: main {res['roles']['main']}, ssr {res['roles']['ssr']}; "
          f"{res['width']}x{res['height']})", file=file)
    print_table(rows, list(rows[0]) if rows else [], file=file)


def _parse(argv):
    ap = argparse.ArgumentParser(prog="python -m bench.lag", description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(DEFAULT_SCENE))
    ap.add_argument("--width", type=int)
    ap.add_argument("--height", type=int)
    ap.add_argument("--sequences", help="comma-separated sequence lengths (default 10,30)")
    ap.add_argument("--setup", default="split", choices=("split", "pthread2", "default"))
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", metavar="OUT")
    ap.add_argument("--worker", choices=("split", "pthread2", "default"), help=argparse.SUPPRESS)
    ap.add_argument("--worker-out", help=argparse.SUPPRESS)
    ap.add_argument("--worker-timeout", type=float, default=600, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    a.width = a.width or (160 if a.quick else 640)
    a.height = a.height or (90 if a.quick else 360)
    a.sequences = a.sequences or ("6" if a.quick else "10,30")
    return a


def main(argv=None) -> int:
    a = _parse(argv)
    if a.worker:
        return worker(a)
    res = run(a.scene, a.width, a.height, [int(x) for x in a.sequences.split(",")], a.setup,
              progress=lambda s: print(s, file=sys.stderr))
    print_lag(res)
    if a.json:
        from bench.common import host_info, write_json

        write_json(a.json, {"benchmark": "lag", "host": host_info(), **res})
    return 0 if "error" not in res else 1


if __name__ == "__main__":
    sys.exit(main())
