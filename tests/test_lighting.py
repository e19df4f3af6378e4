"""The BRDF of kernels/shading.h and the lighting pass (kernels/lighting.cl) against the numpy
reference ssr_cl.shading_reference, plus analytic checks (white furnace, D normalisation) and
shadow rays through a real BVH."""

from __future__ import annotations

import os
from types import SimpleNamespace

import numpy as np
import pyopencl as cl
import pytest

from ssr_cl import shading_reference as ref
from ssr_cl.bvh import build_bvh
from ssr_cl.camera import CameraMatrices
from ssr_cl.geometry import upload_scene
from ssr_cl.passes.base import PassContext, allocate
from ssr_cl.passes.lighting import LIGHT_FLOATS, LightingPass, pack_lights
from ssr_cl.passes.pack import PackPass, packed_ports
from ssr_cl.programs import kernel_dir

MF = cl.mem_flags


# --------------------------------------------------------------------------------------------
# helpers (each test module keeps its own: the files of this suite are independent)
# --------------------------------------------------------------------------------------------
def light(type="point", position=(0, 0, 0), direction=(0, -1, 0), color=(1, 1, 1), intensity=1.0,
          shadows=False):
    return SimpleNamespace(type=type, position=position, direction=direction, color=color,
                           intensity=intensity, shadows=shadows)


def camera(position=(0.0, 1.5, 5.0), look_at=(0.0, 0.5, 0.0), width=32, height=24, fov_y=45.0):
    return SimpleNamespace(position=position, look_at=look_at, up=(0.0, 1.0, 0.0), fov_y=fov_y,
                           near=0.05, far=100.0, width=width, height=height)


def pass_context(env, cam, scene_buffers=None, features=None):
    matrices = CameraMatrices.from_camera(cam)
    buf = cl.Buffer(env.context, MF.READ_ONLY | MF.COPY_HOST_PTR, hostbuf=matrices.pack())
    return PassContext(env.queue, env.programs, matrices.width, matrices.height, buf,
                       scene_buffers, None, features or {}), matrices


def upload_images(env, ports, arrays, width, height):
    images = allocate(env.context, ports, width, height)
    for name, a in arrays.items():
        cl.enqueue_copy(env.queue, images[name], np.ascontiguousarray(a))
    return images


def read(env, images, port, width, height):
    out = port.empty(width, height)
    cl.enqueue_copy(env.queue, out, images[port.name])
    env.queue.finish()
    return out


def tiny_scene(triangles, materials=None, material_ids=None):
    """A Scene stand-in: face normals, one material unless given."""
    tris = np.asarray(triangles, np.float32).reshape(-1, 3, 3)
    n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    materials = materials or (SimpleNamespace(name="m", base_color=(0.5, 0.5, 0.5), roughness=0.5,
                                              metalness=0.0, occlusion=1.0),)
    ids = np.zeros(len(tris), np.int32) if material_ids is None else np.asarray(material_ids, np.int32)
    return SimpleNamespace(triangles=tris, normals=np.repeat(n[:, None], 3, axis=1).astype(np.float32),
                           material_ids=ids, materials=tuple(materials))


# --------------------------------------------------------------------------------------------
# BRDF terms through a test kernel that calls the shading.h functions directly
# --------------------------------------------------------------------------------------------
TERMS_SRC = r"""
#include "shading.h"
__kernel void terms(__global const float *in, __global float *out, const int n) {
    int k = get_global_id(0);
    if (k >= n) return;
    __global const float *a = in + 16 * k;
    float3 nn = (float3)(a[0], a[1], a[2]), v = (float3)(a[3], a[4], a[5]), l = (float3)(a[6], a[7], a[8]);
    float3 base = (float3)(a[9], a[10], a[11]);
    float rough = a[12], metal = a[13], c = a[14];
    float alpha = ggx_alpha(rough);
    float3 f0 = (float3)(0.04f) + (base - (float3)(0.04f)) * metal;
    __global float *o = out + 16 * k;
    o[0] = ggx_d(c, alpha);
    o[1] = smith_ggx_correlated_v(a[15], c, alpha);
    float3 f = sh_fresnel(f0, c);
    o[2] = f.x; o[3] = f.y; o[4] = f.z;
    float3 b = brdf_cos(nn, v, l, base * (1.0f - metal), f0, alpha);
    o[5] = b.x; o[6] = b.y; o[7] = b.z;
    float3 d = b - brdf_cos(nn, v, l, (float3)(0.0f), f0, alpha); /* the diffuse part alone */
    o[8] = d.x; o[9] = d.y; o[10] = d.z;
}
"""


@pytest.fixture(scope="module")
def terms_kernel(cl_env):
    program = cl.Program(cl_env.context, TERMS_SRC).build(options=["-I", str(kernel_dir())])
    return program.terms


def run_terms(cl_env, kernel, rows: np.ndarray) -> np.ndarray:
    rows = np.ascontiguousarray(rows, np.float32)
    n = len(rows)
    src = cl.Buffer(cl_env.context, MF.READ_ONLY | MF.COPY_HOST_PTR, hostbuf=rows)
    dst = cl.Buffer(cl_env.context, MF.READ_WRITE | MF.COPY_HOST_PTR, hostbuf=np.zeros_like(rows))
    kernel(cl_env.queue, (n,), None, src, dst, np.int32(n))
    out = np.empty_like(rows)
    cl.enqueue_copy(cl_env.queue, out, dst)
    return out.astype(np.float64)


