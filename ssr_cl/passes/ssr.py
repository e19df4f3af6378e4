"""SSR pass: the screen-space reflection ray march (kernels/ssr.cl), on the SSR device.

Reads only the pack outputs (``ssr_cl.passes.pack``) and the camera, writes ``ssr``: 4 half
planes, reflected radiance rgb (the lit colour at the hit pixel) and confidence in [0, 1],
8 bytes a pixel back to the main device. ``SsrPass(method="linear")`` is the paper's view-space
march (RayStepLength, MaxDistance); ``method="dda"`` is McGuire & Mara's screen-space DDA;
``method="hiz"`` (the command line's default) traverses the min-max depth pyramid ``ssr_hiz``
that the ``hiz`` pass builds on the same device (``ssr_cl.passes.hiz``), which it then also
reads. ``cone=True`` (scenes with glossy reflective materials) reads the colour pyramid
``ssr_color_mips`` (the ``mips`` pass) over each glossy pixel's reflection cone instead of the
hit pixel's colour (``-DSSR_CONE=1``).

``reshade_lights`` (a scene's lights; the pack pass then ships the colour's diffuse part and
``ssr_f0``): a hit's colour is the hit pixel's diffuse colour plus the lights' specular
reflection there seen along the reflected ray, with the hit pixel's shadow mask
(``light_mask``) when ``light_mask`` is set (``-DSSR_RESHADE=1``, kernels/ssr.cl): the
highlights the reflected ray sees, as the ray-traced reference shades them, not the camera's.

``SsrPass(debug=True)`` builds the kernel with ``-DSSR_WRITE_DEBUG=1`` and adds the debug
outputs ``ssr_status`` (int32, the ``STATUS_*`` codes below), ``ssr_hit_px`` (2 float32 planes,
continuous pixel coordinates of the hit, -1 when none) and ``ssr_steps`` (int32, steps taken):
the port list depends on the flag.

``lanes`` (linear and hiz): 8 (default) runs ``ssr_linear8``: setup, march and writes in
float8 over 8 pixels of a row per work-item (PoCL does not vectorise loops across work-items;
measured ~2.5-2.7x faster than ``ssr_linear`` on both PoCL builds, ``python -m bench.ssr``),
1 the scalar ``ssr_linear``; both give the same results bit for bit (kernels/ssr.cl builds
with FP_CONTRACT OFF for that: contraction differs between scalar and vector code). For hiz,
8 runs ``ssr_hiz8`` (8 rays stepped together, each on its own pyramid level; 1.5-1.7x faster
than ``ssr_hiz`` at 1280x720), bit for bit the scalar kernel's results too (both with
contraction on). On a CPU with 512-bit vectors (32 registers) a work-item steps two such 8-pixel
segments together (``SsrMethod.vector_segments``: 0.8x the time of one on an AVX-512 Xeon),
on AMD CPUs their 16 lanes as one march in float16 (``wide_march_for``: 0.88-0.94x the time of
two float8 marches on a Zen 5 EPYC, 1.07-1.31x on an Intel Xeon); with 256-bit vectors (16 registers) two bundles' state spills and one is as fast or
faster (AVX2 EPYC: one takes 0.94-0.99x the time of two, ``python -m bench.kernel_ab --pass ssr
--bundles 2``), so it steps one (``segments_for``).

Parameters: an :class:`SsrParams`. ``run`` takes ``ctx.settings.ssr`` when the render settings
carry one (an ``SsrParams``, or a mapping of its fields), else the ``params`` given to the
constructor (default ``SsrParams()``).
"""

from __future__ import annotations

from typing import Mapping

import numpy as np
import pyopencl as cl

from ssr_cl.errors import UsageError
from ssr_cl.fill import fill
from ssr_cl.graph.images import ports
from ssr_cl.graph.region import Region
from ssr_cl.passes.base import (EventChain, PassContext, defined_kernel, forget_defined_kernels, global_size,
                                launch)
