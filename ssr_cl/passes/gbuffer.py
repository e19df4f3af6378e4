"""Geometry pass: primary rays through the BVH fill the G-buffer (kernels/gbuffer.cl)."""

from __future__ import annotations

import numpy as np

from ssr_cl.passes.base import PassContext, Port, launch


class GBufferPass:
    name = "gbuffer"
    inputs: tuple[Port, ...] = ()  # reads the scene geometry, not images
    outputs = (
        Port("depth", 1, np.float32, "view-axis depth in metres, +inf on a miss"),
        Port("normal", 3, np.float32, "world-space unit normal as the mesh orients it"),
        Port("position", 3, np.float32, "world-space position"),
        Port("albedo", 3, np.float32, "base colour"),
        Port("orm", 3, np.float32, "occlusion, roughness, metalness"),
        Port("material", 1, np.int32, "material index, -1 on a miss"),
        Port("prim", 1, np.int32, "original triangle index, -1 on a miss"),
    )

    def defines(self, features) -> dict:
        return {}

    def run(self, ctx: PassContext, images, wait_for=None):
        kernel = ctx.programs.kernel("gbuffer", defines=self.defines(ctx.features))
        s = ctx.scene
        args = [
            ctx.camera, s.nodes, s.tris, s.tri_normals, s.tri_material, s.tri_prim, s.materials,
            np.int32(ctx.width), np.int32(ctx.height),
            *(images[p.name] for p in self.outputs),
        ]
        return launch(kernel, ctx, args, wait_for)
