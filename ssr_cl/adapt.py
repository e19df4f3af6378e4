"""Run-time balancing: the SSR cost model and the SSR-parameter controller (``--adapt``).

Pure logic on numbers: no OpenCL here. The pipeline measures, these classes decide.

* :class:`CostModel` predicts the SSR pass time (ms) and its error from :class:`SsrParams` and
  the count of reflective pixels ``P`` (pixels the march runs on)::

      time_ms = a + c * P + b * P * n_eff          (P in megapixels; a, b, c >= 0, per method)
      n_eff   = min(ceil(max_distance / step_length), max_steps)    linear (the kernel's own n)
              = max_steps                                           dda (rays also stop at the
                                                                    screen edge: b absorbs it)

  Rays stop early on a hit or off screen, so ``b`` is a fitted mean cost per nominal step, not
  the cost of one step. The error (RMSE against a converged march) is a table over a grid of
  settings from a sweep, interpolated multilinearly in log(parameter) space. ``fit(rows)``
  takes the sweep's JSON rows (``method, step_length, max_distance, max_steps, ssr_ms,
  rmse_vs_converged, pixels``); ``update`` corrects the time scale online from what the
  pipeline measures (the moving average of observed / predicted over ``window`` frames), since
  a model fitted on one device and scene is only a shape on another.

* :class:`SsrController` keeps 20-frame moving averages of the main-device stage and of the
  second-device SSR stage (the main one cut to its last 5 frames on a level shift of > 15 %,
  so that a load step is followed in 5 frames, not 20), and each frame picks from a *ladder* of settings (cheapest first,
  error falling as cost rises; :func:`build_ladder`) the least-error rung whose predicted SSR
  stage fits under the main stage less a margin. Hysteresis as in Microsoft's
  D3D12HeterogeneousMultiadapter sample: move down (cheaper) only when the measured stage is
  over budget by more than ``band_over`` (+1 %), move up only when it is under by more than
  ``band_under`` (-10 %) and to a rung predicted to fit with that same 10 % to spare; after a
  move, hold for ``dwell`` frames (a move down when over by more than ``panic``, +25 %, need
  not wait). Both bands widen by twice the averages' relative standard error, so that noisy
  timings (a shared CPU device: +-20 % a frame) do not move the setting on their own. Each rung remembers its own observed/predicted ratio, so a
  rung once found too expensive is not tried again on the strength of the global scale alone.

* :class:`ssr_cl.mode_choice.ModeChooser` (``--mode auto``) uses the cost model, the averages
  and the stage times of this module to pick single or hybrid frames.

``march_pixels``: ``BalancedSchedule`` passes 8 x the segments the compaction listed (the lanes
the march runs on, read back anyway), or :func:`reflective_pixels` where there is no
compaction; the model was fitted on reflective pixels, and the online scale absorbs the ratio
of the two (the segments' fill, ~0.9 on the bundled scenes).

The pipeline calls, per frame (see the method docstrings)::

    times = StageTimes.from_timings(frame.timings_ms, mode, pixels=march_pixels)  # of the timed SSR
    decision = controller.observe_times(times, params=params_ssr_ran_with)  # next frame's params
    choice = chooser.observe(times, params=params, probe=is_probe)         # next frame's mode
"""

from __future__ import annotations

import json
import math
from collections import deque
from dataclasses import dataclass
from importlib import resources
from itertools import product
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

from ssr_cl.errors import UsageError
from ssr_cl.ssr_methods import method as ssr_method
from ssr_cl.ssr_params import SsrParams

MODEL_FORMAT = "ssr-cl cost model"
MODEL_VERSION = 1
DEFAULT_MODEL = "ssr_cost_model.json"  # in the package ssr_cl.data
ROW_FIELDS = ("method", "step_length", "max_distance", "max_steps", "ssr_ms", "rmse_vs_converged", "pixels")

# Frame.timings_ms keys of main-device work that is neither the SSR pass nor a crossing.
MAIN_PASS_KEYS = ("gbuffer", "lighting", "pack", "compact", "merge", "reference", "readback")
# The SSR pass's pyramids: they run where it runs unless ``--place`` says otherwise, and their
# time depends on the image, not on the SSR settings (the ladder's rungs).
PYRAMID_KEYS = ("hiz", "mips")


def effective_steps(params: SsrParams, method: str = "linear") -> float:
    """Nominal march steps per ray: the kernel's own ``n`` for linear, ``max_steps`` for dda."""
    return ssr_method(method).steps(params)