from ssr_cl.ssr_methods import method as ssr_method
from ssr_cl.ssr_params import (  # noqa: F401 - the SSR records, re-exported for the pass's users
    MAX_REFINE_STEPS, MAX_STEPS_LIMIT, STATUS_BACKFACE, STATUS_HIT, STATUS_MAX_DISTANCE, STATUS_NAMES,
    STATUS_OFFSCREEN, STATUS_REJECTED, STATUS_SKIPPED, STATUS_STEP_CAP, SsrParams,
)


class SsrPass:
    name = "ssr"
    inputs = ports("ssr_depth", "ssr_normal", "ssr_material", "ssr_color")
    main_outputs = ports("ssr")
    debug_outputs = ports("ssr_status", "ssr_hit_px", "ssr_steps")
    compact_inputs = ports("ssr_segments", "ssr_region")  # the segments to march, and their count
    # what the outputs hold where no ray was marched: no reflection, status skipped, no hit
    FILL = {p.name: p.fill for p in (*main_outputs, *debug_outputs)}

    def __init__(self, method: str = "linear", params: SsrParams | None = None, debug: bool = False,
                 lanes: int | str = 8, compact: bool = False, cone: bool = False,
                 reshade_lights=None, light_mask: bool = False, bundles: int | None = None,
                 wide_march: bool | None = None):
        entry = ssr_method(method)
        if bundles not in (None, 1, 2) or (bundles == 2 and entry.vector_segments < 2):
            raise UsageError(f"SsrPass bundles must be None, 1 or (for hiz) 2, got {bundles!r}")
        self.bundles = bundles  # segments a work-item of the vector kernel; None: by the device
        if wide_march not in (None, True, False):
            raise UsageError(f"SsrPass wide_march must be None, True or False, got {wide_march!r}")
        self.wide_march = wide_march  # two bundles as one 16-lane march; None: by the device
        if lanes not in (1, 8, "auto"):
            raise UsageError(f"SsrPass lanes must be 1, 8 or 'auto', got {lanes!r}")
        self.auto_lanes = lanes == "auto"  # 8 on CPU devices, 1 on GPUs (measured: see lanes_for)
        self.entry = entry
        self.lanes = (8 if self.auto_lanes else lanes) if entry.vector_kernel else 1
        if params is not None and not isinstance(params, SsrParams):
            raise UsageError(f"SsrPass params must be an SsrParams, got {type(params).__name__}")
        self.method = method
        self.params = params if params is not None else SsrParams()
        self.chain = EventChain()  # with compaction: the outputs' fills and the march, all timed
        self.debug = bool(debug)
        self.compact = bool(compact)
        self.cone = bool(cone)  # glossy pixels read the colour pyramid over their cone (MipsPass)
        self.cone_inputs = ports("ssr_color_mips") if self.cone else ()
        self.pyramid_inputs = ports("ssr_hiz") if entry.pyramid else ()
        # re-shading: the lights' highlights at each hit, seen along the reflected ray
        self.reshade = reshade_lights is not None
        self.light_mask = self.reshade and bool(light_mask)
        self.reshade_inputs = (ports("ssr_f0", *(("light_mask",) if self.light_mask else ()))
                               if self.reshade else ())
        self._lights = None
        if self.reshade:
            self.set_lights(reshade_lights)
        self.inputs = (type(self).inputs + (self.compact_inputs if self.compact else ())
                       + self.cone_inputs + self.pyramid_inputs + self.reshade_inputs)
        self.outputs = self.main_outputs + (self.debug_outputs if self.debug else ())
        self._no_segments: dict = {}  # context -> a 4-byte stand-in for ssr_segments

    @property
    def kernel_name(self) -> str:
        return self.kernel_name_for(None)

    def lanes_for(self, device) -> int:
        """Pixels a work-item on ``device``. With ``lanes="auto"``: 8 on CPU devices, where
        PoCL vectorises no loop, 1 on GPUs, which run one pixel a thread best (H100, 640x360:
        ssr_linear 0.098 ms against ssr_linear8 0.172 ms)."""
        if self.auto_lanes and device is not None and not device.type & cl.device_type.CPU:
            return 1
        return self.lanes

    def segments_for(self, device) -> int:
        """8-pixel segments a work-item of the kernel for ``device`` marches together: 1 for the
        scalar kernel; for the vector kernel ``bundles`` if given, else the method's
        ``vector_segments`` where the device has 512-bit vectors (PoCL reports a native float
        width of 16 with AVX-512; a device of None: no device to ask) and 1 where it has less."""
        if self.lanes_for(device) != 8:
            return 1
        if self.bundles is not None:
            return self.bundles
        wide = device is None or getattr(device, "native_vector_width_float", 0) >= 16
        return self.entry.vector_segments if wide else 1

    def wide_march_for(self, device) -> bool:
        """Whether two bundles march as one of 16 lanes (float16, -DHIZ_WIDE_MARCH) on ``device``
        rather than as two of 8: ``wide_march`` if given, else on AMD CPUs. Measured
        (``bench.kernel_ab``, the pass, 16 lanes against 2 x 8): 0.88x mirror_floor, 0.94x
        glossy_corridor, 0.89x heavy on a 2-core Zen 5 EPYC with PoCL 3.1; 1.19-1.31x
        mirror_floor, 1.07x glossy_corridor, 1.12x heavy on a 16-core Intel Xeon with PoCL 5.0
        (docs/architecture.md). The two differ in PoCL's version as well as in the CPU."""
        if self.segments_for(device) != 2:
            return False
        if self.wide_march is not None:
            return bool(self.wide_march)
        vendor = str(getattr(device, "vendor", "") or "").lower()
        return "amd" in vendor or "advanced micro devices" in vendor

    def kernel_name_for(self, device) -> str:
        return self.entry.vector_kernel if self.lanes_for(device) == 8 else self.entry.kernel

    def set_lights(self, lights) -> None:
        """The lights a re-shading pass shades its hits with (``Light`` objects, or a table packed
        by ``pack_lights``); a load ramp replaces them as it does the lighting pass's."""
        from ssr_cl.passes.lighting import LightBuffers, pack_lights

        table = lights if isinstance(lights, np.ndarray) else pack_lights(tuple(lights))
        self._lights = LightBuffers(np.asarray(table, np.float32))
        forget_defined_kernels(self)  # the light table is a define

    def variant(self, method: str, params: SsrParams | None = None, debug: bool = False,
                cone: bool | None = None) -> "SsrPass":
        """The same pass (re-shading, and the cone unless ``cone`` says otherwise) for another
        method, parameters or debug flag, marching every pixel (no compaction): what the sweep
        runs."""
        return SsrPass(method, params, debug=debug, lanes="auto" if self.auto_lanes else self.lanes,
                       cone=self.cone if cone is None else bool(cone) and self.cone,
                       reshade_lights=self._lights.table if self.reshade else None,
                       light_mask=self.light_mask,
                       bundles=self.bundles if (self.bundles or 1) <= ssr_method(method).vector_segments
                       else None, wide_march=self.wide_march)

    def defines(self, features, device=None) -> dict:
        d = {"SSR_WRITE_DEBUG": 1} if self.debug else {}
        if self.segments_for(device) > 1:
            d["HIZ_BUNDLES"] = self.segments_for(device)
        if self.wide_march_for(device):
            d["HIZ_WIDE_MARCH"] = 1
        if self.compact:
            d["SSR_COMPACT"] = 1
        if self.cone:
            d["SSR_CONE"] = 1
        if self.reshade:
            from ssr_cl.passes.lighting import MAX_BAKED_LIGHTS, light_table_literal

            table = self._lights.table
            d.update(SSR_RESHADE=1, SSR_LIGHT_MASK=int(self.light_mask), N_LIGHTS=len(table))
            if self.lanes_for(device) == 8:  # the vector kernels re-shade their hits in lanes
                d["SHADE_LANES"] = 8
            if 0 < len(table) <= MAX_BAKED_LIGHTS:
                d["LIGHT_TABLE"] = light_table_literal(table)
        return d

    def params_for(self, ctx: PassContext) -> SsrParams:
        """``ctx.settings.ssr`` if the settings carry one, else the constructor's params."""
        chosen = getattr(ctx.settings, "ssr", None) if ctx.settings is not None else None
        if chosen is None:
            return self.params
        if isinstance(chosen, SsrParams):
            return chosen
        if isinstance(chosen, Mapping):
            return SsrParams.from_mapping(chosen)
        raise UsageError(f"settings.ssr must be an SsrParams, got {type(chosen).__name__}")

    def run(self, ctx: PassContext, images, wait_for=None):
        """March every pixel, or with ``compact`` the segments listed by the compact pass, as
        many as its region record (``ctx.records["ssr_region"]``) counts (outputs elsewhere are
        filled with ``FILL``)."""
        lanes, segments = self.lanes_for(ctx.queue.device), self.segments_for(ctx.queue.device)
        _, kernel = defined_kernel(self, ctx, "ssr", self.kernel_name_for(ctx.queue.device))
        waits = list(wait_for) if wait_for else None
        # at most the list's room (every segment of the image): a count past it, a broken record,
        # reads no memory past the list
        room = Region.whole(ctx.width, ctx.height).segments
        n_segments = min(ctx.records["ssr_region"].segments, room) if self.compact else 0
        args = [
            ctx.camera, np.int32(ctx.width), np.int32(ctx.height),
            *self.params_for(ctx).kernel_args(), np.int32(n_segments),
            *(images[p.name] for p in type(self).inputs),
            images["ssr_segments"] if self.compact else self._stand_in(ctx.context),
            *(images[p.name] for p in self.outputs),
            *(images[p.name] for p in self.cone_inputs + self.pyramid_inputs),  # after the outputs
        ]
        if self.reshade:  # after everything else
            lights, stand_in = self._lights.get(ctx.context)
            args += [lights, np.int32(len(self._lights.table)), images["ssr_f0"],
                     images["light_mask"] if self.light_mask else stand_in]
        if self.compact:
            fills = [ev for p in self.outputs
                     for ev in fill(ctx.queue, ctx.programs, images[p.name], self.FILL[p.name],
                                    p.nbytes(ctx.width, ctx.height), waits)]
            if n_segments == 0:  # nothing reflects in this frame: no march at all
                return self.chain.record([*fills, cl.enqueue_marker(ctx.queue, wait_for=fills)])
            items = n_segments * 8 if lanes == 1 else -(-n_segments // segments)
            group = ctx.local[0] * ctx.local[1]
            kernel.set_args(*args)
            # the fills are the pass's work too: timed with the march (EventChain)
            return self.chain.record([*fills, cl.enqueue_nd_range_kernel(
                ctx.queue, kernel, (-(-items // group) * group, 1), (group, 1), wait_for=fills)])
        if lanes == 1:
            return launch(kernel, ctx, args, wait_for)
        kernel.set_args(*args)  # one work-item per ``segments`` 8-pixel segments of a row
        across = -(-ctx.width // (lanes * segments))
        return cl.enqueue_nd_range_kernel(
            ctx.queue, kernel, global_size(across, ctx.height, ctx.local), ctx.local, wait_for=waits)

    def _stand_in(self, context: cl.Context) -> cl.Buffer:
        if context not in self._no_segments:
            self._no_segments[context] = cl.Buffer(context, cl.mem_flags.READ_ONLY, 4)
        return self._no_segments[context]