def random_unit(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def hemisphere_dirs(rng, n, normal):
    d = random_unit(rng, n)
    flip = (d @ normal) < 0
    d[flip] *= -1
    return d


def test_brdf_terms_match_numpy(cl_env, terms_kernel):
    rng = np.random.default_rng(1)
    n = 2000
    normal = np.array([0.0, 0.0, 1.0])
    rows = np.zeros((n, 16))
    rows[:, 0:3] = normal
    rows[:, 3:6] = hemisphere_dirs(rng, n, normal)
    rows[:, 6:9] = hemisphere_dirs(rng, n, normal)
    rows[:, 9:12] = rng.uniform(0.02, 1.0, (n, 3))
    rows[:, 12] = rng.uniform(0.0, 1.0, n)
    rows[:, 13] = rng.uniform(0.0, 1.0, n)
    rows[:, 14] = rng.uniform(0.01, 1.0, n)  # a cosine for D, the V term's n.l and Fresnel
    rows[:, 15] = rng.uniform(0.01, 1.0, n)  # n.v of the V term
    # keep away from the grazing clamps (n.v, n.l >= 1e-2), which the terms test separately
    keep = (rows[:, 3:6] @ normal > 0.05) & (rows[:, 6:9] @ normal > 0.05)
    rows = rows[keep].astype(np.float32)
    out = run_terms(cl_env, terms_kernel, rows)
    r = rows.astype(np.float64)  # the numpy side sees exactly the kernel's float32 inputs
    alpha = ref.alpha_from_roughness(r[:, 12])
    # Scalar terms: no cancellation in either form, float32 rounding is ~1e-7 relative.
    np.testing.assert_allclose(out[:, 0], ref.ggx_d(r[:, 14], alpha), rtol=1e-4)
    np.testing.assert_allclose(out[:, 1], ref.smith_v_correlated(r[:, 15], r[:, 14], alpha), rtol=1e-4)
    f0 = ref.f0_metallic(r[:, 9:12], r[:, 13])
    np.testing.assert_allclose(out[:, 2:5], ref.fresnel_schlick(f0, r[:, 14]), rtol=1e-4)
    # The full BRDF builds h = normalize(v + l) in float32: an error of ~1e-7 in n.h is
    # amplified by dD/D ~ 4/alpha^2 near the peak, so smooth samples (alpha ~ 4e-4) can differ
    # by far more than 1e-4. Compare at 1e-4 where alpha >= 0.1, and the rest at a looser bound.
    n_, v, l = r[:, 0:3], r[:, 3:6], r[:, 6:9]
    expect = ref.brdf(n_, v, l, r[:, 9:12], r[:, 12], r[:, 13]) * (l @ normal)[:, None]
    rough_enough = alpha >= 0.1
    np.testing.assert_allclose(out[rough_enough, 5:8], expect[rough_enough], rtol=1e-4)
    np.testing.assert_allclose(out[~rough_enough, 5:8], expect[~rough_enough], rtol=2e-2)
    diffuse = ref.diffuse_lambert(r[:, 9:12], r[:, 13]) * (l @ normal)[:, None]
    np.testing.assert_allclose(out[:, 8:11], diffuse, rtol=1e-4, atol=1e-6)


def test_brdf_is_finite_at_grazing_and_degenerate_angles(cl_env, terms_kernel):
    rows = np.zeros((6, 16), np.float32)
    rows[:, 0:3] = (0, 0, 1)
    rows[:, 9:12] = 0.8
    rows[0, 3:6], rows[0, 6:9] = (1, 0, 0), (1, 0, 0)  # both grazing
    rows[1, 3:6], rows[1, 6:9] = (1, 0, 0), (-1, 0, 0)  # v + l = 0
    rows[2, 3:6], rows[2, 6:9] = (0, 0, 1), (0, 0, 1)  # mirror direction, smallest roughness
    rows[3, 3:6], rows[3, 6:9] = (0, 0, -1), (0, 0, 1)  # v below the surface
    rows[4, 3:6], rows[4, 6:9] = (0, 0, 0), (0, 0, 0)  # zero vectors
    rows[5, 3:6], rows[5, 6:9] = (0, 0, 1), (0, 0, -1)  # light below
    rows[:, 14] = rows[:, 15] = 0.0
    out = run_terms(cl_env, terms_kernel, rows)
    assert np.isfinite(out[:, :11]).all()
    assert (out[:, 5:8] >= 0).all()
    np.testing.assert_array_equal(out[5, 5:8], 0.0)


def test_lambert_white_furnace(cl_env, terms_kernel):
    """Integral over the hemisphere of f_diffuse * cos = diffuse albedo (midpoint rule in
    (theta, phi): 128 x 32 cells, error O(h^2) ~ 1e-5)."""
    nt, nphi = 128, 32
    theta = (np.arange(nt) + 0.5) * (np.pi / 2) / nt
    phi = (np.arange(nphi) + 0.5) * 2 * np.pi / nphi
    t, p = np.meshgrid(theta, phi, indexing="ij")
    l = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1).reshape(-1, 3)
    weight = (np.sin(t) * (np.pi / 2 / nt) * (2 * np.pi / nphi)).ravel()
    albedo = np.array([0.9, 0.5, 0.1])
    rows = np.zeros((len(l), 16), np.float32)
    rows[:, 0:3] = (0, 0, 1)
    rows[:, 3:6] = (0.6, 0.0, 0.8)
    rows[:, 6:9] = l
    rows[:, 9:12] = albedo
    rows[:, 12] = 0.5
    out = run_terms(cl_env, terms_kernel, rows)
    integral = (out[:, 8:11] * weight[:, None]).sum(0)
    np.testing.assert_allclose(integral, albedo, rtol=1e-3)


