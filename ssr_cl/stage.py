"""What one device holds for a scene, made once and reused every frame.

``DeviceStage``: its program cache, the scene geometry (when its passes trace rays), the camera
buffer, one device buffer and one reused host array per image of the passes placed on it.
A single-device run has one stage; a hybrid run has one per device.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
import pyopencl as cl

from ssr_cl.camera import CAMERA_DTYPE, CameraMatrices
from ssr_cl.geometry import upload_scene
from ssr_cl.graph.packing import Pack
from ssr_cl.passes.base import PassContext, Port, allocate
from ssr_cl.programs import ProgramCache
from ssr_cl.settings import RenderSettings
from ssr_cl.transfer import pinned_array, pinned_bytes


_START, _END = cl.profiling_info.START, cl.profiling_info.END
# A stage's camera uploads go from pinned host slots taken in turn; a slot is written again
# only once its last upload has finished (set_camera). Three: a lag-1 frame has two frames' work
# on a queue at most.
CAMERA_SLOTS = 3


def event_span_ns(event: cl.Event) -> tuple[int, int]:
    """(start, end) device nanoseconds of a finished command, each counter read once and
    directly (``event.profile.start`` costs a Python attribute lookup more each)."""
    return event.get_profiling_info(_START), event.get_profiling_info(_END)


def event_ms(event: cl.Event) -> float:
    """Device time of a finished command from its profiling counters, in milliseconds."""
    start, end = event_span_ns(event)
    return (end - start) * 1e-6


@dataclass
class Frame:
    """What one rendered frame hands back: host images by port name, and its timings.

    A frame of a sequence read into a ``readback.ReadbackRing`` comes back before its images
    have arrived: ``pending`` holds the read events. ``wait()`` waits for them (and adds the
    ``readback`` time); ``release()`` gives the host images back to the ring, after which
    ``images`` is empty. A frame read the ordinary way owns copies and has nothing pending."""

    images: dict[str, np.ndarray]
    timings_ms: dict[str, float]
    passes: tuple[str, ...]
    camera: CameraMatrices
    extra: dict = field(default_factory=dict)
    pending: list = field(default_factory=list, repr=False)
    slot: object = field(default=None, repr=False)  # the ring slot that holds ``images``

    def wait(self) -> "Frame":
        if self.pending:
            events, self.pending = self.pending, []
            cl.wait_for_events(events)
            self.timings_ms["readback"] = sum(event_ms(e) for e in events)
        return self

    def release(self) -> None:
        try:
            self.wait()
        finally:
            if self.slot is not None:
                slot, self.slot = self.slot, None
                self.images = {}
                slot.release()


class DeviceStage:
    """The resources of one scene on one device, made once and reused every frame."""

    def __init__(self, device, scene, bvh, passes: Mapping[str, object], names: Sequence[str],
                 width: int, height: int, settings: RenderSettings, with_geometry: bool = True,
                 programs: ProgramCache | None = None, features: Mapping[str, object] | None = None,
                 receives: Sequence[str] = (), packs: Sequence[Pack] = (), records: Sequence[str] = ()):
        """``names``: the passes placed on this device; ``receives``: images that no pass here
        uses but that are copied here from the other device (results read back); ``packs``: the
        ``graph.packing.Pack`` of each edge this device sends or receives packed: its images
        are sub-buffers of one buffer (``pack_buffers[edge]``); ``records``: images the host
        reads every frame with a blocking read (``graph.plan.ReadRecord``), whose host arrays are
        pinned, as the camera's slots are."""
        self.device = device
        self.passes = {n: passes[n] for n in names}
        self.programs = programs or ProgramCache(device.context)
        ports: dict[str, Port] = {}
        for obj in passes.values():  # every image a pass here reads or writes
            for p in (*obj.inputs, *obj.outputs):
                ports.setdefault(p.name, p)
        used = {p.name for n in names for p in (*passes[n].inputs, *passes[n].outputs)} | set(receives)
        self.ports = {k: v for k, v in ports.items() if k in used}
        self.pack_buffers: dict[tuple[str, str], cl.Buffer] = {}
        packed: dict[str, cl.Buffer] = {}
        for pack in packs:
            if not all(n in self.ports for n in pack.names):
                raise ValueError(f"pack {pack.label} of {pack.edge}: not every image is on this device")
            parent = cl.Buffer(device.context, cl.mem_flags.READ_WRITE, size=pack.nbytes)
            self.pack_buffers[pack.edge] = parent
            for name, offset, size in pack.places():
                packed[name] = parent.get_sub_region(offset, size)
        self.images = {**allocate(device.context, [p for n, p in self.ports.items() if n not in packed],
                                  width, height), **packed}
        self.geometry = upload_scene(device.context, scene, bvh) if with_geometry else None
        self.camera = cl.Buffer(device.context, cl.mem_flags.READ_ONLY, CAMERA_DTYPE.itemsize)
        self._camera_slots = [pinned_bytes(device.context, device.queue, CAMERA_DTYPE.itemsize)
                              for _ in range(CAMERA_SLOTS)]  # (host array, its buffer)
        self._camera_uploads: list = [None] * CAMERA_SLOTS  # each slot's last upload
        self._camera_next = 0
        self.ctx = PassContext(device.queue, self.programs, width, height, self.camera,
                               self.geometry, settings, dict(features or {}))
        self.host = {k: p.empty(width, height) for k, p in self.ports.items()}
        self._pinned = []  # the buffers behind pinned host arrays, kept as long as the arrays
        for name in records:
            self.host[name], buffer = pinned_array(device.context, device.queue, self.ports[name], width, height)
            self._pinned.append(buffer)

    @property
    def queue(self) -> cl.CommandQueue:
        return self.device.queue

    def set_camera(self, camera: CameraMatrices, wait_for=None, packed=None) -> cl.Event:
        """Upload ``camera``; ``packed``: its ``pack()`` made already (one a frame for every
        stage: it inverts two matrices). The bytes go from the next of the stage's pinned host
        slots, as every other per-frame copy goes (the one-GPU lag-1 period did not move with it
        on an H200 or an H100: ``docs/gpu.md``, 2026-12-25, third session). A slot's last upload
        has finished before the slot is written again."""
        index = self._camera_next
        self._camera_next = (index + 1) % len(self._camera_slots)
        host = self._camera_slots[index][0]
        last = self._camera_uploads[index]
        if last is not None:
            try:
                last.wait()  # three uploads back: long finished in a sequence
            except cl.Error:
                pass  # it ended, failed: the slot is free (the failure is its frame's to report)
        host.view(CAMERA_DTYPE)[0] = (camera.pack() if packed is None else packed)[0]
        event = cl.enqueue_copy(self.queue, self.camera, host, is_blocking=False, wait_for=wait_for)
        self._camera_uploads[index] = event
        return event

    def run(self, name: str, wait_for=None) -> cl.Event:
        return self.passes[name].run(self.ctx, self.images, wait_for)

    def read(self, names: Sequence[str], wait_for=None, into=None, queue=None) -> list[cl.Event]:
        """Non-blocking read-back of images into this stage's reused host arrays, or into
        ``into`` (name -> host array, a read-back ring slot) on ``queue``."""
        host = self.host if into is None else into
        return [cl.enqueue_copy(queue or self.queue, host[n], self.images[n], is_blocking=False,
                                wait_for=wait_for) for n in names]

    def build_all(self) -> None:
        """Build every program up front, so that build time never counts as frame time: the
        passes' and ``kernels/fill.cl`` (the SSR outputs' fill, a copy's rows not carried)."""
        for obj in self.passes.values():
            defines = obj.defines(self.ctx.features, self.queue.device)
            self.programs.program(getattr(obj, "kernel_file", obj.name), defines)
        self.programs.program("fill")
