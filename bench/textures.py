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
    if a.json:
        write_json(a.json, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
