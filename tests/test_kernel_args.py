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


class _CountingKernel:
    """A stand-in with pyopencl's kernel interface that records every argument it is set."""

    function_name, num_args = "counting", 3

    def __init__(self):
        self.calls = []

    def set_arg(self, index, arg):
        self.calls.append(("set_arg", index))

    def _set_arg_buf(self, index, arg):
        self.calls.append(("buf", index, arg.tobytes()))


def test_set_args_sets_only_what_changed():
    kernel = quick_scalar_args(_CountingKernel())
    a, b = object(), object()
    kernel.set_args(a, np.int32(1), np.float32(2.0))
    assert len(kernel.calls) == 3
    kernel.calls.clear()
    kernel.set_args(a, np.int32(1), np.float32(2.0))  # the same object, equal scalars: nothing
    assert kernel.calls == []
    kernel.set_args(b, np.int32(1), np.float32(2.5))
    assert kernel.calls == [("set_arg", 0), ("buf", 2, np.float32(2.5).tobytes())]
    kernel.calls.clear()
    kernel.set_args(b, np.uint32(1), np.float32(2.5))  # the same bytes as another type: set
    assert kernel.calls == [("buf", 1, np.uint32(1).tobytes())]
    kernel.calls.clear()
    kernel.set_arg(0, a)  # set directly: forgotten, so the next set_args sets it again
    kernel.set_args(b, np.uint32(1), np.float32(2.5))
    assert kernel.calls == [("set_arg", 0), ("set_arg", 0)]


def test_a_changed_argument_reaches_the_next_launch(device):
    """Arguments left as they were are the kernel's own between launches; a changed buffer or
    scalar is what the next launch uses."""
    program = cl.Program(device.context, "__kernel void put(__global int *out, int v) { out[0] = v; }").build()
    kernel = quick_scalar_args(cl.Kernel(program, "put"))
    bufs = [cl.Buffer(device.context, cl.mem_flags.READ_WRITE, 4) for _ in range(2)]

    def launch(buf, v):
        kernel.set_args(buf, np.int32(v))
        cl.enqueue_nd_range_kernel(device.queue, kernel, (1,), (1,))

    def read(buf):
        host = np.zeros(1, np.int32)
        cl.enqueue_copy(device.queue, host, buf)
        return int(host[0])

    launch(bufs[0], 5)
    launch(bufs[1], 5)
    launch(bufs[1], 6)
    launch(bufs[0], 6)
    launch(bufs[0], 7)
    assert (read(bufs[0]), read(bufs[1])) == (7, 6)
