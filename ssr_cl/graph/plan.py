"""The frame graph compiled into a plan: the steps one executor runs, on any number of devices.

The default graph is data (``DEFAULT_GRAPH``): one ``Node`` a pass, with the device role it runs
on by default and the inputs it may take from the previous frame (a *history edge*: the
paper's pipelining, where frame N merges the reflection of frame N-1). Images are connected by
name: an image is written by exactly one pass (its producer) and read by any number.
``compile_graph`` needs no device. From the passes' declared ports, the images the caller
reads back, a placement (pass or role -> device key) and the lag, it

1. validates: every input has a producer, no image has two, no cycle, and a consumer's port
   has the layout of its producer's (a one-line ``GraphError`` names both);
2. culls the passes whose outputs nobody needs (Filament's FrameGraph does the same) and says
   why;
3. orders the rest topologically, keeping the order of ``DEFAULT_GRAPH`` among equals (a
   history edge orders too, unless the devices are contexts of one device, whose work is
   then grouped: ``group_by_device``);
4. inserts the steps that move data: ``ReadRecord`` of a record (the compaction's region,
   read on the host, a blocking read) just before the first step that needs it (a pass that
   reads it, a copy it bounds), so that the device has the steps between queued while the host
   waits for it; a ``Copy`` on every edge whose producer and
   consumer sit on different devices (the Shared Data crossing of the paper), with the part
   of the image it carries, the destination's fill and its lag (a lag-1 copy uploads the
   previous frame's image; the ``Stash`` after its producer downloads this frame's), and a
   ``ReadBack`` of every wanted image on the home device.

``ssr_cl.executor.FrameExecutor`` runs the steps as they are; no pass is special to it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Mapping, Sequence

from ssr_cl.graph.images import IMAGES, Port

HOME = "main"  # the device key of the home device (G-buffer, merge, read-back) by default


@dataclass(frozen=True)
class Node:
    """A pass in the graph, the device role it runs on unless placed, and its history inputs."""

    pass_name: str
    role: str = "main"
    history: tuple[str, ...] = ()  # inputs that, at lag 1, come from the previous frame


# The paper's render graph: Geometry, Lighting, (pack and compact for Shared Data), SSR, Merging;
# plus the ray-traced reference that measures the error. In a hybrid run the role "ssr" is the
# second device; merge may read the reflection of the previous frame (lag 1).
DEFAULT_GRAPH: tuple[Node, ...] = (
    Node("gbuffer"),
    Node("lighting"),
    Node("pack"),
    Node("compact"),
    Node("hiz", role="ssr"),  # the depth pyramid of the hiz method, where the march runs
    Node("mips", role="ssr"),  # the colour pyramid of glossy reflections, likewise
    Node("ssr", role="ssr"),
    Node("merge", history=("ssr",)),
    Node("reference"),
)


@dataclass(frozen=True)
class RunPass:
    pass_name: str
    device: str  # a device key of the placement


@dataclass(frozen=True)
class Copy:
    """Copy one image from the device that produced it to a device that reads it, through
    host staging memory. ``region``: the ``Region`` field that bounds it (None: whole image);
    ``fill``: the destination's value outside that part; ``lag`` 1: the destination gets the
    image of the previous frame (a history edge)."""

    image: str
    src: str
    dst: str
    region: str | None = None
    fill: Any = None
    lag: int = 0


Transfer = Copy  # the name of earlier releases


@dataclass(frozen=True)
class Stash:
    """Download this frame's image of a history edge (``copy``, lag 1) into its staging slot,
    right after its producer: the next frame's ``copy`` uploads it. A lag-1 ``Copy`` only
    uploads; its download is this step, so that the two may sit apart in the plan."""

    copy: Copy

    @property
    def image(self) -> str:
        return self.copy.image


@dataclass(frozen=True)
class ReadRecord:
    """Read a small record to the host right after its producer (a sync point on ``device``)."""

    image: str
    device: str


@dataclass(frozen=True)
class ReadBack:
    """Read a wanted image back to the host from the home device."""

    image: str
    device: str


Step = RunPass | Copy | Stash | ReadRecord | ReadBack


@dataclass(frozen=True)
class Plan:
    steps: tuple[Step, ...]
    producers: Mapping[str, str]  # image -> pass name
    devices: Mapping[str, str]  # pass name -> device key (the passes that run)
    culled: tuple[str, ...] = field(default=())
    cull_reasons: Mapping[str, str] = field(default_factory=dict)
    ports: Mapping[str, Port] = field(default_factory=dict)  # image -> its producer's port
    home: str = HOME
    lag: int = 0
    wanted: tuple[str, ...] = ()
    inputs: Mapping[str, tuple[str, ...]] = field(default_factory=dict)  # pass -> images it reads
    grouped: bool = False  # compiled with group_by_device: each device's work of a frame together

    # Derived once (the plan is frozen): the executor asks for these every frame, and walking
    # the steps each time cost ~0.1 ms a frame of host time (cProfile on an H100 host).
    @cached_property
    def read_back(self) -> tuple[str, ...]:
        """The images this plan reads back to the host (its ``ReadBack`` steps)."""
        return tuple(s.image for s in self.steps if isinstance(s, ReadBack))

    @cached_property
    def passes(self) -> tuple[str, ...]:
        return tuple(s.pass_name for s in self.steps if isinstance(s, RunPass))

    @cached_property
    def transfers(self) -> tuple[Copy, ...]:
        return tuple(s for s in self.steps if isinstance(s, Copy))

    @property
    def copies(self) -> tuple[Copy, ...]:
        return self.transfers

    @cached_property
    def device_keys(self) -> tuple[str, ...]:
        """The devices the plan runs on, home first."""
        keys = dict.fromkeys([self.home, *self.devices.values()])
        return tuple(keys)

    @cached_property
    def lagged_passes(self) -> frozenset[str]:
        """Passes whose results the home device takes from the previous frame."""
        return frozenset(self.producers[c.image] for c in self.transfers if c.lag)

    def passes_on(self, device: str) -> tuple[str, ...]:
        return tuple(p for p in self.passes if self.devices[p] == device)


class GraphError(ValueError):
    """The graph is inconsistent (a programming error, not a user error)."""


def _names_and_ports(entries) -> tuple[tuple[str, ...], dict[str, Port]]:
    names, declared = [], {}
    for e in entries:
        if isinstance(e, Port):
            names.append(e.name)
            declared[e.name] = e
        else:
            names.append(str(e))
    return tuple(names), declared


def compile_graph(
    ports: Mapping[str, tuple[Sequence, Sequence]],
    wanted: Sequence[str],
    placement: Mapping[str, str] | None = None,
    graph: Sequence[Node] = DEFAULT_GRAPH,
    *,
    lag: int = 0,
    home: str | None = None,
    read_back: Sequence[str] | None = None,
    group_by_device: bool = False,
) -> Plan:
    """Compile ``graph`` for one frame.

    ``ports`` maps each available pass name to its (inputs, outputs): image names or ``Port``
    objects (then their layouts are checked against the producer's); nodes of ``graph`` whose
    pass is absent are left out (a scene without reflections has no ``ssr`` pass). ``wanted``
    are the images the caller reads back, on the home device. ``placement`` maps a pass name
    or a role to a device key (a pass name wins; default: everything on the home device, whose
    key is ``home``, else ``placement["main"]``, else ``"main"``). ``lag`` 1 turns the history
    inputs that cross devices into copies of the previous frame. ``read_back`` (default: all
    of ``wanted``) are the wanted images that get a ``ReadBack`` step; the others are still
    made (and copied home) but stay on the device (a benchmark's "no output" mode).

    ``group_by_device``: order each device's work of a frame together where it can, for device
    keys that are contexts of one physical device, which take turns on it (each switch idles
    it: ~30-140 us on an H200, docs/gpu.md). A history edge then does not order its consumer
    after its producer (the consumer uploads the previous frame's image), and among the passes
    ready to run those on the device of the last one come first: at lag 1 the home device's
    merge runs right after its lighting, before the SSR device's passes, not after them.
    """
    if lag not in (0, 1):
        raise GraphError(f"lag must be 0 or 1, got {lag!r}")
    placement = dict(placement or {})
    home = home or placement.get("main", HOME)
    nodes = [n for n in graph if n.pass_name in ports]
    unknown = sorted(set(ports) - {n.pass_name for n in nodes})
    if unknown:
        raise GraphError(f"passes {unknown} are not nodes of the graph")
    device_of = {n.pass_name: placement.get(n.pass_name, placement.get(n.role, home)) for n in nodes}
    node_of = {n.pass_name: n for n in nodes}

    inputs: dict[str, tuple[str, ...]] = {}
    outputs: dict[str, tuple[str, ...]] = {}
    declared_in: dict[str, dict[str, Port]] = {}
    table: dict[str, Port] = {}
    producers: dict[str, str] = {}
    for n in nodes:
        inputs[n.pass_name], declared_in[n.pass_name] = _names_and_ports(ports[n.pass_name][0])
        outputs[n.pass_name], declared_out = _names_and_ports(ports[n.pass_name][1])
        for image in outputs[n.pass_name]:
            if image in producers:
                raise GraphError(f"image {image!r} written by {producers[image]} and {n.pass_name}")
            producers[image] = n.pass_name
            table[image] = declared_out.get(image) or IMAGES.get(image) or Port(image, 1)

    # Culling: walk back from the wanted images through the inputs of the passes needed.
    missing = [w for w in wanted if w not in producers]
    if missing:
        raise GraphError(f"no pass writes the wanted images {missing}")
    needed: set[str] = set()
    stack = [producers[w] for w in wanted]
    while stack:
        name = stack.pop()
        if name in needed:
            continue
        needed.add(name)
        for image in inputs[name]:
            if image not in producers:
                raise GraphError(f"pass {name} reads {image!r}, which no pass writes")
            mine = declared_in[name].get(image)
            theirs = table[image]
            if mine is not None and mine.layout != theirs.layout:
                raise GraphError(
                    f"pass {name} reads {image!r} as {mine.describe_layout()}, but "
                    f"{producers[image]} writes it as {theirs.describe_layout()}")
            stack.append(producers[image])

    def history_edge(consumer: str, image: str) -> bool:
        return (lag == 1 and image in node_of[consumer].history
                and device_of[producers[image]] != device_of[consumer])

    # Topological order (Kahn), graph order among the ready passes (with group_by_device, the
    # last pass's device first). A history edge orders too, unless grouping: its download (the
    # Stash) follows the producer, and its copy then uploads the previous frame's image.
    rank = {n.pass_name: i for i, n in enumerate(nodes)}
    deps = {p: {producers[i] for i in inputs[p] if not (group_by_device and history_edge(p, i))}
            for p in needed}
    order: list[str] = []
    while deps:
        ready = [p for p, d in deps.items() if not d]
        if not ready:
            raise GraphError(f"cycle among passes {sorted(deps)}")
        last = device_of[order[-1]] if order else home
        first = min(ready, key=lambda p: (group_by_device and device_of[p] != last, rank[p]))
        order.append(first)
        del deps[first]
        for d in deps.values():
            d.discard(first)

    lagged = {producers[i] for p in order for i in inputs[p] if history_edge(p, i)}
    has_region = any(table[i].record for p in order for i in outputs[p])

    def copy(image: str, src: str, dst: str, late: bool) -> Copy:
        port = table[image]
        region = port.crossing if has_region else None
        return Copy(image, src, dst, region, port.fill if region else None, 1 if late else 0)

    # the history copies: of each consumer's history inputs, and the lagged passes' wanted
    # images that come home (image -> the Copy); each is downloaded by a Stash after its producer
    history: dict[tuple[str, str], Copy] = {}
    for p in order:
        for image in inputs[p]:
            if history_edge(p, image):
                history.setdefault((image, device_of[p]), copy(image, device_of[producers[image]], device_of[p],
                                                               True))
    for w in wanted:
        read_at_home = any(device_of[p] == home and w in inputs[p] and not history_edge(p, w) for p in order)
        if producers[w] in lagged and device_of[producers[w]] != home and not read_at_home:
            history.setdefault((w, home), copy(w, device_of[producers[w]], home, True))

    steps: list[Step] = []
    resident: dict[str, set[str]] = {}  # image -> devices holding a valid copy
    uploaded: set[tuple[str, str]] = set()  # the history copies placed
    unread: list[ReadRecord] = []  # records made and not read yet

    def add(step: Step, needs_record: bool) -> None:
        if needs_record:
            steps.extend(unread)
            unread.clear()
        steps.append(step)

    def bounded(c: Copy) -> bool:  # a copy of this frame's image the region bounds
        return c.region is not None and not c.lag

    for p in order:
        dst = device_of[p]
        for image in inputs[p]:
            if table[image].record:
                continue  # records reach every device through the host
            if (image, dst) in history:
                if (image, dst) not in uploaded:
                    add(history[(image, dst)], False)  # the previous frame's image and part
                    uploaded.add((image, dst))
                continue
            if dst in resident[image]:
                continue
            c = copy(image, device_of[producers[image]], dst, False)
            add(c, bounded(c))
            resident[image].add(dst)
        add(RunPass(p, dst), any(table[i].record for i in inputs[p]))
        for image in outputs[p]:
            resident[image] = {dst}
            if table[image].record:
                unread.append(ReadRecord(image, dst))
        for (image, _), c in history.items():
            if image in outputs[p]:
                add(Stash(c), c.region is not None)  # this frame's image, its part
    for w in wanted:  # what the caller reads back comes home; a lagged pass's of the last frame
        if (w, home) in history:
            if (w, home) not in uploaded:
                add(history[(w, home)], False)
                uploaded.add((w, home))
        elif home not in resident[w]:
            c = copy(w, device_of[producers[w]], home, False)
            add(c, bounded(c))
            resident[w].add(home)
    steps.extend(unread)  # the frame's header carries the region
    read_back = tuple(wanted) if read_back is None else tuple(read_back)
    stray = [r for r in read_back if r not in wanted]
    if stray:
        raise GraphError(f"read-back images {stray} are not wanted")
    steps.extend(ReadBack(w, home) for w in wanted if w in read_back)

    culled = tuple(n.pass_name for n in nodes if n.pass_name not in needed)
    reasons = {}
    for name in culled:
        outs = outputs[name]
        reasons[name] = (f"nothing reads {', '.join(outs)} and it is not read back" if outs
                         else "it writes nothing")
    return Plan(tuple(steps), producers, {p: device_of[p] for p in order}, culled, reasons,
                {i: table[i] for i in producers}, home, lag, tuple(wanted),
                {p: inputs[p] for p in order}, group_by_device)
