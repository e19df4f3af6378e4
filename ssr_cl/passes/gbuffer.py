"""Geometry pass: primary rays through the BVH fill the G-buffer (kernels/gbuffer.cl).

On CPU devices the kernel is built with ``-DGBUFFER_LANES=8``: one work-item traces a 4x2
tile of pixels as a packet of 8 rays in float8 lanes (PoCL does not vectorise the BVH loop
across work-items; see kernels/bvh.h), so the launch covers ``(ceil(W/4), ceil(H/2))``
work-items. On GPUs (``-DGBUFFER_LANES=1``) one work-item traces one pixel over ``(W, H)``.
``features["gbuffer_lanes"]`` (1 or 8) overrides the choice. ``launch_shape`` gives the
global and local sizes of a frame.
"""

from __future__ import annotations

import numpy as np
import pyopencl as cl

from ssr_cl.graph.images import ports
from ssr_cl.passes.base import LOCAL_SIZE, PassContext, Port, defined_kernel, global_size

#: Pixels (x, y) one work-item traces, by GBUFFER_LANES.
TILES = {1: (1, 1), 8: (4, 2)}


class GBufferPass:
    name = "gbuffer"
    inputs: tuple[Port, ...] = ()  # reads the scene geometry, not images
    outputs = ports("depth", "normal", "position", "albedo", "orm", "material", "prim")
    needs_geometry = True  # primary rays through the BVH
    local_size = LOCAL_SIZE

    def __init__(self, emission: bool = False):
        """``emission``: also write the ``emission`` image (scenes with emissive materials)."""
        self.emission = bool(emission)
        if self.emission:
            self.outputs = GBufferPass.outputs + ports("emission")

    def lanes(self, features=None, device: cl.Device | None = None) -> int:
        """8 (4x2 packets) unless the device is a GPU or ``features["gbuffer_lanes"]`` says."""
        lanes = (features or {}).get("gbuffer_lanes")
        if lanes is None:
            gpu = device is not None and bool(device.type & cl.device_type.GPU)
            lanes = 1 if gpu else 8
        if int(lanes) not in TILES:
            raise ValueError(f"gbuffer_lanes {lanes}: choose 1 or 8")
        return int(lanes)

    def defines(self, features, device: cl.Device | None = None) -> dict:
        """Lanes, and the texture code only for scenes that have textures."""
        f = features or {}
        return {"GBUFFER_LANES": self.lanes(features, device),
                "HAS_TEXTURES": bool(f.get("textures", False)),
                "BVH_ALPHA": bool(f.get("alpha_mask", False)),
                "HAS_EMISSION": self.emission}

    def launch_shape(self, width: int, height: int, lanes: int = 8, local=None):
        """(global size, local size) of the kernel for a ``width x height`` frame; ``local``:
        the work-group shape (``PassContext.local``; default the GPU's 16 x 4)."""
        tw, th = TILES[lanes]
        local = tuple(local or self.local_size)
        return global_size(-(-width // tw), -(-height // th), local), local

    def run(self, ctx: PassContext, images, wait_for=None):
        lanes = self.lanes(ctx.features, ctx.queue.device)
        _, kernel = defined_kernel(self, ctx, "gbuffer")
        s = ctx.scene
        kernel.set_args(
            ctx.camera, s.nodes, s.tris, s.tri_normals, s.tri_material, s.tri_prim, s.materials,
            np.int32(ctx.width), np.int32(ctx.height),
            *(images[p.name] for p in GBufferPass.outputs),
            s.tri_uv, s.tri_tangent, s.texels, s.tex_info, s.mat_maps,
            images["emission"] if self.emission else s.mat_maps,  # not written without emission
        )
        gsize, lsize = self.launch_shape(ctx.width, ctx.height, lanes, ctx.local)
        return cl.enqueue_nd_range_kernel(ctx.queue, kernel, gsize, lsize,
                                          wait_for=list(wait_for) if wait_for else None)