@pytest.mark.parametrize("roughness", [0.1, 0.3, 0.6, 1.0])
def test_ggx_d_is_normalised(cl_env, terms_kernel, roughness):
    """Integral of D(h) (n.h) over the hemisphere = 1. With x = (n.h)^2 it is
    pi * integral_0^1 D(sqrt(x)) dx; the peak at x = 1 has width alpha^2, so the trapezoid
    rule runs on s = 1 - x spaced geometrically from 1e-10 to 1 (4000 nodes)."""
    s = np.concatenate([[0.0], np.geomspace(1e-10, 1.0, 4000)])
    rows = np.zeros((len(s), 16), np.float32)
    rows[:, 12] = roughness
    rows[:, 14] = np.sqrt(1.0 - s)
    rows[:, 15] = 1.0
    d = run_terms(cl_env, terms_kernel, rows)[:, 0]
    integral = np.pi * np.trapezoid(d, s)
    assert abs(integral - 1.0) < 2e-3
    # the numpy D passes the same check
    alpha = ref.alpha_from_roughness(roughness)
    assert abs(np.pi * np.trapezoid(ref.ggx_d(np.sqrt(1.0 - s), alpha), s) - 1.0) < 2e-3


# --------------------------------------------------------------------------------------------
# pack_lights
# --------------------------------------------------------------------------------------------
def test_pack_lights_layout():
    table = pack_lights([
        light("point", position=(1, 2, 3), color=(1, 0.5, 0.25), intensity=4, shadows=True),
        light("directional", direction=(0, -2, 0), color=(0.5, 0.5, 0.5), intensity=2),
    ])
    assert table.shape == (2, LIGHT_FLOATS) and table.dtype == np.float32
    np.testing.assert_array_equal(table[0], [0, 1, 2, 3, 0, 0, 0, 4, 2, 1, 1, 0, 1, 0, 0, 0])
    np.testing.assert_array_equal(table[1], [1, 0, 0, 0, 0, -1, 0, 1, 1, 1, 0, 0, 1, 0, 0, 0])
    assert pack_lights([]).shape == (0, LIGHT_FLOATS)
    spot = SimpleNamespace(**vars(light("spot", position=(0, 2, 0), direction=(0, -3, 0))),
                           inner_cone=np.radians(20.0), outer_cone=np.radians(30.0))
    row = pack_lights([spot])[0]
    c_in, c_out = np.cos(np.radians(20.0)), np.cos(np.radians(30.0))
    np.testing.assert_allclose(row[[0, 4, 5, 6]], [0, 0, -1, 0])
    np.testing.assert_allclose(row[11:13], [1 / (c_in - c_out), -c_out / (c_in - c_out)], rtol=1e-6)
    with pytest.raises(ValueError):
        pack_lights([light("area")])


# --------------------------------------------------------------------------------------------
# the lighting pass
# --------------------------------------------------------------------------------------------
def synthetic_gbuffer(rng, w, h, cam_matrices, background_fraction=0.2):
    npix = w * h
    depth = rng.uniform(1.0, 10.0, npix).astype(np.float32)
    bg = rng.random(npix) < background_fraction
    depth[bg] = np.inf
    position = rng.uniform(-2.0, 2.0, (3, npix)).astype(np.float32)
    normal = random_unit(rng, npix).T.astype(np.float32)
    albedo = rng.uniform(0.0, 1.0, (3, npix)).astype(np.float32)
    orm = np.stack([rng.uniform(0.2, 1.0, npix), rng.uniform(0.1, 1.0, npix),
                    rng.uniform(0.0, 1.0, npix)]).astype(np.float32)
    for a in (position, normal, albedo, orm):
        a[:, bg] = 0.0
    shape = lambda a: a.reshape(-1, h, w) if a.ndim == 2 else a.reshape(h, w)  # noqa: E731
    return {"depth": shape(depth), "position": shape(position), "normal": shape(normal),
            "albedo": shape(albedo), "orm": shape(orm)}, bg


LIGHTS = (
    light("point", position=(1.0, 4.0, 2.0), color=(1.0, 0.9, 0.8), intensity=30.0),
    light("directional", direction=(-0.3, -1.0, -0.2), color=(0.4, 0.5, 0.6), intensity=2.0),
    light("point", position=(-3.0, 1.0, -1.0), color=(0.2, 0.3, 1.0), intensity=10.0),
)
ENV = SimpleNamespace(color=(0.05, 0.06, 0.08))


