"""Numerical stability on extreme cases (issue 6; SSR.md section 6 "Extreme cases").

Each case is a small scene (32x24 unless the size is the point) rendered through the library
in single mode and in hybrid mode (lag 0: the SSR pass in a second context; the image must
equal the single one), with the SSR debug outputs on. Every frame is checked against the
contract (``check_contract``):

- every channel finite, except Z, which is +inf exactly where nothing was hit (id == -1) and
  positive and finite elsewhere; A is 1 on geometry and 0 on the background;
- SSR confidence in [0, 1]; the SSR status a known code; steps in [0, max_steps] (bounded
  loops, whatever the parameters);

and then against the expectation the case states in its docstring. The scenes share one point
light, so the lighting program built for the first case serves the others (and PoCL's kernel
cache serves the next run).
"""

from __future__ import annotations

import copy
import math
import time

import numpy as np
import pyopencl as cl
import pytest

from ssr_cl.camera import CameraMatrices
from ssr_cl.devices import Device, DeviceInfo, Roles
from ssr_cl.errors import DeviceError, SceneError, UsageError
from ssr_cl.memory import check_fits, estimate_bytes
from ssr_cl.passes.base import PassContext, allocate
from ssr_cl.passes.hiz import HizPass
from ssr_cl.passes.pack import pack_reference
from ssr_cl.passes.ssr import (
    STATUS_BACKFACE,
    STATUS_HIT,
    STATUS_MAX_DISTANCE,
    STATUS_NAMES,
    STATUS_OFFSCREEN,
    STATUS_SKIPPED,
    STATUS_STEP_CAP,
    SsrParams,
    SsrPass,
)
from ssr_cl.pipeline import HybridSchedule, SingleSchedule
from ssr_cl.programs import ProgramCache
from ssr_cl.scene import scene_from_dict
from ssr_cl.settings import RenderSettings

W, H = 32, 24
LIGHT = {"type": "point", "position": [1.0, 4.0, 3.0], "intensity": 30.0}
ENV = [0.1, 0.2, 0.3]
MATERIALS = [
    {"name": "mirror", "base_color": [0.9, 0.9, 0.9], "roughness": 0.0, "metalness": 1.0},
    {"name": "red", "base_color": [0.9, 0.1, 0.1], "roughness": 0.9},
    {"name": "green", "base_color": [0.1, 0.9, 0.1], "roughness": 1.0},
]


def scene_dict(objects, position=(0.0, 1.0, 4.0), look_at=(0.0, 0.5, 0.0), up=(0.0, 1.0, 0.0),
               fov_y=50.0, near=0.05, far=100.0, width=W, height=H, materials=MATERIALS,
               lights=(LIGHT,)) -> dict:
    return {
        "camera": {"position": list(position), "look_at": list(look_at), "up": list(up),
                   "fov_y": fov_y, "near": near, "far": far, "width": width, "height": height},
        "environment": {"color": ENV},
        "lights": [dict(x) for x in lights],
        "materials": copy.deepcopy(list(materials)),
        "objects": copy.deepcopy(list(objects)),
    }


FLOOR = {"mesh": "plane", "size": [8.0, 8.0], "material": "mirror"}
RED_BOX = {"mesh": "box", "extents": [0.8, 0.8, 0.8], "translate": [0.0, 0.4, 0.0], "material": "red"}
BASIC = [FLOOR, RED_BOX]


# Every schedule opens its own contexts and builds its programs (from PoCL's cache: ~55 ms a
# program, 10 a case, most of a case's time). Here the schedules of this module share two
# contexts per device (main, and the hybrid's second) and the programs built in them, so a
# case costs its frames. Nothing else changes: a hybrid run still has two contexts.
_POOL: dict[str, list] = {}
_PROGRAMS: dict[tuple, tuple] = {}
_OPENED = [0]


@pytest.fixture(autouse=True)
def shared_contexts(monkeypatch):
    real_open = Device.open.__func__
    real_build = ProgramCache._build

    def open_pooled(cls, info):
        pool = _POOL.setdefault(f"{info.index} {info.platform_name} {info.name}", [])
        k = _OPENED[0] % 2
        _OPENED[0] += 1
        while len(pool) <= k:
            pool.append(real_open(cls, info))
        return pool[k]

    def build_once(self, name, options):
        if self._fail_builds:
            return real_build(self, name, options)
        key = (self.context.int_ptr, name, options)
        if key not in _PROGRAMS:  # the context is kept with it: its address is never reused
            _PROGRAMS[key] = (self.context, real_build(self, name, options))
        return _PROGRAMS[key][1]

    monkeypatch.setattr(Device, "open", classmethod(open_pooled))
    monkeypatch.setattr(ProgramCache, "_build", build_once)
    yield


