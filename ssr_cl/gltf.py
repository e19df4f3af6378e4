"""What trimesh does not keep of a glTF material: samplers, KHR_texture_transform, texCoord,
normalTexture.scale and occlusionTexture.strength, read from the file's JSON.

``material_extras(path)`` returns, by material name, a ``GltfMaterialExtras`` with one
``SlotExtras`` a texture slot the material uses. trimesh names its ``PBRMaterial`` after the
glTF material, so ``ssr_cl.surface.file_maps`` looks the extras up by that name; a name that
several materials share is left out (their extras cannot be told apart). A file that is not
glTF, or whose JSON cannot be read, has none (trimesh reports broken files itself).

KHR_texture_transform (Khronos extension spec): ``uv' = T(offset) R(rotation) S(scale) uv``
with ``R = [[cos r, sin r], [-sin r, cos r]]``; its own ``texCoord`` overrides the slot's.
No OpenCL here.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ssr_cl.textures import REPEAT, WRAP_CODES

SLOTS = ("baseColorTexture", "metallicRoughnessTexture", "normalTexture", "occlusionTexture",
         "emissiveTexture")
IDENTITY = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)  # rows of the 2x3 uv transform


@dataclass(frozen=True)
class SlotExtras:
    wrap: tuple[int, int] = (REPEAT, REPEAT)  # kernel codes (ssr_cl.textures)
    transform: tuple[float, ...] = IDENTITY  # (a, b, c, d, e, f): u' = a u + b v + c, v' = d u + e v + f
    tex_coord: int = 0

    @property
    def lod_offset(self) -> float:
        """0.5 log2 |det| of the transform: how much it scales texel density (for the LOD)."""
        a, b, _, d, e, _ = self.transform
        det = abs(a * e - b * d)
        return 0.5 * math.log2(det) if det > 1e-30 and math.isfinite(det) else 0.0


@dataclass(frozen=True)
class GltfMaterialExtras:
    slots: dict  # slot name -> SlotExtras
    normal_scale: float = 1.0
    occlusion_strength: float = 1.0


def read_json(path: Path) -> dict | None:
    """The JSON chunk of a .glb, or a .gltf file's JSON; None if it cannot be read."""
    try:
        data = Path(path).read_bytes()
        if Path(path).suffix.lower() == ".glb":
            magic, _version, _length = struct.unpack_from("<4sII", data, 0)
            n, kind = struct.unpack_from("<I4s", data, 12)
            if magic != b"glTF" or kind != b"JSON":
                return None
            data = data[20:20 + n]
        header = json.loads(data.decode("utf-8"))
        return header if isinstance(header, dict) else None
    except (OSError, ValueError, struct.error, UnicodeDecodeError):
        return None


def _number(v, default: float) -> float:
    try:
        v = float(v)
    except (TypeError, ValueError):
        return default
    return v if math.isfinite(v) else default


def texture_transform(ext: dict) -> tuple[float, ...]:
    """The 2x3 rows of a KHR_texture_transform object."""
    off = ext.get("offset", [0.0, 0.0])
    scl = ext.get("scale", [1.0, 1.0])
    ox, oy = (_number(off[0], 0.0), _number(off[1], 0.0)) if isinstance(off, list) and len(off) == 2 else (0.0, 0.0)
    sx, sy = (_number(scl[0], 1.0), _number(scl[1], 1.0)) if isinstance(scl, list) and len(scl) == 2 else (1.0, 1.0)
    r = _number(ext.get("rotation", 0.0), 0.0)
    c, s = math.cos(r), math.sin(r)
    m = np.array([[1, 0, ox], [0, 1, oy], [0, 0, 1.0]]) @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1.0]]) \
        @ np.diag([sx, sy, 1.0])
    return tuple(float(x) for x in m[:2].ravel())


def _slot(info: dict, header: dict) -> SlotExtras:
    wrap = (REPEAT, REPEAT)
    textures, samplers = header.get("textures", []), header.get("samplers", [])
    index = info.get("index")
    if isinstance(index, int) and 0 <= index < len(textures) and isinstance(textures[index], dict):
        s = textures[index].get("sampler")
        if isinstance(s, int) and 0 <= s < len(samplers) and isinstance(samplers[s], dict):
            wrap = (WRAP_CODES.get(samplers[s].get("wrapS", 10497), REPEAT),
                    WRAP_CODES.get(samplers[s].get("wrapT", 10497), REPEAT))
    tex_coord = info.get("texCoord", 0)
    transform = IDENTITY
    ext = (info.get("extensions") or {}).get("KHR_texture_transform")
    if isinstance(ext, dict):
        transform = texture_transform(ext)
        tex_coord = ext.get("texCoord", tex_coord)
    return SlotExtras(wrap, transform, tex_coord if isinstance(tex_coord, int) else 0)


def material_extras(path: Path) -> dict[str, GltfMaterialExtras]:
    """Extras of the file's materials by name (see the module docstring)."""
    if Path(path).suffix.lower() not in (".glb", ".gltf"):
        return {}
    header = read_json(path)
    if header is None:
        return {}
    mats = [m for m in header.get("materials", []) if isinstance(m, dict)]
    names = [m.get("name") for m in mats]
    out = {}
    for m, name in zip(mats, names):
        if not isinstance(name, str) or names.count(name) != 1:
            continue
        pbr = m.get("pbrMetallicRoughness") or {}
        slots = {}
        for slot in SLOTS:
            info = (pbr if slot in ("baseColorTexture", "metallicRoughnessTexture") else m).get(slot)
            if isinstance(info, dict):
                slots[slot] = _slot(info, header)
        normal, occl = m.get("normalTexture") or {}, m.get("occlusionTexture") or {}
        out[name] = GltfMaterialExtras(
            slots,
            normal_scale=_number(normal.get("scale", 1.0), 1.0) if isinstance(normal, dict) else 1.0,
            occlusion_strength=min(max(_number(occl.get("strength", 1.0), 1.0), 0.0), 1.0)
            if isinstance(occl, dict) else 1.0,
        )
    return out