def run_lighting(cl_env, pass_obj, arrays, cam, scene_buffers=None, features=None):
    ctx, m = pass_context(cl_env, cam, scene_buffers, features)
    images = upload_images(cl_env, (*pass_obj.inputs, *pass_obj.outputs), arrays, m.width, m.height)
    pass_obj.run(ctx, images).wait()
    return read(cl_env, images, pass_obj.outputs[0], m.width, m.height)


def test_lighting_pass_matches_numpy(cl_env):
    """Random G-buffer vs the float64 numpy shade. Random normals and roughness down to 0.1
    put a few samples near a specular peak, where the float32 half vector changes D by up to
    ~1e-3 relative (see test_brdf_terms_match_numpy): rtol 2e-3 covers it."""
    rng = np.random.default_rng(7)
    cam = camera(width=37, height=23)  # not a multiple of the work-group: checks the guard
    m = CameraMatrices.from_camera(cam)
    g, bg = synthetic_gbuffer(rng, m.width, m.height, m)
    p = LightingPass(LIGHTS, ENV)
    direct = run_lighting(cl_env, p, g, cam)
    fg = ~bg
    P = g["position"].reshape(3, -1).T.astype(np.float64)[fg]
    N = g["normal"].reshape(3, -1).T[fg]
    A = g["albedo"].reshape(3, -1).T[fg]
    occ, rough, metal = (g["orm"][c].ravel()[fg] for c in range(3))
    expect = ref.shade(P, N, m.position - P, A, rough, metal, occ, LIGHTS, ENV.color)
    got = direct.reshape(3, -1).T
    np.testing.assert_allclose(got[fg], expect, rtol=2e-3, atol=1e-6)
    np.testing.assert_array_equal(got[bg], np.broadcast_to(np.float32(ENV.color), got[bg].shape))
    # the numpy shade reads packed rows the same way as Light objects
    packed = list(pack_lights(LIGHTS))
    np.testing.assert_allclose(ref.shade(P, N, m.position - P, A, rough, metal, occ, packed, ENV.color),
                               expect, rtol=1e-6)


def test_spot_light_cone_matches_numpy_and_the_analytic_cone(cl_env):
    """A spot 2 m above a floor, pointing down, cones 20 and 30 degrees: the kernel against
    the numpy shade, and the cone itself: full light inside 20 degrees, none beyond 30."""
    w, h = 40, 30
    spot = SimpleNamespace(**vars(light("spot", position=(0.0, 2.0, 0.0), direction=(0, -1, 0),
                                        intensity=8.0)),
                           inner_cone=np.radians(20.0), outer_cone=np.radians(30.0))
    point = light("point", position=(0.0, 2.0, 0.0), intensity=8.0)
    cam = camera(position=(0.0, 5.0, 0.01), look_at=(0.0, 0.0, 0.0), width=w, height=h, fov_y=60.0)
    x, z = np.meshgrid(np.linspace(-2, 2, w), np.linspace(-1.5, 1.5, h))
    npix = w * h
    g = {"depth": np.full((h, w), 5.0, np.float32),
         "position": np.stack([x, np.zeros_like(x), z]).astype(np.float32),
         "normal": np.stack([np.zeros_like(x), np.ones_like(x), np.zeros_like(x)]).astype(np.float32),
         "albedo": np.full((3, h, w), 0.7, np.float32),
         "orm": np.stack([np.ones((h, w)), np.full((h, w), 0.6), np.zeros((h, w))]).astype(np.float32)}
    env = SimpleNamespace(color=(0.0, 0.0, 0.0))
    got = run_lighting(cl_env, LightingPass([spot], env), g, cam).reshape(3, -1).T
    full = run_lighting(cl_env, LightingPass([point], env), g, cam).reshape(3, -1).T
    m = CameraMatrices.from_camera(cam)
    P = g["position"].reshape(3, -1).T.astype(np.float64)
    N = g["normal"].reshape(3, -1).T.astype(np.float64)
    expect = ref.shade(P, N, m.position - P, g["albedo"].reshape(3, -1).T, np.full(npix, 0.6),
                       np.zeros(npix), np.ones(npix), [spot], env.color)
    np.testing.assert_allclose(got, expect, rtol=2e-3, atol=1e-6)
    angle = np.degrees(np.arctan2(np.hypot(P[:, 0], P[:, 2]), 2.0))
    inside, outside = angle < 19.5, angle > 30.5
    assert inside.sum() > 20 and outside.sum() > 20
    np.testing.assert_allclose(got[inside], full[inside], rtol=1e-5)
    assert (got[outside] == 0).all() and (full[outside] > 0).all()
    between = ~inside & ~outside
    assert ((got[between] <= full[between] * (1 + 1e-6)) & (got[between] >= 0)).all()


def test_lighting_without_lights_is_ambient(cl_env):
    rng = np.random.default_rng(3)
    cam = camera(width=16, height=8)
    m = CameraMatrices.from_camera(cam)
    g, bg = synthetic_gbuffer(rng, m.width, m.height, m)
    direct = run_lighting(cl_env, LightingPass((), ENV), g, cam).reshape(3, -1)
    albedo, orm = g["albedo"].reshape(3, -1), g["orm"].reshape(3, -1)
    expect = np.float32(ENV.color)[:, None] * albedo * (1 - orm[2]) * orm[0]
    np.testing.assert_allclose(direct[:, ~bg], expect[:, ~bg], rtol=1e-5, atol=1e-7)


