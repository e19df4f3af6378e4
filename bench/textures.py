"""Texture cost: G-buffer Mrays/s on one textured scene, with the texture code and without.

    python -m bench.textures [--quick] [--json OUT] [--scene FILE.glb|scene.toml]
                             [--width 640 --height 360] [--device SPEC] [--rounds 7]

The same scene, geometry and BVH are rendered by two G-buffer programs on one device:
``HAS_TEXTURES=1`` (base colour, metallic-roughness and normal maps sampled trilinearly at
ray-cone levels; textured tiles shaded one pixel at a time) and ``HAS_TEXTURES=0`` (the
material constants, the 4x2 packet path throughout). Runs alternate textured / plain, one
kernel at a time, after a warm-up of each, and each figure is the median of ``--rounds``
runs timed by their own profiling events, so a noisy neighbour hits both alike.

Without ``--scene`` the scene is made here (nothing to download): a 20 m ground plane tiled
with a 1024^2 texture set (base colour, metallic-roughness, normal map), seen at a grazing
angle so that the levels of detail run from 0 to the coarsest, and a few textured boxes.
``--quick`` (CI): 256x144, 3 rounds.

Then the store itself against OpenCL images (optional on CPU devices, so measured, not
assumed): ``kernels/bench_texture.cl`` takes one bilinear sample a work-item of a 1024^2
RGBA half-float texture, from the buffer store (``texture.h``'s ``tex_bilinear``) and from an
``image2d_t`` with a linear, repeat sampler, magnified (scale 0.5), at one texel a sample (1)
and minified (4); medians of ``--rounds`` alternating runs, Msamples/s, and the largest
difference between the two (they must agree).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

from bench.common import device_info, host_info, open_device, print_table, write_json


def make_scene(folder: Path) -> Path:
    """A textured glTF (ground + boxes) and a TOML scene that frames it; returns the TOML."""
    import trimesh
    from PIL import Image
    from trimesh.visual.material import PBRMaterial

    rng = np.random.default_rng(0)
    n = 1024
    j, i = np.indices((n, n))
    checker = (((i // 32 + j // 32) % 2) * 180 + 40).astype(np.uint8)
    base = np.stack([checker, (rng.random((n, n)) * 255).astype(np.uint8), checker[::-1]], axis=2)
    mr = np.stack([np.zeros_like(checker), (i * 255 // n).astype(np.uint8),
                   (j * 255 // n).astype(np.uint8)], axis=2)
    nm = np.stack([128 + (40 * np.sin(i / 9.0)).astype(np.int16),
                   128 + (40 * np.cos(j / 7.0)).astype(np.int16),
                   np.full((n, n), 230, np.int16)], axis=2).astype(np.uint8)
    mat = PBRMaterial(baseColorTexture=Image.fromarray(base), metallicRoughnessTexture=Image.fromarray(mr),
                      normalTexture=Image.fromarray(nm), roughnessFactor=1.0, metallicFactor=1.0)
    v = np.array([[-10, 0, -10], [-10, 0, 10], [10, 0, 10], [10, 0, -10]], float)
    ground = trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 3]], process=False,
                             visual=trimesh.visual.TextureVisuals(uv=(v[:, [0, 2]] + 10) / 20 * 8, material=mat))
    parts = [ground]
    for k in range(6):
        box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
        box.unmerge_vertices()  # a vertex per corner, so each face gets its own UVs
        uv = np.asarray(box.vertices)[:, [0, 1]] + 0.5
        box.visual = trimesh.visual.TextureVisuals(uv=uv, material=mat)
        box.apply_translation([-5 + 2 * k, 0.5, -2.0 + (k % 3)])
        parts.append(box)
    path = folder / "textured_bench.glb"
    trimesh.Scene(parts).export(str(path))
    toml = folder / "textured_bench.toml"
    toml.write_text(
        '[camera]\nposition = [0.0, 1.6, 9.0]\nlook_at = [0.0, 0.3, -4.0]\nfov_y = 50.0\nfar = 200.0\n\n'
        '[[lights]]\ntype = "directional"\ndirection = [-0.4, -1.0, -0.6]\nintensity = 3.0\n\n'
        '[[objects]]\nmesh = "textured_bench.glb"\n', encoding="utf-8")
    return toml


def run(scene_path: Path, width: int, height: int, spec: str | None, rounds: int) -> dict:
    import pyopencl as cl

    from ssr_cl.bvh import build_bvh
    from ssr_cl.camera import CameraMatrices
    from ssr_cl.features import scene_features
    from ssr_cl.passes.gbuffer import GBufferPass
    from ssr_cl.scene import load_scene
    from ssr_cl.stage import DeviceStage

    scene = load_scene(scene_path).with_size(width, height)
    features = scene_features(scene, 0.5).as_dict()
    if not features["textures"]:
        raise SystemExit(f"{scene_path}: the scene has no textures")
    dev = open_device(spec)
    bvh = build_bvh(scene.triangles)
    cam = CameraMatrices.from_camera(scene.camera)
    stages = {}
    for name, textured in (("textured", True), ("plain", False)):
        f = dict(features, textures=textured, alpha_mask=features["alpha_mask"] and textured)
        st = DeviceStage(dev, scene, bvh, {"gbuffer": GBufferPass()}, ["gbuffer"], width, height,
                         settings=None, features=f)
        st.build_all()
        st.set_camera(cam).wait()
        st.run("gbuffer").wait()  # warm-up (PoCL compiles the work-group function)
        stages[name] = st
    samples = {k: [] for k in stages}
    for _ in range(rounds):
        for name, st in stages.items():
            ev = st.run("gbuffer")
            ev.wait()
            samples[name].append((ev.profile.end - ev.profile.start) * 1e-6)
    cl.wait_for_events(stages["textured"].read(["albedo"]))
    out = {"scene": str(scene_path), "width": width, "height": height, "triangles": scene.n_triangles,
           "textures": [list(t.size) for t in scene.textures], "rounds": rounds,
           "device": device_info(dev), "host": host_info(), "runs": {}}
    for name, ms in samples.items():
        med = float(np.median(ms))
        out["runs"][name] = {"samples_ms": ms, "median_ms": med, "mrays_per_s": width * height / (med * 1e3)}
    out["slowdown"] = out["runs"]["textured"]["median_ms"] / out["runs"]["plain"]["median_ms"]
    return out


def image_probe(spec: str | None, rounds: int, width: int = 640, height: int = 360) -> dict:
    """Bilinear samples from the buffer store against an OpenCL image (module docstring)."""
    import pyopencl as cl

    from ssr_cl.programs import kernel_dir
    from ssr_cl.textures import Texture, build_store

    dev = open_device(spec)
    if not dev.info.cl_device.image_support:
        return {"device": device_info(dev), "skipped": "the device has no image support"}
    ctx, q = dev.context, dev.queue
    src = (Path(__file__).resolve().parent.parent / "kernels" / "bench_texture.cl").read_text()
    prg = cl.Program(ctx, src).build(options=["-I", str(kernel_dir())])
    k_buf, k_img = cl.Kernel(prg, "tex_buffer"), cl.Kernel(prg, "tex_image")
    pix = np.random.default_rng(0).random((1024, 1024, 4), dtype=np.float32)
    store = build_store([Texture(pix)])
    mf = cl.mem_flags
    texels = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=store.texels)
    info = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=store.info)
    fmt = cl.ImageFormat(cl.channel_order.RGBA, cl.channel_type.HALF_FLOAT)
    image = cl.create_image(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, fmt, shape=(1024, 1024),
                            hostbuf=np.ascontiguousarray(store.texels[: 1024 * 1024].reshape(1024, 1024, 4)))
    out = cl.Buffer(ctx, mf.WRITE_ONLY, width * height * 16)
    w, h = np.int32(width), np.int32(height)

    def run(kernel, *args):
        ev = kernel(q, (width, height), (16, 4), *args)
        ev.wait()
        return (ev.profile.end - ev.profile.start) * 1e-6

    result = {"device": device_info(dev), "samples": width * height, "scales": {}}
    for scale in (0.5, 1.0, 4.0):
        s, off = np.float32(scale), np.float32(0.1)
        a = lambda: run(k_buf, texels, info, w, h, s, off, out)  # noqa: E731
        b = lambda: run(k_img, image, w, h, s, off, out)  # noqa: E731
        a(), b()
        ta, tb = [], []
        for _ in range(rounds):
            ta.append(a())
            tb.append(b())
        got = []
        for f in (a, b):
            f()
            o = np.empty((height, width, 4), np.float32)
            cl.enqueue_copy(q, o, out)
            got.append(o)
        result["scales"][scale] = {
            "buffer_ms": float(np.median(ta)), "image_ms": float(np.median(tb)),
            "buffer_msamples_s": width * height / (np.median(ta) * 1e3),
            "image_msamples_s": width * height / (np.median(tb) * 1e3),
            "max_difference": float(np.abs(got[0] - got[1]).max())}
    return result


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", type=Path)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=360)
    ap.add_argument("--device")
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    if a.quick:
        a.width, a.height, a.rounds = 256, 144, 3
    with tempfile.TemporaryDirectory() as tmp:
        scene = a.scene or make_scene(Path(tmp))
        result = run(scene, a.width, a.height, a.device, a.rounds)
    rows = [{"program": k, "median_ms": v["median_ms"], "Mrays/s": v["mrays_per_s"]}
            for k, v in result["runs"].items()]
    print(f"{result['scene']}  {a.width}x{a.height}  {result['device'].get('name', '')}")
    print_table(rows, ["program", "median_ms", "Mrays/s"])
    print(f"textured / plain: {result['slowdown']:.2f}x")
    probe = image_probe(a.device, a.rounds)
    result["image_probe"] = probe
    if "scales" in probe:
        rows = [{"scale": s, "buffer Ms/s": r["buffer_msamples_s"], "image Ms/s": r["image_msamples_s"],
                 "max diff": r["max_difference"]} for s, r in probe["scales"].items()]
        print("bilinear samples, buffer store vs OpenCL image:")
        print_table(rows, ["scale", "buffer Ms/s", "image Ms/s", "max diff"])
    if a.json:
        write_json(a.json, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
