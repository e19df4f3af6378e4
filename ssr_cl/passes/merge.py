"""Merge pass: lit image + Fresnel-weighted reflection (SSR or environment) -> ``beauty``
(kernels/merge.cl, whose header states the formula).

Inputs ``direct`` and ``reflect_weight`` (the Fresnel weight and roughness of each pixel, 4 planes
of float16 that the lighting pass writes from the G-buffer: 8 bytes a pixel where normal, depth,
albedo and orm are 40) and, unless ``with_ssr=False``, ``ssr`` (4 planes of float16: reflected
radiance rgb + confidence, written by the SSR pass). Output ``beauty``
(4 planes float32: RGB, A = 1 on geometry and 0 on the background).

``MergePass(environment, with_ssr=False)`` builds with ``-DHAS_SSR=0``: reflection = environment
everywhere; it serves the first frame of the pipelined hybrid and scenes without reflective
surfaces. The roughness cut-off is the constructor's, else ``ctx.settings.roughness_cutoff``,
else ``DEFAULT_ROUGHNESS_CUTOFF``; it is a kernel argument, so changing it rebuilds nothing.
On CPU devices the kernel shades 8 pixels a work-item (``-DSHADE_LANES=8``, as the lighting pass).
"""

from __future__ import annotations

import numpy as np
import pyopencl as cl

from ssr_cl.graph.images import IMAGES, ports
from ssr_cl.passes.base import PassContext, defined_kernel, launch
from ssr_cl.passes.lighting import choose_lanes, environment_color, lane_grid

DEFAULT_ROUGHNESS_CUTOFF = 0.5


def roughness_cutoff(explicit, ctx: PassContext) -> float:
    if explicit is not None:
        return float(explicit)
    value = getattr(ctx.settings, "roughness_cutoff", None)
    return float(value) if value is not None else DEFAULT_ROUGHNESS_CUTOFF


class MergePass:
    name = "merge"
    kernel_file = "merge"
    SSR_PORT = IMAGES["ssr"]

    def __init__(self, environment=None, with_ssr: bool = True, roughness_cutoff: float | None = None):
        self.env = environment_color(environment)
        self.with_ssr = bool(with_ssr)
        self.cutoff = roughness_cutoff
        base = ports("direct", "reflect_weight")
        self.inputs = base + ((self.SSR_PORT,) if self.with_ssr else ())
        self.outputs = ports("beauty")

    def defines(self, features, device: cl.Device | None = None) -> dict:
        return {"HAS_SSR": int(self.with_ssr), "SHADE_LANES": choose_lanes(features, device)}

    def run(self, ctx: PassContext, images, wait_for=None) -> cl.Event:
        defines, kernel = defined_kernel(self, ctx, self.kernel_file)
        args = [
            *(np.float32(c) for c in self.env),
            np.float32(roughness_cutoff(self.cutoff, ctx)),
            np.int32(ctx.width), np.int32(ctx.height),
            *(images[p.name] for p in self.inputs),
            images["beauty"],
        ]
        return launch(kernel, lane_grid(ctx, defines["SHADE_LANES"]), args, wait_for)