def test_lighting_is_finite_on_garbage(cl_env):
    rng = np.random.default_rng(5)
    cam = camera(width=20, height=10)
    m = CameraMatrices.from_camera(cam)
    npix = m.width * m.height
    garbage = np.array([np.nan, np.inf, -np.inf, 0.0, -0.0, 1e38, -1e38, 1e-38, -5.0, 5.0], np.float32)
    pick = lambda *shape: rng.choice(garbage, size=shape).astype(np.float32)  # noqa: E731
    g = {"depth": pick(m.height, m.width), "position": pick(3, m.height, m.width),
         "normal": pick(3, m.height, m.width), "albedo": pick(3, m.height, m.width),
         "orm": pick(3, m.height, m.width)}
    lights = LIGHTS + (light("point", position=(0, 0, 0), intensity=5.0),)  # a light at p = 0
    for shadows in (False, True):
        ls = tuple(SimpleNamespace(**{**vars(x), "shadows": shadows}) for x in lights)
        scene = tiny_scene([[[-1, 1, -1], [1, 1, -1], [0, 1, 1]]])
        sb = upload_scene(cl_env.context, scene, build_bvh(scene.triangles))
        direct = run_lighting(cl_env, LightingPass(ls, ENV), g, cam, sb)
        assert np.isfinite(direct).all() and (direct >= 0).all(), shadows
    assert npix == direct[0].size


# --------------------------------------------------------------------------------------------
# shadows
# --------------------------------------------------------------------------------------------
def occluder_scene():
    """A 2 x 2 quad at y = 1 over the origin (two triangles, facing down)."""
    quad = [[[-1, 1, -1], [1, 1, 1], [1, 1, -1]], [[-1, 1, -1], [-1, 1, 1], [1, 1, 1]]]
    return tiny_scene(quad)


def one_point_gbuffer(w, h, points, normal=(0.0, 1.0, 0.0)):
    """Every pixel a white dielectric at one of `points` (cycled), normal +Y."""
    npix = w * h
    pts = np.asarray(points, np.float32)[np.arange(npix) % len(points)]
    return {
        "depth": np.full((h, w), 3.0, np.float32),
        "position": np.ascontiguousarray(pts.T.reshape(3, h, w)),
        "normal": np.repeat(np.float32(normal)[:, None], npix, 1).reshape(3, h, w),
        "albedo": np.full((3, h, w), 0.8, np.float32),
        "orm": np.stack([np.ones((h, w)), np.full((h, w), 0.5), np.zeros((h, w))]).astype(np.float32),
    }


@pytest.mark.parametrize("kind", ["point", "directional"])
def test_shadow_rays(cl_env, kind):
    scene = occluder_scene()
    sb = upload_scene(cl_env.context, scene, build_bvh(scene.triangles))
    cam = camera(position=(0.0, 3.0, 6.0), look_at=(0.0, 0.0, 0.0), width=16, height=4)
    m = CameraMatrices.from_camera(cam)
    # under the quad (in shadow), and far outside it (lit either way)
    g = one_point_gbuffer(m.width, m.height, [(0.0, 0.0, 0.0), (0.3, 0.0, -0.2), (5.0, 0.0, 0.0)])
    L = (light(kind, position=(0.0, 3.0, 0.0), direction=(0.0, -1.0, 0.0), intensity=20.0, shadows=True),)
    env = SimpleNamespace(color=(0.1, 0.1, 0.1))
    on = run_lighting(cl_env, LightingPass(L, env), g, cam, sb).reshape(3, -1)
    off_l = (SimpleNamespace(**{**vars(L[0]), "shadows": False}),)
    off = run_lighting(cl_env, LightingPass(off_l, env), g, cam, sb).reshape(3, -1)
    disabled = run_lighting(cl_env, LightingPass(L, env), g, cam, sb, {"shadows": False}).reshape(3, -1)
    ambient = 0.1 * 0.8
    idx = np.arange(m.width * m.height) % 3
    under, outside = idx < 2, idx == 2
    np.testing.assert_allclose(on[:, under], ambient, rtol=1e-5)  # only the ambient term
    assert (off[:, under] > 4 * ambient).all()  # lit without shadows
    np.testing.assert_allclose(on[:, outside], off[:, outside], rtol=1e-6)
    np.testing.assert_array_equal(disabled, off)
    # the lit values equal the numpy shade with no occlusion
    P = g["position"].reshape(3, -1).T.astype(np.float64)
    expect = ref.shade(P, (0, 1, 0), m.position - P, (0.8, 0.8, 0.8), 0.5, 0.0, 1.0, off_l, env.color)
    np.testing.assert_allclose(off.T, expect, rtol=1e-4)


def run_split(cl_env, pass_obj, arrays, cam, scene_buffers=None, features=None):
    """All outputs of a split lighting pass, by name."""
    ctx, m = pass_context(cl_env, cam, scene_buffers, features)
    images = upload_images(cl_env, (*pass_obj.inputs, *pass_obj.outputs), arrays, m.width, m.height)
    pass_obj.run(ctx, images).wait()
    return {p.name: read(cl_env, images, p, m.width, m.height) for p in pass_obj.outputs}


