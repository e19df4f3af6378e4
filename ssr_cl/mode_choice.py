"""``--mode auto``: single or hybrid frames, from measured stage and copy times.

Pure logic on numbers, like :mod:`ssr_cl.adapt` (whose cost model, averages and stage times it
uses): the pipeline measures, :class:`ModeChooser` decides. Both modes are estimated from
averaged stage and copy times::

    single = M_single + S_main + P_main
    hybrid = max(M_hybrid + dl + ul_back, ul + S_second + P_second + dl_back) + bridge    (lag 1)
    hybrid = M_hybrid + dl + bridge + ul + S_second + P_second + dl_back + ul_back       (lag 0)
    M_hybrid = rho * M_single

``M`` is the main device's passes (``StageTimes.main_ms``), ``S`` the SSR pass on either
device, ``P`` its pyramids there (``StageTimes.pyramid_ms``: ``hiz`` and ``mips``, which follow
the SSR pass). Only the running mode is measured, so what the other one would take comes from:

* **speed rates**: SSR time on each device in ms per unit of modelled work
  (``CostModel.base_ms``, which normalises away the SSR parameters and the pixel count), learnt
  whenever SSR runs on that device;
* **copy times**, learnt whenever hybrid runs (they scale with bytes, fixed for a resolution);
* **pyramid times**, learnt on each device as SSR runs there; a device not measured yet is
  estimated from the other's, scaled by the two devices' SSR rates (the pyramids' time does
  not depend on the SSR settings, so they are not work units of the cost model);
* **interference** ``rho``: how much slower the main passes run while the second device works
  beside them. On a GPU beside a CPU it should be ~1; on the split CPU with other tenants on
  the same two cores the first ramp run measured the lighting pass at 37-43 ms in hybrid
  against 17-19 ms in single (K = 1), and ignoring it kept auto in hybrid after the load fell.
  It is learnt against the running mode's main times at the same load: from a single probe
  taken while hybrid runs, and from the last (pipelined) frame of a hybrid probe;
* **host overhead** per mode: the median of wall time less the formula applied to the same
  frame's own stage times, learnt while that mode runs.

``probe_due()`` asks the pipeline for a short probe of the other mode when that mode was never
measured, when its numbers are older than ``probe_every`` frames, or when the load changed
since (the main average shifted by > 15 %: ``MovingAverage.follow_shift``), so that auto
re-decides on fresh numbers after a load step; and again 10 frames after the last probe while
the other mode looks better by more than the margin but not by more than the margin plus the
noise (more samples narrow the noise). A single probe is ``probe_frames`` frames (1 by
default; the drain before it is not timed); a hybrid one 2 frames more: the first
synchronous, the next pipelined, so that the last one's main passes run beside the previous
frame's SSR and measure rho (rates and copies come from the pipelined ones).

Switching wants the other mode estimated faster by ``margin`` (3 %) plus the estimates' own
noise (``noise_margin``: twice the relative standard errors of the main average and of rho,
each weighted by its share of the estimate it enters) for ``confirm`` frames in a row, or 2
for a gain over 1.5x that margin; after a switch the mode is held for ``dwell`` frames (a
switch drains or refills the pipeline). Nothing holds the first switch: the start is not a
switch.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from ssr_cl.adapt import CostModel, MovingAverage, StageTimes, check_method
from ssr_cl.errors import UsageError
from ssr_cl.ssr_params import SsrParams

RHO_BOUNDS = (0.5, 3.0)  # a ratio outside these is a measuring accident, not interference


@dataclass(frozen=True)
class ModeDecision:
    mode: str  # for the next frame
    changed: bool
    reason: str
    single_ms: float | None = None  # estimates
    hybrid_ms: float | None = None
    probe: str | None = None  # a mode to probe next frame (see ModeChooser.probe_due)
    compared: bool = False  # the decision compared both estimates (not warm-up, probe, refill)

    def as_dict(self) -> dict:
        return {"mode": self.mode, "changed": self.changed, "reason": self.reason,
                "single_ms": self.single_ms, "hybrid_ms": self.hybrid_ms, "probe": self.probe,
                "compared": self.compared}


@dataclass
class _Rate:
    """ms per unit of modelled SSR work on one device (EWMA), and when it was last measured."""

    value: float | None = None
    frame: int | None = None

    def add(self, v: float, frame: int, alpha: float) -> None:
        self.value = v if self.value is None else self.value + alpha * (v - self.value)
        self.frame = frame


class ModeChooser:
    """``--mode auto``: single or hybrid from measured stage and copy times (module docstring).

    model        a :class:`CostModel` (only ``base_ms`` is used: a work unit for SSR rates);
                 default: the shipped model
    start        the first mode
    margin       the other mode must be estimated faster by this fraction (plus the estimates'
                 noise) ...
    confirm      ... for this many frames in a row before switching (2 for a gain over 1.5x
                 the margin)
    dwell        frames after a switch before another
    warmup       frames after a switch (or at the start) whose times are not used
    probe_every  re-measure the other mode after this many frames (0: only when it was never
                 measured or the load changed)
    probe_frames frames a single probe lasts (the first discarded as warm-up when > 1); a
                 hybrid probe lasts 2 frames more
    settle       frames after a load change before its probe (the averages follow first)
    lag          the hybrid schedule's lag (1 pipelined, 0 synchronous)
    """

    Z = 2.0  # standard errors in the noise margin
    UNSURE_EVERY = 10  # frames between probes while the gain is within the noise

    def __init__(self, model: CostModel | None = None, method: str = "linear", *, start: str = "single",
                 margin: float = 0.03, confirm: int = 3, dwell: int = 8, window: int = 20, warmup: int = 2,
                 probe_every: int = 100, probe_frames: int = 1, settle: int = 2, lag: int = 1,
                 alpha: float = 0.2):
        if start not in ("single", "hybrid"):
            raise UsageError(f"ModeChooser start must be single or hybrid, got {start!r}")
        if lag not in (0, 1):
            raise UsageError(f"ModeChooser lag must be 0 or 1, got {lag!r}")
        if confirm < 1 or dwell < 0 or warmup < 0 or probe_every < 0 or probe_frames < 1 or settle < 0:
            raise UsageError("ModeChooser: confirm and probe_frames must be >= 1; dwell, warmup, "
                             "probe_every and settle >= 0")
        check_method(method)
        self.model = model if model is not None else CostModel.default()
        self.method = method
        self.mode = start
        self.margin, self.confirm, self.dwell, self.warmup = margin, confirm, dwell, warmup
        self.probe_every, self.probe_frames, self.settle = probe_every, probe_frames, settle
        self.lag, self.alpha = lag, alpha
        self.main = MovingAverage(window)  # main passes of the running mode (carried over a switch)
        self.main_here: deque[float] = deque(maxlen=5)  # ... measured in it since the switch
        self.copies = {k: MovingAverage(window) for k in ("download", "upload", "download2", "upload2", "bridge")}
        self.pixels = MovingAverage(window)
        self.rate = {"single": _Rate(), "hybrid": _Rate()}  # SSR on the main / on the second device
        self.pyramid = {"single": MovingAverage(window), "hybrid": MovingAverage(window)}  # its pyramids, ms
        self.overhead = {"single": MovingAverage(window), "hybrid": MovingAverage(window)}
        self.rho_samples: deque[float] = deque(maxlen=5)  # main in hybrid / main in single
        self.copies_frame: int | None = None
        self.last_probe: dict[str, int] = {}  # mode -> frame a probe of it last began
        self.load_changed_at: int | None = None  # frame the main average last shifted
        self.frame = 0
        self.since_switch = 0  # frames since the last switch or the start (warm-up)
        self.switched_at: int | None = None  # frame of the last switch (dwell)
        self.streak = 0
        self.switches = 0
        self._probe_left = 0
        self._probe_seen = 0
        self._after_probe = False
        self._unsure = False
        self.last_params: SsrParams | None = None
        self.history: list[ModeDecision] = []

    # ------------------------------------------------------------------ interference

    @property
    def rho(self) -> float:
        """Main passes in hybrid / in single (1 until a single probe has run beside hybrid)."""
        return float(np.mean(self.rho_samples)) if self.rho_samples else 1.0

    @property
    def rho_rel_sem(self) -> float:
        """rho's relative standard error: from its samples' spread when there are 3 or more,
        else from the main times' frame-to-frame spread (one sample against a 5-frame median)."""
        n = len(self.rho_samples)
        if n == 0:
            return 0.0
        if n >= 3:
            return float(np.std(self.rho_samples, ddof=1) / math.sqrt(n) / self.rho)
        values = list(self.main.values)
        spread = float(np.std(values, ddof=1) / np.mean(values)) if len(values) >= 2 else 0.1
        return 1.15 * spread / math.sqrt(n)

    # ------------------------------------------------------------------ probes

    def probe_due(self) -> str | None:
        """The mode the pipeline should run the next frame in as a probe, or None.

        Due when the other mode's SSR rate (or, for hybrid, its copies) was never measured, is
        older than ``probe_every`` frames, or older than the last load change (``settle``
        frames after it); never during the warm-up after a switch. A probe also waits for 3
        frames of the running mode at its current load (the reference rho is measured against),
        the first only for 1: until the other mode is measured there is nothing to decide on."""
        if self._probe_left > 0:
            return self._other()
        if self.frame < self.warmup or self.since_switch < self.warmup:
            return None
        other = self._other()
        last = self.rate[other].frame
        if len(self.main_here) < (1 if last is None else 3):
            return None  # the running mode's reference for rho first
        if other == "hybrid" and last is not None:
            last = min(last, self.copies_frame) if self.copies_frame is not None else None
        tried = self.last_probe.get(other)  # a probe that measured nothing (no SSR pass) counts
        if tried is not None and (last is None or tried > last):
            last = tried
        stale = last is None or (self.probe_every > 0 and self.frame - last >= self.probe_every)
        if self._unsure and (tried is None or self.frame - tried >= self.UNSURE_EVERY):
            stale = True  # the other mode looks better, but within the noise: measure again
        changed = self.load_changed_at
        if not stale and changed is not None and last < changed and self.frame - changed >= self.settle:
            stale = True
        if stale:
            self._probe_left = self.probe_frames + (2 if other == "hybrid" else 0)
            self._probe_seen = 0
            self.last_probe[other] = self.frame
            return other
        return None

    def _other(self) -> str:
        return "hybrid" if self.mode == "single" else "single"

    # ------------------------------------------------------------------ per frame

    def observe(self, times: StageTimes, params: SsrParams | None = None, probe: bool = False) -> ModeDecision:
        """One frame's times; returns the mode for the next frame.

        times   :class:`StageTimes` of the frame, with ``mode`` the mode it really ran in
                (a hybrid frame that fell back to single is a single frame)
        params  the SSR settings in use (work units for the rates; default SsrParams())
        probe   the frame was a probe asked for by :meth:`probe_due`
        """
        self.frame += 1
        params = params if params is not None else (self.last_params or SsrParams())
        self.last_params = params
        if probe:
            self._probe_left = max(0, self._probe_left - 1)
            self._probe_seen += 1
            warm = 1 if (times.mode == "hybrid" or self.probe_frames > 1) else 0
            if self._probe_seen > warm:
                self._learn_probe(times, params)
            self._after_probe = self._probe_left == 0 and self.mode == "hybrid"
            return self._result(False, f"probe of {times.mode}")
        self.since_switch += 1
        if self.since_switch <= self.warmup:
            return self._result(False, f"warm-up {self.since_switch}/{self.warmup} after start or switch")
        if self._after_probe:  # the pipeline refills (hybrid: a lag-0 frame) after a probe
            self._after_probe = False
            return self._result(False, "refill after the probe")
        self._learn(times, params)
        single, hybrid = self.estimates(params)
        if single is None or hybrid is None:
            return self._result(False, f"measuring ({'single' if single is None else 'hybrid'} unknown)")
        current, other = (single, hybrid) if self.mode == "single" else (hybrid, single)
        other_name = self._other()
        margin = self.margin + self.noise_margin(params)  # noise alone does not switch
        gain = 1 - other / current if current > 0 else 0.0
        better = gain > margin
        self._unsure = self.margin < gain <= margin
        self.streak = self.streak + 1 if better else 0
        needed = self.needed_frames(gain, margin)
        held = self.switched_at is not None and self.frame - self.switched_at < self.dwell
        if better and self.streak >= needed and not held:
            old = self.mode
            self._switch(other_name)
            return self._result(True, f"{other_name} {other:.1f} ms beats {old} {current:.1f} ms by {gain:.0%} "
                                      f"for {needed} frames: switch to {other_name}", compared=True)
        if better:
            wait = "dwell" if self.streak >= needed else f"{self.streak}/{needed} frames"
            return self._result(False, f"{other_name} {other:.1f} ms better than {self.mode} {current:.1f} ms "
                                       f"by {gain:.0%} ({wait})", compared=True)
        return self._result(False, f"stay {self.mode}: single {single:.1f} ms, hybrid {hybrid:.1f} ms "
                                   f"(a switch needs {margin:.0%})", compared=True)

    def noise_margin(self, params: SsrParams | None = None) -> float:
        """``z`` relative standard errors of the comparison: the main average's, weighted by
        the main passes' share of the running mode's estimate, and rho's, weighted by their
        share of the other mode's (the part of each estimate that the noisy term scales)."""
        single, hybrid = self.estimates(params)
        main = self.main.mean
        if not (main and single and hybrid):
            return self.Z * self.main.rel_sem
        current, other = (single, hybrid) if self.mode == "single" else (hybrid, single)
        other_main = main * self.rho if self.mode == "single" else main / self.rho
        main_share = min(1.0, main / current)
        rho_share = min(1.0, other_main / other) if self.rho_samples else 0.0
        return self.Z * math.hypot(main_share * self.main.rel_sem, rho_share * self.rho_rel_sem)

    def needed_frames(self, gain: float, margin: float) -> int:
        """Frames in a row the other mode must be better: ``confirm``, or 2 when the gain is
        over 1.5x the margin (the averages follow a load step by then: a clear gain needs no
        longer wait)."""
        return self.confirm if gain <= 1.5 * margin else min(2, self.confirm)

    def estimates(self, params: SsrParams | None = None) -> tuple[float | None, float | None]:
        """(single, hybrid) frame-time estimates, ms, from the averages and rates."""
        params = params if params is not None else (self.last_params or SsrParams())
        main = self.main.mean
        if main is None:
            return None, None
        rho = self.rho
        main_single, main_hybrid = (main, main * rho) if self.mode == "single" else (main / rho, main)
        work = self.model.base_ms(params, self.pixels.mean or 0.0, self.method)
        single = hybrid = None
        if self.rate["single"].value is not None:
            single = main_single + self.rate["single"].value * work + self._pyramid("single") + self._overhead("single")
        c = {k: (v.mean or 0.0) for k, v in self.copies.items()}
        if self.rate["hybrid"].value is not None and self.copies_frame is not None:
            second = c["upload"] + self.rate["hybrid"].value * work + self._pyramid("hybrid") + c["download2"]
            main_side = main_hybrid + c["download"] + c["upload2"]
            hybrid = self._hybrid_formula(main_side, second, c["bridge"]) + self._overhead("hybrid")
        return single, hybrid

    # ------------------------------------------------------------------ learning

    def _switch(self, mode: str) -> None:
        """Change mode; the main average is carried over in the new mode's units (x or / rho)."""
        factor = self.rho if mode == "hybrid" else 1.0 / self.rho
        values = [v * factor for v in self.main.values]
        self.main.clear()
        for v in values:
            self.main.add(v)
        self.main_here.clear()
        self.mode = mode
        self.since_switch = 0
        self.switched_at = self.frame
        self.streak = 0
        self.switches += 1

    def _pyramid(self, mode: str) -> float:
        """The SSR pass's pyramids on the device ``mode`` runs it on: measured there, or the
        other device's scaled by the two SSR rates (the same speed ratio), or 0 (none yet)."""
        own = self.pyramid[mode].mean
        if own is not None:
            return own
        other = "hybrid" if mode == "single" else "single"
        seen = self.pyramid[other].mean
        if seen is None:
            return 0.0
        here, there = self.rate[mode].value, self.rate[other].value
        return seen * here / there if here is not None and there else seen

    def _overhead(self, mode: str) -> float:
        """Host overhead learnt while ``mode`` ran; the other mode's until it has run."""
        own = self.overhead[mode].median
        if own is None:
            own = self.overhead["hybrid" if mode == "single" else "single"].median
        return own or 0.0

    def _learn_probe(self, t: StageTimes, params: SsrParams) -> None:
        """A probe frame: rates and copies; rho from a single probe beside hybrid, or from the
        last (pipelined) frame of a hybrid probe beside single, against the running mode's main
        passes at the same load."""
        if t.main_ms > 0 and self.main_here:
            reference = float(np.median(self.main_here))
            sample = None
            if t.mode == "single" and self.mode == "hybrid":
                sample = reference / t.main_ms
            elif t.mode == "hybrid" and self.mode == "single" and self._probe_left == 0 and self._probe_seen >= 3:
                sample = t.main_ms / reference
            if sample is not None:
                self.rho_samples.append(min(max(sample, RHO_BOUNDS[0]), RHO_BOUNDS[1]))
        self._learn_rates(t, params)

    def _learn(self, t: StageTimes, params: SsrParams) -> None:
        """A frame of the running mode."""
        self.main.add(t.main_ms)
        self.main_here.append(t.main_ms)
        if self.main.follow_shift(recent=3, min_samples=6, keep="level"):
            self.load_changed_at = self.frame
            self.main_here.clear()
            self.main_here.extend(list(self.main.values)[-5:])
        self._learn_rates(t, params)
        bare = self._frame_estimate(t)
        if t.frame_ms is not None and bare is not None:
            self.overhead[t.mode].add(t.frame_ms - bare)

    def _frame_estimate(self, t: StageTimes) -> float | None:
        """The estimate's formula on one frame's own stage times (no averages: a load step
        then cannot leak into the overhead)."""
        if t.ssr_ms is None or not math.isfinite(t.ssr_ms):
            return None
        pyramid = t.pyramid_ms or 0.0
        if t.mode == "single":
            return t.main_ms + t.ssr_ms + pyramid
        if t.ssr_copy_ms is None:
            return None
        main_side = t.main_stage_ms
        second = (t.upload_ms or 0.0) + t.ssr_ms + pyramid + (t.download2_ms or 0.0)
        return self._hybrid_formula(main_side, second, t.bridge_ms or 0.0)

    def _hybrid_formula(self, main_side: float, second: float, bridge: float) -> float:
        """A hybrid frame from its two sides: overlapped (lag 1) or one after the other."""
        return (max(main_side, second) if self.lag == 1 else main_side + second) + bridge

    def _learn_rates(self, t: StageTimes, params: SsrParams) -> None:
        self.pixels.add(t.pixels)
        if t.ssr_ms is not None and math.isfinite(t.ssr_ms):
            work = self.model.base_ms(params, t.pixels if t.pixels is not None else (self.pixels.mean or 0.0),
                                      self.method)
            if work > 0:
                self.rate[t.mode].add(t.ssr_ms / work, self.frame, self.alpha)
            if t.pyramid_ms is not None and math.isfinite(t.pyramid_ms):
                self.pyramid[t.mode].add(t.pyramid_ms)
        if t.mode == "hybrid" and (t.upload_ms is not None or t.download_ms is not None):
            for key, v in (("download", t.download_ms), ("upload", t.upload_ms), ("download2", t.download2_ms),
                           ("upload2", t.upload2_ms), ("bridge", t.bridge_ms or 0.0)):
                self.copies[key].add(v)
            self.copies_frame = self.frame

    def _result(self, changed: bool, reason: str, compared: bool = False) -> ModeDecision:
        single, hybrid = self.estimates()
        d = ModeDecision(self.mode, changed, reason, single, hybrid, None, compared)
        self.history.append(d)
        return d
