"""Compaction pass: the reflective 8-pixel row segments and the rows SSR needs
(kernels/compact.cl), on the main device after the pack.

The SSR pass then marches only the listed segments, so its time grows with the reflective
area, and a hybrid run copies only the rows the rays can reach (``Region.reach_rows``) and
brings back only the reflective rows (``Region.rows``). A frame with no reflective pixel
runs no SSR at all. The kernel is a work-group reduction (64 segments of a row a group, one
``atomic_add`` a group for its place in the list), so the list comes in no fixed order; the SSR
pass and the copies need none. ``compact_reference`` is its numpy mirror.
"""

from __future__ import annotations

import numpy as np
import pyopencl as cl

from ssr_cl.graph.images import ports
from ssr_cl.graph.region import INT_MAX, REGION_RESET, Region  # noqa: F401 - re-exported
from ssr_cl.passes.base import PassContext, defined_kernel, global_size
from ssr_cl.ssr_methods import march_reach  # noqa: F401 - re-exported (tests, bench)



# Work-groups of 64 segments of one row (COMPACT_GROUP_X x COMPACT_GROUP_Y of kernels/compact.cl,
# which requires this size): one place in each of the 4 planes it reads, as pack's groups.
LOCAL = (64, 1)


class CompactPass:
    name = "compact"
    kernel_file = "compact"
    inputs = ports("ssr_depth", "ssr_normal", "ssr_material")
    outputs = ports("ssr_segments", "ssr_region")

    def __init__(self, method: str, params, far: float, reach: bool = True):
        """``reach``: also find the rows the reflected rays can reach (``Region.reach_rows``),
        which bound the copies to a second device; a schedule with none (``--mode single``)
        leaves them out (``-DCOMPACT_REACH=0``: 2.8 -> 1.0 ms at 1280x720 on Debian PoCL) and
        its record says None."""
        self.method = method
        self.params = params
        self.far = float(far)  # the scene camera's far plane (a camera path keeps it)
        self.with_reach = bool(reach)

    def defines(self, features, device=None) -> dict:
        return {} if self.with_reach else {"COMPACT_REACH": 0}

    def run(self, ctx: PassContext, images, wait_for=None) -> cl.Event:
        params = getattr(ctx.settings, "ssr", None) or self.params
        reset = cl.enqueue_copy(ctx.queue, images["ssr_region"], REGION_RESET, is_blocking=False,
                                wait_for=list(wait_for) if wait_for else None)
        _, kernel = defined_kernel(self, ctx, self.kernel_file, "ssr_compact")
        kernel.set_args(ctx.camera, np.int32(ctx.width), np.int32(ctx.height),
                        np.float32(params.roughness_cutoff), np.float32(self.reach(ctx)),
                        *(images[p.name] for p in self.inputs), images["ssr_segments"], images["ssr_region"])
        return cl.enqueue_nd_range_kernel(ctx.queue, kernel, global_size(-(-ctx.width // 8), ctx.height, LOCAL),
                                          LOCAL, wait_for=[reset])

    def reach(self, ctx: PassContext) -> float:
        params = getattr(ctx.settings, "ssr", None) or self.params
        return march_reach(params, self.method, self.far)


# ---------------------------------------------------------------------------------------------
# numpy mirror (tests)


def compact_reference(cam, ssr_depth, ssr_normal, ssr_material, roughness_cutoff: float,
                      reach: float) -> dict:
    """What the compact kernel finds, in float64 numpy: the set of reflective segment indices
    and the region record's five values (``REGION_RESET`` where nothing reflects). ``cam`` is a
    ``camera.CameraMatrices``; the inputs are the pack's planes (float32 depth, float16 normal
    and material planes)."""
    from ssr_cl.passes.pack import oct_decode  # numpy only

    h, w = np.shape(ssr_depth)
    spr = -(-w // 8)
    d = np.asarray(ssr_depth, np.float64)
    rough = np.asarray(ssr_material, np.float16)[0].astype(np.float64)
    with np.errstate(invalid="ignore"):
        refl = np.isfinite(d) & (d > 0) & (rough < roughness_cutoff)
    ys, xs = np.nonzero(refl)
    if ys.size == 0:
        return {"segments": set(), "region": REGION_RESET[:5].tolist()}
    seg = ys * spr + xs // 8
    t = cam.tan_half_fov_y
    dz = d[ys, xs]
    p = np.stack([(2.0 * (xs + 0.5) / w - 1.0) * t * (w / h), (1.0 - 2.0 * (ys + 0.5) / h) * t,
                  -np.ones_like(dz)], axis=-1) * dz[:, None]
    e = np.moveaxis(np.asarray(ssr_normal, np.float16).astype(np.float64), 0, -1)[ys, xs]
    n = oct_decode(e) @ cam.world_to_view[:3, :3].T
    v = p / np.linalg.norm(p, axis=-1, keepdims=True)
    r = v - 2.0 * (v * n).sum(axis=-1, keepdims=True) * n
    length = np.full(dz.shape, float(reach))
    with np.errstate(divide="ignore", invalid="ignore"):
        to_near = (-cam.near - p[:, 2]) / r[:, 2] * 0.999
        length = np.where(r[:, 2] > 1e-12, np.minimum(length, to_near), length)
        length = np.maximum(length, 0.0)
        q = p + r * length[:, None]

        def row(a):
            return (1.0 - a[:, 1] / -a[:, 2] / t) * 0.5 * h

        y0, y1 = row(p), row(q)
    y1 = np.where(np.isfinite(y1), y1, np.where(r[:, 1] > 0, -np.inf, np.inf))
    lo_px, hi_px = np.minimum(y0, y1), np.maximum(y0, y1)
    # per segment: the min / max over its reflective pixels, then the margin and the clip
    lo = np.full(spr * h, np.inf)
    hi = np.full(spr * h, -np.inf)
    np.minimum.at(lo, seg, lo_px)
    np.maximum.at(hi, seg, hi_px)
    used = np.unique(seg)
    seg_y = used // spr
    lo_row = np.clip(np.floor(lo[used]) - 2, 0, h - 1).astype(int)
    hi_row = np.clip(np.ceil(hi[used]) + 2, 0, h - 1).astype(int)
    return {"segments": set(used.tolist()),
            "region": [int(used.size), int(ys.min()), int(ys.max()),
                       int(np.minimum(lo_row, seg_y).min()), int(np.maximum(hi_row, seg_y).max())]}
