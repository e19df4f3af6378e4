"""Packs: the images one edge carries together, back to back in one buffer on each side.

A hybrid frame carries the SSR inputs from the main device to the SSR device (depth, normal,
material, colour, and with re-shading f0 and the shadow mask), each bounded by the same part of
the frame (``crossing="reach_rows"``). Copied one by one, that is a download and an upload an
image: 12 commands a frame, and each copy command costs the host tens of microseconds (~40 us on
an NVIDIA H100 host, ``docs/gpu.md``), where the one-GPU hybrid frame is the host's time.

A ``Pack`` lays those images out back to back, each at an offset aligned for a sub-buffer, in one
device buffer on the source and on the destination (the images are sub-buffers of it,
``stage.DeviceStage``) and in one host staging array a slot (``transfer.Staging``). A frame that
carries them whole moves them with one download and one upload; a frame whose region carries
only some rows copies each image on its own, as before, so no frame moves more bytes.

Which copies may be packed: the lag-0 copies of an edge that the executor downloads together
(``same_edge_copies``: the source runs no pass between them, so every image is final at the
first), of planar images with the same ``crossing`` and nothing to fill. No OpenCL here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

from ssr_cl.graph.images import Port
from ssr_cl.graph.plan import Copy, Plan, RunPass

Edge = tuple[str, str]


@dataclass(frozen=True)
class Pack:
    """The images ``names`` of edge ``src -> dst``, at byte ``offsets`` (multiples of the
    alignment) of one buffer of ``nbytes``."""

    src: str
    dst: str
    names: tuple[str, ...]
    offsets: tuple[int, ...]
    sizes: tuple[int, ...]
    nbytes: int

    @property
    def edge(self) -> Edge:
        return (self.src, self.dst)

    @property
    def label(self) -> str:
        """A name for its copies in the trace: the images it carries."""
        return "+".join(self.names)

    def places(self):
        """(name, offset, size) of each image."""
        return zip(self.names, self.offsets, self.sizes)


def same_edge_copies(steps, index: int) -> list[Copy]:
    """The lag-0 copies along the edge of ``steps[index]`` (a copy) from there on whose source
    image is final by then: up to the next pass the source device runs (which could write one)."""
    first = steps[index]
    out = []
    for step in steps[index:]:
        if isinstance(step, RunPass) and step.device == first.src:
            break
        if isinstance(step, Copy) and step.lag == 0 and (step.src, step.dst) == (first.src, first.dst):
            out.append(step)
    return out


def packable(port: Port, copy: Copy) -> bool:
    """A planar image (not a list, record or pyramid) whose copy fills nothing."""
    return (copy.fill is None and not port.per_segment and port.elements is None
            and not port.record and not port.pyramid)


def edge_groups(plan: Plan) -> dict[Edge, tuple[str, ...]]:
    """Per edge of ``plan``: the images its first batch of copies can carry as one pack (the
    largest set of packable copies with one ``crossing``; at least two images), in plan order."""
    groups: dict[Edge, tuple[str, ...]] = {}
    seen: set[Edge] = set()
    for index, step in enumerate(plan.steps):
        if not isinstance(step, Copy) or step.lag != 0 or (step.src, step.dst) in seen:
            continue
        seen.add((step.src, step.dst))
        by_crossing: dict[str | None, list[str]] = {}
        for c in same_edge_copies(plan.steps, index):
            if packable(plan.ports[c.image], c):
                by_crossing.setdefault(c.region, []).append(c.image)
        best = max(by_crossing.values(), key=len, default=[])
        if len(best) >= 2:
            groups[(step.src, step.dst)] = tuple(best)
    return groups


def common_groups(plans: Iterable[Plan]) -> dict[Edge, tuple[str, ...]]:
    """The packs every plan that carries an edge agrees on (the images are allocated once, for
    all the plans an executor runs): an edge whose plans group its images differently is not
    packed, nor is a pack that shares an image with another pack on one of its devices."""
    plans = list(plans)
    agreed: dict[Edge, tuple[str, ...]] = {}
    refused: set[Edge] = set()
    for plan in plans:
        groups = edge_groups(plan)
        for edge in {(c.src, c.dst) for c in plan.transfers if c.lag == 0}:
            group = groups.get(edge)
            if edge in refused:
                continue
            if group is None or agreed.get(edge, group) != group:
                refused.add(edge)
                agreed.pop(edge, None)
            else:
                agreed[edge] = group
    owner: dict[tuple[str, str], Edge] = {}  # (device, image) -> the pack's edge
    out: dict[Edge, tuple[str, ...]] = {}
    for edge, names in agreed.items():
        slots = [(device, n) for device in edge for n in names]
        if any(s in owner for s in slots):
            continue
        owner.update(dict.fromkeys(slots, edge))
        out[edge] = names
    return out


def layout(edge: Edge, names: Sequence[str], ports: Mapping[str, Port], width: int, height: int,
           align: int) -> Pack:
    """The pack of ``names`` on ``edge``: each image at the next multiple of ``align`` bytes (a
    sub-buffer's origin must be a multiple of both devices' ``MEM_BASE_ADDR_ALIGN``)."""
    if align <= 0:
        raise ValueError(f"alignment {align} must be positive")
    offsets, sizes, at = [], [], 0
    for name in names:
        size = max(ports[name].nbytes(width, height), 4)
        offsets.append(at)
        sizes.append(size)
        at += -(-size // align) * align
    return Pack(edge[0], edge[1], tuple(names), tuple(offsets), tuple(sizes), max(at, align))
