"""The SSR pass (kernels/ssr.cl, ssr_cl/passes/ssr.py): both marches against the numpy
reference ssr_cl.ssr_reference on hand-made analytic G-buffers, against the analytic reflection
off a mirror floor, and for robustness (garbage and NaN/Inf inputs, extreme parameters, rays
straight at the camera, step cap, roughness cut-off, parameter validation).

The G-buffers are traced analytically in numpy (planes and boxes, one ray per pixel centre
through ``CameraMatrices.primary_directions``) and packed with ``pack_reference`` (the pack
kernel has its own tests in test_pack.py), so the SSR checks do not depend on other kernels.
Images are 32x24: one reference march is ~0.2 s of Python.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from types import SimpleNamespace

import numpy as np
import pyopencl as cl
import pytest

from ssr_cl import ssr_reference
from ssr_cl.camera import CameraMatrices
from ssr_cl.errors import UsageError
from ssr_cl.graph.region import Region
from ssr_cl.passes.base import PassContext, allocate
from ssr_cl.passes.hiz import HizPass
from ssr_cl.passes.pack import pack_reference
from ssr_cl.passes.ssr import (
    STATUS_HIT,
    STATUS_OFFSCREEN,
    STATUS_SKIPPED,
    STATUS_STEP_CAP,
    SsrParams,
    SsrPass,
)

MF = cl.mem_flags
METHODS = ("linear", "dda", "hiz")


# --------------------------------------------------------------------------------------------
# helpers (each test module keeps its own)
# --------------------------------------------------------------------------------------------
def make_camera(position=(0.0, 1.0, 3.0), look_at=(0.0, 0.6, 0.0), fov_y=50.0, width=32,
                height=24, near=0.05, far=50.0) -> CameraMatrices:
    cam = SimpleNamespace(position=position, look_at=look_at, up=(0.0, 1.0, 0.0), fov_y=fov_y,
                          near=near, far=far, width=width, height=height)
    return CameraMatrices.from_camera(cam)


def run_ssr(env, cam: CameraMatrices, packed, method="linear", params=None, settings=None, lanes=8,
            bundles=None, wide_march=None, segments=None, count=None):
    """Run SsrPass(debug=True) on numpy inputs (after the HizPass for a method that marches
    through the depth pyramid); returns its outputs as numpy arrays. ``bundles``: the 8-pixel
    segments a work-item of the vector kernel, ``wide_march``: two of them as one 16-lane march,
    instead of the device's choice. ``segments``: march compacted (``compact=True``) over this
    segment list (int32, from the start of the list's room), the record saying ``count`` of
    them (default all)."""
    compact = segments is not None
    p = SsrPass(method, params, debug=True, lanes=lanes, bundles=bundles, wide_march=wide_march, compact=compact)
    W, H = cam.width, cam.height
    cbuf = cl.Buffer(env.context, MF.READ_ONLY | MF.COPY_HOST_PTR, hostbuf=cam.pack())
    ctx = PassContext(env.queue, env.programs, W, H, cbuf, None, settings)
    images = allocate(env.context, p.inputs + p.outputs, W, H)
    if compact:
        ctx.records["ssr_region"] = Region(len(segments) if count is None else count, (0, H), (0, H))
        room = np.zeros(H * -(-W // 8), np.int32)
        room[:len(segments)] = segments
        packed = dict(packed, ssr_segments=room)
    for port in p.inputs:
        if port.name in packed:
            cl.enqueue_copy(env.queue, images[port.name], np.ascontiguousarray(packed[port.name], port.dtype))
    if p.entry.pyramid:
        HizPass().run(ctx, images).wait()
    p.run(ctx, images).wait()
    out = {}
    for port in p.outputs:
        out[port.name] = port.empty(W, H)
        cl.enqueue_copy(env.queue, out[port.name], images[port.name])
    return out


# --------------------------------------------------------------------------------------------
# analytic scenes
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Plane:
    point: tuple
    normal: tuple
    roughness: float = 0.0
    color: tuple = (0.8, 0.8, 0.8)


@dataclass(frozen=True)
class Box:
    bmin: tuple
    bmax: tuple
    roughness: float = 0.0
    color: tuple = (0.2, 0.6, 0.9)


def trace_gbuffer(cam: CameraMatrices, objects) -> dict[str, np.ndarray]:
    """The pack pass inputs (planar float32) of a scene of planes and axis-aligned boxes."""
    d = cam.primary_directions().reshape(-1, 3)  # t = view-axis depth
    o = cam.position
    n_px = d.shape[0]
    best = np.full(n_px, np.inf)
    normal, rough, color = np.zeros((n_px, 3)), np.zeros(n_px), np.zeros((n_px, 3))
    rows = np.arange(n_px)
    with np.errstate(divide="ignore", invalid="ignore"):
        for obj in objects:
            if isinstance(obj, Plane):
                nrm = np.asarray(obj.normal, float)
                t = ((np.asarray(obj.point) - o) @ nrm) / (d @ nrm)
                n_hit = np.broadcast_to(nrm, (n_px, 3))
            else:
                lo, hi = (np.asarray(obj.bmin) - o) / d, (np.asarray(obj.bmax) - o) / d
                t0, t1 = np.minimum(lo, hi), np.maximum(lo, hi)
                tn, tf = t0.max(axis=1), t1.min(axis=1)
                t = np.where((tn <= tf) & (tn > 0), tn, np.inf)
                axis = t0.argmax(axis=1)
                n_hit = np.zeros((n_px, 3))
                n_hit[rows, axis] = -np.sign(d[rows, axis])
            t = np.where((t >= cam.near) & (t <= cam.far), t, np.inf)
            closer = t < best
            best = np.where(closer, t, best)
            normal[closer], rough[closer] = n_hit[closer], obj.roughness
            p = o + d[closer] * t[closer, None]
            checker = np.floor(2 * p).sum(axis=1) % 2  # a pattern, so that wrong hits show
            color[closer] = np.asarray(obj.color) * (0.5 + 0.5 * checker[:, None])
    hit = np.isfinite(best)
    normal[~hit], color[~hit] = 0.0, 0.0
    H, W = cam.height, cam.width
    orm = np.stack([np.ones(n_px), rough, np.ones(n_px)]) * hit
    planar = lambda a: np.ascontiguousarray(a.T.reshape(-1, H, W), dtype=np.float32)
    return {"depth": best.reshape(H, W).astype(np.float32), "normal": planar(normal),
            "orm": np.ascontiguousarray(orm.reshape(3, H, W), dtype=np.float32),
            "direct": planar(color)}


WALL_Z = -1.5


def mirror_room():
    """A mirror floor under a rough back wall, a glossy side wall and a mirror box."""
    return [
        Plane((0, 0, 0), (0, 1, 0), 0.0, (0.9, 0.9, 0.9)),
        Plane((0, 0, WALL_Z), (0, 0, 1), 0.9, (0.9, 0.3, 0.2)),
        Plane((1.6, 0, 0), (-1, 0, 0), 0.1, (0.2, 0.9, 0.3)),
        Box((-0.7, 0.0, -0.6), (-0.1, 0.5, 0.0), 0.0, (0.2, 0.4, 0.9)),
    ]


def floor_and_wall():
    """The analytic mirror: a mirror floor y = 0 and a rough wall z = WALL_Z facing +Z."""
    return [Plane((0, 0, 0), (0, 1, 0), 0.0, (0.9, 0.9, 0.9)),
            Plane((0, 0, WALL_Z), (0, 0, 1), 0.9, (0.9, 0.3, 0.2))]


@lru_cache(maxsize=None)
def scene(name: str):
    cam = make_camera()
    g = trace_gbuffer(cam, mirror_room() if name == "room" else floor_and_wall())
    return cam, g, pack_reference(**g)


@lru_cache(maxsize=None)
def reference(name: str, method: str, params: SsrParams):
    cam, _, packed = scene(name)
    return ssr_reference.march(cam, **packed, params=params, method=method)


# --------------------------------------------------------------------------------------------
# kernel against the numpy reference
# --------------------------------------------------------------------------------------------
EXTREME_FOR_LANES = [
    SsrParams(max_distance=float("inf"), max_steps=300, thickness=0.0, jitter=1.0),
    SsrParams(step_length=0.5, max_steps=3, refine_steps=16),
]

PARAM_SETS = [
    SsrParams(),
    SsrParams(thickness=0.0, step_length=0.2, refine_steps=8),
    SsrParams(stride=3.0, jitter=0.5, max_steps=64, max_distance=6.0),
    SsrParams(seed=5, self_hit=0.02, thickness_depth=0.05, start_offset=0.01, jitter=1.0),
    SsrParams(jitter=0.0, self_hit=0.0, thickness=0.1, thickness_depth=0.0, start_offset=0.0),
]


@pytest.mark.parametrize("params", PARAM_SETS,
                         ids=["default", "thin-coarse", "stride-jitter", "seed-selfhit", "no-jitter"])
@pytest.mark.parametrize("method", METHODS)
def test_matches_reference(cl_env, method, params):
    cam, _, packed = scene("room")
    if method == "hiz":  # its reference visits pixels, the kernel cells: no common step cap
        params = params.replace(max_steps=4096)
    got = run_ssr(cl_env, cam, packed, method, params)
    ref = reference("room", method, params)
    # The kernel is float32, the reference float64: a sample within rounding of a depth or a
    # pixel boundary may decide differently, so ask for 97 % agreement, not 100 %.
    same = got["ssr_status"] == ref["ssr_status"]
    assert same.mean() >= 0.97, np.bincount((got["ssr_status"] * 7 + ref["ssr_status"]).ravel())
    both = (got["ssr_status"] == STATUS_HIT) & (ref["ssr_status"] == STATUS_HIT)
    assert both.sum() > 200  # the scene has plenty of reflections
    err = np.abs(got["ssr_hit_px"] - ref["ssr_hit_px"]).max(axis=0)[both]
    assert (err <= 1.0).mean() >= 0.97 and err.max() <= 1.0 + 1e-3, err.max()
    # radiance and confidence: colour of the same pixel (half in, half out), and the fades
    # evaluated at hit positions within a pixel of each other
    ssr = got["ssr"].astype(np.float64)
    same_px = both & (np.floor(got["ssr_hit_px"]) == np.floor(ref["ssr_hit_px"])).all(axis=0)
    assert np.abs(ssr[:3] - ref["ssr"][:3])[:, same_px].max() <= 1e-3
    assert np.abs(ssr[3] - ref["ssr"][3])[same_px].max() <= 0.05
    assert (ssr[:, got["ssr_status"] != STATUS_HIT] == 0).all()


@pytest.mark.parametrize("params", PARAM_SETS[:2] + PARAM_SETS[3:4] + EXTREME_FOR_LANES,
                         ids=["default", "thin-coarse", "seed-selfhit", "inf-jitter", "cap3"])
def test_vector_linear_matches_scalar(cl_env, params):
    """ssr_linear8 (float8 over 8 pixels of a row, the default for "linear") gives the results
    of the scalar ssr_linear bit for bit: same operations, lane by lane. 37x23 leaves a partial
    group of lanes at the end of each row."""
    cam = make_camera(width=37, height=23)
    packed = pack_reference(**trace_gbuffer(cam, mirror_room()))
    vec = run_ssr(cl_env, cam, packed, "linear", params, lanes=8)
    one = run_ssr(cl_env, cam, packed, "linear", params, lanes=1)
    for name in vec:
        assert np.array_equal(vec[name], one[name]), name
    assert (vec["ssr_status"] == STATUS_HIT).sum() > 100


@pytest.mark.parametrize("params", PARAM_SETS[:2] + PARAM_SETS[3:4] + EXTREME_FOR_LANES,
                         ids=["default", "thin-coarse", "seed-selfhit", "inf-jitter", "cap3"])
def test_vector_hiz_matches_scalar(cl_env, params):
    """ssr_hiz8 (8 rays of a row a work-item, each on its own pyramid level, the default for
    "hiz" on CPU devices) gives the results of the scalar ssr_hiz bit for bit, on the mirror
    room and on random bits (NaN, Inf, subnormals in every input plane); 37x23 leaves a partial
    group of lanes at the end of each row."""
    cam = make_camera(width=37, height=23)
    packed = pack_reference(**trace_gbuffer(cam, mirror_room()))
    rng = np.random.default_rng(7)
    noisy = {k: v.copy() for k, v in packed.items()}
    for name in ("ssr_normal", "ssr_material", "ssr_color"):
        mask = rng.random(noisy[name].shape) < 0.1
        bits = rng.integers(0, 2**16, noisy[name].shape, dtype=np.uint16).view(np.float16)
        noisy[name][mask] = bits[mask]
    bad = rng.random(noisy["ssr_depth"].shape) < 0.05
    noisy["ssr_depth"][bad] = rng.choice([np.nan, np.inf, -1.0, 0.0, 1e-40], bad.sum())
    for inputs, hits in ((packed, 100), (noisy, 50)):
        vec = run_ssr(cl_env, cam, inputs, "hiz", params, lanes=8)
        one = run_ssr(cl_env, cam, inputs, "hiz", params, lanes=1)
        for name in vec:
            assert np.array_equal(vec[name].view(np.uint8), one[name].view(np.uint8)), name
        assert (vec["ssr_status"] == STATUS_HIT).sum() > (hits if params.max_steps > 3 else 0)


def test_hiz8_two_segments_a_work_item_change_nothing(cl_env):
    """ssr_hiz8 steps two 8-pixel segments a work-item together (-DHIZ_BUNDLES=2, the hiz
    entry's vector_segments), as two marches of 8 lanes or one of 16 (-DHIZ_WIDE_MARCH); one a
    work-item gives the same bits.
    37x23: 5 segments a row, so the last work-item of each row has one segment in the image and
    one past it; on the noisy G-buffer (NaN, Inf, garbage) many work-items have one segment that
    marches and one that does not."""
    cam = make_camera(width=37, height=23)
    packed = pack_reference(**trace_gbuffer(cam, mirror_room()))
    assert SsrPass("hiz").entry.vector_segments == 2
    assert SsrPass("hiz").defines(None)["HIZ_BUNDLES"] == 2  # the kernel's default is 1
    assert "HIZ_BUNDLES" not in SsrPass("hiz", bundles=1).defines(None)
    rng = np.random.default_rng(11)
    noisy = {k: v.copy() for k, v in packed.items()}
    for name in ("ssr_normal", "ssr_material"):
        mask = rng.random(noisy[name].shape) < 0.3
        noisy[name][mask] = rng.integers(0, 2**16, noisy[name].shape, dtype=np.uint16).view(np.float16)[mask]
    bad = rng.random(noisy["ssr_depth"].shape) < 0.1
    noisy["ssr_depth"][bad] = rng.choice([np.nan, np.inf, -1.0, 0.0, 1e-40], bad.sum())
    for inputs, hits in ((packed, 100), (noisy, 30)):
        for params in (PARAM_SETS[0], PARAM_SETS[-1]):
            one = run_ssr(cl_env, cam, inputs, "hiz", params, lanes=8, bundles=1)
            for wide in (False, True):  # two marches of 8 lanes, one of 16
                two = run_ssr(cl_env, cam, inputs, "hiz", params, lanes=8, bundles=2, wide_march=wide)
                for name in two:
                    assert np.array_equal(two[name].view(np.uint8), one[name].view(np.uint8)), (name, wide)
        assert (two["ssr_status"] == STATUS_HIT).sum() > (hits if params.max_steps > 3 else 0)


def test_hiz8_bundles_follow_the_width_of_the_devices_vectors():
    """Two segments a work-item where PoCL reports 16 floats a native vector (AVX-512: 32
    registers hold two bundles' state), one where it reports 8 (AVX2: 16 registers; two
    spill, measured no faster); the scalar kernel and the linear method always one; an
    explicit ``bundles`` wins."""
    cpu = cl.device_type.CPU
    wide, narrow = (SimpleNamespace(type=cpu, native_vector_width_float=n) for n in (16, 8))
    gpu = SimpleNamespace(type=cl.device_type.GPU, native_vector_width_float=16)
    hiz = SsrPass("hiz", lanes="auto")
    assert (hiz.segments_for(wide), hiz.segments_for(narrow), hiz.segments_for(gpu)) == (2, 1, 1)
    assert hiz.defines(None, wide)["HIZ_BUNDLES"] == 2 and "HIZ_BUNDLES" not in hiz.defines(None, narrow)
    assert SsrPass("hiz", lanes="auto", bundles=2).segments_for(narrow) == 2
    assert SsrPass("hiz", lanes="auto", bundles=1).segments_for(wide) == 1
    assert SsrPass("linear", lanes="auto").segments_for(wide) == 1
    assert SsrPass("hiz", bundles=2).variant("linear").bundles is None
    with pytest.raises(UsageError):
        SsrPass("linear", bundles=2)


def test_two_bundles_march_as_16_lanes_on_amd_cpus_only():
    """-DHIZ_WIDE_MARCH (two bundles as one float16 march) where the device steps two bundles and
    is an AMD CPU (measured faster on a Zen 5, slower on an Intel Xeon); never with one bundle;
    an explicit ``wide_march`` wins, and a variant keeps it."""
    cpu = cl.device_type.CPU

    def stand_in(vendor, width=16):
        return SimpleNamespace(type=cpu, native_vector_width_float=width, vendor=vendor)

    amd, intel, amd_narrow = stand_in("AuthenticAMD"), stand_in("GenuineIntel"), stand_in("AuthenticAMD", 8)
    hiz = SsrPass("hiz", lanes="auto")
    assert [hiz.wide_march_for(d) for d in (amd, intel, amd_narrow, None)] == [True, False, False, False]
    assert hiz.defines(None, amd)["HIZ_WIDE_MARCH"] == 1 and "HIZ_WIDE_MARCH" not in hiz.defines(None, intel)
    assert SsrPass("hiz", lanes="auto", wide_march=True).wide_march_for(intel)
    assert not SsrPass("hiz", lanes="auto", wide_march=False).wide_march_for(amd)
    assert not SsrPass("hiz", lanes="auto", bundles=1, wide_march=True).wide_march_for(amd)
    assert SsrPass("hiz", wide_march=False).variant("hiz").wide_march is False
    with pytest.raises(UsageError):
        SsrPass("hiz", wide_march="yes")


def test_vector_linear_matches_scalar_on_garbage(cl_env):
    """The float8 setup (half bits decoded in integer arithmetic, Newton rsqrt) and the half
    writes (colour bits copied, Inf -> 65504, NaN -> 0; confidence rounded to nearest even)
    agree with the scalar kernel on random bits too: NaN, Inf, subnormals in every plane."""
    cam = make_camera(width=37, height=23)
    packed = pack_reference(**trace_gbuffer(cam, mirror_room()))
    rng = np.random.default_rng(99)
    H, W = cam.height, cam.width
    noisy = {k: v.copy() for k, v in packed.items()}
    for name in ("ssr_normal", "ssr_material", "ssr_color"):
        planes = noisy[name]
        mask = rng.random(planes.shape) < 0.2
        bits = rng.integers(0, 2**16, planes.shape, dtype=np.uint16).view(np.float16)
        planes[mask] = bits[mask]
    noisy["ssr_color"][:, ::3] = np.array([np.inf, -np.inf, np.nan], np.float16)[:, None, None]
    bad = rng.random((H, W)) < 0.1
    noisy["ssr_depth"][bad] = rng.choice([np.nan, np.inf, -1.0, 0.0, 1e-40], bad.sum())
    for params in (SsrParams(), SsrParams(jitter=1.0, thickness=0.0, refine_steps=16)):
        vec = run_ssr(cl_env, cam, noisy, "linear", params, lanes=8)
        one = run_ssr(cl_env, cam, noisy, "linear", params, lanes=1)
        for name in vec:
            assert np.array_equal(vec[name].view(np.uint8), one[name].view(np.uint8)), name
        check_outputs_sane(vec, W, H)
        assert (vec["ssr_status"] == STATUS_HIT).sum() > 50


def test_bench_ssr_quick(tmp_path):
    """python -m bench.ssr runs (tiny image) and records what ran it and the gather baseline."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(root), env.get("PYTHONPATH")]))
    out = tmp_path / "ssr.json"
    r = subprocess.run([sys.executable, "-m", "bench.ssr", "--quick", "--width", "64", "--height",
                        "36", "--repeats", "1", "--warmup", "0", "--device", "0:0", "--variant",
                        "linear8", "--json", str(out)], cwd=root, env=env, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    data = json.loads(out.read_text())
    (run,) = data["runs"]
    assert run["device"]["platform_version"]
    v = run["variants"]
    assert set(v) == {"linear8", "gather_probe"}
    assert v["linear8"]["marched_steps"] > 0 and v["linear8"]["gsteps_per_s"] > 0
    assert v["gather_probe"]["marched_steps"] == 64 * 64 * 36


@pytest.mark.parametrize("method", METHODS)
def test_analytic_mirror(cl_env, method):
    """A mirror floor under a wall: the hit pixel is the projection of the point where the
    view ray, reflected off the floor, meets the wall."""
    cam, g, packed = scene("mirror")
    H, W = cam.height, cam.width
    p = cam.position + cam.primary_directions() * g["depth"][..., None]
    floor = np.isfinite(g["depth"]) & (g["normal"][1] > 0.5)
    r = (p - cam.position) * np.array([1.0, -1.0, 1.0])  # reflect off y = 0
    with np.errstate(all="ignore"):
        wall = p + r * ((WALL_Z - p[..., 2]) / r[..., 2])[..., None]
        clip = np.concatenate([wall, np.ones((H, W, 1))], -1) @ cam.world_to_clip.T
        ndc = clip[..., :2] / clip[..., 3:]
    ex, ey = (ndc[..., 0] + 1) * 0.5 * W, (1 - ndc[..., 1]) * 0.5 * H
    # pixels whose reflection lands on the wall, 2 px inside the screen (away from the fades'
    # zero and from rays that leave the screen between two samples)
    check = floor & (r[..., 2] < 0) & (wall[..., 1] > 0) & (ex > 2) & (ex < W - 2) & (ey > 2) & (ey < H - 2)
    assert check.sum() > 200
    for params in (SsrParams(), SsrParams(thickness=0.0)):
        got = run_ssr(cl_env, cam, packed, method, params)
        hit = got["ssr_status"][check] == STATUS_HIT
        assert hit.mean() >= 0.97
        err = np.hypot(got["ssr_hit_px"][0] - ex, got["ssr_hit_px"][1] - ey)[check][hit]
        # depth is looked up at pixel centres (a staircase), so the crossing found lies within
        # about a pixel of the exact one; measured here: <= 0.3 px
        assert err.max() <= 1.0, err.max()
        # radiance is the wall's lit colour at the hit pixel
        hx, hy = got["ssr_hit_px"].astype(int)
        hit_all = got["ssr_status"] == STATUS_HIT
        colour = packed["ssr_color"][:, hy[hit_all], hx[hit_all]]
        assert np.array_equal(got["ssr"][:3][:, hit_all], colour)


# --------------------------------------------------------------------------------------------
# status codes, cut-offs, robustness
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("method", METHODS)
def test_step_cap_is_reported(cl_env, method):
    cam, _, packed = scene("room")
    full = reference("room", method, SsrParams())
    got = run_ssr(cl_env, cam, packed, method, SsrParams(max_steps=1))
    needs_more = full["ssr_steps"] > 1
    assert needs_more.sum() > 200
    # a ray that needs more than one step stops at the cap with status 4, never a hit
    assert (got["ssr_status"][needs_more] == STATUS_STEP_CAP).mean() >= 0.97
    assert (got["ssr_steps"] <= 1).all()


@pytest.mark.parametrize("method", METHODS)
def test_rough_pixels_are_skipped(cl_env, method):
    cam, _, packed = scene("room")
    rough = dict(packed)
    rough["ssr_material"] = packed["ssr_material"].copy()
    rough["ssr_material"][0] = np.float16(0.7)
    got = run_ssr(cl_env, cam, rough, method, SsrParams(roughness_cutoff=0.6))
    assert (got["ssr_status"] == STATUS_SKIPPED).all()
    assert (got["ssr"] == 0).all() and (got["ssr_steps"] == 0).all()
    # 0.5 <= 0.6: marched again; the cut-off also skips the rough back wall of the scene
    rough["ssr_material"][0] = np.float16(0.5)
    got = run_ssr(cl_env, cam, rough, method, SsrParams(roughness_cutoff=0.6))
    assert (got["ssr_status"] == STATUS_HIT).sum() > 300
    got = run_ssr(cl_env, cam, packed, method, SsrParams(roughness_cutoff=0.6))
    wall = packed["ssr_material"][0] == np.float16(0.9)
    assert wall.sum() > 100 and (got["ssr_status"][wall] == STATUS_SKIPPED).all()


def check_outputs_sane(out, W, H):
    ssr = out["ssr"].astype(np.float32)
    assert np.isfinite(ssr).all()
    assert (ssr[3] >= 0).all() and (ssr[3] <= 1).all()
    st = out["ssr_status"]
    assert ((st >= 0) & (st <= 6)).all()
    assert np.isfinite(out["ssr_hit_px"]).all()
    hit = st == STATUS_HIT
    assert (out["ssr_hit_px"][:, ~hit] == -1).all() and (ssr[:, ~hit] == 0).all()
    hx, hy = out["ssr_hit_px"][:, hit]
    assert ((hx >= 0) & (hx < W) & (hy >= 0) & (hy < H)).all()
    assert ((out["ssr_steps"] >= 0) & (out["ssr_steps"] <= 4096)).all()


EXTREME = [
    SsrParams(),
    SsrParams(max_distance=float("inf"), max_steps=300, thickness=0.0),
    SsrParams(step_length=1e-4, max_steps=50),  # RayStepLength -> 0
    SsrParams(step_length=20.0, max_distance=1.0),  # RayStepLength > MaxDistance
    SsrParams(stride=64.0, jitter=1.0, refine_steps=16, edge_fade=0.5, distance_fade=1.0),
    SsrParams(thickness=1e6, start_offset=0.0, edge_fade=0.0, distance_fade=0.0),
]


@pytest.mark.parametrize("method", METHODS)
def test_garbage_inputs_never_give_nan(cl_env, method):
    """Random bits (NaN, Inf, denormals, huge values) in every input, and NaN/Inf planted in a
    valid scene: outputs stay finite and in range, whatever the parameters."""
    cam, _, packed = scene("room")
    W, H = cam.width, cam.height
    rng = np.random.default_rng(1234)
    garbage = {
        "ssr_depth": rng.integers(0, 2**32, (H, W), dtype=np.uint32).view(np.float32),
        "ssr_normal": rng.integers(0, 2**16, (2, H, W), dtype=np.uint16).view(np.float16),
        "ssr_material": rng.integers(0, 2**16, (2, H, W), dtype=np.uint16).view(np.float16),
        "ssr_color": rng.integers(0, 2**16, (3, H, W), dtype=np.uint16).view(np.float16),
    }
    garbage["ssr_material"][0, ::2] = np.float16(0.0)  # let half of the pixels march
    planted = {k: v.copy() for k, v in packed.items()}
    bad = rng.random((H, W)) < 0.15
    planted["ssr_depth"][bad] = rng.choice([np.nan, np.inf, -np.inf, 0.0, -1.0, 1e38], bad.sum())
    for name in ("ssr_normal", "ssr_color"):
        planes = planted[name]
        mask = rng.random(planes.shape) < 0.1
        planes[mask] = rng.choice(np.array([np.nan, np.inf, -np.inf, 2.0], np.float16), mask.sum())
    for inputs in (garbage, planted):
        for params in EXTREME:
            check_outputs_sane(run_ssr(cl_env, cam, inputs, method, params), W, H)


@pytest.mark.parametrize("method", METHODS)
def test_rays_straight_at_the_camera(cl_env, method):
    """A mirror wall facing the camera head-on: the central rays come straight back (w -> 0,
    a zero-length screen ray). They leave through the near plane: status 2, finite output."""
    cam = make_camera(position=(0.0, 0.0, 3.0), look_at=(0.0, 0.0, 0.0), width=31, height=23)
    g = trace_gbuffer(cam, [Plane((0, 0, 0), (0, 0, 1), 0.0)])
    packed = pack_reference(**g)
    for params in (SsrParams(), SsrParams(max_distance=float("inf"), max_steps=4096, thickness=0.0)):
        got = run_ssr(cl_env, cam, packed, method, params)
        check_outputs_sane(got, cam.width, cam.height)
        assert got["ssr_status"][11, 15] == STATUS_OFFSCREEN  # the exact centre pixel
        assert (got["ssr_status"] == STATUS_OFFSCREEN).mean() > 0.9


def test_background_and_sky_gaps(cl_env):
    """Only sky: everything skipped. Rays crossing sky keep marching (no hit on +inf depth)."""
    cam, _, packed = scene("room")
    sky = dict(packed, ssr_depth=np.full_like(packed["ssr_depth"], np.inf))
    got = run_ssr(cl_env, cam, sky, "linear")
    assert (got["ssr_status"] == STATUS_SKIPPED).all()
    got = run_ssr(cl_env, cam, packed, "linear")
    hx, hy = got["ssr_hit_px"][:, got["ssr_status"] == STATUS_HIT].astype(int)
    assert np.isfinite(packed["ssr_depth"][hy, hx]).all()


# --------------------------------------------------------------------------------------------
# the pass object and its parameters
# --------------------------------------------------------------------------------------------
def test_ports_and_defines():
    plain, debug = SsrPass(), SsrPass("dda", debug=True)
    assert [p.name for p in plain.inputs] == ["ssr_depth", "ssr_normal", "ssr_material", "ssr_color"]
    assert [p.name for p in plain.outputs] == ["ssr"]
    assert plain.outputs[0].nbytes(10, 10) == 8 * 100  # 8 bytes a pixel back
    assert [p.name for p in debug.outputs] == ["ssr", "ssr_status", "ssr_hit_px", "ssr_steps"]
    assert plain.defines({}) == {} and debug.defines({}) == {"SSR_WRITE_DEBUG": 1}
    assert plain.kernel_name == "ssr_linear8" and debug.kernel_name == "ssr_dda"
    assert SsrPass(lanes=1).kernel_name == "ssr_linear" and SsrPass("dda", lanes=8).lanes == 1
    assert SsrPass("hiz").kernel_name == "ssr_hiz8" and SsrPass("hiz", lanes=1).kernel_name == "ssr_hiz"
    with pytest.raises(UsageError, match="lanes"):
        SsrPass(lanes=4)


def test_settings_override_constructor_params(cl_env):
    cam, _, packed = scene("room")
    capped = run_ssr(cl_env, cam, packed, "linear", SsrParams(),
                     settings=SimpleNamespace(ssr=SsrParams(max_steps=1)))
    assert (capped["ssr_steps"] <= 1).all()
    as_dict = run_ssr(cl_env, cam, packed, "linear", SsrParams(),
                      settings=SimpleNamespace(ssr={"max_steps": 1}))
    assert (as_dict["ssr_steps"] <= 1).all()
    plain = run_ssr(cl_env, cam, packed, "linear", SsrParams(max_steps=1), settings=SimpleNamespace())
    assert (plain["ssr_steps"] <= 1).all()


@pytest.mark.parametrize(
    "kwargs, word",
    [
        ({"step_length": 0.0}, "step_length"), ({"step_length": -1.0}, "step_length"),
        ({"step_length": float("inf")}, "step_length"), ({"max_distance": 0.0}, "max_distance"),
        ({"max_distance": float("nan")}, "max_distance"), ({"max_steps": 0}, "max_steps"),
        ({"max_steps": 5000}, "max_steps"), ({"max_steps": 2.5}, "max_steps"),
        ({"thickness": -0.1}, "thickness"), ({"roughness_cutoff": 1.5}, "roughness_cutoff"),
        ({"edge_fade": 0.6}, "edge_fade"), ({"distance_fade": -1}, "distance_fade"),
        ({"stride": 0.5}, "stride"), ({"jitter": 2.0}, "jitter"),
        ({"refine_steps": -1}, "refine_steps"), ({"refine_steps": 17}, "refine_steps"),
        ({"start_offset": -1e-3}, "start_offset"), ({"thickness": "thick"}, "thickness"),
        ({"max_steps": True}, "max_steps"), ({"self_hit": 1.0}, "self_hit"),
        ({"self_hit": -0.1}, "self_hit"), ({"thickness_depth": -0.1}, "thickness_depth"),
        ({"seed": 1.5}, "seed"), ({"seed": 2**31}, "seed"),
    ],
)
def test_parameter_validation(kwargs, word):
    with pytest.raises(UsageError) as info:
        SsrParams(**kwargs)
    message = str(info.value)
    assert word in message and "\n" not in message


def test_parameter_helpers():
    assert SsrParams.from_mapping({"max_steps": 7}).max_steps == 7
    with pytest.raises(UsageError, match="unknown SSR parameter 'steps'"):
        SsrParams.from_mapping({"steps": 7})
    with pytest.raises(UsageError, match="method"):
        SsrPass("cone")
    p = SsrParams(max_distance=float("inf"))
    assert np.isinf(p.kernel_args()[1])
    # kernel_args follows SSR_KERNEL_ARGS of kernels/ssr.cl: the scalars between height and
    # n_segments are the SsrParams fields, in order, int fields as int32
    import re
    from dataclasses import fields
    from pathlib import Path

    src = (Path(__file__).resolve().parent.parent / "kernels" / "ssr.cl").read_text()
    block = re.search(r"#define SSR_KERNEL_ARGS(.*?)SSR_DEBUG_ARGS", src, re.S).group(1)
    decls = re.findall(r"const (int|float) (\w+)", block)
    names = [n for _, n in decls]
    scalars = decls[names.index("height") + 1:names.index("n_segments")]
    assert [n for _, n in scalars] == [f.name for f in fields(SsrParams)]
    kinds = ["int" if isinstance(a, np.int32) else "float" for a in p.kernel_args()]
    assert kinds == [k for k, _ in scalars]
    assert SsrParams().replace(jitter=0.5).jitter == 0.5
