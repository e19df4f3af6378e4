"""What a mesh file says about its surfaces beyond geometry: UVs and texture maps.

``mesh_uvs`` gives per-corner UVs of a trimesh mesh in glTF's convention (origin at the
upper-left corner of the image, v down; trimesh stores OpenGL's v up, so v is flipped back).
``file_maps`` turns a trimesh ``PBRMaterial`` (glTF; OBJ/MTL ``map_Kd`` comes as a
``SimpleMaterial`` whose ``to_pbr`` keeps the image) into ``MaterialMaps``: the textures
decoded once a file (``TextureCache``), the glTF factors that go with them.

No OpenCL here. Limits (trimesh does not read them from the file): every map uses
TEXCOORD_0, samplers repeat, KHR_texture_transform is not applied.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ssr_cl.textures import Texture, texture_from_image

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class MaterialMaps:
    """The textures of a glTF metallic-roughness material and the factors that go with them
    (the constant factors stay in ``Material``: base colour, roughness, metalness)."""

    base_color: Texture | None = None  # sRGB decoded, alpha in A
    metal_rough: Texture | None = None  # G roughness, B metalness
    normal: Texture | None = None
    occlusion: Texture | None = None  # R
    emissive: Texture | None = None  # sRGB decoded
    normal_scale: float = 1.0
    occlusion_strength: float = 1.0
    emissive_factor: Vec3 = (0.0, 0.0, 0.0)
    alpha_cutoff: float = -1.0  # alphaMode MASK: texels with alpha below are cut out; -1: opaque
    base_alpha: float = 1.0  # baseColorFactor's alpha

    def textures(self) -> tuple[Texture, ...]:
        return tuple(t for t in (self.base_color, self.metal_rough, self.normal, self.occlusion,
                                 self.emissive) if t is not None)


class TextureCache:
    """Decoded textures of one file, by (image identity, sRGB): a shared image is decoded once."""

    def __init__(self):
        self._by_key: dict[tuple[int, bool], tuple[object, Texture]] = {}

    def get(self, image, srgb: bool, name: str) -> Texture | None:
        if image is None:
            return None
        key = (id(image), srgb)
        if key not in self._by_key:  # the image is kept too, so its id stays unique
            self._by_key[key] = (image, texture_from_image(image, srgb, name=name))
        return self._by_key[key][1]


def mesh_uvs(mesh) -> np.ndarray | None:
    """(F, 3, 2) float64 per-corner UVs (glTF convention), or None if the mesh has none."""
    uv = getattr(getattr(mesh, "visual", None), "uv", None)
    if uv is None:
        return None
    uv = np.asarray(uv, dtype=np.float64)
    if uv.ndim != 2 or uv.shape[1] != 2 or len(uv) != len(mesh.vertices):
        return None
    uv = np.where(np.isfinite(uv), uv, 0.0)
    uv = np.clip(uv, -1e6, 1e6)
    uv[:, 1] = 1.0 - uv[:, 1]
    return uv[np.asarray(mesh.faces, dtype=np.int64)]


def _finite(x, default: float) -> float:
    try:
        x = float(x)
    except (TypeError, ValueError):
        return default
    return x if math.isfinite(x) else default


def file_maps(pbr, cache: TextureCache, label: str) -> MaterialMaps | None:
    """The texture maps of a trimesh PBRMaterial, or None if it has neither textures nor
    emission nor an alpha mask."""
    name = pbr.name or label
    maps = MaterialMaps(
        base_color=cache.get(pbr.baseColorTexture, True, f"{name}.baseColor"),
        metal_rough=cache.get(pbr.metallicRoughnessTexture, False, f"{name}.metallicRoughness"),
        normal=cache.get(pbr.normalTexture, False, f"{name}.normal"),
        occlusion=cache.get(pbr.occlusionTexture, False, f"{name}.occlusion"),
        emissive=cache.get(pbr.emissiveTexture, True, f"{name}.emissive"),
        emissive_factor=_emissive(pbr),
        alpha_cutoff=_alpha_cutoff(pbr),
        base_alpha=_base_alpha(pbr),
    )
    if not maps.textures() and maps.emissive_factor == (0.0, 0.0, 0.0) and maps.alpha_cutoff < 0:
        return None
    return maps


def _emissive(pbr) -> Vec3:
    e = getattr(pbr, "emissiveFactor", None)
    if e is None:  # glTF's default is black, with or without an emissive texture
        return (0.0, 0.0, 0.0)
    e = np.asarray(e, dtype=np.float64).ravel()[:3]
    return tuple(min(max(_finite(c, 0.0), 0.0), 1e6) for c in e) if len(e) == 3 else (0.0,) * 3


def _alpha_cutoff(pbr) -> float:
    if getattr(pbr, "alphaMode", None) != "MASK":
        return -1.0
    c = getattr(pbr, "alphaCutoff", None)
    return min(max(_finite(0.5 if c is None else c, 0.5), 0.0), 1.0)


def _base_alpha(pbr) -> float:
    bc = getattr(pbr, "baseColorFactor", None)
    if bc is None:
        return 1.0
    bc = np.asarray(bc).ravel()
    return float(bc[3]) / 255.0 if len(bc) >= 4 else 1.0


def scene_textures(materials) -> tuple[Texture, ...]:
    """Every texture of ``materials``, once each (by identity), in material order."""
    seen: dict[int, Texture] = {}
    for m in materials:
        maps = getattr(m, "maps", None)
        for t in maps.textures() if maps is not None else ():
            seen.setdefault(id(t), t)
    return tuple(seen.values())
