"""Pack pass: G-buffer + lit image -> the compact SSR inputs (kernels/pack.cl).

Runs on the main device. Its outputs (and, for re-shading in a scene with shadows, the lighting
pass's ``light_mask``) are the only data that crosses to the SSR device, 18 bytes
a pixel (``PACKED_BYTES_PER_PIXEL``; 24 with ``reshade``):

========== ====== ======= ====================================================================
port       planes dtype   meaning
========== ====== ======= ====================================================================
ssr_depth  1      float32 view-axis depth, ``+inf`` on a miss (NaN/zero/negative -> ``+inf``)
ssr_normal 2      float16 octahedral world normal (:func:`oct_encode_half`), ``(0, 0)`` if invalid
ssr_material 2    float16 roughness, metalness, clamped to [0, 1] (NaN roughness -> 1)
ssr_color  3      float16 lit colour clamped to [-65504, 65504], NaN -> 0
========== ====== ======= ====================================================================

``PackPass(reshade=True)`` (the SSR pass re-shades its hits, ``SsrPass(reshade=...)``): the
colour is the lighting pass's ``diffuse`` (view-independent) part instead of ``direct``, and
``ssr_f0`` (3 x float16, Fresnel f0 = mix(0.04, albedo, metalness)) is added: 24 bytes a pixel.

The kernel packs 8 consecutive pixels of a row per work-item (float8 lanes) and makes the half
bits in integer arithmetic, rounded to nearest even (as ``vstore_half_rte`` and numpy), into
ushort buffers; on the host they are plain ``np.float16`` arrays. :func:`oct_encode` / :func:`oct_decode` are the numpy
mirrors of the functions in ``kernels/common.h``.
"""

from __future__ import annotations

import numpy as np
import pyopencl as cl

from ssr_cl.graph.images import ports
from ssr_cl.passes.base import PassContext, global_size

HALF_MAX = 65504.0
LANES = 8  # pixels of a row per work-item (kernels/pack.cl)
# Work-groups of one row: each work-group then streams each of the 18 planes it reads or writes
# from one place; with 16 x 4 groups (4 rows, 72 streams) pack ran 1.5-3x slower at 1280x720
# on PoCL (bench.pack_compact), where the planes no longer fit in the cache.
LOCAL = (64, 1)


def packed_ports(reshade: bool = False):
    """The pack's outputs: the SSR inputs (``ssr_f0`` too when SSR re-shades its hits). The
    lighting pass writes the same ports when it packs in its tail (``LightingPass(pack=True)``)."""
    return ports("ssr_depth", "ssr_normal", "ssr_material", "ssr_color", *(("ssr_f0",) if reshade else ()))


