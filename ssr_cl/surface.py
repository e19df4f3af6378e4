"""What a mesh file says about its surfaces beyond geometry: UVs and texture maps.

``mesh_uvs`` gives per-corner UVs of a trimesh mesh in glTF's convention (origin at the
upper-left corner of the image, v down; trimesh stores OpenGL's v up, so v is flipped back).
``file_maps`` turns a trimesh ``PBRMaterial`` (glTF; OBJ/MTL ``map_Kd`` comes as a
``SimpleMaterial`` whose ``to_pbr`` keeps the image) into ``MaterialMaps``: the textures
decoded once a file (``TextureCache``), the glTF factors that go with them.

Samplers' wrap modes, KHR_texture_transform, normalTexture.scale and
occlusionTexture.strength come from the glTF JSON (``ssr_cl.gltf``: trimesh drops them).
Limit: trimesh reads only TEXCOORD_0, so a map on another set is sampled with set 0 (with a
warning). No OpenCL here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ssr_cl.gltf import IDENTITY, SLOTS, GltfMaterialExtras, SlotExtras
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
    # per slot (base, metal-rough, normal, occlusion, emissive): the 2x3 uv transform rows
    # (KHR_texture_transform) and its LOD offset 0.5 log2 |det|
    transforms: tuple = ((*IDENTITY, 0.0),) * 5

    def textures(self) -> tuple[Texture, ...]:
        return tuple(t for t in (self.base_color, self.metal_rough, self.normal, self.occlusion,
                                 self.emissive) if t is not None)


class TextureCache:
    """Decoded textures of one file, by (image identity, sRGB): a shared image is decoded once."""

    def __init__(self):
        self._by_key: dict[tuple, tuple[object, Texture]] = {}

    def get(self, image, srgb: bool, name: str, wrap=(0, 0)) -> Texture | None:
        if image is None:
            return None
        key = (id(image), srgb, tuple(wrap))
        if key not in self._by_key:  # the image is kept too, so its id stays unique
            self._by_key[key] = (image, texture_from_image(image, srgb, wrap, name=name))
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


def file_maps(pbr, cache: TextureCache, label: str,
              extras: GltfMaterialExtras | None = None, warn=None) -> MaterialMaps | None:
    """The texture maps of a trimesh PBRMaterial (with the glTF ``extras`` of its material, if
    known), or None if it has neither textures nor emission nor an alpha mask. ``warn``: a
    callable taking a one-line message (maps on a TEXCOORD set other than 0)."""
    name = pbr.name or label
    slot = {s: (extras.slots.get(s) if extras else None) or SlotExtras() for s in SLOTS}
    for s, e in slot.items():
        if e.tex_coord != 0 and warn is not None:
            warn(f"{name}.{s}: TEXCOORD_{e.tex_coord} is not read (trimesh loads set 0 only); "
                 "sampling with TEXCOORD_0")
    images = (pbr.baseColorTexture, pbr.metallicRoughnessTexture, pbr.normalTexture,
              pbr.occlusionTexture, pbr.emissiveTexture)
    srgb = (True, False, False, False, True)
    tex = [cache.get(im, sr, f"{name}.{s}", slot[s].wrap) for im, sr, s in zip(images, srgb, SLOTS)]
    maps = MaterialMaps(
        *tex,
        normal_scale=extras.normal_scale if extras else 1.0,
        occlusion_strength=extras.occlusion_strength if extras else 1.0,
        emissive_factor=_emissive(pbr),
        alpha_cutoff=_alpha_cutoff(pbr),
        base_alpha=_base_alpha(pbr),
        transforms=tuple((*slot[s].transform, slot[s].lod_offset) for s in SLOTS),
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