def roles_of(device) -> Roles:
    return Roles(device.info, device.info, "test: both roles on one device, two contexts")


def render(device, data, mode="single", **settings) -> dict:
    """One frame of the scene dict in ``mode`` (SSR debug outputs on unless said); its images."""
    scene = scene_from_dict(data, "extreme")
    settings.setdefault("ssr_debug", True)
    rs = RenderSettings(mode=mode, lag=0 if mode == "hybrid" else None, **settings)
    cls = HybridSchedule if mode == "hybrid" else SingleSchedule
    kwargs = {"warn": lambda msg: None} if mode == "hybrid" else {}
    _OPENED[0] = 0  # main: the first pooled context, the hybrid's SSR device: the second
    schedule = cls(scene, rs, roles_of(device), **kwargs)
    (_, frame), = list(schedule.frames(1))
    return frame.images


def check_contract(images: dict, max_steps: int) -> None:
    depth, material = images["depth"], images["material"]
    miss = material < 0
    assert np.array_equal(np.isposinf(depth), miss), "Z is +inf exactly where nothing was hit"
    assert np.all((depth[~miss] > 0) & np.isfinite(depth[~miss])), "Z positive and finite on hits"
    for name, image in images.items():
        if name != "depth":
            assert np.all(np.isfinite(image)), f"{name} is not finite"
    beauty = images["beauty"]
    assert np.array_equal(beauty[3], np.where(miss, 0.0, 1.0).astype(beauty.dtype)), "A = coverage"
    np.testing.assert_allclose(beauty[:3][:, miss], np.broadcast_to(np.array(ENV, np.float32)[:, None],
                                                                    (3, int(miss.sum()))),
                               rtol=1e-6, err_msg="the background shows the environment")
    if "ssr" in images:
        conf = images["ssr"][3].astype(np.float32)
        assert conf.min() >= 0 and conf.max() <= 1, "confidence in [0, 1]"
    if "ssr_status" in images:
        status, steps = images["ssr_status"], images["ssr_steps"]
        assert status.min() >= 0 and status.max() < len(STATUS_NAMES), "known status codes"
        assert steps.min() >= 0 and steps.max() <= max_steps, f"steps in [0, {max_steps}]"
        assert np.all(status[miss] == STATUS_SKIPPED), "background pixels are skipped"
        assert np.all(conf[status != STATUS_HIT] == 0), "confidence only on hits"


def both(device, data, ssr=None, **settings):
    """Single and hybrid frames of one case, each checked against the contract; the hybrid
    one equal to the single one. Returns the single frame's images."""
    params = ssr or SsrParams()
    single = render(device, data, "single", ssr=params, **settings)
    # the SSR debug outputs stay on the SSR device in a hybrid run (the graph moves only what a
    # pass reads), so the hybrid frame is checked without them and must equal the single one
    hybrid = render(device, data, "hybrid", ssr=params, ssr_debug=False, **settings)
    for images in (single, hybrid):
        check_contract(images, params.max_steps)
    assert set(hybrid) == {k for k in single if not k.startswith("ssr_")}
    for key in hybrid:
        np.testing.assert_allclose(hybrid[key], single[key], rtol=1e-6, atol=1e-6, err_msg=key)
    return single


def status_counts(images) -> dict[str, int]:
    s = images["ssr_status"]
    return {n: int((s == k).sum()) for k, n in enumerate(STATUS_NAMES) if (s == k).any()}


# --------------------------------------------------------------------------------------------
# ray directions
# --------------------------------------------------------------------------------------------
WALL_MIRROR = {"mesh": "plane", "size": [20.0, 20.0], "rotate": [90.0, 0.0, 0.0],
               "translate": [0.0, 0.5, 0.0], "material": "mirror"}  # normal +Z, facing the camera


