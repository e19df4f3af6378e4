"""The pack pass (kernels/pack.cl, ssr_cl/passes/pack.py): G-buffer + lit image -> the 18-byte
SSR inputs, against the numpy mirror ``pack_reference`` and for the octahedral round trip."""

from __future__ import annotations


import numpy as np
import pyopencl as cl
import pytest

from ssr_cl.passes.base import PassContext, allocate
from ssr_cl.passes.pack import (
    HALF_MAX,
    PACKED_BYTES_PER_PIXEL,
    PackPass,
    oct_decode,
    oct_encode,
    oct_encode_half,
    pack_reference,
)

MF = cl.mem_flags


def run_pack(env, inputs, width, height, reshade=False):
    p = PackPass(reshade=reshade)
    dummy_camera = cl.Buffer(env.context, MF.READ_ONLY, 512)
    ctx = PassContext(env.queue, env.programs, width, height, dummy_camera)
    images = allocate(env.context, p.inputs + p.outputs, width, height)
    for port in p.inputs:
        cl.enqueue_copy(env.queue, images[port.name], np.ascontiguousarray(inputs[port.name], np.float32))
    p.run(ctx, images).wait()
    out = {}
    for port in p.outputs:
        out[port.name] = port.empty(width, height)
        cl.enqueue_copy(env.queue, out[port.name], images[port.name])
    return out


def random_unit(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def gbuffer(rng, width, height):
    n = width * height
    normals = random_unit(rng, n)
    # the awkward ones: axes (both signs), octahedron edges and corners, the -Z fold
    special = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1],
                        [1, 1, 0], [-1, 1, 0], [1, -1, -1], [0, 1, -1], [1e-7, 0, -1]], float)
    normals[: len(special)] = special / np.linalg.norm(special, axis=1, keepdims=True)
    return {
        "depth": rng.uniform(0.05, 100.0, (height, width)).astype(np.float32),
        "normal": np.ascontiguousarray(normals.T.reshape(3, height, width), dtype=np.float32),
        "orm": rng.uniform(0, 1, (3, height, width)).astype(np.float32),
        "direct": (rng.uniform(0, 4, (3, height, width)) ** 3).astype(np.float32),
    }


def angle(a, b):
    """Angle between unit vectors along the last axis, robust near 0 (atan2 of |a x b|, a.b)."""
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), (a * b).sum(axis=-1))


def test_ports_and_size():
    p = PackPass()
    assert [x.name for x in p.inputs] == ["depth", "normal", "orm", "direct"]
    assert [x.name for x in p.outputs] == ["ssr_depth", "ssr_normal", "ssr_material", "ssr_color"]
    assert PACKED_BYTES_PER_PIXEL == 18 <= 20
    assert sum(x.nbytes(7, 5) for x in p.outputs) == 18 * 35


def test_numpy_oct_round_trip():
    rng = np.random.default_rng(7)
    n = random_unit(rng, 20000)
    assert angle(oct_decode(oct_encode(n)), n).max() < 1e-12  # exact up to float64 rounding
    e = oct_encode(n)
    assert (np.abs(e) <= 1 + 1e-15).all()
    # half storage: the best of the 4 half codes keeps the error under 1e-3 rad, where plain
    # rounding to nearest does not everywhere (1.03e-3 measured on 2M normals)
    n = random_unit(rng, 200000)
    assert angle(oct_decode(oct_encode_half(n).astype(np.float64)), n).max() < 1e-3


@pytest.mark.parametrize("size", [(32, 24), (37, 19)])  # 37x19: not a whole number of groups
def test_pack_round_trip(cl_env, size):
    width, height = size
    rng = np.random.default_rng(2024)
    g = gbuffer(rng, width, height)
    got = run_pack(cl_env, g, width, height)
    ref = pack_reference(**g)

    assert np.array_equal(got["ssr_depth"], g["depth"])  # float32, bit for bit
    # roughness and metalness in [0, 1]: one rounding to half, as numpy does it (RNE)
    assert np.array_equal(got["ssr_material"], ref["ssr_material"])
    assert np.array_equal(got["ssr_material"], g["orm"][1:].astype(np.float16))
    # colour: one rounding to half of the clamped value, the same in numpy
    assert np.array_equal(got["ssr_color"], ref["ssr_color"])

    # normals: the kernel encodes in float32, numpy in float64: the halves may differ by one
    # unit in the last place (2^-11 for |e| in [0.5, 1]) where the float32 value sits on a
    # rounding boundary, never more
    e_got = got["ssr_normal"].astype(np.float64)
    assert np.abs(e_got - ref["ssr_normal"].astype(np.float64)).max() <= 2.0**-11
    assert (np.abs(e_got) <= 1).all()
    # the round trip through half storage: half spacing <= 2^-11 in [-1, 1]; the octahedral
    # map stretches a code error by up to ~2.45 rad per unit, so rounding each coordinate to
    # nearest gives up to 1.03e-3 rad (measured on 2M normals); the kernel picks the best of
    # the 4 half codes around the exact one: <= 6.9e-4 rad measured, so < 1e-3 holds
    n_in = np.moveaxis(g["normal"].astype(np.float64), 0, -1)
    n_in /= np.linalg.norm(n_in, axis=-1, keepdims=True)
    n_out = oct_decode(np.moveaxis(e_got, 0, -1))
    assert angle(n_out, n_in).max() < 1e-3


