"""The pyramids built on the SSR device (kernels/hiz.cl): the min-max depth pyramid of the
``hiz`` SSR method (``HizPass``) and the colour pyramid of glossy reflections (``MipsPass``).

It runs where the march runs (the SSR device in a hybrid frame) and reads only what the SSR
pass receives anyway (``ssr_depth``, ``ssr_normal``), so the copy between the devices does not
grow. Level 0 holds the depth range of each pixel's tangent plane inside the pixel (so that a
surface seen at a grazing angle has no gaps between its pixel centres); each next level the
lowest and highest depth of 2 x 2 cells below it (``ssr_cl.graph.images.hiz_levels`` gives the
sizes). One launch a level (on CPU devices levels 0 and 1 in one): about 1.33 x the pixels
of work in all. The colour pyramid starts
at level 1 (``pyramid_levels(W, H, 1)``): its level 0 is ``ssr_color`` itself.

:func:`pyramid_reference` is the numpy mirror of both kernels (tests).
"""

from __future__ import annotations

import functools

import numpy as np
import pyopencl as cl

from ssr_cl.graph.images import hiz_levels, ports, pyramid_levels
from ssr_cl.passes.base import EventChain, PassContext, global_size, launch
from ssr_cl.passes.pack import oct_decode

SLOPE_MAX = 8.0  # kernels/hiz.cl HIZ_SLOPE_MAX: the steepest tangent plane a pixel's span follows


def _check_lanes(lanes):
    if lanes not in (None, 1, 8):
        raise ValueError(f"pyramid lanes must be 1 or 8, got {lanes!r}")
    return lanes


def _lanes(ctx: PassContext, lanes) -> int:
    """Pixels a work-item of a pyramid's base kernel: ``lanes``, or None: 8 on a CPU device
    (PoCL does not vectorise across work-items), 1 on others."""
    return lanes or (8 if ctx.queue.device.type & cl.device_type.CPU else 1)


#: levels of at most this many cells are reduced together, in one launch of one work-group
#: (``*_reduce_top``); 0: a launch a level
TOP_CELLS = 4096
TOP_GROUP = 64  # work-items of that one group


@functools.lru_cache(maxsize=64)
def _reduce_launches(width: int, height: int, first: int, built: int, local: tuple[int, int],
                     top_cells: int = TOP_CELLS) -> tuple[tuple, tuple | None]:
    """The launches of ``reduce_levels``, made once a size (the frame asks every time: ~20 us a
    level of host time otherwise): (scalar arguments, global size) of each level with more than
    ``top_cells`` cells, and the scalar arguments of the one launch for the levels above them
    (None when there are none)."""
    levels = pyramid_levels(width, height, first)[built - first:]
    pairs = list(zip(levels, levels[1:]))
    split = next((i for i, (_, (dw, dh, _)) in enumerate(pairs) if dw * dh <= top_cells), len(pairs))
    each = tuple((tuple(np.int32(v) for v in (sw, sh, so, dw, dh, do)), global_size(dw, dh, local))
                 for (sw, sh, so), (dw, dh, do) in pairs[:split])
    top = None
    if split < len(pairs):
        sw, sh, so = pairs[split][0]
        top = tuple(np.int32(v) for v in (sw, sh, so, len(pairs) - split))
    return each, top


def reduce_levels(ctx: PassContext, kernels: tuple[cl.Kernel, cl.Kernel], pyramid: cl.Buffer, event: cl.Event,
                  first: int = 0, built: int | None = None, top_cells: int = TOP_CELLS) -> list:
    """Level after level of a pyramid stored from level ``first`` (``pyramid_levels``), each
    from the one below, in order after ``event``, which wrote the levels up to ``built``
    (default ``first``). ``kernels``: (``hiz_reduce`` or ``mips_reduce``, a level a launch:
    source and destination sizes and offsets, the buffer; its ``*_reduce_top``, the levels of at
    most ``top_cells`` cells in one launch). Returns ``event`` and every launch's event, in order."""
    events = [event]
    local = tuple(ctx.local)
    for kernel, gsize, lsize in _bound_levels(ctx, kernels, pyramid, first, built, top_cells, local):
        events.append(cl.enqueue_nd_range_kernel(ctx.queue, kernel, gsize, lsize, wait_for=[events[-1]]))
    return events


