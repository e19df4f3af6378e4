"""The frame graph: which pass runs on which device, and which images cross between devices.

The default graph is data (``DEFAULT_GRAPH``): one ``Node`` a pass, naming the pass and the role
of the device it runs on. Images are connected by name: an image is written by exactly one
pass (its producer) and read by any number. ``compile_graph`` needs no device: from the passes'
declared ports, the images the caller wants and the placement of roles on devices, it

1. validates (every input has a producer, no image has two, no cycle),
2. culls passes whose outputs nobody needs (Filament's FrameGraph does the same),
3. orders the rest topologically, keeping the order of ``DEFAULT_GRAPH`` among equals,
4. inserts a ``Transfer`` step on every edge whose producer and consumer sit on different
   devices: the visible Shared Data crossing of the paper.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Sequence


@dataclass(frozen=True)
class Node:
    """A pass in the graph and the device role it runs on ("main" or "ssr")."""

    pass_name: str
    role: str = "main"


# The paper's render graph: Geometry, Lighting, (pack and compact for Shared Data), SSR, Merging;
# plus the ray-traced reference that measures the error. SSR is the only pass on the SSR device.
DEFAULT_GRAPH: tuple[Node, ...] = (
    Node("gbuffer"),
    Node("lighting"),
    Node("pack"),
    Node("compact"),
    Node("ssr", role="ssr"),
    Node("merge"),
    Node("reference"),
)


@dataclass(frozen=True)
class RunPass:
    pass_name: str
    device: str  # a device key of the placement ("main", "ssr" or both the same)


@dataclass(frozen=True)
class Transfer:
    """Copy one image from the device that produced it to a device that reads it."""

    image: str
    src: str
    dst: str


@dataclass(frozen=True)
class Plan:
    steps: tuple[RunPass | Transfer, ...]
    producers: Mapping[str, str]  # image -> pass name
    devices: Mapping[str, str]  # pass name -> device key
    culled: tuple[str, ...] = field(default=())

    @property
    def passes(self) -> tuple[str, ...]:
        return tuple(s.pass_name for s in self.steps if isinstance(s, RunPass))

    @property
    def transfers(self) -> tuple[Transfer, ...]:
        return tuple(s for s in self.steps if isinstance(s, Transfer))


class GraphError(ValueError):
    """The graph is inconsistent (a programming error, not a user error)."""


def compile_graph(
    ports: Mapping[str, tuple[Sequence[str], Sequence[str]]],
    wanted: Sequence[str],
    placement: Mapping[str, str] | None = None,
    graph: Sequence[Node] = DEFAULT_GRAPH,
) -> Plan:
    """Compile ``graph`` for one frame.

    ``ports`` maps each available pass name to its (input image names, output image names);
    nodes of ``graph`` whose pass is absent are left out (a scene without reflections has no
    ``ssr`` pass). ``wanted`` are the images the caller reads back. ``placement`` maps a role
    to a device key (default: every role on "main").
    """
    placement = dict(placement or {})
    nodes = [n for n in graph if n.pass_name in ports]
    device_of = {n.pass_name: placement.get(n.role, "main") for n in nodes}

    producers: dict[str, str] = {}
    for n in nodes:
        for image in ports[n.pass_name][1]:
            if image in producers:
                raise GraphError(f"image {image!r} written by {producers[image]} and {n.pass_name}")
            producers[image] = n.pass_name

    # Culling: walk back from the wanted images through the inputs of the passes needed.
    needed: set[str] = set()
    stack = [producers[w] for w in wanted if w in producers]
    missing = [w for w in wanted if w not in producers]
    if missing:
        raise GraphError(f"no pass writes the wanted images {missing}")
    while stack:
        name = stack.pop()
        if name in needed:
            continue
        needed.add(name)
        for image in ports[name][0]:
            if image not in producers:
                raise GraphError(f"pass {name} reads {image!r}, which no pass writes")
            stack.append(producers[image])

    # Topological order (Kahn), graph order among the ready passes.
    rank = {n.pass_name: i for i, n in enumerate(nodes)}
    deps = {p: {producers[i] for i in ports[p][0]} for p in needed}
    order: list[str] = []
    while deps:
        ready = sorted((p for p, d in deps.items() if not d), key=rank.__getitem__)
        if not ready:
            raise GraphError(f"cycle among passes {sorted(deps)}")
        first = ready[0]
        order.append(first)
        del deps[first]
        for d in deps.values():
            d.discard(first)

    steps: list[RunPass | Transfer] = []
    resident: dict[str, set[str]] = {}  # image -> devices holding a valid copy
    for p in order:
        dst = device_of[p]
        for image in ports[p][0]:
            if dst not in resident[image]:
                steps.append(Transfer(image, device_of[producers[image]], dst))
                resident[image].add(dst)
        steps.append(RunPass(p, dst))
        for image in ports[p][1]:
            resident[image] = {dst}
    main = placement.get("main", "main")
    for w in wanted:  # what the caller reads back comes home to the main device
        if main not in resident[w]:
            steps.append(Transfer(w, device_of[producers[w]], main))
            resident[w].add(main)

    culled = tuple(n.pass_name for n in nodes if n.pass_name not in needed)
    return Plan(tuple(steps), producers, {p: device_of[p] for p in order}, culled)