def test_split_lighting_diffuse_is_direct_without_the_specular(cl_env):
    """``LightingPass(split=True)``: ``direct`` bit for bit as unsplit, and ``diffuse`` = the numpy
    shade minus its specular part (the shade of a metal of base f0: F D V (n.l) E alone), both in
    float64, so the difference is exact there; rtol as test_lighting_pass_matches_numpy."""
    rng = np.random.default_rng(17)
    cam = camera(width=37, height=23)
    m = CameraMatrices.from_camera(cam)
    g, bg = synthetic_gbuffer(rng, m.width, m.height, m)
    whole = run_lighting(cl_env, LightingPass(LIGHTS, ENV), g, cam)
    p = LightingPass(LIGHTS, ENV, split=True)
    assert [q.name for q in p.outputs] == ["direct", "reflect_weight", "diffuse"]  # no light casts shadows: no mask
    out = run_split(cl_env, p, g, cam)
    np.testing.assert_array_equal(out["direct"], whole)
    fg = ~bg
    P = g["position"].reshape(3, -1).T.astype(np.float64)[fg]
    N = g["normal"].reshape(3, -1).T[fg]
    A = g["albedo"].reshape(3, -1).T[fg]
    occ, rough, metal = (g["orm"][c].ravel()[fg] for c in range(3))
    total = ref.shade(P, N, m.position - P, A, rough, metal, occ, LIGHTS, ENV.color)
    spec = ref.shade(P, N, m.position - P, ref.f0_metallic(A, metal), rough, 1.0, 0.0, LIGHTS, (0, 0, 0))
    got = out["diffuse"].reshape(3, -1).T
    np.testing.assert_allclose(got[fg], total - spec, rtol=2e-3, atol=1e-5)
    assert (spec > 10 * np.abs(total - spec) + 1e-3).any()  # some samples are mostly highlight
    np.testing.assert_array_equal(got[bg], np.broadcast_to(np.float32(ENV.color), got[bg].shape))


def test_split_lighting_shadow_mask(cl_env):
    """The mask of a split pass: bit 0 (the shadowing light) clear under the occluder, set
    outside it; bit 1 (a light without shadows) always set; the diffuse part under the occluder
    is the ambient term alone. Shadows turned off for a render: every bit set."""
    scene = occluder_scene()
    sb = upload_scene(cl_env.context, scene, build_bvh(scene.triangles))
    cam = camera(position=(0.0, 3.0, 6.0), look_at=(0.0, 0.0, 0.0), width=16, height=4)
    m = CameraMatrices.from_camera(cam)
    g = one_point_gbuffer(m.width, m.height, [(0.0, 0.0, 0.0), (0.3, 0.0, -0.2), (5.0, 0.0, 0.0)])
    L = (light("point", position=(0.0, 3.0, 0.0), intensity=20.0, shadows=True),
         light("point", position=(0.0, -3.0, 0.0), intensity=5.0, shadows=False))  # below: n.l < 0
    env = SimpleNamespace(color=(0.1, 0.1, 0.1))
    p = LightingPass(L, env, split=True)
    assert [q.name for q in p.outputs] == ["direct", "reflect_weight", "diffuse", "light_mask"]
    out = run_split(cl_env, p, g, cam, sb)
    mask = out["light_mask"].ravel()
    idx = np.arange(m.width * m.height) % 3
    under, outside = idx < 2, idx == 2
    assert ((mask[under] & 1) == 0).all() and ((mask[outside] & 1) == 1).all()
    assert ((mask >> 1) & 1 == 1).all()
    np.testing.assert_allclose(out["diffuse"].reshape(3, -1)[:, under], 0.1 * 0.8, rtol=1e-5)
    disabled = run_split(cl_env, p, g, cam, sb, {"shadows": False})
    assert (disabled["light_mask"] == 0xFFFFFFFF).all()


@pytest.mark.parametrize("lanes", [1, 8])
def test_shadow_packets_match_the_analytic_shadow(cl_env, lanes):
    """Shadow rays in both builds (8 lanes: a point light's 8 rays as one packet from the light,
    a directional light's one at a time) against the analytic shadow of the 2 x 2 occluder at
    y = 1 on a 40 x 24 grid of floor points: a point is shadowed when its segment to the light
    crosses the quad. Points whose crossing lies within 1 mm of the quad's edge are left out
    (the offsets decide those). Lanes 1 and 8 then agree on every point."""
    scene = occluder_scene()
    sb = upload_scene(cl_env.context, scene, build_bvh(scene.triangles))
    w, h = 40, 24
    cam = camera(position=(0.0, 3.0, 6.0), look_at=(0.0, 0.0, 0.0), width=w, height=h)
    x, z = np.meshgrid(np.linspace(-2.5, 2.5, w), np.linspace(-2.0, 2.0, h))
    pts = np.stack([x.ravel(), np.zeros(w * h), z.ravel()], axis=1)
    g = one_point_gbuffer(w, h, pts)
    L = (light("point", position=(0.4, 3.0, 0.3), intensity=20.0, shadows=True),
         light("directional", direction=(0.3, -1.0, -0.2), intensity=2.0, shadows=True))
    env = SimpleNamespace(color=(0.1, 0.1, 0.1))
    p = LightingPass(L, env, split=True)
    mask = run_split(cl_env, p, g, cam, sb, {"shade_lanes": lanes})["light_mask"].ravel()
    # analytic: where the segment (point light) or the ray (directional) meets y = 1
    lp = np.array([0.4, 3.0, 0.3])
    t = 1.0 / lp[1]
    cross_pt = pts + t * (lp - pts)
    to_sun = -np.array([0.3, -1.0, -0.2])
    cross_dir = pts + (1.0 / to_sun[1]) * to_sun
    for bit, c in ((0, cross_pt), (1, cross_dir)):
        margin = np.minimum(1.0 - np.abs(c[:, 0]), 1.0 - np.abs(c[:, 2]))
        shadowed = margin > 0
        clear = np.abs(margin) > 1e-3
        got = ((mask >> bit) & 1) == 0
        assert clear.mean() > 0.95 and shadowed[clear].any() and (~shadowed[clear]).any()
        np.testing.assert_array_equal(got[clear], shadowed[clear], err_msg=f"light {bit}, lanes {lanes}")


