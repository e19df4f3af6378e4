"""Camera matrices against hand-derived values, and the host/kernel struct layout."""

import numpy as np
import pyopencl as cl
import pyopencl.tools
import pytest

from ssr_cl.camera import CAMERA_DTYPE, CameraMatrices, look_at, perspective
from ssr_cl.programs import kernel_dir


class Cam:
    position = (1.0, 2.0, 3.0)
    look_at = (1.0, 2.0, 0.0)
    up = (0.0, 1.0, 0.0)
    fov_y = 90.0
    near = 0.1
    far = 50.0
    width = 8
    height = 4


def test_look_at_down_minus_z_is_a_translation():
    m = look_at(Cam.position, Cam.look_at, Cam.up)
    np.testing.assert_allclose(m[:3, :3], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(m @ [1, 2, 0, 1], [0, 0, -3, 1], atol=1e-12)


def test_look_at_is_a_rigid_view_of_random_cameras():
    """Random cameras: the rotation is orthonormal with det 1, the eye maps to the origin, the
    target onto -z at its distance, and up stays in the y-z half-plane of the view (y >= 0)."""
    rng = np.random.default_rng(5)
    for _ in range(200):
        eye, target, up = rng.normal(0, 20, 3), rng.normal(0, 20, 3), rng.normal(0, 1, 3)
        m = look_at(tuple(eye), tuple(target), tuple(up))
        r = m[:3, :3]
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(m @ [*eye, 1], [0, 0, 0, 1], atol=1e-9)
        np.testing.assert_allclose(m @ [*target, 1], [0, 0, -np.linalg.norm(target - eye), 1], atol=1e-9)
        v = r @ (up / np.linalg.norm(up))
        assert abs(v[0]) < 1e-12 and v[1] >= 0
    with pytest.raises(ValueError, match="no direction"):
        look_at((0, 0, 0), (0, 0, 0), (0, 1, 0))


def test_projection_maps_near_far_to_ndc_minus_one_one():
    p = perspective(60.0, 2.0, 0.5, 20.0)
    for z, ndc in ((-0.5, -1.0), (-20.0, 1.0)):
        clip = p @ [0, 0, z, 1]
        assert clip[2] / clip[3] == pytest.approx(ndc)
        assert clip[3] == pytest.approx(-z)  # w is view depth


def test_primary_directions_have_view_z_minus_one_and_hit_pixel_centres():
    cm = CameraMatrices.from_camera(Cam)
    d = cm.primary_directions()
    d_view = d @ cm.world_to_view[:3, :3].T
    np.testing.assert_allclose(d_view[..., 2], -1.0, atol=1e-12)
    # fov 90: tan = 1, aspect 2; top-left pixel centre is at ndc (-7/8, +3/4)
    np.testing.assert_allclose(d_view[0, 0, :2], [-7 / 8 * 2, 3 / 4], atol=1e-12)
    # project a point on that ray back: lands on the pixel centre (0.5, 0.5)
    p = cm.position + 5.0 * d[0, 0]
    clip = cm.world_to_clip @ [*p, 1]
    ndc = clip[:2] / clip[3]
    px = ((ndc[0] + 1) / 2 * cm.width, (1 - ndc[1]) / 2 * cm.height)
    np.testing.assert_allclose(px, (0.5, 0.5), atol=1e-9)


def test_camera_struct_matches_common_h(device):
    # the device lays out a struct of these fields at numpy's offsets...
    matched, _ = pyopencl.tools.match_dtype_to_c_struct(device.info.cl_device, "Camera", CAMERA_DTYPE)
    assert matched == CAMERA_DTYPE and CAMERA_DTYPE.itemsize == 304
    # the kernel reads fields at the offsets numpy writes them
    prg = cl.Program(device.context, '#include "common.h"\n'
                     "__kernel void k(__constant Camera *c, __global float *o) {"
                     " o[0] = c->world_to_view[3]; o[1] = c->position[2]; o[2] = c->aspect;"
                     " o[3] = c->far_plane; o[4] = c->clip_to_view[15]; }").build(["-I", str(kernel_dir())])
    cm = CameraMatrices.from_camera(Cam)
    packed = cm.pack()
    mf = cl.mem_flags
    cbuf = cl.Buffer(device.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=packed)
    out = np.zeros(5, np.float32)
    obuf = cl.Buffer(device.context, mf.WRITE_ONLY, out.nbytes)
    prg.k(device.queue, (1,), None, cbuf, obuf)
    cl.enqueue_copy(device.queue, out, obuf)
    expect = [packed["world_to_view"][0, 3], 3.0, 2.0, 50.0, packed["clip_to_view"][0, 15]]
    np.testing.assert_allclose(out, expect, rtol=1e-6)


def _camera(position, target, fov_y=60.0, width=160, height=90):
    import types

    return types.SimpleNamespace(position=position, look_at=target, up=(0.0, 1.0, 0.0), fov_y=fov_y, near=0.1,
                                 far=100.0, width=width, height=height)


def test_view_shift_of_a_turn_against_pinhole_projection_by_hand():
    """A camera at the origin looking down -z, turned by 10 degrees about +y: the points its
    centre and corners showed at the focus distance (4 m), rotated into the turned camera's
    frame and projected with the pinhole formula, move at most this much (written out here, not
    through the module's matrices); equal cameras do not move; a half turn puts the points behind."""
    from ssr_cl.camera import view_shift

    w, h, fov, focus, turn = 160, 90, 60.0, 4.0, np.radians(10.0)
    a = _camera((0.0, 0.0, 0.0), (0.0, 0.0, -focus), fov, w, h)
    b = _camera((0.0, 0.0, 0.0), (-focus * np.sin(turn), 0.0, -focus * np.cos(turn)), fov, w, h)
    ty = np.tan(np.radians(fov) / 2)
    tx = ty * w / h
    worst = 0.0
    for sx, sy in [(0, 0), (-1, -1), (1, -1), (-1, 1), (1, 1)]:
        p = np.array([sx * tx * focus, sy * ty * focus, -focus])  # a's view = world
        # b's view space: world rotated by -turn about y (b turned by +turn towards -x)
        c, s = np.cos(turn), np.sin(turn)
        q = np.array([c * p[0] - s * p[2], p[1], s * p[0] + c * p[2]])
        px = (q[0] / -q[2] / tx - sx) * w / 2
        py = (q[1] / -q[2] / ty - sy) * h / 2
        worst = max(worst, np.hypot(px, py))
    assert view_shift(a, b) == pytest.approx(worst / np.hypot(w, h), rel=1e-9)
    assert 0.05 < view_shift(a, b) < 0.5  # ten degrees of a 60-degree view is a cut
    assert view_shift(a, a) == pytest.approx(0.0, abs=1e-12)
    behind = _camera((0.0, 0.0, 0.0), (0.0, 0.0, focus), fov, w, h)
    assert view_shift(a, behind) == float("inf")
