"""Shared Data: the host staging memory between two OpenCL contexts.

Two contexts share nothing, so every crossing is device A -> host slot -> device B, the model of
a cross-adapter heap. A ``Staging`` of each crossing edge (source device -> destination device)
owns ``n_slots`` staging slots (double buffering: frame N+1's download never waits for frame N's
upload), each holding one host array per image that crosses that edge. Arrays are allocated once, from pinned (``ALLOC_HOST_PTR``) memory of the producing
context where the platform gives it, and touched once: a fresh array per frame made a 15 MB
download 7-15x slower here (page faults). A packed edge (``graph.packing.Pack``: images that
cross together, sub-buffers of one buffer on both devices) has one host array a slot, its images
views of it, and crosses whole with one download and one upload (``download_pack``,
``upload_pack``).

Ordering across contexts: an event of one context cannot be waited on in another
(``INVALID_CONTEXT``). ``bridge`` makes a ``UserEvent`` in the consumer's context and completes
it from a callback on the producer's events; a failed producer sets it to a negative status,
which cuts off every command waiting on it. Out of a GPU a copy is ordered by the host instead
(``orders_on_host``): into another device through a ``HostGate``, a user event that the host
thread completes itself once the downloads have ended, with the destination's commands queued
behind it meanwhile. PoCL's ``basic`` device must never wait on a user event (PoCL issue 1177),
so work for the main device is ordered on the host instead (``Slot.wait_readers``).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import pyopencl as cl

from ssr_cl.graph.images import Port

COMPLETE = cl.command_execution_status.COMPLETE


def pinned_array(context: cl.Context, queue: cl.CommandQueue, port: Port, width: int, height: int):
    """A host array backed by a mapped ``ALLOC_HOST_PTR`` buffer of ``context`` (page-locked
    on GPU platforms), or a plain touched numpy array where mapping is not available.
    Returns (array, buffer or None); the buffer must outlive the array."""
    shape = port.empty(width, height).shape
    nbytes = max(port.nbytes(width, height), 4)
    try:
        buf = cl.Buffer(context, cl.mem_flags.READ_WRITE | cl.mem_flags.ALLOC_HOST_PTR, nbytes)
        mapped, _ = cl.enqueue_map_buffer(queue, buf, cl.map_flags.READ | cl.map_flags.WRITE, 0,
                                          shape, port.dtype, is_blocking=True)
        mapped[...] = 0  # touch every page now, not in the first frame's copy
        return mapped, buf
    except cl.Error:
        return np.zeros(shape, dtype=port.dtype), None


def pinned_bytes(context: cl.Context, queue: cl.CommandQueue, nbytes: int):
    """``pinned_array`` of ``nbytes`` bytes (uint8): a pack's host staging."""
    return pinned_array(context, queue, Port("pack", 1, np.uint8, elements=max(nbytes, 4)), 0, 0)


@dataclass
class Slot:
    """One staging slot: a host array per crossing image, and the events still reading it.
    A packed edge's images are views of one host array (``pack``), at the pack's offsets."""

    index: int
    arrays: dict[str, np.ndarray]
    readers: list[cl.Event] = field(default_factory=list)
    pack: np.ndarray | None = None

    def wait_readers(self) -> None:
        """Block until nothing still reads this slot (before it is overwritten). The readers
        belong to both contexts, and one wait call takes events of one context only."""
        for event in self.readers:
            event.wait()
        self.readers = []


