"""Schedules that balance the two devices at run time (the paper's future work).

- ``--adapt`` (with ``--mode hybrid`` or ``auto``): after every hybrid frame, the measured stage
  times go to ``adapt.SsrController``, which picks the least-error SSR setting of its ladder
  whose second-device stage fits under the main device's; the choice applies from the next
  frame on, and every frame's setting and reason go to the EXR header and the trace.
- ``--mode auto``: ``mode_choice.ModeChooser`` compares the measured single-device and pipelined
  estimates and switches, with hysteresis, between single frames on the main device and
  hybrid frames. Switching to hybrid starts with one synchronous (lag 0) frame, so no frame
  goes without its reflection; switching away drains the second device first.

Both wrap one ``HybridSchedule`` (whose main device also renders the single frames), so the
resources are made once whatever the mode of a frame.
"""

from __future__ import annotations

import time

from ssr_cl.adapt import CostModel, SsrController, StageTimes, reflective_pixels
from ssr_cl.camera import is_cut
from ssr_cl.mode_choice import ModeChooser
from ssr_cl.errors import UsageError
from ssr_cl.log import say, warn
from ssr_cl.pipeline import Fault, HybridSchedule


class BalancedSchedule:
    """``--mode auto`` and/or ``--adapt`` around a ``HybridSchedule``."""

    def __init__(self, scene, settings, roles, bvh=None, fault: Fault | None = None,
                 model: CostModel | None = None, log=None):
        if settings.mode == "single":
            raise UsageError("--adapt balances the two devices: use it with --mode hybrid or auto")
        self.scene = scene
        self.settings = settings
        self.log = log or say
        self.hybrid = HybridSchedule(scene, settings, roles, bvh, fault=fault, warn=log or warn)
        self.trace = self.hybrid.trace
        self.model = model or CostModel.default()
        self.method = settings.ssr_method
        self.controller = (SsrController.from_model(self.model, self.method, base=settings.ssr)
                           if settings.adapt else None)
        # auto starts in hybrid when there is a second stage: its frames measure the copies and
        # the second device's SSR, and a 1-frame single probe the rest (a hybrid probe from single
        # is 3 frames); the first load step is then not spent mostly learning
        start = "hybrid" if (settings.mode == "hybrid" or self.hybrid.ssr_stage is not None) else "single"
        self.chooser = ModeChooser(self.model, self.method, start=start)
        self.params = self.controller.params if self.controller else settings.ssr
        self.hybrid.set_ssr_params(self.params)
        self.frame_ms: list[float] = []
        self.decisions: list[dict] = []

    @property
    def mode(self) -> str:
        return self.settings.mode

    def frames(self, n: int):
        lag_steady = self.settings.lag if self.settings.lag is not None else (0 if n == 1 else 1)
        params_of: dict[int, object] = {}  # frame -> the SSR setting its SSR ran with
        pixels_of: dict[int, int] = {}  # frame -> pixels its SSR marches
        last_mode = previous = None
        told = False  # auto has said what it chose, and why
        self.chooser.lag = lag_steady  # its hybrid estimate overlaps the two sides only in lag 1
        if self.mode == "auto":
            self.log(f"mode: auto starts in {self.chooser.mode}; it probes the other mode and switches "
                     "when that is estimated faster")
        try:
            for k in range(n):
                camera = self.scene.camera_at(k, n)
                probe = self.chooser.probe_due() if self.mode == "auto" else None
                mode = "hybrid" if self.mode == "hybrid" else (probe or self.chooser.mode)
                if mode == "hybrid" and self.hybrid.ssr_stage is None:
                    mode = "single"  # no SSR pass, or the second device failed
                params_of[k] = self.params
                if mode == "hybrid":
                    lag = lag_steady if last_mode == "hybrid" else 0  # a probe pipelines too
                    if lag and self.settings.lag is None and is_cut(previous, camera):
                        lag = 0  # a cut at the default lag, as HybridSchedule.frames
                    frame = self.hybrid.render_frame(k, camera, lag)
                else:
                    if last_mode == "hybrid":
                        self.hybrid.drain()
                    frame = self.hybrid.render_single(camera)
                    lag = 0
                self.frame_ms.append(frame.timings_ms["frame_wall"])
                pixels_of[k] = self._march_pixels(frame)
                pixels = pixels_of.get(k - lag, pixels_of[k])  # of the frame whose SSR was timed
                times = StageTimes.from_timings(frame.timings_ms, mode, pixels=pixels,
                                                placement=frame.extra.get("placement"))
                record = {"mode": mode, "lag": lag, **{f"ssr_{k_}": getattr(self.params, k_) for k_ in
                                                       ("step_length", "max_distance", "max_steps")}}
                if self.controller is not None and mode == "hybrid" and "ssr" in frame.timings_ms:
                    ran_with = params_of.get(k - lag, self.params)
                    decision = self.controller.observe_times(times, params=ran_with)
                    record["adapt"] = decision.as_dict()
                    if decision.changed:
                        self.log(f"adapt: frame {k}: {decision.reason}")
                        self.params = decision.params
                        self.hybrid.set_ssr_params(self.params)
                if self.mode == "auto":
                    choice = self.chooser.observe(times, params=params_of[k - lag] if mode == "hybrid" else self.params,
                                                  probe=probe is not None)
                    record["auto"] = {"mode": choice.mode, "reason": choice.reason}
                    if choice.changed or (choice.compared and not told):
                        self.log(f"mode: frame {k}: {choice.reason}")  # every switch, and the first verdict
                        told = True
                self._mark(k, record)
                frame.extra["balance"] = record
                self.decisions.append(record)
                params_of.pop(k - 1, None)  # only frame k's entry is read again (at lag 1)
                pixels_of.pop(k - 1, None)
                last_mode, previous = mode, camera
                yield k, frame
        finally:
            self.hybrid.drain()

    def _march_pixels(self, frame) -> int:
        """Pixels the frame's SSR marches: 8 a segment the compaction listed (already read back
        to size the dispatch: no host work here, which would add to a main-bound frame), else
        the reflective pixels counted on the host."""
        region = frame.extra.get("ssr_region")
        if region is not None:
            return 8 * int(region["segments"])
        return reflective_pixels(frame.images["depth"], frame.images["orm"], self.settings.roughness_cutoff)

    def read_into_ring(self, n_slots: int, half=()) -> None:
        self.hybrid.read_into_ring(n_slots, half)

    def set_lights(self, lights) -> None:
        """Lights for the next frames, forwarded to the hybrid (both of its main-device paths)."""
        self.hybrid.set_lights(lights)

    def _mark(self, k: int, record: dict) -> None:
        now = time.perf_counter_ns()
        self.trace.add_span("balance", f"frame {k}: {record['mode']}", now, now + 1000, **{
            key: value for key, value in record.items() if not isinstance(value, dict)})

    def write_trace(self, path) -> None:
        self.trace.write(path)
