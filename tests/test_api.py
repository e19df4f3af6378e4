"""The Python API (``ssr_cl.load_scene``, ``ssr_cl.devices``, ``ssr_cl.render``) and scene
overrides (``--set``): the API's arrays are the EXR's channels, bit for bit, and an override
changes exactly the value it names."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

import ssr_cl
from ssr_cl.cli import main
from ssr_cl.errors import SceneError, UsageError
from ssr_cl.exr import read_exr
from ssr_cl.overrides import apply_overrides, parse_set

SCENES = Path(__file__).resolve().parent.parent / "scenes"
MIRROR = SCENES / "mirror_floor.toml"
W, H = 32, 24


def test_importing_the_package_loads_no_device_module():
    code = "import sys, ssr_cl; assert callable(ssr_cl.render); print('pyopencl' in sys.modules)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"


def test_render_returns_the_exr_channels_as_named_groups(tmp_path):
    frame = ssr_cl.render(MIRROR, width=W, height=H, reference=True)
    out, png = tmp_path / "cli.exr", tmp_path / "cli.png"
    assert main(["render", str(MIRROR), "-o", str(out), "--width", str(W), "--height", str(H),
                 "--reference", "--preview", str(png)]) == 0
    channels, header = read_exr(out)
    assert list(frame.channels) == list(channels)  # the same names, in file order
    for name, plane in channels.items():  # same code path, same device: identical
        np.testing.assert_array_equal(frame.channels[name], plane, err_msg=name)
    groups = {"RGBA": 4, "Z": 1, "N": 3, "P": 3, "albedo": 3, "orm": 3, "id": 1, "direct": 3, "ssr": 4, "ref": 4}
    assert {g: a.shape for g, a in frame.groups.items()} == {g: (H, W, c) for g, c in groups.items()}
    np.testing.assert_array_equal(frame["N"][..., 1], channels["N.Y"])
    np.testing.assert_array_equal(frame["ssr.A"], channels["ssr.A"])
    np.testing.assert_allclose(frame.header["worldToNDC"], header["worldToNDC"], rtol=1e-6, atol=1e-7)
    assert frame.header["mode"] == header["mode"] == "single"
    # the preview array is what --preview writes
    inp = oiio.ImageInput.open(str(png))
    written = inp.read_image(oiio.UINT8)
    inp.close()
    np.testing.assert_array_equal(frame.preview(), written)
    assert frame.preview().shape == (H, W, 3) and frame.preview().dtype == np.uint8
    # write_exr writes the same file contents
    frame.write_exr(tmp_path / "api.exr")
    again, again_header = read_exr(tmp_path / "api.exr")
    for name in channels:
        np.testing.assert_array_equal(again[name], channels[name], err_msg=name)
    assert again_header["passes"] == header["passes"]
    with pytest.raises(KeyError, match="not a channel or group"):
        frame["normals"]


def test_render_without_reference_has_no_ref_group_and_warns_of_no_lights(tmp_path):
    scene = tmp_path / "dark.toml"
    scene.write_text('[[objects]]\nmesh = "sphere"\n')
    with pytest.warns(UserWarning, match="no \\[\\[lights\\]\\]"):
        frame = ssr_cl.render(scene, width=16, height=12)
    assert "ref" not in frame and "RGBA" in frame
    with pytest.raises(UsageError, match="--lag 1"):
        ssr_cl.render(scene, width=16, height=12, lag=1)
    with pytest.raises(UsageError, match="ssr:"):
        ssr_cl.render(scene, width=16, height=12, ssr={"step_lenght": 0.1})


def test_devices_lists_what_the_command_lists():
    found = ssr_cl.devices()
    assert found and all(d.index.count(":") == 1 for d in found)
    assert all(d.platform_version.startswith("OpenCL") for d in found)
    assert ssr_cl.devices.choose_roles(found).main in found  # the module's functions are still there


def test_load_scene_overrides():
    base = ssr_cl.load_scene(MIRROR)
    s = ssr_cl.load_scene(MIRROR, camera__fov_y=30, **{"materials.mirror.roughness": 0.25,
                                                        "lights.0.intensity": 7.0})
    assert s.camera.fov_y == 30.0 and base.camera.fov_y == 45.0
    mirror = [m for m in s.materials if m.name == "mirror"][0]
    assert mirror.roughness == 0.25 and s.lights[0].intensity == 7.0
    assert [m for m in s.materials if m.name != "mirror"] == [m for m in base.materials if m.name != "mirror"]
    with pytest.raises(SceneError, match="override materials.mirorr.roughness: no entry named 'mirorr'"):
        ssr_cl.load_scene(MIRROR, **{"materials.mirorr.roughness": 0.1})
    with pytest.raises(SceneError, match=r"camera\.zoom: unknown key"):
        ssr_cl.load_scene(MIRROR, camera__zoom=2.0)
    with pytest.raises(SceneError, match=r"materials\[0\]\.roughness: must be in \[0, 1\]"):
        ssr_cl.load_scene(MIRROR, **{"materials.0.roughness": 1.5})  # overrides are checked too


def test_apply_overrides_paths():
    data = {"objects": [{"mesh": "box", "name": "ball"}, {"mesh": "plane"}],
            "camera": {"path": [{"position": [0, 0, 1]}, {}]}}
    got = apply_overrides(data, {"objects.ball.translate": (0, 1, 0), "objects.1.material": "m",
                                 "camera.path.1.fov_y": 30, "environment.color": [1, 1, 1]}, "t")
    assert got["objects"][0]["translate"] == [0, 1, 0] and got["objects"][1]["material"] == "m"
    assert got["camera"]["path"][1] == {"fov_y": 30} and got["environment"] == {"color": [1, 1, 1]}
    assert data["objects"][0] == {"mesh": "box", "name": "ball"}  # the input is not changed
    with pytest.raises(SceneError, match="objects is an array of tables"):
        apply_overrides(data, {"objects.mesh": "box"}, "t")
    with pytest.raises(SceneError, match="index 2 out of range"):
        apply_overrides(data, {"objects.2.mesh": "box"}, "t")
    with pytest.raises(SceneError, match="objects.0.mesh is a value"):
        apply_overrides(data, {"objects.0.mesh.x": 1}, "t")


def test_parse_set_values():
    assert parse_set(["a=0.1", "b=true", "c=[1, 2, 3]", 'd="x y"', "e=mirror", "f=assets/m.glb"]) == {
        "a": 0.1, "b": True, "c": [1, 2, 3], "d": "x y", "e": "mirror", "f": "assets/m.glb"}
    with pytest.raises(UsageError, match="expected KEY=VALUE"):
        parse_set(["camera"])
    with pytest.raises(UsageError, match="is not a TOML value"):
        parse_set(["c=[1,"])


def test_set_on_the_command_line(tmp_path, capsys):
    out = tmp_path / "s.exr"
    assert main(["render", str(MIRROR), "-o", str(out), "--width", str(W), "--height", str(H),
                 "--set", "environment.color=[1, 0, 0]", "--set", "materials.mirror.roughness=0.2"]) == 0
    ch, _ = read_exr(out)
    sky = ch["id"] < 0
    assert sky.any()
    np.testing.assert_array_equal(ch["R"][sky], 1.0)  # rays that hit nothing see the colour set
    np.testing.assert_array_equal(ch["G"][sky], 0.0)
    names = [m.name for m in ssr_cl.load_scene(MIRROR).materials]
    np.testing.assert_allclose(ch["orm.G"][ch["id"] == names.index("mirror")], 0.2, rtol=1e-6)
    assert main(["render", str(MIRROR), "-o", str(out), "--set", "camera"]) == 2
    assert main(["render", str(MIRROR), "-o", str(out), "--set", "materials.x.roughness=1"]) == 1
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and "expected KEY=VALUE" in err[0] and "no entry named 'x'" in err[1]


def test_the_readme_example_runs(tmp_path, monkeypatch):
    readme = (SCENES.parent / "README.md").read_text(encoding="utf-8")
    section = readme.split("## Python API", 1)[1]
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    assert 8 <= len([line for line in code.splitlines() if line.strip()]) <= 14  # "ten lines"
    (tmp_path / "scenes").symlink_to(SCENES)
    monkeypatch.chdir(tmp_path)
    code = code.replace("width=320, height=180", f"width={W}, height={H}")  # keep the test small
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)
    assert namespace["rgba"].shape == (H, W, 4) and namespace["normals"].shape == (H, W, 3)
    assert namespace["depth"].shape == (H, W, 1) and namespace["png_pixels"].dtype == np.uint8
    channels, _ = read_exr(tmp_path / "out" / "api.exr")
    np.testing.assert_array_equal(channels["ssr.A"], namespace["confidence"])
