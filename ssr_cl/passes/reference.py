"""Reference pass: ray-traced mirror reflection of every reflective pixel (kernels/reference.cl),
the ground truth the SSR result is measured against. ``spp`` > 1 (``--reference-spp``): glossy
pixels get the mean of that many GGX-sampled reflection rays instead of the mirror ray.

Inputs ``depth, normal, position, orm`` (the depth also serves the on-screen visibility test)
and ``ctx.scene`` (geometry.SceneBuffers). Output ``ref`` (4 planes float32): reflected radiance
rgb, A = 1 where the reflected hit is visible on screen (what SSR could find), else 0;
non-reflective and background pixels are 0. Lights and environment as for ``LightingPass``;
the roughness cut-off as for ``MergePass``.
"""

from __future__ import annotations

import numpy as np
import pyopencl as cl

from ssr_cl.errors import UsageError
from ssr_cl.graph.images import ports
from ssr_cl.passes.base import PassContext, launch
from ssr_cl.passes.lighting import LightBuffers, environment_color, pack_lights, shadow_defines
from ssr_cl.passes.merge import roughness_cutoff


MAX_SPP = 1024  # kernels/reference.cl REF_MAX_SPP


class ReferencePass:
    name = "reference"
    kernel_file = "reference"
    inputs = ports("depth", "normal", "position", "orm")
    outputs = ports("ref")
    needs_geometry = True  # reflection rays through the BVH

    def __init__(self, lights=(), environment=None, roughness_cutoff: float | None = None,
                 spp: int = 1):
        if not (isinstance(spp, int) and 1 <= spp <= MAX_SPP):
            raise UsageError(f"--reference-spp {spp!r}: choose a whole number from 1 to {MAX_SPP}")
        self.spp = spp  # > 1: GGX samples of glossy pixels (kernels/reference.cl)
        self.lights = tuple(lights)
        self.table = pack_lights(self.lights)
        self.env = environment_color(environment)
        self.cutoff = roughness_cutoff
        self._buffers = LightBuffers(self.table)

    def defines(self, features, device=None) -> dict:
        """Lights and shadows; -DBVH_ALPHA=1 for scenes with alphaMode MASK materials
        (reflected and shadow rays pass through cut-out texels); -DHAS_TEXTURES=1 and
        -DHAS_EMISSION=1 shade the reflected hits with their textures and emission."""
        f = features or {}
        d = shadow_defines(self.table, features)
        d["BVH_ALPHA"] = int(bool(f.get("alpha_mask", False)))
        d["HAS_TEXTURES"] = int(bool(f.get("textures", False)))  # reflected hits textured too
        d["HAS_EMISSION"] = int(bool(f.get("emission", False)))
        return d

    def run(self, ctx: PassContext, images, wait_for=None) -> cl.Event:
        if ctx.scene is None:
            raise ValueError("the reference pass traces rays: it needs ctx.scene")
        kernel = ctx.programs.kernel(self.kernel_file, defines=self.defines(ctx.features))
        lights, _ = self._buffers.get(ctx.context)
        s = ctx.scene
        args = [
            ctx.camera, lights, np.int32(len(self.table)),
            *(np.float32(c) for c in self.env),
            np.float32(roughness_cutoff(self.cutoff, ctx)), np.int32(self.spp),
            s.nodes, s.tris, s.tri_normals, s.tri_material, s.materials,
            s.tri_uv, s.tri_tangent, s.mat_maps, s.texels, s.tex_info,  # textures, masks
            np.int32(ctx.width), np.int32(ctx.height),
            *(images[p.name] for p in self.inputs),
            images["ref"],
        ]
        return launch(kernel, ctx, args, wait_for)
