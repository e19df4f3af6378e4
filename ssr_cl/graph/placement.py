"""Placement as data: which device each pass runs on (``--place PASS=SPEC``), and the
placements of the policies. No OpenCL here; SPECs are resolved to devices by ``ssr_cl.devices``.

A placement maps a pass name to a *device key*: ``"main"`` is the home device (it renders
what is not placed elsewhere and reads every output back), ``"ssr"`` the second device of
``--mode hybrid`` (``--ssr-device``), and a device given by ``--place`` is keyed after its
``P:D`` index as ``pPdD`` (``p0d2``: EXR attribute names use ``:`` as their separator). ``--mode hybrid --ssr-device X`` is the shortcut of ``--place ssr=X``.
"""

from __future__ import annotations

from typing import Iterable, Mapping

from ssr_cl.errors import UsageError
from ssr_cl.graph.plan import DEFAULT_GRAPH, HOME

PASSES: tuple[str, ...] = tuple(n.pass_name for n in DEFAULT_GRAPH)
SSR_KEY = "ssr"  # the device key of --ssr-device


def parse_place(items: Iterable[str] | None) -> dict[str, str]:
    """``["ssr=0:1", "reference=cpu"]`` -> ``{"ssr": "0:1", "reference": "cpu"}`` (SPECs as
    given). A malformed item, an unknown pass or a pass placed twice is a one-line error."""
    placed: dict[str, str] = {}
    for item in items or ():
        name, sep, spec = str(item).partition("=")
        name, spec = name.strip(), spec.strip()
        if not sep or not name or not spec:
            raise UsageError(f"--place {item!r}: use PASS=SPEC, for example ssr=0:1")
        if name not in PASSES:
            raise UsageError(f"--place {item!r}: unknown pass {name!r} (passes: {', '.join(PASSES)})")
        if name in placed:
            raise UsageError(f"--place {item!r}: pass {name} is placed twice")
        placed[name] = spec
    return placed


def policy_placement(hybrid: bool, place: Mapping[str, str] | None = None) -> dict[str, str]:
    """The placement of a policy: ``place`` (pass -> device key) and, for hybrid, the SSR pass
    on the second device unless ``place`` puts it elsewhere."""
    placement = dict(place or {})
    if hybrid:
        placement.setdefault("ssr", SSR_KEY)
    return {p: d for p, d in placement.items() if d != HOME}


def describe_placement(placement: Mapping[str, str]) -> str:
    """``ssr=ssr, reference=0:2`` (or ``all on main``) for logs and headers."""
    return ", ".join(f"{p}={d}" for p, d in sorted(placement.items())) or f"all on {HOME}"
