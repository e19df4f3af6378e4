"""Compaction pass: the reflective 8-pixel row segments and the rows SSR needs
(kernels/compact.cl), on the main device after the pack.

The SSR pass then marches only the listed segments, so its time grows with the reflective
area, and a hybrid run copies only the rows the rays can reach (``Region.reach_rows``) and
brings back only the reflective rows (``Region.rows``). A frame with no reflective pixel
runs no SSR at all.
"""

from __future__ import annotations

import numpy as np
import pyopencl as cl

from ssr_cl.graph.images import ports
from ssr_cl.graph.region import INT_MAX, REGION_RESET, Region  # noqa: F401 - re-exported
from ssr_cl.passes.base import LOCAL_SIZE, PassContext, global_size
from ssr_cl.ssr_methods import march_reach  # noqa: F401 - re-exported (tests, bench)



class CompactPass:
    name = "compact"
    kernel_file = "compact"
    inputs = ports("ssr_depth", "ssr_normal", "ssr_material")
    outputs = ports("ssr_segments", "ssr_region")

    def __init__(self, method: str, params, far: float):
        self.method = method
        self.params = params
        self.far = float(far)  # the scene camera's far plane (a camera path keeps it)

    def defines(self, features, device=None) -> dict:
        return {}

    def run(self, ctx: PassContext, images, wait_for=None) -> cl.Event:
        params = getattr(ctx.settings, "ssr", None) or self.params
        reset = cl.enqueue_copy(ctx.queue, images["ssr_region"], REGION_RESET, is_blocking=False,
                                wait_for=list(wait_for) if wait_for else None)
        kernel = ctx.programs.kernel(self.kernel_file, "ssr_compact")
        kernel.set_args(ctx.camera, np.int32(ctx.width), np.int32(ctx.height),
                        np.float32(params.roughness_cutoff), np.float32(self.reach(ctx)),
                        *(images[p.name] for p in self.inputs), images["ssr_segments"], images["ssr_region"])
        return cl.enqueue_nd_range_kernel(ctx.queue, kernel, global_size(-(-ctx.width // 8), ctx.height),
                                          LOCAL_SIZE, wait_for=[reset])

    def reach(self, ctx: PassContext) -> float:
        params = getattr(ctx.settings, "ssr", None) or self.params
        return march_reach(params, self.method, self.far)
