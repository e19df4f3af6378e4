"""The registry of SSR methods: one entry a method, read by everything that depends on it.

The command line (``--ssr-method``), ``RenderSettings``, the SSR and compaction passes, the
cost model of ``--adapt``, the sweep and the numpy reference all look a method up here, so a
new method is one :class:`SsrMethod` entry plus its kernel in ``kernels/ssr.cl`` (and its
numpy march in ``ssr_cl.ssr_reference``). No OpenCL here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Mapping

from ssr_cl.errors import UsageError
from ssr_cl.ssr_params import SsrParams

INF = math.inf


def _linear_steps(params: SsrParams) -> float:
    ratio = params.max_distance / params.step_length  # may be inf (max_distance = inf)
    return float(params.max_steps if ratio >= params.max_steps else min(math.ceil(ratio), params.max_steps))


def _linear_reach(params: SsrParams) -> float:
    return min(params.max_distance, params.max_steps * params.step_length)


@dataclass(frozen=True)
class SsrMethod:
    """One SSR method.

    name            the ``--ssr-method`` value, the cost-model key and the sweep's label
    kernel          its scalar kernel in ``kernels/ssr.cl`` (one pixel a work-item)
    vector_kernel   a kernel over 8 pixels a work-item for CPU devices, or None
    sweep_axis      the parameter the sweep varies along the method's cost axis
    converged       the parameters of a converged march of this method (the sweep's reference)
    steps           nominal march steps a ray (the cost model's ``n_eff``)
    reach           metres a reflected ray can travel, before the far-plane clamp (compaction's
                    reachable rows)
    reference       the name of its numpy march in ``ssr_reference`` (a method of ``_Frame``)
    pyramid         True when it marches through the min-max depth pyramid of the ``hiz`` pass
                    (built on the SSR device: the pass runs wherever the march runs)
    vector_segments the 8-pixel segments a work-item of ``vector_kernel`` marches together
                    (its ``-DHIZ_BUNDLES``)
    """

    name: str
    kernel: str
    vector_kernel: str | None
    sweep_axis: str
    converged: Mapping[str, float] = field(default_factory=dict)
    steps: Callable[[SsrParams], float] = lambda p: float(p.max_steps)
    reach: Callable[[SsrParams], float] = lambda p: p.max_distance
    reference: str = ""
    description: str = ""
    pyramid: bool = False
    vector_segments: int = 1


REGISTRY: dict[str, SsrMethod] = {
    m.name: m
    for m in (
        SsrMethod(
            "linear", kernel="ssr_linear", vector_kernel="ssr_linear8", sweep_axis="step_length",
            converged={"step_length": 0.005, "stride": 1.0, "max_distance": INF, "max_steps": 4096},
            steps=_linear_steps, reach=_linear_reach, reference="linear",
            description="the paper's view-space march (RayStepLength, MaxDistance)",
        ),
        SsrMethod(
            "dda", kernel="ssr_dda", vector_kernel=None, sweep_axis="stride",
            converged={"step_length": 0.05, "stride": 1.0, "max_distance": INF, "max_steps": 4096},
            reference="dda",  # rays also stop at the screen edge: the cost model's b absorbs it
            description="McGuire and Mara's screen-space DDA (stride pixels a step)",
        ),
        SsrMethod(
            "hiz", kernel="ssr_hiz", vector_kernel="ssr_hiz8", sweep_axis="max_steps",
            converged={"step_length": 0.05, "stride": 1.0, "max_distance": INF, "max_steps": 4096},
            reference="pixels",  # the numpy mirror visits every pixel: the pyramid must not change it
            description="hierarchical traversal of a min-max depth pyramid (Hi-Z, Uludag 2014)",
            pyramid=True, vector_segments=2,
        ),
    )
}

METHODS: tuple[str, ...] = tuple(REGISTRY)
# The default of --ssr-method: hiz finds more of what the reflection shows (no streaks, bands
# or dotted misses) in less time than linear or dda at every sweep point measured (docs/results.md).
DEFAULT_METHOD = "hiz"


def method(name: str) -> SsrMethod:
    """The registry entry of ``name``; a one-line UsageError names the known methods."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise UsageError(f"unknown SSR method {name!r} (choose {', '.join(METHODS)})") from None


def march_reach(params: SsrParams, name: str, far: float) -> float:
    """Metres a reflected ray of method ``name`` can travel, never past twice the far plane."""
    reach = method(name).reach(params)
    return float(min(reach, 2.0 * far)) if math.isfinite(reach) else float(2.0 * far)
