"""A compiled plan in words (``ssr-cl plan``) and as Graphviz (``ssr-cl plan --dot``).

No OpenCL here: the bytes are the image table's (``Port.nbytes``) at the given size; a copy
bounded by the compaction's region moves at most that.
"""

from __future__ import annotations

from typing import Mapping

from ssr_cl.graph.packing import edge_groups
from ssr_cl.graph.plan import Copy, Plan, ReadBack, ReadRecord, RunPass, Stash

_REGION_WORDS = {
    "reach_rows": "the rows the reflected rays can reach",
    "rows": "the reflective rows",
    "segments": "the listed segments",
}


def human_bytes(n: float) -> str:
    for unit, size in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{int(n)} B"


def copy_bytes(plan: Plan, width: int, height: int) -> dict[tuple[str, str], int]:
    """Bytes a frame at most, per crossing edge (source, destination)."""
    out: dict[tuple[str, str], int] = {}
    for c in plan.transfers:
        out[(c.src, c.dst)] = out.get((c.src, c.dst), 0) + plan.ports[c.image].nbytes(width, height)
    return out


def format_plan(plan: Plan, width: int, height: int, devices: Mapping[str, str] | None = None,
                title: str = "") -> str:
    """The steps, one a line: pass and device, copies with their bytes a frame and what bounds
    them, records, read-backs; then the passes culled and why, and the bytes per edge."""
    devices = dict(devices or {})
    lines = [title] if title else []
    lines.append("devices: " + ", ".join(f"{k} = {devices.get(k, k)}" for k in plan.device_keys))
    if plan.grouped:
        lines.append("order: each device's work of a frame together (its keys are contexts of one device; "
                     "on a GPU they take turns)")
    reads = []
    n = 0
    groups = edge_groups(plan)
    col = max([12, *(len(getattr(step, "pass_name", None) or getattr(step, "image", "")) for step in plan.steps)])
    for step in plan.steps:
        if isinstance(step, ReadBack):
            reads.append(step.image)
            continue
        n += 1
        if isinstance(step, RunPass):
            text = f"run  {step.pass_name:<{col}} on {step.device}"
        elif isinstance(step, Stash):
            c = step.copy
            text = (f"keep {c.image:<{col}} on {c.src}: this frame's, to the host for the next frame's copy to "
                    f"{c.dst} (lag 1)")
        elif isinstance(step, ReadRecord):
            text = f"read {step.image:<{col}} on {step.device}: a record to the host (sizes the launches, bounds the copies)"
        else:
            assert isinstance(step, Copy)
            size = human_bytes(plan.ports[step.image].nbytes(width, height))
            bound = f", only {_REGION_WORDS.get(step.region, step.region)}" if step.region else ""
            fill = ", the rest filled" if step.fill is not None else ""
            lag = ", of the previous frame (lag 1)" if step.lag else ""
            group = groups.get((step.src, step.dst), ())
            packed = f", in a pack of {len(group)}" if step.image in group and step.lag == 0 else ""
            text = (f"copy {step.image:<{col}} {step.src} -> {step.dst}: {size} a frame at most{bound}{fill}{lag}"
                    f"{packed}")
        lines.append(f"{n:3d}  {text}")
    if reads:
        total = sum(plan.ports[r].nbytes(width, height) for r in reads)
        lines.append(f"{n + 1:3d}  read back on {plan.home}: {', '.join(reads)} ({human_bytes(total)})")
    if plan.culled:
        lines.append("culled: " + "; ".join(f"{p} ({plan.cull_reasons.get(p, 'not needed')})"
                                            for p in plan.culled))
    edges = copy_bytes(plan, width, height)
    if edges:
        lines.append("copies a frame at most: " + ", ".join(
            f"{s} -> {d} {human_bytes(b)}" for (s, d), b in edges.items()))
        commands = {}
        for c in plan.transfers:
            edge = (c.src, c.dst)
            if not (c.lag == 0 and c.image in groups.get(edge, ()) and c.image != groups[edge][0]):
                commands[edge] = commands.get(edge, 0) + 1
        lines.append("copy commands a frame (a download and an upload each; a pack is one where the "
                     "frame carries it whole): " + ", ".join(
            f"{s} -> {d} {k}" for (s, d), k in commands.items()))
    else:
        lines.append("copies: none (every pass on one device)")
    return "\n".join(lines)


def plan_dot(plan: Plan, width: int, height: int, devices: Mapping[str, str] | None = None) -> str:
    """Graphviz: a cluster a device with its passes, an edge an image (dashed where it is
    copied between devices, labelled with its bytes a frame), the culled passes in grey."""
    devices = dict(devices or {})
    out = ["digraph plan {", '  rankdir=LR; node [shape=box, fontname="Helvetica"]; '
           'edge [fontname="Helvetica", fontsize=10];']
    for i, key in enumerate(plan.device_keys):
        out.append(f'  subgraph cluster_{i} {{ label="{key}: {devices.get(key, key)}"; style=rounded;')
        out += [f'    "{p}";' for p in plan.passes_on(key)]
        out.append("  }")
    out += [f'  "{p}" [style=dashed, color=grey, fontcolor=grey];' for p in plan.culled]
    copied = {(c.image, c.dst): c for c in plan.transfers}
    for consumer, images in plan.inputs.items():
        for image in images:
            producer = plan.producers[image]
            c = copied.get((image, plan.devices[consumer]))
            if c is None:
                out.append(f'  "{producer}" -> "{consumer}" [label="{image}"];')
            else:
                size = human_bytes(plan.ports[image].nbytes(width, height))
                lag = ", lag 1" if c.lag else ""
                out.append(f'  "{producer}" -> "{consumer}" [label="{image}\\n{size}{lag}", style=dashed];')
    out.append('  "read back" [shape=ellipse];')
    out += [f'  "{plan.producers[w]}" -> "read back" [label="{w}", color=grey];' for w in plan.read_back]
    out.append("}")
    return "\n".join(out) + "\n"
