"""A bare mesh file as a scene: the file's own camera and lights when it has them (glTF
cameras, KHR_lights_punctual), else a framed camera and a default light; ``up`` turns a
Z-up file (STL, many CAD exports) to the renderer's +Y up; ``floor`` puts a ground plane under
it that shows reflections.

    ssr_cl.scene.load_scene("Duck.glb", camera=0, up="y", floor="glossy")

``ssr_cl.scene`` assembles the scene from what this module reads (it imports nothing of the
scene module, which is above it): ``check_options``, ``file_view`` (cameras and lights in
world coordinates, the ``up`` turn applied), ``view_camera`` (one camera's values) and
``floor_triangles``.

``camera``: the index of the file's camera to look through (None: its first, or the framed
camera when it has none; an index the file does not have is a ``SceneError``). Floors:
``mirror`` (a metal mirror, roughness 0.02), ``glossy`` (a grey dielectric, roughness 0.2),
``none``. The floor lies at the bottom of the mesh's bounding box and spans fifty times its
largest extent; with a floor the default light casts shadows.
"""

from __future__ import annotations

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


def check_options(src: str, up: str, floor: str) -> None:
    if up not in UP_CHOICES:
        raise SceneError(f"{src}: up must be one of {', '.join(UP_CHOICES)}, got {up!r}")
    if floor not in FLOOR_CHOICES:
        raise SceneError(f"{src}: floor must be one of {', '.join(FLOOR_CHOICES)}, got {floor!r}")


def up_rotation(up: str) -> np.ndarray:
    return Z_UP_TO_Y_UP if up == "z" else np.eye(3)


def file_view(path: Path, up: str) -> tuple[list[dict], list[dict]]:
    """The file's cameras and lights (``ssr_cl.gltf``), turned to +Y up; empty if it is not
    glTF or has none."""
    header = read_json(path) if path.suffix.lower() in (".glb", ".gltf") else None
    if header is None:
        return [], []
    rot = up_rotation(up)
    cams = [dict(c, position=rot @ c["position"], look_at=rot @ c["look_at"], up=rot @ c["up"])
            for c in cameras(header)]
    lights = [dict(lt, position=rot @ lt["position"], direction=rot @ lt["direction"])
              for lt in punctual_lights(header)]
    return cams, lights


def view_camera(src: str, cams: list[dict], index: int | None, triangles: np.ndarray,
                width: int, height: int) -> dict | None:
    """Camera values (``ssr_cl.scene.Camera``'s fields) of file camera ``index`` (None: the
    first), or None if the file has none; the aspect ratio sets the height when given, an
    infinite far plane becomes one that reaches past the mesh."""
    if index is not None and not 0 <= index < len(cams):
        raise SceneError(f"{src}: --camera {index}: the file has {len(cams)} perspective "
                         f"camera{'s' if len(cams) != 1 else ''}")
    if not cams:
        return None
    c = cams[index or 0]
    if c["aspect"]:
        height = max(1, round(width / c["aspect"]))
    lo, hi = triangles.reshape(-1, 3).min(0), triangles.reshape(-1, 3).max(0)
    pos = np.asarray(c["position"], float)
    far = c["far"] or 2.0 * (float(np.linalg.norm(hi - lo)) + float(np.linalg.norm(pos - (lo + hi) / 2)))
    vec = lambda v: tuple(float(x) for x in v)  # noqa: E731
    return {"position": vec(pos), "look_at": vec(c["look_at"]), "up": vec(c["up"]),
            "fov_y": min(max(c["fov_y"], 1e-3), 179.0), "near": min(max(c["near"], 1e-6), far * 0.5),
            "far": far, "width": width, "height": height}


def floor_triangles(triangles: np.ndarray, floor: str):
    """(corners (2,3,3), normals (2,3,3), material fields) of the floor under ``triangles``."""
    lo, hi = triangles.reshape(-1, 3).min(0).astype(float), triangles.reshape(-1, 3).max(0).astype(float)
    centre = (lo + hi) / 2
    size = max(float(max(hi - lo)), 1e-6)
    half = 25.0 * size
    y = lo[1] - 1e-4 * size  # just below, so that the mesh does not z-fight with it
    x0, x1, z0, z1 = centre[0] - half, centre[0] + half, centre[2] - half, centre[2] + half
    corners = np.array([[[x0, y, z0], [x0, y, z1], [x1, y, z1]], [[x0, y, z0], [x1, y, z1], [x1, y, z0]]],
                       np.float32)  # counter-clockwise seen from +Y
    normals = np.zeros_like(corners)
    normals[..., 1] = 1.0
    return corners, normals, dict(FLOORS[floor])