def reflective_pixels(depth: np.ndarray, orm: np.ndarray, roughness_cutoff: float) -> int:
    """Pixels the SSR march runs on: something was hit and it is smoother than the cut-off.

    ``depth`` (H, W), +inf on a miss; ``orm`` (3, H, W) occlusion, roughness, metalness."""
    return int(np.count_nonzero(np.isfinite(depth) & (orm[1] < roughness_cutoff)))


def check_method(method: str) -> None:
    ssr_method(method)


class MovingAverage:
    """Mean of the last ``window`` finite samples (the Microsoft sample's 20-frame average)."""

    def __init__(self, window: int = 20):
        if window < 1:
            raise UsageError(f"moving-average window must be >= 1, got {window}")
        self.values: deque[float] = deque(maxlen=window)

    def add(self, value: float | None) -> None:
        if value is not None and math.isfinite(value):
            self.values.append(float(value))

    def clear(self) -> None:
        self.values.clear()

    def follow_shift(self, recent: int = 5, threshold: float = 0.15, min_samples: int | None = None,
                     keep: str = "recent") -> bool:
        """A level shift: when the mean of the last ``recent`` samples is off the window's mean
        by more than ``threshold`` (relative), keep only the last ``recent`` samples
        (``keep="recent"``) or the trailing samples nearer the newest one than the old mean
        (``keep="level"``: those of the new level, so that a step caught half-way is not cut
        twice), so that a load step is followed in a few frames rather than ``window``. Judged
        from ``min_samples`` samples on (default ``2 * recent``). Returns whether it cut."""
        if keep not in ("recent", "level"):
            raise UsageError(f"follow_shift keeps 'recent' or 'level' samples, not {keep!r}")
        n = len(self.values)
        if n < (2 * recent if min_samples is None else max(recent + 1, min_samples)):
            return False
        mean = self.mean
        values = list(self.values)
        now = sum(values[-recent:]) / recent
        if mean and abs(now - mean) > threshold * abs(mean):
            kept = recent
            if keep == "level":
                newest, kept = values[-1], 1
                while kept < n and abs(values[-kept - 1] - newest) < abs(values[-kept - 1] - mean):
                    kept += 1
            self.values.clear()
            self.values.extend(values[-kept:])
            return True
        return False

    @property
    def median(self) -> float | None:
        return float(np.median(self.values)) if self.values else None

    def recent_median(self, n: int = 5) -> float | None:
        last = list(self.values)[-n:]
        return float(np.median(last)) if last else None

    @property
    def rel_sem(self) -> float:
        """Standard error of the mean relative to the mean (0 with fewer than 2 samples)."""
        n = len(self.values)
        mean = self.mean
        if n < 2 or not mean:
            return 0.0
        var = sum((v - mean) ** 2 for v in self.values) / (n - 1)  # plain Python: on the frame's path
        return math.sqrt(var / n) / abs(mean)

    def __len__(self) -> int:
        return len(self.values)

    @property
    def mean(self) -> float | None:
        return sum(self.values) / len(self.values) if self.values else None


# ---------------------------------------------------------------------------------- cost model


@dataclass(frozen=True)
class TimeCoeffs:
    """``time_ms = a_ms + c_ms_per_mpix * P + b_ms_per_mpix_step * P * n_eff`` (P in Mpix)."""

    a_ms: float = 0.0
    c_ms_per_mpix: float = 0.0
    b_ms_per_mpix_step: float = 0.0

    def __call__(self, pixels: float, n_eff: float) -> float:
        mpix = pixels * 1e-6
        return self.a_ms + self.c_ms_per_mpix * mpix + self.b_ms_per_mpix_step * mpix * n_eff