def test_shadow_needs_scene(cl_env):
    cam = camera(width=8, height=4)
    m = CameraMatrices.from_camera(cam)
    g = one_point_gbuffer(m.width, m.height, [(0, 0, 0)])
    with pytest.raises(ValueError, match="ctx.scene"):
        run_lighting(cl_env, LightingPass((light(shadows=True),), ENV), g, cam, None)


def test_defines_specialise_light_count_and_shadows(cl_env):
    p = LightingPass(LIGHTS, ENV)
    d = p.defines({})
    assert {k: d[k] for k in ("N_LIGHTS", "HAS_SHADOWS", "SHADE_LANES")} == {
        "N_LIGHTS": 3, "HAS_SHADOWS": 0, "SHADE_LANES": 1}
    # the baked table: 36 exact hex floats
    values = [float.fromhex(v.rstrip("f")) for v in d["LIGHT_TABLE"].split(",")]
    np.testing.assert_array_equal(np.float32(values), pack_lights(LIGHTS).ravel())
    assert "LIGHT_TABLE" not in p.defines({"bake_lights": False})
    cpu = cl_env.queue.device
    # a CPU device shades 8 pixels a work-item (PoCL vectorises no loop), a GPU one
    expected_lanes = 8 if cpu.type & cl.device_type.CPU else 1
    assert p.defines({}, cpu)["SHADE_LANES"] == expected_lanes
    assert p.defines({"shade_lanes": 1}, cpu)["SHADE_LANES"] == 1
    s = LightingPass((light(shadows=True),), ENV)
    d = s.defines({}, cpu)
    # with shadows too: a point light's shadow rays go as packets of 8 (shading.h shadow_blocked)
    assert (d["N_LIGHTS"], d["HAS_SHADOWS"], d["SHADE_LANES"]) == (1, 1, expected_lanes)
    assert s.defines({"shadows": False}, cpu)["HAS_SHADOWS"] == 0
    with pytest.raises(ValueError):
        p.defines({"shade_lanes": 4})