class Staging:
    """Double-buffered staging of one crossing edge: images produced on ``src_stage`` and read
    on ``dst_stage``. The host arrays are pinned memory of the producing context."""

    def __init__(self, src_stage, dst_stage, ports: Sequence[Port], width: int, height: int,
                 n_slots: int = 2, pack=None):
        """``pack``: the edge's ``graph.packing.Pack`` (both stages hold its images as
        sub-buffers of ``pack_buffers[edge]``), or None."""
        self.src, self.dst = src_stage, dst_stage
        self.ports = {p.name: p for p in ports}
        self.pack = pack
        self._keep_alive = []
        self.slots = []
        context, queue = src_stage.device.context, src_stage.queue
        for index in range(n_slots):
            arrays, whole = {}, None
            if pack is not None:
                whole, buf = pinned_bytes(context, queue, pack.nbytes)
                self._keep_alive.append(buf)
                for name, offset, _ in pack.places():
                    port = self.ports[name]
                    view = whole[offset:offset + port.nbytes(width, height)]
                    arrays[name] = view.view(port.dtype).reshape(port.shape(width, height))
            for port in self.ports.values():
                if port.name not in arrays:
                    arrays[port.name], buf = pinned_array(context, queue, port, width, height)
                    self._keep_alive.append(buf)
            self.slots.append(Slot(index, arrays, pack=whole))

    @property
    def bytes_per_frame(self) -> int:
        """Bytes of every image of the edge, whole (a region copies at most this)."""
        return sum(a.nbytes for a in self.slots[0].arrays.values())

    def slot(self, frame: int) -> Slot:
        return self.slots[frame % len(self.slots)]

    def download(self, name: str, frame: int, wait_for=None,
                 span: tuple[int, int] | None = None) -> list[cl.Event]:
        """The source device's image -> the frame's slot, non-blocking; returns the events.
        ``span`` limits an image to rows [a, b) (a list to its elements [a, b))."""
        stage = self.src
        return [cl.enqueue_copy(stage.queue, view, stage.images[name], is_blocking=False,
                                wait_for=wait_for or None, **where)
                for view, where in _pieces(self.slot(frame).arrays[name], span, "src_offset")]

    def upload(self, name: str, frame: int, wait_for=None,
               span: tuple[int, int] | None = None) -> list[cl.Event]:
        """The frame's slot -> the destination's image, non-blocking; the events become the
        slot's readers."""
        stage, slot = self.dst, self.slot(frame)
        events = [cl.enqueue_copy(stage.queue, stage.images[name], view, is_blocking=False,
                                  wait_for=wait_for or None, **where)
                  for view, where in _pieces(slot.arrays[name], span, "dst_offset")]
        slot.readers.extend(events)
        return events


    def download_pack(self, frame: int, wait_for=None) -> list[cl.Event]:
        """Every image of the edge's pack -> the frame's slot, one command, non-blocking."""
        stage = self.src
        return [cl.enqueue_copy(stage.queue, self.slot(frame).pack, stage.pack_buffers[self.pack.edge],
                                is_blocking=False, wait_for=wait_for or None)]

    def upload_pack(self, frame: int, wait_for=None) -> list[cl.Event]:
        """The frame's slot -> every image of the destination's pack, one command; the event
        becomes the slot's reader."""
        stage, slot = self.dst, self.slot(frame)
        events = [cl.enqueue_copy(stage.queue, stage.pack_buffers[self.pack.edge], slot.pack,
                                  is_blocking=False, wait_for=wait_for or None)]
        slot.readers.extend(events)
        return events


def span_bytes(port: Port, width: int, height: int, span: tuple[int, int] | None) -> int:
    """Bytes a copy of ``port`` limited to ``span`` moves (see ``_pieces``)."""
    whole = port.nbytes(width, height)
    if span is None:
        return whole
    a, b = span
    if b <= a:
        return 0
    shape = port.shape(width, height)
    if len(shape) == 1:
        return (b - a) * np.dtype(port.dtype).itemsize
    return whole // height * (b - a)


class CopyLedger:
    """Bytes copied, by (frame, "download" | "upload", device key): the recent frames only, so
    that a long sequence keeps no growing record."""

    KEEP_FRAMES = 8

    def __init__(self):
        self.moved: dict[tuple[int, str, str], int] = {}
        self._newest: int | None = None  # the newest frame counted

    def count(self, frame: int, direction: str, device: str, nbytes: int) -> None:
        newest = self._newest
        # once a frame, not a copy: forget the frames more than KEEP_FRAMES old, and, where the
        # count goes back (a new sequence from frame 0), those after this one too. A lag-1
        # frame counts its own downloads and the previous frame's uploads: no step back.
        if newest is None or frame > newest or frame < newest - 1:
            self._newest = frame
            for old in [k for k in self.moved if not frame - self.KEEP_FRAMES <= k[0] <= frame]:
                del self.moved[old]
        key = (frame, direction, device)
        self.moved[key] = self.moved.get(key, 0) + nbytes

    def bytes_moved(self, frame: int, direction: str, device: str) -> int:
        """Bytes of ``frame`` copied in ``direction`` by the device ``device`` (recent frames)."""
        return self.moved.get((frame, direction, device), 0)


def _pieces(host: np.ndarray, span: tuple[int, int] | None, offset_key: str):
    """(host view, ``enqueue_copy`` keywords) of the one command that copies ``host``: all of
    it, elements [a, b) of a list, or rows [a, b) of each plane of a planar image; an empty
    span copies nothing. One command an image, not one a plane: every enqueue costs the host
    tens of microseconds (PoCL, NVIDIA alike), so rows of several planes go as one
    rectangular copy (OpenCL 1.1), and a span of whole planes as one contiguous range.
    ``offset_key``: "src_offset" (a download) or "dst_offset" (an upload)."""
    if span is None:
        return [(host, {})]
    a, b = span
    if b <= a:
        return []
    if host.ndim == 1:
        return [(host[a:b], {offset_key: a * host.itemsize})]
    planes = host if host.ndim == 3 else host[None]
    row_bytes = planes.shape[2] * host.itemsize
    if planes.shape[0] == 1:
        return [(planes[0, a:b], {offset_key: a * row_bytes})]
    if a == 0 and b == planes.shape[1]:
        return [(host, {})]
    origin = (0, a, 0)  # bytes across, rows down, planes deep: the same place on both sides
    pitches = (row_bytes, planes[0].nbytes)
    return [(host, {"buffer_origin": origin, "host_origin": origin,
                    "region": (row_bytes, b - a, planes.shape[0]),
                    "buffer_pitches": pitches, "host_pitches": pitches})]


