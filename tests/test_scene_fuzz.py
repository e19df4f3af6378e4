"""Hypothesis fuzz of the scene loader (issue 18, "Done when"): whatever the input, the loader
either returns a Scene whose every number fits a float32 kernel, or raises ``SceneError``
(the project's own type, one line naming the file). Any other exception is a bug.

In-process and without a device (``scene_from_dict`` and ``load_scene``, no render), so it is
fast: the default run draws a few hundred examples. The nightly-style run draws 10,000 or
more; it is outside the default suite and runs with::

    SSR_CL_FUZZ_EXAMPLES=10000 python -m pytest -q tests/test_scene_fuzz.py -k nightly

Inputs: scene tables built from valid and invalid keys and values (NaN, +-inf, values just
past float32's range, 1e-300, huge integers, wrong types, deep nesting), camera paths, raw
TOML text, and mesh files: OBJ text with random vertices and face indices (past the vertex
count, zero, negative), and fixed broken files (a PLY whose face index is past its vertices,
a GLB that claims a terabyte, a truncated GLB, binary junk under each mesh suffix, a name
over 255 characters).
"""

from __future__ import annotations

import json
import math
import os
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from ssr_cl.camera import CameraMatrices
from ssr_cl.errors import SceneError
from ssr_cl.scene import F32_MAX, load_scene, scene_from_dict

NIGHTLY = int(os.environ.get("SSR_CL_FUZZ_EXAMPLES", "0") or 0)
DEFAULT_EXAMPLES = 300


# --------------------------------------------------------------------------------------------
# fixed broken mesh files, written once
# --------------------------------------------------------------------------------------------
def _glb(byte_length: int, count: int, data: bytes | None = None) -> bytes:
    data = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32).tobytes() if data is None else data
    gltf = {"asset": {"version": "2.0"}, "scenes": [{"nodes": [0]}], "scene": 0, "nodes": [{"mesh": 0}],
            "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
            "buffers": [{"byteLength": byte_length}],
            "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": byte_length}],
            "accessors": [{"bufferView": 0, "componentType": 5126, "count": count, "type": "VEC3"}]}
    text = json.dumps(gltf).encode()
    text += b" " * (-len(text) % 4)
    data += b"\0" * (-len(data) % 4)
    body = struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(data), 0x004E4942) + data
    return struct.pack("<III", 0x46546C67, 2, 12 + len(body)) + body


PLY_HEAD = ("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
            "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n")
FILES = {
    "ok.glb": _glb(36, 3),
    "huge.glb": _glb(10**12, 3),
    "count.glb": _glb(36, 10**9),
    "truncated.glb": _glb(36, 3)[:40],
    "nanpos.glb": _glb(36, 3, np.array([[0, 0, 0], [np.nan, 0, 0], [0, 1, 0]], np.float32).tobytes()),
    "badindex.ply": (PLY_HEAD + "3 0 5 1\n").encode(),
    "negindex.ply": (PLY_HEAD + "3 0 -7 1\n").encode(),
    "ok.ply": (PLY_HEAD + "3 0 1 2\n").encode(),
    "junk.stl": bytes(range(256)) * 3,
    "junk.off": b"OFF\n3 1 0\n0 0 0\n1 0 0\n",
    "junk.obj": b"\xff\xfe\x00v 1 2\nf 1 2 3 4 5\n",
    "empty.obj": b"",
    "big.obj": b"v 1e39 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\n",
}
MESH_NAMES = sorted(FILES) + ["missing.obj", "x" * 300 + ".obj", "sub/../ok.ply", "box", "sphere", "plane",
                              "cylinder", "torus", ""]


@pytest.fixture(scope="module")
def mesh_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("meshes")
    for name, data in FILES.items():
        (folder / name).write_bytes(data)
    (folder / "sub").mkdir()
    return folder


# --------------------------------------------------------------------------------------------
# strategies
# --------------------------------------------------------------------------------------------
EDGE = [0.0, -0.0, 1e-300, 1e-40, 1e-30, 1e-12, 1e30, 3.4e38, 3.5e38, 1e39, -1e39, 1e300, math.nan, math.inf,
        -math.inf, 179.9999999, 180.0, 1e-4, 0.5999, 0.6, 2**63, -(2**63), 10**40]
numbers = st.one_of(st.floats(-1e3, 1e3, allow_nan=False), st.integers(-5, 10), st.sampled_from(EDGE),
                    st.floats(allow_nan=True, allow_infinity=True))
