"""G-buffer benchmark: primary rays through our BVH kernel against Embree (trimesh/embreex).

    python -m bench.gbuffer [--quick] [--json OUT] [--width 1280 --height 720]
                            [--scene scenes/heavy.toml] [--device P:D|all ...]

For each device: BVH build time (host, numpy), program build time (apart from the kernel
time), the first launch (PoCL compiles the work-group function then), then the ``gbuffer``
kernel's device time, median of ``--repeats`` (5) after ``--warmup`` (2) runs, from OpenCL
profiling events, and Mrays/s. In the same run: the same primary rays through Embree the way
a Python user calls it, ``trimesh.ray.ray_pyembree.RayMeshIntersector(mesh)
.intersects_first(origins, dirs)`` (and embreex's scene directly), median of the same number
of runs, on the threads Embree uses by default; the ratio ours/Embree; and the fraction of
pixels where both found the same triangle (a cross-check, not a test).

``--quick`` is for CI: a 256x144 image, 1 warm-up, 3 runs. See bench/README.md.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

from bench.common import (
    all_device_specs,
    device_info,
    host_info,
    open_device,
    print_table,
    profile_events,
    time_wall,
    write_json,
)

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_SCENE = ROOT / "scenes" / "heavy.toml"


def _parse(argv):
    ap = argparse.ArgumentParser(prog="python -m bench.gbuffer", description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(DEFAULT_SCENE), help="scene TOML (default scenes/heavy.toml)")
    ap.add_argument("--width", type=int, default=None, help="default 1280 (256 with --quick)")
    ap.add_argument("--height", type=int, default=None, help="default 720 (144 with --quick)")
    ap.add_argument("--device", action="append", default=None, metavar="SPEC",
                    help="P:D, a name substring, cpu/gpu..., or 'all'; repeatable (default: 0:0)")
    ap.add_argument("--repeats", type=int, default=None, help="timed runs (default 5, 3 with --quick)")
    ap.add_argument("--warmup", type=int, default=None, help="untimed runs (default 2, 1 with --quick)")
    ap.add_argument("--quick", action="store_true", help="small image and few runs, for CI")
    ap.add_argument("--lanes", type=int, choices=(1, 8), default=None,
                    help="force the G-buffer path: 8 = 4x2 float8 packets, 1 = a ray a work-item "
                         "(default: the pass's choice, 8 on CPUs)")
    ap.add_argument("--no-embree", action="store_true", help="skip the Embree comparison")
    ap.add_argument("--cold", action="store_true",
                    help="POCL_KERNEL_CACHE=0: program build time without PoCL's on-disk cache")
    ap.add_argument("--json", metavar="OUT", help="write the results as JSON")
    args = ap.parse_args(argv)
    q = args.quick
    args.width = args.width or (256 if q else 1280)
    args.height = args.height or (144 if q else 720)
    args.repeats = args.repeats or (3 if q else 5)
    args.warmup = args.warmup if args.warmup is not None else (1 if q else 2)
    return args


def _load(path: str, width: int, height: int):
    from ssr_cl.bvh import build_bvh
    from ssr_cl.scene import load_scene

    scene = load_scene(path).with_size(width, height)
    t0 = time.perf_counter()
    bvh = build_bvh(scene.triangles)
    bvh_s = time.perf_counter() - t0
    return scene, bvh, bvh_s


def bench_device(spec, scene, bvh, warmup: int, repeats: int, lanes: int | None = None) -> dict:
    """Our G-buffer pass on one device: build, first launch, median kernel time."""
    import pyopencl as cl

    from ssr_cl.camera import CameraMatrices
    from ssr_cl.passes.base import LOCAL_SIZE, global_size
    from ssr_cl.passes.gbuffer import GBufferPass
    from ssr_cl.stage import DeviceStage

    dev = open_device(spec)
    w, h = scene.camera.width, scene.camera.height
    gpass = GBufferPass()
    t0 = time.perf_counter()
    stage = DeviceStage(dev, scene, bvh, {"gbuffer": gpass}, ["gbuffer"], w, h, settings=None)
    upload_s = time.perf_counter() - t0
    features = {} if lanes is None else {"gbuffer_lanes": lanes}
    stage.ctx.features = features
    t0 = time.perf_counter()
    stage.programs.program("gbuffer", gpass.defines(features, dev.info.cl_device))
    build_s = time.perf_counter() - t0
    from ssr_cl.programs import kernel_dir

    options = [[*k[1], "-I", str(kernel_dir())] for k in stage.programs.build_seconds]
    cam = CameraMatrices.from_camera(scene.camera)
    stage.set_camera(cam).wait()

    t0 = time.perf_counter()
    ev = stage.run("gbuffer")
    ev.wait()
    first_s = time.perf_counter() - t0
    timing = profile_events(lambda: stage.run("gbuffer"), warmup=warmup, repeats=repeats)
    # wall clock of one launch, for the launch overhead
    t0 = time.perf_counter()
    stage.run("gbuffer").wait()
    wall_ms = (time.perf_counter() - t0) * 1e3

    cl.wait_for_events(stage.read(["depth", "prim"]))
    prim = stage.host["prim"].copy()
    lanes = gpass.lanes(features, dev.info.cl_device)
    if hasattr(gpass, "launch_shape"):
        gsize, lsize = gpass.launch_shape(w, h, lanes, stage.ctx.local)
    else:
        gsize, lsize = global_size(w, h), LOCAL_SIZE
    return {
        "device": device_info(dev),
        "upload_s": upload_s,
        "program_build_s": build_s,
        "program_build_options": options,
        "pocl_kernel_cache": os.environ.get("POCL_KERNEL_CACHE", "default (on)"),
        "first_launch_s": first_s,
        "kernel": timing.as_dict(),
        "kernel_ms": timing.median,
        "wall_one_launch_ms": wall_ms,
        "mrays_per_s": w * h / (timing.median * 1e3),
        "lanes": lanes,
        "launch": {"global": list(gsize), "local": list(lsize)},
        "hit_fraction": float((prim >= 0).mean()),
        "_prim": prim,
    }


def bench_embree(scene, warmup: int, repeats: int) -> dict:
    """The same primary rays through Embree, as trimesh and embreex users call it."""
    import trimesh
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    from ssr_cl.camera import CameraMatrices

    cam = CameraMatrices.from_camera(scene.camera)
    dirs = np.ascontiguousarray(cam.primary_directions().reshape(-1, 3))
    origins = np.ascontiguousarray(np.broadcast_to(cam.position, dirs.shape))
    tris = scene.triangles.astype(np.float64)
    mesh = trimesh.Trimesh(vertices=tris.reshape(-1, 3),
                           faces=np.arange(len(tris) * 3).reshape(-1, 3), process=False)
    intersector = RayMeshIntersector(mesh)
    t0 = time.perf_counter()
    _ = intersector._scene  # the embreex scene is built lazily on first use: time it apart
    scene_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    intersector.intersects_first(origins, dirs)  # the first call, timed apart
    first_s = time.perf_counter() - t0
    timing, prim = time_wall(lambda: intersector.intersects_first(origins, dirs),
                             warmup=max(0, warmup - 1), repeats=repeats)

    # embreex directly: float32 arrays made once, no unitize / rescale per call
    wrap = intersector._scene
    o32 = ((origins - wrap.origin) * wrap.scale).astype(np.float32)
    d32 = (dirs / np.linalg.norm(dirs, axis=1, keepdims=True)).astype(np.float32)
    direct, prim_direct = time_wall(lambda: wrap.scene.run(o32, d32), warmup=1, repeats=repeats)
    n = len(dirs)
    return {
        "api": "trimesh.ray.ray_pyembree.RayMeshIntersector.intersects_first",
        "scene_build_s": scene_s,
        "first_call_s": first_s,
        "trimesh": timing.as_dict(),
        "trimesh_ms": timing.median,
        "trimesh_mrays_per_s": n / (timing.median * 1e3),
        "embreex_direct": direct.as_dict(),
        "embreex_direct_ms": direct.median,
        "embreex_direct_mrays_per_s": n / (direct.median * 1e3),
        "hit_fraction": float((np.asarray(prim) >= 0).mean()),
        "_prim": np.asarray(prim).reshape(cam.height, cam.width),
    }


def main(argv=None) -> int:
    args = _parse(argv)
    if args.cold:
        os.environ["POCL_KERNEL_CACHE"] = "0"  # read when PoCL loads, below
    specs = args.device or [None]
    if "all" in specs:
        specs = all_device_specs()

    scene, bvh, bvh_s = _load(args.scene, args.width, args.height)
    w, h = args.width, args.height
    print(f"scene {args.scene}: {len(scene.triangles):,} triangles, {w}x{h} = {w * h:,} rays; "
          f"BVH {bvh.node_count:,} nodes, depth {bvh.depth}, leaves {bvh.leaf_count:,} "
          f"(mean {bvh.leaf_size_mean:.2f}), built in {bvh_s:.2f} s")

    runs = []
    for spec in specs:
        r = bench_device(spec, scene, bvh, args.warmup, args.repeats, args.lanes)
        d = r["device"]
        print(f"  {d['index']} {d['name']} / {d['platform_version']}: "
              f"{r['kernel_ms']:.1f} ms, {r['mrays_per_s']:.1f} Mrays/s")
        runs.append(r)

    embree = None
    if not args.no_embree:
        embree = bench_embree(scene, args.warmup, args.repeats)
        print(f"  Embree (trimesh): {embree['trimesh_ms']:.1f} ms, "
              f"{embree['trimesh_mrays_per_s']:.1f} Mrays/s")

    rows = []
    for r in runs:
        d = r["device"]
        row = {
            "device": f"{d['index']} {d['name']}",
            "lanes": r["lanes"],
            "pocl": d["pocl_version"] or d["platform_version"],
            "prog_build_s": r["program_build_s"],
            "first_launch_s": r["first_launch_s"],
            "kernel_ms": r["kernel_ms"],
            "min_ms": r["kernel"]["min_ms"],
            "Mrays/s": r["mrays_per_s"],
            "cpu_ms": r["kernel"]["process_cpu_ms"],
        }
        if embree:
            r["ratio_vs_embree_trimesh"] = r["mrays_per_s"] / embree["trimesh_mrays_per_s"]
            r["ratio_vs_embree_direct"] = r["mrays_per_s"] / embree["embreex_direct_mrays_per_s"]
            ours, ref = r["_prim"], embree["_prim"]
            r["same_triangle_fraction"] = float((ours == ref).mean())
            row["ours/embree"] = r["ratio_vs_embree_trimesh"]
            row["same_tri"] = r["same_triangle_fraction"]
        rows.append(row)
    if embree:
        rows.append({"device": "Embree via trimesh", "pocl": "-",
                     "prog_build_s": embree["scene_build_s"], "first_launch_s": embree["first_call_s"],
                     "kernel_ms": embree["trimesh_ms"], "min_ms": embree["trimesh"]["min_ms"],
                     "Mrays/s": embree["trimesh_mrays_per_s"], "ours/embree": 1.0,
                     "cpu_ms": embree["trimesh"]["process_cpu_ms"]})
        rows.append({"device": "Embree (embreex direct)", "pocl": "-",
                     "kernel_ms": embree["embreex_direct_ms"],
                     "min_ms": embree["embreex_direct"]["min_ms"],
                     "Mrays/s": embree["embreex_direct_mrays_per_s"],
                     "cpu_ms": embree["embreex_direct"]["process_cpu_ms"]})
    print()
    print(f"G-buffer {w}x{h}, {len(scene.triangles):,} triangles; median of {args.repeats} after "
          f"{args.warmup} warm-up (ours: OpenCL profiling events; Embree: wall clock; "
          f"prog_build_s for Embree = scene build; cpu_ms = process CPU time a run, all threads)")
    print_table(rows, ["device", "lanes", "pocl", "prog_build_s", "first_launch_s", "kernel_ms", "min_ms",
                       "Mrays/s", "cpu_ms", "ours/embree", "same_tri"])

    if args.json:
        for r in runs:
            r.pop("_prim", None)
        if embree:
            embree.pop("_prim", None)
        data = {
            "benchmark": "gbuffer",
            "argv": sys.argv[1:] if argv is None else list(argv),
            "scene": args.scene,
            "width": w,
            "height": h,
            "rays": w * h,
            "triangles": int(len(scene.triangles)),
            "warmup": args.warmup,
            "repeats": args.repeats,
            "bvh": {"build_s": bvh_s, "nodes": bvh.node_count, "depth": bvh.depth,
                    "leaves": bvh.leaf_count, "leaf_size_mean": bvh.leaf_size_mean,
                    "leaf_size_max": bvh.leaf_size_max},
            "host": host_info(),
            "runs": runs,
            "embree": embree,
        }
        path = write_json(args.json, data)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
