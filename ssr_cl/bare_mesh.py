"""A bare mesh file as a scene: the file's own camera and lights when it has them (glTF
cameras, KHR_lights_punctual), else a framed camera and a default light; ``up`` turns a
Z-up file (STL, many CAD exports) to the renderer's +Y up; ``floor`` puts a ground plane under
it that shows reflections.

    scene = mesh_scene(Path("Duck.glb"), camera=0, up="y", floor="glossy")

``camera``: the index of the file's camera to look through (None: its first, or the framed
camera when it has none; an index the file does not have is a ``SceneError``). Floors:
``mirror`` (a metal mirror, roughness 0.02), ``glossy`` (a grey dielectric, roughness 0.2),
``none``. The floor lies at the bottom of the mesh's bounding box and spans ten times its
largest extent; with a floor the default light casts shadows.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from ssr_cl.errors import SceneError
from ssr_cl.gltf import cameras, punctual_lights, read_json

UP_CHOICES = ("y", "z")
FLOOR_CHOICES = ("mirror", "glossy", "none")
FLOORS = {
    "mirror": {"name": "floor (mirror)", "base_color": (0.9, 0.9, 0.9), "roughness": 0.02,
               "metalness": 1.0, "occlusion": 1.0},
    "glossy": {"name": "floor (glossy)", "base_color": (0.35, 0.35, 0.37), "roughness": 0.2,
               "metalness": 0.0, "occlusion": 1.0},
}
Z_UP_TO_Y_UP = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # (x, y, z) -> (x, z, -y)


def mesh_scene(path: Path, camera: int | None = None, up: str = "y", floor: str = "none"):
    """The scene of a bare mesh file (see the module docstring)."""
    from ssr_cl.scene import DEFAULTS, MESH_FILE_LIGHT, Camera, Light, Material, framed_camera, scene_from_dict

    src = str(path)
    if up not in UP_CHOICES:
        raise SceneError(f"{src}: up must be one of {', '.join(UP_CHOICES)}, got {up!r}")
    if floor not in FLOOR_CHOICES:
        raise SceneError(f"{src}: floor must be one of {', '.join(FLOOR_CHOICES)}, got {floor!r}")
    obj = {"mesh": path.name}
    if up == "z":
        obj["rotate"] = [-90.0, 0.0, 0.0]  # +Z to +Y, +Y to -Z (Z_UP_TO_Y_UP)
    header = read_json(path) if path.suffix.lower() in (".glb", ".gltf") else None
    file_cameras = cameras(header) if header else []
    file_lights = punctual_lights(header) if header else []
    rot = Z_UP_TO_Y_UP if up == "z" else np.eye(3)

    lights = [dict(MESH_FILE_LIGHT, shadows=floor != "none")]
    if file_lights:
        lights = []  # set below, with the spot cones the TOML parser does not know
    scene = scene_from_dict({"objects": [obj], "lights": lights}, src, path.parent)

    if file_lights:
        made = []
        for fl in file_lights:
            kind = fl["type"]
            made.append(Light(kind, tuple(float(x) for x in rot @ fl["position"]) if kind != "directional"
                              else (0.0, 0.0, 0.0),
                              tuple(float(x) for x in rot @ fl["direction"]) if kind != "point" else (0.0, -1.0, 0.0),
                              fl["color"], fl["intensity"], floor != "none",
                              fl.get("inner_cone", 0.0), fl.get("outer_cone", math.pi / 4)))
        scene = dataclasses.replace(scene, lights=tuple(made))

    if camera is not None and not 0 <= camera < len(file_cameras):
        raise SceneError(f"{src}: --camera {camera}: the file has {len(file_cameras)} perspective "
                         f"camera{'s' if len(file_cameras) != 1 else ''}")
    if file_cameras:
        c = file_cameras[camera or 0]
        d = DEFAULTS["camera"]
        width = d["width"]
        height = max(1, round(width / c["aspect"])) if c["aspect"] else d["height"]
        lo, hi = scene.triangles.reshape(-1, 3).min(0), scene.triangles.reshape(-1, 3).max(0)
        pos = rot @ c["position"]
        far = c["far"] or 2.0 * (float(np.linalg.norm(hi - lo)) + float(np.linalg.norm(pos - (lo + hi) / 2)))
        near = min(max(c["near"], 1e-6), far * 0.5)
        view = Camera(tuple(float(x) for x in pos), tuple(float(x) for x in rot @ c["look_at"]),
                      tuple(float(x) for x in rot @ c["up"]), min(max(c["fov_y"], 1e-3), 179.0),
                      near, far, width, height)
        scene = dataclasses.replace(scene, camera=view)

    if floor != "none":
        scene = _with_floor(scene, floor, Material)
        if not file_cameras:
            # frame the mesh, not the floor; the far plane must reach the floor's edge
            cam = framed_camera(scene.triangles[: -2])
            scene = dataclasses.replace(scene, camera=dataclasses.replace(cam, far=cam.far * 6.0))
    return scene


def _with_floor(scene, floor: str, Material):
    tris = scene.triangles
    lo, hi = tris.reshape(-1, 3).min(0).astype(float), tris.reshape(-1, 3).max(0).astype(float)
    centre = (lo + hi) / 2
    half = 5.0 * float(max(hi - lo))
    y = lo[1] - 1e-4 * max(float(max(hi - lo)), 1e-6)  # just below, so the mesh does not z-fight
    x0, x1, z0, z1 = centre[0] - half, centre[0] + half, centre[2] - half, centre[2] + half
    corners = np.array([[[x0, y, z0], [x0, y, z1], [x1, y, z1]], [[x0, y, z0], [x1, y, z1], [x1, y, z0]]],
                       np.float32)  # counter-clockwise seen from +Y
    normals = np.zeros_like(corners)
    normals[..., 1] = 1.0
    m = FLOORS[floor]
    materials = scene.materials + (Material(m["name"], m["base_color"], m["roughness"], m["metalness"],
                                            m["occlusion"]),)
    ids = np.concatenate([scene.material_ids, np.full(2, len(materials) - 1, np.int32)])
    uvs = None if scene.uvs is None else np.concatenate([scene.uvs, np.zeros((2, 3, 2), np.float32)])
    arrays = {"triangles": np.concatenate([tris, corners]), "normals": np.concatenate([scene.normals, normals]),
              "material_ids": ids, "uvs": uvs}
    for a in arrays.values():
        if a is not None:
            a.setflags(write=False)
    return dataclasses.replace(scene, materials=materials, **arrays)
