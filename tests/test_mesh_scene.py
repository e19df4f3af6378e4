"""Bare mesh files as scenes: the glTF file's cameras (first one, --camera N) and
KHR_lights_punctual lights, --up z and --floor; on GLB files written here by trimesh and
patched with the JSON the tests want."""

from __future__ import annotations

import json
import math
import struct
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from ssr_cl.errors import SceneError
from ssr_cl.scene import load_scene

QUAD_V = [[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]]  # z = 0, facing +z
QUAD_F = [[0, 1, 2], [0, 2, 3]]


def patch_glb(path, change) -> None:
    """Rewrite the JSON chunk of a GLB: ``change(header)`` edits the dict in place."""
    data = path.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    header = json.loads(data[20:20 + n])
    change(header)
    js = json.dumps(header).encode()
    js += b" " * (-len(js) % 4)
    body = struct.pack("<I4s", len(js), b"JSON") + js + data[20 + n:]
    path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body)


def quad_glb(path, cameras=(), lights=()):
    """A quad, plus camera nodes (perspective dict, node TRS dict) and light nodes."""
    trimesh.Trimesh(np.asarray(QUAD_V, float), QUAD_F, process=False).export(str(path))

    def change(h):
        roots = h["scenes"][h.get("scene", 0)]["nodes"]
        for persp, trs in cameras:
            h.setdefault("cameras", []).append({"type": "perspective", "perspective": persp})
            h["nodes"].append(dict(trs, camera=len(h["cameras"]) - 1))
            roots.append(len(h["nodes"]) - 1)
        if lights:
            h.setdefault("extensions", {})["KHR_lights_punctual"] = {"lights": [d for d, _ in lights]}
            h["extensionsUsed"] = sorted(set(h.get("extensionsUsed", [])) | {"KHR_lights_punctual"})
            for k, (_, trs) in enumerate(lights):
                h["nodes"].append(dict(trs, extensions={"KHR_lights_punctual": {"light": k}}))
                roots.append(len(h["nodes"]) - 1)

    patch_glb(path, change)
    return path


# a quaternion (x, y, z, w) of `deg` degrees about a unit axis
def quat(axis, deg):
    s = math.sin(math.radians(deg) / 2)
    return [axis[0] * s, axis[1] * s, axis[2] * s, math.cos(math.radians(deg) / 2)]


CAMS = [({"yfov": 0.8, "znear": 0.1, "zfar": 50.0, "aspectRatio": 2.0}, {"translation": [0, 0, 5]}),
        ({"yfov": 0.5, "znear": 0.2}, {"translation": [5, 0, 0], "rotation": quat((0, 1, 0), 90)})]


