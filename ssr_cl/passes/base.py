"""What every pass shares: declared ports, the per-device context it runs in, and launches.

A pass is a small object with a ``name``, the ``inputs`` and ``outputs`` it declares (``Port``s
of the image table, ``ssr_cl.graph.images``),
``defines(features)`` (the ``-D`` options its kernel is built with) and ``run(ctx, images,
wait_for) -> cl.Event``, which reads and writes only the images named by its ports. The frame
graph (``ssr_cl.graph``) decides order and device and allocates the images.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import pyopencl as cl

from ssr_cl.graph.images import Port  # noqa: F401 - the ports of a pass (re-exported)
from ssr_cl.programs import ProgramCache

# Work-group shape of every 2D image kernel on a GPU: 16 x 4 tiles (64 items; a warp covers
# 16 x 2 pixels, coherent rays for the G-buffer).
LOCAL_SIZE = (16, 4)
# On a CPU device one row: PoCL runs a group's work-items one after another on one core, and a
# group of one row streams each plane it reads or writes from one place, where 16 x 4 groups
# (with 8 pixels an item: 128 x 4 pixels) keep four times the streams open. Measured at
# 1280x720 on mirror_floor, Debian PoCL, 2-core Xeon, side by side: lighting 12.6 -> 6.4 ms,
# merge 6.2 -> 3.3, gbuffer 13.1 -> 10.0 (the pack pass had found the same, kernels/pack.cl).
CPU_LOCAL_SIZE = (64, 1)


def local_size(device: cl.Device | None) -> tuple[int, int]:
    """The 2D work-group shape of image kernels on ``device``: rows on CPU devices."""
    return CPU_LOCAL_SIZE if device is not None and device.type & cl.device_type.CPU else LOCAL_SIZE


def defined_kernel(obj, ctx: "PassContext", file: str, name: str | None = None):
    """``(defines, kernel)``: ``obj.defines(ctx.features, device)`` and the kernel ``name`` of
    ``file`` built with them from ``ctx.programs``, remembered on the pass for this program
    cache (one a context) and features. A frame then makes no defines (the lighting pass's
    hold its light table as a literal) and no option strings again. A pass whose defines
    change (``set_lights``) calls :func:`forget_defined_kernels`. The defines are shared: read
    them, do not change them."""
    memo = obj.__dict__.setdefault("_defined_kernels", {})
    key = (id(ctx.programs), id(ctx.features), file, name)
    hit = memo.get(key)
    if hit is not None and hit[0] is ctx.programs and hit[1] is ctx.features:
        return hit[2], hit[3]
    defines = obj.defines(ctx.features, ctx.queue.device)
    kernel = ctx.programs.kernel(file, name, defines=defines)
    memo[key] = (ctx.programs, ctx.features, defines, kernel)
    return defines, kernel


def forget_defined_kernels(obj) -> None:
    """Drop what :func:`defined_kernel` remembered for ``obj`` (its defines changed)."""
    obj.__dict__.pop("_defined_kernels", None)


class EventChain:
    """The commands of a pass that launches several kernels in order (a pyramid: a base and a
    kernel a level). ``run`` returns the last one, which is what later commands wait for;
    ``timed(last)`` gives all of them, so that the pass's time is the sum of its kernels' and
    not the last level's alone. Chains are kept by their last event until asked for, at most
    ``keep`` of them (older ones are dropped: a caller that never asks leaks nothing)."""

    def __init__(self, keep: int = 64):
        self.keep = keep
        self._chains: dict[int, list] = {}

    def record(self, events: Sequence[cl.Event]) -> cl.Event:
        last = events[-1]
        self._chains[last.int_ptr] = list(events)
        while len(self._chains) > self.keep:
            self._chains.pop(next(iter(self._chains)))
        return last

    def timed(self, last: cl.Event) -> list:
        return self._chains.pop(last.int_ptr, [last])


def timed_events(pass_obj, event: cl.Event) -> list:
    """The commands that ``event`` (what ``pass_obj.run`` returned) stands for, for timing."""
    chain = getattr(pass_obj, "chain", None)
    return chain.timed(event) if isinstance(chain, EventChain) else [event]




@dataclass
class PassContext:
    """Everything a pass needs on one device for one frame size. ``records`` holds this
    frame's host-side records by image name (the region the compaction found, read back by
    the executor right after its producer), for the passes that declare them as inputs."""

    queue: cl.CommandQueue
    programs: ProgramCache
    width: int
    height: int
    camera: cl.Buffer  # struct Camera
    scene: Any = None  # geometry.SceneBuffers, for passes that trace rays
    settings: Any = None  # RenderSettings
    features: Mapping[str, object] = field(default_factory=dict)
    records: dict = field(default_factory=dict)
    memo: dict = field(default_factory=dict)  # what a pass makes once for this stage (bound kernels)
    local: tuple[int, int] | None = None  # the work-group shape; None: local_size(the queue's device)

    def __post_init__(self):
        if self.local is None:
            self.local = local_size(self.queue.device) if self.queue is not None else LOCAL_SIZE

    @property
    def context(self) -> cl.Context:
        return self.queue.context


def global_size(width: int, height: int, local=LOCAL_SIZE) -> tuple[int, int]:
    """The image size rounded up to whole work-groups (kernels guard the overhang)."""
    return (math.ceil(width / local[0]) * local[0], math.ceil(height / local[1]) * local[1])


def launch(
    kernel: cl.Kernel,
    ctx: PassContext,
    args: Sequence[Any],
    wait_for: Sequence[cl.Event] | None = None,
) -> cl.Event:
    """Enqueue a 2D image kernel over the whole frame and return its event."""
    kernel.set_args(*args)
    return cl.enqueue_nd_range_kernel(
        ctx.queue,
        kernel,
        global_size(ctx.width, ctx.height, ctx.local),
        ctx.local,
        wait_for=list(wait_for) if wait_for else None,
    )


def allocate(context: cl.Context, ports: Sequence[Port], width: int, height: int) -> dict[str, cl.Buffer]:
    """One device buffer per port, allocated once per frame size."""
    return {
        p.name: cl.Buffer(context, cl.mem_flags.READ_WRITE, size=max(p.nbytes(width, height), 4))
        for p in ports
    }
