"""Glossy reflections: the GGX-sampled reference (``--reference-spp``, kernels/reference.cl)
and the cone-traced SSR colour (``MipsPass`` and ``SSR_CONE`` in kernels/ssr.cl).

Scenes: a floor of roughness ``r`` in front of a wall whose left half is red and right half
green, under a point light; 64x48 pixels.
"""

from __future__ import annotations

import numpy as np
import pyopencl as cl
import pytest

from ssr_cl.graph.images import IMAGES, hiz_levels, pyramid_levels
from ssr_cl.passes.base import PassContext, allocate
from ssr_cl.passes.hiz import TOP_CELLS, MipsPass, color_mips_reference
from ssr_cl.renderer import SingleDeviceRenderer
from ssr_cl.scene import scene_from_dict
from ssr_cl.settings import RenderSettings

W, H = 64, 48
ENV = [0.2, 0.3, 0.4]


def scene(roughness: float, wall: bool = True):
    objects = [{"mesh": "plane", "size": [8.0, 8.0], "material": "floor"}]
    if wall:
        objects += [
            {"mesh": "box", "extents": [2.0, 2.0, 0.1], "translate": [-1.0, 1.0, -1.0], "material": "red"},
            {"mesh": "box", "extents": [2.0, 2.0, 0.1], "translate": [1.0, 1.0, -1.0], "material": "green"},
        ]
    return scene_from_dict({
        "camera": {"position": [0.0, 0.8, 3.0], "look_at": [0.0, 0.4, 0.0], "up": [0.0, 1.0, 0.0],
                   "fov_y": 50.0, "near": 0.05, "far": 50.0, "width": W, "height": H},
        "environment": {"color": ENV},
        "lights": [{"type": "point", "position": [0.0, 2.5, 2.0], "intensity": 10.0}],
        "materials": [
            {"name": "floor", "base_color": [0.9, 0.9, 0.9], "roughness": roughness, "metalness": 1.0},
            {"name": "red", "base_color": [0.9, 0.1, 0.1], "roughness": 0.9},
            {"name": "green", "base_color": [0.1, 0.9, 0.1], "roughness": 0.9},
        ],
        "objects": objects,
    }, f"glossy {roughness}")


def render(device, sc, **settings):
    return SingleDeviceRenderer(device, sc, RenderSettings(**settings)).render().images


def test_glossy_reference_under_a_uniform_sky_is_the_sky(device):
    """Every GGX sample of a floor with nothing above it sees the environment: the weighted
    mean is the environment exactly, at any roughness, and nothing is visible on screen."""
    for r in (0.05, 0.3, 0.55):
        ref = render(device, scene(r, wall=False), reference=True, reference_spp=16)["ref"]
        floor = ref[3] == 0  # everything here
        assert floor.all()
        geo = np.isfinite(render(device, scene(r, wall=False))["depth"])
        want = np.broadcast_to(np.asarray(ENV, np.float32)[:, None], (3, int(geo.sum())))
        np.testing.assert_allclose(ref[:3][:, geo], want, rtol=1e-6)


