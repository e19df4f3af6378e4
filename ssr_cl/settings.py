"""Render settings: one frozen dataclass, defaults in one place, built from the command line
or by library users. SSR parameters live in ``ssr_cl.ssr_params.SsrParams``, the methods in
``ssr_cl.ssr_methods``. No OpenCL here."""

from __future__ import annotations

from dataclasses import dataclass, field

from ssr_cl import aov as _aov
from ssr_cl.errors import UsageError
from ssr_cl.ssr_methods import DEFAULT_METHOD, METHODS
from ssr_cl.ssr_params import SsrParams

MODES = ("single", "hybrid", "auto")
#: OpenEXR compressions OpenImageIO writes (``--compression``); the default is measured in
#: docs/results.md "Output path"
COMPRESSIONS = ("none", "rle", "zips", "zip", "piz", "pxr24", "b44", "b44a", "dwaa", "dwab")


@dataclass(frozen=True)
class RenderSettings:
    mode: str = "single"
    ssr_method: str = DEFAULT_METHOD
    ssr: SsrParams = field(default_factory=SsrParams)
    reference: bool = False
    reference_spp: int = 1  # > 1: glossy pixels of the reference average GGX-sampled rays
    lag: int | None = None  # hybrid: 0 synchronous, 1 pipelined (None: 0 for stills)
    half: bool = False
    cone: bool = True  # glossy reflections read a colour pyramid over their cone (else the mirror ray's pixel)
    reshade: bool = True  # SSR shades the lights' highlights at each hit along the reflected ray (else the camera's colour)
    compact: bool = True  # SSR marches (and a hybrid frame copies) only what reflective pixels need
    fuse_pack: bool = True  # lighting packs the SSR inputs in its tail (else a pack pass reads them back); --place pack=... unfuses
    adapt: bool = False  # tune SSR parameters at run time to balance the devices (--adapt)
    ssr_debug: bool = False  # SSR also writes ssr_status, ssr_hit_px, ssr_steps (tests, sweeps)
    place: tuple[tuple[str, str], ...] = ()  # (pass, device key) of --place; the rest on main
    aov: tuple[str, ...] | None = None  # output groups written and read back (--aov); None: all
    compression: str = "zip"  # EXR compression (--compression)
    spp: int = 1  # --spp: jittered samples a pixel of the beauty (ssr_cl.antialias)

    def __post_init__(self):
        if self.mode not in MODES:
            raise UsageError(f"--mode {self.mode!r}: choose one of {', '.join(MODES)}")
        if self.ssr_method not in METHODS:
            raise UsageError(f"--ssr-method {self.ssr_method!r}: choose {' or '.join(METHODS)}")
        if not (isinstance(self.reference_spp, int) and 1 <= self.reference_spp <= 1024):
            raise UsageError(f"--reference-spp {self.reference_spp!r}: choose a whole number from 1 to 1024")
        if self.lag not in (None, 0, 1):
            raise UsageError(f"--lag {self.lag}: choose 0 or 1")
        if self.lag == 1 and self.mode == "single":
            # as --adapt: pipelining needs a second device
            raise UsageError("--lag 1 pipelines the SSR device: use it with --mode hybrid or auto")
        if self.aov is not None:
            object.__setattr__(self, "aov", tuple(self.aov))
        _aov.check(self.aov, self.reference)
        if self.compression not in COMPRESSIONS:
            raise UsageError(f"--compression {self.compression!r}: choose one of {', '.join(COMPRESSIONS)}")
        if isinstance(self.spp, bool) or not isinstance(self.spp, int) or not 1 <= self.spp <= 4096:
            raise UsageError(f"--spp {self.spp}: choose an integer from 1 to 4096")
        if self.spp > 1 and (self.mode == "auto" or self.adapt or self.lag == 1):
            raise UsageError("--spp renders every frame synchronously: it does not go with "
                             "--mode auto, --adapt or --lag 1")

    @property
    def output_groups(self) -> tuple[str, ...]:
        """The ``--aov`` groups this render writes (all of them by default)."""
        return _aov.resolve(self.aov, self.reference)

    @property
    def placement(self) -> dict[str, str]:
        return dict(self.place)

    @property
    def roughness_cutoff(self) -> float:
        return self.ssr.roughness_cutoff
