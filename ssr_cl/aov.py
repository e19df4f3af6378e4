"""Output groups (``--aov``): which EXR channel groups a render writes, and so reads back.

A group is named as on the command line (``beauty, Z, N, P, albedo, orm, id, direct,
emission, ssr, ref``; ``emission`` is written only by scenes with emissive materials); each is one image of the frame graph (``depth``, ``normal``...) and one channel group
of the EXR (``ssr_cl.exr.GROUPS``). The images of the groups asked for are the plan's wanted
images: they drive culling, so ``--aov Z`` runs the G-buffer only, and only they are read
back from the device. No OpenCL here.
"""

from __future__ import annotations

from ssr_cl.errors import UsageError

#: command-line group -> (render image, EXR channel group), in file order
AOV_GROUPS: dict[str, tuple[str, str]] = {
    "beauty": ("beauty", "beauty"),
    "Z": ("depth", "depth"),
    "N": ("normal", "normal"),
    "P": ("position", "position"),
    "albedo": ("albedo", "albedo"),
    "orm": ("orm", "orm"),
    "id": ("material", "id"),
    "direct": ("direct", "direct"),
    "emission": ("emission", "emission"),  # scenes with emissive materials only
    "ssr": ("ssr", "ssr"),
    "ref": ("ref", "ref"),
}


def parse_aov(text: str) -> tuple[str, ...]:
    """``"beauty,Z"`` -> ``("beauty", "Z")`` in file order; an unknown or empty name is a
    one-line ``UsageError``. ``"all"`` is every group (``ref`` only with ``--reference``,
    so it is left to the caller: see :func:`resolve`)."""
    names = [t.strip() for t in str(text).split(",")]
    if not any(names) or "" in names:
        raise UsageError(f"--aov {text!r}: give a comma list of {', '.join(AOV_GROUPS)}")
    if names == ["all"]:
        return tuple(AOV_GROUPS)
    unknown = [n for n in names if n not in AOV_GROUPS]
    if unknown:
        raise UsageError(f"--aov: unknown output group {unknown[0]!r} (choose from {', '.join(AOV_GROUPS)})")
    return tuple(g for g in AOV_GROUPS if g in names)


def check(aov: tuple[str, ...] | None, reference: bool) -> None:
    """Settings validation: known groups only, ``ref`` only with the reference pass."""
    if aov is None:
        return
    unknown = [n for n in aov if n not in AOV_GROUPS]
    if unknown:
        raise UsageError(f"--aov: unknown output group {unknown[0]!r} (choose from {', '.join(AOV_GROUPS)})")
    if "ref" in aov and not reference:
        raise UsageError("--aov ref: the reference group needs --reference")


def resolve(aov: tuple[str, ...] | None, reference: bool) -> tuple[str, ...]:
    """The groups a render writes: ``aov``, or by default all of them (``ref`` with
    ``--reference``). ``()`` writes nothing (the benchmark's output mode "none")."""
    if aov is None:
        return tuple(g for g in AOV_GROUPS if g != "ref" or reference)
    return tuple(g for g in AOV_GROUPS if g in aov)


#: groups that only some scenes make: absent from a frame (and a file) when its scene has none
OPTIONAL_IMAGES = frozenset({"emission"})


def images_of(groups) -> tuple[str, ...]:
    """The render images of ``groups``."""
    return tuple(AOV_GROUPS[g][0] for g in groups)


def exr_groups_of(groups) -> tuple[str, ...]:
    """The EXR channel groups (``ssr_cl.exr.GROUPS`` keys) of ``groups``."""
    return tuple(AOV_GROUPS[g][1] for g in groups)