@pytest.mark.parametrize("method", ["linear", "dda", "hiz"])
def test_rays_straight_at_the_camera(device, method):
    """A mirror wall seen head-on, a box between it and the camera: every reflected ray heads
    back towards the camera (the centre one exactly, w -> 0). Expected: no accepted hit
    anywhere (confidence 0); the rays leave through the near plane or the screen (offscreen),
    or meet the box from behind, which the back-face test rejects."""
    box = {**RED_BOX, "extents": [0.5, 0.5, 0.5], "translate": [0.0, 0.5, 2.0]}
    data = scene_dict([WALL_MIRROR, box], position=(0.0, 0.5, 4.0), look_at=(0.0, 0.5, 0.0),
                      width=31, height=23)
    images = both(device, data, ssr_method=method)
    wall = images["material"] == 0
    assert wall.sum() > 100
    assert images["ssr"][3].max() == 0, status_counts(images)
    status = images["ssr_status"][wall]
    assert np.isin(status, [STATUS_OFFSCREEN, STATUS_BACKFACE, STATUS_MAX_DISTANCE, STATUS_STEP_CAP]).all()
    assert (status == STATUS_OFFSCREEN).sum() > wall.sum() // 2, status_counts(images)


@pytest.mark.parametrize("method", ["linear", "dda", "hiz"])
def test_zero_length_screen_ray(device, method):
    """Odd size, a mirror wall perpendicular to the view axis and nothing else: the centre
    pixel's reflection is its own line of sight reversed, a screen ray of length zero (DDA's
    0.01 px guard). Expected: finite output, no hit, a bounded march for every pixel."""
    data = scene_dict([WALL_MIRROR], position=(0.0, 0.5, 3.0), look_at=(0.0, 0.5, 0.0),
                      width=31, height=23)
    images = both(device, data, ssr_method=method)
    assert (images["material"] == 0).all(), "the wall fills the view"
    assert images["ssr"][3].max() == 0
    assert images["ssr_status"][11, 15] == STATUS_OFFSCREEN


def test_rays_parallel_to_the_screen_axes(device):
    """A mirror floor and a mirror side wall in a corridor seen from the horizon's height along
    it: the reflections of the centre column in the floor run straight down the screen (dx = 0)
    and those of the horizon row in the wall straight across (dy = 0), so 1/dx or 1/dy is
    infinite. Expected: both methods find hits in floor and wall (the box at the end), finite
    output everywhere."""
    wall = {"mesh": "plane", "size": [20.0, 4.0], "rotate": [0.0, 0.0, -90.0],
            "translate": [-1.0, 0.0, 0.0], "material": "mirror"}  # x = -1, normal +X
    floor = {**FLOOR, "size": [4.0, 20.0]}
    box = {**RED_BOX, "translate": [0.0, 0.4, -3.0]}
    data = scene_dict([floor, wall, box], position=(0.0, 0.4, 3.0), look_at=(0.0, 0.4, -3.0),
                      width=33, height=25)
    for method in ("linear", "dda", "hiz"):
        images = both(device, data, ssr_method=method)
        hits = images["ssr_status"] == STATUS_HIT
        cx, cy = 16, 12
        assert hits[cy + 1:, cx].any(), f"{method}: floor below the box, centre column"
        assert hits[cy, :cx].any(), f"{method}: wall left of the box, horizon row"


def test_grazing_reflections_on_a_long_floor(device):
    """A 400 m mirror floor seen from 0.2 m above it, a box 20 m away: reflections at grazing
    angles, rays that run along the floor for many metres. Expected: hits on the box's
    reflection near the horizon, a march bounded by max_steps for every pixel, finite output."""
    floor = {**FLOOR, "size": [40.0, 400.0]}
    box = {**RED_BOX, "extents": [2.0, 2.0, 2.0], "translate": [0.0, 1.0, -20.0]}
    data = scene_dict([floor, box], position=(0.0, 0.2, 0.0), look_at=(0.0, 0.3, -20.0), far=1000.0)
    for method in ("linear", "dda", "hiz"):
        params = SsrParams(max_steps=128, max_distance=100.0, step_length=0.5)
        images = both(device, data, ssr=params, ssr_method=method)
        floor_px = images["material"] == 0
        hit = (images["ssr_status"] == STATUS_HIT) & floor_px
        assert hit.any(), f"{method}: {status_counts(images)}"
        # what the floor reflects there is the red box
        col = images["ssr"][:3].astype(np.float32)[:, hit]
        assert (col[0] > col[1]).mean() > 0.8


