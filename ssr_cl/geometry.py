"""Scene geometry on one device: the BVH and the triangle data in BVH order.

``upload_scene`` packs a ``Scene`` and its ``BVH`` into the layouts of docs/architecture.md
("Device geometry") and copies them to one context once; every pass that traces rays (the
G-buffer, shadow rays, the reference reflection) reads the same ``SceneBuffers``.

A scene with textures also gets (``pack_surface``): per-triangle UVs and ray-cone LOD bias
(``tri_uv``, 8 floats: u0 v0 u1 v1 u2 v2 bias 0), corner tangents (``tri_tangent``: 3 float4
a triangle, xyz and handedness; ``textures.corner_tangents``),
the texture store (``texels``, ``tex_info``: ``ssr_cl.textures``) and the map table
(``mat_maps``, ``MAPS_FLOATS`` a material: ``pack_maps``). Without textures these are
4-byte placeholders that no kernel reads (the G-buffer is built with ``HAS_TEXTURES=0``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from ssr_cl.textures import build_store, corner_tangents, triangle_lod_bias

MATERIAL_FLOATS = 8  # base_color.rgb, roughness, metalness, occlusion, 0, 0
# base, metal-rough, normal, occlusion, emissive texture index (-1 none), normal scale,
# occlusion strength, alpha cutoff (-1 opaque), emissive factor rgb, base alpha, 0 x 4, then
# 8 floats a slot (same order): uv transform rows a b c d e f, its LOD offset, 0
MAPS_FLOATS = 56


def pack_materials(materials) -> np.ndarray:
    """(M, 8) float32 material table in the order of ``scene.materials``."""
    table = np.zeros((len(materials), MATERIAL_FLOATS), dtype=np.float32)
    for row, m in zip(table, materials):
        row[0:3] = m.base_color
        row[3], row[4], row[5] = m.roughness, m.metalness, m.occlusion
    return table


def pack_maps(materials, textures) -> np.ndarray:
    """(M, MAPS_FLOATS) float32 map table; texture indices into ``textures``."""
    index = {id(t): k for k, t in enumerate(textures)}
    table = np.zeros((max(len(materials), 1), MAPS_FLOATS), dtype=np.float32)
    table[:, 0:5] = -1.0
    table[:, 5:7] = 1.0
    table[:, 7] = -1.0
    table[:, 11] = 1.0
    for k in range(5):
        table[:, 16 + 8 * k: 22 + 8 * k] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)
    for row, m in zip(table, materials):
        maps = getattr(m, "maps", None)
        if maps is None:
            continue
        for k, t in enumerate((maps.base_color, maps.metal_rough, maps.normal, maps.occlusion,
                               maps.emissive)):
            row[k] = -1 if t is None else index[id(t)]
        row[5], row[6], row[7] = maps.normal_scale, maps.occlusion_strength, maps.alpha_cutoff
        row[8:11] = maps.emissive_factor
        row[11] = maps.base_alpha
        for k, tr in enumerate(maps.transforms):
            row[16 + 8 * k: 23 + 8 * k] = tr
    return table


def pack_surface(scene, bvh) -> dict[str, np.ndarray]:
    """The texture arrays of ``scene`` (placeholders if it has no textures), BVH order."""
    textures = getattr(scene, "textures", ())  # scenes made by hand may have neither
    if not textures or getattr(scene, "uvs", None) is None:  # the map table still says which are masked
        one = np.zeros(4, dtype=np.float32)
        return {"tri_uv": one, "tri_tangent": one, "texels": np.zeros(4, np.float16),
                "tex_info": np.zeros(4, np.int32), "mat_maps": pack_maps(scene.materials, ())}
    order = bvh.order
    tris, uvs = scene.triangles[order], scene.uvs[order]
    tri_uv = np.zeros((len(order), 8), dtype=np.float32)
    tri_uv[:, 0:6] = uvs.reshape(-1, 6)
    tri_uv[:, 6] = triangle_lod_bias(tris, uvs)
    store = build_store(textures)
    return {
        "tri_uv": tri_uv,
        "tri_tangent": np.ascontiguousarray(corner_tangents(scene.triangles, scene.normals, scene.uvs)[order]),
        "texels": store.texels,
        "tex_info": store.info,
        "mat_maps": pack_maps(scene.materials, textures),
    }


def pack_triangles(scene, bvh) -> dict[str, np.ndarray]:
    """Host arrays in BVH order: corners and normals as float4, material and original index.
    The corners' fourth components, which the intersection tests do not read, carry the
    triangle's material (first corner) and original index (second) as int32 bits too, so that
    the G-buffer reads them from the cache lines the hit test has just loaded rather than
    missing on two more arrays."""
    order = bvh.order
    corners = np.zeros((len(order), 3, 4), dtype=np.float32)
    corners[:, :, :3] = scene.triangles[order]
    ids = corners.view(np.int32)
    ids[:, 0, 3] = scene.material_ids[order]
    ids[:, 1, 3] = order
    normals = np.zeros((len(order), 3, 4), dtype=np.float32)
    normals[:, :, :3] = scene.normals[order]
    return {
        "tris": corners,
        "tri_normals": normals,
        "tri_material": np.ascontiguousarray(scene.material_ids[order], dtype=np.int32),
        "tri_prim": np.ascontiguousarray(order, dtype=np.int32),
        "materials": pack_materials(scene.materials),
        "nodes": np.ascontiguousarray(bvh.nodes),
        **pack_surface(scene, bvh),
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
    tri_uv: cl.Buffer
    tri_tangent: cl.Buffer
    texels: cl.Buffer
    tex_info: cl.Buffer
    mat_maps: cl.Buffer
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
