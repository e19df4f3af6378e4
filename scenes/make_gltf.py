"""Generate scenes/assets/helmet_like.glb: a small helmet-like model with a few PBR materials.

    /work/venv/bin/python scenes/make_gltf.py

The output is committed (it is deterministic, ~100 KB). It exercises the glTF path of
ssr_cl.scene: several meshes, node transforms of the scene graph (translations, a rotation and
a scale), vertex normals (smooth dome, flat visor/plates) and metallic-roughness materials
(baseColorFactor, roughnessFactor, metallicFactor) that the loader reads as they are.

Materials (name: base colour, roughness, metalness):
  gold_shell:   (1.0, 0.77, 0.34), 0.25, 1.0   dome
  dark_visor:   (0.02, 0.02, 0.03), 0.05, 0.0  visor (glossy dielectric)
  brushed_steel:(0.56, 0.57, 0.58), 0.4, 1.0   side ears and the crest
  rubber:       (0.08, 0.08, 0.08), 0.9, 0.0   neck ring
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
from trimesh.transformations import rotation_matrix, scale_matrix, translation_matrix
from trimesh.visual.material import PBRMaterial

OUT = Path(__file__).resolve().parent / "assets" / "helmet_like.glb"

MATERIALS = {
    "gold_shell": ((1.0, 0.77, 0.34), 0.25, 1.0),
    "dark_visor": ((0.02, 0.02, 0.03), 0.05, 0.0),
    "brushed_steel": ((0.56, 0.57, 0.58), 0.4, 1.0),
    "rubber": ((0.08, 0.08, 0.08), 0.9, 0.0),
}


def _with_material(mesh: trimesh.Trimesh, name: str, smooth: bool) -> trimesh.Trimesh:
    if not smooth:  # one vertex per corner, so vertex normals are face normals
        mesh.unmerge_vertices()
    mesh.vertex_normals  # noqa: B018 - computed and cached, so the glb carries NORMAL
    color, rough, metal = MATERIALS[name]
    mesh.visual = trimesh.visual.TextureVisuals(
        material=PBRMaterial(
            name=name, baseColorFactor=[*color, 1.0], roughnessFactor=rough, metallicFactor=metal
        )
    )
    return mesh


def build() -> trimesh.Scene:
    scene = trimesh.Scene()
    # dome: the upper half of an icosphere, radius 1, centred at y = 0.3
    dome = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    centres = dome.triangles_center
    dome.update_faces(centres[:, 1] > -0.15)
    dome.remove_unreferenced_vertices()
    scene.add_geometry(_with_material(dome, "gold_shell", True), node_name="dome",
                       geom_name="dome", transform=translation_matrix([0.0, 0.3, 0.0]))
    # visor: a thin curved-ish plate (a flattened box) in front, tilted forward 10 degrees
    visor = trimesh.creation.box(extents=[1.3, 0.45, 0.08])
    m = translation_matrix([0.0, 0.35, 0.93]) @ rotation_matrix(np.radians(-10), [1, 0, 0])
    scene.add_geometry(_with_material(visor, "dark_visor", False), node_name="visor",
                       geom_name="visor", transform=m)
    # ears: two steel cylinders on the sides (axis along X), an instance of one geometry
    ear = trimesh.creation.cylinder(radius=0.25, height=0.12, sections=24)
    ear = _with_material(ear, "brushed_steel", False)
    turn = rotation_matrix(np.pi / 2, [0, 1, 0])
    for side, x in (("ear_left", -1.0), ("ear_right", 1.0)):
        scene.add_geometry(ear, node_name=side, geom_name="ear",
                           transform=translation_matrix([x, 0.2, 0.0]) @ turn)
    # crest: a scaled box along the top
    crest = trimesh.creation.box(extents=[1.0, 1.0, 1.0])
    m = translation_matrix([0.0, 1.3, -0.1]) @ scale_matrix(1.0) @ np.diag([0.12, 0.1, 1.4, 1.0])
    scene.add_geometry(_with_material(crest, "brushed_steel", False), node_name="crest",
                       geom_name="crest", transform=m)
    # neck ring: a rubber annulus below the dome
    ring = trimesh.creation.annulus(r_min=0.7, r_max=0.95, height=0.2, sections=48)
    m = translation_matrix([0.0, 0.05, 0.0]) @ rotation_matrix(np.pi / 2, [1, 0, 0])
    scene.add_geometry(_with_material(ring, "rubber", False), node_name="neck",
                       geom_name="neck", transform=m)
    return scene


def main() -> None:
    OUT.parent.mkdir(parents=True, exist_ok=True)
    data = build().export(file_type="glb", include_normals=True)
    OUT.write_bytes(data)
    print(f"wrote {OUT} ({len(data)} bytes)")


if __name__ == "__main__":
    main()