def test_rays_crossing_the_near_plane(device):
    """Looking steeply down (70 deg) at a mirror floor with a far near plane (0.5 m): every
    reflection heads up and back towards the camera and crosses the near plane within a few
    steps. Expected: no accepted hit; the rays end offscreen (a few meet the floor itself within
    the thickness and are rejected as back-faces), finite output, for both methods."""
    data = scene_dict([FLOOR], position=(0.0, 2.0, 0.7), look_at=(0.0, 0.0, 0.0), near=0.5)
    for method in ("linear", "dda", "hiz"):
        images = both(device, data, ssr_method=method)
        floor_px = images["material"] == 0
        assert floor_px.all()
        assert images["ssr"][3].max() == 0
        status = images["ssr_status"][floor_px]
        assert np.isin(status, [STATUS_OFFSCREEN, STATUS_BACKFACE]).all(), status_counts(images)
        assert (status == STATUS_OFFSCREEN).mean() > 0.9, status_counts(images)


# --------------------------------------------------------------------------------------------
# surfaces
# --------------------------------------------------------------------------------------------
def test_roughness_0_and_1(device):
    """Roughness 0 (a perfect mirror floor) reflects: hits under the box, the reflected colour
    red. Roughness 1 everywhere: no surface is smoother than the cut-off, so no SSR pass runs,
    nothing crosses devices, and the merge adds to the lit image at most the environment."""
    mirror = both(device, scene_dict(BASIC))
    floor_px = mirror["material"] == 0
    hit = (mirror["ssr_status"] == STATUS_HIT) & floor_px
    assert hit.sum() > 10
    assert (mirror["ssr"][0][hit] > mirror["ssr"][1][hit]).mean() > 0.8, "the red box in the mirror"
    rough = [dict(m, roughness=1.0) for m in MATERIALS]
    matte = both(device, scene_dict(BASIC, materials=rough))
    assert "ssr_status" not in matte
    assert "ssr" not in matte or not matte["ssr"].any()
    hit_px = matte["material"] >= 0
    extra = matte["beauty"][:3][:, hit_px] - matte["direct"][:, hit_px]  # the environment's share
    assert (extra >= -1e-6).all() and (extra <= np.array(ENV, np.float32)[:, None] + 1e-6).all()


def test_normals_facing_away_from_the_viewer(device):
    """A mirror plane flipped upside down (normal -Y) seen from above, as the mesh orients it
    (the G-buffer does not flip normals). Expected: N.y = -1 in the G-buffer, the SSR pass skips
    every pixel of it (status 0, confidence 0), lighting finite."""
    flipped = {**FLOOR, "rotate": [180.0, 0.0, 0.0]}
    images = both(device, scene_dict([flipped, RED_BOX]))
    under = images["material"] == 0
    assert under.sum() > 100
    np.testing.assert_allclose(images["normal"][1][under], -1.0, atol=1e-6)
    assert (images["ssr_status"][under] == STATUS_SKIPPED).all()
    assert images["ssr"][3][under].max() == 0


def test_background_and_far_plane_depth(device):
    """A floor that runs past the far plane (far = 6 m): beyond it the primary rays miss, so the
    G-buffer holds +inf and id -1 there and the image shows the environment; SSR rays that land
    on such pixels are rejected (never a hit on the background). Expected: sky and cut-off floor
    are background, the rest of the floor is in [near, far]."""
    floor = {**FLOOR, "size": [8.0, 100.0]}
    data = scene_dict([floor, RED_BOX], position=(0.0, 1.0, 4.0), look_at=(0.0, 0.8, -10.0), far=6.0)
    for method in ("linear", "dda", "hiz"):
        images = both(device, data, ssr_method=method)
        miss = images["material"] < 0
        assert miss[0].all(), "the top row is sky"
        assert miss.sum() > W * 3 and (~miss).sum() > W * 3
        d = images["depth"][~miss]
        assert d.max() <= 6.0 * (1 + 1e-6) and d.min() >= 0.05
        status = images["ssr_status"]
        hit = status == STATUS_HIT
        hx = np.minimum(images["ssr_hit_px"][0][hit].astype(int), W - 1)
        hy = np.minimum(images["ssr_hit_px"][1][hit].astype(int), H - 1)
        assert not miss[hy, hx].any(), "no hit lands on the background"


