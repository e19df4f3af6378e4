"""Compaction pass: the reflective 8-pixel row segments and the rows SSR needs
(kernels/compact.cl), on the main device after the pack.

The SSR pass then marches only the listed segments, so its time grows with the reflective
area, and a hybrid run copies only the rows the rays can reach (``Region.reach_rows``) and
brings back only the reflective rows (``Region.rows``). A frame with no reflective pixel
runs no SSR at all.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from ssr_cl.passes.base import LOCAL_SIZE, PassContext, Port, global_size
from ssr_cl.ssr_methods import march_reach  # noqa: F401 - re-exported (tests, bench)

INT_MAX = np.iinfo(np.int32).max
REGION_RESET = np.array([0, INT_MAX, -1, INT_MAX, -1, 0, 0, 0], dtype=np.int32)


@dataclass(frozen=True)
class Region:
    """What the compaction found in one frame."""

    segments: int  # reflective 8-pixel row segments
    rows: tuple[int, int]  # [first, end) rows with a reflective pixel
    reach_rows: tuple[int, int]  # [first, end) rows the reflected rays can read

    @classmethod
    def from_array(cls, a: np.ndarray) -> "Region":
        if a[0] == 0:
            return cls(0, (0, 0), (0, 0))
        return cls(int(a[0]), (int(a[1]), int(a[2]) + 1), (int(a[3]), int(a[4]) + 1))

    @classmethod
    def whole(cls, width: int, height: int) -> "Region":
        """Every segment and every row (no compaction)."""
        return cls(height * -(-width // 8), (0, height), (0, height))

    def as_header(self) -> dict:
        return {"segments": self.segments, "rows": list(self.rows), "reach_rows": list(self.reach_rows)}


class CompactPass:
    name = "compact"
    kernel_file = "compact"
    inputs = (
        Port("ssr_depth", 1, np.float32, "view-axis depth, +inf on a miss"),
        Port("ssr_normal", 2, np.float16, "octahedral world normal"),
        Port("ssr_material", 2, np.float16, "roughness, metalness"),
    )
    outputs = (
        Port("ssr_segments", 1, np.int32, "indices of the reflective 8-pixel row segments", per_segment=True),
        Port("ssr_region", 1, np.int32, "count, reflective rows, reachable rows (8 ints)", elements=8),
    )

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

    @staticmethod
    def read_region(queue: cl.CommandQueue, images, host: np.ndarray, wait_for=None) -> Region:
        """Blocking read of the 8-int region record (a small sync point on the main device)."""
        cl.enqueue_copy(queue, host[:8], images["ssr_region"], wait_for=wait_for)
        return Region.from_array(host)