class PackPass:
    """The pack as a pass of its own, reading the G-buffer and the lit image back from memory.
    Frames pack in the lighting pass's tail (``RenderSettings.fuse_pack``); this pass is the
    separate stage of the paper's graph, kept for ``fuse_pack=False`` and ``bench.pack_compact``."""

    name = "pack"
    inputs = ports("depth", "normal", "orm", "direct")
    outputs = packed_ports()

    def __init__(self, reshade: bool = False):
        self.reshade = bool(reshade)
        if self.reshade:
            self.inputs = ports("depth", "normal", "orm", "diffuse", "albedo")
            self.outputs = packed_ports(reshade=True)

    def defines(self, features, device=None) -> dict:
        return {"PACK_F0": 1} if self.reshade else {}

    def run(self, ctx: PassContext, images, wait_for=None):
        kernel = ctx.programs.kernel("pack", defines=self.defines(ctx.features))
        args = [
            np.int32(ctx.width), np.int32(ctx.height),
            *(images[p.name] for p in self.inputs),
            *(images[p.name] for p in self.outputs),
        ]
        kernel.set_args(*args)
        return cl.enqueue_nd_range_kernel(ctx.queue, kernel, global_size(-(-ctx.width // LANES), ctx.height, LOCAL),
                                          LOCAL, wait_for=list(wait_for) if wait_for else None)


PACKED_BYTES_PER_PIXEL = sum(p.channels * np.dtype(p.dtype).itemsize for p in PackPass.outputs)


# ---------------------------------------------------------------------------------------------
# numpy mirrors (tests, references)


def oct_encode(n: np.ndarray) -> np.ndarray:
    """Octahedral encoding of vectors ``n[..., 3]`` (need not be unit) -> ``[..., 2]``."""
    n = np.asarray(n, dtype=np.float64)
    l1 = np.abs(n).sum(axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        p = n[..., :2] / l1
    s = np.where(p >= 0.0, 1.0, -1.0)
    folded = (1.0 - np.abs(p[..., ::-1])) * s
    return np.where(n[..., 2:3] < 0.0, folded, p)


def oct_decode(e: np.ndarray) -> np.ndarray:
    """Inverse of :func:`oct_encode`: ``e[..., 2]`` -> unit vectors ``[..., 3]``."""
    e = np.asarray(e, dtype=np.float64)
    z = 1.0 - np.abs(e[..., 0]) - np.abs(e[..., 1])
    t = np.maximum(-z, 0.0)
    x = e[..., 0] + np.where(e[..., 0] >= 0.0, -t, t)
    y = e[..., 1] + np.where(e[..., 1] >= 0.0, -t, t)
    n = np.stack([x, y, z], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def _half_bracket(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """|v| truncated to half and one half ulp above it (``pack_half_bracket`` of pack.cl)."""
    a = np.abs(v)
    t = a.astype(np.float16)
    t = np.where(t.astype(np.float64) > a, np.nextafter(t, np.float16(0)), t)
    return t, np.nextafter(t, np.float16(np.inf))


def oct_encode_half(n: np.ndarray) -> np.ndarray:
    """Octahedral code of ``n[..., 3]`` as float16, the best of the 4 half codes around the
    exact one (``pack_oct_encode_half`` of pack.cl)."""
    n = np.asarray(n, dtype=np.float64)
    e = np.clip(oct_encode(n), -1.0, 1.0)
    (x0, x1), (y0, y1) = _half_bracket(e[..., 0]), _half_bracket(e[..., 1])
    sx, sy = np.where(e[..., 0] < 0, -1.0, 1.0), np.where(e[..., 1] < 0, -1.0, 1.0)
    nn = n / np.abs(n).sum(axis=-1, keepdims=True)
    best = np.stack([sx * x0, sy * y0], axis=-1).astype(np.float64)
    best_dot = np.full(n.shape[:-1], -2.0)
    for cx, cy in ((x0, y0), (x1, y0), (x0, y1), (x1, y1)):
        c = np.stack([sx * cx, sy * cy], axis=-1).astype(np.float64)
        d = (oct_decode(c) * nn).sum(axis=-1)
        better = (d > best_dot) & (cx <= 1) & (cy <= 1)
        best = np.where(better[..., None], c, best)
        best_dot = np.where(better, d, best_dot)
    return best.astype(np.float16)


def pack_reference(depth, normal, orm, direct, albedo=None) -> dict[str, np.ndarray]:
    """What the pack kernel writes, computed in numpy (planar inputs as the ports describe);
    with ``albedo`` also ``ssr_f0`` (``PackPass(reshade=True)``, ``direct`` then the diffuse part)."""
    depth = np.asarray(depth, dtype=np.float32)
    with np.errstate(invalid="ignore"):
        d = np.where(depth > 0, depth, np.float32(np.inf)).astype(np.float32)
    n = np.moveaxis(np.asarray(normal, dtype=np.float32), 0, -1).astype(np.float64)
    l1 = np.abs(n).sum(axis=-1)
    ok = np.isfinite(l1) & (l1 > 0)
    e = np.zeros(n.shape[:-1] + (2,), np.float16)
    e[ok] = oct_encode_half(n[ok])
    orm = np.asarray(orm, dtype=np.float32)
    rough = np.where(np.isnan(orm[1]), 1.0, np.clip(orm[1], 0, 1))
    metal = np.where(np.isnan(orm[2]), 0.0, np.clip(orm[2], 0, 1))
    c = np.asarray(direct, dtype=np.float32)
    c = np.where(np.isnan(c), 0.0, np.clip(c, -HALF_MAX, HALF_MAX))
    out = {
        "ssr_depth": d,
        "ssr_normal": np.moveaxis(e, -1, 0).astype(np.float16),
        "ssr_material": np.stack([rough, metal]).astype(np.float16),
        "ssr_color": c.astype(np.float16),
    }
    if albedo is not None:
        b = np.asarray(albedo, dtype=np.float64)
        b = np.where(np.isnan(b), 0.0, np.clip(b, 0.0, 1.0))
        m = metal.astype(np.float32).astype(np.float64)
        out["ssr_f0"] = (0.04 + (b - 0.04) * m).astype(np.float16)
    return out
