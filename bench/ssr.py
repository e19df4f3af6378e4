"""SSR benchmark: the ray-march kernels at 1280x720 on a real G-buffer, in marched steps/s.

    python -m bench.ssr [--quick] [--json OUT] [--width 1280 --height 720]
                        [--scene scenes/mirror_floor.toml] [--device SPEC ...|all]
                        [--repeats 5] [--warmup 2] [--variant NAME ...]

The G-buffer is rendered once through the real passes (``SingleDeviceRenderer``: G-buffer,
lighting, pack) on the first device, and the pack outputs (``ssr_depth``, ``ssr_normal``,
``ssr_material``, ``ssr_color``) are read back; every device then gets the same packed inputs.
Per device and SSR variant (``linear`` = scalar ``ssr_linear``, ``linear8`` = the float8
``ssr_linear8``, ``dda``; ``linear8-setup`` is ``linear8`` with ``max_steps=1``: the cost of
the per-pixel setup and the writes alone) the kernel's device time, median of ``--repeats``
(5) runs after ``--warmup`` (2), from OpenCL profiling events, with the variants interleaved
run by run (the machine is shared and noisy); the marched steps come from the debug build's
``ssr_steps`` output of one run (summed over the image; refinement steps are not counted),
and Gsteps/s = steps / time of the plain (non-debug) kernel.

The gather baseline, ``gather_probe`` (kernels/bench_probe.cl), is the bare loop of a march:
64 dependent depth gathers a pixel, float8 lanes over 8 pixels, no setup: it shows what the
device can do. ``--quick`` is for CI: 256x144, 1 warm-up, 3 runs. See bench/README.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from bench.common import (
    Timing,
    all_device_specs,
    device_info,
    event_ms,
    host_info,
    open_device,
    print_table,
    write_json,
)

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_SCENE = ROOT / "scenes" / "mirror_floor.toml"
PROBE_STEPS = 64

# name -> (SsrPass method, lanes, SsrParams changes)
VARIANTS = {
    "linear": ("linear", 1, {}),
    "linear8": ("linear", 8, {}),
    "dda": ("dda", 1, {}),
    "linear8-setup": ("linear", 8, {"max_steps": 1}),
}


def _parse(argv):
    ap = argparse.ArgumentParser(prog="python -m bench.ssr", description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(DEFAULT_SCENE), help="scene TOML (default scenes/mirror_floor.toml)")
    ap.add_argument("--width", type=int, default=None, help="default 1280 (256 with --quick)")
    ap.add_argument("--height", type=int, default=None, help="default 720 (144 with --quick)")
    ap.add_argument("--device", action="append", default=None, metavar="SPEC",
                    help="P:D, a name substring, cpu/gpu..., or 'all'; repeatable (default: all)")
    ap.add_argument("--variant", action="append", default=None, choices=sorted(VARIANTS),
                    help="SSR variants to run, repeatable (default: all)")
    ap.add_argument("--repeats", type=int, default=None, help="timed runs (default 5, 3 with --quick)")
    ap.add_argument("--warmup", type=int, default=None, help="untimed runs (default 2, 1 with --quick)")
    ap.add_argument("--quick", action="store_true", help="small image and few runs, for CI")
    ap.add_argument("--json", metavar="OUT", help="write the results as JSON")
    args = ap.parse_args(argv)
    q = args.quick
    args.width = args.width or (256 if q else 1280)
    args.height = args.height or (144 if q else 720)
    args.repeats = args.repeats or (3 if q else 5)
    args.warmup = args.warmup if args.warmup is not None else (1 if q else 2)
    return args


def render_packed(scene_path: str, width: int, height: int, spec: str | None):
    """The packed SSR inputs of one frame of the scene, through the real passes."""
    import pyopencl as cl

    from ssr_cl.renderer import SingleDeviceRenderer
    from ssr_cl.scene import load_scene
    from ssr_cl.settings import RenderSettings

    scene = load_scene(scene_path).with_size(width, height)
    renderer = SingleDeviceRenderer(open_device(spec), scene, RenderSettings())
    frame = renderer.render()
    stage = renderer.stage
    names = ("ssr_depth", "ssr_normal", "ssr_material", "ssr_color")
    missing = [n for n in names if n not in stage.images]
    if missing:
        raise SystemExit(f"bench.ssr: scene {scene_path} runs no SSR pass (no reflective material)")
    cl.wait_for_events(stage.read(names))
    return frame.camera, {n: stage.host[n].copy() for n in names}


class SsrRig:
    """One SSR variant on one device, its inputs uploaded, ready to launch."""

    def __init__(self, dev, cam, packed, variant: str, debug: bool = False):
        import pyopencl as cl

        from ssr_cl.passes.base import PassContext, allocate
        from ssr_cl.passes.ssr import SsrParams, SsrPass
        from ssr_cl.programs import ProgramCache

        method, lanes, changes = VARIANTS[variant]
        self.params = SsrParams().replace(**changes)
        self.pas = SsrPass(method, self.params, debug=debug, lanes=lanes)
        W, H = cam.width, cam.height
        self.W, self.H, self.dev = W, H, dev
        cbuf = cl.Buffer(dev.context, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR, hostbuf=cam.pack())
        self.ctx = PassContext(dev.queue, ProgramCache(dev.context), W, H, cbuf, None, None)
        self.images = allocate(dev.context, self.pas.inputs + self.pas.outputs, W, H)
        for port in self.pas.inputs:
            cl.enqueue_copy(dev.queue, self.images[port.name],
                            np.ascontiguousarray(packed[port.name], port.dtype))
        dev.queue.finish()

    def run(self):
        return self.pas.run(self.ctx, self.images)

    def read(self) -> dict[str, np.ndarray]:
        import pyopencl as cl

        out = {}
        for port in self.pas.outputs:
            out[port.name] = port.empty(self.W, self.H)
            cl.enqueue_copy(self.dev.queue, out[port.name], self.images[port.name])
        return out


class ProbeRig:
    """gather_probe (kernels/bench_probe.cl) over the same depth plane."""

    def __init__(self, dev, packed, steps: int = PROBE_STEPS, step_px: float = 1.0):
        import pyopencl as cl

        from ssr_cl.passes.base import global_size, local_size
        from ssr_cl.programs import ProgramCache

        depth = np.ascontiguousarray(packed["ssr_depth"], np.float32)
        self.H, self.W = depth.shape
        self.steps = steps
        mf = cl.mem_flags
        self.depth = cl.Buffer(dev.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=depth)
        self.count = cl.Buffer(dev.context, mf.READ_WRITE, size=4 * self.W * self.H)
        self.kernel = ProgramCache(dev.context).kernel("bench_probe", "gather_probe")
        self.kernel.set_args(np.int32(self.W), np.int32(self.H), np.int32(steps), np.float32(step_px),
                            self.depth, self.count)
        self.lsize = local_size(dev.info.cl_device)  # as the passes launch on this device
        self.gsize = global_size(-(-self.W // 8), self.H, self.lsize)
        self.dev = dev

    def run(self):
        import pyopencl as cl

        return cl.enqueue_nd_range_kernel(self.dev.queue, self.kernel, self.gsize, self.lsize)


def interleaved(rigs: dict, warmup: int, repeats: int) -> dict[str, Timing]:
    """Warm-up every rig, then time them round-robin, one run each per round."""
    for _ in range(max(0, warmup)):
        for rig in rigs.values():
            rig.run().wait()
    samples = {k: [] for k in rigs}
    for _ in range(max(1, repeats)):
        for k, rig in rigs.items():
            ev = rig.run()
            ev.wait()
            samples[k].append(event_ms(ev))
    return {k: Timing(v, warmup, "opencl-profiling") for k, v in samples.items()}


def bench_device(spec, cam, packed, variants, warmup: int, repeats: int) -> dict:
    dev = open_device(spec)
    rigs, stats = {}, {}
    for v in variants:
        dbg = SsrRig(dev, cam, packed, v, debug=True)
        dbg.run().wait()
        out = dbg.read()
        steps = int(out["ssr_steps"].astype(np.int64).sum())
        status = np.bincount(out["ssr_status"].ravel(), minlength=7)
        stats[v] = {"marched_steps": steps, "status_counts": status.tolist(),
                    "marching_pixels": int((out["ssr_status"] != 0).sum()),
                    "params": dbg.params.as_dict(), "kernel_name": dbg.pas.kernel_name}
        rigs[v] = SsrRig(dev, cam, packed, v)
    rigs["gather_probe"] = ProbeRig(dev, packed)
    npix = cam.width * cam.height
    stats["gather_probe"] = {"marched_steps": PROBE_STEPS * npix, "kernel_name": "gather_probe",
                             "steps_per_pixel": PROBE_STEPS}
    timings = interleaved(rigs, warmup, repeats)
    results = {}
    for k, t in timings.items():
        r = dict(stats[k])
        r["kernel"] = t.as_dict()
        r["kernel_ms"] = t.median
        r["gsteps_per_s"] = r["marched_steps"] / (t.median * 1e6)
        r["mpix_per_s"] = npix / (t.median * 1e3)
        results[k] = r
    return {"device": device_info(dev), "variants": results}


def main(argv=None) -> int:
    args = _parse(argv)
    variants = args.variant or list(VARIANTS)
    specs = args.device or ["all"]
    if "all" in specs:
        specs = all_device_specs()
    cam, packed = render_packed(args.scene, args.width, args.height, specs[0])
    w, h = args.width, args.height
    print(f"scene {args.scene} at {w}x{h}: "
          f"{int(np.isfinite(packed['ssr_depth']).sum()):,} geometry pixels")

    runs = []
    rows = []
    for spec in specs:
        r = bench_device(spec, cam, packed, variants, args.warmup, args.repeats)
        runs.append(r)
        d = r["device"]
        for k, v in r["variants"].items():
            rows.append({"device": f"{d['index']} {d['name']}", "pocl": d["pocl_version"] or d["platform_version"],
                         "variant": k, "kernel_ms": v["kernel_ms"], "min_ms": v["kernel"]["min_ms"],
                         "Msteps": v["marched_steps"] / 1e6, "Gsteps/s": v["gsteps_per_s"],
                         "Mpix/s": v["mpix_per_s"]})
    print()
    print(f"SSR {w}x{h}; median of {args.repeats} after {args.warmup} warm-up, interleaved "
          f"(OpenCL profiling events); steps from the debug build's ssr_steps; gather_probe = "
          f"{PROBE_STEPS} float8 depth gathers a pixel, no setup")
    print_table(rows, ["device", "pocl", "variant", "kernel_ms", "min_ms", "Msteps", "Gsteps/s", "Mpix/s"])
    if args.json:
        data = {
            "benchmark": "ssr",
            "argv": sys.argv[1:] if argv is None else list(argv),
            "scene": args.scene,
            "width": w,
            "height": h,
            "warmup": args.warmup,
            "repeats": args.repeats,
            "probe_steps": PROBE_STEPS,
            "runs": runs,
            "host": host_info(),
        }
        path = write_json(args.json, data)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
