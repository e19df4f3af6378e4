"""Embree 3 anchor: native BVH build time and 16-ray-packet primary-ray throughput.

    python -m bench.embree_anchor [--scenes heavy,icosphere7,soup1m,grid1m] [--repeats 3]
                                  [--threads 1,2] [--width 1280 --height 720] [--json OUT]

Compiles ``bench/embree_anchor.c`` with ``cc -O2 ... -lembree3`` into a temporary folder
(nothing is committed or installed), writes each scene's triangles there as a raw float32
soup, and runs the driver: (a) ``rtcCommitScene`` time (wall, and process CPU time of all threads) at ``RTC_BUILD_QUALITY_MEDIUM`` and
``HIGH`` on each thread count, median of ``--repeats`` fresh scenes after a warm-up commit;
(b) for scenes with a camera (``heavy``: ``scenes/heavy.toml``), the G-buffer's primary rays
(``ssr_cl.camera.CameraMatrices.primary_directions``, one ray a pixel centre) traced with
``rtcIntersect16`` in 4x4 pixel tiles on 2 threads, median wall time, Mrays/s.

Scenes: ``heavy`` (``load_scene(scenes/heavy.toml).triangles``) and every scene name of
``bench/bvh_build.py`` (``icosphere7``, ``soup1m``, ``grid1m``, ``soup<N>[k|m]``).
Without Embree (Debian: ``apt-get install libembree-dev``) or a C compiler it prints one line
saying which is missing and exits 0.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

SOURCE = Path(__file__).with_name("embree_anchor.c")
HEAVY = ROOT / "scenes" / "heavy.toml"


class Unavailable(Exception):
    """Embree or a C compiler is missing; the message says which."""


def compile_driver(workdir: str) -> str:
    """Build the driver into ``workdir``; raise ``Unavailable`` naming what is missing."""
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if not cc:
        raise Unavailable("no C compiler (cc/gcc) on PATH")
    exe = os.path.join(workdir, "embree_anchor")
    cmd = [cc, "-O2", "-std=gnu11", str(SOURCE), "-o", exe, "-lembree3", "-lpthread"]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True)
    except OSError as e:
        raise Unavailable(f"no C compiler: {cc}: {e.strerror}")
    if res.returncode != 0:
        err = res.stderr
        if ("embree3/rtcore.h: No such file" in err or "cannot find -lembree3" in err
                or "lembree3: No such file" in err):
            raise Unavailable("Embree 3 not found (Debian: apt-get install libembree-dev)")
        first = next((ln for ln in err.splitlines() if "error" in ln), err.strip()[:200])
        raise Unavailable(f"compiling {SOURCE.name} failed: {first.strip()}")
    return exe


def _run(args: list[str]) -> dict[str, list[float]]:
    res = subprocess.run(args, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(res.stderr.strip() or f"embree_anchor exited {res.returncode}")
    out = {}
    for line in res.stdout.splitlines():
        key, *vals = line.split()
        out[key] = [float(v) for v in vals]
    return out


def write_soup(workdir: str, name: str, tris: np.ndarray) -> str:
    path = os.path.join(workdir, f"{name}.f32")
    np.ascontiguousarray(tris, dtype=np.float32).tofile(path)
    return path


def embree_build(exe: str, soup: str, T: int, quality: str, threads: int, repeats: int) -> dict:
    """Median ``rtcCommitScene`` wall seconds of ``repeats`` builds, and median process CPU
    seconds (all threads)."""
    out = _run([exe, "build", soup, str(T), quality, str(threads), str(repeats)])
    times = out["build_s"]
    return {"median_s": statistics.median(times), "times_s": times,
            "cpu_s": statistics.median(out["build_cpu_s"]), "cpu_times_s": out["build_cpu_s"]}


def embree_rays(exe: str, soup: str, T: int, dirs: np.ndarray, origin, threads: int,
                repeats: int, workdir: str) -> dict:
    h, w, _ = dirs.shape
    dpath = os.path.join(workdir, "dirs.f32")
    np.ascontiguousarray(dirs, dtype=np.float32).tofile(dpath)
    out = _run([exe, "rays", soup, str(T), dpath, str(w), str(h),
                *(repr(float(v)) for v in origin), str(threads), str(repeats)])
    med = statistics.median(out["rays_s"])
    return {"width": w, "height": h, "threads": threads, "median_s": med,
            "times_s": out["rays_s"], "mrays_s": w * h / med / 1e6, "hits": int(out["hits"][0])}


def load_triangles(name: str):
    """``(triangles, camera or None)`` of a scene name (``heavy`` or a bvh_build scene)."""
    if name == "heavy":
        from ssr_cl.scene import load_scene

        scene = load_scene(str(HEAVY))
        return scene.triangles.astype(np.float32), scene.camera
    from bench.bvh_build import make_scene

    return make_scene(name), None


def primary_rays(camera, width: int, height: int):
    from ssr_cl.camera import CameraMatrices

    cam = CameraMatrices.from_camera(camera, width, height)
    return cam.primary_directions().astype(np.float32), cam.position


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.embree_anchor",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default="heavy,icosphere7,soup1m,grid1m")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", default="1,2", help="thread counts for the build")
    ap.add_argument("--ray-threads", type=int, default=2)
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--json", metavar="OUT", help="write the results as JSON")
    args = ap.parse_args(argv)
    threads = [int(t) for t in args.threads.split(",")]

    from bench.common import host_info, print_table, write_json

    with tempfile.TemporaryDirectory(prefix="embree_anchor.") as tmp:
        try:
            exe = compile_driver(tmp)
        except Unavailable as e:
            print(f"embree_anchor: skipped: {e}")
            return 0
        rows, rays = [], []
        for name in args.scenes.split(","):
            tris, camera = load_triangles(name)
            T = int(tris.shape[0])
            soup = write_soup(tmp, name, tris)
            for quality in ("medium", "high"):
                for th in threads:
                    r = embree_build(exe, soup, T, quality, th, args.repeats)
                    rows.append({"scene": name, "triangles": T, "quality": quality,
                                 "threads": th, "build_s": r["median_s"],
                                 "cpu_s": r["cpu_s"], "mtris_s": T / r["median_s"] / 1e6,
                                 "times_s": r["times_s"]})
            if camera is not None:
                dirs, origin = primary_rays(camera, args.width, args.height)
                r = embree_rays(exe, soup, T, dirs, origin, args.ray_threads, max(args.repeats, 5),
                                tmp)
                rays.append({"scene": name, "triangles": T, **r})
            os.unlink(soup)
    print("Embree 3 build (rtcCommitScene, median of %d)" % args.repeats)
    print_table(rows, ["scene", "triangles", "quality", "threads", "build_s", "cpu_s", "mtris_s"])
    if rays:
        print("\nEmbree 3 primary rays, rtcIntersect16, 4x4 tiles (median)")
        print_table(rays, ["scene", "width", "height", "threads", "median_s", "mrays_s", "hits"])
    if args.json:
        write_json(args.json, {"meta": host_info(), "build": rows, "rays": rays})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