strings = st.one_of(st.text(st.characters(min_codepoint=32, max_codepoint=0x2FF), max_size=8),
                    st.sampled_from(["box", "plane", "mirror", "point", "directional", "m", "x" * 300]))
scalars = st.one_of(numbers, st.booleans(), strings)
nested = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=3),
                                                      st.dictionaries(strings, inner, max_size=2)),
                      max_leaves=6)
vec = st.one_of(st.lists(numbers, min_size=3, max_size=3), st.lists(numbers, max_size=4), nested)


def table(keys: dict, extra=True):
    base = st.fixed_dictionaries({}, optional=keys)
    if not extra:
        return base
    return st.one_of(base, base, base, st.tuples(base, strings, nested).map(lambda t: {**t[0], t[1]: t[2]}),
                     nested)


KEY_KEYS = {"position": vec, "look_at": vec, "up": vec, "fov_y": numbers}
CAMERA_KEYS = {**KEY_KEYS, "near": numbers, "far": numbers, "width": st.one_of(st.integers(-2, 8), numbers),
               "height": st.one_of(st.integers(-2, 8), numbers),
               "path": st.one_of(st.lists(table(KEY_KEYS), max_size=4), nested)}
LIGHT_KEYS = {"type": st.sampled_from(["point", "directional", "spot", ""]), "position": vec,
              "direction": vec, "color": vec, "intensity": numbers, "shadows": scalars}
MATERIAL_KEYS = {"name": st.sampled_from(["m", "mirror", "default", "", "x" * 300]), "base_color": vec,
                 "roughness": numbers, "metalness": numbers, "occlusion": numbers}
OBJECT_KEYS = {"mesh": st.one_of(st.sampled_from(MESH_NAMES), scalars), "name": scalars,
               "material": st.sampled_from(["m", "mirror", "default", "gold"]),
               "scale": st.one_of(numbers, vec), "rotate": vec, "translate": vec, "extents": vec,
               "radius": numbers, "subdivisions": st.integers(-1, 3) | st.sampled_from([9, 2**40]),
               "size": st.one_of(st.lists(numbers, min_size=2, max_size=2), vec), "height": numbers,
               "sections": st.integers(-1, 40) | st.sampled_from([2, 4097])}

wild_scenes = st.fixed_dictionaries({}, optional={
    "camera": table(CAMERA_KEYS),
    "environment": table({"color": vec}),
    "lights": st.one_of(st.lists(table(LIGHT_KEYS), max_size=2), nested),
    "materials": st.one_of(st.lists(table(MATERIAL_KEYS, extra=False), max_size=2), nested),
    "objects": st.one_of(st.lists(table(OBJECT_KEYS), min_size=1, max_size=2), nested),
}).flatmap(lambda d: st.one_of(st.just(d), st.tuples(st.just(d), strings, nested).map(
    lambda t: {**t[0], t[1]: t[2]})))

# valid scenes (most load), then the same with one value replaced by a wild one: a fuzz whose
# inputs all fail at the first key would never reach the later checks
def gf(lo, hi):
    """floats in [lo, hi] away from the subnormal range (those are fuzzed by the mutations)"""
    return st.floats(lo, hi).map(lambda x: 0.0 if abs(x) < 1e-6 else x)


good = gf(-10, 10)
good_vec = st.lists(good, min_size=3, max_size=3)
unit = gf(0, 1)
good_key = st.fixed_dictionaries({}, optional={"position": good_vec, "look_at": good_vec, "fov_y": gf(1, 170)})
good_camera = st.fixed_dictionaries({}, optional={
    "position": good_vec, "look_at": st.just([0.0, 0.0, 0.0]),
    "up": st.sampled_from([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]), "fov_y": gf(1, 170),
    "near": gf(0.001, 1), "far": gf(10, 1e4), "width": st.integers(1, 8),
    "height": st.integers(1, 8), "path": st.lists(good_key, max_size=3)})
good_light = st.one_of(
    st.fixed_dictionaries({"type": st.just("point"), "position": good_vec},
                          optional={"intensity": gf(0, 100), "color": st.lists(unit, min_size=3, max_size=3),
                                    "shadows": st.booleans()}),
    st.fixed_dictionaries({"type": st.just("directional"), "direction": good_vec},
                          optional={"intensity": gf(0, 10)}))
