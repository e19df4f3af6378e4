"""Tests of ssr_cl.scene: bundled scenes, analytic geometry, glTF materials, validation, fuzz."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ssr_cl.errors import SceneError
from ssr_cl.scene import (
    Camera,
    CameraKey,
    Scene,
    load_scene,
    object_matrix,
    scene_from_dict,
)

SCENES = Path(__file__).resolve().parent.parent / "scenes"
BUNDLED = sorted(SCENES.glob("*.toml"))
GLB = SCENES / "assets" / "helmet_like.glb"


def _face_normals(tris: np.ndarray) -> np.ndarray:
    t = tris.astype(np.float64)
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def _one(obj: dict, **extra) -> Scene:
    """A scene of one object (plus extra top-level tables)."""
    return scene_from_dict({"objects": [obj], **extra}, "test.toml", SCENES)


def _check_arrays(s: Scene) -> None:
    t = s.n_triangles
    assert t > 0
    assert s.triangles.shape == (t, 3, 3) and s.triangles.dtype == np.float32
    assert s.normals.shape == (t, 3, 3) and s.normals.dtype == np.float32
    assert s.material_ids.shape == (t,) and s.material_ids.dtype == np.int32
    assert np.all(np.isfinite(s.triangles)) and np.all(np.isfinite(s.normals))
    np.testing.assert_allclose(np.linalg.norm(s.normals, axis=-1), 1.0, atol=1e-5)
    assert s.material_ids.min() >= 0 and s.material_ids.max() < len(s.materials)
    # corner normals lie on the front side, the side the CCW winding faces
    dots = np.einsum("tj,tij->ti", _face_normals(s.triangles), s.normals.astype(np.float64))
    assert dots.min() > 0.0


# ---------------------------------------------------------------------------------------------
# bundled scenes
# ---------------------------------------------------------------------------------------------
def test_the_bundled_scenes_are_there():
    names = {p.stem for p in BUNDLED}
    assert {"mirror_floor", "glossy_corridor", "gltf_scene", "no_reflections", "grazing",
            "thin_objects", "offscreen", "heavy"} <= names
    assert GLB.stat().st_size < 200_000


@pytest.mark.parametrize("path", BUNDLED, ids=lambda p: p.stem)
def test_bundled_scene_loads(path):
    s = load_scene(path)
    _check_arrays(s)
    assert s.source == str(path)
    names = [m.name for m in s.materials]
    assert len(set(names)) == len(names)
    assert isinstance(s.camera, Camera) and s.camera.width >= 1


def test_bundled_scene_purposes():
    assert load_scene(SCENES / "heavy.toml").n_triangles >= 300_000
    rough = load_scene(SCENES / "no_reflections.toml")
    assert min(m.roughness for m in rough.materials) >= 0.8
    corridor = load_scene(SCENES / "glossy_corridor.toml")
    rs = [m.roughness for m in corridor.materials if m.name.startswith("wall")]
    assert min(rs) == pytest.approx(0.05) and max(rs) == pytest.approx(0.6)
    assert len(corridor.lights) >= 2
    mirror = load_scene(SCENES / "mirror_floor.toml")
    assert (mirror.camera.width, mirror.camera.height) == (640, 360)
    assert len(mirror.camera_path) >= 2


def test_bare_mesh_file_renders_with_a_framed_camera():
    s = load_scene(GLB)
    _check_arrays(s)
    assert s.lights and s.camera.fov_y == 45.0
    # the bounding box is inside the view frustum
    lo, hi = s.triangles.reshape(-1, 3).min(0), s.triangles.reshape(-1, 3).max(0)
    cam = s.camera
    fwd = np.subtract(cam.look_at, cam.position)
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, cam.up)
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    tan = math.tan(math.radians(cam.fov_y) / 2)
    for corner in np.array(np.meshgrid(*zip(lo, hi))).T.reshape(-1, 3):
        d = corner - np.asarray(cam.position)
        z = d @ fwd
        assert cam.near < z < cam.far
        assert abs(d @ up) / z <= tan + 1e-6
        assert abs(d @ right) / z <= tan * cam.aspect + 1e-6


# ---------------------------------------------------------------------------------------------
# analytic geometry
# ---------------------------------------------------------------------------------------------
def test_plane_area_and_normals():
    s = _one({"mesh": "plane", "size": [3.0, 2.0]})
    assert s.n_triangles == 2
    area = 0.5 * np.linalg.norm(np.cross(s.triangles[:, 1] - s.triangles[:, 0],
                                         s.triangles[:, 2] - s.triangles[:, 0]), axis=-1).sum()
    assert area == pytest.approx(6.0)
    assert np.all(s.triangles[..., 1] == 0.0)
    np.testing.assert_allclose(s.normals, np.broadcast_to([0, 1, 0], s.normals.shape))
    np.testing.assert_allclose(_face_normals(s.triangles), [[0, 1, 0]] * 2, atol=1e-7)
    assert s.materials[s.material_ids[0]].name == "default"


def test_box_extents_after_scale_rotate_translate():
    s = _one({"mesh": "box", "extents": [1.0, 2.0, 3.0], "scale": 2.0,
              "rotate": [0.0, 90.0, 0.0], "translate": [1.0, 2.0, 3.0]})
    assert s.n_triangles == 12
    pts = s.triangles.reshape(-1, 3)
    np.testing.assert_allclose(pts.min(0), [1 - 3, 2 - 2, 3 - 1], atol=1e-5)
    np.testing.assert_allclose(pts.max(0), [1 + 3, 2 + 2, 3 + 1], atol=1e-5)
    # flat: the face normal repeated at each corner
    np.testing.assert_allclose(s.normals, np.repeat(_face_normals(s.triangles)[:, None], 3, 1),
                               atol=1e-6)


def test_euler_order_is_x_then_y_then_z():
    # +Y under X 90 -> +Z, then Y 90 -> +X (Y first would give +Z)
    s = _one({"mesh": "plane", "size": [1.0, 1.0], "rotate": [90.0, 90.0, 0.0]})
    np.testing.assert_allclose(s.normals[0, 0], [1, 0, 0], atol=1e-6)
    # +Y under X 90 -> +Z, then Z 90 leaves it (Z first would give -X, then X 90 keeps -X)
    s = _one({"mesh": "plane", "size": [1.0, 1.0], "rotate": [90.0, 0.0, 90.0]})
    np.testing.assert_allclose(s.normals[0, 0], [0, 0, 1], atol=1e-6)
    # the matrix itself: a point (1, 0, 0) under X 90, Y 90, Z 90
    m = object_matrix((1, 1, 1), (90, 90, 90), (0, 0, 0))
    # X: (1,0,0) -> (1,0,0); Y 90: -> (0,0,-1); Z 90: -> (0,0,-1)
    np.testing.assert_allclose(m[:3, :3] @ [1, 0, 0], [0, 0, -1], atol=1e-12)
    # (0,1,0): X 90 -> (0,0,1); Y 90 -> (1,0,0); Z 90 -> (0,1,0)
    np.testing.assert_allclose(m[:3, :3] @ [0, 1, 0], [0, 1, 0], atol=1e-12)


def test_sphere_normals_are_smooth_and_use_the_inverse_transpose():
    s = _one({"mesh": "sphere", "radius": 1.0, "subdivisions": 2, "scale": [2.0, 1.0, 1.0],
              "translate": [0.0, 5.0, 0.0]})
    assert s.n_triangles == 20 * 4**2
    p = s.triangles.reshape(-1, 3).astype(np.float64) - [0.0, 5.0, 0.0]
    # ellipsoid x^2/4 + y^2 + z^2 = 1: the normal is the gradient (x/4, y, z)
    grad = p * [0.25, 1.0, 1.0]
    grad /= np.linalg.norm(grad, axis=-1, keepdims=True)
    np.testing.assert_allclose(s.normals.reshape(-1, 3), grad, atol=1e-5)


def test_cylinder_stands_along_y_with_flat_caps():
    s = _one({"mesh": "cylinder", "radius": 0.5, "height": 2.0, "sections": 16})
    pts = s.triangles.reshape(-1, 3)
    np.testing.assert_allclose(pts.min(0), [-0.5, -1.0, -0.5], atol=1e-5)
    np.testing.assert_allclose(pts.max(0), [0.5, 1.0, 0.5], atol=1e-5)
    caps = np.abs(_face_normals(s.triangles)[:, 1]) > 0.99
    assert caps.sum() == 2 * 16
    np.testing.assert_allclose(np.abs(s.normals[caps][..., 1]), 1.0, atol=1e-6)
    side = s.normals[~caps]
    np.testing.assert_allclose(side[..., 1], 0.0, atol=1e-6)  # radial
    radial = s.triangles[~caps][..., [0, 2]] / 0.5
    np.testing.assert_allclose(side[..., [0, 2]], radial, atol=1e-5)


def test_mirroring_scale_keeps_winding_and_normals_together():
    s = _one({"mesh": "box", "scale": [-1.0, 1.0, 1.0]})
    _check_arrays(s)
    # normals still point outwards
    centres = s.triangles.mean(axis=1)
    assert np.all(np.einsum("ti,ti->t", centres, s.normals[:, 0]) > 0)


def test_degenerate_triangles_are_dropped(tmp_path):
    obj = tmp_path / "m.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 2 0 0\nf 1 2 3\nf 1 2 4\n")
    s = scene_from_dict({"objects": [{"mesh": "m.obj"}]}, "t.toml", tmp_path)
    assert s.n_triangles == 1


# ---------------------------------------------------------------------------------------------
# glTF
# ---------------------------------------------------------------------------------------------
def test_gltf_materials_are_read():
    s = load_scene(SCENES / "gltf_scene.toml")
    by_name = {m.name: m for m in s.materials}
    expected = {  # scenes/make_gltf.py MATERIALS
        "gold_shell": ((1.0, 0.77, 0.34), 0.25, 1.0),
        "dark_visor": ((0.02, 0.02, 0.03), 0.05, 0.0),
        "brushed_steel": ((0.56, 0.57, 0.58), 0.4, 1.0),
        "rubber": ((0.08, 0.08, 0.08), 0.9, 0.0),
    }
    for name, (color, rough, metal) in expected.items():
        m = by_name[name]
        np.testing.assert_allclose(m.base_color, color, atol=1 / 255)  # trimesh keeps uint8
        assert m.roughness == pytest.approx(rough) and m.metalness == pytest.approx(metal)
        assert m.occlusion == 1.0
        assert np.any(s.material_ids == s.materials.index(m))


def test_gltf_object_material_overrides_and_names_stay_unique():
    s = scene_from_dict({
        "materials": [{"name": "gold_shell", "base_color": [0.1, 0.2, 0.3]}],
        "objects": [{"mesh": "assets/helmet_like.glb"},
                    {"mesh": "assets/helmet_like.glb", "material": "gold_shell"}],
    }, "t.toml", SCENES)
    names = [m.name for m in s.materials]
    assert len(names) == len(set(names)) and "gold_shell#2" in names
    half = s.n_triangles // 2
    assert np.all(s.material_ids[half:] == 0)
    assert s.materials[0].base_color == (0.1, 0.2, 0.3)


def test_gltf_graph_transforms_are_applied():
    s = load_scene(GLB)
    pts = s.triangles.reshape(-1, 3)
    # ears at x = +-1 with half-thickness 0.06 along X (rotated cylinders), crest top at 1.35
    assert pts[:, 0].max() == pytest.approx(1.06, abs=1e-4)
    assert pts[:, 1].max() == pytest.approx(1.35, abs=1e-4)


# ---------------------------------------------------------------------------------------------
# camera
# ---------------------------------------------------------------------------------------------
def test_camera_path_interpolates_linearly():
    s = scene_from_dict({
        "camera": {"position": [0, 1, 5], "fov_y": 40.0,
                   "path": [{"position": [0, 1, 5]}, {"position": [4, 1, 5], "fov_y": 60.0},
                            {"position": [4, 3, 5]}]},
        "objects": [{"mesh": "box"}],
    }, "t.toml")
    assert s.camera_path[1] == CameraKey((4.0, 1.0, 5.0), (0.0, 0.5, 0.0), (0.0, 1.0, 0.0), 60.0)
    assert s.camera_at(0, 5).position == (0.0, 1.0, 5.0)
    assert s.camera_at(1, 5).position == (2.0, 1.0, 5.0)
    assert s.camera_at(1, 5).fov_y == pytest.approx(50.0)
    assert s.camera_at(2, 5).position == (4.0, 1.0, 5.0)
    assert s.camera_at(4, 5).position == (4.0, 3.0, 5.0)
    assert s.camera_at(4, 5).fov_y == 40.0
    assert s.camera_at(3, 5).width == s.camera.width


def test_a_still_uses_the_camera_table_not_the_path():
    s = scene_from_dict({
        "camera": {"position": [0, 2, 7], "path": [{"position": [3, 1, 5]}, {"position": [4, 1, 5]}]},
        "objects": [{"mesh": "box"}],
    }, "t.toml")
    assert s.camera_at(0, 1) == s.camera and s.camera.position == (0.0, 2.0, 7.0)
    assert s.camera_at(0, 2).position == (3.0, 1.0, 5.0)  # a sequence starts at the first key


def test_no_path_and_with_size():
    s = _one({"mesh": "box"}, camera={"width": 32, "height": 16})
    assert s.camera_at(3, 10) == s.camera
    t = s.with_size(100, None)
    assert (t.camera.width, t.camera.height) == (100, 16)
    assert s.camera.width == 32  # frozen, untouched
    with pytest.raises(SceneError, match="camera.height"):
        s.with_size(None, 0)


# ---------------------------------------------------------------------------------------------
# validation
# ---------------------------------------------------------------------------------------------
BOX = '\n[[objects]]\nmesh = "box"\n'
BAD = [
    # (TOML text, substring the message must contain)
    ('colour = 1' + BOX, "colour: unknown key"),
    ('[camera]\nfov = 40' + BOX, "camera.fov: unknown key"),
    ('[environment]\ncolr = [0,0,0]' + BOX, "environment.colr: unknown key"),
    ('[[lights]]\ntype = "point"\nposition = [0,1,0]\npower = 2' + BOX, "lights[0].power: unknown key"),
    ('[[materials]]\nname = "a"\nrough = 0.1' + BOX, "materials[0].rough: unknown key"),
    (BOX + 'materal = "x"', "objects[0].materal: unknown key"),
    (BOX + 'radius = 1.0', "objects[0].radius: unknown key for mesh 'box'"),
    ('[camera]\n[[camera.path]]\npos = [0,0,0]' + BOX, "camera.path[0].pos: unknown key"),
    ('[camera]\nposition = [0, 1]' + BOX, "camera.position: must be a list of 3 numbers"),
    ('[camera]\nposition = [0, "a", 1]' + BOX, "camera.position[1]: must be a number"),
    ('[camera]\nfov_y = 180.0' + BOX, "camera.fov_y: must be in (0, 180)"),
    ('[camera]\nfov_y = 0' + BOX, "camera.fov_y"),
    ('[camera]\nnear = 0.0' + BOX, "camera.near"),
    ('[camera]\nnear = 1.0\nfar = 0.5' + BOX, "camera.far"),
    ('[camera]\nwidth = 0' + BOX, "camera.width"),
    ('[camera]\nheight = 10.5' + BOX, "camera.height: must be an integer"),
    ('[camera]\nwidth = true' + BOX, "camera.width: must be an integer"),
    ('[camera]\nposition = [0, 5, 0]\nlook_at = [0, 0, 0]' + BOX, "camera: up is parallel"),
    ('[camera]\nposition = [0, 0, 0]\nlook_at = [0, 0, 0]' + BOX, "camera: position and look_at"),
    ('[camera]\n[[camera.path]]\nposition = [0, 9, 0]\nlook_at = [0, 0, 0]' + BOX,
     "camera.path[0]: up is parallel"),
    ('[camera]\nup = [0, 0, 0]' + BOX, "camera.up: must not be a zero vector"),
    ('[camera]\nnear = nan' + BOX, "camera.near: must be finite"),
    ('[[lights]]\ntype = "spot"\nposition = [0,1,0]' + BOX, "lights[0].type"),
    ('[[lights]]\ntype = "point"' + BOX, "lights[0].position: missing"),
    ('[[lights]]\ntype = "directional"' + BOX, "lights[0].direction: missing"),
    ('[[lights]]\ntype = "point"\nposition = [0,1,0]\nshadows = 1' + BOX, "lights[0].shadows"),
    ('[[lights]]\nposition = [0,1,0]\nintensity = -1' + BOX, "lights[0].intensity"),
    ('[[materials]]\nname = "a"\nroughness = 1.5' + BOX, "materials[0].roughness"),
    ('[[materials]]\nname = "a"\nmetalness = -0.1' + BOX, "materials[0].metalness"),
    ('[[materials]]\nname = "a"\nocclusion = 2' + BOX, "materials[0].occlusion"),
    ('[[materials]]\nname = "a"\nbase_color = [1, 1]' + BOX, "materials[0].base_color"),
    ('[[materials]]\nroughness = 0.5' + BOX, "materials[0].name: missing"),
    ('[[materials]]\nname = "a"\n[[materials]]\nname = "a"' + BOX,
     "materials[1].name: duplicate material name 'a'"),
    (BOX + 'material = "nope"', "objects[0].material: unknown material 'nope'"),
    ('[[objects]]\nextents = [1,1,1]', "objects[0].mesh: missing"),
    ('[[objects]]\nmesh = "teapot"', "objects[0].mesh: 'teapot' is neither a primitive"),
    ('[[objects]]\nmesh = "missing.glb"', "objects[0].mesh: file not found"),
    (BOX + 'extents = [1, 0, 0]', "objects[0]: every triangle is degenerate"),
    (BOX + 'extents = [1, -1, 1]', "objects[0].extents[1]"),
    (BOX + 'scale = [1, 0, 1]', "objects[0].scale: must not be zero"),
    (BOX + 'scale = [1e39, 1e39, 1e39]', "objects[0].scale[0]: must be within float32 range"),
    (BOX + 'extents = [1e20, 1e20, 1e20]\nscale = 1e20', "objects[0]: non-finite vertex"),
    ('[[objects]]\nmesh = "sphere"\nsubdivisions = 20', "objects[0].subdivisions"),
    ('[[objects]]\nmesh = "sphere"\nradius = 0', "objects[0].radius"),
    ('[[objects]]\nmesh = "cylinder"\nsections = 2', "objects[0].sections"),
    ('[[objects]]\nmesh = "plane"\nsize = [1, 1, 1]', "objects[0].size: must be a list of 2"),
    ('[[objects]]\nname = "pole"\nmesh = "box"\nrotate = 5', "objects[0] (pole).rotate"),
    ('[camera]\nwidth = 10', "objects: the scene has no objects"),
    ('objects = 3', "objects: must be an array of tables"),
    ('camera = 3' + BOX, "camera: must be a table"),
    ('[camera\nwidth = 1', "invalid TOML"),
    ('[camera]\nwidth = 1\nwidth = 2' + BOX, "line 3"),
]


@pytest.mark.parametrize("text,expected", BAD, ids=[e for _, e in BAD])
def test_validation_error_names_the_key(tmp_path, text, expected):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(SceneError) as info:
        load_scene(path)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"{path}: ")
    assert expected in msg


def test_missing_scene_file(tmp_path):
    with pytest.raises(SceneError, match="nope.toml: file not found"):
        load_scene(tmp_path / "nope.toml")


def test_not_utf8(tmp_path):
    path = tmp_path / "bin.toml"
    path.write_bytes(b"a = '\xff\xfe'\n")
    with pytest.raises(SceneError, match="invalid TOML"):
        load_scene(path)


def test_mesh_with_nan_names_the_file(tmp_path):
    (tmp_path / "bad.obj").write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    (tmp_path / "s.toml").write_text('[[objects]]\nname = "thing"\nmesh = "bad.obj"\n')
    with pytest.raises(SceneError, match=r"objects\[0\] \(thing\)\.mesh: bad\.obj: .*non-finite"):
        load_scene(tmp_path / "s.toml")


def test_mesh_all_degenerate(tmp_path):
    (tmp_path / "flat.obj").write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n")
    with pytest.raises(SceneError, match="degenerate"):
        load_scene(tmp_path / "flat.obj")


def test_unreadable_mesh_file(tmp_path):
    (tmp_path / "junk.glb").write_bytes(b"not a glb at all")
    with pytest.raises(SceneError, match="junk.glb"):
        load_scene(tmp_path / "junk.glb")


# ---------------------------------------------------------------------------------------------
# fuzz: any TOML-like dict loads or raises SceneError, never another exception
# ---------------------------------------------------------------------------------------------
_scalar = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-5, 5),
    st.integers(-3, 6),
    st.booleans(),
    st.sampled_from(["point", "directional", "box", "sphere", "plane", "cylinder", "mat0",
                     "assets/helmet_like.glb", "nope.obj", ""]),
)
_value = st.one_of(_scalar, st.lists(_scalar, max_size=4), st.lists(st.floats(-3, 3), min_size=3,
                                                                     max_size=3))
_KEYS = ["position", "look_at", "up", "fov_y", "near", "far", "width", "height", "color",
         "type", "direction", "intensity", "shadows", "name", "base_color", "roughness",
         "metalness", "occlusion", "mesh", "material", "scale", "rotate", "translate",
         "extents", "radius", "subdivisions", "size", "height", "sections", "bogus"]


def _tables(min_size=0):
    return st.dictionaries(st.sampled_from(_KEYS), _value, min_size=min_size, max_size=6)


_object = st.fixed_dictionaries(
    {"mesh": st.sampled_from(["box", "sphere", "plane", "cylinder", "assets/helmet_like.glb"])},
    optional={k: _value for k in ("material", "scale", "rotate", "translate", "extents",
                                  "radius", "subdivisions", "size", "height", "sections")},
)
_scene = st.fixed_dictionaries({}, optional={
    "camera": st.one_of(_tables(), st.builds(lambda d, p: {**d, "path": p}, _tables(),
                                             st.lists(_tables(), max_size=2))),
    "environment": st.one_of(_tables(), _value),
    "lights": st.lists(_tables(), max_size=2),
    "materials": st.lists(_tables(), max_size=2),
    "objects": st.lists(st.one_of(_object, _tables()), max_size=2),
    "extra": _value,
})


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_scene)
def test_fuzz_loads_or_raises_scene_error(data):
    try:
        s = scene_from_dict(data, "fuzz.toml", SCENES)
    except SceneError as e:
        msg = str(e)
        assert msg.startswith("fuzz.toml") and "\n" not in msg
        return
    _check_arrays(s)
    for f in range(3):
        try:
            s.camera_at(f, 3)
        except SceneError:
            pass
