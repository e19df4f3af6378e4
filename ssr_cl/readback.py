"""Read-back off the critical path: a ring of pinned host images for the frames in flight.

A sequence reads each frame's output images into one slot of a ``ReadbackRing``: a host array
per read-back image, allocated once from pinned (``ALLOC_HOST_PTR``) memory of the home
device's context and mapped, so no image is copied again on the host and no page is faulted
in per frame. The reads are non-blocking and go on the ring's own command queue, so that on a
GPU the next frame's kernels run while the DMA engine copies (the device buffers are
single-buffered: the executor makes the next writer of a read-back image wait for its read).
The frame carries its read events; the consumer (the EXR writer) waits for them
(``Frame.wait``), writes, and gives the slot back (``Frame.release``). With every slot taken,
``acquire`` blocks the renderer: back-pressure, bounded memory.

On PoCL's ``basic`` device (the split CPU's main device) a command runs inside its enqueue
call, so there the read still costs the rendering thread its memcpy.
"""

from __future__ import annotations

import queue
import threading
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np
import pyopencl as cl

from ssr_cl.errors import SsrError
from ssr_cl.graph.images import Port
from ssr_cl.transfer import pinned_array

#: the longest the renderer waits for the writer to give a slot back before it gives up
ACQUIRE_TIMEOUT_S = 600.0


@dataclass
class HostSlot:
    """One set of host images, and the ring it goes back to."""

    index: int
    arrays: dict[str, np.ndarray]
    ring: "ReadbackRing"
    _released: bool = field(default=True, repr=False)

    def release(self) -> None:
        self.ring.release(self)


class ReadbackRing:
    """``n_slots`` sets of pinned host arrays for the images ``ports`` of the home stage."""

    def __init__(self, device, ports: Mapping[str, Port], width: int, height: int, n_slots: int = 3,
                 acquire_timeout_s: float = ACQUIRE_TIMEOUT_S):
        if n_slots < 1:
            raise ValueError("a read-back ring needs at least one slot")
        self.queue = cl.CommandQueue(device.context, device.info.cl_device,
                                     properties=cl.command_queue_properties.PROFILING_ENABLE)
        self.acquire_timeout_s = acquire_timeout_s
        self._buffers = []  # the mapped buffers must outlive their arrays
        self.slots: list[HostSlot] = []
        for i in range(n_slots):
            arrays = {}
            for name, port in ports.items():
                arrays[name], buf = pinned_array(device.context, self.queue, port, width, height)
                self._buffers.append(buf)
            self.slots.append(HostSlot(i, arrays, self))
        self._free: queue.Queue = queue.Queue()
        self._lock = threading.Lock()
        for slot in self.slots:
            self._free.put(slot)

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for s in self.slots for a in s.arrays.values())

    def acquire(self) -> HostSlot:
        """A free slot; blocks while the writer holds all of them (back-pressure)."""
        try:
            slot = self._free.get(timeout=self.acquire_timeout_s)
        except queue.Empty:
            raise SsrError(f"no read-back slot came free in {self.acquire_timeout_s:.0f} s "
                           "(the EXR writer is stuck)") from None
        slot._released = False
        return slot

    def release(self, slot: HostSlot) -> None:
        """Give ``slot`` back (twice is once)."""
        with self._lock:
            if slot._released:
                return
            slot._released = True
        self._free.put(slot)

    def free_slots(self) -> int:
        return self._free.qsize()