def test_gltf_cameras_first_and_by_index(tmp_path):
    path = quad_glb(tmp_path / "cams.glb", CAMS)
    s = load_scene(path)
    c = s.camera
    np.testing.assert_allclose(c.position, [0, 0, 5], atol=1e-12)
    np.testing.assert_allclose(np.subtract(c.look_at, c.position), [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(c.up, [0, 1, 0], atol=1e-12)
    assert math.isclose(c.fov_y, math.degrees(0.8)) and (c.width, c.height) == (640, 320)
    assert (c.near, c.far) == (0.1, 50.0)
    # camera 1: 90 degrees about +Y turns the local -Z view to -X
    c1 = load_scene(path, camera=1).camera
    np.testing.assert_allclose(np.subtract(c1.look_at, c1.position), [-1, 0, 0], atol=1e-12)
    assert math.isclose(c1.fov_y, math.degrees(0.5)) and c1.far > 5.0  # no zfar: it reaches the mesh
    with pytest.raises(SceneError, match=r"--camera 2: the file has 2 perspective cameras"):
        load_scene(path, camera=2)


def test_gltf_camera_renders_what_it_sees(device, tmp_path):
    """Through the file's camera (z = 5, looking down -Z) the quad at z = 0 is at depth 5
    on the image centre, and covers the expected share of the frame."""
    from ssr_cl.renderer import SingleDeviceRenderer
    from ssr_cl.settings import RenderSettings

    s = load_scene(quad_glb(tmp_path / "cams.glb", CAMS)).with_size(48, 24)
    frame = SingleDeviceRenderer(device, s, RenderSettings()).render()
    depth = frame.images["depth"]
    np.testing.assert_allclose(depth[10:14, 22:26], 5.0, rtol=1e-5)
    # the quad spans +-1 at distance 5: tan(half height) = 0.2 of tan(0.4) = 0.4228
    rows_hit = np.isfinite(depth[:, 24]).sum()
    assert abs(rows_hit - 24 * 0.2 / math.tan(0.4)) <= 1.0


def test_punctual_lights_point_spot_directional(tmp_path):
    down = quat((1, 0, 0), -90)  # local -Z to world -Y
    lights = [({"type": "spot", "color": [1, 0.5, 0.25], "intensity": 20,
                "spot": {"innerConeAngle": 0.2, "outerConeAngle": 0.5}},
               {"translation": [0, 3, 0], "rotation": down}),
              ({"type": "point", "intensity": 5}, {"translation": [1, 2, 3]}),
              ({"type": "directional"}, {"rotation": down})]
    s = load_scene(quad_glb(tmp_path / "lights.glb", lights=lights))
    spot, point, sun = s.lights
    assert spot.type == "spot" and point.type == "point" and sun.type == "directional"
    np.testing.assert_allclose(spot.position, [0, 3, 0], atol=1e-12)
    np.testing.assert_allclose(spot.direction, [0, -1, 0], atol=1e-12)
    assert (spot.inner_cone, spot.outer_cone) == (0.2, 0.5) and spot.color == (1, 0.5, 0.25)
    assert spot.intensity == 20 and point.intensity == 5 and sun.intensity == 1.0
    np.testing.assert_allclose(point.position, [1, 2, 3])
    np.testing.assert_allclose(sun.direction, [0, -1, 0], atol=1e-12)
    # no file lights: the default light
    assert len(load_scene(quad_glb(tmp_path / "plain.glb")).lights) == 1


def test_up_z_and_floors(tmp_path):
    box = trimesh.creation.box(extents=(1.0, 2.0, 4.0))  # z is the tall axis of a Z-up file
    path = tmp_path / "box.stl"
    box.export(str(path))
    y_up, z_up = load_scene(path), load_scene(path, up="z")
    ext = lambda s: np.ptp(s.triangles.reshape(-1, 3), axis=0)  # noqa: E731
    np.testing.assert_allclose(ext(y_up), [1, 2, 4], atol=1e-6)
    np.testing.assert_allclose(ext(z_up), [1, 4, 2], atol=1e-6)  # (x, y, z) -> (x, z, -y)
    for kind, rough, metal in (("mirror", 0.02, 1.0), ("glossy", 0.2, 0.0)):
        s = load_scene(path, up="z", floor=kind)
        assert s.n_triangles == z_up.n_triangles + 2
        floor = s.triangles[-2:]
        np.testing.assert_allclose(floor[..., 1], z_up.triangles[..., 1].min(), atol=1e-3)
        assert np.ptp(floor[..., 0]) == pytest.approx(200.0, rel=1e-6)  # fifty times the largest extent
        m = s.materials[s.material_ids[-1]]
        assert (m.roughness, m.metalness) == (rough, metal)
        assert s.lights[0].shadows
        np.testing.assert_allclose(s.normals[-2:, :, 1], 1.0)


def test_cli_mesh_options_fail_in_one_line(tmp_path):
    path = quad_glb(tmp_path / "cams.glb", CAMS)
    toml = tmp_path / "s.toml"
    toml.write_text('[[objects]]\nmesh = "box"\n')
    for args, msg in (([path, "--camera", "3"], "the file has 2 perspective cameras"),
                      ([toml, "--floor", "mirror"], "are for bare mesh files"),
                      ([path, "--up", "x"], "invalid choice")):
        r = subprocess.run([sys.executable, "-m", "ssr_cl", "render", *map(str, args), "-o",
                            str(tmp_path / "o.exr")], capture_output=True, text=True, timeout=120)
        assert r.returncode != 0 and msg in r.stderr, r.stderr
        assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) <= 3
