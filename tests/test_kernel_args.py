"""``programs.quick_scalar_args``: a kernel's ``set_args`` with numpy scalars sets the same bytes
as pyopencl's own, by the quick path (a kernel of ``ProgramCache`` has it)."""

from __future__ import annotations

import numpy as np
import pyopencl as cl
import pytest

from ssr_cl.programs import quick_scalar_args

SOURCE = """
typedef struct { int a; float b; } Pair;
__kernel void echo(int i, uint u, float f, __global uint *out, Pair p, short s) {
    out[0] = (uint)i; out[1] = u; out[2] = as_uint(f); out[3] = (uint)p.a;
    out[4] = as_uint(p.b); out[5] = (uint)(int)s;
}
"""
PAIR = np.dtype([("a", np.int32), ("b", np.float32)])


def _run(device, kernel, args):
    kernel.set_args(*args)
    cl.enqueue_nd_range_kernel(device.queue, kernel, (1,), (1,)).wait()
    host = np.zeros(6, np.uint32)
    cl.enqueue_copy(device.queue, host, args[3])
    return host


def test_numpy_scalars_set_the_same_bytes_as_pyopencl(device):
    program = cl.Program(device.context, SOURCE).build()
    out = cl.Buffer(device.context, cl.mem_flags.READ_WRITE, 6 * 4)
    pair = np.zeros(1, PAIR)
    pair["a"], pair["b"] = -7, 2.5
    args = (np.int32(-3), np.uint32(0xFFFFFFF0), np.float32(-0.1), out, pair[0], np.int16(-2))
    want = _run(device, cl.Kernel(program, "echo"), args)
    quick = quick_scalar_args(cl.Kernel(program, "echo"))
    assert quick.set_args is not cl.Kernel.set_args
    np.testing.assert_array_equal(_run(device, quick, args), want)
    assert list(want) == [np.uint32(-3 & 0xFFFFFFFF), 0xFFFFFFF0, np.float32(-0.1).view(np.uint32),
                          np.uint32(-7 & 0xFFFFFFFF), np.float32(2.5).view(np.uint32), np.uint32(-2 & 0xFFFFFFFF)]
    with pytest.raises(TypeError):
        quick.set_args(*args[:-1])


def test_program_cache_kernels_take_the_quick_path(device):
    from ssr_cl.programs import ProgramCache

    kernel = ProgramCache(device.context).kernel("merge")
    assert "set_args" in vars(kernel)
