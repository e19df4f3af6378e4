"""Scene features: what a scene uses, computed once, so that kernels carry only that code.

``scene_features`` looks at a ``Scene`` and the render settings and says which materials,
lights and kinds of geometry are present. The graph uses it to leave passes out (no surface
smoother than the roughness cut-off: no pack, no SSR, no copies), and each pass turns it into
sorted ``-D`` options (``pass.defines(features, device)``); programs are cached per (context,
options), so two scenes with the same features share their builds.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


# Roughness from which a scene gets the colour pyramid for cone-traced reflections (the mips
# pass, kernels/ssr.cl SSR_CONE). The kernel itself reads the pyramid only where a hit's cone
# (tan = 0.65 alpha, alpha = roughness^2) is wider than a pixel; below 0.02 it never is in a
# frame of sensible size, so such scenes skip the pass.
GLOSSY_MIN = 0.02


@dataclass(frozen=True)
class SceneFeatures:
    reflective: bool  # some visible material is smoother than the SSR roughness cut-off
    reflective_materials: int  # how many materials are
    metals: bool  # some material has metalness > 0
    roughness_min: float
    roughness_max: float
    point_lights: int
    directional_lights: int
    shadows: bool  # some light casts shadow rays
    vertex_normals: bool  # some triangle has corner normals that differ from its face normal
    environment: bool  # the environment colour is not black
    textures: bool = False  # some used material has a texture map (the G-buffer samples them)
    alpha_mask: bool = False  # some used material is alphaMode MASK (rays skip cut-out texels)
    emission: bool = False  # some used material emits (an emission image, added to the beauty)
    glossy: bool = False  # some reflective material is rough enough for a cone-traced reflection

    def as_dict(self) -> dict:
        return asdict(self)


def _has_vertex_normals(triangles: np.ndarray, normals: np.ndarray) -> bool:
    t = np.asarray(triangles, dtype=np.float64)  # float32 cross products overflow at 1e19 m
    face = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    face /= np.maximum(np.linalg.norm(face, axis=1, keepdims=True), 1e-30)
    return bool((np.abs(normals - face[:, None, :]).max(initial=0.0)) > 1e-4)


def _roughness_min(m) -> float:
    """The smallest roughness a material reaches: its factor, times the metallic-roughness
    map's smallest G where it has one."""
    maps = getattr(m, "maps", None)
    if maps is None or maps.metal_rough is None:
        return m.roughness
    return m.roughness * float(maps.metal_rough.pixels[:, :, 1].min())


def scene_features(scene, roughness_cutoff: float) -> SceneFeatures:
    used = [scene.materials[i] for i in np.unique(scene.material_ids)]
    rough = [_roughness_min(m) for m in used]
    return SceneFeatures(
        reflective=any(r < roughness_cutoff for r in rough),
        reflective_materials=sum(r < roughness_cutoff for r in rough),
        glossy=any(GLOSSY_MIN <= r < roughness_cutoff for r in rough),
        metals=any(m.metalness > 0 for m in used),
        roughness_min=float(min(rough)),
        roughness_max=float(max(rough)),
        point_lights=sum(light.type == "point" for light in scene.lights),
        directional_lights=sum(light.type == "directional" for light in scene.lights),
        shadows=any(light.shadows for light in scene.lights),
        vertex_normals=_has_vertex_normals(scene.triangles, scene.normals),
        environment=bool(np.any(np.asarray(scene.environment.color) > 0)),
        textures=getattr(scene, "uvs", None) is not None and any(
            m.maps is not None and bool(m.maps.textures()) for m in used),
        alpha_mask=any(m.maps is not None and m.maps.alpha_cutoff >= 0 for m in used),
        emission=any(m.maps is not None and max(m.maps.emissive_factor) > 0 for m in used),
    )


def build_options(passes, features: dict, device=None) -> dict[str, tuple[str, ...]]:
    """The sorted ``-D`` options each pass is built with for ``features`` on ``device``."""
    from ssr_cl.programs import define_options

    return {name: define_options(p.defines(features, device)) for name, p in passes.items()}