class CostModel:
    """Predicted SSR pass time and error; see the module docstring for the model."""

    def __init__(self, time: Mapping[str, TimeCoeffs], error: Mapping[str, Sequence[Sequence[float]]],
                 source: Mapping | None = None, fit_stats: Mapping | None = None,
                 rows: Sequence[Mapping] | None = None, window: int = 20):
        for m in (*time, *error):
            check_method(m)
        self.time = dict(time)
        self.error = {m: np.asarray(t, dtype=np.float64).reshape(-1, 4) for m, t in error.items()}
        self.source = dict(source or {})
        self.fit_stats = dict(fit_stats or {})
        self.rows = [dict(r) for r in rows] if rows else []
        self._ratio = MovingAverage(window)
        self._grids = {m: _ErrorGrid(t) for m, t in self.error.items() if len(t)}

    # ---- time

    def base_ms(self, params: SsrParams, pixels: float, method: str = "linear") -> float:
        """The fitted time, without the online correction."""
        return self._coeffs(method)(max(float(pixels), 0.0), effective_steps(params, method))

    def predict_ms(self, params: SsrParams, pixels: float, method: str = "linear") -> float:
        """The fitted time times the online scale (observed / predicted, moving average)."""
        return self.base_ms(params, pixels, method) * self.scale

    @property
    def scale(self) -> float:
        mean = self._ratio.mean
        return 1.0 if mean is None else mean

    def update(self, observed_ms: float, params: SsrParams, pixels: float, method: str = "linear") -> float:
        """Feed one measured SSR pass time; returns the new scale. Non-finite, non-positive
        observations and those with a zero prediction are ignored."""
        base = self.base_ms(params, pixels, method)
        if observed_ms is not None and math.isfinite(observed_ms) and observed_ms > 0 and base > 0:
            self._ratio.add(observed_ms / base)
        return self.scale

    def reset_scale(self) -> None:
        self._ratio.clear()

    def _coeffs(self, method: str) -> TimeCoeffs:
        check_method(method)
        if method not in self.time:
            raise UsageError(f"the SSR cost model has no time coefficients for method {method!r}")
        return self.time[method]

    # ---- error

    def predict_error(self, params: SsrParams, method: str = "linear") -> float:
        """RMSE against a converged march, interpolated from the sweep's table."""
        check_method(method)
        if method not in self._grids:
            raise UsageError(f"the SSR cost model has no error table for method {method!r}")
        return self._grids[method](params)

    # ---- fitting and files

    @classmethod
    def fit(cls, rows: Iterable[Mapping], source: Mapping | None = None, keep_rows: bool = True) -> "CostModel":
        """Fit from sweep rows (fields :data:`ROW_FIELDS`; more are kept, not used).

        Time: least squares on ``[1, P, P * n_eff]`` per method with coefficients kept >= 0
        (a negative one is dropped and the rest refitted); with a single pixel count ``c`` is not
        identifiable and is folded into ``a``. Error: the mean ``rmse_vs_converged`` of the rows
        of each (method, step_length, max_distance, max_steps)."""
        rows = [dict(r) for r in rows]
        if not rows:
            raise UsageError("cannot fit an SSR cost model from no rows")
        by_method: dict[str, list[dict]] = {}
        for i, r in enumerate(rows):
            missing = [f for f in ROW_FIELDS if f not in r]
            if missing:
                raise UsageError(f"sweep row {i} lacks field {missing[0]!r} (needs {', '.join(ROW_FIELDS)})")
            check_method(r["method"])
            by_method.setdefault(r["method"], []).append(r)
        time, error, stats = {}, {}, {}
        for method, rs in by_method.items():
            params = [_row_params(r) for r in rs]
            pix = np.array([float(r["pixels"]) for r in rs]) * 1e-6
            n = np.array([effective_steps(p, method) for p in params])
            y = np.array([float(r["ssr_ms"]) for r in rs])
            features = np.stack([np.ones_like(pix), pix, pix * n], axis=1)
            active = [0, 1, 2] if len(np.unique(pix)) > 1 else [0, 2]
            coef = _nonneg_lstsq(features, y, active)
            time[method] = TimeCoeffs(*(float(c) for c in coef))
            pred = features @ coef
            resid = y - pred
            ss_tot = float(np.sum((y - y.mean()) ** 2))
            stats[method] = {
                "rows": len(rs),
                "rmse_ms": float(np.sqrt(np.mean(resid ** 2))),
                "median_abs_rel_error": float(np.median(np.abs(resid) / np.maximum(y, 1e-9))),
                "r2": float(1 - np.sum(resid ** 2) / ss_tot) if ss_tot > 0 else 1.0,
            }
            cells: dict[tuple, list[float]] = {}
            for p, r in zip(params, rs):
                cells.setdefault((p.step_length, p.max_distance, p.max_steps), []).append(
                    float(r["rmse_vs_converged"]))
            error[method] = [[*k, float(np.mean(v))] for k, v in sorted(cells.items())]
        return cls(time, error, source=source, fit_stats=stats, rows=rows if keep_rows else None)

    def to_dict(self, include_rows: bool = True) -> dict:
        out = {
            "format": MODEL_FORMAT,
            "version": MODEL_VERSION,
            "source": self.source,
            "model": "time_ms = a_ms + c_ms_per_mpix * P + b_ms_per_mpix_step * P * n_eff; "
                     "P = reflective megapixels; n_eff = min(ceil(max_distance/step_length), max_steps) "
                     "(linear), max_steps (dda); error = table [step_length, max_distance, max_steps, rmse], "
                     "multilinear in log space",
            "time": {m: {"a_ms": c.a_ms, "c_ms_per_mpix": c.c_ms_per_mpix,
                         "b_ms_per_mpix_step": c.b_ms_per_mpix_step} for m, c in self.time.items()},
            "fit": self.fit_stats,
            "error": {m: t.tolist() for m, t in self.error.items()},
        }
        if include_rows and self.rows:
            out["rows"] = self.rows
        return out

    @classmethod
    def from_dict(cls, data: Mapping, where: str = "<cost model>") -> "CostModel":
        if data.get("format") != MODEL_FORMAT:
            raise UsageError(f"{where}: not an SSR cost model (format {data.get('format')!r})")
        if data.get("version") != MODEL_VERSION:
            raise UsageError(f"{where}: cost model version {data.get('version')!r}, expected {MODEL_VERSION}")
        try:
            time = {m: TimeCoeffs(float(c["a_ms"]), float(c["c_ms_per_mpix"]), float(c["b_ms_per_mpix_step"]))
                    for m, c in data["time"].items()}
            error = {m: [[float(v) for v in row] for row in t] for m, t in data["error"].items()}
        except (KeyError, TypeError, ValueError) as e:
            raise UsageError(f"{where}: malformed cost model ({e!r})") from None
        return cls(time, error, source=data.get("source"), fit_stats=data.get("fit"), rows=data.get("rows"))

    def save(self, path, include_rows: bool = True) -> None:
        """Write JSON (to a temporary file, then rename)."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(self.to_dict(include_rows), indent=1) + "\n")
        tmp.replace(path)

    @classmethod
    def load(cls, path=None) -> "CostModel":
        """Read a model written by :meth:`save`; ``None``: the default shipped in ``ssr_cl.data``."""
        if path is None:
            text = resources.files("ssr_cl.data").joinpath(DEFAULT_MODEL).read_text()
            where = f"ssr_cl.data/{DEFAULT_MODEL}"
        else:
            try:
                text = Path(path).read_text()
            except OSError as e:
                raise UsageError(f"cannot read the SSR cost model {path}: {e.strerror}") from None
            where = str(path)
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise UsageError(f"{where}: not JSON ({e.msg}, line {e.lineno})") from None
        return cls.from_dict(data, where)

    @classmethod
    def default(cls) -> "CostModel":
        return cls.load(None)


def _row_params(r: Mapping) -> SsrParams:
    return SsrParams(step_length=float(r["step_length"]), max_distance=float(r["max_distance"]),
                     max_steps=int(r["max_steps"]))


def _nonneg_lstsq(features: np.ndarray, y: np.ndarray, active: list[int]) -> np.ndarray:
    """Least squares over the ``active`` columns, dropping any that come out negative."""
    active = list(active)
    coef = np.zeros(features.shape[1])
    while active:
        sol, *_ = np.linalg.lstsq(features[:, active], y, rcond=None)
        if np.all(sol >= 0):
            coef[active] = sol
            return coef
        active.pop(int(np.argmin(sol)))
    return coef


class _ErrorGrid:
    """Multilinear interpolation over the axes of (log step, log distance, log steps) found
    in a table; query points are clamped to the table's range; missing corners are left out and
    the weights renormalised; with no corner present, the nearest row (in log space) answers."""

    def __init__(self, table: np.ndarray):
        self.x = np.log(table[:, :3])
        self.y = table[:, 3]
        self.axes = [np.unique(self.x[:, j]) for j in range(3)]
        self.cells = {tuple(np.searchsorted(self.axes[j], self.x[i, j]) for j in range(3)): self.y[i]
                      for i in range(len(self.y))}

    def __call__(self, params: SsrParams) -> float:
        q = np.log([params.step_length, min(params.max_distance, 1e30), params.max_steps])
        brackets = []
        for j, axis in enumerate(self.axes):
            v = float(np.clip(q[j], axis[0], axis[-1]))
            hi = int(np.searchsorted(axis, v))
            if hi == 0 or axis[min(hi, len(axis) - 1)] == v:
                k = min(hi, len(axis) - 1)
                brackets.append(((k, 1.0),))
            else:
                t = (v - axis[hi - 1]) / (axis[hi] - axis[hi - 1])
                brackets.append(((hi - 1, 1.0 - t), (hi, t)))
        total = acc = 0.0
        for corner in product(*brackets):
            key = tuple(k for k, _ in corner)
            w = math.prod(w for _, w in corner)
            if key in self.cells and w > 0:
                total += w
                acc += w * self.cells[key]
        if total > 0:
            return float(acc / total)
        span = np.array([max(a[-1] - a[0], 1e-9) for a in self.axes])
        d = np.sum(((self.x - q) / span) ** 2, axis=1)
        return float(self.y[int(np.argmin(d))])


# ---------------------------------------------------------------------------------- ladder

DEFAULT_STEP_LENGTHS = (0.2, 0.1, 0.05, 0.025)
DEFAULT_MAX_DISTANCES = (2.5, 5.0, 10.0)
DEFAULT_MAX_STEPS = (32, 64, 128, 256)


def build_ladder(model: CostModel, method: str = "linear", base: SsrParams | None = None,
                 candidates: Iterable[SsrParams] | None = None, pixels: float = 250_000,
                 min_gain: float = 0.02) -> tuple[SsrParams, ...]:
    """The settings the controller may use, cheapest first, each with less predicted error than
    the one before it by at least ``min_gain`` (relative): the Pareto front of the candidates
    under ``model``. Candidates default to the grid of the ``DEFAULT_*`` values applied to
    ``base`` (dda: max_distance and max_steps only) (whose other fields, thickness and so on, every rung keeps), plus ``base``
    itself."""
    base = base if base is not None else SsrParams()
    if candidates is None:
        # the step length is an axis only of a method that marches in view-space steps
        steps = DEFAULT_STEP_LENGTHS if ssr_method(method).sweep_axis == "step_length" else (base.step_length,)
        candidates = [base.replace(step_length=s, max_distance=d, max_steps=n)
                      for s in steps for d in DEFAULT_MAX_DISTANCES for n in DEFAULT_MAX_STEPS]
        candidates.append(base)
    scored = sorted(((model.base_ms(p, pixels, method), model.predict_error(p, method), i, p)
                     for i, p in enumerate(candidates)), key=lambda s: (s[0], s[1], s[2]))
    ladder: list[SsrParams] = []
    best = math.inf
    for _cost, err, _i, p in scored:
        if err < best * (1 - min_gain) or not ladder:
            if p not in ladder:
                ladder.append(p)
            best = min(best, err)
    if not ladder:
        raise UsageError("an SSR ladder needs at least one setting")
    return tuple(ladder)


# ---------------------------------------------------------------------------------- stage times


@dataclass(frozen=True)
class StageTimes:
    """One frame's measured times (ms), from ``Frame.timings_ms``; ``None``: not measured.

    main_ms       main-device passes other than SSR: gbuffer, lighting, pack, compact, merge,
                  reference, readback (:data:`MAIN_PASS_KEYS`), and the pyramids where a
                  placement puts them on another device than the SSR pass
    ssr_ms        the SSR pass, on whichever device ran it (in hybrid lag 1, of frame N-1)
    pyramid_ms    the SSR pass's pyramids on its device, ``hiz`` + ``mips`` (:data:`PYRAMID_KEYS`;
                  None: the frame has none)
    download_ms   main -> shared (packed inputs)           ``download_to_shared``
    upload_ms     shared -> SSR device                     ``upload_to_ssr``
    download2_ms  SSR device -> shared (the reflection)    ``download_from_ssr``
    upload2_ms    shared -> main                           ``upload_from_shared``
    bridge_ms     host gap between the two contexts        ``bridge`` (0 if not timed)
    frame_ms      wall clock of the frame                  ``frame_wall``
    """

    mode: str
    main_ms: float
    ssr_ms: float | None = None
    pyramid_ms: float | None = None
    download_ms: float | None = None
    upload_ms: float | None = None
    download2_ms: float | None = None
    upload2_ms: float | None = None
    bridge_ms: float | None = None
    frame_ms: float | None = None
    pixels: float | None = None

    @classmethod
    def from_timings(cls, timings: Mapping[str, float], mode: str, pixels: float | None = None,
                     placement: Mapping[str, str] | None = None) -> "StageTimes":
        """``placement``: pass -> device key (``Frame.extra["placement"]``); a pyramid placed on
        another device than the SSR pass counts with the main passes. Without it the pyramids
        are the SSR pass's."""
        if mode not in ("single", "hybrid"):
            raise UsageError(f"stage times are of mode single or hybrid, got {mode!r}")
        get = timings.get
        main = sum(float(timings[k]) for k in MAIN_PASS_KEYS if k in timings)
        pyramid = None
        for key in PYRAMID_KEYS:
            if key not in timings:
                continue
            beside_ssr = placement is None or placement.get(key, placement.get("ssr")) == placement.get("ssr")
            if beside_ssr:
                pyramid = (pyramid or 0.0) + float(timings[key])
            else:
                main += float(timings[key])
        return cls(mode=mode, main_ms=main, ssr_ms=get("ssr"), pyramid_ms=pyramid,
                   download_ms=get("download_to_shared"), upload_ms=get("upload_to_ssr"),
                   download2_ms=get("download_from_ssr"), upload2_ms=get("upload_from_shared"),
                   bridge_ms=get("bridge"), frame_ms=get("frame_wall"), pixels=pixels)

    @property
    def main_stage_ms(self) -> float:
        """Everything the main device does in a hybrid frame: passes and its two copies."""
        return self.main_ms + (self.download_ms or 0.0) + (self.upload2_ms or 0.0)

    @property
    def ssr_copy_ms(self) -> float | None:
        """The second device's copies (and the bridge): the SSR stage less its passes."""
        parts = (self.upload_ms, self.download2_ms)
        if all(p is None for p in parts):
            return None
        return sum(p or 0.0 for p in parts) + (self.bridge_ms or 0.0)

    @property
    def ssr_fixed_ms(self) -> float | None:
        """The part of the SSR stage that the SSR settings do not change: its copies, the
        bridge and the pyramids (the stage is ``ssr_ms + ssr_fixed_ms``); None: none of them."""
        copies, pyramid = self.ssr_copy_ms, self.pyramid_ms
        if copies is None and pyramid is None:
            return None
        return (copies or 0.0) + (pyramid or 0.0)