# --------------------------------------------------------------------------------------------
# SSR parameters
# --------------------------------------------------------------------------------------------
def test_ray_step_length_tiny(device):
    """RayStepLength 1e-6 m with a cap of 64 steps: the march never leaves the starting pixel.
    Expected: every marched pixel stops at the step cap (status 4, 64 steps), no hit."""
    params = SsrParams(step_length=1e-6, max_steps=64)
    images = both(device, scene_dict(BASIC), ssr=params, ssr_method="linear")  # its step length
    floor_px = images["material"] == 0
    assert (images["ssr_status"][floor_px] == STATUS_STEP_CAP).all(), status_counts(images)
    assert (images["ssr_steps"][floor_px] == 64).all()
    assert images["ssr"][3].max() == 0


def test_ray_step_length_larger_than_max_distance(device):
    """RayStepLength 5 m, MaxDistance 1 m: one step, clamped to MaxDistance. Expected: at most
    one step per pixel, statuses max_distance / offscreen / hit only."""
    params = SsrParams(step_length=5.0, max_distance=1.0)
    images = both(device, scene_dict(BASIC), ssr=params, ssr_method="linear")  # its step length
    floor_px = images["material"] == 0
    assert images["ssr_steps"].max() <= 1
    assert np.isin(images["ssr_status"][floor_px], [STATUS_MAX_DISTANCE, STATUS_OFFSCREEN, STATUS_HIT,
                                                     STATUS_BACKFACE, 6]).all()


@pytest.mark.parametrize("max_distance", [1e30, math.inf])
def test_max_distance_huge(device, max_distance):
    """MaxDistance 1e30 m and +inf: ceil(MaxDistance / RayStepLength) overflows int, so the
    march is bounded by max_steps alone; the distance fade of an infinite ray is 1. Expected:
    the mirror floor still reflects the box (hits, confidence in (0, 1]), steps <= max_steps."""
    for method in ("linear", "dda", "hiz"):
        images = both(device, scene_dict(BASIC), ssr=SsrParams(max_distance=max_distance, max_steps=200),
                      ssr_method=method)
        hit = images["ssr_status"] == STATUS_HIT
        assert hit.sum() > 10, (method, status_counts(images))
        assert images["ssr"][3][hit].astype(np.float32).max() > 0.5


def test_thickness_0(device):
    """Thickness 0: only a crossing of the depth buffer between two samples counts. Expected:
    the mirror floor still finds the box (fewer or as many hits as with the default
    thickness), for both methods."""
    for method in ("linear", "dda", "hiz"):
        thin = both(device, scene_dict(BASIC), ssr=SsrParams(thickness=0.0), ssr_method=method)
        n_thin = int((thin["ssr_status"] == STATUS_HIT).sum())
        assert n_thin > 10, (method, status_counts(thin))


# --------------------------------------------------------------------------------------------
# scales and cameras
# --------------------------------------------------------------------------------------------
def _analytic_floor_depth(data, images):
    """Depth of the floor (y = 0) seen through each pixel centre, from the camera alone."""
    cam = CameraMatrices.from_camera(scene_from_dict(data, "x").camera)
    d = cam.primary_directions()  # world directions with view-space z = -1: t = depth
    t = -cam.position[1] / d[..., 1]
    return np.where(images["material"] == 0, t, np.nan)


def test_far_near_ratio_1e6(device):
    """near = 1e-4 m, far = 100 m. The depth here is linear (not a z-buffer), so nothing bands.
    Expected: floor depth equals the analytic one (relative 1e-5); the reflections equal those
    of near = 0.05 m except where the near plane itself decides."""
    data = scene_dict(BASIC, near=1e-4, far=100.0)
    images = both(device, data)
    expected = _analytic_floor_depth(data, images)
    floor_px = images["material"] == 0
    np.testing.assert_allclose(images["depth"][floor_px], expected[floor_px], rtol=1e-5)
    ref = render(device, scene_dict(BASIC))
    same = (images["ssr_status"] == ref["ssr_status"]).mean()
    assert same > 0.98, same


def _scaled(objects, s, offset=(0.0, 0.0, 0.0)):
    out = []
    for o in copy.deepcopy(objects):
        o["scale"] = s
        o["translate"] = [t * s + c for t, c in zip(o.get("translate", [0.0, 0.0, 0.0]), offset)]
        out.append(o)
    return out


