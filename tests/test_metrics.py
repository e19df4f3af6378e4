"""RMSE, PSNR, SSIM over masks against hand formulas (ssr_cl.metrics)."""

import math
import sys
import types

import numpy as np
import pytest

from ssr_cl import metrics


def pair(seed=0, shape=(3, 12, 10)):
    rng = np.random.default_rng(seed)
    ref = rng.random(shape)
    img = ref + rng.normal(0.0, 0.05, shape)
    mask = rng.random(shape[-2:]) > 0.4
    return img, ref, mask


def test_rmse_and_psnr_match_hand_formulas():
    img, ref, mask = pair()
    d = (img - ref)[:, mask]
    mse = np.mean(d**2)
    assert metrics.rmse(img, ref, mask) == pytest.approx(math.sqrt(mse), rel=1e-12)
    dr = ref[:, mask].max() - ref[:, mask].min()
    assert metrics.psnr(img, ref, mask) == pytest.approx(10 * math.log10(dr**2 / mse), rel=1e-12)
    assert metrics.psnr(img, ref, mask, data_range=2.0) == pytest.approx(
        10 * math.log10(4.0 / mse), rel=1e-12
    )


def test_mask_selects_pixels():
    img, ref, _ = pair(1, (3, 4, 4))
    mask = np.zeros((4, 4), bool)
    mask[1, 2] = True
    img = ref.copy()
    img[:, 1, 2] += [0.3, 0.0, 0.4]
    img[:, 0, 0] += 100.0  # outside the mask: must not count
    assert metrics.rmse(img, ref, mask) == pytest.approx(math.sqrt((0.09 + 0.16) / 3))
    assert metrics.rmse(img, ref) > 10  # no mask: every pixel
    assert metrics.compare(img, ref, mask)["pixels"] == 1


def test_ssim_is_the_masked_mean_of_the_skimage_map():
    from skimage.metrics import structural_similarity

    img, ref, mask = pair(2)
    dr = ref[:, mask].max() - ref[:, mask].min()
    _, full = structural_similarity(ref, img, data_range=dr, channel_axis=0, full=True)
    expected = full.mean(axis=0)[mask].mean()
    assert metrics.ssim(img, ref, mask) == pytest.approx(expected, rel=1e-12)
    assert 0.0 < metrics.ssim(img, ref, mask) < 1.0
    everywhere = np.ones(mask.shape, bool)
    assert metrics.ssim(img, ref, everywhere) == pytest.approx(full.mean(), rel=1e-12)


def test_identical_images():
    _, ref, mask = pair(3)
    r = metrics.compare(ref, ref.copy(), mask)
    assert r["rmse"] == 0.0 and r["psnr"] == math.inf and r["ssim"] == 1.0
    assert r["pixels"] == int(mask.sum())


def test_empty_mask_is_defined_and_nan_free():
    img, ref, _ = pair(4)
    empty = np.zeros(ref.shape[-2:], bool)
    r = metrics.compare(img, ref, empty)
    assert r.pop("flip", 0.0) == 0.0
    assert r == {"rmse": 0.0, "psnr": math.inf, "ssim": 1.0, "pixels": 0}
    assert not any(isinstance(v, float) and math.isnan(v) for v in r.values())


def test_constant_reference_uses_unit_range_and_small_images():
    ref = np.full((3, 5, 5), 0.5)
    img = ref + 0.1
    assert metrics.psnr(img, ref) == pytest.approx(10 * math.log10(1.0 / 0.01))
    assert math.isfinite(metrics.ssim(img, ref))  # 5x5: window shrinks to 5
    with pytest.raises(ValueError, match="3x3"):
        metrics.ssim(np.zeros((3, 2, 8)), np.ones((3, 2, 8)))


def test_single_channel_and_shape_errors():
    img, ref, mask = pair(5, (8, 9))
    assert metrics.rmse(img, ref, mask) == pytest.approx(
        math.sqrt(np.mean((img - ref)[mask] ** 2))
    )
    with pytest.raises(ValueError):
        metrics.rmse(img, ref[:, :4], mask)
    with pytest.raises(ValueError, match="mask"):
        metrics.rmse(img, ref, mask[:4])


def test_flip_is_optional(monkeypatch):
    img, ref, mask = pair(6)
    monkeypatch.setitem(sys.modules, "flip_evaluator", None)  # import fails
    assert "flip" not in metrics.compare(img, ref, mask)

    fake = types.ModuleType("flip_evaluator")
    fake.evaluate = lambda r, t, mode, **kw: (np.abs(t - r).mean(axis=-1), 0.0, {})
    monkeypatch.setitem(sys.modules, "flip_evaluator", fake)
    expected = np.abs(img - ref).mean(axis=0)[mask].mean()
    assert metrics.compare(img, ref, mask)["flip"] == pytest.approx(expected, rel=1e-6)

    def broken(*args, **kwargs):
        raise TypeError("incompatible version")

    fake.evaluate = broken
    assert "flip" not in metrics.compare(img, ref, mask)
