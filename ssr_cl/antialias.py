"""``--spp N``: N stratified, jittered sub-pixel samples of the whole frame, their beauty
averaged; every other image (depth, normals, albedo, ...) is the one of the pixel centres, so
that the G-buffer channels stay exact.

The offsets (``jitter_offsets``) are a jittered N = k x k grid when N is a square, else N-rooks
(one sample in every row and column of an N x N grid of strata), from a generator seeded by N:
the same N gives the same image. A sample is rendered through the camera turned by the
offset's angle (``jittered_camera``), so every pass (SSR, merge, reference) sees one
consistent pinhole camera and no kernel changes: on the image centre the turn moves the rays
by exactly the offset, and a pixel at angle phi from the axis by the offset / cos^2(phi)
(7 % more at the edge of a 30-degree view, 33 % at the corners of a 16:9 45-degree one): a
box filter there slightly wider than a pixel.

No OpenCL here.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np

MAX_SPP = 4096


def jitter_offsets(n: int) -> np.ndarray:
    """(n, 2) sub-pixel offsets (x right, y down) in [-0.5, 0.5), stratified, seeded by n."""
    if n < 1:
        raise ValueError("spp must be >= 1")
    if n == 1:
        return np.zeros((1, 2))
    rng = np.random.default_rng(1000 + n)
    k = math.isqrt(n)
    if k * k == n:
        j, i = np.divmod(np.arange(n), k)
        cells = np.stack([i, j], axis=1).astype(float)
        return (cells + rng.random((n, 2))) / k - 0.5
    x = (np.arange(n) + rng.random(n)) / n
    y = (rng.permutation(n) + rng.random(n)) / n
    return np.stack([x, y], axis=1) - 0.5


def jittered_camera(camera, jx: float, jy: float):
    """``camera`` (a ``scene.Camera``) turned so that its central ray passes ``(jx, jy)``
    pixels (x right, y down) off the image centre."""
    pos = np.asarray(camera.position, float)
    f = np.asarray(camera.look_at, float) - pos
    dist = np.linalg.norm(f)
    f /= dist
    r = np.cross(f, np.asarray(camera.up, float))
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    pixel = 2.0 * math.tan(math.radians(camera.fov_y) / 2.0) / camera.height  # tan units a pixel
    d = f + r * (jx * pixel) - u * (jy * pixel)
    d /= np.linalg.norm(d)
    return dataclasses.replace(camera, look_at=tuple(float(x) for x in pos + d * dist))


def render_antialiased(render: Callable, camera, spp: int):
    """The frame of ``render(camera)`` at the pixel centres, its beauty replaced by the mean
    of ``spp`` jittered samples. ``render`` returns a ``stage.Frame``; its host images may be
    reused by the next call, so the centre frame's are copied first."""
    centre = render(camera)
    if spp <= 1:
        return centre
    images = {k: v.copy() for k, v in centre.images.items()}
    timings = dict(centre.timings_ms)
    acc = np.zeros_like(images["beauty"], dtype=np.float64)
    for jx, jy in jitter_offsets(spp):
        frame = render(jittered_camera(camera, jx, jy))
        acc += frame.images["beauty"]
        for k, v in frame.timings_ms.items():
            timings[k] = timings.get(k, 0.0) + v
    images["beauty"] = (acc / spp).astype(images["beauty"].dtype)
    extra = dict(centre.extra, spp=spp)
    return dataclasses.replace(centre, images=images, timings_ms=timings, extra=extra)
