"""The EXR writer's limit: the same channels written with nothing else running.

    python -m bench.exr_anchor [--scene scenes/mirror_floor.toml] [--width 1280 --height 720]
                               [--repeats 3] [--compressions none,zip,...] [--jobs 1,2]
                               [--quick] [--json OUT]

One frame of the scene is rendered once (every output group), then, with no renderer running:

1. every compression x {all AOVs, beauty only} x {float, --half}: ``ssr_cl.exr.write_exr``
   (OpenEXR's binding, planar channels), wall and process-CPU milliseconds (medians of
   ``--repeats``, the variants interleaved round-robin so that a neighbour's load hits them
   alike) and the file size;
2. the writer this project used before (OpenImageIO: channels interleaved into one float32
   buffer, half channels converted by the library), float and half, zip, with its
   ``oiio:threads`` at 0 (its default), 1 and 2: why ``--half`` was slower than float;
3. the anchor a sequence is held against: ``N`` files at once (``--jobs``), as ``N`` threads
   (what ``--writers N`` does; the bindings release the GIL), as ``N`` processes (forked, the
   channels inherited, nothing shipped: an upper bound for a process pool), and as one file at
   a time with OpenEXR's own thread pool of ``N``; frames per second of each.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
COMPRESSIONS = ("none", "rle", "zips", "zip", "piz", "pxr24", "b44", "dwaa", "dwab")


def render_channels(scene_path, width, height, main=None):
    """Every output group of one frame, as ``write_exr`` takes them."""
    from ssr_cl import devices
    from ssr_cl.frames import frame_channels
    from ssr_cl.pipeline import SingleSchedule
    from ssr_cl.scene import load_scene
    from ssr_cl.settings import RenderSettings

    scene = load_scene(scene_path).with_size(width, height)
    roles = devices.choose_roles(devices.list_devices(), main, None)
    frame = SingleSchedule(scene, RenderSettings(), roles).render()
    return frame_channels(frame), roles.main.label


def oiio_write(path, channels, half, compression="zip", threads=0):
    """The writer of earlier releases: interleave into float32, let OpenImageIO convert."""
    import OpenImageIO as oiio

    from ssr_cl.exr import FLOAT32_CHANNELS, _ordered_names

    names = _ordered_names(channels)
    h, w = channels[names[0]].shape
    spec = oiio.ImageSpec(w, h, len(names), oiio.TypeFloat)
    spec.channelnames = tuple(names)
    if half:
        spec.channelformats = tuple(oiio.TypeFloat if n in FLOAT32_CHANNELS else oiio.TypeHalf for n in names)
    spec.attribute("compression", compression)
    if threads:
        spec.attribute("oiio:threads", threads)
    pixels = np.ascontiguousarray(np.stack([channels[n] for n in names], axis=-1))
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec) and out.write_image(pixels), out.geterror()
    out.close()


def timed(fn):
    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    return (time.perf_counter() - wall) * 1e3, (time.process_time() - cpu) * 1e3


def round_robin(variants: dict, repeats: int) -> dict:
    """name -> {wall_ms, cpu_ms} medians; every round runs every variant once."""
    samples = {k: ([], []) for k in variants}
    for _ in range(repeats):
        for name, fn in variants.items():
            w, c = timed(fn)
            samples[name][0].append(w)
            samples[name][1].append(c)
    return {k: {"wall_ms": statistics.median(w), "cpu_ms": statistics.median(c), "wall_samples_ms": w}
            for k, (w, c) in samples.items()}


def _write_many(kind, n, channels, half, compression, folder):
    """``n`` files at once as threads or processes; returns the wall seconds."""
    from ssr_cl.exr import write_exr

    paths = [Path(folder) / f"{kind}{i}.exr" for i in range(n)]
    start = time.perf_counter()
    if kind == "threads":
        ts = [threading.Thread(target=write_exr, args=(p, channels), kwargs={"half": half, "compression": compression})
              for p in paths]
        for t in ts:
            t.start()
        for t in ts:
            t.join()
    else:
        ctx = multiprocessing.get_context("fork")
        ps = [ctx.Process(target=write_exr, args=(p, channels), kwargs={"half": half, "compression": compression})
              for p in paths]
        for p in ps:
            p.start()
        for p in ps:
            p.join()
            assert p.exitcode == 0
    return time.perf_counter() - start


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(ROOT / "scenes" / "mirror_floor.toml"))
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--compressions", default=",".join(COMPRESSIONS))
    ap.add_argument("--jobs", default="1,2", help="files at once for the anchor (comma list)")
    ap.add_argument("--main-device", help="the device that renders the one frame (SPEC)")
    ap.add_argument("--quick", action="store_true", help="CI: 160x90, zip and none, 1 repeat")
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    if args.quick:
        args.width, args.height, args.repeats, args.compressions, args.jobs = 160, 90, 1, "none,zip", "1,2"

    import OpenEXR

    from bench.common import host_info, print_table, write_json
    from ssr_cl.exr import GROUPS, write_exr

    channels, device = render_channels(args.scene, args.width, args.height, args.main_device)
    beauty = {c: channels[c] for c in GROUPS["beauty"]}
    comps = [c.strip() for c in args.compressions.split(",") if c.strip()]
    jobs = [int(j) for j in args.jobs.split(",")]
    print(f"{args.width}x{args.height}, {len(channels)} channels, rendered on {device}; "
          f"load average {os.getloadavg()[0]:.2f}", file=sys.stderr)
    with tempfile.TemporaryDirectory(prefix="exr_anchor") as folder:
        def path(name):
            return Path(folder) / f"{name}.exr"

        variants, files = {}, {}
        for groups, chans in (("all", channels), ("beauty", beauty)):
            for comp in comps:
                for half in (False, True):
                    name = f"{groups} {comp} {'half' if half else 'float'}"
                    files[name] = path(name.replace(" ", "_"))
                    variants[name] = (lambda p=files[name], c=chans, cm=comp, h=half:
                                      write_exr(p, c, half=h, compression=cm))
        for half in (False, True):
            for threads in (0, 1, 2):
                name = f"all zip {'half' if half else 'float'} (OpenImageIO, before, oiio:threads {threads})"
                files[name] = path(f"oiio_{half}_{threads}")
                variants[name] = lambda p=files[name], h=half, t=threads: oiio_write(p, channels, h, threads=t)
        results = round_robin(variants, args.repeats)
        rows = []
        for name, r in results.items():
            r["bytes"] = files[name].stat().st_size
            groups, comp, fmt = name.split(" ")[:3]
            rows.append({"groups": groups, "compression": comp, "format": fmt,
                         "writer": name.split("(")[1].rstrip(")") if "before" in name else "OpenEXR",
                         "wall ms": r["wall_ms"], "cpu ms": r["cpu_ms"], "MB": r["bytes"] / 1e6})
        print_table(rows, ["groups", "compression", "format", "writer", "wall ms", "cpu ms", "MB"])

        anchor = {}
        for comp in ("zip",) if "zip" in comps else comps[:1]:
            for half in (False, True):
                for n in jobs:
                    for kind in ("threads", "processes"):
                        secs = statistics.median(_write_many(kind, n, channels, half, comp, folder)
                                                 for _ in range(args.repeats))
                        anchor[f"{kind} {n} {comp} {'half' if half else 'float'}"] = {"frames_per_s": n / secs}
                    OpenEXR.set_global_thread_count(n)
                    secs = statistics.median(timed(lambda: write_exr(path("pool"), channels, half=half,
                                                                     compression=comp))[0] / 1e3
                                             for _ in range(args.repeats))
                    OpenEXR.set_global_thread_count(0)
                    anchor[f"openexr-pool {n} {comp} {'half' if half else 'float'}"] = {"frames_per_s": 1 / secs}
        print_table([{"anchor (all AOVs)": k, "frames/s": v["frames_per_s"]} for k, v in anchor.items()],
                    ["anchor (all AOVs)", "frames/s"])
    if args.json:
        write_json(args.json, {"size": [args.width, args.height], "channels": len(channels), "device": device,
                               "repeats": args.repeats, "writes": results, "anchor": anchor, "host": host_info()})
    return 0


if __name__ == "__main__":
    sys.exit(main())