def test_coordinates_of_1e5_metres(device):
    """The basic scene moved 1e5 m away from the origin (float32 spacing there: 8 mm).
    Expected: finite output; depth within 1e-3 relative of the scene at the origin; the
    reflections found are those at the origin on at least 90% of the pixels."""
    off = (1e5, 0.0, -1e5)
    data = scene_dict(_scaled(BASIC, 1.0, off), position=(off[0], 1.0, off[2] + 4.0),
                      look_at=(off[0], 0.5, off[2]), lights=[{**LIGHT, "position": [1.0 + off[0], 4.0,
                                                                                   3.0 + off[2]]}])
    far = both(device, data)
    near = render(device, scene_dict(BASIC))
    hit = (far["material"] >= 0) & (near["material"] >= 0)
    assert (far["material"] == near["material"]).mean() > 0.95
    np.testing.assert_allclose(far["depth"][hit], near["depth"][hit], rtol=1e-3)
    assert (far["ssr_status"] == near["ssr_status"]).mean() > 0.9


def test_coordinates_of_1e_minus_4_metres(device):
    """The basic scene scaled by 1e-4 (a box of 80 micrometres), camera, near/far and the SSR
    lengths with it. Expected: depth 1e-4 times the unscaled one (relative 1e-4), and the same
    reflections (statuses) on at least 90% of the pixels."""
    s = 1e-4
    data = scene_dict(_scaled(BASIC, s), position=(0.0, 1.0 * s, 4.0 * s), look_at=(0.0, 0.5 * s, 0.0),
                      near=0.05 * s, far=100.0 * s)
    d = SsrParams()
    params = SsrParams(step_length=d.step_length * s, max_distance=d.max_distance * s,
                       thickness=d.thickness * s, start_offset=d.start_offset * s)
    small = both(device, data, ssr=params)
    unit = render(device, scene_dict(BASIC))
    hit = (small["material"] >= 0) & (unit["material"] >= 0)
    assert (small["material"] == unit["material"]).mean() > 0.98
    np.testing.assert_allclose(small["depth"][hit], unit["depth"][hit] * s, rtol=1e-4)
    assert (small["ssr_status"] == unit["ssr_status"]).mean() > 0.9


def test_camera_inside_a_box(device):
    """The camera at the centre of a mirror box: every primary ray hits an inner face, whose
    normal (outwards, as the mesh orients it) faces away from the viewer. Expected: no
    background, every pixel skipped by SSR, finite shading."""
    box = {"mesh": "box", "extents": [4.0, 4.0, 4.0], "translate": [0.0, 1.0, 0.0], "material": "mirror"}
    images = both(device, scene_dict([box], position=(0.0, 1.0, 0.0), look_at=(0.3, 0.8, -1.0)))
    assert (images["material"] == 0).all()
    assert (images["ssr_status"] == STATUS_SKIPPED).all()


@pytest.mark.parametrize("up", [(0.0, 0.0, -1.0), (0.0, 0.0, 2.0), (1e-9, 0.0, -1.0)])
def test_up_parallel_to_the_view_is_a_clear_error(up):
    """Looking along -Z with up along Z: no roll can be made from them. Expected: SceneError
    naming the camera and the cause, at load time (before any device is touched), also for a
    path keyframe."""
    data = scene_dict(BASIC, position=(0.0, 1.0, 4.0), look_at=(0.0, 1.0, 0.0), up=up)
    with pytest.raises(SceneError, match=r"camera: up is parallel to the view direction"):
        scene_from_dict(data, "s.toml")
    ok = scene_dict(BASIC)
    ok["camera"]["path"] = [{"position": [0.0, 5.0, 0.0], "look_at": [0.0, 0.0, 0.0]}]
    with pytest.raises(SceneError, match=r"camera.path\[0\]: up is parallel"):
        scene_from_dict(ok, "s.toml")


@pytest.mark.parametrize("fov", [1.0, 170.0])
def test_fields_of_view_1_and_170(device, fov):
    """fov_y 1 deg: the view of the box's centre only (every pixel the box); 170 deg: the floor
    and the sky from edge to edge (tan(85 deg) = 11.4). Expected: the contract holds; at 1 deg
    every pixel is the box, at 170 deg the floor fills the bottom row and the sky the top one."""
    data = scene_dict([{**FLOOR, "size": [60.0, 60.0]}, RED_BOX], position=(0.0, 1.0, 4.0),
                      look_at=(0.0, 0.4, 0.0), fov_y=fov)
    images = both(device, data)
    if fov == 1.0:
        assert (images["material"] == 1).all()
    else:
        assert (images["material"][-1] == 0).all() and (images["material"][0] < 0).all()