def test_glossy_reference_blurs_with_roughness_and_is_deterministic(device):
    """The red/green edge of the wall seen in the floor: sharp for the mirror ray (spp 1, or a
    smooth floor), wider as roughness grows; the same spp gives the same image."""
    widths = []
    for r in (0.0, 0.2, 0.45):
        img = render(device, scene(r), reference=True, reference_spp=64)
        ref, depth = img["ref"], img["depth"]
        again = render(device, scene(r), reference=True, reference_spp=64)["ref"]
        np.testing.assert_array_equal(ref, again)
        rows = [y for y in range(H) if (ref[3, y] > 0.5).sum() > W // 2 and np.isfinite(depth[y]).all()]
        assert rows, "the wall's reflection is on screen"
        redness = ref[0] / np.maximum(ref[0] + ref[1], 1e-6)  # ~0.9 red .. ~0.1 green
        centre = slice(W // 2 - 12, W // 2 + 12)  # around the edge, away from the wall's ends
        mixed = [(np.abs(redness[y, centre] - 0.5) < 0.3).sum() for y in rows]
        widths.append(float(np.median(mixed)))
    assert widths[0] <= 2 and widths[0] < widths[1] < widths[2], widths


def test_reference_spp_is_validated():
    from ssr_cl.errors import UsageError

    for bad in (0, 1025, 2.5):
        with pytest.raises(UsageError, match="--reference-spp"):
            RenderSettings(reference=True, reference_spp=bad)


@pytest.mark.parametrize("top_cells", [0, TOP_CELLS], ids=["a-launch-a-level", "top-levels-at-once"])
@pytest.mark.parametrize("lanes", [1, 8], ids=["mips_level1", "mips_level1_8"])
@pytest.mark.parametrize("size", [(17, 5), (32, 24), (3, 1), (1, 3), (1, 1), (300, 130)])
def test_color_pyramid_matches_numpy(cl_env, size, lanes, top_cells):
    """Every stored level (1 and up: level 0 is ssr_color itself), odd sizes, single rows and
    columns and a 1 x 1 image (nothing stored) included, with Inf and NaN texels; the levels a
    launch each and the top ones in one launch (300 x 130: level 2 of 75 x 33 cells in a launch
    of its own, the rest at once)."""
    w, h = size
    rng = np.random.default_rng(3)
    col = rng.normal(0.5, 0.4, (3, h, w)).astype(np.float16)
    col.reshape(3, -1)[0, 0] = np.inf
    col.reshape(3, -1)[1, -1] = np.nan
    col.reshape(3, -1)[2, (w * h) // 2] = -np.inf
    flat = _color_pyramid(cl_env, col, lanes, top_cells)
    stored = pyramid_levels(w, h, 1)
    got = [np.moveaxis(flat.reshape(-1, 3)[o:o + a * b].reshape(b, a, 3), -1, 0) for a, b, o in stored]
    ref = color_mips_reference(col)
    assert len(got) == len(ref) - 1 == len(hiz_levels(w, h)) - 1
    for g, r in zip(got, ref[1:]):
        np.testing.assert_allclose(g, r, rtol=1e-5, atol=1e-3)  # float32 sums of 65504s
    if size == (1, 1):
        assert flat.size == 3  # the port's one placeholder cell
    else:  # both level-1 kernels and the reductions after them agree bit for bit, also on
        # magnitudes over 29 octaves (where a float32 sum of four depends on its order)
        np.testing.assert_array_equal(flat, _color_pyramid(cl_env, col, 9 - lanes, TOP_CELLS - top_cells))
        wide = (rng.choice([-1.0, 1.0], col.shape) * 2.0 ** rng.uniform(-14, 15, col.shape)).astype(np.float16)
        np.testing.assert_array_equal(_color_pyramid(cl_env, wide, lanes, top_cells),
                                      _color_pyramid(cl_env, wide, 9 - lanes, TOP_CELLS - top_cells))


def _color_pyramid(env, col, lanes, top_cells=TOP_CELLS):
    h, w = col.shape[1:]
    p = MipsPass(lanes, top_cells)
    ctx = PassContext(env.queue, env.programs, w, h, None)
    images = allocate(env.context, p.inputs + p.outputs, w, h)
    cl.enqueue_copy(env.queue, images["ssr_color"], col)
    p.run(ctx, images).wait()
    flat = IMAGES["ssr_color_mips"].empty(w, h)
    cl.enqueue_copy(env.queue, flat, images["ssr_color_mips"])
    return flat


def test_cone_tracing_changes_only_glossy_pixels_and_moves_them_to_the_glossy_reference(device):
    """A mirror floor renders the same bit for bit with the cone on (its cone is under a
    pixel). A glossy floor's reflection of the red/green edge is spread (its steepest step
    between neighbours is lower) and comes closer to the GGX reference (tone-mapped RMSE over
    the pixels both see), while the march itself, and so the confidence, is unchanged."""
    from ssr_cl.sweep import tonemap

    ref = render(device, scene(0.35), reference=True, reference_spp=64)["ref"]
    for method in ("hiz", "linear"):
        mirror_on = render(device, scene(0.0), ssr_method=method, cone=True)["ssr"]
        mirror_off = render(device, scene(0.0), ssr_method=method, cone=False)["ssr"]
        np.testing.assert_array_equal(mirror_on, mirror_off)
        assert "mips" in SingleDeviceRenderer(device, scene(0.35), RenderSettings(ssr_method=method)).plan.passes
        a = render(device, scene(0.35), ssr_method=method, cone=True)["ssr"].astype(np.float64)
        b = render(device, scene(0.35), ssr_method=method, cone=False)["ssr"].astype(np.float64)
        both = (a[3] > 0) & (b[3] > 0) & (ref[3] > 0.5)
        assert both.sum() > 300
        np.testing.assert_array_equal(a[3], b[3])  # the march is the same: only colours change
        pair = both[:, 1:] & both[:, :-1]
        step = lambda c: np.percentile(np.abs(np.diff(c[:3], axis=2))[:, pair], 99.5)
        assert step(a) < 0.7 * step(b), (step(a), step(b))
        err = lambda c: np.sqrt(np.mean((tonemap(c[:3]) - tonemap(ref[:3]))[:, both] ** 2))
        assert err(a) < 0.9 * err(b), (err(a), err(b))
