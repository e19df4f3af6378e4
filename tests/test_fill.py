"""``ssr_cl.fill`` (kernels/fill.cl): a buffer's first bytes set to a repeated 1-, 2- or 4-byte
value, bit for bit what numpy's ``np.full`` makes, and nothing past them written."""

from __future__ import annotations

import numpy as np
import pyopencl as cl
import pytest

from ssr_cl.fill import fill, fill_word

SENTINEL = 0xA5


@pytest.mark.parametrize("pattern, count", [
    (np.uint16(0), 1), (np.uint16(0x3C00), 7), (np.uint16(0xFFFF), 8), (np.uint16(0x7BFF), 1281),
    (np.int32(0), 1), (np.float32(-1.0), 3), (np.float32(-1.0), 4), (np.uint32(0xDEADBEEF), 4 * 64 * 3 + 5),
    (np.uint8(7), 13), (np.float16(-2.0), 1280 * 3 + 1),
])
def test_fill_matches_numpy_and_writes_nothing_past_its_bytes(cl_env, pattern, count):
    """Counts below, at and past a work-item's 4 words and a group's 256, odd counts of 2-byte
    values (the tail filled by a fill command), and a buffer longer than the fill."""
    pattern = np.asarray(pattern)[()]
    nbytes = count * pattern.itemsize
    host = np.full(nbytes + 64, SENTINEL, np.uint8)
    buffer = cl.Buffer(cl_env.context, cl.mem_flags.READ_WRITE | cl.mem_flags.COPY_HOST_PTR, hostbuf=host)
    events = fill(cl_env.queue, cl_env.programs, buffer, pattern, nbytes)
    cl.wait_for_events(events)
    got = np.empty_like(host)
    cl.enqueue_copy(cl_env.queue, got, buffer)
    want = np.full(count, pattern, pattern.dtype).view(np.uint8)
    assert np.array_equal(got[:nbytes], want)
    assert (got[nbytes:] == SENTINEL).all(), "the fill wrote past its bytes"


def test_fill_word_repeats_the_pattern():
    assert fill_word(np.uint16(0x3C00)) == 0x3C003C00
    assert fill_word(np.uint8(0xAB)) == 0xABABABAB
    assert fill_word(np.float32(-1.0)) == 0xBF800000
    with pytest.raises(ValueError, match="1, 2 or 4 bytes"):
        fill_word(np.float64(0.0))


def test_fill_refuses_a_partial_value(cl_env):
    buffer = cl.Buffer(cl_env.context, cl.mem_flags.READ_WRITE, 16)
    with pytest.raises(ValueError, match="whole number"):
        fill(cl_env.queue, cl_env.programs, buffer, np.uint32(0), 6)


def test_zero_bytes_is_no_command(cl_env):
    buffer = cl.Buffer(cl_env.context, cl.mem_flags.READ_WRITE, 16)
    assert fill(cl_env.queue, cl_env.programs, buffer, np.uint16(0), 0) == []
