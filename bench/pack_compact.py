"""Pack and compact, before and after their rewrite, side by side, with the bandwidth floor.

    python -m bench.pack_compact [--quick] [--json OUT] [--scene S] [--sizes 640x360,1280x720]
                                 [--device SPEC ...|all] [--before REV] [--repeats 9] [--warmup 2]

On each device (default: every device listed, so both PoCL builds where both are installed)
and frame size: one frame of the scene is rendered (``SingleDeviceRenderer``), then on its
G-buffer the pack and compact kernels of this checkout and those of revision ``--before``
(the kernels' text from ``git show REV:kernels/pack.cl`` and ``compact.cl``, built here, for
this comparison only) run in turns: each round times one launch of each of the four, from
profiling events, after ``--warmup`` untimed rounds; the figure is the median of the rounds
(interleaving keeps a shared machine's load changes out of the ratios).

Floor: the bytes each kernel must move (pack: depth 4 + normal 12 + roughness, metalness 8 +
colour 12 read, 18 written = 54 B a pixel; compact: depth 4 + normal 4 + roughness 2 read =
10 B a pixel, the segment list apart), moved by ``stream_copy`` of ``kernels/bench_limits.cl``
(float4 read + write, the anchor of ``bench.limits``), timed in the same rounds as the kernels
so that it sees the same load: ``after / floor`` is how far a kernel is from it.

Outputs are compared too: pack's depth, material and colour planes bit for bit, its normal
codes (the share that differ, and by how many half ulps at most); compact's region record and
its segment list as a set, at the scene's reach and at a short one (0.25 m), where the
reachable rows are not the whole frame.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
from pathlib import Path

import numpy as np

from bench.common import all_device_specs, device_info, host_info, open_device, print_table, write_json

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_SCENE = ROOT / "scenes" / "mirror_floor.toml"
DEFAULT_BEFORE = "7f1127c"  # the last revision with the scalar pack and the per-segment atomics
PACK_BYTES_PER_PIXEL = 54
COMPACT_BYTES_PER_PIXEL = 10
SHORT_REACH = 0.25
BUDGET_MS = 4.0  # issue 13: pack + compact at 1280x720


def old_source(rev: str, name: str) -> str:
    """kernels/NAME.cl as revision ``rev`` had it."""
    try:
        return subprocess.run(["git", "show", f"{rev}:kernels/{name}.cl"], cwd=ROOT, check=True,
                              capture_output=True, text=True).stdout
    except (OSError, subprocess.CalledProcessError) as e:
        raise SystemExit(f"bench.pack_compact: cannot read kernels/{name}.cl at {rev!r}: {e}") from None


def _parse_sizes(text: str) -> list[tuple[int, int]]:
    out = []
    for part in text.split(","):
        try:
            w, h = (int(v) for v in part.lower().split("x"))
        except ValueError:
            raise SystemExit(f"bench.pack_compact: --sizes: {part!r} is not WIDTHxHEIGHT") from None
        if w < 1 or h < 1:
            raise SystemExit(f"bench.pack_compact: --sizes: {part!r} is not a positive size")
        out.append((w, h))
    return out


def bench_one(device, scene, before: str, warmup: int, repeats: int) -> dict:
    """Before/after pack and compact on one device at the scene's size (module docstring)."""
    import pyopencl as cl

    from ssr_cl.graph.region import REGION_RESET
    from ssr_cl.passes.base import LOCAL_SIZE, allocate, global_size
    from ssr_cl.passes.compact import LOCAL as compact_local
    from ssr_cl.programs import kernel_dir
    from ssr_cl.renderer import SingleDeviceRenderer
    from ssr_cl.settings import RenderSettings

    # without re-shading: the pack of the old revision has no f0 output, so both pack the same;
    # the pack as its own pass (frames fuse it into lighting's tail), the stage measured here
    settings = RenderSettings(reshade=False, fuse_pack=False)
    r = SingleDeviceRenderer(device, scene, settings)
    r.render()
    stage, ctx = r.stage, r.stage.ctx
    if "pack" not in stage.passes or "compact" not in stage.passes:
        raise SystemExit(f"bench.pack_compact: {scene.source} has no reflective surface: no pack or compact pass")
    q, w, h = ctx.queue, ctx.width, ctx.height
    npix = w * h
    img = stage.images
    pack, compact = stage.passes["pack"], stage.passes["compact"]
    reach = compact.reach(ctx)
    cutoff = settings.roughness_cutoff

    flags = ["-I", str(kernel_dir())]
    old_pack = cl.Kernel(cl.Program(ctx.context, old_source(before, "pack")).build(options=flags), "pack")
    old_comp_source = old_source(before, "compact")
    old_comp = cl.Kernel(cl.Program(ctx.context, old_comp_source).build(options=flags), "ssr_compact")
    # the work-group each revision launched with: a revision with the group reduction requires
    # the compact pass's LOCAL, the first ones took the default
    old_local = compact_local if "reqd_work_group_size" in old_comp_source else LOCAL_SIZE
    new_comp = cl.Kernel(ctx.programs.program("compact"), "ssr_compact")
    outs_old = allocate(ctx.context, pack.outputs, w, h)
    old_pack.set_args(np.int32(w), np.int32(h), *(img[p.name] for p in pack.inputs),
                      *(outs_old[p.name] for p in pack.outputs))
    spr = -(-w // 8)
    seg = {k: cl.Buffer(ctx.context, cl.mem_flags.READ_WRITE, spr * h * 4) for k in ("before", "after")}
    reg = {k: cl.Buffer(ctx.context, cl.mem_flags.READ_WRITE, REGION_RESET.nbytes) for k in ("before", "after")}
    comp_in = [img["ssr_depth"], img["ssr_normal"], img["ssr_material"]]

    def set_compact(k, kernel, rch):
        kernel.set_args(ctx.camera, np.int32(w), np.int32(h), np.float32(cutoff), np.float32(rch),
                        *comp_in, seg[k], reg[k])

    def run_compact(k, kernel):
        local = old_local if k == "before" else compact_local
        cl.enqueue_copy(q, reg[k], REGION_RESET, is_blocking=False)
        return cl.enqueue_nd_range_kernel(q, kernel, global_size(spr, h, local), local)

    limits = cl.Program(ctx.context, (ROOT / "kernels" / "bench_limits.cl").read_text(encoding="utf-8")).build()
    anchors = {}
    for kernel, bpp in (("pack", PACK_BYTES_PER_PIXEL), ("compact", COMPACT_BYTES_PER_PIXEL)):
        n_f4 = bpp * npix // 32  # 16 bytes read + 16 written a work-item
        src = cl.Buffer(ctx.context, cl.mem_flags.READ_WRITE, n_f4 * 16)
        dst = cl.Buffer(ctx.context, cl.mem_flags.READ_WRITE, n_f4 * 16)
        cl.enqueue_fill_buffer(q, src, np.float32(1.0), 0, n_f4 * 16)
        k = cl.Kernel(limits, "stream_copy")
        k.set_args(src, dst, np.int32(n_f4))
        anchors[kernel] = (k, -(-n_f4 // 64) * 64, src, dst)

    def run_anchor(kernel):
        k, gsize = anchors[kernel][:2]
        return cl.enqueue_nd_range_kernel(q, k, (gsize,), (64,))

    variants = {
        ("pack", "floor"): lambda: run_anchor("pack"),
        ("compact", "floor"): lambda: run_anchor("compact"),
        ("pack", "before"): lambda: cl.enqueue_nd_range_kernel(q, old_pack, global_size(w, h), LOCAL_SIZE),
        ("pack", "after"): lambda: pack.run(ctx, img),
        ("compact", "before"): lambda: run_compact("before", old_comp),
        ("compact", "after"): lambda: run_compact("after", new_comp),
    }
    set_compact("before", old_comp, reach)
    set_compact("after", new_comp, reach)
    for _ in range(max(0, warmup)):
        for fn in variants.values():
            fn().wait()
    samples = {k: [] for k in variants}
    for _ in range(max(1, repeats)):
        for k, fn in variants.items():
            ev = fn()
            ev.wait()
            samples[k].append((ev.profile.end - ev.profile.start) * 1e-6)

    # outputs, before against after
    q.finish()
    checks = {}
    for p in pack.outputs:
        a, b = p.empty(w, h), p.empty(w, h)
        cl.enqueue_copy(q, a, outs_old[p.name])
        cl.enqueue_copy(q, b, img[p.name])
        bits = np.uint32 if a.dtype == np.float32 else np.uint16
        ua, ub = a.view(bits), b.view(bits)
        if p.name == "ssr_normal":
            differ = (ua != ub).any(axis=0)
            checks["pack_normal_codes_differ"] = float(differ.mean())
            checks["pack_normal_max_diff_half_ulps"] = int(np.abs(ua.astype(np.int64) - ub.astype(np.int64)).max())
        else:
            checks[f"pack_{p.name}_bit_identical"] = bool(np.array_equal(ua, ub))

    def compact_result(k):
        rr = np.empty(8, np.int32)
        cl.enqueue_copy(q, rr, reg[k])
        ss = np.empty(spr * h, np.int32)
        cl.enqueue_copy(q, ss, seg[k])
        return rr, np.sort(ss[: max(0, int(rr[0]))])

    for label, rch in (("scene_reach", reach), ("short_reach", SHORT_REACH)):
        for k, kernel in (("before", old_comp), ("after", new_comp)):
            set_compact(k, kernel, rch)
            run_compact(k, kernel).wait()
        (ra, sa), (rb, sb) = compact_result("before"), compact_result("after")
        checks[f"compact_{label}_region_before"] = ra[:5].tolist()
        checks[f"compact_{label}_region_identical"] = bool(np.array_equal(ra, rb))
        checks[f"compact_{label}_segments_identical"] = bool(np.array_equal(sa, sb))

    rows = []
    for kernel, bpp in (("pack", PACK_BYTES_PER_PIXEL), ("compact", COMPACT_BYTES_PER_PIXEL)):
        floor_ms = statistics.median(samples[(kernel, "floor")])
        b, a = statistics.median(samples[(kernel, "before")]), statistics.median(samples[(kernel, "after")])
        rows.append({"kernel": kernel, "before_ms": b, "after_ms": a, "speed_up": b / a,
                     "floor_ms": floor_ms, "before_of_floor": b / floor_ms, "after_of_floor": a / floor_ms,
                     "after_min_ms": min(samples[(kernel, "after")]), "floor_min_ms": min(samples[(kernel, "floor")]),
                     "floor_gb_s": bpp * npix / (floor_ms * 1e-3) / 1e9,
                     "bytes": bpp * npix, "samples_before_ms": samples[(kernel, "before")],
                     "samples_after_ms": samples[(kernel, "after")], "samples_floor_ms": samples[(kernel, "floor")]})
    total = {"kernel": "pack + compact",
             **{k: rows[0][k] + rows[1][k] for k in ("before_ms", "after_ms", "floor_ms", "bytes",
                                                     "after_min_ms", "floor_min_ms")}}
    total.update(speed_up=total["before_ms"] / total["after_ms"],
                 before_of_floor=total["before_ms"] / total["floor_ms"],
                 after_of_floor=total["after_ms"] / total["floor_ms"])
    rows.append(total)
    return {"width": w, "height": h, "pixels": npix, "reach_m": reach, "rows": rows, "checks": checks}


def _load():
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return None


def run(scene_path=DEFAULT_SCENE, sizes=((640, 360), (1280, 720)), specs=None, before=DEFAULT_BEFORE,
        warmup: int = 2, repeats: int = 9) -> dict:
    from ssr_cl.scene import load_scene

    scene = load_scene(str(scene_path))
    out = []
    for spec in specs or all_device_specs():
        dev = open_device(spec)
        res = [bench_one(dev, scene.with_size(w, h), before, warmup, repeats) for w, h in sizes]
        out.append({"device": device_info(dev), "load_average_after": _load(), "sizes": res})
    return {"scene": str(scene_path), "before": before, "devices": out}


def print_results(res: dict, file=None) -> None:
    for d in res["devices"]:
        dev = d["device"]
        print(f"{dev['index']} {dev['name']} (PoCL {dev['pocl_version']}); before = {res['before']}; "
              f"load average after: {d['load_average_after']}", file=file)
        for s in d["sizes"]:
            print(f"  {s['width']}x{s['height']}", file=file)
            print_table(s["rows"], ["kernel", "before_ms", "after_ms", "speed_up", "floor_ms",
                                    "before_of_floor", "after_of_floor", "after_min_ms", "floor_min_ms"],
                        file=file)
            print("  checks: " + ", ".join(f"{k}={v}" for k, v in s["checks"].items()), file=file)
        print(file=file)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.pack_compact", description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(DEFAULT_SCENE))
    ap.add_argument("--sizes", help="comma-separated WxH (default 640x360,1280x720; 160x90 with --quick)")
    ap.add_argument("--device", metavar="SPEC", action="append",
                    help="P:D, a name substring, cpu..., repeatable; all (the default): every device")
    ap.add_argument("--before", default=DEFAULT_BEFORE, help="git revision of the kernels compared against")
    ap.add_argument("--repeats", type=int)
    ap.add_argument("--warmup", type=int)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", metavar="OUT")
    a = ap.parse_args(argv)
    sizes = _parse_sizes(a.sizes or ("160x90" if a.quick else "640x360,1280x720"))
    specs = None if not a.device or "all" in a.device else a.device
    res = run(a.scene, sizes, specs, a.before, a.warmup if a.warmup is not None else (1 if a.quick else 2),
              a.repeats or (3 if a.quick else 9))
    print_results(res)
    if a.json:
        write_json(a.json, {"benchmark": "pack_compact", "host": host_info(), **res})
    return 0


if __name__ == "__main__":
    sys.exit(main())


def _f(v) -> str:
    return "-" if v is None else (f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}")


def report_section(out_dir) -> list[str]:
    """The "Pack and compact" section of docs/results.md from ``pack_compact.json`` beside the
    page (written by ``python -m bench.pack_compact --json docs/pack_compact.json``), if there."""
    import json

    path = Path(out_dir) / "pack_compact.json"
    if not path.is_file():
        return []
    data = json.loads(path.read_text(encoding="utf-8"))
    host = data.get("host", {})
    load = ", ".join(f"{x:.2f}" for x in host.get("load_average") or [])
    md = ["## Pack and compact", "",
          f"`python -m bench.pack_compact --json docs/pack_compact.json`, finished at {host.get('time', '?')}, on "
          f"{host.get('cpu', '?')} ({host.get('cpu_count', '?')} logical cores, shared with other work: load "
          f"average {load} at the end of the run), {Path(data['scene']).name}. Before = the kernels of revision "
          f"`{data['before']}` (scalar pack with `vstore_half` builtins and a 4-candidate search in float3; "
          "compact with 5 global atomics a segment), built from `git show` in the same process; after = "
          "this checkout (float8 lanes, integer half conversion; work-group reduction). Each round times "
          "one launch of each kernel and of the anchor (`stream_copy` of `kernels/bench_limits.cl` moving "
          "the bytes the kernel must move: pack 54 B a pixel, compact 10 B), from profiling events; "
          "medians of the rounds, minima beside them. `of floor` = kernel / anchor.", ""]
    for d in data["devices"]:
        dev = d["device"]
        for s in d["sizes"]:
            md += [f"**{dev['index']} {dev['name']}** (PoCL {dev['pocl_version']}), {s['width']}x{s['height']}", "",
                   "| kernel | before ms | after ms | speed-up | floor ms | before / floor | after / floor | "
                   "after min ms | floor min ms |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
            for r in s["rows"]:
                md.append("| " + " | ".join([r["kernel"]] + [_f(r.get(k)) for k in (
                    "before_ms", "after_ms", "speed_up", "floor_ms", "before_of_floor", "after_of_floor",
                    "after_min_ms", "floor_min_ms")]) + " |")
            c = s["checks"]
            md += ["", f"Outputs, before against after: depth, material and colour planes bit-identical: "
                   f"{c['pack_ssr_depth_bit_identical'] and c['pack_ssr_material_bit_identical'] and c['pack_ssr_color_bit_identical']}; "
                   f"normal codes that differ: {100 * c['pack_normal_codes_differ']:.2f} % of pixels, by at most "
                   f"{c['pack_normal_max_diff_half_ulps']} half ulp (the search now tells the candidates apart: "
                   "tests/test_pack.py); compact's region record and segment set identical at the scene's reach: "
                   f"{c['compact_scene_reach_region_identical'] and c['compact_scene_reach_segments_identical']}, "
                   f"at {SHORT_REACH} m: {c['compact_short_reach_region_identical'] and c['compact_short_reach_segments_identical']} "
                   f"(record {c['compact_short_reach_region_before']}).", ""]
    budget = []
    for d in data["devices"]:
        for s in d["sizes"]:
            if (s["width"], s["height"]) == (1280, 720):
                t = s["rows"][-1]
                budget.append(f"PoCL {d['device']['pocl_version']}: {_f(t['after_ms'])} ms median, "
                              f"{_f(t['after_min_ms'])} ms min (anchor {_f(t['floor_ms'])} / {_f(t['floor_min_ms'])} ms, "
                              f"{_f(t['after_of_floor'])}x of it)")
    if budget:
        md += [f"Budget (issue 13): pack + compact <= {BUDGET_MS:g} ms at 1280x720. Here: " + "; ".join(budget)
               + f". {'Met' if all(_met(d) for d in data['devices']) else 'Not met'} on this shared machine: the "
               "anchor alone (the bytes at stream-copy speed) is close to the budget, so the budget needs the "
               "kernels within ~1.2x of it, or fewer bytes (pack fused into lighting's tail).", ""]
    return md


def _met(d) -> bool:
    return all(s["rows"][-1]["after_ms"] <= BUDGET_MS for s in d["sizes"] if (s["width"], s["height"]) == (1280, 720))
