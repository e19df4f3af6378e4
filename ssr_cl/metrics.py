"""Error of an image against a reference over a boolean mask: RMSE, PSNR, SSIM (and FLIP).

Images are planar ``(C, H, W)`` arrays (``(H, W)`` is one channel) of linear values, the mask
is ``(H, W)`` bool (``None``: every pixel). PSNR and SSIM come from scikit-image. Statistics
are taken over the masked pixels and all their channels, in float64.

Data range (PSNR and SSIM): when not given, the range of the reference over the mask,
``max - min``; 1.0 when that is zero (a constant reference) or the mask is empty.

Empty mask: nothing is compared, and the result is the score of a perfect match, so that it
is defined and NaN-free: ``rmse 0``, ``psnr inf``, ``ssim 1``, ``pixels 0``. Check ``pixels``.
Identical images (over the mask) likewise give ``rmse 0``, ``psnr inf`` and ``ssim 1``.

SSIM is computed on the whole image (``structural_similarity(..., full=True)``, the
scikit-image defaults: a 7x7 uniform window, smaller for images under 7 pixels) and its map
is averaged over the channels and the masked pixels, so windows at the mask's border also see
the pixels just outside it.

FLIP (NVIDIA's HDR-FLIP, mean over the mask) is added by :func:`compare` under ``"flip"``
only when the optional package ``flip_evaluator`` imports and runs; it is skipped otherwise.
"""

from __future__ import annotations

import math

import numpy as np
from skimage.metrics import peak_signal_noise_ratio, structural_similarity


def _prepare(img, ref, mask):
    """float64 ``(C, H, W)`` img and ref, and a bool ``(H, W)`` mask; ValueError on mismatch."""
    a = np.asarray(img, dtype=np.float64)
    b = np.asarray(ref, dtype=np.float64)
    if a.ndim == 2:
        a = a[None]
    if b.ndim == 2:
        b = b[None]
    if a.ndim != 3 or a.shape != b.shape:
        raise ValueError(
            f"image {np.shape(img)} and reference {np.shape(ref)} must both be (C, H, W)"
        )
    if mask is None:
        m = np.ones(a.shape[1:], dtype=bool)
    else:
        m = np.asarray(mask)
        if m.shape != a.shape[1:]:
            raise ValueError(f"mask is {m.shape}, images are {a.shape[1:]}")
        m = m.astype(bool)
    return a, b, m


def _data_range(b: np.ndarray, m: np.ndarray, data_range) -> float:
    if data_range is not None:
        return float(data_range)
    if not m.any():
        return 1.0
    values = b[:, m]
    span = float(values.max() - values.min())
    return span if span > 0.0 and math.isfinite(span) else 1.0


def pixel_count(mask) -> int:
    """The number of pixels the mask selects."""
    return int(np.count_nonzero(mask))


def rmse(img, ref, mask=None) -> float:
    """Root mean square error over the masked pixels and all channels; 0.0 for an empty mask."""
    a, b, m = _prepare(img, ref, mask)
    if not m.any():
        return 0.0
    d = a[:, m] - b[:, m]
    return float(np.sqrt(np.mean(d * d)))


def psnr(img, ref, mask=None, data_range=None) -> float:
    """Peak signal-to-noise ratio in dB, ``10 log10(data_range^2 / MSE)``, over the mask.

    ``inf`` when the MSE is 0 (identical over the mask, or an empty mask). ``data_range``
    defaults to the reference's range over the mask (module docstring).
    """
    a, b, m = _prepare(img, ref, mask)
    if not m.any():
        return math.inf
    x, y = a[:, m], b[:, m]
    if np.array_equal(x, y):
        return math.inf
    return float(peak_signal_noise_ratio(y, x, data_range=_data_range(b, m, data_range)))


def ssim_map(img, ref, data_range: float) -> np.ndarray:
    """The ``(H, W)`` SSIM map of two ``(C, H, W)`` images, averaged over channels."""
    a, b, _ = _prepare(img, ref, None)
    side = min(a.shape[1:])
    win = min(7, side if side % 2 else side - 1)
    if win < 3:  # skimage's window needs 3 pixels at least; too small to measure structure
        raise ValueError(f"SSIM needs images of 3x3 pixels at least, got {a.shape[1:]}")
    _, full = structural_similarity(
        b, a, data_range=data_range, channel_axis=0, win_size=win, full=True
    )
    return np.asarray(full, dtype=np.float64).mean(axis=0)


def ssim(img, ref, mask=None, data_range=None) -> float:
    """Mean structural similarity over the mask (SSIM map of the whole image, then masked).

    1.0 for identical images and for an empty mask. Images must be 3x3 pixels at least.
    """
    a, b, m = _prepare(img, ref, mask)
    if not m.any():
        return 1.0
    if np.array_equal(a, b):
        return 1.0
    return float(ssim_map(a, b, _data_range(b, m, data_range))[m].mean())


def flip(img, ref, mask=None) -> float | None:
    """Mean HDR-FLIP error over the mask, or ``None`` when ``flip_evaluator`` is unavailable.

    Only for 3-channel images; 0.0 for an empty mask.
    """
    try:
        import flip_evaluator
    except Exception:
        return None
    a, b, m = _prepare(img, ref, mask)
    if a.shape[0] != 3:
        return None
    if not m.any():
        return 0.0
    try:
        error_map = flip_evaluator.evaluate(
            np.ascontiguousarray(np.moveaxis(b, 0, -1), dtype=np.float32),
            np.ascontiguousarray(np.moveaxis(a, 0, -1), dtype=np.float32),
            "HDR",
            applyMagma=False,
        )[0]
        error_map = np.asarray(error_map, dtype=np.float64).reshape(m.shape)
        return float(error_map[m].mean())
    except Exception:  # an incompatible version or a failure inside it: skip gracefully
        return None


def compare(img, ref, mask=None, data_range=None) -> dict:
    """All metrics of ``img`` against ``ref`` over ``mask``.

    Returns ``{"rmse", "psnr", "ssim", "pixels"}`` (floats; ``pixels`` an int) and ``"flip"``
    when FLIP is available. One data range (module docstring) is shared by PSNR and SSIM.
    """
    a, b, m = _prepare(img, ref, mask)
    dr = _data_range(b, m, data_range)
    result = {
        "rmse": rmse(a, b, m),
        "psnr": psnr(a, b, m, dr),
        "ssim": ssim(a, b, m, dr),
        "pixels": pixel_count(m),
    }
    f = flip(a, b, m)
    if f is not None:
        result["flip"] = f
    return result
