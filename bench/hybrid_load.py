"""The paper's experiment: single-device against hybrid frame time as the main device's load grows.

    python -m bench.hybrid_load [--quick] [--json OUT] [--scene S] [--loads 1,2,4,8,16]
                                [--setups split,pthread2] [--frames N] [--rounds R]

Load knob: the scene's lights replicated K times with intensity / K and shadows on (the same
image up to a softer shadow edge; K times the lighting pass's work, a shadow ray through the
BVH per light and pixel), built with ``dataclasses.replace(scene, lights=...)``; the replicas
are moved apart a little (``loaded_scene``). The SSR pass stays the same.

For every load, in the same process and interleaved (``--rounds`` times single then hybrid):
- ``single``: ``SingleSchedule`` on the main device, every pass there;
- ``hybrid``: ``HybridSchedule`` with lag 1 (pipelined as in the paper: frame N merged with the
  reflection of frame N-1), SSR on the second device;
steady-state frame time = median of the wall time from one frame's arrival to the next
(``frame_periods``; first 2 frames of each run left out), along the scene's camera path.

Ideal pipelined bound, from the hybrid run's own stage times (the medians of the frames' sums
of profiling times, ``bench.common.stage_split_ms``): ``max(main stage, second stage)`` with main
stage = every pass on main (gbuffer, lighting, compact, merge) + its copies (main -> shared,
shared -> main) + the output read-back, and second stage = shared -> SSR + the SSR device's
pyramids (hiz, mips) + ssr + SSR -> shared. Figures before 2026-12-21 left compact, hiz and mips
out of the stages (their ideal was too low by that much). Ideal speed-up = single / ideal; measured speed-up = single / hybrid;
``efficiency`` = measured / ideal (the issue's target: >= 0.85 on the split CPU).
The crossover load: the K where the measured speed-up crosses 1 (log-interpolated), or a
statement that it lies outside the loads measured.

Setups, each in its own subprocess (PoCL reads its environment once, when it loads):
- ``split``: ``ssr_cl.devices.configure_cpu_split()`` (PoCL ``basic`` + ``pthread`` with one
  worker thread: the two devices run side by side on the two cores), roles by ``choose_roles``;
- ``pthread2``: ``POCL_DEVICES="pthread pthread"``: two devices that share one worker pool (no
  real overlap: the negative control). Its stages run on the same cores, so max() is not a
  bound it can reach: each point also gives ``serial_ms`` = main stage + second stage and
  ``over_serial`` = hybrid / that.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.common import stage_split_ms

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_SCENE = ROOT / "scenes" / "mirror_floor.toml"
SETUPS = ("split", "pthread2")
WARMUP_FRAMES = 2


# --------------------------------------------------------------------------------------------
# subprocess plumbing (also used by bench.lag)


def setup_environment(setup: str) -> None:
    """Make the environment of ``setup`` in this process, before any OpenCL use."""
    if setup == "split":
        from ssr_cl.devices import configure_cpu_split

        configure_cpu_split()
    elif setup == "pthread2":
        os.environ["POCL_DEVICES"] = "pthread pthread"
    elif setup != "default":
        raise ValueError(f"unknown setup {setup!r}")


def child_env(setup: str) -> dict:
    env = dict(os.environ)
    for k in ("POCL_DEVICES", "POCL_MAX_PTHREAD_COUNT"):
        env.pop(k, None)
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    return env


def run_worker(module: str, setup: str, args: list[str], timeout: float = 600) -> dict:
    """Run ``python -m MODULE --worker SETUP ARGS --worker-out TMP`` and return its JSON
    (or ``{"error": ...}`` with the tail of its stderr)."""
    fd, out = tempfile.mkstemp(prefix=f"ssr-bench-{setup}-", suffix=".json")
    os.close(fd)
    try:
        cmd = [sys.executable, "-m", module, "--worker", setup, "--worker-out", out,
               "--worker-timeout", str(timeout - 10), *args]
        proc = subprocess.run(cmd, env=child_env(setup), cwd=ROOT, capture_output=True, text=True,
                              timeout=timeout)
        if proc.returncode != 0:
            tail = (proc.stderr or proc.stdout).strip().splitlines()[-8:]
            return {"setup": setup, "error": f"worker exited {proc.returncode}: " + " | ".join(tail)}
        with open(out, encoding="utf-8") as f:
            data = json.load(f)
        data["stderr_tail"] = proc.stderr.strip().splitlines()[-5:]
        return data
    except subprocess.TimeoutExpired:
        return {"setup": setup, "error": f"worker timed out after {timeout:.0f} s"}
    finally:
        try:
            os.unlink(out)
        except OSError:
            pass


def open_roles():
    from ssr_cl import devices

    found = devices.list_devices()
    roles = devices.choose_roles(found)
    return roles, {
        "main": roles.main.label, "ssr": roles.ssr.label, "reason": roles.reason,
        "main_platform": roles.main.cl_device.platform.version.strip(),
        "ssr_platform": roles.ssr.cl_device.platform.version.strip(),
        "pocl_env": {k: v for k, v in os.environ.items() if k.startswith("POCL_")},
    }


# --------------------------------------------------------------------------------------------
# the load knob and one measurement


LIGHT_RING_M = 0.05  # replicas of a point light sit on a ring of this radius around it
LIGHT_RING_RAD = 0.002  # replicas of a directional light are tilted by this much


def loaded_scene(scene, k: int):
    """The scene with every light replicated ``k`` times at intensity / k, shadows on.

    The replicas are moved apart a little (point lights onto a 5 cm ring around the original,
    directional ones tilted by 2 mrad): the lights are baked into the lighting program as
    constants, and identical copies would let the compiler merge their shadow rays (measured:
    16 identical lights cost what 1 did). The image is the same up to a slightly softer
    shadow edge."""
    import numpy as np

    lights = []
    for light in scene.lights:
        for j in range(k):
            a = 2.0 * math.pi * j / k
            change = {"intensity": light.intensity / k, "shadows": True}
            if j and light.type == "point":
                p = np.asarray(light.position, float) + LIGHT_RING_M * np.array([math.cos(a), 0.0, math.sin(a)])
                change["position"] = tuple(float(x) for x in p)
            elif j and light.direction is not None:
                d = np.asarray(light.direction, float)
                side = np.cross(d, [0.0, 1.0, 0.0] if abs(d[1]) < 0.9 else [1.0, 0.0, 0.0])
                side /= np.linalg.norm(side)
                up = np.cross(side, d)
                d = d + LIGHT_RING_RAD * (math.cos(a) * side + math.sin(a) * up)
                change["direction"] = tuple(float(x) for x in d / np.linalg.norm(d))
            lights.append(dataclasses.replace(light, **change))
    return dataclasses.replace(scene, lights=tuple(lights))


# reported stage by stage; the stages themselves are bench.common.stage_split_ms (every pass)
MAIN_KEYS = ("gbuffer", "lighting", "pack", "compact", "merge", "download_to_shared", "upload_from_shared",
             "readback")
SECOND_KEYS = ("upload_to_ssr", "hiz", "mips", "ssr", "download_from_ssr")
SINGLE_PASS_KEYS = ("gbuffer", "lighting", "pack", "compact", "hiz", "mips", "ssr", "merge", "readback")


def _med(frames, key):
    vals = [f[key] for f in frames if key in f]
    return statistics.median(vals) if vals else 0.0


def frame_periods(frames, timings: list | None = None, walls: list | None = None,
                  stages: list | None = None) -> list[float]:
    """Steady-state frame times of a run: the wall time from one frame's arrival to the next
    (ms), from frame ``WARMUP_FRAMES`` on. A schedule's own ``frame_wall`` leaves out the host
    work after the frame's last read (copying its images out, the trace), during which a
    pipelined second device keeps running; the period between arrivals is the throughput."""
    periods = []
    last = time.perf_counter()
    for i, f in frames:
        now = time.perf_counter()
        if i >= WARMUP_FRAMES:
            periods.append((now - last) * 1e3)
            if timings is not None:
                timings.append(f.timings_ms)
            if walls is not None:
                walls.append(f.timings_ms["frame_wall"])
            if stages is not None:  # (main stage, second stage), the read-back on main
                stages.append(stage_split_ms(f.timings_ms, f.extra.get("placement", {}), readback=True))
        last = now
    return periods


def measure_load(scene, settings, roles, k: int, frames: int, rounds: int, bvh=None) -> dict:
    """Single and hybrid (lag 1) at load ``k``, interleaved ``rounds`` times."""
    from ssr_cl.pipeline import HybridSchedule, SingleSchedule

    sc = loaded_scene(scene, k)
    t0 = time.perf_counter()
    single = SingleSchedule(sc, settings, roles, bvh)
    hybrid = HybridSchedule(sc, dataclasses.replace(settings, mode="hybrid", lag=1), roles, bvh,
                            warn=lambda m: print(f"hybrid_load: {m}", file=sys.stderr))
    setup_s = time.perf_counter() - t0
    s_ms, h_ms, s_t, h_t, s_wall, h_wall, h_stages = [], [], [], [], [], [], []
    for _ in range(rounds):
        s_ms += frame_periods(single.frames(frames), s_t, s_wall)
        h_ms += frame_periods(hybrid.frames(frames, lag=1), h_t, h_wall, h_stages)
    fell_back = hybrid.ssr_stage is None
    single_ms = statistics.median(s_ms)
    hybrid_ms = statistics.median(h_ms)
    main_stage = statistics.median(m for m, _ in h_stages)
    second_stage = statistics.median(s for _, s in h_stages)
    ideal = max(main_stage, second_stage)
    return {
        "load": k,
        "lights": len(sc.lights),
        "setup_s": setup_s,
        "single_ms": single_ms,
        "single_min_ms": min(s_ms),
        "single_samples_ms": s_ms,
        "single_passes_ms": {key: _med(s_t, key) for key in SINGLE_PASS_KEYS},
        "single_frame_wall_ms": statistics.median(s_wall),
        "hybrid_ms": hybrid_ms,
        "hybrid_frame_wall_ms": statistics.median(h_wall),
        "hybrid_min_ms": min(h_ms),
        "hybrid_samples_ms": h_ms,
        "hybrid_stage_ms": {key: _med(h_t, key) for key in (*MAIN_KEYS, *SECOND_KEYS)},
        "main_stage_ms": main_stage,
        "second_stage_ms": second_stage,
        "ideal_ms": ideal,
        # both stages one after the other: the bound where the two devices share their cores
        # (pthread2: one worker pool), as two contexts share one GPU (bench.frames one_device_ms)
        "serial_ms": main_stage + second_stage,
        "over_serial": hybrid_ms / (main_stage + second_stage),
        "bottleneck": "main" if main_stage >= second_stage else "second",
        "speedup": single_ms / hybrid_ms,
        "ideal_speedup": single_ms / ideal,
        "efficiency": (single_ms / hybrid_ms) / (single_ms / ideal),
        "bytes_per_frame": hybrid.bytes_per_frame,
        "fell_back": fell_back,
    }


NOISE_BAND = 0.03  # speed-ups within 3% of 1 are a tie on this machine


def crossover(points: list[dict], band: float = NOISE_BAND) -> dict:
    """Where the measured speed-up crosses 1 along the load axis (log-interpolated); a tie
    when every speed-up lies within ``band`` of 1."""
    pts = sorted(points, key=lambda p: p["load"])
    if not pts:
        return {"load": None, "text": "no loads measured"}
    if all(abs(p["speedup"] - 1.0) <= band for p in pts):
        lo, hi = min(p["speedup"] for p in pts), max(p["speedup"] for p in pts)
        return {"load": None, "tie": True,
                "text": f"no crossover: hybrid and single tie within {band:.0%} at every load "
                        f"(speed-up {lo:.2f}..{hi:.2f}, K = {pts[0]['load']}..{pts[-1]['load']})"}
    for a, b in zip(pts, pts[1:]):
        if (a["speedup"] - 1.0) * (b["speedup"] - 1.0) <= 0 and a["speedup"] != b["speedup"]:
            la, lb = math.log(a["load"]), math.log(b["load"])
            t = (1.0 - a["speedup"]) / (b["speedup"] - a["speedup"])
            k = math.exp(la + t * (lb - la))
            side = "faster" if b["speedup"] > 1 else "slower"
            return {"load": k, "text": f"hybrid becomes {side} than single at K ~ {k:.2g} lights "
                                       f"(between {a['load']} and {b['load']})"}
    lo, hi = pts[0]["load"], pts[-1]["load"]
    if all(p["speedup"] > 1 for p in pts):
        return {"load": None, "below": lo,
                "text": f"hybrid faster at every load measured (K = {lo}..{hi}): the crossover lies below K = {lo}"}
    return {"load": None, "above": hi,
            "text": f"hybrid slower at every load measured (K = {lo}..{hi}): no crossover up to K = {hi}"}


# --------------------------------------------------------------------------------------------
# worker and driver


def watchdog(seconds: float) -> None:
    """A hung worker (a deadlock between the two devices) prints every thread's stack to
    stderr and exits, instead of blocking the suite."""
    import faulthandler

    faulthandler.dump_traceback_later(seconds, exit=True)


def worker(args) -> int:
    watchdog(args.worker_timeout)
    setup_environment(args.worker)
    from ssr_cl.bvh import build_bvh
    from ssr_cl.ssr_params import SsrParams
    from ssr_cl.scene import load_scene
    from ssr_cl.settings import RenderSettings

    roles, roles_info = open_roles()
    scene = load_scene(args.scene).with_size(args.width, args.height)
    bvh = build_bvh(scene.triangles)
    ssr = SsrParams(**json.loads(args.ssr)) if args.ssr else SsrParams()
    settings = RenderSettings(mode="single", ssr=ssr)
    points = []
    for k in [int(x) for x in args.loads.split(",")]:
        p = measure_load(scene, settings, roles, k, args.frames, args.rounds, bvh)
        print(f"hybrid_load[{args.worker}] K={k}: single {p['single_ms']:.1f} ms, hybrid {p['hybrid_ms']:.1f} ms, "
              f"ideal {p['ideal_ms']:.1f} ms", file=sys.stderr)
        points.append(p)
    data = {"setup": args.worker, "roles": roles_info, "scene": args.scene, "width": args.width,
            "height": args.height, "frames": args.frames, "rounds": args.rounds, "ssr": ssr.as_dict(),
            "points": points, "crossover": crossover(points)}
    with open(args.worker_out, "w", encoding="utf-8") as f:
        json.dump(data, f, default=float)
    return 0


def run(scene=DEFAULT_SCENE, width=640, height=360, loads=(1, 2, 4, 8, 16), setups=SETUPS, frames=8,
        rounds=2, ssr: dict | None = None, progress=None) -> dict:
    say = progress or (lambda s: None)
    out = {"loads": list(loads), "setups": {}}
    for setup in setups:
        t0 = time.perf_counter()
        args = ["--scene", str(scene), "--width", str(width), "--height", str(height),
                "--loads", ",".join(map(str, loads)), "--frames", str(frames), "--rounds", str(rounds)]
        if ssr:
            args += ["--ssr", json.dumps(ssr)]
        res = run_worker("bench.hybrid_load", setup, args)
        res["wall_s"] = time.perf_counter() - t0
        out["setups"][setup] = res
        say(f"hybrid_load {setup}: " + (res.get("error") or res["crossover"]["text"]) + f" ({res['wall_s']:.0f} s)")
    return out


def print_hybrid(res: dict, file=None) -> None:
    from bench.common import print_table

    for setup, r in res["setups"].items():
        if "error" in r:
            print(f"{setup}: {r['error']}", file=file)
            continue
        print(f"{setup}: main {r['roles']['main']}, ssr {r['roles']['ssr']}; {r['width']}x{r['height']}, "
              f"{r['frames']} frames x {r['rounds']} rounds", file=file)
        print_table(r["points"], ["load", "single_ms", "hybrid_ms", "main_stage_ms", "second_stage_ms", "ideal_ms",
                                  "speedup", "ideal_speedup", "efficiency", "bottleneck"], file=file)
        print(f"  crossover: {r['crossover']['text']}", file=file)


def _parse(argv):
    ap = argparse.ArgumentParser(prog="python -m bench.hybrid_load", description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(DEFAULT_SCENE))
    ap.add_argument("--width", type=int)
    ap.add_argument("--height", type=int)
    ap.add_argument("--loads", help="comma-separated light multipliers K (default 1,2,4,8,16)")
    ap.add_argument("--setups", default=",".join(SETUPS))
    ap.add_argument("--frames", type=int, help="frames a run (default 8)")
    ap.add_argument("--rounds", type=int, help="interleaved single/hybrid runs a load (default 2)")
    ap.add_argument("--ssr", help="SsrParams fields as JSON")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", metavar="OUT")
    ap.add_argument("--worker", choices=(*SETUPS, "default"), help=argparse.SUPPRESS)
    ap.add_argument("--worker-out", help=argparse.SUPPRESS)
    ap.add_argument("--worker-timeout", type=float, default=600, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    q = a.quick
    a.width = a.width or (160 if q else 640)
    a.height = a.height or (90 if q else 360)
    a.loads = a.loads or ("1,4" if q else "1,2,4,8,16")
    a.frames = a.frames or (4 if q else 8)
    a.rounds = a.rounds or (1 if q else 2)
    return a


def main(argv=None) -> int:
    a = _parse(argv)
    if a.worker:
        return worker(a)
    res = run(a.scene, a.width, a.height, [int(x) for x in a.loads.split(",")], a.setups.split(","), a.frames,
              a.rounds, json.loads(a.ssr) if a.ssr else None, progress=lambda s: print(s, file=sys.stderr))
    print_hybrid(res)
    if a.json:
        from bench.common import host_info, write_json

        write_json(a.json, {"benchmark": "hybrid_load", "host": host_info(), **res})
    return 0


if __name__ == "__main__":
    sys.exit(main())