def _bound_levels(ctx: PassContext, kernels, pyramid: cl.Buffer, first: int, built: int | None, top_cells: int,
                  local: tuple) -> list:
    """(kernel, global size, local size) of each launch of ``reduce_levels``, every launch
    with a kernel object of its own whose arguments were set once (kept in ``ctx.memo`` by
    the pyramid buffer and the sizes): a frame then only enqueues them. Setting each level's
    seven arguments every frame made ``reduce_levels`` 0.35 ms a frame (both pyramids) under
    cProfile on the H200 host (docs/gpu/prof_one_h200_1225b.txt)."""
    each_kernel, top_kernel = kernels
    key = ("reduce_levels", each_kernel.int_ptr, top_kernel.int_ptr, pyramid.int_ptr, ctx.width, ctx.height,
           first, built, top_cells, local)
    memo = ctx.memo.get(key)
    if memo is None:
        each, top = _reduce_launches(ctx.width, ctx.height, first, first if built is None else built, local,
                                     top_cells)
        bound = []
        for scalars, gsize in each:
            kernel = cl.Kernel(each_kernel.program, each_kernel.function_name)
            kernel.set_args(*scalars, pyramid)
            bound.append((kernel, gsize, local))
        if top is not None:
            kernel = cl.Kernel(top_kernel.program, top_kernel.function_name)
            kernel.set_args(*top, pyramid)
            bound.append((kernel, (TOP_GROUP,), (TOP_GROUP,)))
        # the buffer and the source kernels are held with the launches, so that the addresses
        # in the key name no other object while it is kept
        memo = ctx.memo[key] = (bound, pyramid, kernels)
    return memo[0]


