"""Every pass kernel and every copy of a frame, timed from OpenCL profiling events.

    python -m bench.kernels [--quick] [--json OUT] [--scene S] [--width W --height H] [--device SPEC]

Passes (one device, ``SingleDeviceRenderer`` with the reference on): gbuffer, lighting, pack,
ssr per method (``linear`` = ssr_linear8, ``linear-scalar`` = ssr_linear, ``dda``), merge,
reference; each the median of ``repeats`` after ``warmup`` runs of the pass alone on the frame's
buffers, with program build time apart (``ProgramCache.build_seconds``, and the first launch,
where PoCL compiles the work-group function). Throughput: Mpix/s for all; Mrays/s for the
passes that trace (gbuffer: one primary ray a pixel; lighting: a shadow ray per lit geometry
pixel and shadowed light; reference: a mirror ray per reflective pixel plus its shadow rays);
Msteps/s for SSR (steps counted by the debug build); GB/s = bytes of the pass's ports read and
written once / time (a lower bound of its traffic), set beside the device's stream bandwidth
(bench.limits) when the caller gives it.

Copies: a hybrid run (``HybridSchedule``, lag 0) with both roles on the same device in two
contexts, so that the copies are the Shared Data path of a real frame: main -> shared (the
packed inputs), shared -> SSR device, SSR device -> shared (the reflection), shared -> main,
and the read-back of the output images; median over the frames after the first, bytes from
``bytes_per_frame``. The frame itself: single-device wall time (median) beside the sum of its
passes.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from bench.common import device_info, host_info, open_device, print_table, profile_events, write_json

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_SCENE = ROOT / "scenes" / "mirror_floor.toml"


def _port_bytes(obj, w, h) -> int:
    return sum(p.nbytes(w, h) for p in (*obj.inputs, *obj.outputs))


def bench_passes(device, scene, warmup: int = 2, repeats: int = 5, settings=None) -> dict:
    """Every pass of ``scene`` on ``device`` (an opened ``ssr_cl.devices.Device``)."""
    from ssr_cl.passes.base import timed_events
    from ssr_cl.passes.ssr import SsrPass
    from ssr_cl.renderer import SingleDeviceRenderer
    from ssr_cl.settings import RenderSettings
    from ssr_cl.sweep import _SsrRunner

    # the pack as its own pass, so that each kernel has its row (frames fuse it into lighting's
    # tail: bench.frame_budget times the frame as it runs)
    settings = settings or RenderSettings(reference=True, fuse_pack=False)
    t0 = time.perf_counter()
    r = SingleDeviceRenderer(device, scene, settings)
    setup_s = time.perf_counter() - t0
    builds = [{"program": k[0], "options": list(k[1]), "build_s": v} for k, v in r.stage.programs.build_seconds.items()]
    t0 = time.perf_counter()
    frame = r.render()
    first_frame_s = time.perf_counter() - t0
    frames = [r.render().timings_ms for _ in range(max(2, repeats))]
    w, h = r.width, r.height
    npix = w * h
    img = frame.images
    geometry = np.isfinite(img["depth"]) & (img["depth"] > 0)
    reflective = geometry & (img["orm"][1] < settings.roughness_cutoff)
    shadowed = sum(1 for L in scene.lights if getattr(L, "shadows", False))
    stage = r.stage
    rows = []

    def add(name, kernel, enqueue, obj, rays=None, steps=None, first_s=None):
        t = profile_events(enqueue, warmup, repeats)
        ms = t.median
        nbytes = _port_bytes(obj, w, h)
        rows.append({
            "pass": name, "kernel": kernel, "timing": t.as_dict(), "ms": ms, "min_ms": t.min,
            "mpix_s": npix / (ms * 1e3), "bytes": nbytes, "gb_s": nbytes / (ms * 1e-3) / 1e9,
            "mrays_s": rays / (ms * 1e3) if rays else None, "rays": rays,
            "msteps_s": steps / (ms * 1e3) if steps else None, "steps": steps,
            "first_launch_s": first_s,
        })

    for name in r.plan.passes:
        obj = stage.passes[name]
        rays = {"gbuffer": npix,
                "lighting": int(geometry.sum()) * shadowed or None,
                "reference": int(reflective.sum()) * (1 + shadowed)}.get(name)
        if name == "ssr":
            continue
        # a pass of several kernels (the pyramids) is timed as all of them (EventChain)
        add(name, getattr(obj, "kernel_file", name),
            lambda n=name: timed_events(stage.passes[n], stage.run(n)), obj, rays)

    runner = _SsrRunner(stage, w, h)
    ssr_variants = [("linear", "linear", dict(lanes=8)), ("linear-scalar", "linear", dict(lanes=1)),
                    ("dda", "dda", {}), ("hiz", "hiz", dict(lanes=8)), ("hiz-scalar", "hiz", dict(lanes=1))]
    if "ssr" in r.plan.passes:
        params = settings.ssr
        for label, method, kw in ssr_variants:
            p = SsrPass(method, params, **kw)
            before = set(stage.programs.build_seconds)
            t0 = time.perf_counter()
            runner._run(p, stage.images)[-1].wait()  # hiz: its pyramid first, timed with it
            first = time.perf_counter() - t0
            for k, v in stage.programs.build_seconds.items():
                if k not in before:
                    builds.append({"program": k[0], "options": list(k[1]), "build_s": v})
            steps = int(runner.outputs(method, params)["ssr_steps"][reflective].sum())
            add(f"ssr ({label})", p.kernel_name, lambda p=p: runner._run(p, stage.images), p,
                None, steps, first)
    return {
        "scene": str(scene.source), "width": w, "height": h, "pixels": npix,
        "geometry_pixels": int(geometry.sum()), "reflective_pixels": int(reflective.sum()),
        "lights": len(scene.lights), "shadowed_lights": shadowed,
        "ssr_params": settings.ssr.as_dict(), "ssr_method_in_frame": settings.ssr_method,
        "device": device_info(device), "setup_s": setup_s, "first_frame_s": first_frame_s,
        "builds": builds, "passes": rows,
        "frame": {
            "wall_ms": statistics.median(f["frame_wall"] for f in frames),
            "sum_of_passes_ms": statistics.median(
                sum(v for k, v in f.items() if k not in ("frame_wall", "readback")) for f in frames),
            "readback_ms": statistics.median(f["readback"] for f in frames),
            "samples": frames,
        },
    }


COPY_KEYS = (("download_to_shared", "main -> shared (packed SSR inputs)", "to_ssr"),
             ("upload_to_ssr", "shared -> SSR device", "to_ssr"),
             ("download_from_ssr", "SSR device -> shared (reflection)", "to_main"),
             ("upload_from_shared", "shared -> main", "to_main"),
             ("readback", "main -> host (output images)", None))


def bench_copies(info, scene, frames: int = 6) -> dict:
    """The copies of a lag-0 hybrid frame with both roles on device ``info`` (a DeviceInfo)."""
    from ssr_cl.devices import Roles
    from ssr_cl.pipeline import HybridSchedule
    from ssr_cl.settings import RenderSettings

    settings = RenderSettings(mode="hybrid", lag=0)
    sched = HybridSchedule(scene, settings, Roles(info, info, "bench: two contexts on one device"),
                           warn=lambda m: None)
    timings = [f.timings_ms for _, f in sched.frames(frames, lag=0)]
    body = timings[1:] if len(timings) > 1 else timings
    bpf = sched.bytes_per_frame
    readback_bytes = sum(sched.main_stage.host[n].nbytes for n in sched.wanted)
    rows = []
    for key, label, direction in COPY_KEYS:
        vals = [t[key] for t in body if key in t]
        if not vals:
            continue
        ms = statistics.median(vals)
        nbytes = bpf[direction] if direction else readback_bytes
        rows.append({"copy": key, "what": label, "ms": ms, "min_ms": min(vals), "bytes": nbytes,
                     "gb_s": nbytes / (ms * 1e-3) / 1e9 if ms > 0 else None, "samples_ms": vals})
    px = scene.camera.width * scene.camera.height
    return {"bytes_per_frame": bpf, "bytes_per_pixel": {k: v / px for k, v in bpf.items()},
            "frames": frames, "copies": rows,
            "hybrid_lag0_frame_ms": statistics.median(t["frame_wall"] for t in body)}


def run(scene_path=DEFAULT_SCENE, width=640, height=360, spec=None, warmup=2, repeats=5,
        copy_frames=6, stream_gb_s=None) -> dict:
    from ssr_cl.scene import load_scene

    scene = load_scene(str(scene_path)).with_size(width, height)
    dev = open_device(spec)
    out = bench_passes(dev, scene, warmup, repeats)
    out["copies"] = bench_copies(dev.info, scene, copy_frames)
    if stream_gb_s:
        for r in out["passes"]:
            r["fraction_of_stream"] = r["gb_s"] / stream_gb_s
        for r in out["copies"]["copies"]:
            r["fraction_of_stream"] = (r["gb_s"] or 0) / stream_gb_s
    return out


def print_kernels(res: dict, file=None) -> None:
    print(f"passes: {res['scene']} {res['width']}x{res['height']} on {res['device']['index']} "
          f"{res['device']['name']} (PoCL {res['device']['pocl_version']})", file=file)
    print_table(res["passes"], ["pass", "kernel", "ms", "min_ms", "mpix_s", "mrays_s", "msteps_s", "gb_s",
                                "fraction_of_stream", "first_launch_s"], file=file)
    print(file=file)
    print(f"copies (bytes a frame: {res['copies']['bytes_per_frame']})", file=file)
    print_table(res["copies"]["copies"], ["copy", "what", "ms", "min_ms", "bytes", "gb_s"], file=file)
    f = res["frame"]
    print(f"single-device frame: {f['wall_ms']:.1f} ms wall, passes {f['sum_of_passes_ms']:.1f} ms, "
          f"read-back {f['readback_ms']:.1f} ms", file=file)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.kernels", description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(DEFAULT_SCENE))
    ap.add_argument("--width", type=int)
    ap.add_argument("--height", type=int)
    ap.add_argument("--device", metavar="SPEC")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", metavar="OUT")
    a = ap.parse_args(argv)
    w, h = a.width or (160 if a.quick else 640), a.height or (90 if a.quick else 360)
    res = run(a.scene, w, h, a.device, 1 if a.quick else 2, 3 if a.quick else 5, 3 if a.quick else 6)
    print_kernels(res)
    if a.json:
        write_json(a.json, {"benchmark": "kernels", "host": host_info(), **res})
    return 0


if __name__ == "__main__":
    sys.exit(main())
