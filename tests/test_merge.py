"""The merge pass (kernels/merge.cl) against the numpy form of its formula, and the reflection
weight it reads, which the lighting pass writes (kernels/lighting.cl, shading.h sh_reflect_weight)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pyopencl as cl
import pytest

from ssr_cl.camera import CameraMatrices
from ssr_cl.passes.base import PassContext, allocate
from ssr_cl.passes.lighting import LightingPass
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


def run_lighting_weight(cl_env, a, lanes):
    """The lighting pass (no lights) on the G-buffer ``a``: its ``direct`` and ``reflect_weight``."""
    m = CameraMatrices.from_camera(CAM)
    cam = cl.Buffer(cl_env.context, MF.READ_ONLY | MF.COPY_HOST_PTR, hostbuf=m.pack())
    ctx = PassContext(cl_env.queue, cl_env.programs, m.width, m.height, cam, None, None,
                      {"shade_lanes": lanes})
    lighting = LightingPass((), ENV)
    images = allocate(cl_env.context, (*lighting.inputs, *lighting.outputs), m.width, m.height)
    for p in lighting.inputs:
        cl.enqueue_copy(cl_env.queue, images[p.name], np.ascontiguousarray(a[p.name]))
    lighting.run(ctx, images).wait()
    out = {}
    for p in lighting.outputs:
        out[p.name] = p.empty(m.width, m.height)
        cl.enqueue_copy(cl_env.queue, out[p.name], images[p.name])
    return out, m


def _positions(depth):
    """The world positions of the pixels at view-axis ``depth`` (the camera on the background)."""
    m = CameraMatrices.from_camera(CAM)
    t = np.where(np.isfinite(depth), depth, 0.0)[..., None]
    return np.moveaxis(np.asarray(CAM.position) + t * m.primary_directions(), -1, 0)


def random_gbuffer(rng, w, h):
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
        "position": _positions(depth.reshape(h, w)),
        "albedo": rng.uniform(0, 1, (3, h, w)),
        "orm": np.stack([rng.uniform(0, 1, (h, w)), rng.uniform(0, 1, (h, w)),
                         rng.uniform(0, 1, (h, w))]),
    }
    a = {k: v.astype(np.float32) for k, v in a.items()}
    ssr = np.concatenate([rng.uniform(0, 4, (3, h, w)), rng.uniform(-0.2, 1.2, (1, h, w))])
    a["ssr"] = ssr.astype(np.float16)
    return a, bg.reshape(h, w)


def random_inputs(rng, w, h):
    """The merge's inputs: a G-buffer's direct and ssr, and its reflect_weight in half as the
    lighting pass writes it (numpy's float16 rounds to nearest even, as the kernel does)."""
    a, bg = random_gbuffer(rng, w, h)
    a["reflect_weight"] = numpy_reflect_weight(a).astype(np.float16)
    return a, bg


def numpy_reflect_weight(a):
    """rgb = F_schlick(mix(0.04, albedo, metalness), n.v) x occlusion on geometry, with v the
    unit direction from the surface point to the camera and n the unit normal turned towards
    it, 0 on the background; a = roughness clamped to [0, 1], -1 on the background
    (float64)."""
    p = np.moveaxis(a["position"].astype(np.float64), 0, -1)
    v = np.asarray(CAM.position, np.float64) - p
    with np.errstate(invalid="ignore"):  # the background's points are the camera: left out below
        v /= np.linalg.norm(v, axis=-1, keepdims=True)
    n = np.moveaxis(a["normal"].astype(np.float64), 0, -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    n_dot_v = np.abs(np.sum(n * v, -1))
    albedo = np.clip(np.moveaxis(a["albedo"].astype(np.float64), 0, -1), 0, 1)
    occ, rough, metal = np.clip(a["orm"].astype(np.float64), 0, 1)
    f0 = 0.04 * (1 - metal[..., None]) + albedo * metal[..., None]
    fresnel = f0 + (1 - f0) * (1 - n_dot_v[..., None]) ** 5
    bg = ~np.isfinite(a["depth"])
    w = np.concatenate([np.moveaxis(fresnel * occ[..., None], -1, 0), rough[None]])
    w[:, bg] = 0.0
    w[3, bg] = -1.0
    return w


def numpy_merge_of_gbuffer(a, m: CameraMatrices, env, cutoff):
    """The merge's formula on the G-buffer itself, with v the direction through the pixel
    centre (what the merge pass read before the weight came from the lighting pass)."""
    d = m.primary_directions()
    v = -d / np.linalg.norm(d, axis=-1, keepdims=True)
    n = np.moveaxis(a["normal"].astype(np.float64), 0, -1)
    n_dot_v = np.abs(np.sum(n * v, -1))
    albedo = np.moveaxis(a["albedo"].astype(np.float64), 0, -1)
    occ, rough, metal = a["orm"].astype(np.float64)
    f0 = 0.04 * (1 - metal[..., None]) + albedo * metal[..., None]
    w = np.concatenate([np.moveaxis((f0 + (1 - f0) * (1 - n_dot_v[..., None]) ** 5) * occ[..., None], -1, 0),
                        rough[None]])
    bg = ~np.isfinite(a["depth"])
    w[:, bg] = 0.0
    w[3, bg] = -1.0
    return numpy_merge({**a, "reflect_weight": w}, env, cutoff, True)


def numpy_merge(a, env, cutoff, with_ssr):
    """beauty = direct + weight * reflection from the merge's own inputs (float64)."""
    w = a["reflect_weight"].astype(np.float64)
    h, wd = w.shape[1:]
    env = np.asarray(env, np.float64)
    reflection = np.broadcast_to(env, (h, wd, 3)).copy()
    if with_ssr:
        ssr = a["ssr"].astype(np.float64)
        conf = np.clip(ssr[3], 0, 1)[..., None]
        use = w[3] < cutoff
        mixed = conf * np.moveaxis(ssr[:3], 0, -1) + (1 - conf) * env
        reflection[use] = mixed[use]
    rgb = np.moveaxis(a["direct"].astype(np.float64), 0, -1) + np.moveaxis(w[:3], 0, -1) * reflection
    bg = w[3] < 0
    rgb[bg] = env
    alpha = np.where(bg, 0.0, 1.0)
    return np.concatenate([np.moveaxis(rgb, -1, 0), alpha[None]])


@pytest.mark.parametrize("lanes", [1, 8])
@pytest.mark.parametrize("with_ssr", [True, False])
def test_merge_matches_numpy(cl_env, with_ssr, lanes):
    """float32 kernel vs float64 numpy on the same inputs (the half values are converted
    exactly): rtol 1e-5 covers float32 rounding of a handful of operations."""
    rng = np.random.default_rng(11)
    a, bg = random_inputs(rng, CAM.width, CAM.height)
    merge = MergePass(ENV, with_ssr=with_ssr, roughness_cutoff=0.5)
    assert ("ssr" in [p.name for p in merge.inputs]) == with_ssr
    assert merge.defines({})["HAS_SSR"] == int(with_ssr)
    out, m = run_merge(cl_env, merge, a, features={"shade_lanes": lanes})
    expect = numpy_merge(a, ENV.color, 0.5, with_ssr)
    np.testing.assert_allclose(out, expect, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(out[3][bg], 0.0)
    np.testing.assert_array_equal(out[3][~bg], 1.0)


@pytest.mark.parametrize("lanes", [1, 8])
def test_lighting_writes_the_reflect_weight(cl_env, lanes):
    """The lighting pass's reflect_weight against numpy in float64: the half it is stored in
    rounds to nearest, within 2^-11 relative of a normal half (rtol 5e-4), and the float32
    Fresnel term is good to ~1e-6 (atol 2e-6 where a weight is tiny or the roughness 0)."""
    rng = np.random.default_rng(15)
    a, bg = random_gbuffer(rng, CAM.width, CAM.height)
    out, m = run_lighting_weight(cl_env, a, lanes)
    got = out["reflect_weight"].astype(np.float64)
    want = numpy_reflect_weight(a)
    np.testing.assert_allclose(got, want, rtol=5e-4, atol=2e-6)
    np.testing.assert_array_equal(got[:, bg], np.broadcast_to([[0.0], [0.0], [0.0], [-1.0]], got[:, bg].shape))


def test_lighting_then_merge_is_the_g_buffer_formula(cl_env):
    """The two passes together against the merge's formula on the G-buffer itself, v through
    the pixel centre: beauty = direct + F_schlick(f0, |n.v|) x occlusion x reflection. The
    weight's half rounding (2^-11) and v from the float32 position (~1e-6) are the difference:
    rtol 5e-4 on the reflection term, 1e-5 on direct."""
    rng = np.random.default_rng(16)
    a, bg = random_gbuffer(rng, CAM.width, CAM.height)
    lit, m = run_lighting_weight(cl_env, a, 8)
    inputs = {"direct": a["direct"], "reflect_weight": lit["reflect_weight"], "ssr": a["ssr"]}
    out, _ = run_merge(cl_env, MergePass(ENV, roughness_cutoff=0.5), inputs)
    exact = numpy_merge_of_gbuffer(a, m, ENV.color, 0.5)
    reflection_term = np.abs(exact[:3] - a["direct"].astype(np.float64))
    np.testing.assert_array_less(np.abs(out[:3] - exact[:3]), 5e-4 * reflection_term + 1e-5 * np.abs(exact[:3]) + 1e-6)
    np.testing.assert_array_equal(out[3], np.where(bg, 0.0, 1.0))


def test_merge_cutoff_from_settings(cl_env):
    rng = np.random.default_rng(12)
    a, _ = random_inputs(rng, CAM.width, CAM.height)
    out, m = run_merge(cl_env, MergePass(ENV), a, SimpleNamespace(roughness_cutoff=0.2))
    np.testing.assert_allclose(out, numpy_merge(a, ENV.color, 0.2, True), rtol=1e-5, atol=1e-6)
    out, m = run_merge(cl_env, MergePass(ENV), a, None)
    np.testing.assert_allclose(out, numpy_merge(a, ENV.color, DEFAULT_ROUGHNESS_CUTOFF, True),
                               rtol=1e-5, atol=1e-6)


def test_merge_confidence_extremes(cl_env):
    """conf = 1: the SSR colour replaces the environment; conf = 0: the environment."""
    rng = np.random.default_rng(13)
    a, bg = random_inputs(rng, CAM.width, CAM.height)
    a["reflect_weight"][3][~bg] = 0.0  # all mirrors
    a["ssr"][3] = 1.0
    with_full, m = run_merge(cl_env, MergePass(ENV), a)
    a0 = dict(a, ssr=a["ssr"].copy())
    a0["ssr"][3] = 0.0
    with_none, _ = run_merge(cl_env, MergePass(ENV), a0)
    without, _ = run_merge(cl_env, MergePass(ENV, with_ssr=False), a)
    np.testing.assert_allclose(with_none, without, rtol=1e-6)
    exp = numpy_merge(a, ENV.color, 0.5, True)
    np.testing.assert_allclose(with_full, exp, rtol=1e-5, atol=1e-6)
    assert not np.allclose(with_full[:3][:, ~bg], without[:3][:, ~bg])


def test_merge_is_finite_on_garbage(cl_env):
    rng = np.random.default_rng(14)
    a, _ = random_inputs(rng, CAM.width, CAM.height)
    garbage = np.array([np.nan, np.inf, -np.inf, -1.0, 0.0, 1e38, -1e38], np.float32)
    a["direct"] = rng.choice(garbage, size=a["direct"].shape).astype(np.float32)
    half = np.array([np.nan, np.inf, -np.inf, -1.0, 0.0, 65504.0, -65504.0], np.float16)
    a["ssr"] = rng.choice(half, size=a["ssr"].shape)
    a["reflect_weight"] = rng.choice(half, size=a["reflect_weight"].shape)
    out, _ = run_merge(cl_env, MergePass(ENV), a)
    assert np.isfinite(out).all() and (out >= 0).all()


@pytest.mark.parametrize("lanes", [1, 8])
def test_reflect_weight_is_in_range_on_garbage(cl_env, lanes):
    """Garbage G-buffer values give a weight in [0, 1] and a roughness in [0, 1] or -1."""
    rng = np.random.default_rng(17)
    a, _ = random_gbuffer(rng, CAM.width, CAM.height)
    garbage = np.array([np.nan, np.inf, -np.inf, -1.0, 0.0, 1e38, -1e38], np.float32)
    for k in ("normal", "depth", "albedo", "orm", "position"):
        a[k] = rng.choice(garbage, size=a[k].shape).astype(np.float32)
    out, _ = run_lighting_weight(cl_env, a, lanes)
    w = out["reflect_weight"].astype(np.float64)
    assert np.isfinite(w).all()
    assert ((w[:3] >= 0) & (w[:3] <= 1)).all()
    assert (((w[3] >= 0) & (w[3] <= 1)) | (w[3] == -1)).all()
