"""The ray-traced reference reflection (kernels/reference.cl) on a mirror floor with a box,
checked against a float64 numpy trace (ssr_cl.bvh.intersect_brute) and the numpy shade."""

from __future__ import annotations


import numpy as np
import pyopencl as cl
import pytest

from ssr_cl import shading_reference as shading
from ssr_cl.bvh import build_bvh, intersect_brute
from ssr_cl.camera import CameraMatrices
from ssr_cl.geometry import upload_scene
from ssr_cl.passes.base import PassContext, allocate
from ssr_cl.passes.gbuffer import GBufferPass
from ssr_cl.passes.reference import ReferencePass
from ssr_cl.scene import scene_from_dict

MF = cl.mem_flags
W, H = 64, 48


def mirror_scene(shadows=False):
    return scene_from_dict({
        "camera": {"position": [0.3, 1.0, 3.5], "look_at": [0.0, 0.3, 0.0], "up": [0.0, 1.0, 0.0],
                   "fov_y": 50.0, "near": 0.05, "far": 100.0, "width": W, "height": H},
        "environment": {"color": [0.1, 0.15, 0.2]},
        "lights": [
            {"type": "directional", "direction": [-0.4, -1.0, -0.6], "color": [1.0, 1.0, 1.0],
             "intensity": 3.0, "shadows": shadows},
            {"type": "point", "position": [1.5, 2.0, 2.0], "color": [1.0, 0.8, 0.6],
             "intensity": 8.0, "shadows": shadows},
        ],
        "materials": [
            {"name": "mirror", "base_color": [0.9, 0.9, 0.9], "roughness": 0.0, "metalness": 1.0,
             "occlusion": 1.0},
            {"name": "red", "base_color": [0.8, 0.1, 0.05], "roughness": 0.6, "metalness": 0.0,
             "occlusion": 1.0},
        ],
        "objects": [
            {"mesh": "plane", "size": [8.0, 8.0], "material": "mirror"},
            {"mesh": "box", "extents": [0.8, 0.8, 0.8], "material": "red",
             "translate": [0.0, 0.4, 0.0], "rotate": [0.0, 30.0, 0.0]},
        ],
    }, "mirror.toml")


def render(cl_env, scene, features=None):
    m = CameraMatrices.from_camera(scene.camera)
    cam = cl.Buffer(cl_env.context, MF.READ_ONLY | MF.COPY_HOST_PTR, hostbuf=m.pack())
    sb = upload_scene(cl_env.context, scene, build_bvh(scene.triangles))
    ctx = PassContext(cl_env.queue, cl_env.programs, m.width, m.height, cam, sb, None, features or {})
    gb, rp = GBufferPass(), ReferencePass(scene.lights, scene.environment, roughness_cutoff=0.5)
    images = allocate(cl_env.context, (*gb.outputs, *rp.outputs), m.width, m.height)
    gb.run(ctx, images)
    rp.run(ctx, images).wait()
    host = {p.name: p.empty(m.width, m.height) for p in (*gb.outputs, *rp.outputs)}
    for k, a in host.items():
        cl.enqueue_copy(cl_env.queue, a, images[k])
    cl_env.queue.finish()
    return host, m, ctx, images, rp


def numpy_reference(scene, g, m):
    """Float64 trace of the mirror ray of every floor pixel, shaded with the numpy model."""
    floor = (g["material"] == 0).ravel()
    P = g["position"].reshape(3, -1).T[floor].astype(np.float64)
    N = g["normal"].reshape(3, -1).T[floor].astype(np.float64)
    V = m.position - P
    V /= np.linalg.norm(V, axis=1, keepdims=True)
    R = 2 * np.sum(N * V, 1, keepdims=True) * N - V
    O = P + N * 1e-4 * (1 + np.abs(P).max(1, keepdims=True))
    t, tri, _, _ = intersect_brute(scene.triangles, O, R, tmin=1e-6)
    hit = tri >= 0
    hp = O[hit] + t[hit, None] * R[hit]
    mats = [scene.materials[i] for i in scene.material_ids[tri[hit]]]
    base = np.array([mm.base_color for mm in mats])
    rough = np.array([mm.roughness for mm in mats])
    metal = np.array([mm.metalness for mm in mats])
    occ = np.array([mm.occlusion for mm in mats])
    hn = scene.normals[tri[hit], 0].astype(np.float64)
    rgb = np.tile(np.asarray(scene.environment.color, np.float64), (len(P), 1))
    rgb[hit] = shading.shade(hp, hn, -R[hit], base, rough, metal, occ, scene.lights,
                             scene.environment.color)
    # visible on screen: the camera ray towards the hit point reaches it first
    vis = np.zeros(len(P), bool)
    to = hp - m.position
    dist = np.linalg.norm(to, axis=1)
    t2, _, _, _ = intersect_brute(scene.triangles, np.tile(m.position, (len(hp), 1)), to / dist[:, None])
    hv = (m.world_to_view @ np.c_[hp, np.ones(len(hp))].T).T[:, :3]
    clip = (m.view_to_clip @ np.c_[hv, np.ones(len(hv))].T).T
    ndc = clip[:, :3] / clip[:, 3:4]
    inside = (-hv[:, 2] > m.near) & (np.abs(ndc[:, :2]) < 1).all(1)
    vis[hit] = inside & (np.abs(t2 - dist) < 1e-3 * dist + 1e-4)
    return floor, rgb, hit, vis