class HizPass:
    name = "hiz"
    kernel_file = "hiz"
    inputs = ports("ssr_depth", "ssr_normal")
    outputs = ports("ssr_hiz")

    def __init__(self, lanes: int | None = None, top_cells: int = TOP_CELLS):
        """``lanes``: pixels a work-item of the level-0 kernel, 1 (``hiz_spans``) or 8
        (``hiz_spans8``: 8 x 2 pixels, and the 4 cells of level 1 above them); None: 8 on CPU
        devices, 1 on others. ``top_cells``: levels of at most this many cells are reduced in one
        launch (``TOP_CELLS``; 0: a launch a level)."""
        self.lanes = _check_lanes(lanes)
        self.top_cells = top_cells
        self.chain = EventChain()  # the spans kernel and the reductions: all of them are timed

    def defines(self, features, device=None) -> dict:
        return {}

    def run(self, ctx: PassContext, images, wait_for=None) -> cl.Event:
        pyr = images["ssr_hiz"]
        args = [ctx.camera, np.int32(ctx.width), np.int32(ctx.height), images["ssr_depth"],
                images["ssr_normal"], pyr]
        if _lanes(ctx, self.lanes) == 1:
            event, built = launch(ctx.programs.kernel(self.kernel_file, "hiz_spans"), ctx, args, wait_for), 0
        else:  # 8 x 2 pixels a work-item, and level 1 above them
            kernel = ctx.programs.kernel(self.kernel_file, "hiz_spans8")
            kernel.set_args(*args)
            size = global_size(-(-ctx.width // 8), -(-ctx.height // 2), ctx.local)
            event = cl.enqueue_nd_range_kernel(ctx.queue, kernel, size, ctx.local,
                                               wait_for=list(wait_for) if wait_for else None)
            built = min(1, len(hiz_levels(ctx.width, ctx.height)) - 1)
        return self.chain.record(reduce_levels(ctx, (ctx.programs.kernel(self.kernel_file, "hiz_reduce"),
                                                     ctx.programs.kernel(self.kernel_file, "hiz_reduce_top")),
                                               pyr, event, built=built, top_cells=self.top_cells))


class MipsPass:
    """The colour pyramid of cone-traced glossy reflections (kernels/hiz.cl ``mips_*``), built
    from ``ssr_color`` where the march runs; ``SsrPass(cone=True)`` reads it. It stores levels
    1 and up (``pyramid_levels(W, H, 1)``): level 0 would be a float copy of ``ssr_color``,
    which the cone reads directly (11 MB less written and read back at 1280x720)."""

    name = "mips"
    kernel_file = "hiz"
    inputs = ports("ssr_color")
    outputs = ports("ssr_color_mips")
    FIRST = outputs[0].pyramid_from  # the first level stored (1: level 0 is ssr_color)

    def __init__(self, lanes: int | None = None, top_cells: int = TOP_CELLS):
        """``lanes``: 1 (``mips_level1``, a cell a work-item) or 8 (``mips_level1_8``, the 4
        cells over 8 x 2 pixels); None: 8 on CPU devices, 1 on others. ``top_cells``: as
        ``HizPass``'s."""
        self.lanes = _check_lanes(lanes)
        self.top_cells = top_cells
        self.chain = EventChain()

    def defines(self, features, device=None) -> dict:
        return {}

    def run(self, ctx: PassContext, images, wait_for=None) -> cl.Event:
        mips = images["ssr_color_mips"]
        levels = pyramid_levels(ctx.width, ctx.height, self.FIRST)
        if not levels:  # a 1 x 1 image: level 0 is all there is; the placeholder cell is zeros
            return cl.enqueue_fill_buffer(ctx.queue, mips, np.float32(0.0), 0, mips.size,
                                          wait_for=list(wait_for) if wait_for else None)
        w1, h1, _ = levels[0]
        lanes = _lanes(ctx, self.lanes)
        kernel = ctx.programs.kernel(self.kernel_file, "mips_level1" if lanes == 1 else "mips_level1_8")
        kernel.set_args(np.int32(ctx.width), np.int32(ctx.height), np.int32(w1), np.int32(h1),
                        images["ssr_color"], mips)
        size = (w1, h1) if lanes == 1 else (-(-ctx.width // 8), h1)
        event = cl.enqueue_nd_range_kernel(ctx.queue, kernel, global_size(*size, ctx.local), ctx.local,
                                           wait_for=list(wait_for) if wait_for else None)
        return self.chain.record(reduce_levels(ctx, (ctx.programs.kernel(self.kernel_file, "mips_reduce"),
                                                     ctx.programs.kernel(self.kernel_file, "mips_reduce_top")),
                                               mips, event, self.FIRST, top_cells=self.top_cells))


def color_mips_reference(ssr_color) -> list[np.ndarray]:
    """The colour pyramid in numpy: (3, cells down, across) a level (``MipsPass``)."""
    c = np.asarray(ssr_color, np.float64)
    c = np.where(np.isnan(c), 0.0, np.clip(c, -65504.0, 65504.0))
    levels = [c]
    for w, h, _ in hiz_levels(c.shape[2], c.shape[1])[1:]:
        c = levels[-1]
        c = np.pad(c, ((0, 0), (0, 2 * h - c.shape[1]), (0, 2 * w - c.shape[2])), mode="edge")
        levels.append(c.reshape(3, h, 2, w, 2).mean(axis=(2, 4)))
    return levels


def pixel_spans(camera, ssr_depth, ssr_normal) -> tuple[np.ndarray, np.ndarray]:
    """Level 0 in numpy (float64): (lowest, highest) depth of each pixel's tangent plane inside
    the pixel, (+inf, -inf) on the background. ``camera``: a ``CameraMatrices``, or anything
    with ``world_to_view`` (4 x 4) and ``tan_half_fov_y``."""
    with np.errstate(all="ignore"):  # garbage inputs (the tests') are background, not warnings
        return _pixel_spans(camera, ssr_depth, ssr_normal)


def _pixel_spans(camera, ssr_depth, ssr_normal):
    depth = np.asarray(ssr_depth, np.float64)
    H, W = depth.shape
    enc = np.asarray(ssr_normal, np.float64)
    geo = (depth > 0) & (depth < np.inf)
    valid = geo & (np.abs(enc[0]) <= 1) & (np.abs(enc[1]) <= 1)
    n_world = oct_decode(np.where(valid, enc, 0.0).reshape(2, -1).T).reshape(H, W, 3)
    n = n_world @ np.asarray(camera.world_to_view, np.float64)[:3, :3].T
    tt = float(camera.tan_half_fov_y)
    ta = tt * W / H
    x = (np.arange(W) + 0.5) * (2.0 / W) - 1.0
    y = 1.0 - (np.arange(H) + 0.5) * (2.0 / H)
    dx, dy = np.meshgrid(x * ta, y * tt)
    ndir = np.abs(n[..., 0] * dx + n[..., 1] * dy - n[..., 2])
    slope = 0.5 * (np.abs(n[..., 0]) * 2 * ta / W + np.abs(n[..., 1]) * 2 * tt / H)
    rho_max = min(SLOPE_MAX * tt / H, 0.5)
    rho = np.where(slope < rho_max * ndir, slope / ndir, rho_max)
    lo, hi = np.minimum(depth / (1 + rho), depth), np.maximum(depth / (1 - rho), depth)
    lo, hi = np.where(valid, lo, depth), np.where(valid, hi, depth)
    return np.where(geo, lo, np.inf), np.where(geo, hi, -np.inf)


def pyramid_reference(camera, ssr_depth, ssr_normal) -> list[tuple[np.ndarray, np.ndarray]]:
    """Every level of the pyramid as (lowest, highest) arrays of shape (cells down, across)."""
    lo, hi = pixel_spans(camera, ssr_depth, ssr_normal)
    levels = [(lo, hi)]
    for w, h, _ in hiz_levels(lo.shape[1], lo.shape[0])[1:]:
        lo, hi = levels[-1]
        ph, pw = 2 * h - lo.shape[0], 2 * w - lo.shape[1]  # repeat the last row / column
        lo = np.pad(lo, ((0, ph), (0, pw)), mode="edge").reshape(h, 2, w, 2).min(axis=(1, 3))
        hi = np.pad(hi, ((0, ph), (0, pw)), mode="edge").reshape(h, 2, w, 2).max(axis=(1, 3))
        levels.append((lo, hi))
    return levels


def unpack_pyramid(flat: np.ndarray, width: int, height: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """The flat ``ssr_hiz`` buffer as the levels of :func:`pyramid_reference`."""
    flat = np.asarray(flat).reshape(-1, 2)
    return [(flat[o:o + w * h, 0].reshape(h, w), flat[o:o + w * h, 1].reshape(h, w))
            for w, h, o in hiz_levels(width, height)]
