"""The jittered start of the SSR march (issue 13): deterministic per pixel and seed, the seed
changes the pattern (period 64), and the interleaved-gradient values are spread evenly with
neighbours apart (no bands). Run on a small analytic corridor (the glossy corridor's shape: a
mirror wall seen at a grazing angle).

Helpers come from test_ssr (analytic G-buffers of planes, the pass run on numpy inputs).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest

from ssr_cl import ssr_reference
from ssr_cl.passes.pack import pack_reference
from ssr_cl.ssr_params import STATUS_HIT, SsrParams
from test_ssr import Plane, make_camera, run_ssr, trace_gbuffer

METHODS = ("linear", "dda")


@lru_cache(maxsize=None)
def corridor(width=96, height=54):
    """A corridor 4 m wide and 3 m high: a mirror left wall, rough right wall, floor and
    ceiling (checkered), seen from its middle down its length."""
    cam = make_camera(position=(0.0, 1.5, 9.0), look_at=(0.0, 1.3, -10.0), fov_y=60.0, width=width,
                      height=height, far=60.0)
    objects = [Plane((-2, 0, 0), (1, 0, 0), 0.0, (0.9, 0.9, 0.9)),
               Plane((2, 0, 0), (-1, 0, 0), 0.9, (0.9, 0.4, 0.2)),
               Plane((0, 0, 0), (0, 1, 0), 0.9, (0.3, 0.8, 0.3)),
               Plane((0, 3, 0), (0, -1, 0), 0.9, (0.3, 0.3, 0.9))]
    g = trace_gbuffer(cam, objects)
    return cam, g, pack_reference(**g)


@pytest.mark.parametrize("method", METHODS)
def test_jitter_is_deterministic_and_follows_the_seed(cl_env, method):
    cam, _, packed = corridor()
    params = SsrParams(stride=3.0)  # dda jitters only strides > 1 px
    a = run_ssr(cl_env, cam, packed, method, params)
    b = run_ssr(cl_env, cam, packed, method, params)
    for name in a:
        assert np.array_equal(a[name].view(np.uint8), b[name].view(np.uint8)), name
    c = run_ssr(cl_env, cam, packed, method, params.replace(seed=1))
    hit = (a["ssr_status"] == STATUS_HIT) & (c["ssr_status"] == STATUS_HIT)
    assert hit.sum() > 500
    moved = (a["ssr_steps"] != c["ssr_steps"]) | (a["ssr_hit_px"] != c["ssr_hit_px"]).any(axis=0)
    assert moved[hit].mean() > 0.2  # another seed, another pattern
    # seeds repeat with period 64 (interleaved-gradient noise shifted 5.588238 px a seed)
    d = run_ssr(cl_env, cam, packed, method, params.replace(seed=64))
    assert np.array_equal(a["ssr_hit_px"], d["ssr_hit_px"])


def test_noise_is_spread():
    """The jitter values of an image cover [0, 1) evenly, and neighbours differ (no bands)."""
    v = np.array([[ssr_reference.noise(x, y, 0) for x in range(64)] for y in range(64)])
    assert ((v >= 0) & (v < 1)).all()
    assert np.histogram(v, bins=8, range=(0, 1))[0].min() > 0.8 * v.size / 8
    assert np.abs(np.diff(v, axis=1)).mean() > 0.2 and np.abs(np.diff(v, axis=0)).mean() > 0.2
    w = np.array([[ssr_reference.noise(x, y, 3) for x in range(64)] for y in range(64)])
    assert np.abs(v - w).mean() > 0.2