def test_baked_and_buffer_lights_agree(cl_env):
    rng = np.random.default_rng(4)
    cam = camera(width=19, height=7)
    m = CameraMatrices.from_camera(cam)
    g, _ = synthetic_gbuffer(rng, m.width, m.height, m)
    baked = run_lighting(cl_env, LightingPass(LIGHTS, ENV), g, cam)
    buffer = run_lighting(cl_env, LightingPass(LIGHTS, ENV), g, cam, features={"bake_lights": False})
    np.testing.assert_allclose(baked, buffer, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("width", [8, 13, 37])
def test_lanes_1_and_8_agree(cl_env, width):
    """The float8 build (8 pixels a work-item, partial last block of a row) and the scalar
    build run the same arithmetic: equal to float32 rounding (contraction may differ)."""
    rng = np.random.default_rng(width)
    cam = camera(width=width, height=5)
    m = CameraMatrices.from_camera(cam)
    g, _ = synthetic_gbuffer(rng, m.width, m.height, m)
    one = run_lighting(cl_env, LightingPass(LIGHTS, ENV), g, cam, features={"shade_lanes": 1})
    eight = run_lighting(cl_env, LightingPass(LIGHTS, ENV), g, cam, features={"shade_lanes": 8})
    np.testing.assert_allclose(eight, one, rtol=1e-5, atol=1e-7)


# --------------------------------------------------------------------------------------------
# throughput (not a pass/fail check: run with SSR_CL_PERF=1 pytest -s -k throughput)
# --------------------------------------------------------------------------------------------
def lighting_throughput(cl_env, lights, width=1280, height=720, repeats=5, warmup=2):
    rng = np.random.default_rng(0)
    cam = camera(width=width, height=height)
    m = CameraMatrices.from_camera(cam)
    g, _ = synthetic_gbuffer(rng, width, height, m, background_fraction=0.1)
    p = LightingPass(lights, ENV)
    ctx, _ = pass_context(cl_env, cam)
    images = upload_images(cl_env, (*p.inputs, *p.outputs), g, width, height)
    times = []
    for k in range(warmup + repeats):
        ev = p.run(ctx, images)
        ev.wait()
        if k >= warmup:
            times.append((ev.profile.end - ev.profile.start) * 1e-9)
    return width * height / np.median(times) / 1e6


@pytest.mark.perf
@pytest.mark.skipif(not os.environ.get("SSR_CL_PERF"), reason="set SSR_CL_PERF=1 to measure")
def test_lighting_throughput(cl_env):
    for n in (1, 2, 4):
        print(f"\nlighting 1280x720, {n} lights: {lighting_throughput(cl_env, LIGHTS[:n] if n <= 3 else LIGHTS + LIGHTS[:1]):.0f} Mpix/s")


# --------------------------------------------------------------------------------------------
# the pack in lighting's tail (-DLIGHT_PACK=1)
# --------------------------------------------------------------------------------------------
def run_pack_pass(cl_env, arrays, cam, reshade):
    """The separate pack pass (kernels/pack.cl, tested against numpy in test_pack.py) on
    ``arrays``: what the lighting pass's tail must write."""
    p = PackPass(reshade=reshade)
    ctx, m = pass_context(cl_env, cam)
    images = upload_images(cl_env, (*p.inputs, *p.outputs), {q.name: arrays[q.name] for q in p.inputs},
                           m.width, m.height)
    p.run(ctx, images).wait()
    return {q.name: read(cl_env, images, q, m.width, m.height) for q in p.outputs}


@pytest.mark.parametrize("lanes", [1, 8])
@pytest.mark.parametrize("split", [False, True], ids=["direct", "reshade"])
@pytest.mark.parametrize("shadows", [False, True], ids=["unshadowed", "shadowed"])
def test_lighting_packs_in_its_tail_as_the_pack_pass_does(cl_env, lanes, split, shadows):
    """``LightingPass(pack=True)`` against the lighting pass followed by the pack pass, on a
    random G-buffer (37 wide: a partial block of 8) with NaN, Inf, zero and out-of-range values
    planted: its own outputs are unchanged, and the SSR inputs are bit for bit the pack pass's
    (the same pack.h maths, so no tolerance), in the scalar build (which returns early on the
    background when it traces shadows) and the 8-lane one. With ``split`` the packed colour is
    the diffuse part and no diffuse image is written."""
    rng = np.random.default_rng(29)
    cam = camera(width=37, height=23)
    m = CameraMatrices.from_camera(cam)
    g, _ = synthetic_gbuffer(rng, m.width, m.height, m)
    nan, inf = np.float32(np.nan), np.float32(np.inf)
    g["depth"][0, :5] = [nan, 0.0, -2.0, -inf, 1e30]
    g["normal"][:, 1, :4] = [[0.0, nan, inf, 3.0], [0.0, 0.0, 0.0, -4.0], [0.0, 0.0, 0.0, 0.0]]
    g["orm"][1:, 2, :4] = [[nan, -1.0, 2.0, 0.3], [nan, -1.0, 2.0, 0.3]]
    g["albedo"][:, 3, :3] = [[nan, -1.0, 2.0]] * 3
    lights = tuple(SimpleNamespace(**{**vars(lt), "shadows": shadows}) for lt in LIGHTS)
    sb = None
    if shadows:
        scene = occluder_scene()
        sb = upload_scene(cl_env.context, scene, build_bvh(scene.triangles))
    features = {"shade_lanes": lanes}
    plain = run_split(cl_env, LightingPass(lights, ENV, split=split), g, cam, sb, features)
    fused_pass = LightingPass(lights, ENV, split=split, pack=True)
    assert ("diffuse" in [q.name for q in fused_pass.outputs]) is False
    fused = run_split(cl_env, fused_pass, g, cam, sb, features)
    for name in ("direct", "light_mask"):
        if name in plain:
            np.testing.assert_array_equal(fused[name], plain[name], err_msg=name)
    colour = plain["diffuse"] if split else plain["direct"]
    want = run_pack_pass(cl_env, {**g, ("diffuse" if split else "direct"): colour}, cam, split)
    assert sorted(want) == sorted(q.name for q in packed_ports(split))
    for name, expect in want.items():
        np.testing.assert_array_equal(fused[name].view(np.uint16) if expect.dtype == np.float16 else fused[name],
                                      expect.view(np.uint16) if expect.dtype == np.float16 else expect,
                                      err_msg=name)


def test_set_lights_rebuilds_with_the_new_table_on_the_same_context(cl_env):
    """The pass remembers its defines and kernel per context (``defined_kernel``); new lights
    are new defines (the count and the baked table), so the next run on the same context
    shades with them, as a pass made with them does."""
    rng = np.random.default_rng(5)
    cam = camera(width=19, height=7)
    ctx, m = pass_context(cl_env, cam)
    g, _ = synthetic_gbuffer(rng, m.width, m.height, m)
    p = LightingPass(LIGHTS, ENV)
    images = upload_images(cl_env, (*p.inputs, *p.outputs), g, m.width, m.height)

    def shade(pass_obj):
        pass_obj.run(ctx, images).wait()
        return read(cl_env, images, pass_obj.outputs[0], m.width, m.height)

    first = shade(p)
    others = (light("point", (0.5, 3.0, 1.0), color=(1.0, 0.2, 0.1), intensity=4.0),)
    p.set_lights(others)
    np.testing.assert_array_equal(shade(p), shade(LightingPass(others, ENV)))
    assert not np.allclose(shade(p), first)
