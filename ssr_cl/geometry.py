"""Scene geometry on one device: the BVH and the triangle data in BVH order.

``upload_scene`` packs a ``Scene`` and its ``BVH`` into the layouts of docs/architecture.md
("Device geometry") and copies them to one context once; every pass that traces rays (the
G-buffer, shadow rays, the reference reflection) reads the same ``SceneBuffers``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyopencl as cl

MATERIAL_FLOATS = 8  # base_color.rgb, roughness, metalness, occlusion, 0, 0


def pack_materials(materials) -> np.ndarray:
    """(M, 8) float32 material table in the order of ``scene.materials``."""
    table = np.zeros((len(materials), MATERIAL_FLOATS), dtype=np.float32)
    for row, m in zip(table, materials):
        row[0:3] = m.base_color
        row[3], row[4], row[5] = m.roughness, m.metalness, m.occlusion
    return table


def pack_triangles(scene, bvh) -> dict[str, np.ndarray]:
    """Host arrays in BVH order: corners and normals as float4, material and original index."""
    order = bvh.order
    corners = np.zeros((len(order), 3, 4), dtype=np.float32)
    corners[:, :, :3] = scene.triangles[order]
    normals = np.zeros((len(order), 3, 4), dtype=np.float32)
    normals[:, :, :3] = scene.normals[order]
    return {
        "tris": corners,
        "tri_normals": normals,
        "tri_material": np.ascontiguousarray(scene.material_ids[order], dtype=np.int32),
        "tri_prim": np.ascontiguousarray(order, dtype=np.int32),
        "materials": pack_materials(scene.materials),
        "nodes": np.ascontiguousarray(bvh.nodes),
    }


@dataclass
class SceneBuffers:
    """Read-only device copies of the scene; ``nbytes`` is what the upload moved."""

    nodes: cl.Buffer
    tris: cl.Buffer
    tri_normals: cl.Buffer
    tri_material: cl.Buffer
    tri_prim: cl.Buffer
    materials: cl.Buffer
    n_triangles: int
    n_materials: int
    nbytes: int


def upload_scene(context: cl.Context, scene, bvh) -> SceneBuffers:
    arrays = pack_triangles(scene, bvh)
    flags = cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR
    buffers = {name: cl.Buffer(context, flags, hostbuf=a) for name, a in arrays.items()}
    return SceneBuffers(
        **buffers,
        n_triangles=len(bvh.order),
        n_materials=len(scene.materials),
        nbytes=sum(a.nbytes for a in arrays.values()),
    )