good_material = st.fixed_dictionaries({"name": st.sampled_from(["m", "mirror"])}, optional={
    "base_color": st.lists(unit, min_size=3, max_size=3), "roughness": unit, "metalness": unit, "occlusion": unit})
good_object = st.one_of(
    st.fixed_dictionaries({"mesh": st.just("box")}, optional={"extents": st.lists(gf(0.1, 3), min_size=3,
                                                                                     max_size=3)}),
    st.fixed_dictionaries({"mesh": st.just("sphere")}, optional={"radius": gf(0.1, 2),
                                                                 "subdivisions": st.integers(0, 2)}),
    st.fixed_dictionaries({"mesh": st.just("plane")}, optional={"size": st.lists(gf(0.1, 20), min_size=2,
                                                                                  max_size=2)}),
    st.fixed_dictionaries({"mesh": st.just("cylinder")}, optional={"sections": st.integers(3, 24)}),
    st.fixed_dictionaries({"mesh": st.sampled_from(["ok.glb", "ok.ply"])}),
).flatmap(lambda o: st.fixed_dictionaries(o and {k: st.just(v) for k, v in o.items()}, optional={
    "material": st.sampled_from(["m", "mirror"]), "scale": st.one_of(gf(0.1, 5), st.lists(
        gf(0.1, 5), min_size=3, max_size=3)), "rotate": good_vec, "translate": good_vec}))
good_scenes = st.fixed_dictionaries({"objects": st.lists(good_object, min_size=1, max_size=2)}, optional={
    "camera": good_camera, "environment": st.fixed_dictionaries({"color": st.lists(unit, min_size=3, max_size=3)}),
    "lights": st.lists(good_light, max_size=2), })
# both materials the objects may name are always there
good_scenes = st.tuples(good_scenes, st.lists(good_material, min_size=2, max_size=2, unique_by=lambda m: m["name"])
                        ).map(lambda t: {**t[0], "materials": t[1]})

MUTATION_PATHS = [("camera", k) for k in CAMERA_KEYS] + [("camera", "path", 0, k) for k in KEY_KEYS] + [
    ("environment", "color")] + [("lights", 0, k) for k in LIGHT_KEYS] + [
    ("materials", 0, k) for k in MATERIAL_KEYS] + [("objects", 0, k) for k in OBJECT_KEYS] + [("extra",)]


def mutate(scene: dict, path: tuple, value) -> dict:
    """``scene`` with the value at ``path`` replaced (containers made as needed)."""
    scene = json.loads(json.dumps(scene))  # a deep copy (only JSON types inside)
    node = scene
    for i, key in enumerate(path[:-1]):
        nxt = path[i + 1]
        if isinstance(key, int):
            while len(node) <= key:
                node.append({})
            node = node[key]
        else:
            if not isinstance(node.get(key), (dict, list)):
                node[key] = [] if isinstance(nxt, int) else {}
            node = node[key]
    if isinstance(node, list):
        node.append(value)
    else:
        node[path[-1]] = value
    return scene


wild_values = st.one_of(numbers, vec, nested, st.sampled_from(MESH_NAMES))
mutated_scenes = st.builds(mutate, good_scenes, st.sampled_from(MUTATION_PATHS), wild_values)
scenes = st.one_of(good_scenes, mutated_scenes, mutated_scenes, wild_scenes)

obj_text = st.lists(st.one_of(
    st.tuples(st.just("v"), st.lists(st.sampled_from(["0", "1", "-1", "2.5", "nan", "1e39", "x"]),
                                     min_size=2, max_size=4)),
    st.tuples(st.just("f"), st.lists(st.integers(-4, 6).map(str), min_size=2, max_size=5)),
    st.tuples(st.sampled_from(["vn", "vt", "o", "g", "usemtl", "mtllib", "#"]),
              st.lists(st.sampled_from(["a", "1", "0.5", "m.mtl"]), max_size=3)),
), max_size=12).map(lambda lines: "".join(f"{k} {' '.join(v)}\n" for k, v in lines))


