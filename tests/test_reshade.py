"""SSR re-shading (kernels/ssr.cl SSR_RESHADE): a reflected hit shows the lights' highlights as
the reflected ray sees them, not as the camera saw them.

The scene: a mirror floor and a glossy metal wall (roughness 0.15) behind it with a point light
in front of the wall. The camera sees the wall's highlight in one place; the floor's mirror
image of it sits elsewhere, where the camera's colour of the wall has no highlight. Checked
against the ray-traced reference (``ref``) and, at each hit, against the numpy BRDF
(``ssr_cl.shading_reference``) evaluated at the analytic intersection of the mirror ray with
the wall plane.
"""

from __future__ import annotations

import numpy as np
import pyopencl as cl
import pytest

from ssr_cl import shading_reference as ref
from ssr_cl.renderer import SingleDeviceRenderer
from ssr_cl.scene import scene_from_dict
from ssr_cl.settings import RenderSettings
from ssr_cl.sweep import tonemap

WALL_Z = -3.0  # the wall's front face (a box 0.1 m deep centred at z = -3.05)
WALL_BASE = (0.9, 0.6, 0.3)
WALL_ROUGH = 0.15
LIGHT = {"type": "point", "position": [0.8, 1.2, -1.5], "intensity": 6.0}


def wall_scene(width=96, height=64, shadows=False, blocker=False):
    objects = [
        {"mesh": "plane", "size": [12.0, 12.0], "material": "mirror"},
        {"mesh": "box", "extents": [8.0, 4.0, 0.1], "translate": [0.0, 2.0, WALL_Z - 0.05], "material": "wall"},
    ]
    if blocker:  # a small card between the light and the wall: a shadow on the wall
        objects.append({"mesh": "box", "extents": [0.3, 0.3, 0.02], "translate": [0.8, 1.2, -2.2],
                        "material": "matte"})
    return scene_from_dict({
        "camera": {"position": [0.0, 1.0, 4.0], "look_at": [0.0, 0.6, -3.0], "width": width,
                   "height": height, "fov_y": 60.0},
        "environment": {"color": [0.02, 0.02, 0.02]},
        "lights": [{**LIGHT, "shadows": shadows}],
        "materials": [
            {"name": "mirror", "base_color": [0.9, 0.9, 0.9], "roughness": 0.0, "metalness": 1.0},
            {"name": "wall", "base_color": list(WALL_BASE), "roughness": WALL_ROUGH, "metalness": 1.0},
            {"name": "matte", "base_color": [0.5, 0.5, 0.5], "roughness": 0.9},
        ],
        "objects": objects,
    })


def render(device, scene, reshade, fuse_pack=True):
    r = SingleDeviceRenderer(device, scene, RenderSettings(reference=True, ssr_debug=True, reshade=reshade,
                                                           fuse_pack=fuse_pack))
    return r, r.render().images


def floor_pool(im):
    """The mirror-floor pixels whose reference hit is on screen, and those SSR found."""
    pool = np.isfinite(im["depth"]) & (im["orm"][1] <= 0.02) & (im["ref"][3] > 0.5)
    return pool, pool & (im["ssr_status"] == 1)


def tonemapped_error(im):
    return np.abs(tonemap(im["ssr"][:3].astype(np.float64)) - tonemap(im["ref"][:3])).max(axis=0)


def test_reshade_matches_the_reference_where_the_camera_colour_does_not(device):
    scene = wall_scene()
    r, on = render(device, scene, True)
    _, off = render(device, scene, False)
    pool, found = floor_pool(on)
    assert pool.sum() > 1000 and found.sum() >= 0.98 * pool.sum()
    err_on, err_off = tonemapped_error(on), tonemapped_error(off)
    # re-shaded: the reference's colour to half precision and the pixel footprint
    assert (err_on[found] > 0.1).mean() <= 0.005 and err_on[found].max() < 0.05
    # the camera's colour misses the reflected highlight (the scene tests what it claims)
    assert err_off[found].max() > 0.3 and (err_off[found] > 0.1).mean() > 0.01
    for im in (on, off):
        assert all(np.isfinite(im[k]).all() for k in ("beauty", "ssr", "direct", "ref"))
    # the ports: the lighting pass splits and packs (its diffuse part goes into ssr_color, not
    # an image of its own), f0 is shipped, no mask without shadows
    assert [p.name for p in r.passes["lighting"].outputs] == [
        "direct", "reflect_weight", "ssr_depth", "ssr_normal", "ssr_material", "ssr_color", "ssr_f0"]
    r_separate, _ = render(device, wall_scene(16, 8), True, fuse_pack=False)
    assert [p.name for p in r_separate.passes["lighting"].outputs] == ["direct", "reflect_weight", "diffuse"]
    assert "ssr_f0" in [p.name for p in r.passes["ssr"].inputs]
    assert "light_mask" not in [p.name for p in r.passes["ssr"].inputs]