# ---------------------------------------------------------------------------------- controller


@dataclass(frozen=True)
class Decision:
    params: SsrParams  # to use for the next frame's SSR
    index: int  # its rung on the ladder
    changed: bool
    reason: str
    budget_ms: float | None = None  # main stage average x (1 - margin)
    ssr_stage_ms: float | None = None  # measured average of the current rung's SSR stage
    predicted_ms: float | None = None  # predicted SSR stage of the chosen rung

    def as_dict(self) -> dict:
        return {"index": self.index, "changed": self.changed, "reason": self.reason,
                "budget_ms": self.budget_ms, "ssr_stage_ms": self.ssr_stage_ms,
                "predicted_ms": self.predicted_ms, **{k: getattr(self.params, k) for k in
                                                      ("step_length", "max_distance", "max_steps")}}


# A move down the ladder when no rung fits must be predicted to save at least this share of
# the SSR stage: giving up reflection quality for a few per cent is no balance.
MIN_SAVING = 0.10


class SsrController:
    """``--adapt``: the least-error rung whose SSR stage fits under the main stage.

    ladder      settings cheapest first (:func:`build_ladder`); the controller never leaves it
    model       a :class:`CostModel` (its online scale is updated by :meth:`observe`)
    start       the first rung (default: the rung equal to the settings' params if given to
                :meth:`from_model`, else the cheapest)
    margin      budget = main stage x (1 - margin), the main stage being its moving average, or
                while that and the median of its last 5 frames differ by over 15 % (a load step
                under way) the lower of the two; moves up wait until they agree again
    band_over   step down when the SSR stage is over budget by more than this (+1 %)
    band_under  step up when under budget by more than this (-10 %), to a rung predicted to fit
                with the same room to spare
    dwell       frames to hold a rung after a change before moving again, except ...
    panic       ... a move down when the SSR stage is over budget by more than this (+25 %):
                the second device is then the bottleneck, and waiting makes every frame slower
    min_samples measured frames of the current rung needed before judging it
    budget_ms   a fixed budget instead of the main stage (e.g. a frame-time target in single mode)
    """

    def __init__(self, ladder: Sequence[SsrParams], model: CostModel, method: str = "linear", *,
                 start: int | None = None, margin: float = 0.05, band_over: float = 0.01,
                 band_under: float = 0.10, dwell: int = 20, window: int = 20, min_samples: int = 5,
                 panic: float = 0.25, budget_ms: float | None = None):
        check_method(method)
        if not ladder:
            raise UsageError("the SSR controller needs a ladder of at least one setting")
        if not (0 <= margin < 1 and 0 <= band_over < 1 and 0 <= band_under < 1):
            raise UsageError("controller margin and bands must be in [0, 1)")
        self.ladder = tuple(ladder)
        self.model = model
        self.method = method
        self.margin, self.band_over, self.band_under = margin, band_over, band_under
        self.dwell, self.min_samples, self.budget_ms = dwell, max(1, min_samples), budget_ms
        self.panic = panic
        self.index = 0 if start is None else max(0, min(int(start), len(self.ladder) - 1))
        self.main = MovingAverage(window)
        self.copies = MovingAverage(window)
        self.pixels = MovingAverage(window)
        self.current = MovingAverage(window)  # SSR stage of the current rung since the last change
        self.rung_ratio: dict[int, float] = {}  # observed / base, per rung, EWMA
        self.frame = 0
        self.since_change = 0
        self.changes = 0
        self.history: list[Decision] = []

    @classmethod
    def from_model(cls, model: CostModel, method: str = "linear", base: SsrParams | None = None,
                   **kwargs) -> "SsrController":
        """A controller on :func:`build_ladder`'s ladder, starting at the rung of ``base`` (the
        fixed default) so that adapting starts where the fixed setting would be."""
        ladder = build_ladder(model, method, base)
        start = kwargs.pop("start", None)
        if start is None and base is not None:
            start = ladder.index(base) if base in ladder else _nearest_rung(model, method, ladder, base)
        return cls(ladder, model, method, start=start, **kwargs)

    @property
    def params(self) -> SsrParams:
        return self.ladder[self.index]

    def predicted_stage_ms(self, index: int, pixels: float | None = None) -> float:
        """Predicted SSR stage of a rung at the averaged pixel count: its march (the model) and
        the part no rung changes (copies, bridge, pyramids: ``copy_ms`` of :meth:`observe`)."""
        pixels = self.pixels.mean if pixels is None else pixels
        pixels = 0.0 if pixels is None else pixels
        p = self.ladder[index]
        ratio = self.rung_ratio.get(index, self.model.scale)
        return (self.copies.mean or 0.0) + self.model.base_ms(p, pixels, self.method) * ratio

    def observe_times(self, times: StageTimes, params: SsrParams | None = None) -> Decision:
        """:meth:`observe` from a :class:`StageTimes` of a hybrid frame."""
        return self.observe(times.main_stage_ms, times.ssr_ms, copy_ms=times.ssr_fixed_ms or 0.0,
                            pixels=times.pixels, params=params)

    def observe(self, main_ms: float, ssr_ms: float | None, *, copy_ms: float = 0.0,
                pixels: float | None = None, params: SsrParams | None = None) -> Decision:
        """One frame's measurements; returns the params for the next frame.

        main_ms  the main-device stage (``StageTimes.main_stage_ms``: passes and its copies)
        ssr_ms   the SSR pass on the second device (None when this frame has none, e.g. the
                 first frame of a lag-1 run)
        copy_ms  what the settings do not change in the SSR stage: the second device's
                 copies, bridge and pyramids (``StageTimes.ssr_fixed_ms``); the SSR stage is
                 ``ssr_ms + copy_ms``
        pixels   reflective pixels of the frame the SSR ran on (:func:`reflective_pixels`)
        params   the settings that SSR actually ran with (in lag 1, those chosen a frame
                 earlier); default: the current rung
        """
        self.frame += 1
        self.since_change += 1
        self.main.add(main_ms)
        self.main.follow_shift()
        self.pixels.add(pixels)
        ran = self.params if params is None else params
        rung = self.ladder.index(ran) if ran in self.ladder else None
        if ssr_ms is not None and math.isfinite(ssr_ms):
            self.copies.add(copy_ms)
            px = pixels if pixels is not None else (self.pixels.mean or 0.0)
            self.model.update(ssr_ms, ran, px, self.method)
            base = self.model.base_ms(ran, px, self.method)
            if rung is not None and base > 0:
                old = self.rung_ratio.get(rung)
                r = ssr_ms / base
                self.rung_ratio[rung] = r if old is None else old + 0.1 * (r - old)
            if rung == self.index:
                self.current.add(ssr_ms + copy_ms)
        decision = self._decide()
        self.history.append(decision)
        return decision

    # ------------------------------------------------------------------ the rule

    def _decide(self) -> Decision:
        main = self.main.mean
        steady = True
        if main is not None:  # during a load step the window mean lags; trust neither alone
            recent = self.main.recent_median(5)
            steady = abs(recent - main) <= 0.15 * main
            if not steady:
                main = min(main, recent)
        budget = self.budget_ms if self.budget_ms is not None else (
            None if main is None else main * (1 - self.margin))
        measured = self.current.mean
        hold = dict(budget_ms=budget, ssr_stage_ms=measured, predicted_ms=None)
        if budget is None or measured is None or len(self.current) < self.min_samples:
            return Decision(self.params, self.index, False, "measuring", **hold)
        over = measured / budget - 1
        # dead bands widened by the averages' own uncertainty (z = 2): noise alone never moves
        noise = 2.0 * math.hypot(self.main.rel_sem, self.current.rel_sem) if self.budget_ms is None \
            else 2.0 * self.current.rel_sem
        band_over, band_under = self.band_over + noise, self.band_under + noise
        if self.since_change < self.dwell and not (over > self.panic and self.index > 0):
            return Decision(self.params, self.index, False,
                            f"dwell {self.since_change}/{self.dwell} frames", **hold)
        last = len(self.ladder) - 1
        if over > band_over:
            if self.index == 0:
                return Decision(self.params, 0, False,
                                f"cheapest rung, SSR {measured:.1f} ms still over budget {budget:.1f} ms "
                                f"({over:+.0%})", **hold)
            fits = [i for i in range(self.index) if self.predicted_stage_ms(i) <= budget]
            if not fits and self.predicted_stage_ms(0) > self.predicted_stage_ms(self.index) * (1 - MIN_SAVING):
                # nothing fits, and even the cheapest rung buys too little time for its error
                # (hiz: its time hardly depends on its step cap): stay
                return Decision(self.params, self.index, False,
                                f"SSR {measured:.1f} ms over budget {budget:.1f} ms ({over:+.0%}), but the "
                                f"cheapest rung is predicted to save under {MIN_SAVING:.0%}", **hold)
            target = fits[-1] if fits else 0
            return self._move(target, f"SSR {measured:.1f} ms over budget {budget:.1f} ms ({over:+.0%})",
                              budget, measured)
        if over < -band_under:
            if not steady:
                return Decision(self.params, self.index, False, "main load changing: not moving up yet", **hold)
            if self.index == last:
                return Decision(self.params, last, False,
                                f"best rung, SSR {measured:.1f} ms under budget {budget:.1f} ms", **hold)
            room = budget * (1 - band_under)
            fits = [i for i in range(self.index + 1, last + 1) if self.predicted_stage_ms(i) <= room]
            if fits:
                return self._move(fits[-1], f"SSR {measured:.1f} ms under budget {budget:.1f} ms "
                                            f"({over:+.0%})", budget, measured)
            return Decision(self.params, self.index, False,
                            f"room ({over:+.0%}) but no better rung predicted to fit", **hold)
        return Decision(self.params, self.index, False,
                        f"SSR {measured:.1f} ms within the dead band of budget {budget:.1f} ms ({over:+.0%})",
                        **hold)

    def _move(self, target: int, why: str, budget: float, measured: float) -> Decision:
        old = self.index
        self.index = target
        self.since_change = 0
        self.changes += 1
        self.current.clear()
        p = self.params
        word = "down" if target < old else "up"
        reason = (f"{why}: rung {old} -> {target} ({word}; step_length {p.step_length:g}, "
                  f"max_distance {p.max_distance:g}, max_steps {p.max_steps})")
        return Decision(p, target, True, reason, budget_ms=budget, ssr_stage_ms=measured,
                        predicted_ms=self.predicted_stage_ms(target))


def _nearest_rung(model: CostModel, method: str, ladder: Sequence[SsrParams], base: SsrParams) -> int:
    cost = model.base_ms(base, 250_000, method)
    costs = [model.base_ms(p, 250_000, method) for p in ladder]
    fitting = [i for i, c in enumerate(costs) if c <= cost]
    return fitting[-1] if fitting else 0