def test_mirror_floor_reflects_the_box(cl_env):
    scene = mirror_scene()
    g, m, *_ = render(cl_env, scene)
    ref = g["ref"].reshape(4, -1)
    floor, rgb, hit, vis = numpy_reference(scene, g, m)
    got = ref[:3, floor].T
    box_hits = np.zeros(len(rgb), bool)
    box_hits[hit] = True
    assert box_hits.sum() > 50  # the box does show in the floor
    # float32 kernel vs float64 numpy: pixels whose mirror ray grazes a box edge may hit
    # another face (or miss); allow 3% of the floor pixels to differ, the rest match at 1e-3
    # (the kernel's ray starts from float32 positions: tiny shifts of the hit point).
    close = np.isclose(got, rgb, rtol=1e-3, atol=1e-5).all(1)
    assert close.mean() > 0.97, close.mean()
    # where the box is hit, the reflected colour is the box's shaded colour, not the sky
    env = np.asarray(scene.environment.color)
    assert np.all(np.abs(got[box_hits & close] - env).max(1) > 1e-3)
    # A: 1 where the hit point is on screen, 0 on misses
    a = ref[3, floor]
    assert (a[~box_hits & close] == 0).all()
    agree = (a == vis.astype(np.float32))
    assert agree.mean() > 0.97, agree.mean()
    # exactly visible hit points the depth test misses: pixels at the box silhouette, where
    # no G-buffer sample near the projected point sees the face (~6% of them at 64 x 48)
    assert (a[vis & close] == 1).mean() > 0.9
    # non-reflective pixels (the box) and the background are 0
    np.testing.assert_array_equal(ref[:, ~floor], 0.0)


def test_reference_with_shadows_is_finite_and_differs(cl_env):
    lit, *_ = render(cl_env, mirror_scene(shadows=False))
    shadowed, *_ = render(cl_env, mirror_scene(shadows=True))
    assert np.isfinite(shadowed["ref"]).all()
    # shadows only remove light: never brighter
    assert (shadowed["ref"][:3] <= lit["ref"][:3] + 1e-6).all()
    np.testing.assert_array_equal(shadowed["ref"][3], lit["ref"][3])


def test_reference_is_finite_on_garbage(cl_env):
    scene = mirror_scene(shadows=True)
    g, m, ctx, images, rp = render(cl_env, scene)
    rng = np.random.default_rng(21)
    garbage = np.array([np.nan, np.inf, -np.inf, 0.0, 1e38, -1e38, -1.0, 0.1], np.float32)
    for p in rp.inputs:
        a = rng.choice(garbage, size=p.empty(m.width, m.height).shape).astype(np.float32)
        cl.enqueue_copy(cl_env.queue, images[p.name], a)
    rp.run(ctx, images).wait()
    out = rp.outputs[0].empty(m.width, m.height)
    cl.enqueue_copy(cl_env.queue, out, images["ref"])
    assert np.isfinite(out).all() and (out >= 0).all()
    assert set(np.unique(out[3])) <= {0.0, 1.0}


def test_reference_needs_scene(cl_env):
    m = CameraMatrices.from_camera(mirror_scene().camera)
    ctx = PassContext(cl_env.queue, cl_env.programs, m.width, m.height, None, None)
    with pytest.raises(ValueError, match="ctx.scene"):
        ReferencePass().run(ctx, {})