# ---------------------------------------------------------------------------------------------
# The file's cameras and KHR_lights_punctual lights
# ---------------------------------------------------------------------------------------------
def _quat_matrix(q) -> np.ndarray:
    x, y, z, w = (float(c) for c in q)
    n = math.sqrt(x * x + y * y + z * z + w * w) or 1.0
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def node_matrix(node: dict) -> np.ndarray:
    """A node's local 4x4: ``matrix`` (column-major) or translation x rotation x scale."""
    m = np.eye(4)
    if isinstance(node.get("matrix"), list) and len(node["matrix"]) == 16:
        return np.asarray(node["matrix"], dtype=np.float64).reshape(4, 4).T
    m[:3, :3] = _quat_matrix(node.get("rotation", [0, 0, 0, 1])) @ np.diag(node.get("scale", [1, 1, 1]))
    m[:3, 3] = node.get("translation", [0, 0, 0])
    return m


def node_worlds(header: dict) -> list[tuple[int, np.ndarray]]:
    """(node index, world matrix) of every node of the default scene, depth first."""
    nodes = header.get("nodes", [])
    scenes = header.get("scenes") or []
    if scenes:
        s = header.get("scene", 0)
        roots = scenes[s if isinstance(s, int) and 0 <= s < len(scenes) else 0].get("nodes", [])
    else:
        children = {c for n in nodes for c in n.get("children", [])}
        roots = [i for i in range(len(nodes)) if i not in children]
    out, stack, seen = [], [(r, np.eye(4)) for r in reversed(roots)], set()
    while stack:
        i, parent = stack.pop()
        if not isinstance(i, int) or not 0 <= i < len(nodes) or i in seen:
            continue  # malformed or cyclic: visit once
        seen.add(i)
        world = parent @ node_matrix(nodes[i])
        out.append((i, world))
        stack.extend((c, world) for c in reversed(nodes[i].get("children", [])))
    return out


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v)
    return v / n if n > 1e-12 and np.isfinite(n) else v


def cameras(header: dict) -> list[dict]:
    """The perspective cameras of the scene's nodes, in node order: ``position``, ``look_at``,
    ``up``, ``fov_y`` (degrees), ``near``, ``far`` (None if infinite), ``aspect`` (or None).
    glTF cameras look down their local -Z with +Y up."""
    defs = header.get("cameras", [])
    out = []
    for i, world in node_worlds(header):
        k = header["nodes"][i].get("camera")
        if not isinstance(k, int) or not 0 <= k < len(defs) or defs[k].get("type") != "perspective":
            continue
        p = defs[k].get("perspective", {})
        rot = world[:3, :3]
        pos = world[:3, 3]
        fwd, up = _unit(rot @ [0, 0, -1.0]), _unit(rot @ [0, 1.0, 0])
        out.append({"position": pos, "look_at": pos + fwd, "up": up,
                    "fov_y": math.degrees(_number(p.get("yfov"), math.radians(45.0))),
                    "near": _number(p.get("znear"), 0.05),
                    "far": _number(p["zfar"], 100.0) if "zfar" in p else None,
                    "aspect": _number(p["aspectRatio"], 0.0) or None if "aspectRatio" in p else None})
    return out


def punctual_lights(header: dict) -> list[dict]:
    """KHR_lights_punctual lights placed by the scene's nodes: ``type``, ``position``,
    ``direction`` (local -Z, pointing from the light), ``color``, ``intensity``, and for
    spots ``inner_cone`` / ``outer_cone`` (radians). Intensities are taken as they are
    (candela or lux read as the renderer's radiant intensity or irradiance)."""
    defs = ((header.get("extensions") or {}).get("KHR_lights_punctual") or {}).get("lights", [])
    out = []
    for i, world in node_worlds(header):
        ext = (header["nodes"][i].get("extensions") or {}).get("KHR_lights_punctual") or {}
        k = ext.get("light")
        if not isinstance(k, int) or not 0 <= k < len(defs) or not isinstance(defs[k], dict):
            continue
        d = defs[k]
        kind = d.get("type")
        if kind not in ("point", "spot", "directional"):
            continue
        color = d.get("color", [1.0, 1.0, 1.0])
        color = [min(max(_number(c, 1.0), 0.0), 1e6) for c in color] if isinstance(color, list) and len(color) == 3 else [1.0] * 3
        light = {"type": kind, "position": world[:3, 3], "direction": _unit(world[:3, :3] @ [0, 0, -1.0]),
                 "color": tuple(color), "intensity": max(_number(d.get("intensity", 1.0), 1.0), 0.0)}
        if kind == "spot":
            spot = d.get("spot") or {}
            outer = min(max(_number(spot.get("outerConeAngle", math.pi / 4), math.pi / 4), 1e-3), math.pi / 2)
            inner = min(max(_number(spot.get("innerConeAngle", 0.0), 0.0), 0.0), outer)
            light.update(inner_cone=inner, outer_cone=outer)
        out.append(light)
    return out