def orders_on_host(src_info, dst_info, into_home: bool) -> bool:
    """Whether a copy from device ``src_info`` to ``dst_info`` (``devices.DeviceInfo``) is
    ordered by the host waiting for the downloads, rather than by a ``bridge``:
    - into the home (main) device: its work is ordered on the host (``Slot.wait_readers``);
    - into a PoCL ``basic`` device, which must never wait on a user event (PoCL issue 1177);
    - out of a GPU: its downloads end soon after its kernels, and a bridge completes through a
      runtime callback that needs the GIL. On an NVIDIA H200 and its 16-core host (1280x720,
      lag 1, no output, alternated in one process, docs/gpu.md 2026-12-23): both roles on the
      GPU 2.84 ms a frame with a host wait against 3.39 with a bridge; GPU main and PoCL SSR
      17.54 against 18.14. Out of a CPU device a bridge stays: the host would wait out the
      main stage itself (PoCL main and GPU SSR: 14.89 ms with a host wait, 12.67 with a
      bridge)."""
    return (into_home or getattr(dst_info, "pocl_driver", "") == "basic"
            or bool(getattr(src_info, "is_gpu", False)))


def completed_by_host(dst_info, into_home: bool) -> bool:
    """Whether a copy that ``orders_on_host`` orders by a host wait may have its upload enqueued
    before that wait, behind a ``HostGate``: the destination's commands of the frame are then
    queued while the downloads still run, and the host completes the gate once they have
    finished (at its next look, or where it would block anyway). Not into the home device, whose
    work is ordered on the host, nor into a PoCL ``basic`` device (PoCL issue 1177)."""
    return not into_home and getattr(dst_info, "pocl_driver", "") != "basic"


class HostGate:
    """A ``UserEvent`` of the destination's context that the host thread itself completes once
    ``downloads`` (events of the source's context) have finished: what a host wait orders,
    without the wait before the destination's enqueues. Unlike a ``bridge`` no runtime callback
    is involved (on NVIDIA's driver those waited for the GIL: ``_CopyBatch``), so it completes at
    the host's next look after the downloads, ``poll``, or at ``settle``, which waits for them.
    A failed download fails the gate (a negative status cuts off every command behind it)."""

    def __init__(self, downloads: Sequence[cl.Event], context: cl.Context, source: str):
        self.downloads = list(downloads)
        self.source = source  # the device key whose downloads these are (a failure is its)
        self.user = cl.UserEvent(context)
        self.done = self.failed = False

    def poll(self) -> bool:
        """Complete the gate if every download has ended (one status look each, no wait);
        whether it is done."""
        if self.done:
            return True
        statuses = [ev.command_execution_status for ev in self.downloads]
        if any(s < 0 for s in statuses):
            self._end(failed=True)
            return True
        if all(s == COMPLETE for s in statuses):
            self._end(failed=False)
            return True
        return False

    def settle(self) -> None:
        """Wait for the downloads, then complete the gate (or fail it: ``failed``)."""
        if self.done:
            return
        try:
            cl.wait_for_events(self.downloads)
        except cl.Error:
            self._end(failed=True)
            return
        self._end(failed=any(ev.command_execution_status < 0 for ev in self.downloads))

    def _end(self, failed: bool) -> None:
        self.done, self.failed = True, failed
        _set_once(self.user, -1 if failed else COMPLETE)


def bridge(events: Sequence[cl.Event], context: cl.Context) -> cl.UserEvent:
    """A ``UserEvent`` of ``context`` that completes when every event of ``events`` (of
    another context) has completed, or fails (negative status) if one of them fails."""
    user = cl.UserEvent(context)
    remaining = [len(events)]
    lock = threading.Lock()

    def done(status):
        with lock:
            remaining[0] -= 1
            last = remaining[0] == 0
            failed = status < 0
        if failed:
            _set_once(user, -1)
        elif last:
            _set_once(user, COMPLETE)

    if not events:
        user.set_status(COMPLETE)
    for ev in events:
        ev.set_callback(COMPLETE, done)
    return user


def _set_once(user: cl.UserEvent, status: int) -> None:
    try:
        user.set_status(status)
    except cl.Error:  # already set (a failure after the completion, or twice)
        pass