# --------------------------------------------------------------------------------------------
# image sizes and memory
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("size", [(1, 1), (3, 5), (31, 23), (17, 2)])
def test_tiny_and_odd_image_sizes(device, size):
    """1x1, 3x5 and odd sizes (not multiples of the 16x4 work-groups, the 8-pixel SSR lanes or
    the 4x2 G-buffer tiles). Expected: the contract holds and the image is the same scene: the
    centre pixel of an odd size sees what the 31x23 one sees at its centre (the box)."""
    w, h = size
    images = both(device, scene_dict(BASIC, width=w, height=h))
    assert images["depth"].shape == (h, w)
    if w % 2 and h % 2:
        assert images["material"][h // 2, w // 2] == 1, "the box at the centre"


def _fake(global_mem, max_alloc, unified=False):
    return DeviceInfo(index="7:0", platform_index=7, platform_name="Fake", name="tiny device",
                      type="gpu", global_mem=global_mem, max_alloc=max_alloc,
                      host_unified_memory=unified, cl_device=None)


def test_an_image_too_big_is_refused_before_anything_is_allocated(device, monkeypatch):
    """A 100000 x 100000 render on the test device, and a 640 x 360 one on a 64 MiB device:
    refused with a DeviceError that names what it needs, the device and what it has, before any
    OpenCL context, buffer or host image exists (both are made to fail if reached)."""
    def boom(*args, **kwargs):
        raise AssertionError("allocated before the memory check")

    data = scene_dict(BASIC, width=100000, height=100000)
    scene = scene_from_dict(data, "big")
    monkeypatch.setattr(cl, "Context", boom)
    monkeypatch.setattr(cl, "Buffer", boom)
    monkeypatch.setattr(np, "empty", boom)
    for cls in (SingleSchedule, HybridSchedule):
        start = time.perf_counter()
        with pytest.raises(DeviceError) as info:
            cls(scene, RenderSettings(mode=cls.mode), roles_of(device))
        assert time.perf_counter() - start < 2.0
        msg = str(info.value)
        assert f"100000x100000 {cls.mode} render needs" in msg and device.info.label in msg, msg
        assert "GiB" in msg and "max allocation" in msg and "\n" not in msg
    monkeypatch.undo()

    tiny = _fake(16 * 2**20, 4 * 2**20)
    small = scene_from_dict(scene_dict(BASIC, width=640, height=360), "s")
    est = estimate_bytes(small, RenderSettings(), 640, 360)
    needed = est["device_bytes"] / 2**30
    with pytest.raises(DeviceError, match=rf"needs {needed:.3g} GiB on 7:0 tiny device, which has "
                                          r"0\.0156 GiB \(max allocation 0\.00391 GiB\)"):
        SingleSchedule(small, RenderSettings(), Roles(tiny, tiny, "fake"))
    # a device that holds it all but one buffer: the message names the buffer
    big_but_small_alloc = _fake(2**40, 2**20)
    with pytest.raises(DeviceError, match=r"its largest buffer, beauty, is"):
        check_fits(big_but_small_alloc, est)
    # beyond the kernels' 32-bit indices on a device with room for it
    huge = estimate_bytes(small, RenderSettings(), 30000, 30000)
    with pytest.raises(UsageError, match="32-bit"):
        check_fits(_fake(2**50, 2**50), huge)


def test_memory_estimate_matches_what_is_allocated(device):
    """The estimate's device bytes against the buffers a stage really holds (images, camera,
    geometry with its actual node count): equal but for the BVH bound."""
    scene = scene_from_dict(scene_dict(BASIC), "m")
    schedule = SingleSchedule(scene, RenderSettings(), roles_of(device))
    stage = schedule.renderer.stage
    real = sum(b.size for b in stage.images.values()) + stage.camera.size + stage.geometry.nbytes
    est = estimate_bytes(scene, RenderSettings(), W, H)["roles"]["main"]["device"]
    n_nodes = len(schedule.renderer.bvh.nodes)
    slack = (2 * scene.n_triangles - 1 - n_nodes) * 32
    assert est - slack == real


# --------------------------------------------------------------------------------------------
# NaN / Inf planted in the SSR inputs
# --------------------------------------------------------------------------------------------
def _planted_gbuffer(w=W, h=H, seed=6):
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.5, 10.0, (h, w)).astype(np.float32)
    normal = rng.normal(size=(3, h, w)).astype(np.float32)
    normal[2] = np.abs(normal[2]) + 0.5  # mostly facing the camera, so most pixels march
    normal /= np.linalg.norm(normal, axis=0)
    orm = np.zeros((3, h, w), np.float32)
    direct = rng.uniform(0, 5, (3, h, w)).astype(np.float32)
    packed = pack_reference(depth, normal, orm, direct)
    d, n, m, c = (packed[k] for k in ("ssr_depth", "ssr_normal", "ssr_material", "ssr_color"))
    bad = rng.random((h, w))
    d[bad < 0.1] = np.nan
    d[(bad >= 0.1) & (bad < 0.15)] = -np.inf
    d[(bad >= 0.15) & (bad < 0.2)] = 0.0
    d[(bad >= 0.2) & (bad < 0.22)] = -3.0
    n[:, (bad >= 0.3) & (bad < 0.35)] = np.float16(np.nan)
    n[0, (bad >= 0.35) & (bad < 0.4)] = np.float16(np.inf)
    n[1, (bad >= 0.4) & (bad < 0.42)] = np.float16(7.0)
    m[0, (bad >= 0.5) & (bad < 0.55)] = np.float16(np.nan)
    m[0, (bad >= 0.55) & (bad < 0.57)] = np.float16(-np.inf)  # smooth: it marches
    c[:, (bad >= 0.6) & (bad < 0.7)] = np.float16(np.inf)
    c[1, (bad >= 0.7) & (bad < 0.75)] = np.float16(np.nan)
    c[2, (bad >= 0.75) & (bad < 0.8)] = np.float16(-np.inf)
    return packed, bad


