"""--spp: the jitter pattern (stratified, deterministic), the turned camera, and convergence of
the beauty to the exact pixel coverage of a slanted edge (an emissive quad on black, so that
a pixel's value is the share of it the quad covers)."""

from __future__ import annotations

import math

import numpy as np
import trimesh
from trimesh.visual.material import PBRMaterial

from ssr_cl.antialias import jitter_offsets, jittered_camera, render_antialiased
from ssr_cl.camera import CameraMatrices
from ssr_cl.renderer import SingleDeviceRenderer
from ssr_cl.scene import scene_from_dict
from ssr_cl.settings import RenderSettings


def test_jitter_offsets_are_stratified_and_deterministic():
    for n in (4, 16, 5, 12):
        a = jitter_offsets(n)
        assert a.shape == (n, 2) and (a >= -0.5).all() and (a < 0.5).all()
        np.testing.assert_array_equal(a, jitter_offsets(n))
        k = math.isqrt(n)
        if k * k == n:  # one sample in every cell of the k x k grid
            cells = np.floor((a + 0.5) * k).astype(int)
            assert len({tuple(c) for c in cells}) == n
        else:  # N-rooks: one in every column and every row of the n x n strata
            cells = np.floor((a + 0.5) * n).astype(int)
            assert sorted(cells[:, 0]) == list(range(n)) and sorted(cells[:, 1]) == list(range(n))
    np.testing.assert_array_equal(jitter_offsets(1), [[0.0, 0.0]])


def test_jittered_camera_moves_the_central_ray_by_the_offset():
    cam = scene_from_dict({"camera": {"position": [1.0, 2.0, 3.0], "look_at": [0.0, 0.5, -1.0],
                                      "width": 64, "height": 48, "fov_y": 50.0},
                           "objects": [{"mesh": "box"}]}).camera
    m = CameraMatrices.from_camera(cam)
    for jx, jy in ((0.3, -0.2), (-0.5, 0.45)):
        turned = jittered_camera(cam, jx, jy)
        p = np.append(np.asarray(turned.look_at), 1.0) @ m.world_to_view.T  # in the old view
        t = m.tan_half_fov_y
        px = (p[0] / -p[2] / (t * 64 / 48) + 1) * 32
        py = (1 - p[1] / -p[2] / t) * 24
        np.testing.assert_allclose([px, py], [32 + jx, 24 + jy], atol=1e-9)


EDGE = (0.05, 0.37)  # the quad covers x < 0.05 + 0.37 y in the plane z = 0


def _edge_scene(tmp_path):
    c, s = EDGE
    v = np.array([[-10, -10, 0], [c - 10 * s, -10, 0], [c + 10 * s, 10, 0], [-10, 10, 0]], float)
    mesh = trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 3]], process=False,
                           visual=trimesh.visual.TextureVisuals(
                               uv=np.zeros((4, 2)), material=PBRMaterial(emissiveFactor=[1.0, 1.0, 1.0])))
    mesh.export(str(tmp_path / "edge.glb"))
    return scene_from_dict({
        "camera": {"position": [0.0, 0.0, 10.0], "look_at": [0.0, 0.0, 0.0], "fov_y": 20.0,
                   "width": 32, "height": 24},
        "environment": {"color": [0.0, 0.0, 0.0]},
        "objects": [{"mesh": "edge.glb"}]}, "test", tmp_path)


def _coverage(cam, sub=64):
    """Exact box-filter coverage of every pixel by the quad, from sub x sub rays a pixel."""
    m = CameraMatrices.from_camera(cam)
    t, a = m.tan_half_fov_y, cam.width / cam.height
    off = (np.arange(sub) + 0.5) / sub
    ys, xs = np.mgrid[0:cam.height, 0:cam.width]
    cov = np.zeros((cam.height, cam.width))
    for oy in off:
        # camera at z = 10 looking down -z: the ray through (px, py) meets z = 0 at 10 * dir
        px = xs[None] + off[:, None, None]
        wx = (2 * px / cam.width - 1) * t * a * 10
        wy = np.broadcast_to((1 - 2 * (ys + oy) / cam.height) * t * 10, wx.shape)
        cov += (wx < EDGE[0] + EDGE[1] * wy).mean(axis=0)
    return cov / sub


def test_spp_converges_on_an_edge(device, tmp_path):
    scene = _edge_scene(tmp_path)
    renderer = SingleDeviceRenderer(device, scene, RenderSettings())
    cov = _coverage(scene.camera)
    # edge pixels in the middle rows (within 5 degrees of the axis: the turned camera's
    # offsets are exact to 1 - cos^2 < 1 %)
    rows = np.zeros_like(cov, bool)
    rows[6:18] = True
    edge = rows & (cov > 0.02) & (cov < 0.98)
    assert edge.sum() >= 12
    errors = {}
    for n in (1, 4, 16, 64):
        frame = render_antialiased(renderer.render, scene.camera, n)
        beauty = frame.images["beauty"][0]
        errors[n] = float(np.sqrt(np.mean((beauty[edge] - cov[edge]) ** 2)))
        if n == 4:  # the G-buffer stays that of the pixel centres; the same N, the same image
            centre = renderer.render(scene.camera)
            np.testing.assert_array_equal(frame.images["depth"], centre.images["depth"])
            again = render_antialiased(renderer.render, scene.camera, 4)
            np.testing.assert_array_equal(again.images["beauty"], frame.images["beauty"])
    # stratified samples on an edge converge at least as 1 / sqrt(N) (jittered grids reach
    # about N^-3/4; measured here: 0.27, 0.16, 0.057, 0.0095, a slope of -0.8): the error
    # falls at every step, and the least-squares slope of log error against log N is below
    # -1/2 (the seeds are fixed, so this is deterministic)
    assert errors[1] > 0.1, errors  # one sample a pixel (the centre) is really aliased
    ns = sorted(errors)
    assert all(errors[b] < errors[a] for a, b in zip(ns, ns[1:])), errors
    slope = np.polyfit(np.log(ns), np.log([errors[n] for n in ns]), 1)[0]
    assert slope < -0.5, (slope, errors)
    assert errors[64] <= errors[1] / 8, errors
    # and off the edge nothing changes: covered pixels stay 1, empty ones 0
    far = rows & ((cov == 0) | (cov == 1))
    np.testing.assert_allclose(beauty[far], cov[far], atol=1e-6)


def test_spp_settings_are_checked():
    import pytest

    from ssr_cl.errors import UsageError

    assert RenderSettings(spp=8).spp == 8
    for bad in ({"spp": 0}, {"spp": 5000}, {"spp": 2, "adapt": True}, {"spp": 2, "lag": 1, "mode": "hybrid"},
                {"spp": 2, "mode": "auto"}):
        with pytest.raises(UsageError, match="--spp"):
            RenderSettings(**bad)
