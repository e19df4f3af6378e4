"""Leave out what a scene does not need: features, pass lists and build options."""

import dataclasses
from pathlib import Path

import numpy as np

from ssr_cl.devices import Roles
from ssr_cl.features import build_options, scene_features
from ssr_cl.graph import compile_graph
from ssr_cl.pipeline import HybridSchedule, SingleSchedule
from ssr_cl.renderer import SingleDeviceRenderer, build_passes, port_table, wanted_images
from ssr_cl.scene import load_scene, scene_from_dict
from ssr_cl.settings import RenderSettings

SCENES = Path(__file__).resolve().parent.parent / "scenes"


def _plan(scene, settings=RenderSettings()):
    passes = build_passes(scene, settings)
    return passes, compile_graph(port_table(passes), wanted_images(passes, settings))


def test_mirror_scene_runs_the_ssr_graph():
    scene = load_scene(SCENES / "mirror_floor.toml")
    f = scene_features(scene, 0.6)
    assert f.reflective and f.glossy and f.metals and f.point_lights >= 1 and f.vertex_normals
    passes, plan = _plan(scene)
    # the pack is lighting's tail (RenderSettings.fuse_pack), its own pass when not fused
    assert plan.passes == ("gbuffer", "lighting", "compact", "hiz", "mips", "ssr", "merge")
    assert {p.name for p in passes["lighting"].outputs} >= {"ssr_depth", "ssr_normal", "ssr_color", "ssr_f0"}
    _, separate = _plan(scene, RenderSettings(fuse_pack=False))
    assert separate.passes == ("gbuffer", "lighting", "pack", "compact", "hiz", "mips", "ssr", "merge")
    # --place pack=...: a pass of its own, where it was placed
    placed, _ = _plan(scene, RenderSettings(place=(("pack", "p0d1"),)))
    assert "pack" in placed and not any(p.name.startswith("ssr_") for p in placed["lighting"].outputs)
    opts = build_options(passes, f.as_dict())
    assert "-DHAS_SSR=1" in opts["merge"]
    assert any(o.startswith("-DN_LIGHTS=") for o in opts["lighting"])


def test_scene_without_reflections_prunes_pack_and_ssr():
    scene = load_scene(SCENES / "no_reflections.toml")
    f = scene_features(scene, 0.6)
    assert not f.reflective and f.roughness_min >= 0.6
    passes, plan = _plan(scene)
    assert plan.passes == ("gbuffer", "lighting", "merge")
    opts = build_options(passes, f.as_dict())
    assert "-DHAS_SSR=0" in opts["merge"]
    assert not any("LIGHT_PACK" in o for o in opts["lighting"])  # nothing to pack for


def test_options_are_sorted_and_follow_the_lights():
    def scene(shadows, n):
        return scene_from_dict({
            "lights": [{"type": "point", "position": [0.0, 3.0, float(i)], "shadows": shadows} for i in range(n)],
            "materials": [{"name": "m", "roughness": 0.9}],
            "objects": [{"mesh": "box", "material": "m"}],
        })
    a = build_options(build_passes(scene(False, 1), RenderSettings()), {})["lighting"]
    b = build_options(build_passes(scene(True, 3), RenderSettings()), {})["lighting"]
    assert list(a) == sorted(a) and list(b) == sorted(b)
    assert "-DHAS_SHADOWS=0" in a and "-DHAS_SHADOWS=1" in b
    assert "-DN_LIGHTS=1" in a and "-DN_LIGHTS=3" in b


def test_flat_scene_has_no_vertex_normals():
    s = scene_from_dict({"materials": [{"name": "m"}], "objects": [{"mesh": "box", "material": "m"}]})
    assert not scene_features(s, 0.6).vertex_normals


def test_pruned_image_equals_unpruned_where_nothing_reflects(device):
    """A scene whose surfaces are all rougher than the cut-off looks the same whether the SSR
    pass runs (and finds nothing to do) or is left out."""
    scene = load_scene(SCENES / "no_reflections.toml").with_size(48, 27)
    roles = Roles(device.info, device.info, "test")
    pruned = next(SingleSchedule(scene, RenderSettings(), roles).frames(1))[1]
    found = scene_features(scene, 0.6)
    forced = dataclasses.replace(found, reflective=True)  # as if pruning were off
    unpruned = SingleDeviceRenderer(device, scene, RenderSettings(), features=forced).render()
    assert "ssr" in unpruned.passes and "ssr" not in pruned.passes
    assert not unpruned.images["ssr"].any()  # nothing smooth enough: SSR skipped every pixel
    np.testing.assert_array_equal(pruned.images["beauty"], unpruned.images["beauty"])


def test_hybrid_without_reflections_says_so_and_copies_nothing(device):
    scene = load_scene(SCENES / "no_reflections.toml").with_size(32, 18)
    said = []
    h = HybridSchedule(scene, RenderSettings(mode="hybrid"), Roles(device.info, device.info, "t"), warn=said.append)
    _, frame = next(h.frames(1))
    assert h.bytes_per_frame == {"to_ssr": 0, "to_main": 0}
    assert frame.passes == ("gbuffer", "lighting", "merge") and said