# --------------------------------------------------------------------------------------------
# the property
# --------------------------------------------------------------------------------------------
def check_loaded(scene) -> None:
    """What a successful load promises the kernels: finite float32 geometry and unit normals,
    camera matrices finite in float32, light and environment values within float32."""
    assert scene.triangles.dtype == np.float32 and np.isfinite(scene.triangles).all()
    assert np.isfinite(scene.normals).all()
    assert np.allclose(np.linalg.norm(scene.normals, axis=-1), 1.0, atol=1e-3)
    assert 0 <= scene.material_ids.min() and scene.material_ids.max() < len(scene.materials)
    packed = CameraMatrices.from_camera(scene.camera).pack()
    assert all(np.isfinite(packed[name]).all() for name in packed.dtype.names)
    for light in scene.lights:
        values = [*light.position, *light.direction, light.intensity, *light.color,
                  *(light.intensity * c for c in light.color)]
        assert all(math.isfinite(v) and abs(v) <= F32_MAX for v in values), light
    assert all(0.0 <= c <= F32_MAX for c in scene.environment.color)
    for m in scene.materials:
        assert all(0.0 <= v <= 1.0 for v in (*m.base_color, m.roughness, m.metalness, m.occlusion)), m
    try:  # a path whose keys are valid may still pass through look_at between them:
        scene.check_path(7)  # refused here, before a render, in one line
    except SceneError as error:
        assert "camera.path (frame " in str(error) and "\n" not in str(error), str(error)


def load_or_scene_error(load) -> None:
    try:
        scene = load()
    except SceneError as error:
        text = str(error)
        assert text and "\n" not in text, repr(text)
        return
    check_loaded(scene)


def fuzz_dict(data, mesh_dir):
    load_or_scene_error(lambda: scene_from_dict(data, "fuzz.toml", mesh_dir))


def fuzz_text(text, mesh_dir):
    path = mesh_dir / "fuzz.toml"
    path.write_bytes(text.encode("utf-8", "surrogatepass"))
    load_or_scene_error(lambda: load_scene(path))


def fuzz_obj(text, mesh_dir):
    (mesh_dir / "fuzz.obj").write_text(text)
    load_or_scene_error(lambda: scene_from_dict({"objects": [{"mesh": "fuzz.obj"}]}, "fuzz.toml", mesh_dir))


COMMON = dict(deadline=None, suppress_health_check=list(HealthCheck), derandomize=False)


@settings(max_examples=DEFAULT_EXAMPLES, **COMMON)
@given(data=scenes)
def test_scene_tables_load_or_raise_scene_error(data, mesh_dir):
    fuzz_dict(data, mesh_dir)


@settings(max_examples=80, **COMMON)
@given(text=st.one_of(st.text(max_size=120), st.binary(max_size=60).map(lambda b: b.decode("latin-1")),
                      st.integers(1, 600).map(lambda n: "a = " + "[" * n + "]" * n),
                      st.integers(1, 600).map(lambda n: "a = " + "{b = " * n + "1" + "}" * n)))
def test_raw_toml_loads_or_raises_scene_error(text, mesh_dir):
    fuzz_text(text, mesh_dir)


@settings(max_examples=80, **COMMON)
@given(text=obj_text)
@example(text="v 0 0\nf 0 0 0\n")  # found by the nightly run: 2-component vertices (IndexError)
def test_obj_files_load_or_raise_scene_error(text, mesh_dir):
    fuzz_obj(text, mesh_dir)


@pytest.mark.parametrize("name", MESH_NAMES)
def test_every_fixed_mesh_file_loads_or_raises_scene_error(name, mesh_dir):
    load_or_scene_error(lambda: scene_from_dict({"objects": [{"mesh": name}]}, "fuzz.toml", mesh_dir))


# --------------------------------------------------------------------------------------------
# the nightly-style run: SSR_CL_FUZZ_EXAMPLES=10000 (outside the default suite)
# --------------------------------------------------------------------------------------------
nightly = pytest.mark.skipif(NIGHTLY < 1, reason="set SSR_CL_FUZZ_EXAMPLES=10000 for the long loader fuzz")


@nightly
def test_nightly_loader_fuzz(mesh_dir):
    """``SSR_CL_FUZZ_EXAMPLES`` scene tables, and a tenth of that each of raw TOML and OBJ."""
    for strategy, fn, count in ((scenes, fuzz_dict, NIGHTLY), (st.text(max_size=200), fuzz_text, NIGHTLY // 10),
                                (obj_text, fuzz_obj, NIGHTLY // 10)):
        @settings(max_examples=max(count, 1), **COMMON)
        @given(value=strategy)
        def run(value):
            fn(value, mesh_dir)

        run()