def test_reshaded_colour_is_diffuse_plus_the_numpy_specular_at_the_analytic_hit(device):
    """At every found floor pixel: SSR rgb = diffuse(hit pixel) + F D V (n.l) E at the point
    where the mirror ray meets the wall plane, viewed along the ray (numpy, float64). Tolerance:
    half precision of the output (1e-3 relative) and the hit point's refinement (the kernel's
    point is the ray's at its refined t, within millimetres of the plane; the highlight of
    roughness 0.15 changes by well under 1 % over a millimetre)."""
    scene = wall_scene()
    r, im = render(device, scene, True, fuse_pack=False)  # the pack as its own pass reads diffuse
    _, found = floor_pool(im)
    stage = r.stage
    diffuse = np.empty((3, scene.camera.height, scene.camera.width), np.float32)
    cl.enqueue_copy(stage.queue, diffuse, stage.images["diffuse"])
    stage.queue.finish()
    ys, xs = np.nonzero(found)
    hx, hy = im["ssr_hit_px"][0][ys, xs].astype(int), im["ssr_hit_px"][1][ys, xs].astype(int)
    on_wall = np.abs(im["normal"][2][hy, hx]) > 0.99
    assert on_wall.mean() > 0.95
    ys, xs, hx, hy = ys[on_wall], xs[on_wall], hx[on_wall], hy[on_wall]
    eye = np.asarray(scene.camera.position, np.float64)
    p = im["P"][:, ys, xs].T.astype(np.float64) if "P" in im else im["position"][:, ys, xs].T.astype(np.float64)
    v = p - eye
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    d = v * np.array([1.0, -1.0, 1.0])  # reflected about the floor's +Y normal
    t = (WALL_Z - p[:, 2]) / d[:, 2]
    hit = p + t[:, None] * d
    spec = ref.shade(hit, (0.0, 0.0, 1.0), -d, WALL_BASE, WALL_ROUGH, 1.0, 0.0, scene.lights, (0, 0, 0))
    expect = diffuse[:, hy, hx].T.astype(np.float64) + spec
    got = im["ssr"][:3, ys, xs].T.astype(np.float64)
    close = np.isclose(got, expect, rtol=5e-3, atol=2e-3).all(axis=1)
    assert close.mean() > 0.97, (close.mean(), np.abs(got - expect).max())
    assert spec.max() > 5 * diffuse[:, hy, hx].max()  # the highlight is in what is checked


@pytest.mark.parametrize("shadows", [True, False])
def test_shadow_mask_keeps_shadowed_highlights_dark(device, shadows):
    """A card shadows part of the wall: the lighting pass's mask carries the shadow to the SSR
    device, so the reflection of the shadowed wall has no highlight there, as in the
    reference; without shadow rays the mask port is left out."""
    scene = wall_scene(shadows=shadows, blocker=True)
    r, im = render(device, scene, True)
    _, found = floor_pool(im)
    err = tonemapped_error(im)
    assert (err[found] > 0.1).mean() <= 0.01
    names = [p.name for p in r.passes["ssr"].inputs]
    assert ("light_mask" in names) == shadows
    if shadows:
        mask = np.empty((scene.camera.height, scene.camera.width), np.uint32)
        cl.enqueue_copy(r.stage.queue, mask, r.stage.images["light_mask"])
        r.stage.queue.finish()
        wall = np.abs(im["normal"][2]) > 0.99
        assert ((mask & 1) == 0)[wall].any() and ((mask & 1) == 1)[wall].any()


@pytest.mark.parametrize("method", ["hiz", "linear"])
def test_lanes_reshade_matches_the_scalar_kernel_bit_for_bit(device, method):
    """On CPU devices the vector kernels re-shade their hits 8 at once (-DSHADE_LANES=8,
    ssr_reshade8); the scalar kernel shades one hit at a time. Both give the same bits, with
    the shadow mask and the cone on (the wall's highlight half in shadow of the card)."""
    from ssr_cl.passes.base import allocate
    from ssr_cl.passes.ssr import SsrPass

    if not device.queue.device.type & cl.device_type.CPU:
        pytest.skip("the lanes build is the CPU devices'")
    r, _ = render(device, wall_scene(shadows=True, blocker=True), True)
    prod = r.passes["ssr"]
    assert prod.reshade and prod.light_mask and prod.cone
    stage = r.stage
    outs = {}
    for lanes in (8, 1):
        p = SsrPass(method, prod.params, debug=True, lanes=lanes, cone=True,
                    reshade_lights=prod._lights.table, light_mask=True)
        images = {**stage.images, **allocate(stage.device.context, list(p.outputs), stage.ctx.width,
                                             stage.ctx.height)}
        if p.entry.pyramid:
            stage.passes["hiz"].run(stage.ctx, images).wait()
        p.run(stage.ctx, images).wait()
        outs[lanes] = {o.name: o.empty(stage.ctx.width, stage.ctx.height) for o in p.outputs}
        for name, host in outs[lanes].items():
            cl.enqueue_copy(stage.queue, host, images[name])
        stage.queue.finish()
    for name in outs[8]:
        assert np.array_equal(outs[8][name].view(np.uint8), outs[1][name].view(np.uint8)), name
    assert (outs[8]["ssr_status"] == 1).sum() > 200
