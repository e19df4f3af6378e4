"""Scene loading: a TOML scene file (or a bare mesh file) -> flat numpy arrays.

Every key is documented in docs/scenes.md, the camera in docs/channels.md; the array layout is
docs/architecture.md "Scene arrays". In short::

    scene = load_scene("scenes/mirror_floor.toml")
    scene.triangles      # (T, 3, 3) float32 world-space corners
    scene.normals        # (T, 3, 3) float32 unit per-corner normals (CCW winding is the front)
    scene.material_ids   # (T,) int32 index into scene.materials
    scene.camera_at(f, n)  # the camera of frame f of n (follows [[camera.path]] if any)

Keys (every table rejects keys it does not know, naming them):

- ``[camera]``: ``position``, ``look_at``, ``up``, ``fov_y`` (degrees, full vertical angle),
  ``near``, ``far``, ``width``, ``height``.
- ``[[camera.path]]``: keyframes with ``position``, ``look_at``, ``up``, ``fov_y``; a key left
  out takes the ``[camera]`` value. Keys are spread evenly over the frames of a sequence and
  the camera moves linearly between them (``Scene.camera_at``).
- ``[environment]``: ``color`` (radiance of rays that hit nothing).
- ``[[lights]]``: ``type`` ("point" | "directional"), ``position`` (point), ``direction``
  (directional, pointing from the light), ``color``, ``intensity``, ``shadows`` (bool: the
  light casts shadow rays).
- ``[[materials]]``: ``name``, ``base_color``, ``roughness``, ``metalness``, ``occlusion``.
- ``[[objects]]``: ``mesh`` (a primitive name or a mesh file relative to the scene file),
  ``name`` (a label), ``material``, ``scale`` (3 numbers or one), ``rotate`` (Euler degrees,
  applied X, then Y, then Z), ``translate``; primitive parameters:
  ``box``: ``extents``; ``sphere``: ``radius``, ``subdivisions`` (icosphere, smooth normals);
  ``plane``: ``size`` = [x, z] (in y = 0, normal +Y); ``cylinder``: ``radius``, ``height``,
  ``sections`` (axis along +Y, smooth sides, flat caps).

A scene with no ``[camera]`` table gets a camera that frames its bounding box (fov 45 deg);
one with no ``[[lights]]`` has none (a bare mesh file gets ``MESH_FILE_LIGHT``). Objects that
name no material (and whose file brings none) use the material named "default", added with
the ``DEFAULTS["material"]`` values unless the scene defines it. A file's own materials join
the table under their names, made unique with a ``#2``, ``#3``... suffix.

Every problem raises ``SceneError`` with one line naming the file and the key.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ssr_cl.camera import CameraMatrices, cross3, norm3, unit3, vec3
from ssr_cl.errors import SceneError
from ssr_cl.gltf import material_extras
from ssr_cl.surface import MaterialMaps, TextureCache, file_maps, mesh_uvs, scene_textures

Vec3 = tuple[float, float, float]

MESH_SUFFIXES = (".glb", ".gltf", ".obj", ".ply", ".stl", ".off")

# ---------------------------------------------------------------------------------------------
# Defaults: every default value of a scene key lives here.
# ---------------------------------------------------------------------------------------------
DEFAULTS: dict[str, dict[str, Any]] = {
    "camera": {
        "position": (0.0, 1.5, 5.0),
        "look_at": (0.0, 0.5, 0.0),
        "up": (0.0, 1.0, 0.0),
        "fov_y": 45.0,
        "near": 0.05,
        "far": 100.0,
        "width": 640,
        "height": 360,
    },
    "environment": {"color": (0.05, 0.05, 0.06)},
    "light": {
        "type": "point",
        "position": None,  # required for point lights
        "direction": None,  # required for directional lights
        "color": (1.0, 1.0, 1.0),
        "intensity": 1.0,
        "shadows": False,
    },
    "material": {
        "name": None,  # required
        "base_color": (0.8, 0.8, 0.8),
        "roughness": 0.5,
        "metalness": 0.0,
        "occlusion": 1.0,
    },
    "object": {
        "mesh": None,  # required
        "name": None,
        "material": None,  # None: the mesh file's own materials, or DEFAULT_MATERIAL
        "scale": (1.0, 1.0, 1.0),
        "rotate": (0.0, 0.0, 0.0),
        "translate": (0.0, 0.0, 0.0),
    },
    # primitive parameters, by primitive
    "box": {"extents": (1.0, 1.0, 1.0)},
    "sphere": {"radius": 0.5, "subdivisions": 3},
    "plane": {"size": (10.0, 10.0)},
    "cylinder": {"radius": 0.5, "height": 1.0, "sections": 32},
}
# the material used by objects that name none and whose mesh brings none
DEFAULT_MATERIAL_NAME = "default"
# the light of a bare mesh file (and of a TOML scene with no [[lights]]: none; it is dark)
MESH_FILE_LIGHT = {"type": "directional", "direction": (-0.4, -1.0, -0.6), "intensity": 3.0}
MAX_SUBDIVISIONS = 8  # 1.3 M triangles
# Every number of a scene reaches a float32 kernel: it must be 0 or a normal float32 in magnitude
F32_MAX = float(np.finfo(np.float32).max)  # 3.4e38
F32_TINY = float(np.finfo(np.float32).tiny)  # 1.2e-38, the smallest normal
MIN_SCALE = 1e-12  # below it an object collapses (its triangles are dropped as degenerate)
MIN_VIEW_DISTANCE = 1e-9  # metres between camera position and look_at
PATH_EXACT_FRAMES = 1 << 16  # Scene.check_path tests every frame up to this many
MAX_SECTIONS = 4096

PRIMITIVES = ("box", "sphere", "plane", "cylinder")
TOP_LEVEL_KEYS = ("camera", "environment", "lights", "materials", "objects")
CAMERA_KEY_KEYS = ("position", "look_at", "up", "fov_y")


# ---------------------------------------------------------------------------------------------
# The scene description
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Camera:
    """A pinhole camera (docs/channels.md "Camera and pixels"); ``fov_y`` in degrees."""

    position: Vec3
    look_at: Vec3
    up: Vec3
    fov_y: float
    near: float
    far: float
    width: int
    height: int

    @property
    def aspect(self) -> float:
        return self.width / self.height


@dataclass(frozen=True)
class CameraKey:
    """One ``[[camera.path]]`` keyframe (what changes between frames of a sequence)."""

    position: Vec3
    look_at: Vec3
    up: Vec3
    fov_y: float


@dataclass(frozen=True)
class Light:
    """A point light (``position``, intensity falls off as 1/d^2) or a directional light
    (``direction``, a unit vector pointing from the light). ``shadows``: casts shadow rays.
    A "spot" (from a glTF file's KHR_lights_punctual) is a point light with an axis
    ``direction`` and cone angles in radians (full inside ``inner_cone``, none outside
    ``outer_cone``)."""

    type: str
    position: Vec3
    direction: Vec3
    color: Vec3
    intensity: float
    shadows: bool = False
    inner_cone: float = 0.0
    outer_cone: float = math.pi / 4


@dataclass(frozen=True)
class Material:
    """glTF metallic-roughness parameters."""

    name: str
    base_color: Vec3
    roughness: float
    metalness: float
    occlusion: float
    maps: MaterialMaps | None = None  # textures, emission, alpha mask (ssr_cl.surface)


@dataclass(frozen=True)
class Environment:
    color: Vec3


@dataclass(frozen=True, eq=False)
class Scene:
    """A loaded scene; arrays as in docs/architecture.md "Scene arrays"."""

    camera: Camera
    camera_path: tuple[CameraKey, ...]
    environment: Environment
    lights: tuple[Light, ...]
    materials: tuple[Material, ...]
    triangles: np.ndarray  # (T, 3, 3) float32
    normals: np.ndarray  # (T, 3, 3) float32
    material_ids: np.ndarray  # (T,) int32
    source: str
    uvs: np.ndarray | None = None  # (T, 3, 2) float32 per-corner UVs (glTF: v down), if any

    @property
    def textures(self) -> tuple:
        """Every texture the materials use, once each, in material order."""
        return scene_textures(self.materials)

    @property
    def n_triangles(self) -> int:
        return int(self.triangles.shape[0])

    def with_size(self, width: int | None = None, height: int | None = None) -> Scene:
        """The same scene with the image size overridden (``--width/--height``; None keeps)."""
        w = self.camera.width if width is None else width
        h = self.camera.height if height is None else height
        for key, v in (("width", w), ("height", h)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise SceneError(f"{self.source}: camera.{key}: must be an integer >= 1, got {v!r}")
        return dataclasses.replace(self, camera=dataclasses.replace(self.camera, width=w, height=h))

    def camera_at(self, frame: int, n_frames: int) -> Camera:
        """The camera of frame ``frame`` (0-based) of a sequence of ``n_frames``.

        Without a path, and for a still (``n_frames == 1``), this is ``self.camera``: the
        ``[camera]`` table; the path is for sequences. With K keys, key k sits at frame
        ``k * (n_frames - 1) / (K - 1)``; in between, position, look_at, up and fov_y are
        interpolated linearly (up is renormalised).
        """
        if not self.camera_path or n_frames <= 1:
            return self.camera
        keys = self.camera_path
        if len(keys) == 1:
            k0, k1, t = keys[0], keys[0], 0.0
        else:
            s = min(max(frame, 0), n_frames - 1) / (n_frames - 1) * (len(keys) - 1)
            i = min(int(math.floor(s)), len(keys) - 2)
            k0, k1, t = keys[i], keys[i + 1], s - i

        def lerp(a, b):
            return tuple(float(x + (y - x) * t) for x, y in zip(a, b))

        position, look_at = lerp(k0.position, k1.position), lerp(k0.look_at, k1.look_at)
        up = lerp(k0.up, k1.up)
        if norm3(up) < 1e-9:
            up = vec3(k0.up)
        up = unit3(up)
        _check_view(position, look_at, up, self._path_where(frame, n_frames))
        return dataclasses.replace(
            self.camera,
            position=position,
            look_at=look_at,
            up=up,
            fov_y=float(k0.fov_y + (k1.fov_y - k0.fov_y) * t),
        )

    def _path_where(self, frame: int, n_frames: int) -> str:
        return f"{self.source}: camera.path (frame {frame} of {n_frames})"

    def check_path(self, n_frames: int, chunk: int = 1 << 18) -> None:
        """Raise the SceneError that ``camera_at`` would raise for the first bad frame of an
        ``n_frames`` sequence (a path that passes through ``look_at``, or along ``up``, between
        two valid keys), before anything renders; nothing is allocated by ``n_frames``.

        Up to ``PATH_EXACT_FRAMES`` frames every frame is tested (vectorised in chunks; the
        frames flagged, with a margin, are confirmed by ``camera_at``). Beyond that, each
        segment between two keys is searched instead: the distance from position to look_at
        is convex along a segment (a linear function's norm), so its minimum over the frames
        lies at one of the two frames around its continuous minimum; the sine between the
        view and up is searched on a 4096-point grid per segment and refined around each
        grid minimum, and the frames around each minimum are tested. A dip narrower than a
        grid cell could be missed there; that frame then fails in ``camera_at`` as it renders.
        """
        keys = self.camera_path
        if len(keys) < 2 or n_frames <= 1:
            return
        pos = np.array([k.position for k in keys], dtype=np.float64)
        at = np.array([k.look_at for k in keys], dtype=np.float64)
        ups = np.array([k.up for k in keys], dtype=np.float64)
        if n_frames > PATH_EXACT_FRAMES:
            self._check_path_segments(n_frames, pos, at, ups)
            return
        for first in range(0, n_frames, chunk):
            frame = np.arange(first, min(first + chunk, n_frames), dtype=np.float64)
            s = frame / (n_frames - 1) * (len(keys) - 1)
            i = np.minimum(np.floor(s), len(keys) - 2).astype(np.intp)
            t = (s - i)[:, None]
            distance, sine = _path_view(pos, at, ups, i, t)
            suspect = (distance < MIN_VIEW_DISTANCE * 1.01) | ~(sine >= 1e-6 * 1.01)
            for k in np.flatnonzero(suspect):
                self.camera_at(first + int(k), n_frames)  # raises the exact error if it is one

    def _check_path_segments(self, n_frames: int, pos, at, ups) -> None:
        from scipy.optimize import minimize_scalar

        segments = len(pos) - 1
        grid = np.linspace(0.0, 1.0, 4097)[:, None]
        for seg in range(segments):
            i = np.full(len(grid), seg, dtype=np.intp)
            a = at[seg] - pos[seg]
            b = (at[seg + 1] - pos[seg + 1]) - a
            bb = float(b @ b)
            candidates = [0.0, 1.0, min(max(-float(a @ b) / bb, 0.0), 1.0) if bb > 0 else 0.0]
            _, sine = _path_view(pos, at, ups, i, grid)
            sine = np.nan_to_num(sine, nan=0.0)
            low = np.flatnonzero((sine <= np.roll(sine, 1)) & (sine <= np.roll(sine, -1)) & (sine < 0.05))
            for j in low[:64]:
                lo, hi = grid[max(j - 1, 0), 0], grid[min(j + 1, len(grid) - 1), 0]

                def f(t, seg=seg):
                    return float(_path_view(pos, at, ups, np.array([seg]), np.array([[t]]))[1][0])

                candidates.append(float(minimize_scalar(f, bounds=(lo, hi), method="bounded",
                                                        options={"xatol": 1e-12}).x))
            for t in candidates:
                centre = (seg + t) * (n_frames - 1) / segments
                for k in range(int(math.floor(centre)) - 1, int(math.ceil(centre)) + 2):
                    if 0 <= k < n_frames:
                        self.camera_at(k, n_frames)


def _path_view(pos, at, ups, i, t):
    """(distance from position to look_at, sine between view and up) at segment ``i``,
    parameter ``t`` of a camera path, as ``Scene.camera_at`` computes them."""
    view = (at[i] + (at[i + 1] - at[i]) * t) - (pos[i] + (pos[i + 1] - pos[i]) * t)
    up = ups[i] + (ups[i + 1] - ups[i]) * t
    up = np.where(np.linalg.norm(up, axis=1, keepdims=True) < 1e-9, ups[i], up)
    up = up / np.linalg.norm(up, axis=1, keepdims=True)
    distance = np.linalg.norm(view, axis=1)
    with np.errstate(all="ignore"):
        sine = np.linalg.norm(np.cross(view / distance[:, None], up), axis=1)
    return distance, sine


# ---------------------------------------------------------------------------------------------
# Value checks: each takes the value and the "file: key" prefix for messages
# ---------------------------------------------------------------------------------------------
def _fail(where: str, msg: str) -> SceneError:
    return SceneError(f"{where}: {msg}")


def _number(v: Any, where: str, lo=None, hi=None, lo_open=False, hi_open=False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _fail(where, f"must be a number, got {type(v).__name__}")
    try:
        v = float(v)
    except OverflowError:  # a TOML integer past float64
        raise _fail(where, f"must be within float32 range (|x| <= {F32_MAX:.3g}), got {v}") from None
    if not math.isfinite(v):
        raise _fail(where, f"must be finite, got {v}")
    if abs(v) > F32_MAX:
        raise _fail(where, f"must be within float32 range (|x| <= {F32_MAX:.3g}), got {v:g}")
    if v != 0.0 and abs(v) < F32_TINY:
        raise _fail(where, f"must be 0 or at least {F32_TINY:.3g} in magnitude (float32), got {v:g}")
    bad_lo = lo is not None and (v <= lo if lo_open else v < lo)
    bad_hi = hi is not None and (v >= hi if hi_open else v > hi)
    if bad_lo or bad_hi:
        left = "(" if lo_open else "["
        right = ")" if hi_open else "]"
        lo_s = "-inf" if lo is None else f"{lo:g}"
        hi_s = "inf" if hi is None else f"{hi:g}"
        raise _fail(where, f"must be in {left}{lo_s}, {hi_s}{right}, got {v:g}")
    return v


def _integer(v: Any, where: str, lo: int, hi: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise _fail(where, f"must be an integer, got {type(v).__name__}")
    if v < lo or (hi is not None and v > hi):
        raise _fail(where, f"must be an integer in [{lo}, {hi if hi is not None else 'inf'}], got {v}")
    return v


def _vec(v: Any, where: str, n: int = 3, lo=None, hi=None) -> tuple[float, ...]:
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise _fail(where, f"must be a list of {n} numbers")
    return tuple(_number(x, f"{where}[{i}]", lo, hi) for i, x in enumerate(v))


def _unit(v: Any, where: str) -> Vec3:
    x = np.asarray(_vec(v, where))
    n = float(np.linalg.norm(x))
    if n < 1e-12:
        raise _fail(where, "must not be a zero vector")
    return tuple(float(c) for c in x / n)


def _string(v: Any, where: str) -> str:
    if not isinstance(v, str) or not v:
        raise _fail(where, "must be a non-empty string")
    return v


def _table(v: Any, where: str, allowed) -> dict:
    """A TOML table whose keys are all in ``allowed``."""
    if not isinstance(v, dict):
        raise _fail(where, "must be a table")
    for key in v:
        if key not in allowed:
            raise SceneError(f"{where}.{key}: unknown key")
    return v


def _array_of_tables(v: Any, where: str) -> list:
    if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
        raise _fail(where, "must be an array of tables ([[...]])")
    return v


def _check_view(position, look_at, up, where: str) -> None:
    view = tuple(a - b for a, b in zip(vec3(look_at), vec3(position)))  # tuples: run every frame of a path
    distance = norm3(view)
    if distance == 0.0:
        raise _fail(where, "position and look_at coincide")
    if distance < MIN_VIEW_DISTANCE:
        raise _fail(where, f"position and look_at are {distance:.3g} m apart: too close "
                    f"(at least {MIN_VIEW_DISTANCE:g} m)")
    if norm3(cross3(unit3(view), unit3(vec3(up)))) < 1e-6:
        raise _fail(where, "up is parallel to the view direction")


def _check_float32_camera(camera: Camera, where: str) -> None:
    """The matrices the kernels get (float32) are finite: a tiny fov_y or near plane, or a
    camera far from the origin, can overflow them although each number is in range."""
    with np.errstate(all="ignore"):
        packed = CameraMatrices.from_camera(camera).pack()
    if not all(np.all(np.isfinite(packed[name])) for name in packed.dtype.names):
        raise _fail(where, f"the camera's matrices overflow float32 (fov_y {camera.fov_y:g}, near "
                    f"{camera.near:g}, far {camera.far:g}, position {camera.position}): too extreme")


def _check_float32_product(a: float, b: Vec3, where: str, what: str) -> None:
    if any(abs(a * x) > F32_MAX for x in b):
        raise _fail(where, f"{what} overflows float32 ({a:g} x {max(b, key=abs):g} > {F32_MAX:.3g})")


# ---------------------------------------------------------------------------------------------
# Sections
# ---------------------------------------------------------------------------------------------
def _parse_camera(data: Any, src: str) -> tuple[Camera, tuple[CameraKey, ...]]:
    d = DEFAULTS["camera"]
    c = _table(data, f"{src}: camera", (*d, "path"))
    w = f"{src}: camera"
    get = lambda k: c.get(k, d[k])  # noqa: E731
    position = _vec(get("position"), f"{w}.position")
    look_at = _vec(get("look_at"), f"{w}.look_at")
    up = _unit(get("up"), f"{w}.up")
    fov_y = _number(get("fov_y"), f"{w}.fov_y", 0.0, 180.0, lo_open=True, hi_open=True)
    near = _number(get("near"), f"{w}.near", 0.0, lo_open=True)
    far = _number(get("far"), f"{w}.far", near, lo_open=True)
    width = _integer(get("width"), f"{w}.width", 1)
    height = _integer(get("height"), f"{w}.height", 1)
    _check_view(position, look_at, up, w)
    camera = Camera(position, look_at, up, fov_y, near, far, width, height)
    _check_float32_camera(camera, w)

    keys = []
    for i, k in enumerate(_array_of_tables(c.get("path", []), f"{w}.path")):
        kw = f"{w}.path[{i}]"
        _table(k, kw, CAMERA_KEY_KEYS)
        key = CameraKey(
            position=_vec(k.get("position", position), f"{kw}.position"),
            look_at=_vec(k.get("look_at", look_at), f"{kw}.look_at"),
            up=_unit(k.get("up", up), f"{kw}.up"),
            fov_y=_number(k.get("fov_y", fov_y), f"{kw}.fov_y", 0.0, 180.0, True, True),
        )
        _check_view(key.position, key.look_at, key.up, kw)
        _check_float32_camera(dataclasses.replace(camera, position=key.position, look_at=key.look_at,
                                                  up=key.up, fov_y=key.fov_y), kw)
        keys.append(key)
    return camera, tuple(keys)


def _parse_environment(data: Any, src: str) -> Environment:
    d = DEFAULTS["environment"]
    e = _table(data, f"{src}: environment", d)
    return Environment(_vec(e.get("color", d["color"]), f"{src}: environment.color", lo=0.0))


def _parse_light(data: dict, where: str) -> Light:
    d = DEFAULTS["light"]
    _table(data, where, d)
    get = lambda k: data.get(k, d[k])  # noqa: E731
    kind = get("type")
    if kind not in ("point", "directional"):
        raise _fail(f"{where}.type", f'must be "point" or "directional", got {kind!r}')
    shadows = get("shadows")
    if not isinstance(shadows, bool):
        raise _fail(f"{where}.shadows", "must be true or false")
    color = _vec(get("color"), f"{where}.color", lo=0.0)
    intensity = _number(get("intensity"), f"{where}.intensity", 0.0)
    _check_float32_product(intensity, color, where, "intensity x color")
    if kind == "point":
        if "direction" in data:
            raise _fail(f"{where}.direction", "only for directional lights")
        if "position" not in data:
            raise _fail(f"{where}.position", "missing (required for a point light)")
        position, direction = _vec(data["position"], f"{where}.position"), (0.0, -1.0, 0.0)
    else:
        if "position" in data:
            raise _fail(f"{where}.position", "only for point lights")
        if "direction" not in data:
            raise _fail(f"{where}.direction", "missing (required for a directional light)")
        position, direction = (0.0, 0.0, 0.0), _unit(data["direction"], f"{where}.direction")
    return Light(kind, position, direction, color, intensity, shadows)


def _parse_material(data: dict, where: str) -> Material:
    d = DEFAULTS["material"]
    _table(data, where, d)
    if "name" not in data:
        raise _fail(f"{where}.name", "missing")
    get = lambda k: data.get(k, d[k])  # noqa: E731
    return Material(
        name=_string(data["name"], f"{where}.name"),
        base_color=_vec(get("base_color"), f"{where}.base_color", lo=0.0, hi=1.0),
        roughness=_number(get("roughness"), f"{where}.roughness", 0.0, 1.0),
        metalness=_number(get("metalness"), f"{where}.metalness", 0.0, 1.0),
        occlusion=_number(get("occlusion"), f"{where}.occlusion", 0.0, 1.0),
    )


# ---------------------------------------------------------------------------------------------
# Geometry
# ---------------------------------------------------------------------------------------------
def _euler_matrix(degrees: Vec3) -> np.ndarray:
    """Rotation of Euler angles in degrees applied X, then Y, then Z: ``Rz @ Ry @ Rx``."""
    ax, ay, az = np.radians(degrees)
    cx, sx, cy, sy, cz, sz = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay), np.cos(az), np.sin(az)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def object_matrix(scale: Vec3, rotate: Vec3, translate: Vec3) -> np.ndarray:
    """The 4x4 object-to-world matrix: scale first, then rotate (X, Y, Z), then translate."""
    m = np.eye(4)
    m[:3, :3] = _euler_matrix(rotate) @ np.diag(scale)
    m[:3, 3] = translate
    return m


def _transform(corners: np.ndarray, normals: np.ndarray, m: np.ndarray, uvs=None):
    """Apply a 4x4 affine to (T,3,3) corners and (T,3,3) normals (inverse transpose).

    A mirroring transform (negative determinant) swaps two corners of every triangle so that
    the winding still agrees with the normals (CCW front)."""
    lin = m[:3, :3]
    corners = corners @ lin.T + m[:3, 3]
    normals = normals @ np.linalg.inv(lin)  # == normals @ (inv(lin).T).T
    normals = normals / np.maximum(np.linalg.norm(normals, axis=-1, keepdims=True), 1e-30)
    if np.linalg.det(lin) < 0:
        corners, normals = corners[:, ::-1], normals[:, ::-1]
        uvs = None if uvs is None else uvs[:, ::-1]
    return (corners, normals) if uvs is None else (corners, normals, uvs)


def _face_normal_corners(corners: np.ndarray) -> np.ndarray:
    n = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    n = n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-30)
    return np.repeat(n[:, None, :], 3, axis=1)


def _mesh_corners(mesh, smooth: bool) -> tuple[np.ndarray, np.ndarray]:
    """(T,3,3) corners and normals of a trimesh; vertex normals if ``smooth``."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    corners = v[f]
    if smooth:
        normals = np.asarray(mesh.vertex_normals, dtype=np.float64)[f]
    else:
        normals = _face_normal_corners(corners)
    return corners, normals


def _primitive(kind: str, obj: dict, where: str) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    d = DEFAULTS[kind]
    get = lambda k: obj.get(k, d[k])  # noqa: E731
    if kind == "box":
        ext = _vec(get("extents"), f"{where}.extents", lo=0.0)
        return _mesh_corners(trimesh.creation.box(extents=ext), smooth=False)
    if kind == "sphere":
        r = _number(get("radius"), f"{where}.radius", 0.0, lo_open=True)
        sub = _integer(get("subdivisions"), f"{where}.subdivisions", 0, MAX_SUBDIVISIONS)
        mesh = trimesh.creation.icosphere(subdivisions=sub, radius=r)
        corners = np.asarray(mesh.vertices)[mesh.faces]
        # the exact sphere normal at each corner
        normals = corners / np.linalg.norm(corners, axis=-1, keepdims=True)
        return corners, normals
    if kind == "plane":
        sx, sz = _vec(get("size"), f"{where}.size", n=2, lo=0.0)
        x, z = sx / 2, sz / 2
        # counter-clockwise seen from +Y
        corners = np.array(
            [[[-x, 0, -z], [-x, 0, z], [x, 0, z]], [[-x, 0, -z], [x, 0, z], [x, 0, -z]]], float
        )
        normals = np.zeros_like(corners)
        normals[..., 1] = 1.0
        return corners, normals
    # cylinder: trimesh builds it along Z; turn it to +Y
    r = _number(get("radius"), f"{where}.radius", 0.0, lo_open=True)
    h = _number(get("height"), f"{where}.height", 0.0, lo_open=True)
    sections = _integer(get("sections"), f"{where}.sections", 3, MAX_SECTIONS)
    mesh = trimesh.creation.cylinder(radius=r, height=h, sections=sections)
    corners = np.asarray(mesh.vertices)[mesh.faces]
    normals = _face_normal_corners(corners)
    side = np.abs(normals[:, 0, 2]) < 0.5  # faces whose normal is not along the axis
    radial = corners[side].copy()
    radial[..., 2] = 0.0
    normals[side] = radial / np.linalg.norm(radial, axis=-1, keepdims=True)
    z_to_y = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # (x, y, z) -> (x, z, -y)
    return corners @ z_to_y.T, normals @ z_to_y.T


def _has_vertex_normals(mesh) -> bool:
    """Whether the file gave vertex normals (trimesh computes them on demand otherwise)."""
    try:
        return "vertex_normals" in mesh._cache.cache
    except AttributeError:
        return False


def _file_material(mesh, label: str, cache: TextureCache | None = None,
                   extras: dict | None = None) -> Material | None:
    """A glTF metallic-roughness material of a trimesh mesh, read as it is (None if none)."""
    from trimesh.visual.material import PBRMaterial

    mat = getattr(getattr(mesh, "visual", None), "material", None)
    if mat is None:
        return None
    if not isinstance(mat, PBRMaterial):
        try:
            mat = mat.to_pbr()
        except Exception:
            return None
    # trimesh stores baseColorFactor as RGBA uint8; absent factors take glTF's defaults
    bc = mat.baseColorFactor
    base = (1.0, 1.0, 1.0) if bc is None else tuple(float(c) / 255.0 for c in np.asarray(bc)[:3])
    rough = 1.0 if mat.roughnessFactor is None else float(mat.roughnessFactor)
    metal = 1.0 if mat.metallicFactor is None else float(mat.metallicFactor)
    name = mat.name or label

    def clamp(x):
        return float(min(max(x, 0.0), 1.0)) if math.isfinite(x) else 1.0

    from ssr_cl.log import warn

    maps = file_maps(mat, cache or TextureCache(), label, (extras or {}).get(mat.name), warn)
    return Material(name, tuple(clamp(c) for c in base), clamp(rough), clamp(metal), 1.0, maps)


def _is_file(path: Path, where: str) -> bool:
    """``path.is_file()``, with a name the system refuses (too long) as a SceneError."""
    try:
        return path.is_file()
    except OSError as e:
        raise _fail(where, f"cannot read {str(path)[:80]}...: {e.strerror}") from None


def _load_mesh_file(path: Path, where: str):
    """Triangles of every mesh in a file, scene-graph transforms applied.

    Returns a list of (corners, normals, Material | None, uvs | None), one per mesh instance."""
    import trimesh

    if not _is_file(path, where):
        raise _fail(where, f"file not found: {path}")
    try:
        loaded = trimesh.load(str(path), force="scene", process=False)
    except (AssertionError, MemoryError, OverflowError, IndexError) as e:
        # the parser trusted a count or a length the file does not hold (a buffer claimed larger
        # than the file, an accessor past its buffer)
        raise _fail(where, f"cannot read {path.name}: the file is inconsistent (its sizes or "
                    f"indices do not match its data: {type(e).__name__})") from None
    except Exception as e:  # trimesh raises many kinds of errors on bad files
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        if isinstance(e, ValueError) and "reshape" in msg:  # an accessor count past its data
            raise _fail(where, f"{path.name}: the file is inconsistent (its sizes or indices do not "
                               f"match its data: {msg})") from None
        kind = path.suffix.lstrip(".").upper() or "mesh"
        raise _fail(where, f"{path.name}: not a readable {kind} file (corrupt or truncated?): {msg}") from None
    parts = []
    cache, extras = TextureCache(), material_extras(path)
    for node in sorted(loaded.graph.nodes_geometry):  # sorted: a stable material order
        matrix, geom_name = loaded.graph[node]
        mesh = loaded.geometry.get(geom_name)
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            continue  # point clouds, paths
        v = np.asarray(mesh.vertices, dtype=np.float64)
        faces = np.asarray(mesh.faces, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
            raise _fail(where, f"{path.name}: mesh {geom_name!r} is inconsistent (vertices of shape "
                        f"{v.shape}, faces of shape {faces.shape}; 3 coordinates and 3 corners expected)")
        if not np.all(np.isfinite(v)):
            raise _fail(where, f"{path.name}: mesh {geom_name!r} has non-finite vertices")
        if faces.min() < 0 or faces.max() >= len(v):
            bad = int(faces.max() if faces.max() >= len(v) else faces.min())
            raise _fail(where, f"{path.name}: mesh {geom_name!r} has a face index {bad} outside its "
                        f"{len(v)} vertices")
        corners = v[faces]
        normals = _face_normal_corners(corners)
        vn = np.asarray(mesh.vertex_normals, dtype=np.float64) if _has_vertex_normals(mesh) else None
        if vn is not None and vn.shape == v.shape:  # a file's normals of another shape are ignored
            vn = vn[faces]
            ok = np.all(np.isfinite(vn), axis=-1) & (np.linalg.norm(vn, axis=-1) > 1e-8)
            normals = np.where(ok[..., None], vn, normals)
        uvs = mesh_uvs(mesh)
        with np.errstate(all="ignore"):
            corners, normals, *uv = _transform(corners, normals, np.asarray(matrix, dtype=np.float64),
                                               uvs)
        parts.append((corners, normals, _file_material(mesh, f"{path.stem}.{geom_name}", cache, extras),
                      uv[0] if uv else None))
    if not parts:
        raise _fail(where, f"{path.name}: no triangle meshes in the file")
    return parts


def _clean(corners: np.ndarray, normals: np.ndarray, where: str, uvs=None):
    """float32 arrays with degenerate triangles dropped; errors on non-finite data. With
    ``uvs``, returns them too (the kept triangles')."""
    c32 = corners.astype(np.float32)
    if not np.all(np.isfinite(c32)):
        raise _fail(where, "non-finite vertex (NaN, inf or out of float32 range)")
    c = c32.astype(np.float64)
    e1, e2 = c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]
    area2 = np.linalg.norm(np.cross(e1, e2), axis=-1)
    longest = np.max(np.linalg.norm(c - c[:, [1, 2, 0]], axis=-1), axis=-1)
    keep = (area2 > 1e-6 * longest**2) & (area2 > 1e-30)
    if not np.any(keep):
        raise _fail(where, "every triangle is degenerate (zero area)")
    n = normals[keep]
    face = _face_normal_corners(c[keep])
    bad = ~np.all(np.isfinite(n), axis=-1) | (np.linalg.norm(n, axis=-1) < 1e-8)
    n = np.where(bad[..., None], face, n)
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    if uvs is not None:
        return c32[keep], n.astype(np.float32), np.asarray(uvs, np.float32)[keep]
    return c32[keep], n.astype(np.float32)


# ---------------------------------------------------------------------------------------------
# Loading
# ---------------------------------------------------------------------------------------------
class _MaterialTable:
    def __init__(self, materials: list[Material]):
        self.materials = list(materials)
        self.index = {m.name: i for i, m in enumerate(materials)}

    def named(self, name: str) -> int | None:
        return self.index.get(name)

    def add(self, m: Material) -> int:
        """Add a material under a unique name (a file's material may reuse a name)."""
        name, k = m.name, 1
        while name in self.index:
            if self.materials[self.index[name]] == dataclasses.replace(m, name=name):
                return self.index[name]  # the same material again
            k += 1
            name = f"{m.name}#{k}"
        self.index[name] = len(self.materials)
        self.materials.append(dataclasses.replace(m, name=name))
        return self.index[name]

    def default(self) -> int:
        i = self.named(DEFAULT_MATERIAL_NAME)
        if i is None:
            d = DEFAULTS["material"]
            i = self.add(
                Material(DEFAULT_MATERIAL_NAME, d["base_color"], d["roughness"], d["metalness"],
                         d["occlusion"])
            )
        return i


def _parse_object(obj: dict, where: str, base_dir: Path, table: _MaterialTable):
    """(corners, normals, material_ids) of one [[objects]] entry."""
    d = DEFAULTS["object"]
    if "mesh" not in obj:
        _table(obj, where, (*d, *(k for p in PRIMITIVES for k in DEFAULTS[p])))
        raise _fail(f"{where}.mesh", "missing")
    mesh = _string(obj["mesh"], f"{where}.mesh")
    primitive = mesh if mesh in PRIMITIVES else None
    allowed = (*d, *(DEFAULTS[primitive] if primitive else ()))
    for key in obj:
        if key not in allowed and any(key in DEFAULTS[p] for p in PRIMITIVES):
            raise SceneError(f"{where}.{key}: unknown key for mesh {mesh!r}")
    _table(obj, where, allowed)
    if "name" in obj:
        _string(obj["name"], f"{where}.name")
        where = f"{where} ({obj['name']})"
    get = lambda k: obj.get(k, d[k])  # noqa: E731
    s = get("scale")
    if isinstance(s, (int, float)) and not isinstance(s, bool):
        s = [s, s, s]
    scale = _vec(s, f"{where}.scale")
    if any(x == 0.0 for x in scale):
        raise _fail(f"{where}.scale", "must not be zero")
    if any(abs(x) < MIN_SCALE for x in scale):
        raise _fail(f"{where}.scale", f"{min(scale, key=abs):g} is too small (|scale| must be at "
                    f"least {MIN_SCALE:g})")
    matrix = object_matrix(scale, _vec(get("rotate"), f"{where}.rotate"),
                           _vec(get("translate"), f"{where}.translate"))
    mat_index = None
    if obj.get("material") is not None:
        name = _string(obj["material"], f"{where}.material")
        mat_index = table.named(name)
        if mat_index is None:
            raise _fail(f"{where}.material", f"unknown material {name!r}")

    if primitive:
        parts = [(*_primitive(primitive, obj, where), None, None)]
    else:
        if Path(mesh).suffix.lower() not in MESH_SUFFIXES:
            raise _fail(f"{where}.mesh", f"{mesh!r} is neither a primitive (box, sphere, plane, "
                        f"cylinder) nor a mesh file ({', '.join(MESH_SUFFIXES)})")
        parts = _load_mesh_file(base_dir / mesh, f"{where}.mesh")

    out_c, out_n, out_m, out_uv = [], [], [], []
    for corners, normals, file_mat, uvs in parts:
        if uvs is None:
            uvs = np.zeros(corners.shape[:2] + (2,))
        with np.errstate(all="ignore"):  # overflow becomes inf, which _clean reports
            corners, normals, uvs = _transform(corners, normals, matrix, uvs)
            corners, normals, uvs = _clean(corners, normals, where, uvs)
        if mat_index is not None:
            mi = mat_index
        elif file_mat is not None:
            mi = table.add(file_mat)
        else:
            mi = table.default()
        out_c.append(corners)
        out_n.append(normals)
        out_m.append(np.full(len(corners), mi, dtype=np.int32))
        out_uv.append(uvs)
    return np.concatenate(out_c), np.concatenate(out_n), np.concatenate(out_m), np.concatenate(out_uv)


def framed_camera(triangles: np.ndarray, fov_y: float | None = None) -> Camera:
    """A default camera that frames the bounding box of ``triangles`` (front, a bit above)."""
    d = DEFAULTS["camera"]
    fov = d["fov_y"] if fov_y is None else fov_y
    lo, hi = triangles.reshape(-1, 3).min(0).astype(float), triangles.reshape(-1, 3).max(0)
    centre = (lo + hi) / 2
    radius = max(float(np.linalg.norm(hi - lo)) / 2, 1e-3)
    # the bounding sphere fits the vertical fov (and the wider horizontal one)
    dist = radius / math.sin(math.radians(fov) / 2)
    direction = np.array([0.0, 0.35, 1.0]) / np.linalg.norm([0.0, 0.35, 1.0])
    position = centre + direction * dist
    return Camera(
        position=tuple(float(x) for x in position),
        look_at=tuple(float(x) for x in centre),
        up=(0.0, 1.0, 0.0),
        fov_y=float(fov),
        near=max(dist - radius, dist * 1e-3) * 0.5,
        far=(dist + radius) * 2.0,
        width=d["width"],
        height=d["height"],
    )


def scene_warnings(scene: Scene) -> list[str]:
    """What is legal in a scene but probably not what its author wants, one line each (the
    command line prints them as warnings; ``ssr_cl.render()`` issues them with ``warnings``)."""
    out = []
    if not scene.lights:
        out.append(f"{scene.source}: the scene has no [[lights]]: only the environment colour "
                   "lights it, so the image will be dark")
    elif all(light.intensity == 0.0 or max(light.color) == 0.0 for light in scene.lights):
        out.append(f"{scene.source}: every light has zero intensity or colour: the image will be dark")
    return out


def scene_from_dict(data: dict, source: str = "<scene>", base_dir: Path | str = ".") -> Scene:
    """Build a Scene from a parsed TOML dict; mesh paths are relative to ``base_dir``."""
    src = source
    base_dir = Path(base_dir)
    if not isinstance(data, dict):
        raise SceneError(f"{src}: the scene must be a table")
    for key in data:
        if key not in TOP_LEVEL_KEYS:
            raise SceneError(f"{src}: {key}: unknown key")
    has_camera = "camera" in data
    camera, path = _parse_camera(data.get("camera", {}), src)
    environment = _parse_environment(data.get("environment", {}), src)
    lights = tuple(
        _parse_light(x, f"{src}: lights[{i}]")
        for i, x in enumerate(_array_of_tables(data.get("lights", []), f"{src}: lights"))
    )
    materials = []
    for i, x in enumerate(_array_of_tables(data.get("materials", []), f"{src}: materials")):
        m = _parse_material(x, f"{src}: materials[{i}]")
        if any(m.name == other.name for other in materials):
            raise _fail(f"{src}: materials[{i}].name", f"duplicate material name {m.name!r}")
        materials.append(m)
    table = _MaterialTable(materials)

    objects = _array_of_tables(data.get("objects", []), f"{src}: objects")
    if not objects:
        raise SceneError(f"{src}: objects: the scene has no objects (no triangles)")
    parts = [_parse_object(o, f"{src}: objects[{i}]", base_dir, table) for i, o in enumerate(objects)]
    triangles = np.ascontiguousarray(np.concatenate([p[0] for p in parts]), dtype=np.float32)
    normals = np.ascontiguousarray(np.concatenate([p[1] for p in parts]), dtype=np.float32)
    material_ids = np.ascontiguousarray(np.concatenate([p[2] for p in parts]), dtype=np.int32)
    uvs = None
    if scene_textures(table.materials):
        uvs = np.ascontiguousarray(np.concatenate([p[3] for p in parts]), dtype=np.float32)
        uvs.setflags(write=False)
    if not has_camera:
        camera = framed_camera(triangles)
        _check_float32_camera(camera, f"{src}: the camera framing the scene")
    for a in (triangles, normals, material_ids):
        a.setflags(write=False)
    return Scene(camera, path, environment, lights, tuple(table.materials), triangles, normals,
                 material_ids, source, uvs)


def load_scene(path: str | Path, overrides: Mapping[str, Any] | None = None, camera: int | None = None,
               up: str = "y", floor: str = "none") -> Scene:
    """Load a TOML scene file, or a bare mesh file (.glb/.gltf/.obj/.ply): its own glTF
    camera and lights, else a framed default camera and a default light, and the default
    environment. ``overrides`` (``{"materials.floor.roughness": 0.1}``, ``--set``;
    ``ssr_cl.overrides``) change the parsed file before it is checked; ``camera``, ``up`` and
    ``floor`` are for bare mesh files (``ssr_cl.bare_mesh.mesh_scene``)."""
    from ssr_cl.overrides import apply_overrides

    overrides = dict(overrides or {})
    path = Path(path)
    src = str(path)
    if not _is_file(path, src if len(src) <= 200 else src[:80] + "..."):  # a name too long: one line
        if path.is_dir():
            raise SceneError(f"{src}: is a directory; give a scene file (.toml) or a mesh file "
                             f"({', '.join(MESH_SUFFIXES)})")
        raise SceneError(f"{src}: file not found")
    if path.suffix.lower() in MESH_SUFFIXES:
        try:
            return _mesh_file_scene(path, camera, up, floor, overrides)
        except SceneError as e:  # the user gave a mesh, not objects[0]: say it of the file
            text = str(e)
            for inner in (f"{src}: objects[0].mesh: {path.name}: ", f"{src}: objects[0].mesh: ",
                          f"{src}: objects[0]: "):
                if text.startswith(inner):
                    raise SceneError(f"{src}: {text[len(inner):]}") from None
            raise
    if camera is not None or up != "y" or floor != "none":
        raise SceneError(f"{src}: --camera, --up and --floor are for bare mesh files; a scene file "
                         "sets its camera, orientation and objects itself")
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise SceneError(f"{src}: invalid TOML: {e}") from None
    except RecursionError:
        raise SceneError(f"{src}: invalid TOML: arrays or tables nested too deeply") from None
    except UnicodeDecodeError as e:
        raise SceneError(f"{src}: invalid TOML: not UTF-8 text ({e.reason} at byte {e.start})") from None
    except OSError as e:
        raise SceneError(f"{src}: cannot read: {e.strerror}") from None
    return scene_from_dict(apply_overrides(data, overrides, src), src, path.parent)


def _mesh_file_scene(path: Path, camera: int | None, up: str, floor: str,
                     overrides: Mapping[str, Any] | None = None) -> Scene:
    """A bare mesh file as a scene (what ``ssr_cl.bare_mesh`` reads, assembled here); the
    ``--set`` overrides apply to its one object and default light."""
    from ssr_cl import bare_mesh
    from ssr_cl.overrides import apply_overrides

    src = str(path)
    bare_mesh.check_options(src, up, floor)
    obj = {"mesh": path.name}
    if up == "z":
        obj["rotate"] = [-90.0, 0.0, 0.0]  # +Z to +Y (bare_mesh.Z_UP_TO_Y_UP)
    cams, file_lights = bare_mesh.file_view(path, up)
    shadows = floor != "none"
    default_light = [dict(MESH_FILE_LIGHT, shadows=shadows)] if not file_lights else []
    data = apply_overrides({"objects": [obj], "lights": default_light}, dict(overrides or {}), src)
    scene = scene_from_dict(data, src, path.parent)
    if file_lights:  # spot cones are not TOML keys: made here
        vec = lambda v: tuple(float(x) for x in v)  # noqa: E731
        lights = tuple(
            Light(fl["type"], vec(fl["position"]) if fl["type"] != "directional" else (0.0, 0.0, 0.0),
                  vec(fl["direction"]) if fl["type"] != "point" else (0.0, -1.0, 0.0),
                  fl["color"], fl["intensity"], shadows, fl.get("inner_cone", 0.0),
                  fl.get("outer_cone", math.pi / 4))
            for fl in file_lights)
        scene = dataclasses.replace(scene, lights=lights)
    d = DEFAULTS["camera"]
    view = bare_mesh.view_camera(src, cams, camera, scene.triangles, d["width"], d["height"])
    if view is not None:
        scene = dataclasses.replace(scene, camera=Camera(**view))
    if floor == "none":
        return scene
    corners, normals, m = bare_mesh.floor_triangles(scene.triangles, floor)
    materials = scene.materials + (Material(**m),)
    uvs = None if scene.uvs is None else np.concatenate([scene.uvs, np.zeros((2, 3, 2), np.float32)])
    arrays = {"triangles": np.concatenate([scene.triangles, corners]),
              "normals": np.concatenate([scene.normals, normals]),
              "material_ids": np.concatenate([scene.material_ids, np.full(2, len(materials) - 1, np.int32)]),
              "uvs": uvs}
    for a in arrays.values():
        if a is not None:
            a.setflags(write=False)
    if view is None:  # frame the mesh, not the floor; the far plane reaches the floor's edge
        framed = framed_camera(scene.triangles)
        scene = dataclasses.replace(scene, camera=dataclasses.replace(framed, far=framed.far * 20.0))
    return dataclasses.replace(scene, materials=materials, **arrays)
