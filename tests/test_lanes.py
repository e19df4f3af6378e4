"""kernels/lanes.h: the half <-> float conversions of the lane kernels (pack, compact, hiz, the
lighting pass's pack tail) against numpy's float16, in both widths: 8 lanes and the scalar
width (``LANES_WIDTH=1``, the lighting pass's scalar build on GPUs). Exact: all 65536 half
patterns one way, and the other way every float whose half rounding is a tie, a neighbour of a
tie or a range edge, plus random ones."""

from __future__ import annotations

import numpy as np
import pyopencl as cl
import pytest

from ssr_cl.programs import kernel_dir

SOURCE = r"""
#include "lanes.h"
#if LANES_WIDTH == 8
#define LOAD(p, i) ((p)[i], (p)[i + 1], (p)[i + 2], (p)[i + 3], (p)[i + 4], (p)[i + 5], (p)[i + 6], (p)[i + 7])
#define STORE(p, i, v) LANES_STORE(uint, (p) + (i), v, 8)
#define STEP 8
#else
#define LOAD(p, i) ((p)[i])
#define STORE(p, i, v) ((p)[i] = (v))
#define STEP 1
#endif
__kernel void to_half(__global const float *x, __global uint *h, __global uint *trunc) {
    const int i = STEP * get_global_id(0);
    const lanef v = (lanef)LOAD(x, i);
    const laneu b = lanes_float_to_half(v);
    const laneu t = lanes_half_trunc_abs(lanes_abs(v));
    STORE(h, i, b);
    STORE(trunc, i, t);
}
__kernel void to_float(__global const uint *h, __global uint *f) {
    const int i = STEP * get_global_id(0);
    const laneu b = (laneu)LOAD(h, i);
    const laneu v = LANES_AS_U(lanes_half_to_float(b));
    STORE(f, i, v);
}
"""

BUILDS = {"lanes8": [], "scalar": ["-DLANES_WIDTH=1"]}
WIDTH = {"lanes8": 8, "scalar": 1}  # pixels a work-item


def build(env, options):
    return cl.Program(env.context, SOURCE).build(options=["-I", str(kernel_dir()), *options])


def run(env, kernel, width, out_count, *arrays):
    mf = cl.mem_flags
    bufs = [cl.Buffer(env.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a) for a in arrays]
    outs = [np.empty(arrays[0].size, np.uint32) for _ in range(out_count)]
    obufs = [cl.Buffer(env.context, mf.WRITE_ONLY, o.nbytes) for o in outs]
    kernel(env.queue, (arrays[0].size // width,), None, *bufs, *obufs)
    for o, b in zip(outs, obufs):
        cl.enqueue_copy(env.queue, o, b)
    env.queue.finish()
    return outs


def floats_to_test() -> np.ndarray:
    """Finite floats of |v| <= 65504 (the callers clamp first): each half value h, the float
    ties halfway to its neighbours and the floats one ulp either side of those ties, over the
    normal and subnormal halves; signed zeros, float denormals; and 2^16 random ones."""
    halves = np.arange(0x7BFF + 1, dtype=np.uint16).view(np.float16).astype(np.float64)
    ties = (halves[:-1] + halves[1:]) / 2  # exact in float64, and in float32 (11 + 1 bits)
    t32 = ties.astype(np.float32)
    near = np.concatenate([t32, np.nextafter(t32, np.float32(0)), np.nextafter(t32, np.float32(np.inf))])
    rng = np.random.default_rng(3)
    rand = np.concatenate([rng.uniform(-65504, 65504, 1 << 15), np.float32(2.0) ** rng.uniform(-30, 15.99, 1 << 15)])
    special = np.array([0.0, -0.0, 1e-40, -1e-40, 65504.0, 65519.0 - 1, 2.0**-24, 2.0**-25, 2.0**-14,
                        2.0**-14 - 2.0**-25], np.float64)
    pos = np.concatenate([halves, near, np.abs(rand), special]).astype(np.float32)
    pos = pos[pos <= 65504.0]
    v = np.concatenate([pos, -pos, [np.float32(-0.0)]]).astype(np.float32)
    return np.concatenate([v, np.zeros((-v.size) % 8, np.float32)])


def half_trunc_reference(v: np.ndarray) -> np.ndarray:
    """|v| rounded towards zero to half, as bits."""
    a = np.abs(v.astype(np.float64))
    t = a.astype(np.float16)
    t = np.where(t.astype(np.float64) > a, np.nextafter(t, np.float16(0)), t)
    return t.view(np.uint16).astype(np.uint32)


@pytest.mark.parametrize("build_name", list(BUILDS))
def test_float_to_half_rounds_as_numpy(cl_env, build_name):
    prg = build(cl_env, BUILDS[build_name])
    v = floats_to_test()
    h, trunc = run(cl_env, prg.to_half, WIDTH[build_name], 2, v)
    want = v.astype(np.float16).view(np.uint16).astype(np.uint32)
    bad = np.flatnonzero(h != want)
    assert bad.size == 0, (build_name, v[bad[:5]], h[bad[:5]], want[bad[:5]])
    np.testing.assert_array_equal(trunc, half_trunc_reference(v))


@pytest.mark.parametrize("build_name", list(BUILDS))
def test_every_half_to_float_as_numpy(cl_env, build_name):
    prg = build(cl_env, BUILDS[build_name])
    bits = np.arange(1 << 16, dtype=np.uint32)
    (f,) = run(cl_env, prg.to_float, WIDTH[build_name], 1, bits)
    want = bits.astype(np.uint16).view(np.float16).astype(np.float32)
    got = f.view(np.float32)
    nan = np.isnan(want)
    np.testing.assert_array_equal(got[~nan].view(np.uint32), want[~nan].view(np.uint32))
    assert np.isnan(got[nan]).all()  # NaN stays NaN (its payload is not part of the contract)
