"""A device buffer set to a fill value by a kernel (``kernels/fill.cl``) instead of
``clEnqueueFillBuffer``, which PoCL runs on one thread (a 2-byte pattern one element at a time):
the SSR outputs outside the compacted segments and the rows a copy does not carry are filled
every frame, and on a CPU device that fill cost more than some passes."""

from __future__ import annotations

import functools
from typing import Sequence

import numpy as np
import pyopencl as cl

GROUP = 64  # work-items a group; a work-item writes 4 words


def fill_word(pattern) -> int:
    """The 32-bit word that ``pattern`` (a numpy scalar of 1, 2 or 4 bytes) repeats to."""
    return _word(np.asarray(pattern).tobytes())


@functools.lru_cache(maxsize=64)
def _word(raw: bytes) -> int:
    if len(raw) not in (1, 2, 4):
        raise ValueError(f"a fill pattern is 1, 2 or 4 bytes, not {len(raw)}")
    return int(np.frombuffer(raw * (4 // len(raw)), np.uint32)[0])


def fill(queue: cl.CommandQueue, programs, buffer: cl.Buffer, pattern, nbytes: int,
         wait_for: Sequence[cl.Event] | None = None) -> list[cl.Event]:
    """Set the first ``nbytes`` of ``buffer`` to ``pattern`` repeated; returns the commands'
    events (one kernel, and a fill command for a tail of fewer than 4 bytes)."""
    size = pattern.itemsize if isinstance(pattern, np.generic) else np.asarray(pattern).itemsize
    if nbytes % size:
        raise ValueError(f"{nbytes} bytes are not a whole number of {size}-byte fill values")
    waits = list(wait_for) if wait_for else None
    words = nbytes // 4
    events = []
    if words:
        items = -(-words // 4)
        kernel = programs.kernel("fill", "fill_words")
        kernel.set_args(buffer, np.uint32(fill_word(pattern)), np.uint32(words))
        events.append(cl.enqueue_nd_range_kernel(queue, kernel, (-(-items // GROUP) * GROUP,), (GROUP,),
                                                 wait_for=waits))
    if nbytes > 4 * words:  # a 2-byte pattern over an odd count of values
        events.append(cl.enqueue_fill_buffer(queue, buffer, pattern, 4 * words, nbytes - 4 * words,
                                             wait_for=waits))
    return events
