"""Run-time balancing under a load ramp: single, hybrid, hybrid + adapt and auto, side by side.

    python -m bench.ramp [--quick] [--json OUT] [--cpu-split] [--docs DIR]
                         [--scene S] [--width W --height H] [--levels 1,4,16,4,1] [--hold N]
                         [--rounds R] [--no-baseline]

One camera-path sequence (``scenes/mirror_floor.toml``; 640x360, 90 frames; ``--quick``
160x90, 15 frames) whose main-device load ramps up and down: frame k is lit by the scene's
lights replicated K(k) times at intensity / K with shadows on (``bench.hybrid_load.
loaded_scene``: the same image up to a softer shadow edge; K times the lighting pass's BVH
work). K follows ``--levels``, each level held for ``--hold`` frames; the lights change between
frames through ``set_lights`` (the lighting program of every K is built and run once before
any timing: one frame per level on every schedule and path).

The same sequence, in one process, every schedule made and prebuilt first (fresh ones each
round), then run a load step at a time, taking turns (the order rotating from step to step and
round to round), so that the machine's drifts hit all four alike; each keeps its own state
(adapt's controller, auto's chooser) across its turns:

- ``single``  ``SingleSchedule``: every pass on the main device;
- ``hybrid``  ``HybridSchedule``, lag 1 (frame N merged with frame N-1's reflection);
- ``adapt``   ``BalancedSchedule``, ``RenderSettings(mode="hybrid", adapt=True)``;
- ``auto``    ``BalancedSchedule``, ``RenderSettings(mode="auto")`` (no adapt).

Frame time of frame k = the wall time between the arrival of frame k-1 and of frame k
(``time.perf_counter`` between the generator's yields; the first frame of a turn from the start
of the turn; see ``Runner``). Error of frame
k = RMSE of its beauty (rgb) against ``single``'s frame k of the same round (the same lights,
the same camera, lag 0, the default SSR setting), over the reflective pixels (geometry
smoother than the roughness cut-off, from single's G-buffer) and over all pixels.

With ``--cpu-split`` (PoCL ``basic`` + ``pthread`` with one worker thread, set before any
OpenCL use) the main device is ``basic``: one thread. The best single device of the machine is
then PoCL ``pthread`` on both cores, which a split process cannot open, so ``single`` is also
measured (``single_pthread``, the same ramp) in a subprocess without the split: the fair
baseline for "is hybrid worth it" on this machine. ``auto`` can only choose between its own
single frames (on ``basic``) and hybrid, so its target is checked against the in-process
``single``; the ratio to ``single_pthread`` is reported beside it.

Per load step (a run of frames at one K): median frame time of each schedule, auto's modes,
adapt's SSR settings, median errors; and the issue's targets:

- auto within 5 % of the better of single and hybrid at every step;
- hybrid + adapt never slower than plain hybrid at any step (median against median, strict);
- hybrid + adapt's error (median reflective RMSE of a step) no more than 1.2x plain hybrid's,
  plain hybrid being the fixed default SSR setting.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_SCENE = ROOT / "scenes" / "mirror_floor.toml"
SCHEDULES = ("single", "hybrid", "adapt", "auto")
AUTO_TOLERANCE = 0.05
ERROR_FACTOR = 1.2
COLORS = {"single": "tab:blue", "hybrid": "tab:orange", "adapt": "tab:green", "auto": "tab:red",
          "single_pthread": "tab:gray"}


# --------------------------------------------------------------------------------------------
# the ramp


def load_sequence(levels, hold: int) -> list[int]:
    """K of every frame: each level held for ``hold`` frames."""
    return [int(k) for k in levels for _ in range(hold)]


def steps_of(ks: list[int]) -> list[dict]:
    """The load steps: maximal runs of frames at one K, ``{"step", "load", "start", "stop"}``."""
    steps, start = [], 0
    for i in range(1, len(ks) + 1):
        if i == len(ks) or ks[i] != ks[start]:
            steps.append({"step": len(steps), "load": ks[start], "start": start, "stop": i})
            start = i
    return steps


class _Single:
    """``SingleSchedule`` with the ``set_lights`` and prebuild of the other schedules."""

    def __init__(self, schedule):
        self.schedule = schedule

    def frames(self, n):
        return self.schedule.frames(n)

    def set_lights(self, lights):
        self.schedule.renderer.set_lights(lights)

    def prebuild(self, camera):
        self.schedule.renderer.render(camera)


def make_schedule(name, scene, roles, bvh):
    """A fresh schedule ``name`` (one of SCHEDULES) with ``set_lights`` and ``prebuild``."""
    from ssr_cl.balanced import BalancedSchedule
    from ssr_cl.pipeline import HybridSchedule, SingleSchedule
    from ssr_cl.settings import RenderSettings

    quiet = lambda m: None  # noqa: E731 (adapt/auto log lines are kept in the records)
    if name == "single":
        return _Single(SingleSchedule(scene, RenderSettings(), roles, bvh))
    if name == "hybrid":
        s = HybridSchedule(scene, RenderSettings(mode="hybrid", lag=1), roles, bvh, warn=_warn)
        hybrid = s
    elif name == "adapt":
        s = BalancedSchedule(scene, RenderSettings(mode="hybrid", lag=1, adapt=True), roles, bvh, log=quiet)
        hybrid = s.hybrid
    elif name == "auto":
        s = BalancedSchedule(scene, RenderSettings(mode="auto", lag=1), roles, bvh, log=quiet)
        hybrid = s.hybrid
    else:
        raise ValueError(name)

    def prebuild(camera):
        # a synchronous hybrid frame (main-device programs of this light table) and, for auto,
        # a single frame (its single-frame renderer has its own program cache)
        hybrid.render_frame(0, camera, 0)
        hybrid.drain()
        if name == "auto":
            hybrid.render_single(camera)

    s.prebuild = prebuild
    s.hybrid_schedule = hybrid
    return s


def _warn(message: str) -> None:
    print(f"ramp: {message}", file=sys.stderr)


class Runner:
    """One schedule's pass along the ramp, resumable: ``run(stop)`` renders frames up to (not
    including) ``stop`` and pauses, so that the schedules can take turns a load step at a time.

    The lights of frame k+1 are set between the arrival of frame k and the request of frame
    k+1 (a lag-1 schedule then has frame k's SSR in flight: its inputs were packed with frame
    k's lights, as they should be). Frame k's period is the time from the arrival of frame k-1,
    or, for the first frame of a turn, from the start of the turn. A pipelined schedule's SSR
    still in flight at the end of its turn finishes during the next schedule's first frame:
    one frame a step (of ``hold``) shares the machine, which the step medians tolerate."""

    def __init__(self, name, schedule, ks: list[int], lights_of: dict, keep_gbuffer: bool = False):
        self.name, self.schedule, self.ks, self.lights_of = name, schedule, ks, lights_of
        self.keep_gbuffer = keep_gbuffer
        self.n = len(ks)
        self.k = 0
        self.out = {"periods_ms": [], "beauty": [], "records": [], "frame_wall_ms": [], "lighting_ms": [],
                    "ssr_ms": [], "gbuffer": []}
        schedule.set_lights(lights_of[ks[0]])
        self.frames = schedule.frames(self.n)

    def run(self, stop: int) -> None:
        out, ks = self.out, self.ks
        last = time.perf_counter()
        while self.k < stop:
            k, frame = next(self.frames)
            now = time.perf_counter()
            out["periods_ms"].append((now - last) * 1e3)
            last = now
            if k + 1 < self.n and ks[k + 1] != ks[k]:
                self.schedule.set_lights(self.lights_of[ks[k + 1]])
            out["beauty"].append(frame.images["beauty"][:3])
            if self.keep_gbuffer:  # the reflective mask, from the reference's G-buffer (after timing)
                out["gbuffer"].append((frame.images["depth"], frame.images["orm"][1]))
            balance = frame.extra.get("balance")
            out["records"].append(_slim(balance) if balance else None)
            out["frame_wall_ms"].append(frame.timings_ms.get("frame_wall"))
            out["lighting_ms"].append(frame.timings_ms.get("lighting"))
            out["ssr_ms"].append(frame.timings_ms.get("ssr"))
            self.k = k + 1
        if self.k >= self.n:
            self.frames.close()  # the schedule drains its second device


def _slim(record: dict) -> dict:
    """The JSON-worthy part of ``frame.extra["balance"]``."""
    out = {k: record[k] for k in ("mode", "lag", "ssr_step_length", "ssr_max_distance", "ssr_max_steps")
           if k in record}
    if "adapt" in record:
        a = record["adapt"]
        out["adapt"] = {k: a.get(k) for k in ("index", "changed", "reason", "budget_ms", "ssr_stage_ms")}
    if "auto" in record:
        out["auto"] = dict(record["auto"])
    return out


def frame_errors(beauty, reference, masks) -> tuple[list[float], list[float]]:
    """(reflective-pixel RMSE, all-pixel RMSE) of every frame against the reference frames."""
    from ssr_cl.metrics import rmse

    refl = [rmse(b, r, m) for b, r, m in zip(beauty, reference, masks)]
    full = [rmse(b, r) for b, r in zip(beauty, reference)]
    return refl, full


# --------------------------------------------------------------------------------------------
# one process: every schedule, every round


def measure(scene_path, width, height, levels, hold, rounds, cpu_split: bool, names=SCHEDULES,
            progress=None) -> dict:
    say = progress or (lambda s: None)
    if cpu_split:
        from ssr_cl.devices import configure_cpu_split

        configure_cpu_split()
    from bench.hybrid_load import loaded_scene, open_roles
    from ssr_cl.bvh import build_bvh
    from ssr_cl.scene import load_scene
    from ssr_cl.settings import RenderSettings
    import numpy as np

    roles, roles_info = open_roles()
    scene = load_scene(scene_path).with_size(width, height)
    bvh = build_bvh(scene.triangles)
    cutoff = RenderSettings().roughness_cutoff
    ks = load_sequence(levels, hold)
    n = len(ks)
    lights_of = {k: loaded_scene(scene, k).lights for k in sorted(set(ks))}
    say(f"ramp: main {roles.main.label}, ssr {roles.ssr.label}; {width}x{height}, {n} frames, "
        f"K = {','.join(map(str, levels))} x {hold} frames, {rounds} round(s)")
    runs = {name: [] for name in names}
    build_s = {name: [] for name in names}
    steps = steps_of(ks)
    for r in range(rounds):
        runners = {}
        for name in names:
            t0 = time.perf_counter()
            schedule = make_schedule(name, scene, roles, bvh)
            for k in sorted(set(ks)):  # every K's program built (and run once) before timing
                schedule.set_lights(lights_of[k])
                schedule.prebuild(scene.camera_at(0, n))
            build_s[name].append(time.perf_counter() - t0)
            runners[name] = Runner(name, schedule, ks, lights_of, keep_gbuffer=(name == "single"))
        orders = []
        for st in steps:  # a load step at a time, each schedule in turn, the order rotating
            shift = (st["step"] + r) % len(names)
            order = [*names[shift:], *names[:shift]]
            orders.append(order)
            for name in order:
                runners[name].run(st["stop"])
            say(f"ramp round {r + 1}/{rounds} step K={st['load']} (frames {st['start']}-{st['stop'] - 1}): "
                + ", ".join(f"{nm} {statistics.median(runners[nm].out['periods_ms'][st['start']:]):.0f}"
                            for nm in names) + " ms")
        results = {name: rn.out for name, rn in runners.items()}
        for name, rn in runners.items():
            hybrid = getattr(rn.schedule, "hybrid_schedule", None)
            results[name]["fell_back"] = bool(hybrid is not None and hybrid.ssr_stage is None)
        reference = results.get("single")
        if reference is not None:
            masks = [np.isfinite(d) & (rough < cutoff) for d, rough in reference["gbuffer"]]
            for name, res in results.items():
                res["error_reflective"], res["error_all"] = frame_errors(res["beauty"], reference["beauty"], masks)
                res["reflective_pixels"] = [int(m.sum()) for m in masks]
            if "adapt" in results and "hybrid" in results:  # the SSR setting alone: both lag 1
                results["adapt"]["error_reflective_vs_hybrid"] = frame_errors(
                    results["adapt"]["beauty"], results["hybrid"]["beauty"], masks)[0]
        for name, res in results.items():
            res.pop("beauty")
            res.pop("gbuffer")
            res["round"] = r
            res["turn_orders"] = orders
            runs[name].append(res)
        del runners, results
    return {"roles": roles_info, "scene": str(scene_path), "width": width, "height": height,
            "levels": list(levels), "hold": hold, "loads": ks, "rounds": rounds, "runs": runs,
            "setup_prebuild_s": build_s}


def baseline_pthread(args) -> dict:
    """``single`` on the 2-thread ``pthread`` device, in a subprocess without the split."""
    from bench.hybrid_load import run_worker

    wargs = ["--scene", str(args.scene), "--width", str(args.width), "--height", str(args.height),
             "--levels", ",".join(map(str, args.levels)), "--hold", str(args.hold),
             "--rounds", str(args.rounds)]
    return run_worker("bench.ramp", "default", wargs, timeout=1200)


def worker(args) -> int:
    from bench.hybrid_load import watchdog

    watchdog(args.worker_timeout)
    data = measure(args.scene, args.width, args.height, args.levels, args.hold, args.rounds,
                   cpu_split=False, names=("single",),
                   progress=lambda s: print(s.replace("ramp", "ramp[pthread]", 1), file=sys.stderr))
    with open(args.worker_out, "w", encoding="utf-8") as f:
        json.dump(data, f, default=float)
    return 0


# --------------------------------------------------------------------------------------------
# summary and targets


def _median(values):
    values = [v for v in values if v is not None]
    return statistics.median(values) if values else None


def step_ms(rounds: list[list[float]]) -> float | None:
    """A schedule's frame time at a step: the median over rounds of each round's median. The
    schedules take turns a step at a time, so a burst of other work on the shared machine lands
    in one schedule's turn; with 3 or more rounds one such turn is outvoted (pooling the frames
    would let it shift the median)."""
    medians = [m for m in (_median(r) for r in rounds) if m is not None]
    return statistics.median(medians) if medians else None


def summarize(data: dict, baseline: dict | None = None) -> dict:
    ks = data["loads"]
    steps = steps_of(ks)
    runs = data["runs"]
    base_runs = (baseline or {}).get("runs", {}).get("single") if baseline and "error" not in baseline else None
    rows = []
    for st in steps:
        a, b = st["start"], st["stop"]
        row = {"step": st["step"], "load": st["load"], "frames": f"{a}-{b - 1}", "start": a, "stop": b}
        for name, rs in runs.items():
            row[f"{name}_ms"] = step_ms([r["periods_ms"][a:b] for r in rs])
            if name != "single" and rs and "error_reflective" in rs[0]:
                row[f"{name}_err"] = _median([e for r in rs for e in r["error_reflective"][a:b]])
                row[f"{name}_err_all"] = _median([e for r in rs for e in r["error_all"][a:b]])
        if base_runs:
            row["single_pthread_ms"] = step_ms([r["periods_ms"][a:b] for r in base_runs])
            row["single_best_ms"] = min(row["single_ms"], row["single_pthread_ms"])
        if "adapt" in runs and runs["adapt"] and "error_reflective_vs_hybrid" in runs["adapt"][0]:
            row["adapt_err_vs_hybrid"] = _median([e for r in runs["adapt"]
                                                  for e in r["error_reflective_vs_hybrid"][a:b]])
        if "auto" in runs:
            modes = [rec["mode"] for r in runs["auto"] for rec in r["records"][a:b] if rec]
            row["auto_hybrid_frames"] = f"{modes.count('hybrid')}/{len(modes)}"
            row["auto_mode"] = max(set(modes), key=modes.count) if modes else None
        if "adapt" in runs:
            settings = [(rec["ssr_step_length"], rec["ssr_max_distance"], rec["ssr_max_steps"])
                        for r in runs["adapt"] for rec in r["records"][a:b] if rec]
            common = max(set(settings), key=settings.count) if settings else None
            row["adapt_setting"] = (f"{common[0]:g} m/{common[1]:g} m/{common[2]}" if common else None)
            row["adapt_settings_used"] = len(set(settings))
        rows.append(row)
    targets = check_targets(rows, runs)
    summary = {"steps": rows, "targets": targets, "totals": _totals(runs, base_runs),
               "events": _events(runs)}
    return summary


def median_ratio_ci(a, b, n: int = 2000, seed: int = 0) -> tuple[float, float]:
    """95 % bootstrap interval of median(a) / median(b), frames resampled with replacement."""
    import numpy as np

    a, b = np.asarray(a, float), np.asarray(b, float)
    rng = np.random.default_rng(seed)
    ratios = (np.median(rng.choice(a, (n, a.size)), axis=1) / np.median(rng.choice(b, (n, b.size)), axis=1))
    low, high = np.percentile(ratios, [2.5, 97.5])
    return float(low), float(high)


def check_targets(rows: list[dict], runs: dict) -> dict:
    out = {}
    if all(k in runs for k in ("single", "hybrid", "auto")):
        per = []
        for r in rows:
            best = min(r["single_ms"], r["hybrid_ms"])
            ratio = r["auto_ms"] / best
            per.append({"step": r["step"], "load": r["load"], "auto_over_best": ratio,
                        "best": "single" if r["single_ms"] <= r["hybrid_ms"] else "hybrid",
                        "pass": ratio <= 1 + AUTO_TOLERANCE,
                        "auto_over_single_pthread": (r["auto_ms"] / r["single_pthread_ms"]
                                                     if r.get("single_pthread_ms") else None),
                        "hybrid_over_best_single": (r["hybrid_ms"] / r["single_best_ms"]
                                                    if r.get("single_best_ms") else None)})
        out["auto_within_5pct"] = {"pass": all(p["pass"] for p in per), "steps": per,
                                   "text": "auto within 5% of the better of single and hybrid at every load step"}
    if all(k in runs for k in ("hybrid", "adapt")):
        per = []
        for r in rows:
            a, b = r["start"], r["stop"]
            low, high = median_ratio_ci([p for rr in runs["adapt"] for p in rr["periods_ms"][a:b]],
                                        [p for rr in runs["hybrid"] for p in rr["periods_ms"][a:b]])
            per.append({"step": r["step"], "load": r["load"], "adapt_over_hybrid": r["adapt_ms"] / r["hybrid_ms"],
                        "ci95": [low, high], "pass": r["adapt_ms"] <= r["hybrid_ms"], "pass_noise": low <= 1.0})
        out["adapt_not_slower"] = {"pass": all(p["pass"] for p in per), "steps": per,
                                   "text": "hybrid+adapt never slower than plain hybrid (step medians)"}
        out["adapt_not_slower_beyond_noise"] = {
            "pass": all(p["pass_noise"] for p in per), "steps": per,
            "text": "hybrid+adapt not slower than plain hybrid beyond the noise (the 95% bootstrap interval "
                    "of the step-median ratio reaches 1)"}
        per = []
        for r in rows:
            if r.get("hybrid_err") is None or r.get("adapt_err") is None:
                continue
            ratio = r["adapt_err"] / r["hybrid_err"] if r["hybrid_err"] > 0 else (
                1.0 if r["adapt_err"] == 0 else float("inf"))
            per.append({"step": r["step"], "load": r["load"], "adapt_err_over_hybrid": ratio,
                        "pass": ratio <= ERROR_FACTOR})
        if per:
            out["adapt_error"] = {"pass": all(p["pass"] for p in per), "steps": per,
                                  "text": "hybrid+adapt's error <= 1.2x the fixed default's (plain hybrid), "
                                          "median reflective RMSE a step"}
    return out


def _totals(runs, base_runs) -> dict:
    out = {}
    for name, rs in runs.items():
        periods = [p for r in rs for p in r["periods_ms"]]
        out[name] = {"median_ms": _median(periods), "total_s": sum(periods) / 1e3 / max(len(rs), 1)}
        if rs and "error_reflective" in rs[0]:
            errs = [e for r in rs for e in r["error_reflective"]]
            out[name]["mean_err"] = sum(errs) / len(errs)
    if base_runs:
        periods = [p for r in base_runs for p in r["periods_ms"]]
        out["single_pthread"] = {"median_ms": _median(periods), "total_s": sum(periods) / 1e3 / len(base_runs)}
    return out


def _events(runs) -> dict:
    """Auto's switches and probes, adapt's setting changes (frame, text), per round."""
    out = {}
    if "auto" in runs:
        out["auto"] = []
        for r in runs["auto"]:
            ev, last = [], None
            for k, rec in enumerate(r["records"]):
                if not rec:
                    continue
                reason = rec.get("auto", {}).get("reason") or ""
                if rec["mode"] != last or reason.startswith("probe") or "switch to" in reason:
                    ev.append({"frame": k, "mode": rec["mode"], "reason": rec.get("auto", {}).get("reason")})
                last = rec["mode"]
            out["auto"].append(ev)
    if "adapt" in runs:
        out["adapt"] = []
        for r in runs["adapt"]:
            out["adapt"].append([{"frame": k, "index": rec["adapt"]["index"], "reason": rec["adapt"]["reason"]}
                                 for k, rec in enumerate(r["records"])
                                 if rec and rec.get("adapt", {}).get("changed")])
    return out


# --------------------------------------------------------------------------------------------
# output: table, plot, page


STEP_COLUMNS = ["step", "load", "frames", "single_ms", "single_pthread_ms", "hybrid_ms", "adapt_ms", "auto_ms",
                "auto_mode", "auto_hybrid_frames", "adapt_setting", "hybrid_err", "adapt_err", "auto_err",
                "adapt_err_vs_hybrid"]


def print_summary(data, summary, file=None) -> None:
    from bench.common import print_table

    cols = [c for c in STEP_COLUMNS if any(c in r for r in summary["steps"])]
    print_table(summary["steps"], cols, file=file)
    for key, t in summary["targets"].items():
        print(f"{'PASS' if t['pass'] else 'FAIL'}: {t['text']}", file=file)


def plot(data, summary, path, baseline=None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ks = data["loads"]
    x = list(range(len(ks)))
    fig, (ax, ax_err) = plt.subplots(2, 1, figsize=(10, 7), sharex=True, gridspec_kw={"height_ratios": [3, 2]})
    series = {name: rs[0] for name, rs in data["runs"].items()}
    if baseline and "error" not in baseline:
        series["single_pthread"] = baseline["runs"]["single"][0]
    for name, r in series.items():
        label = {"single": "single (main device)", "single_pthread": "single, pthread 2 threads (subprocess)",
                 "hybrid": "hybrid lag 1", "adapt": "hybrid + adapt", "auto": "auto"}.get(name, name)
        ax.plot(x, r["periods_ms"], color=COLORS.get(name), lw=1.4 if name != "single_pthread" else 1.0,
                ls="--" if name == "single_pthread" else "-", label=label, marker=".", ms=3)
    if "auto" in series:  # frames auto ran hybrid
        modes = [rec["mode"] if rec else None for rec in series["auto"]["records"]]
        for k, m in enumerate(modes):
            if m == "hybrid":
                ax.axvspan(k - 0.5, k + 0.5, color=COLORS["auto"], alpha=0.07, lw=0)
    ax.set_ylabel("frame time (ms, arrival to arrival)")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax2 = ax.twinx()
    ax2.step(x, ks, where="mid", color="black", lw=1.0, alpha=0.6, label="load K (lights)")
    ax2.set_ylabel("load K (lights x K, intensity / K)")
    ax2.set_yscale("log", base=2)
    ax2.set_yticks(sorted(set(ks)))
    ax2.set_yticklabels([str(k) for k in sorted(set(ks))])
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=8, loc="upper left")
    ax.set_title(f"{Path(data['scene']).stem} {data['width']}x{data['height']}: load ramp; shaded: auto ran hybrid\n"
                 f"main {data['roles']['main']}, SSR {data['roles']['ssr']}", fontsize=9)
    for name in ("hybrid", "adapt", "auto"):
        r = series.get(name)
        if r and "error_reflective" in r:
            ax_err.plot(x, [max(e, 1e-6) for e in r["error_reflective"]], color=COLORS[name], label=name,
                        marker=".", ms=3, lw=1.2)
    ax_err.set_yscale("log")
    ax_err.set_ylabel("RMSE vs single's frame\n(reflective pixels; 1e-6 = identical)")
    ax_err.set_xlabel("frame")
    ax_err.grid(True, which="both", alpha=0.3)
    ax_err.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _fmt(v, digits=3):
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}g}" if abs(v) < 1000 else f"{v:.0f}"
    return str(v)


def step_table(summary, columns=STEP_COLUMNS) -> list[str]:
    """The per-step table (Markdown lines), of the columns present."""
    steps = summary["steps"]
    cols = [c for c in columns if any(c in r for r in steps)]
    lines = ["| " + " | ".join(cols) + " |", "| " + " | ".join("---" for _ in cols) + " |"]
    return lines + ["| " + " | ".join(_fmt(r.get(c)) for c in cols) + " |" for r in steps]


def target_lines(summary) -> list[str]:
    """One Markdown bullet a target: PASS/FAIL and the ratio at every step."""
    lines = []
    for key, t in summary["targets"].items():
        detail = ", ".join(
            f"K={p['load']}: {_fmt(next(v for k, v in p.items() if k.endswith(('over_best', 'over_hybrid'))), 4)}"
            + (f" [{_fmt(p['ci95'][0], 4)}, {_fmt(p['ci95'][1], 4)}]" if key.endswith("beyond_noise") else "")
            for p in t["steps"])
        lines.append(f"- **{'PASS' if t['pass'] else 'FAIL'}**: {t['text']} ({detail})")
    return lines


def write_page(data, summary, host, command, path, image_rel="images/ramp.png", baseline=None,
               wall_s=None) -> Path:
    lines = ["# Load ramp: single, hybrid, hybrid + adapt and auto side by side", "",
             "Written by `python -m bench.ramp` (`bench/ramp.py`); regenerate with", "", "```sh",
             command, "```", "",
             "One camera-path sequence whose main-device load ramps up and down: frame k is lit by the "
             "scene's light replicated K(k) times at intensity / K with shadow rays (K times the lighting "
             "pass's BVH work, the same image up to a softer shadow edge), the lights changed between frames "
             "with `set_lights`; every K's lighting program was built and run once on every schedule before "
             "timing. The schedules run the same sequence in one process, a load step at a time, taking turns "
             "(order rotating). Frame time = wall time between two frames' arrivals; error = RMSE of the "
             "beauty against single's same frame (lag 0, default SSR setting), over the reflective pixels.",
             "", "## The machine", "",
             f"- CPU: {host.get('cpu')}, {host.get('cpu_count')} logical cores, shared with other work "
             f"(load average at the start {', '.join(f'{x:.2f}' for x in host.get('load_average') or [])})",
             f"- OS: {host.get('os')}; Python {host.get('python')}; "
             + ", ".join(f"{k} {v}" for k, v in host.get("packages", {}).items() if v),
             f"- main device: {data['roles']['main']} ({data['roles']['main_platform']}); SSR device: "
             f"{data['roles']['ssr']}; {data['roles']['reason']}",
             f"- PoCL environment: {data['roles'].get('pocl_env') or '(none)'}"]
    if baseline:
        if "error" in baseline:
            lines.append(f"- single on pthread (subprocess without the split): failed: {baseline['error']}")
        else:
            lines.append(f"- `single_pthread`: single on {baseline['roles']['main']} "
                         f"({baseline['roles']['main_platform']}), a subprocess without the split")
    lines += [f"- Run at {host.get('time')}; {data['width']}x{data['height']}, {len(data['loads'])} frames, "
              f"K = {', '.join(map(str, data['levels']))}, {data['hold']} frames each, {data['rounds']} round(s)"
              + (f"; {wall_s:.0f} s in all" if wall_s else ""), "",
              "## Per load step", "",
              "Frame time (ms): the median over rounds of each round's median frame time of the step (a "
              "burst of other work during one schedule's turn is outvoted); `auto_mode`: the mode "
              "auto ran most in the step (`auto_hybrid_frames`: how many of its frames were hybrid); "
              "`adapt_setting`: adapt's most used SSR setting (step length / max distance / max steps); "
              "`*_err`: median reflective-pixel RMSE against single's frame.", "",
              *step_table(summary)]
    lines += ["", f"![frame time and error along the ramp]({image_rel})", "", "## Targets", "",
              *target_lines(summary)]
    tot = summary["totals"]
    lines += ["", "## Whole sequence", "", "| schedule | median ms | seconds for the sequence | mean reflective RMSE |",
              "| --- | --- | --- | --- |"]
    for name, t in tot.items():
        lines.append(f"| {name} | {_fmt(t['median_ms'])} | {_fmt(t['total_s'])} | {_fmt(t.get('mean_err'))} |")
    ev = summary["events"]
    if ev.get("auto"):
        lines += ["", "Auto's mode changes and probes (round 1):", ""]
        lines += [f"- frame {e['frame']}: {e['mode']} ({e['reason']})" for e in ev["auto"][0]] or ["- none"]
    if ev.get("adapt"):
        lines += ["", "Adapt's setting changes (round 1):", ""]
        lines += [f"- frame {e['frame']}: {e['reason']}" for e in ev["adapt"][0]] or ["- none"]
    notes = summary.get("notes")
    if notes:
        lines += ["", "## Notes", "", *notes]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


# --------------------------------------------------------------------------------------------
# command line


def _parse(argv):
    ap = argparse.ArgumentParser(prog="python -m bench.ramp", description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(DEFAULT_SCENE))
    ap.add_argument("--width", type=int)
    ap.add_argument("--height", type=int)
    ap.add_argument("--levels", help="comma-separated K of the steps (default 1,4,16,4,1)")
    ap.add_argument("--hold", type=int, help="frames a step (default 18; --quick 3)")
    ap.add_argument("--rounds", type=int, help="runs of every schedule, the order rotating (default 5; --quick 1)")
    ap.add_argument("--cpu-split", action="store_true", help="PoCL basic + pthread, one core each")
    ap.add_argument("--no-baseline", action="store_true",
                    help="with --cpu-split: skip single on the 2-thread pthread device (subprocess)")
    ap.add_argument("--quick", action="store_true", help="CI size: 160x90, K = 1,4,16,4,1 x 3 frames")
    ap.add_argument("--json", metavar="OUT")
    ap.add_argument("--docs", metavar="DIR", help="write DIR/ramp.md and DIR/images/ramp.png")
    ap.add_argument("--from-json", metavar="IN", help="rewrite the page and plot (--docs) from saved JSON")
    ap.add_argument("--worker", choices=("default",), help=argparse.SUPPRESS)
    ap.add_argument("--worker-out", help=argparse.SUPPRESS)
    ap.add_argument("--worker-timeout", type=float, default=1200, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    q = a.quick
    a.width = a.width or (160 if q else 640)
    a.height = a.height or (90 if q else 360)
    a.levels = [int(x) for x in (a.levels or "1,4,16,4,1").split(",")]
    a.hold = a.hold or (3 if q else 18)
    a.rounds = a.rounds or (1 if q else 5)
    return a


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    a = _parse(argv)
    if a.worker:
        return worker(a)
    if a.from_json:
        saved = json.loads(Path(a.from_json).read_text(encoding="utf-8"))
        baseline = saved.get("single_pthread")
        summary = summarize(saved, baseline)
        summary["notes"] = notes(saved, summary, baseline)
        print_summary(saved, summary)
        if a.docs:
            plot(saved, summary, Path(a.docs) / "images" / "ramp.png", baseline)
            write_page(saved, summary, saved["host"], saved["command"], Path(a.docs) / "ramp.md",
                       baseline=baseline, wall_s=saved.get("wall_s"))
        return 0
    t0 = time.perf_counter()
    from bench.common import host_info

    host = host_info()
    say = lambda s: print(s, file=sys.stderr)  # noqa: E731
    data = measure(a.scene, a.width, a.height, a.levels, a.hold, a.rounds, a.cpu_split, progress=say)
    baseline = None
    if a.cpu_split and not a.no_baseline:
        say("ramp: single on the 2-thread pthread device (subprocess without the split) ...")
        baseline = baseline_pthread(a)
        if "error" in baseline:
            say(f"ramp: pthread baseline failed: {baseline['error']}")
    summary = summarize(data, baseline)
    summary["notes"] = notes(data, summary, baseline)
    wall_s = time.perf_counter() - t0
    print_summary(data, summary)
    for line in summary["notes"]:
        print(line)
    command = "python -m bench.ramp " + " ".join(argv)
    if a.json:
        from bench.common import write_json

        write_json(a.json, {"benchmark": "ramp", "host": host, "command": command, "wall_s": wall_s,
                            **data, "single_pthread": baseline, "summary": summary})
    if a.docs:
        docs = Path(a.docs)
        plot(data, summary, docs / "images" / "ramp.png", baseline)
        write_page(data, summary, host, command, docs / "ramp.md", baseline=baseline, wall_s=wall_s)
    return 0


def notes(data, summary, baseline) -> list[str]:
    """Measured observations for the page: the fair baseline, probes, adapt's moves."""
    out = []
    tot = summary["totals"]
    if baseline and "error" not in baseline and "single" in tot and "single_pthread" in tot:
        s, p = tot["single"]["median_ms"], tot["single_pthread"]["median_ms"]
        h = tot.get("hybrid", {}).get("median_ms")
        faster = "faster" if p < s else "slower"
        out.append(f"- Fair baseline: hybrid keeps both cores busy, so the like-for-like single baseline is the "
                   f"2-thread pthread device (a subprocess without the split): median {p:.0f} ms a frame over "
                   f"the sequence, {faster} than single on the split's 1-thread basic device ({s:.0f} ms)"
                   + (f"; hybrid {h:.0f} ms." if h else ".")
                   + " The targets use the in-process single (what auto can choose); the best of the two "
                     "single devices per step is below.")
    rows = [r for r in summary["steps"] if r.get("single_pthread_ms")]
    if rows:
        out.append("- Best single device per step: " + ", ".join(
            f"K={r['load']}: {'pthread' if r['single_pthread_ms'] < r['single_ms'] else 'basic'} "
            f"(hybrid / best single {r['hybrid_ms'] / r['single_best_ms']:.2f})" for r in rows) + ".")
    ev = summary["events"]
    for r, events in enumerate(ev.get("auto", [])):
        probes = [e for e in events if (e["reason"] or "").startswith("probe")]
        switches = [e for e in events if "switch to" in (e["reason"] or "")]
        out.append(f"- Auto, round {r + 1}: {len(switches)} switch(es) (decided at frame "
                   f"{', '.join(str(e['frame']) for e in switches) or '-'}), {len(probes)} probe frame(s) "
                   f"({', '.join(str(e['frame']) for e in probes) or 'none'}).")
    for r, events in enumerate(ev.get("adapt", [])):
        idx = [e["index"] for e in events]
        reversals = sum(1 for a, b, c in zip(idx, idx[1:], idx[2:]) if (b - a) * (c - b) < 0)
        out.append(f"- Adapt, round {r + 1}: {len(events)} setting change(s), rungs {idx or '(none)'}, "
                   f"{reversals} reversal(s) of direction.")
    return out


if __name__ == "__main__":
    sys.exit(main())
