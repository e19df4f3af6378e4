"""The merge pass (kernels/merge.cl) against the numpy form of its formula."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pyopencl as cl
import pytest

from ssr_cl.camera import CameraMatrices
from ssr_cl.passes.base import PassContext, allocate
from ssr_cl.passes.merge import DEFAULT_ROUGHNESS_CUTOFF, MergePass

MF = cl.mem_flags
ENV = SimpleNamespace(color=(0.2, 0.3, 0.4))


CAM = SimpleNamespace(position=(0.5, 1.5, 4.0), look_at=(0.0, 0.3, 0.0), up=(0.0, 1.0, 0.0),
                      fov_y=50.0, near=0.05, far=100.0, width=35, height=21)


def run_merge(cl_env, merge, arrays, settings=None, features=None):
    m = CameraMatrices.from_camera(CAM)
    cam = cl.Buffer(cl_env.context, MF.READ_ONLY | MF.COPY_HOST_PTR, hostbuf=m.pack())
    ctx = PassContext(cl_env.queue, cl_env.programs, m.width, m.height, cam, None, settings,
                      features or {})
    images = allocate(cl_env.context, (*merge.inputs, *merge.outputs), m.width, m.height)
    for p in merge.inputs:
        cl.enqueue_copy(cl_env.queue, images[p.name], np.ascontiguousarray(arrays[p.name]))
    merge.run(ctx, images).wait()
    out = merge.outputs[0].empty(m.width, m.height)
    cl.enqueue_copy(cl_env.queue, out, images["beauty"])
    return out, m


def random_inputs(rng, w, h):
    npix = w * h
    n = rng.normal(size=(3, npix))
    n /= np.linalg.norm(n, axis=0)
    depth = rng.uniform(0.5, 20.0, npix)
    bg = rng.random(npix) < 0.2
    depth[bg] = np.inf
    a = {
        "direct": rng.uniform(0, 2, (3, h, w)),
        "normal": n.reshape(3, h, w),
        "depth": depth.reshape(h, w),
        "albedo": rng.uniform(0, 1, (3, h, w)),
        "orm": np.stack([rng.uniform(0, 1, (h, w)), rng.uniform(0, 1, (h, w)),
                         rng.uniform(0, 1, (h, w))]),
    }
    a = {k: v.astype(np.float32) for k, v in a.items()}
    ssr = np.concatenate([rng.uniform(0, 4, (3, h, w)), rng.uniform(-0.2, 1.2, (1, h, w))])
    a["ssr"] = ssr.astype(np.float16)
    return a, bg.reshape(h, w)


def numpy_merge(a, m: CameraMatrices, env, cutoff, with_ssr):
    """beauty = direct + F(f0, |n.v|) * occlusion * reflection (float64)."""
    h, w = m.height, m.width
    d = m.primary_directions()  # (H, W, 3), world
    v = -d / np.linalg.norm(d, axis=-1, keepdims=True)
    n = np.moveaxis(a["normal"].astype(np.float64), 0, -1)
    n_dot_v = np.abs(np.sum(n * v, -1))
    albedo = np.moveaxis(a["albedo"].astype(np.float64), 0, -1)
    occ, rough, metal = a["orm"].astype(np.float64)
    f0 = 0.04 * (1 - metal[..., None]) + albedo * metal[..., None]
    fresnel = f0 + (1 - f0) * (1 - n_dot_v[..., None]) ** 5
    env = np.asarray(env, np.float64)
    reflection = np.broadcast_to(env, (h, w, 3)).copy()
    if with_ssr:
        ssr = a["ssr"].astype(np.float64)
        conf = np.clip(ssr[3], 0, 1)[..., None]
        use = rough < cutoff
        mixed = conf * np.moveaxis(ssr[:3], 0, -1) + (1 - conf) * env
        reflection[use] = mixed[use]
    rgb = np.moveaxis(a["direct"].astype(np.float64), 0, -1) + fresnel * occ[..., None] * reflection
    bg = ~np.isfinite(a["depth"])
    rgb[bg] = env
    alpha = np.where(bg, 0.0, 1.0)
    return np.concatenate([np.moveaxis(rgb, -1, 0), alpha[None]])


@pytest.mark.parametrize("lanes", [1, 8])
@pytest.mark.parametrize("with_ssr", [True, False])
def test_merge_matches_numpy(cl_env, with_ssr, lanes):
    """float32 kernel vs float64 numpy on the same inputs (the SSR half values are converted
    exactly): rtol 1e-5 covers float32 rounding of a handful of operations."""
    rng = np.random.default_rng(11)
    a, bg = random_inputs(rng, CAM.width, CAM.height)
    merge = MergePass(ENV, with_ssr=with_ssr, roughness_cutoff=0.5)
    assert ("ssr" in [p.name for p in merge.inputs]) == with_ssr
    assert merge.defines({})["HAS_SSR"] == int(with_ssr)
    out, m = run_merge(cl_env, merge, a, features={"shade_lanes": lanes})
    expect = numpy_merge(a, m, ENV.color, 0.5, with_ssr)
    np.testing.assert_allclose(out, expect, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(out[3][bg], 0.0)
    np.testing.assert_array_equal(out[3][~bg], 1.0)


def test_merge_cutoff_from_settings(cl_env):
    rng = np.random.default_rng(12)
    a, _ = random_inputs(rng, CAM.width, CAM.height)
    out, m = run_merge(cl_env, MergePass(ENV), a, SimpleNamespace(roughness_cutoff=0.2))
    np.testing.assert_allclose(out, numpy_merge(a, m, ENV.color, 0.2, True), rtol=1e-5, atol=1e-6)
    out, m = run_merge(cl_env, MergePass(ENV), a, None)
    np.testing.assert_allclose(out, numpy_merge(a, m, ENV.color, DEFAULT_ROUGHNESS_CUTOFF, True),
                               rtol=1e-5, atol=1e-6)


def test_merge_confidence_extremes(cl_env):
    """conf = 1: the SSR colour replaces the environment; conf = 0: the environment."""
    rng = np.random.default_rng(13)
    a, bg = random_inputs(rng, CAM.width, CAM.height)
    a["orm"][1] = 0.0  # all mirrors
    a["orm"][0] = 1.0
    a["ssr"][3] = 1.0
    with_full, m = run_merge(cl_env, MergePass(ENV), a)
    a0 = dict(a, ssr=a["ssr"].copy())
    a0["ssr"][3] = 0.0
    with_none, _ = run_merge(cl_env, MergePass(ENV), a0)
    without, _ = run_merge(cl_env, MergePass(ENV, with_ssr=False), a)
    np.testing.assert_allclose(with_none, without, rtol=1e-6)
    exp = numpy_merge(a, m, ENV.color, 0.5, True)
    np.testing.assert_allclose(with_full, exp, rtol=1e-5, atol=1e-6)
    assert not np.allclose(with_full[:3][:, ~bg], without[:3][:, ~bg])


def test_merge_is_finite_on_garbage(cl_env):
    rng = np.random.default_rng(14)
    a, _ = random_inputs(rng, CAM.width, CAM.height)
    garbage = np.array([np.nan, np.inf, -np.inf, -1.0, 0.0, 1e38, -1e38], np.float32)
    for k in ("direct", "normal", "depth", "albedo", "orm"):
        a[k] = rng.choice(garbage, size=a[k].shape).astype(np.float32)
    half = np.array([np.nan, np.inf, -np.inf, -1.0, 0.0, 65504.0, -65504.0], np.float16)
    a["ssr"] = rng.choice(half, size=a["ssr"].shape)
    out, _ = run_merge(cl_env, MergePass(ENV), a)
    assert np.isfinite(out).all() and (out >= 0).all()