def test_pack_bad_values(cl_env):
    width, height = 16, 4
    rng = np.random.default_rng(5)
    g = gbuffer(rng, width, height)
    nan, inf = np.float32(np.nan), np.float32(np.inf)
    g["depth"][0, :6] = [inf, nan, 0.0, -2.0, -inf, 1e30]
    g["normal"][:, 1, 0] = 0.0  # a miss pixel's normal
    g["normal"][0, 1, 1] = nan
    g["normal"][:, 1, 2] = [inf, 0, 0]
    g["normal"][:, 1, 3] = [3.0, -4.0, 0.0]  # not unit: the encoding normalises (L1)
    g["orm"][1:, 2, :4] = [[nan, -1.0, 2.0, 0.3], [nan, -1.0, 2.0, 0.3]]
    g["direct"][:, 3, :6] = np.array([nan, inf, -inf, 1e9, -1.0, 65519.0], np.float32)
    got = run_pack(cl_env, g, width, height)
    ref = pack_reference(**g)
    for name in ("ssr_depth", "ssr_material", "ssr_color"):
        assert np.array_equal(got[name], ref[name]), name
    # float32 against float64 choice of the half code: one half ulp apart at most
    diff = got["ssr_normal"].astype(np.float64) - ref["ssr_normal"].astype(np.float64)
    assert np.abs(diff).max() <= 2.0**-11
    for name in ("ssr_normal", "ssr_material", "ssr_color"):
        assert np.isfinite(got[name].astype(np.float32)).all(), name

    assert list(got["ssr_depth"][0, :6]) == [inf, inf, inf, inf, inf, np.float32(1e30)]
    assert (got["ssr_normal"][:, 1, :3] == 0).all()
    assert np.allclose(oct_decode(got["ssr_normal"][:, 1, 3].astype(float)), [0.6, -0.8, 0.0], atol=1e-3)
    assert got["ssr_material"][:, 2, :4].tolist() == [[1.0, 0.0, 1.0, np.float16(0.3)],
                                                      [0.0, 0.0, 1.0, np.float16(0.3)]]
    assert got["ssr_color"][0, 3, :6].tolist() == [0.0, HALF_MAX, -HALF_MAX, HALF_MAX, -1.0, HALF_MAX]


def test_pack_picks_the_best_half_code(cl_env):
    """The kernel's choice among the 4 half codes is numpy's float64 choice almost everywhere:
    it compares the angles through |m x n|^2 / |m|^2 (the cosine of ~1e-4 rad rounds to 1 in
    float32 and cannot tell the candidates apart: the previous kernel disagreed on 36 % of
    random normals, with up to 8.3e-4 rad). Where they still differ, the two candidates' angles
    are within float32 rounding of each other (a tie), so the error is the same."""
    width, height = 96, 64
    rng = np.random.default_rng(11)
    g = gbuffer(rng, width, height)
    got = run_pack(cl_env, g, width, height)["ssr_normal"].astype(np.float64)
    ref = pack_reference(**g)["ssr_normal"].astype(np.float64)
    differ = (got != ref).any(axis=0)
    assert differ.mean() < 1e-3  # 0.008 % measured (6 of 76,800 on another seed)
    n_in = np.moveaxis(g["normal"].astype(np.float64), 0, -1)
    n_in /= np.linalg.norm(n_in, axis=-1, keepdims=True)
    a_got = angle(oct_decode(np.moveaxis(got, 0, -1)), n_in)
    a_ref = angle(oct_decode(np.moveaxis(ref, 0, -1)), n_in)
    # a tie: the kernel's candidate is as good as numpy's to float32 rounding of sin^2 (the
    # cross product of O(1) terms carries an absolute error ~1e-7 on a sine ~1e-4)
    assert np.all(a_got <= a_ref + 2e-6)
    assert a_got.max() < 7e-4


def test_pack_f0_for_reshading(cl_env):
    """``PackPass(reshade=True)``: the colour comes from ``diffuse``, and ``ssr_f0`` =
    mix(0.04, albedo, metalness) to within one half ulp of numpy's float64 (the kernel computes
    it in float32 before rounding), albedo clamped to [0, 1] and NaN to 0."""
    rng = np.random.default_rng(11)
    w, h = 29, 7  # a partial 8-pixel block at the end of each row
    g = gbuffer(rng, w, h)
    g["diffuse"] = g.pop("direct")
    g["albedo"] = rng.uniform(-0.5, 1.5, (3, h, w)).astype(np.float32)
    g["albedo"][0, 0, :3] = np.nan
    p = PackPass(reshade=True)
    assert [x.name for x in p.inputs] == ["depth", "normal", "orm", "diffuse", "albedo"]
    assert [x.name for x in p.outputs][-1] == "ssr_f0"
    out = run_pack(cl_env, g, w, h, reshade=True)
    expect = pack_reference(g["depth"], g["normal"], g["orm"], g["diffuse"], g["albedo"])
    np.testing.assert_array_equal(out["ssr_color"], expect["ssr_color"])
    got, want = out["ssr_f0"].astype(np.float64), expect["ssr_f0"].astype(np.float64)
    ulp = np.spacing(expect["ssr_f0"]).astype(np.float64)
    assert (np.abs(got - want) <= ulp).all()
    assert (got >= 0.0).all() and (got <= 1.0).all() and np.isfinite(got).all()
    metal = out["ssr_material"][1].astype(np.float64)
    np.testing.assert_allclose(got[0, 0, :3], 0.04 * (1 - metal[0, :3]), atol=1e-3)  # NaN albedo: 0