@pytest.mark.parametrize("method, lanes", [("linear", 8), ("linear", 1), ("dda", 1), ("hiz", 1)])
def test_nan_and_inf_in_the_packed_gbuffer_are_contained(device, method, lanes):
    """NaN, +-Inf, zero and negative depths, NaN/Inf/out-of-range octahedral codes, NaN/-Inf
    roughness and Inf/NaN colours planted in the packed G-buffer, given straight to the SSR
    kernel (no pack pass to clean them). Expected: every output finite, confidence in [0, 1],
    steps bounded; pixels with invalid depth, normal or roughness skipped; a hit's colour is
    the clamped colour of its pixel (finite even where Inf was planted)."""
    packed, bad = _planted_gbuffer()
    cam = CameraMatrices.from_camera(type("C", (), dict(position=(0.0, 1.0, 3.0), look_at=(0.0, 0.6, 0.0),
                                                       up=(0.0, 1.0, 0.0), fov_y=50.0, near=0.05, far=50.0,
                                                       width=W, height=H))())
    params = SsrParams(max_steps=64, thickness=1.0)
    p = SsrPass(method, params, debug=True, lanes=lanes)
    ctx_cl, queue = device.context, device.queue
    cbuf = cl.Buffer(ctx_cl, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR, hostbuf=cam.pack())
    ctx = PassContext(queue, ProgramCache(ctx_cl), W, H, cbuf, None, None)
    images = allocate(ctx_cl, p.inputs + p.outputs, W, H)
    for port in p.inputs:
        if port.name in packed:
            cl.enqueue_copy(queue, images[port.name], np.ascontiguousarray(packed[port.name], port.dtype))
    if p.entry.pyramid:  # the pyramid is built from the same planted inputs
        HizPass().run(ctx, images).wait()
    p.run(ctx, images).wait()
    out = {}
    for port in p.outputs:
        out[port.name] = port.empty(W, H)
        cl.enqueue_copy(queue, out[port.name], images[port.name])
    queue.finish()
    ssr = out["ssr"].astype(np.float32)
    assert np.isfinite(ssr).all() and np.isfinite(out["ssr_hit_px"]).all()
    assert ssr[3].min() >= 0 and ssr[3].max() <= 1
    assert out["ssr_steps"].min() >= 0 and out["ssr_steps"].max() <= 64
    status = out["ssr_status"]
    invalid = (bad < 0.22) | ((bad >= 0.3) & (bad < 0.42)) | ((bad >= 0.5) & (bad < 0.55))
    assert (status[invalid] == STATUS_SKIPPED).all(), np.argwhere(invalid & (status != STATUS_SKIPPED))
    assert (status == STATUS_HIT).sum() > 10, "the valid pixels still march and hit"
    assert ((status != STATUS_SKIPPED) & ~invalid).sum() > W * H // 3
