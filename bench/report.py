"""docs/results.md and its plots, written from the suite's JSON (bench.run).

    python -m bench.report SUITE.json [--out docs/]

Plots (matplotlib, into ``OUT/images/``): ``sweep_<scene>.png`` (error against SSR time, the
Pareto front per method), ``hybrid_load.png`` (frame time and speed-up against the load, with
the ideal pipelined bound), ``lag.png`` (the error lag 1 adds, frame by frame). Without
matplotlib the tables are still written.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _f(v, digits=3) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return f"{v:,}"
    if isinstance(v, float):
        if math.isnan(v):
            return "-"
        if math.isinf(v):
            return "inf"
        if v != 0 and (abs(v) >= 1000 or abs(v) < 10 ** -(digits)):
            return f"{v:.{digits}g}" if abs(v) < 1000 else f"{v:,.0f}"
        return f"{v:.{digits}g}"
    return str(v)


def table(rows: list[dict], cols: list[tuple[str, str]]) -> str:
    """Markdown table of ``rows`` with ``cols`` = [(key, heading)]."""
    head = "| " + " | ".join(h for _, h in cols) + " |"
    sep = "| " + " | ".join("---" for _ in cols) + " |"
    body = ["| " + " | ".join(_f(r.get(k)) for k, _ in cols) + " |" for r in rows]
    return "\n".join([head, sep, *body])


def _plt():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        return plt
    except Exception:
        return None


# --------------------------------------------------------------------------------------------
# plots


def plot_hybrid(hybrid: dict, path: Path) -> Path | None:
    plt = _plt()
    setups = {k: v for k, v in hybrid.get("setups", {}).items() if "points" in v}
    if plt is None or not setups:
        return None
    fig, axes = plt.subplots(2, len(setups), figsize=(6 * len(setups), 8), squeeze=False)
    for col, (setup, r) in enumerate(setups.items()):
        pts = sorted(r["points"], key=lambda p: p["load"])
        k = [p["load"] for p in pts]
        ax = axes[0][col]
        ax.plot(k, [p["single_ms"] for p in pts], "-o", label="single (all passes on main)")
        ax.plot(k, [p["hybrid_ms"] for p in pts], "-s", label="hybrid, lag 1 (measured)")
        ax.plot(k, [p["ideal_ms"] for p in pts], "--", color="k", label="ideal: max(main stage, second stage + copies)")
        ax.plot(k, [p["main_stage_ms"] for p in pts], ":", label="main stage")
        ax.plot(k, [p["second_stage_ms"] for p in pts], ":", label="second stage + copies")
        ax.set_xscale("log", base=2)
        ax.set_yscale("log")
        ax.set_xlabel("load K (lights with shadows, intensity / K)")
        ax.set_ylabel("steady-state frame time, ms")
        # one line a role: the device labels are long, and two columns' titles must not meet
        ax.set_title(f"{setup}\nmain {r['roles']['main']}\nssr {r['roles']['ssr']}", fontsize=8)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
        ax = axes[1][col]
        ax.plot(k, [p["speedup"] for p in pts], "-s", label="measured speed-up single / hybrid")
        ax.plot(k, [p["ideal_speedup"] for p in pts], "--", color="k", label="ideal speed-up single / ideal")
        ax.fill_between(k, [0.85 * p["ideal_speedup"] for p in pts], [p["ideal_speedup"] for p in pts],
                        color="k", alpha=0.08, label="within 15% of ideal")
        ax.axhline(1.0, color="r", lw=0.8)
        x = r.get("crossover", {}).get("load")
        if x:
            ax.axvline(x, color="r", ls="--", lw=0.8, label=f"crossover K ~ {x:.2g}")
        ax.set_xscale("log", base=2)
        ax.set_xlabel("load K")
        ax.set_ylabel("speed-up over single")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_lag(lag: dict, path: Path) -> Path | None:
    plt = _plt()
    if plt is None or not lag.get("sequences"):
        return None
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    for s in lag["sequences"]:
        pf = [c for c in s["per_frame"] if c["frame"] >= 1]
        axes[0].plot([c["frame"] / max(s["frames"] - 1, 1) for c in pf], [c["rmse"] for c in pf], "-o", ms=3,
                     label=f"{s['frames']} frames ({s['camera_step']['degrees_per_frame']:.1f} deg/frame)")
    axes[0].set_xlabel("position along the camera path (0..1)")
    axes[0].set_ylabel("RMSE of lag-1 beauty vs single (reflective pixels)")
    axes[0].grid(True, alpha=0.3)
    axes[0].legend(fontsize=8)
    names = [f"{s['frames']} fr" for s in lag["sequences"]]
    x = range(len(names))
    w = 0.25
    for i, (key, label) in enumerate((("single_ms", "single"), ("lag0_ms", "hybrid lag 0"), ("lag1_ms", "hybrid lag 1"))):
        axes[1].bar([j + (i - 1) * w for j in x], [s[key] for s in lag["sequences"]], w, label=label)
    axes[1].set_xticks(list(x), names)
    axes[1].set_ylabel("steady-state frame time, ms")
    axes[1].legend(fontsize=8)
    axes[1].grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------------------------
# markdown


def _machine(data: dict) -> str:
    h = data["host"]
    lines = [f"- CPU: {h['cpu']}, {h['cpu_count']} logical cores (shared with other work: load average at "
             f"the start {', '.join(f'{x:.2f}' for x in (h.get('load_average') or []))})",
             f"- OS: {h['os']}; Python {h['python']}; "
             + ", ".join(f"{k} {v}" for k, v in h["packages"].items() if v)]
    for d in data.get("devices", []):
        lines.append(f"- OpenCL device {d['index']}: {d['name']} ({d['type']}, {d['compute_units']} compute units), "
                     f"platform `{d['platform_version']}`"
                     + (f" (PoCL {d['pocl_version']}, {d['pocl_origin']})" if d.get("pocl_version") else ""))
    lines.append(f"- Run at {h['time']} ({'quick' if data.get('quick') else 'full'} suite, "
                 f"{data['wall_s']['total']:.0f} s in all: "
                 + ", ".join(f"{k} {v:.0f} s" for k, v in data["wall_s"].items() if k != "total") + ")")
    return "\n".join(lines)


def _setting(r: dict) -> str:
    from ssr_cl.sweep import setting_label

    return setting_label(r)


def _sweep_md(name: str, sc: dict, img: str | None) -> str:
    rows = sc["rows"]
    meta = rows[0]["meta"]
    out = [f"### {name} ({meta['width']}x{meta['height']}, {meta['reflective_pixels']:,} reflective pixels, "
           f"{meta['visible_rate']:.0%} of them with their reference hit visible on screen)", ""]
    if img:
        out += [f"![error against time, {name}]({img})", ""]
    trows = []
    for m, t in sc["targets"].items():
        c, b = t["converged"], t["best_within_tolerance"]
        trows.append({"method": m, "conv": _setting(c), "conv_ms": c["time_ms"], "conv_rmse": c["ref_rmse"],
                      "best": _setting(b) if b else "none", "best_ms": b["time_ms"] if b else None,
                      "best_rmse": b["ref_rmse"] if b else None, "ratio": t["time_ratio"], "met": t["met"]})
    out += ["Target: a setting within 1% of the converged RMSE (against the ray-traced reference) at no more "
            "than 1/4 of the converged time.", "",
            table(trows, [("method", "method"), ("conv", "converged setting"), ("conv_ms", "ms"),
                          ("conv_rmse", "RMSE"), ("best", "fastest setting within 1%"), ("best_ms", "ms"),
                          ("best_rmse", "RMSE"), ("ratio", "time / converged"), ("met", "<= 1/4?")]), ""]
    front = sorted((r for r in rows if r.get("pareto")), key=lambda r: (r["method"], r["time_ms"]))
    frows = [{"setting": _setting(r), "ms": r["time_ms"], "rmse": r["ref"]["rmse"], "psnr": r["ref"]["psnr"],
              "ssim": r["ref"]["ssim"], "conv_rmse": r.get("conv", {}).get("rmse"), "hit": r["hit_rate"],
              "false": r["false_hit_rate"], "cap": r["step_cap_rate"], "msteps": r["msteps_per_s"]} for r in front]
    out += [f"Pareto front (error against the ray-traced reference; {len(rows)} points in all, every one in the "
            f"JSON and CSV):", "",
            table(frows, [("setting", "setting"), ("ms", "SSR ms"), ("rmse", "RMSE ref"), ("psnr", "PSNR ref"),
                          ("ssim", "SSIM ref"), ("conv_rmse", "RMSE conv"), ("hit", "hit rate"),
                          ("false", "false hits"), ("cap", "step-cap rate"), ("msteps", "Msteps/s")]), ""]
    return "\n".join(out)


def _headlines(s: dict) -> list[str]:
    """The figures the closing note quotes, in one list at the top of the page."""
    out = ["## Headline figures", ""]
    for setup, r in s.get("hybrid", {}).get("setups", {}).items():
        if "points" not in r:
            continue
        pts = sorted(r["points"], key=lambda p: p["load"])
        lo, hi = pts[0], pts[-1]
        eff = [p["efficiency"] for p in pts]
        out.append(f"- Hybrid vs single, **{setup}**: {r['crossover']['text']}. K = {lo['load']}: single "
                   f"{lo['single_ms']:.1f} ms, hybrid {lo['hybrid_ms']:.1f} ms (speed-up {lo['speedup']:.2f}, ideal "
                   f"{lo['ideal_speedup']:.2f}); K = {hi['load']}: single {hi['single_ms']:.1f} ms, hybrid "
                   f"{hi['hybrid_ms']:.1f} ms (speed-up {hi['speedup']:.2f}, ideal {hi['ideal_speedup']:.2f}); "
                   f"measured / ideal speed-up {min(eff):.2f}..{max(eff):.2f}.")
    setups = s.get("hybrid", {}).get("setups", {})
    if "points" in setups.get("split", {}) and "points" in setups.get("pthread2", {}):
        one = {p["load"]: p["single_ms"] for p in setups["pthread2"]["points"]}
        pairs = [(p["load"], one[p["load"]] / p["hybrid_ms"]) for p in setups["split"]["points"] if p["load"] in one]
        if pairs:
            out.append("- Against the best single device of this machine (one PoCL device with both cores: "
                       "pthread2's single column, another process, run after), the split hybrid's speed-up is "
                       + ", ".join(f"{v:.2f} at K = {k}" for k, v in pairs)
                       + ": the split's single baseline has one core, the hybrid two; splitting the cores "
                         "between passes pays only where the SSR stage and the main stage are of a size.")
    for name, sc in s.get("sweep", {}).get("scenes", {}).items():
        for m, t in sc["targets"].items():
            b = t["best_within_tolerance"]
            if b:
                out.append(f"- Sweep **{name}**, {m}: fastest setting within 1% of the converged error: "
                           f"{_setting(b)}, {b['time_ms']:.2f} ms = {t['time_ratio']:.3f} of the converged "
                           f"{t['converged']['time_ms']:.1f} ms (RMSE {b['ref_rmse']:.4f} vs {t['converged']['ref_rmse']:.4f}); "
                           f"1/4-time target {'met' if t['met'] else 'not met'}.")
            else:
                out.append(f"- Sweep **{name}**, {m}: no setting within 1% of the converged error.")
    for q in s.get("lag", {}).get("sequences", []):
        out.append(f"- Lag 1, {q['frames']} frames ({q['camera_step']['degrees_per_frame']:.1f} deg/frame): RMSE "
                   f"{q['lag_rmse']:.4f} (PSNR {q['lag_psnr']:.1f} dB) against single on the reflective pixels, for "
                   f"{q['saved_vs_lag0_ms']:.1f} ms a frame saved against lag 0 ({q['lag0_ms']:.1f} -> "
                   f"{q['lag1_ms']:.1f} ms; single {q['single_ms']:.1f} ms).")
    return out + [""] if len(out) > 2 else []


def write_report(data: dict, out_dir, json_path=None) -> Path:
    """Write ``out_dir/results.md`` and ``out_dir/images/*.png`` from the suite's data."""
    from ssr_cl.sweep import plot_sweep, write_csv

    out = Path(out_dir)
    images = out / "images"
    images.mkdir(parents=True, exist_ok=True)
    s = data["sections"]
    quick = data.get("quick")
    cmd = "python -m bench.run" + (" --quick" if quick else "") + f" --out {out_dir}"
    md = ["# ssr-cl: benchmark results", "",
          "Written by `bench/report.py` from the suite's JSON; do not edit by hand. Regenerate everything "
          "(tables, plots, this page) with", "", "```sh", "pip install -e '.[bench]'", cmd, "```", "",
          "(`--quick` for the CI size; `--json OUT` to keep the data, `--compare OLD.json` for ratios against an "
          "earlier run; `python -m bench.report OUT.json --out docs/` rewrites the page from saved data.) "
          "The machine is shared and noisy: figures are medians of several runs, and every comparison that "
          "matters (single against hybrid, one SSR setting against another) is measured side by side in one run.",
          "", "## The machine", "", _machine(data), ""]
    md += _headlines(s)

    if "hybrid" in s:
        md += ["## Single against hybrid as the main device's load grows (the paper's experiment)", "",
               "Load knob: the scene's light replicated K times at intensity / K with shadow rays (the same "
               "image, K times the lighting pass's BVH work). Single: every pass on the main device. Hybrid: "
               "SSR on the second device in its own OpenCL context, lag 1 (frame N merged with frame N-1's "
               "reflection), copies through host staging. Ideal = max(main stage, second stage + its copies) "
               "from the hybrid run's own profiling events; ideal speed-up = single / ideal. "
               "`efficiency` = measured / ideal speed-up (target >= 0.85 on the split CPU).", ""]
        img = plot_hybrid(s["hybrid"], images / "hybrid_load.png")
        if img:
            md += [f"![single against hybrid](images/{img.name})", ""]
        for setup, r in s["hybrid"]["setups"].items():
            if "error" in r:
                md += [f"**{setup}**: failed: {r['error']}", ""]
                continue
            md += [f"**{setup}** (`{r['roles']['pocl_env']}`): main {r['roles']['main']}, SSR {r['roles']['ssr']}; "
                   f"{r['scene'].split('/')[-1]} {r['width']}x{r['height']}, {r['frames']} frames x {r['rounds']} "
                   f"rounds a load, first 2 frames of a run left out. **Crossover: {r['crossover']['text']}.**", "",
                   table(r["points"], [("load", "K"), ("single_ms", "single ms"), ("hybrid_ms", "hybrid ms"),
                                       ("main_stage_ms", "main stage"), ("second_stage_ms", "second stage"),
                                       ("ideal_ms", "ideal ms"), ("speedup", "speed-up"),
                                       ("ideal_speedup", "ideal speed-up"), ("efficiency", "efficiency"),
                                       ("bottleneck", "bound by")]), ""]
            eff = [p["efficiency"] for p in r["points"]]
            md += [f"Efficiency over the loads: {min(eff):.2f} .. {max(eff):.2f}"
                   + (" (within 15% of ideal at every load)" if min(eff) >= 0.85 else
                      " (below 0.85 at some load)"), ""]
            serial = [p["over_serial"] for p in r["points"] if "over_serial" in p]
            if setup == "pthread2" and serial:  # one worker pool: the stages share the cores
                md += [f"Both of {setup}'s devices run on one worker pool, so its stages share the cores "
                       "and max() is not a bound it can reach; held against main stage + second stage "
                       f"instead, hybrid is {min(serial):.2f} .. {max(serial):.2f} of it.", ""]
    if "sweep" in s:
        md += ["## SSR error against run time", "",
               "For each grid point only the SSR pass runs, on one rendered frame (G-buffer, lighting and pack "
               "once). Time: the production kernel, median of 3 after a warm-up (profiling events). Error: the "
               "merged reflection `conf * ssr + (1 - conf) * env` (what the merge pass adds before its Fresnel "
               "weight) over the reflective pixels (geometry with roughness below the cut-off), against (a) the "
               "ray-traced reference `ref.rgb` (all a perfect reflection shows, off-screen content included) and "
               "(b) the converged SSR of the same method (linear: step 0.005 m; DDA: stride 1 px; no distance "
               "limit, 4096 steps): the tracer's own error. The DDA march has no step length; its step axis is "
               "the stride in pixels. Hit rate, false-hit rate (an SSR hit where the reference's hit is not "
               "visible on screen or projects more than 3 px away; Embree traces the mirror rays for the "
               "latter), step-cap rate (rays stopped by max_steps). FLIP: "
               + ("included." if s["sweep"]["scenes"] and next(iter(s["sweep"]["scenes"].values()))["rows"][0]["meta"]["flip"]
                  else "not installed (`flip-evaluator`), left out."), "",
               f"Device: {s['sweep']['device']['index']} {s['sweep']['device']['name']} "
               f"(PoCL {s['sweep']['device']['pocl_version']}).", ""]
        for name, sc in s["sweep"]["scenes"].items():
            img = plot_sweep(sc["rows"], images / f"sweep_{name}.png",
                             title=f"{name} {sc['rows'][0]['meta']['width']}x{sc['rows'][0]['meta']['height']}")
            write_csv(sc["rows"], images.parent / f"sweep_{name}.csv") if not quick else None
            md += [_sweep_md(name, sc, f"images/{img.name}" if img else None)]
            if not quick:
                md += [f"Every point: [`sweep_{name}.csv`](sweep_{name}.csv).", ""]
    if "lag" in s and "sequences" in s["lag"]:
        lag = s["lag"]
        md += ["## The price of the lag", "",
               f"{lag['scene'].split('/')[-1]}'s camera path at {lag['width']}x{lag['height']} on the split CPU "
               f"(main {lag['roles']['main']}, SSR {lag['roles']['ssr']}). Error of the lag-1 beauty against "
               "single mode's beauty of the same frame over the reflective pixels (median over frames 1..N-1; "
               "frame 0 has no reflection at all). Time saved: steady-state frame time of the synchronous hybrid "
               "(lag 0) and of single, minus lag 1's. `lag 0 = single`: the largest absolute difference of lag "
               "0's beauty from single's (the contract: equal to floating-point tolerance).", ""]
        img = plot_lag(lag, images / "lag.png")
        if img:
            md += [f"![price of the lag](images/{img.name})", ""]
        rows = [{**q, "mpf": q["camera_step"]["metres_per_frame"], "dpf": q["camera_step"]["degrees_per_frame"],
                 "first": (q.get("first_frame") or {}).get("rmse")} for q in lag["sequences"]]
        md += [table(rows, [("frames", "frames"), ("mpf", "m / frame"), ("dpf", "deg / frame"),
                            ("lag_rmse", "lag RMSE"), ("lag_psnr", "PSNR dB"), ("lag_ssim", "SSIM"),
                            ("lag_rmse_max", "worst RMSE"), ("first", "frame 0 RMSE (no SSR)"),
                            ("single_ms", "single ms"), ("lag0_ms", "lag 0 ms"), ("lag1_ms", "lag 1 ms"),
                            ("saved_vs_lag0_ms", "saved vs lag 0"), ("saved_vs_single_ms", "saved vs single"),
                            ("lag0_max_abs_diff", "lag 0 = single")]), ""]
    if "kernels" in s:
        md += ["## Every kernel and every copy", "",
               "Each pass alone on the frame's buffers, median of N after warm-up from profiling events. GB/s "
               "counts each port's bytes once (a lower bound of the traffic); `of stream` sets it beside the "
               "device's measured stream-copy bandwidth. Build time is apart (PoCL's on-disk cache may make it "
               "small); `first launch` includes PoCL's work-group compile. Copies: a lag-0 hybrid frame with both "
               "roles on the same device in two contexts (the Shared Data path).", ""]
        for d in s["kernels"]["devices"]:
            dev = d["device"]
            md += [f"**{dev['index']} {dev['name']}** (PoCL {dev['pocl_version']}), {d['scene'].split('/')[-1]} "
                   f"{d['width']}x{d['height']}; single-device frame {d['frame']['wall_ms']:.1f} ms wall, passes "
                   f"{d['frame']['sum_of_passes_ms']:.1f} ms; builds {sum(b['build_s'] for b in d['builds']):.2f} s "
                   f"for {len(d['builds'])} programs.", "",
                   table(d["passes"], [("pass", "pass"), ("kernel", "kernel"), ("ms", "ms"), ("min_ms", "min ms"),
                                       ("mpix_s", "Mpix/s"), ("mrays_s", "Mrays/s"), ("msteps_s", "Msteps/s"),
                                       ("gb_s", "GB/s"), ("fraction_of_stream", "of stream"),
                                       ("first_launch_s", "first launch s")]), "",
                   table(d["copies"]["copies"], [("copy", "copy"), ("what", "what"), ("bytes", "bytes"),
                                                 ("ms", "ms"), ("gb_s", "GB/s"), ("fraction_of_stream", "of stream")]),
                   "", f"Bytes a pixel: {d['copies']['bytes_per_pixel']}.", ""]
    if "limits" in s:
        from bench.limits import rows_of

        md += ["## Limits", "",
               "Copies between a reused host array and a device buffer (the Shared Data path), device to device, "
               "and the suite's own kernels (`kernels/bench_limits.cl`): stream copy (read + write), stream read, "
               "gathers with random indices and within +-64 of the work-item (a march's access).", ""]
        for d in s["limits"]["devices"]:
            md += [f"**{d['device']['index']} {d['device']['name']}** ({d['buffer_mib']} MiB buffers)", "",
                   table(rows_of(d), [("limit", "limit"), ("ms", "ms"), ("MB", "MB"), ("GB/s", "GB/s")]), ""]
    if "peers" in s:
        p = s["peers"]
        e = p.get("embree") or {}
        rows = [{"who": f"ours: {r['device']['index']} {r['device']['name']}", "ms": r["kernel_ms"],
                 "mr": r["mrays_per_s"], "ratio": r.get("ratio_vs_embree_trimesh"),
                 "same": r.get("same_triangle_fraction"), "build": r["program_build_s"]} for r in p["runs"]]
        if "trimesh_ms" in e:
            rows += [{"who": "Embree via trimesh", "ms": e["trimesh_ms"], "mr": e["trimesh_mrays_per_s"], "ratio": 1.0,
                      "build": e["scene_build_s"]},
                     {"who": "Embree (embreex direct)", "ms": e["embreex_direct_ms"], "mr": e["embreex_direct_mrays_per_s"]}]
        md += ["## Peers: the G-buffer against Embree", "",
               f"Primary rays of {p['scene'].split('/')[-1]} ({p['triangles']:,} triangles) at {p['width']}x{p['height']}; "
               f"host BVH build {p['bvh_build_s']:.2f} s. Ours writes the whole G-buffer; Embree returns the "
               "triangle index only (bench/README.md).", "",
               table(rows, [("who", "who"), ("ms", "ms"), ("mr", "Mrays/s"), ("ratio", "vs Embree (trimesh)"),
                            ("same", "same triangle"), ("build", "build s")]), ""]
        if "error" in e:
            md += [e["error"], ""]
    from bench.frame_budget import report_section as frame_budget_section
    from bench.gbuffer_embree import report_section as gbuffer_embree_section
    from bench.pack_compact import report_section as pack_compact_section

    md += gbuffer_embree_section(out)
    md += frame_budget_section(out)
    md += pack_compact_section(out)
    md += ramp_section(out)
    md += output_section(out)
    md += bvh_section(out)
    md += ["## Elsewhere", "",
           "- SSR time and bytes copied against the reflective fraction of the screen (0 to 100 %): "
           "`python -m bench.reflective`.",
           "- The same passes and the single/hybrid comparison on an NVIDIA H100 beside PoCL: [gpu.md](gpu.md).", ""]
    md += ["## Data", "", f"The JSON this page came from: `{json_path or 'see --json'}` (not committed: "
           "regenerate with the command above)." if json_path else "", ""]
    path = out / "results.md"
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text("\n".join(md) + "\n", encoding="utf-8")
    tmp.replace(path)
    return path


def bvh_section(out: Path) -> list[str]:
    """The host BVH build (issue 13) from ``bvh_build.json`` (``bench/bvh_build.py --baseline
    REV --embree``), ``bvh_quality.json`` (``bench.bvh_quality``) and ``embree_anchor.json``
    (``bench.embree_anchor``) beside the page, the ones that are there."""
    out = Path(out)
    md: list[str] = []
    path = out / "bvh_build.json"
    if path.is_file():
        saved = json.loads(path.read_text(encoding="utf-8"))
        meta, rows, fit = saved["meta"], saved["results"], saved.get("growth_exponent", {})
        for r in rows:
            for k in ("baseline_s", "embree_medium_2t_s", "embree_medium_1t_s"):
                r.setdefault(k, None)
            r["vs_e1"] = r["median_s"] / r["embree_medium_1t_s"] if r["embree_medium_1t_s"] else None
            r["vs_e2"] = r["median_s"] / r["embree_medium_2t_s"] if r["embree_medium_2t_s"] else None
            r["speedup"] = r["baseline_s"] / r["median_s"] if r["baseline_s"] else None
            e1c = r.get("embree_medium_1t_cpu")
            r["cpu_vs_e1"] = r["cpu_s"] / e1c if e1c else None
        load = meta.get("load_average")
        md += [f"`python bench/bvh_build.py --scenes {','.join(r['scene'] for r in rows)} --repeats "
               f"{meta.get('repeats')} --baseline-repeats {meta.get('baseline_repeats', '?')} --baseline "
               f"{meta.get('baseline')} --embree` at {meta.get('time', '?')} on "
               f"{meta.get('cpu', '?')} ({meta.get('cpu_count')} logical cores, shared: load average at the start "
               f"{', '.join(f'{x:.2f}' for x in load) if load else '?'}). Wall-clock medians of "
               f"{meta.get('repeats')} builds (the baseline, `ssr_cl/bvh.py` at {meta.get('baseline')}, the numpy "
               f"level-by-level build: {meta.get('baseline_repeats', '?')} a scene), all in one process, side by "
               "side; CPU seconds of the process beside them (all threads), which the load disturbs less. Ours is "
               "the compiled build (`ssr_cl/bvh_build.py`, one thread); Embree 3 is `rtcCommitScene` "
               "(bench/embree_anchor.c) on 1 and 2 threads (`1t`, `2t`). On a loaded machine a second Embree "
               "thread often finds no free core: compare CPU seconds too.", "",
               table(rows, [("scene", "scene"), ("triangles", "triangles"), ("baseline_s", "before s"),
                            ("median_s", "ours s"), ("cpu_s", "ours CPU s"), ("speedup", "before / ours"),
                            ("embree_medium_1t_s", "Embree medium 1t s"),
                            ("embree_medium_2t_s", "Embree medium 2t s"),
                            ("embree_medium_1t_cpu", "Embree medium 1t CPU s"),
                            ("embree_medium_2t_cpu", "Embree medium 2t CPU s"),
                            ("embree_high_1t_s", "Embree high 1t s"), ("embree_high_2t_s", "Embree high 2t s"),
                            ("vs_e1", "ours / Embree medium 1t"), ("vs_e2", "ours / Embree medium 2t"),
                            ("cpu_vs_e1", "ours / Embree medium 1t, CPU s")]), "",
               table(rows, [("scene", "scene"), ("sah_cost", "SAH cost ours"),
                            ("baseline_sah_cost", "SAH cost before"), ("nodes", "nodes"), ("depth", "depth"),
                            ("leaf_size_mean", "leaf mean"), ("triangle_visits", "triangle visits")]), ""]
        names = {"median_s": "ours", "cpu_s": "ours_cpu", "baseline_s": "before",
                 "baseline_cpu_s": "before_cpu"}
        if fit:
            md += ["Growth exponent p of a least-squares fit time ~ T^p over these sizes (`cpu` = of the "
                   "CPU seconds; a wall-clock fit is only as good as the load was steady through the run, so "
                   "on this shared machine read the CPU fits): "
                   + ", ".join(f"{names.get(k, k.removesuffix('_s'))} {v:.2f}" for k, v in fit.items())
                   + ".", ""]
    path = out / "bvh_quality.json"
    if path.is_file():
        q = json.loads(path.read_text(encoding="utf-8"))
        dev = q.get("device", {})
        md += [f"Tree quality on {Path(q['scene']).name} at {q['width']}x{q['height']} (`python -m bench.bvh_quality`): "
               f"our G-buffer kernel on {dev.get('index')} {dev.get('name')} (PoCL {dev.get('pocl_version')}) "
               f"through each tree, {q.get('rounds', '?')} rounds alternating, median over rounds; the node arrays are "
               f"{'byte-identical' if q.get('nodes_identical') else 'different'} and the two trees give "
               f"{q['same_triangle_fraction']:.2%} of the pixels the same triangle.", "",
               table(q["rows"], [("build", "build"), ("build_s", "build s"), ("sah_cost", "SAH cost"),
                                 ("nodes", "nodes"), ("depth", "depth"), ("gbuffer_mrays_s", "G-buffer Mrays/s")]),
               ""]
    path = out / "embree_anchor.json"
    if path.is_file():
        a = json.loads(path.read_text(encoding="utf-8"))
        if a.get("rays"):
            md += ["Embree 3 anchor (`python -m bench.embree_anchor`): the same primary rays, `rtcIntersect16` in "
                   "4x4 pixel tiles, 2 threads, median wall time.", "",
                   table(a["rays"], [("scene", "scene"), ("triangles", "triangles"), ("width", "width"),
                                     ("height", "height"), ("threads", "threads"), ("median_s", "s"),
                                     ("mrays_s", "Mrays/s")]), ""]
    return ["## BVH build", "", *md] if md else []


RAMP_COLUMNS = ("step", "load", "single_ms", "single_pthread_ms", "hybrid_ms", "adapt_ms", "auto_ms", "auto_mode",
                "hybrid_err", "adapt_err", "auto_err")


def output_section(out: Path) -> list[str]:
    """The output path (issue 15), measured apart with ``bench.frames`` and ``bench.exr_anchor``
    (not part of the suite's run): ``output_path.md`` beside the page, if it is there."""
    path = Path(out) / "output_path.md"
    if not path.is_file():
        return []
    return [path.read_text(encoding="utf-8").rstrip(), ""]


def ramp_section(out: Path) -> list[str]:
    """The load ramp (issue 8) from ``ramp.json`` beside the page, if it is there: its step
    table, targets and plot (the whole page: ramp.md)."""
    from bench import ramp

    path = Path(out) / "ramp.json"
    if not path.is_file():
        return []
    saved = json.loads(path.read_text(encoding="utf-8"))
    summary = saved.get("summary") or ramp.summarize(saved, saved.get("single_pthread"))
    host = saved.get("host", {})
    return ["## Load ramp: single, hybrid, hybrid + adapt and auto", "",
            f"`{saved.get('command', 'python -m bench.ramp --cpu-split')}` at {host.get('time', '?')} "
            f"(load average {', '.join(f'{x:.2f}' for x in host.get('load_average') or [])}): one sequence whose "
            f"main-device load K ramps {', '.join(map(str, saved['levels']))} ({saved['hold']} frames a step, "
            f"{saved['rounds']} rounds, {saved['width']}x{saved['height']}); median frame time (ms) a step and "
            "median reflective-pixel RMSE against single's frame. Method, events and notes: "
            "[ramp.md](ramp.md).", "",
            *ramp.step_table(summary, RAMP_COLUMNS), "", *ramp.target_lines(summary), "",
            "![frame time and error along the load ramp](images/ramp.png)", ""]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.report", description=__doc__.splitlines()[0])
    ap.add_argument("json", help="the suite's JSON (python -m bench.run --json OUT)")
    ap.add_argument("--out", default=str(ROOT / "docs"))
    a = ap.parse_args(argv)
    data = json.loads(Path(a.json).read_text(encoding="utf-8"))
    print(f"wrote {write_report(data, a.out, json_path=a.json)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
