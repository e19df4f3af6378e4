"""SSR parameters and status codes: a record, no OpenCL (the graph, adapt, mode-choice and
settings modules read it without a device).

``SsrParams`` is the one holder of the march parameters and their defaults: the command line,
``RenderSettings``, ``--adapt`` and the sweep build one, and the SSR pass turns it into kernel
arguments (``kernel_args``, in the order of ``SSR_KERNEL_ARGS`` in ``kernels/ssr.cl``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Mapping

import numpy as np

from ssr_cl.errors import UsageError

STATUS_SKIPPED = 0  # miss/background, rougher than the cut-off, normal facing away, invalid
STATUS_HIT = 1
STATUS_OFFSCREEN = 2  # left the screen or the view frustum (near/far planes)
STATUS_MAX_DISTANCE = 3  # marched max_distance without a hit
STATUS_STEP_CAP = 4  # max_steps reached before max_distance (or the ray's end)
STATUS_BACKFACE = 5  # hit rejected: dot(N_hit, R) > 0
STATUS_REJECTED = 6  # hit rejected: background or invalid normal at the hit pixel
STATUS_NAMES = ("skipped", "hit", "offscreen", "max_distance", "step_cap", "backface", "rejected")

MAX_STEPS_LIMIT = 4096
MAX_REFINE_STEPS = 16


@dataclass(frozen=True)
class SsrParams:
    """SSR march parameters; the defaults live here and only here.

    step_length      linear: view-space step, metres (the paper's RayStepLength), > 0
    max_distance     ray length, metres (the paper's MaxDistance), > 0, may be ``inf``
    max_steps        hard cap on steps per ray, 1..4096 (rays stopped by it report status 4)
    thickness        depth-buffer thickness, metres, >= 0 (0: only a crossing counts); a
                     surface at depth d is thickness + thickness_depth * d thick
    roughness_cutoff pixels rougher than this are skipped, in [0, 1]
    edge_fade        confidence fades over this fraction of the screen at its edges, [0, 0.5]
    distance_fade    confidence fades over this fraction of max_distance at its end, [0, 1]
    stride           dda: pixels per step along the major axis, >= 1
    jitter           amplitude of a per-pixel offset of the samples, in steps, [0, 1]
    refine_steps     binary refinement steps after a hit, 0..16
    start_offset     origin pushed start_offset * depth along the normal, >= 0 (a fraction
                     of the pixel's depth: the depth buffer's precision grows with depth)
    self_hit         a candidate hit on a surface less than self_hit * its depth above the
                     march's own tangent plane (or below it) is skipped and the march goes
                     on, in [0, 1) (self-intersection at every angle and depth)
    thickness_depth  thickness grows by this fraction of the surface's depth, in [0, 1)
    seed             varies the jitter pattern (interleaved-gradient noise per pixel, shifted
                     per seed, period 64); an integer, e.g. the frame index
    """

    step_length: float = 0.05
    max_distance: float = 15.0
    max_steps: int = 300
    thickness: float = 0.07
    roughness_cutoff: float = 0.6
    edge_fade: float = 0.05
    distance_fade: float = 0.25
    stride: float = 1.0
    jitter: float = 1.0
    refine_steps: int = 4
    start_offset: float = 0.001
    self_hit: float = 0.005
    thickness_depth: float = 0.005
    seed: int = 0

    def __post_init__(self):
        def real(name):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise UsageError(f"SSR parameter {name} must be a number, got {v!r}")
            if math.isnan(v):
                raise UsageError(f"SSR parameter {name} must be a number, got NaN")
            return float(v)

        def integer(name):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise UsageError(f"SSR parameter {name} must be an integer, got {v!r}")
            return int(v)

        def check(ok, message):
            if not ok:
                raise UsageError(message)

        step = real("step_length")
        check(0 < step < math.inf, f"SSR step_length must be > 0 and finite (metres), got {step}")
        dist = real("max_distance")
        check(dist > 0, f"SSR max_distance must be > 0 (metres), got {dist}")
        steps = integer("max_steps")
        check(1 <= steps <= MAX_STEPS_LIMIT,
              f"SSR max_steps must be an integer in 1..{MAX_STEPS_LIMIT}, got {steps}")
        thick = real("thickness")
        check(0 <= thick < math.inf, f"SSR thickness must be >= 0 and finite (metres), got {thick}")
        rough = real("roughness_cutoff")
        check(0 <= rough <= 1, f"SSR roughness_cutoff must be in [0, 1], got {rough}")
        edge = real("edge_fade")
        check(0 <= edge <= 0.5, f"SSR edge_fade must be in [0, 0.5] (fraction of the screen), got {edge}")
        dfade = real("distance_fade")
        check(0 <= dfade <= 1, f"SSR distance_fade must be in [0, 1] (fraction of max_distance), got {dfade}")
        stride = real("stride")
        check(1 <= stride <= 1024, f"SSR stride must be in [1, 1024] (pixels), got {stride}")
        jitter = real("jitter")
        check(0 <= jitter <= 1, f"SSR jitter must be in [0, 1], got {jitter}")
        refine = integer("refine_steps")
        check(0 <= refine <= MAX_REFINE_STEPS,
              f"SSR refine_steps must be an integer in 0..{MAX_REFINE_STEPS}, got {refine}")
        offset = real("start_offset")
        check(0 <= offset < math.inf, f"SSR start_offset must be >= 0 and finite (a fraction of depth), got {offset}")
        self_hit = real("self_hit")
        check(0 <= self_hit < 1, f"SSR self_hit must be in [0, 1) (a fraction of depth), got {self_hit}")
        tdepth = real("thickness_depth")
        check(0 <= tdepth < 1, f"SSR thickness_depth must be in [0, 1) (a fraction of depth), got {tdepth}")
        seed = integer("seed")
        check(-2**31 <= seed < 2**31, f"SSR seed must be a 32-bit integer, got {seed}")

    @classmethod
    def from_mapping(cls, values: Mapping[str, object]) -> "SsrParams":
        """Build from a mapping of field names (unknown names are a UsageError)."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise UsageError(f"unknown SSR parameter {unknown[0]!r} (known: {', '.join(sorted(known))})")
        return cls(**values)

    def replace(self, **changes) -> "SsrParams":
        return replace(self, **changes)

    def as_dict(self) -> dict:
        return asdict(self)

    def kernel_args(self) -> list:
        """The scalar kernel arguments, in the order of SSR_KERNEL_ARGS in kernels/ssr.cl."""
        f32 = np.float32
        big = float(np.finfo(np.float32).max)
        dist = f32(self.max_distance) if self.max_distance <= big else f32(np.inf)
        return [
            f32(self.step_length), dist,
            np.int32(self.max_steps), f32(self.thickness), f32(self.roughness_cutoff),
            f32(self.edge_fade), f32(self.distance_fade), f32(self.stride), f32(self.jitter),
            np.int32(self.refine_steps), f32(self.start_offset), f32(self.self_hit),
            f32(self.thickness_depth), np.int32(self.seed),
        ]
