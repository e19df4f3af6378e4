"""Error against run time: a sweep of the SSR parameters, one scene, one device.

``run_sweep(scene, device, grid, methods) -> rows`` renders the scene's G-buffer, lighting,
pack and ray-traced reference once (``SingleDeviceRenderer`` with ``reference=True``), then
runs only the SSR pass for every point of the grid, for each method:

- time: the production kernel (``SsrPass(method)``, no debug outputs), median of ``repeats``
  runs after ``warmup``, from OpenCL profiling events;
- one more run of the debug build (``SsrPass(debug=True)``) for ``ssr_status``,
  ``ssr_hit_px`` and ``ssr_steps`` (not timed: the debug stores cost time of their own).

What is compared: the *merged reflection*, what the merge pass adds to the lit image before
the Fresnel weight, ``refl = conf * ssr.rgb + (1 - conf) * env`` (``conf = clamp(ssr.a)``),
over the reflective pixels (geometry with roughness < the cut-off, the pixels the merge pass
gives SSR to), against

(a) the ray-traced reference ``ref.rgb`` (ReferencePass: the nearest hit of the mirror ray,
    shaded; the environment on a miss): all that a perfect reflection shows, so the error
    includes what screen space cannot see (off-screen and hidden surfaces);
(b) the converged SSR of the same method (its registry entry's ``converged``: linear step 0.005 m, dda stride 1 px;
    no distance limit, 4096 steps), merged the same way: what screen space can show at best,
    so this error is the tracer's own (step size, distance and step caps).

Metrics from ``ssr_cl.metrics.compare`` (RMSE, PSNR, SSIM; FLIP when ``flip_evaluator``
imports) on the tone-mapped reflection, ``tonemap(x) = x / (1 + x)`` per channel (data range
1): in linear radiance a few specular highlights seen in a mirror dominate the RMSE (before
re-shading, when SSR reused the colour the camera saw there, glossy_corridor had 22.7 linear
RMSE at every setting); display-referred values weigh every pixel alike. ``ref_linear_rmse`` keeps the linear RMSE. Rates over
the reflective pixels: ``hit_rate`` (status 1), ``step_cap_rate`` (status 4: ``max_steps``
ran out first), ``offscreen_rate`` (2), ``max_distance_rate`` (3); ``visible_rate`` is the
fraction whose reference hit is visible on screen (``ref.A``), the ceiling of a perfect SSR.
``false_hit_rate``: the fraction of SSR hits that are wrong, where the reference's hit is not
visible on screen (``ref.A == 0``), or, when Embree (``embreex`` through trimesh) is installed
to trace the mirror rays once on the host, where the SSR hit pixel lies more than
``FALSE_HIT_PX`` pixels from the projection of the reference hit (``false_hit_test`` in the
result says which test ran). ``hit_px_error`` is the median distance of the right hits.

The DDA march has no step length (it steps ``stride`` pixels), so its grid's step axis is the
stride; hiz visits pyramid cells, so its only axes are ``max_steps`` and ``max_distance``. ``pareto_front(rows)`` marks, per method, the points no other point beats in both
time and error; ``target_check(rows)`` finds, per method, the fastest point within 1% of the
converged error against the reference at no more than a quarter of the converged time.

``ssr-cl sweep SCENE`` (``add_sweep_parser`` / ``cmd_sweep``) writes the rows as JSON and CSV
and plots error against time (``plot_sweep``).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np

INF = math.inf
FALSE_HIT_PX = 3.0
def _converged(name: str) -> dict:
    from ssr_cl.ssr_methods import method

    return dict(method(name).converged)


def _axis(name: str) -> str:
    from ssr_cl.ssr_methods import method

    return method(name).sweep_axis


@dataclass(frozen=True)
class SweepGrid:
    """The axes of the sweep. ``step_length`` is the linear march's axis, ``stride`` the
    DDA's; ``max_distance`` and ``max_steps`` are shared. Timing: ``repeats`` after ``warmup``."""

    step_length: tuple = (0.01, 0.02, 0.05, 0.1, 0.2, 0.4)
    stride: tuple = (1.0, 2.0, 4.0, 8.0, 16.0)
    max_distance: tuple = (2.0, 5.0, 10.0, INF)
    max_steps: tuple = (32, 64, 128, 256, 512, 1024)
    repeats: int = 3
    warmup: int = 1

    @classmethod
    def quick(cls) -> "SweepGrid":
        return cls(step_length=(0.05, 0.2), stride=(1.0, 4.0), max_distance=(3.0, INF),
                   max_steps=(32, 256), repeats=2, warmup=1)

    def points(self, method: str) -> list[dict]:
        key = _axis(method)  # the method's cost axis (registry); the grid has one tuple an axis
        if key in ("max_distance", "max_steps"):  # an axis of its own (hiz: cell visits)
            return [{"max_distance": float(d), "max_steps": int(n)}
                    for d in self.max_distance for n in self.max_steps]
        steps = getattr(self, key)
        return [{key: float(s), "max_distance": float(d), "max_steps": int(n)}
                for s in steps for d in self.max_distance for n in self.max_steps]


# --------------------------------------------------------------------------------------------
# the reference hit, traced on the host (optional: Embree)


def _reference_hits(scene, images, cam, mask) -> np.ndarray | None:
    """Continuous pixel coordinates ``(2, H, W)`` of the mirror ray's nearest hit projected
    to the screen (NaN where none or behind the camera), traced with Embree; None without it."""
    try:
        import trimesh
        from trimesh.ray.ray_pyembree import RayMeshIntersector
    except Exception:
        return None
    h, w = mask.shape
    p = np.moveaxis(images["position"], 0, -1)[mask].astype(np.float64)
    n = np.moveaxis(images["normal"], 0, -1)[mask].astype(np.float64)
    v = cam.position[None, :] - p
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    ndv = (n * v).sum(axis=1, keepdims=True)
    n = np.where(ndv < 0, -n, n)  # two-sided, as reference.cl
    ndv = np.abs(ndv)
    r = -v + 2.0 * ndv * n
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    origin = p + n * 1e-3 * (1.0 + np.abs(p).max(axis=1, keepdims=True))
    tris = scene.triangles.astype(np.float64)
    try:
        mesh = trimesh.Trimesh(vertices=tris.reshape(-1, 3), faces=np.arange(len(tris) * 3).reshape(-1, 3),
                               process=False)
        loc, ray_idx, _ = RayMeshIntersector(mesh).intersects_location(origin, r, multiple_hits=False)
    except Exception:
        return None
    out = np.full((2, h, w), np.nan)
    if len(ray_idx):
        hom = np.c_[loc, np.ones(len(loc))] @ cam.world_to_clip.T
        with np.errstate(divide="ignore", invalid="ignore"):
            ndc = hom[:, :2] / hom[:, 3:4]
        front = hom[:, 3] > 0
        px = np.full((len(loc), 2), np.nan)
        px[front, 0] = (ndc[front, 0] + 1.0) * 0.5 * w
        px[front, 1] = (1.0 - ndc[front, 1]) * 0.5 * h
        ys, xs = np.nonzero(mask)
        out[0, ys[ray_idx], xs[ray_idx]] = px[:, 0]
        out[1, ys[ray_idx], xs[ray_idx]] = px[:, 1]
    return out


# --------------------------------------------------------------------------------------------
# the sweep


def _open(device):
    from ssr_cl.devices import Device, DeviceInfo

    return Device.open(device) if isinstance(device, DeviceInfo) else device


def tonemap(x: np.ndarray) -> np.ndarray:
    """Reinhard's ``x / (1 + x)`` per channel (negative values clamped to 0)."""
    x = np.maximum(np.asarray(x, np.float64), 0.0)
    return x / (1.0 + x)


def merged_reflection(ssr: np.ndarray, env) -> np.ndarray:
    """``conf * ssr.rgb + (1 - conf) * env`` as the merge pass forms it (before Fresnel)."""
    s = np.asarray(ssr, np.float64)
    conf = np.clip(np.nan_to_num(s[3]), 0.0, 1.0)
    rgb = np.maximum(np.nan_to_num(s[:3], nan=0.0, posinf=0.0, neginf=0.0), 0.0)
    e = np.asarray(env, np.float64).reshape(3, 1, 1)
    return conf * rgb + (1.0 - conf) * e


class _SsrRunner:
    """The SSR pass alone on a rendered frame's packed inputs, for any parameters."""

    def __init__(self, stage, width, height, template=None, cone: bool = False):
        """``template``: the frame's ``SsrPass``, whose re-shading every run keeps
        (``SsrPass.variant``), and its cone only with ``cone``: the sweep's errors are against
        the mirror-ray reference, which a cone's blur would count as error; None: the hit
        pixel's colour as it is."""
        from ssr_cl.passes.base import allocate
        from ssr_cl.passes.ssr import SsrPass

        from ssr_cl.passes.hiz import HizPass

        self.stage, self.w, self.h = stage, width, height
        self.template = template
        self.cone = bool(cone)
        self.ctx = dataclasses.replace(stage.ctx, settings=None)
        dbg = SsrPass("linear", debug=True)
        self.hiz = HizPass()  # the pyramid of the methods that march through one
        extra = [p for p in self.hiz.outputs if p.name not in stage.images]
        self.images = {**stage.images, **allocate(stage.device.context, extra, width, height)}
        self.debug_images = {**self.images, **allocate(stage.device.context, list(dbg.outputs), width, height)}
        self.host = {p.name: p.empty(width, height) for p in dbg.outputs}

    def make(self, method, params=None, debug=False):
        """The SSR pass of one run: the template's variant, or a plain ``SsrPass``."""
        from ssr_cl.passes.ssr import SsrPass

        if self.template is not None:
            return self.template.variant(method, params, debug=debug, cone=self.cone)
        return SsrPass(method, params, debug=debug)

    def _run(self, p, images) -> list:
        """The events of one SSR run: the pyramid build first where the method needs one (its
        time counts: it is part of the method's cost)."""
        from ssr_cl.passes.base import timed_events

        events = timed_events(self.hiz, self.hiz.run(self.ctx, images)) if p.entry.pyramid else []
        return events + [p.run(self.ctx, images, wait_for=events[-1:] or None)]

    def build_seconds(self, method: str) -> dict:
        from ssr_cl.passes.ssr import SsrPass

        out = {}
        for debug in (False, True):
            before = dict(self.stage.programs.build_seconds)
            t0 = time.perf_counter()
            self._run(self.make(method, debug=debug), self.debug_images)[-1].wait()
            new = {k: v for k, v in self.stage.programs.build_seconds.items() if k not in before}
            out["debug" if debug else "production"] = sum(new.values()) if new else 0.0
            out[("debug" if debug else "production") + "_first_run_s"] = time.perf_counter() - t0
        return out

    def time(self, method, params, warmup, repeats) -> list[float]:
        from ssr_cl.passes.ssr import SsrPass
        from ssr_cl.stage import event_ms

        p = self.make(method, params)
        for _ in range(warmup):
            self._run(p, self.images)[-1].wait()
        samples = []
        for _ in range(max(1, repeats)):
            events = self._run(p, self.images)
            events[-1].wait()
            samples.append(sum(event_ms(ev) for ev in events))
        return samples

    def outputs(self, method, params) -> dict[str, np.ndarray]:
        import pyopencl as cl

        from ssr_cl.passes.ssr import SsrPass

        p = self.make(method, params, debug=True)
        ev = self._run(p, self.debug_images)[-1]
        reads = [cl.enqueue_copy(self.stage.queue, self.host[o.name], self.debug_images[o.name],
                                 wait_for=[ev], is_blocking=False) for o in p.outputs]
        cl.wait_for_events(reads)
        return {k: v.copy() for k, v in self.host.items()}


def _point_row(method, point, samples, out, env, mask, ref_rgb, ref_vis, ref_px, conv_refl, ref_linear):
    """One row; ``ref_rgb`` and ``conv_refl`` are tone-mapped, ``refl`` comes back tone-mapped."""
    from ssr_cl.metrics import compare, rmse

    linear = merged_reflection(out["ssr"], env)
    refl = tonemap(linear)
    status = out["ssr_status"]
    n = max(int(mask.sum()), 1)
    hits = (status == 1) & mask
    nh = int(hits.sum())
    wrong = hits & ~ref_vis
    err_px = None
    if ref_px is not None:
        d = np.hypot(out["ssr_hit_px"][0] - ref_px[0], out["ssr_hit_px"][1] - ref_px[1])
        far = hits & ref_vis & ~(d <= FALSE_HIT_PX)  # NaN (no ref hit) counts as far
        right = hits & ref_vis & (d <= FALSE_HIT_PX)
        wrong = wrong | far
        err_px = float(np.median(d[right])) if right.any() else None
    med = statistics.median(samples)
    steps = int(out["ssr_steps"][mask].sum())
    row = {
        "method": method,
        "step_length": point.get("step_length") if _axis(method) == "step_length" else None,
        "stride": point.get("stride") if _axis(method) == "stride" else None,
        "max_distance": point["max_distance"],
        "max_steps": point["max_steps"],
        "converged": bool(point.get("converged", False)),
        "time_ms": med,
        "time_min_ms": min(samples),
        "samples_ms": samples,
        "steps": steps,
        "msteps_per_s": steps / (med * 1e3) if med > 0 else None,
        "hit_rate": nh / n,
        "false_hit_rate": int(wrong.sum()) / nh if nh else 0.0,
        "step_cap_rate": int(((status == 4) & mask).sum()) / n,
        "offscreen_rate": int(((status == 2) & mask).sum()) / n,
        "max_distance_rate": int(((status == 3) & mask).sum()) / n,
        "hit_px_error": err_px,
        "ref": compare(refl, ref_rgb, mask, 1.0),
        "ref_visible_rmse": rmse(refl, ref_rgb, mask & ref_vis),
        "ref_linear_rmse": rmse(linear, ref_linear, mask),
    }
    if conv_refl is not None:
        row["conv"] = compare(refl, conv_refl, mask, 1.0)
    return row, refl


class SweepSession:
    """What a sweep renders once on one device (G-buffer, lighting, pack, the ray-traced
    reference, the masks), and the row of any grid point from it. ``run_sweep`` makes one; on
    Dask (``ssr_cl.farm``) each worker keeps one for the whole sweep."""

    def __init__(self, scene, device, base=None):
        from ssr_cl.renderer import SingleDeviceRenderer
        from ssr_cl.settings import RenderSettings
        from ssr_cl.ssr_params import SsrParams

        self.scene = scene
        self.base = base = base or SsrParams()
        self.dev = dev = _open(device)
        self.settings = settings = RenderSettings(reference=True, ssr=base)
        t0 = time.perf_counter()
        renderer = SingleDeviceRenderer(dev, scene, settings)
        self.frame = frame = renderer.render()
        self.setup_s = time.perf_counter() - t0
        self.w, self.h = renderer.width, renderer.height
        images = frame.images
        self.env = np.asarray(scene.environment.color, np.float64)
        depth, orm = images["depth"], images["orm"]
        geometry = np.isfinite(depth) & (depth > 0)
        self.mask = geometry & (orm[1] < settings.roughness_cutoff)
        self.ref_linear = images["ref"][:3].astype(np.float64)
        self.ref_rgb = tonemap(self.ref_linear)
        self.ref_vis = images["ref"][3] > 0.5
        t0 = time.perf_counter()
        self.ref_px = _reference_hits(scene, images, frame.camera, self.mask)
        self.ref_hits_s = time.perf_counter() - t0
        self.runner = _SsrRunner(renderer.stage, self.w, self.h, renderer.passes.get("ssr"))

    def build_seconds(self, method: str) -> dict:
        return self.runner.build_seconds(method)

    def _row(self, method, point, grid, conv_refl):
        params = self.base.replace(**{k: v for k, v in point.items() if k != "converged"})
        samples = self.runner.time(method, params, grid.warmup, grid.repeats)
        out = self.runner.outputs(method, params)
        return _point_row(method, point, samples, out, self.env, self.mask, self.ref_rgb, self.ref_vis,
                          self.ref_px, conv_refl, self.ref_linear)

    def converged(self, method: str, grid: "SweepGrid") -> tuple[dict, np.ndarray]:
        """The converged point's row and its tone-mapped reflection (every other point of the
        method is compared with it)."""
        row, conv_refl = self._row(method, dict(_converged(method), converged=True), grid, None)
        row["conv"] = {"rmse": 0.0, "psnr": INF, "ssim": 1.0, "pixels": int(self.mask.sum())}
        return row, conv_refl

    def point(self, method: str, point: dict, grid: "SweepGrid", conv_refl) -> dict:
        return self._row(method, point, grid, conv_refl)[0]

    def meta(self, grid: "SweepGrid", builds: dict) -> dict:
        from ssr_cl.metrics import flip

        dev, mask, ref_vis = self.dev, self.mask, self.ref_vis
        return {
            "scene": str(self.scene.source),
            "width": self.w, "height": self.h,
            "device": dev.info.label if hasattr(dev, "info") else str(dev),
            "platform_version": dev.info.cl_device.platform.version.strip() if hasattr(dev, "info") else None,
            "reflective_pixels": int(mask.sum()),
            "visible_rate": float(ref_vis[mask].mean()) if mask.any() else 0.0,
            "roughness_cutoff": self.settings.roughness_cutoff,
            "metric_space": "tonemap x/(1+x), data range 1",
            "false_hit_test": (f"ref.A == 0 or > {FALSE_HIT_PX:g} px from the Embree hit"
                               if self.ref_px is not None else "ref.A == 0 (Embree not installed)"),
            "flip": flip(np.zeros((3, 3, 3)), np.zeros((3, 3, 3))) is not None,
            "base_params": self.base.as_dict(),
            "setup_s": self.setup_s,
            "reference_hits_s": self.ref_hits_s,
            "build_s": builds,
            "grid": dataclasses.asdict(grid),
            "frame_timings_ms": dict(self.frame.timings_ms),
        }


def finish_rows(rows: list[dict], meta: dict) -> list[dict]:
    """Mark the Pareto front and put ``meta`` on the first row (the rows in sweep order)."""
    front = pareto_front(rows)
    for i, row in enumerate(rows):
        row["pareto"] = i in front
    rows[0]["meta"] = meta
    return rows


def run_sweep(scene, device, grid: SweepGrid | None = None, methods: Sequence[str] | None = None,
              base=None, progress: Callable[[str], None] | None = None) -> list[dict]:
    """Rows of the sweep (module docstring), the converged point of each method first.

    ``device``: an ``ssr_cl.devices.Device`` or ``DeviceInfo``; ``base``: the ``SsrParams``
    the grid varies (other fields: thickness, fades, refinement...), default ``SsrParams()``.
    Each row carries ``meta`` only on the first row: scene, size, device, masks, build times.
    """
    from ssr_cl.ssr_methods import METHODS

    methods = METHODS if methods is None else methods
    grid = grid or SweepGrid()
    say = progress or (lambda s: None)
    session = SweepSession(scene, device, base)
    rows: list[dict] = []
    builds = {}
    for method in methods:
        builds[method] = session.build_seconds(method)
        row, conv_refl = session.converged(method, grid)
        rows.append(row)
        say(f"{method} converged: {row['time_ms']:.1f} ms, rmse vs ref {row['ref']['rmse']:.4f}")
        points = grid.points(method)
        for i, point in enumerate(points):
            rows.append(session.point(method, point, grid, conv_refl))
            if (i + 1) % 10 == 0 or i + 1 == len(points):
                say(f"{method}: {i + 1}/{len(points)} points")
    return finish_rows(rows, session.meta(grid, builds))


# --------------------------------------------------------------------------------------------
# analysis


def pareto_front(rows: Sequence[dict], error: str = "rmse", against: str = "ref") -> set[int]:
    """Indices of the rows, per method, that no other row of the method beats in both time
    and error (lower is better for both)."""
    front = set()
    for method in {r["method"] for r in rows}:
        idx = sorted((i for i, r in enumerate(rows) if r["method"] == method),
                     key=lambda i: (rows[i]["time_ms"], rows[i][against][error]))
        best = INF
        for i in idx:
            e = rows[i][against][error]
            if e < best:
                front.add(i)
                best = e
    return front


def target_check(rows: Sequence[dict], tolerance: float = 0.01, time_fraction: float = 0.25) -> dict:
    """Per method: the converged point, the fastest point whose RMSE against the ray-traced
    reference is within ``tolerance`` of the converged one's, and whether that point takes at
    most ``time_fraction`` of the converged time (the issue's target)."""
    out = {}
    for method in dict.fromkeys(r["method"] for r in rows):
        mine = [r for r in rows if r["method"] == method]
        conv = next((r for r in mine if r["converged"]), None)
        if conv is None:
            continue
        limit = conv["ref"]["rmse"] * (1.0 + tolerance)
        ok = [r for r in mine if not r["converged"] and r["ref"]["rmse"] <= limit]
        best = min(ok, key=lambda r: r["time_ms"]) if ok else None
        out[method] = {
            "converged": _brief(conv),
            "best_within_tolerance": _brief(best) if best else None,
            "time_ratio": best["time_ms"] / conv["time_ms"] if best else None,
            "met": bool(best and best["time_ms"] <= time_fraction * conv["time_ms"]),
            "tolerance": tolerance,
            "time_fraction": time_fraction,
        }
    return out


def _brief(r: dict) -> dict:
    keys = ("method", "step_length", "stride", "max_distance", "max_steps", "time_ms", "hit_rate",
            "false_hit_rate", "step_cap_rate")
    d = {k: r.get(k) for k in keys}
    d.update(ref_rmse=r["ref"]["rmse"], ref_psnr=r["ref"]["psnr"], ref_ssim=r["ref"]["ssim"],
             conv_rmse=r.get("conv", {}).get("rmse"))
    return d


def setting_label(r: dict) -> str:
    axis = _axis(r["method"])
    step = (f"step {r['step_length']:g} m, " if axis == "step_length"
            else f"stride {r['stride']:g} px, " if axis == "stride" else "")
    dist = "inf" if not math.isfinite(r["max_distance"]) else f"{r['max_distance']:g} m"
    return f"{r['method']}: {step}max dist {dist}, {r['max_steps']} steps"


CSV_COLUMNS = ("method", "step_length", "stride", "max_distance", "max_steps", "converged", "pareto",
               "time_ms", "time_min_ms", "msteps_per_s", "hit_rate", "false_hit_rate", "step_cap_rate",
               "offscreen_rate", "max_distance_rate", "hit_px_error", "ref_rmse", "ref_psnr", "ref_ssim",
               "ref_flip", "ref_visible_rmse", "ref_linear_rmse", "conv_rmse", "conv_psnr", "conv_ssim", "conv_flip")


def flat_row(r: dict) -> dict:
    d = {k: r.get(k) for k in CSV_COLUMNS}
    for against in ("ref", "conv"):
        for m in ("rmse", "psnr", "ssim", "flip"):
            d[f"{against}_{m}"] = r.get(against, {}).get(m)
    return d


def write_csv(rows: Sequence[dict], path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=list(CSV_COLUMNS))
        writer.writeheader()
        for r in rows:
            writer.writerow(flat_row(r))
    tmp.replace(path)
    return path


def plot_unavailable() -> str | None:
    """Why the sweep cannot draw its plot (matplotlib, a dependency, cannot be imported), or
    None when it can."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot  # noqa: F401
    except Exception as e:
        return f"matplotlib cannot be imported ({type(e).__name__}: {' '.join(str(e).split())})"
    return None


def plot_sweep(rows: Sequence[dict], path, title: str | None = None) -> Path | None:
    """Error (RMSE of the merged reflection) against SSR kernel time, against both references,
    every point per method, the Pareto front drawn as a line and the converged point starred.
    None when matplotlib cannot be imported (:func:`plot_unavailable` says why)."""
    if plot_unavailable() is not None:
        return None
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    from ssr_cl.ssr_methods import METHODS

    colours = dict(zip(METHODS, ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")))
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.6))
    for ax, against, label in ((axes[0], "ref", "RMSE vs ray-traced reference (tone-mapped)"),
                               (axes[1], "conv", "RMSE vs converged SSR (tracer error, tone-mapped)")):
        front = pareto_front(rows, against=against)
        for method in dict.fromkeys(r["method"] for r in rows):
            c = colours.get(method, None)
            idx = [i for i, r in enumerate(rows) if r["method"] == method and against in r
                   and not (against == "conv" and r["converged"])]  # 0 on a log axis
            t = [rows[i]["time_ms"] for i in idx]
            e = [rows[i][against]["rmse"] for i in idx]
            ax.scatter(t, e, s=12, alpha=0.35, color=c, label=f"{method} (all points)")
            fi = sorted((i for i in idx if i in front), key=lambda i: rows[i]["time_ms"])
            ax.plot([rows[i]["time_ms"] for i in fi], [rows[i][against]["rmse"] for i in fi], "-o",
                    ms=4, color=c, label=f"{method} Pareto front")
            conv = [rows[i] for i in idx if rows[i]["converged"]]
            if conv and against == "ref":
                ax.scatter([conv[0]["time_ms"]], [conv[0]["ref"]["rmse"]], marker="*", s=160, color=c,
                           edgecolor="k", zorder=5, label=f"{method} converged")
                ax.axhline(conv[0]["ref"]["rmse"] * 1.01, color=c, lw=0.8, ls=":")
                ax.axvline(conv[0]["time_ms"] / 4, color=c, lw=0.8, ls="--")
        ax.set_xscale("log")
        # a decade or less of time: matplotlib labels the minor ticks too, and they run together
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel("SSR kernel time, ms (median, OpenCL profiling)")
        ax.set_ylabel(label)
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------------------------
# `ssr-cl sweep SCENE`


def add_sweep_parser(subparsers, parents: Iterable = ()):
    """Register ``sweep`` on the ``ssr-cl`` subparsers (``parents``: shared flag parsers such
    as the one with ``--main-device`` and ``--cpu-split``)."""
    p = subparsers.add_parser("sweep", parents=list(parents),
                              help="SSR error against run time over a grid of parameters")
    p.add_argument("scene", help="a scene .toml, or a mesh file")
    p.add_argument("-o", "--output", default="out/sweep", help="output stem: STEM.json, STEM.csv, STEM.png")
    p.add_argument("--width", type=int, help="image width (default 480, 160 with --quick)")
    p.add_argument("--height", type=int, help="image height (default 270, 90 with --quick)")
    p.add_argument("--methods", default="linear,dda,hiz", help="comma-separated: linear, dda, hiz")
    p.add_argument("--quick", action="store_true", help="a small grid and image, for CI")
    p.add_argument("--repeats", type=int, help="timed runs per point (default 3)")
    p.add_argument("--device", metavar="SPEC", help="the device (else --main-device, else auto main)")
    p.set_defaults(func=cmd_sweep)
    return p


def _pick_device(args):
    from ssr_cl import devices

    if getattr(args, "cpu_split", False):
        devices.configure_cpu_split()
    found = devices.list_devices()
    spec = getattr(args, "device", None) or getattr(args, "main_device", None)
    info = devices.resolve_spec(spec, found, "--device") if spec else devices.choose_roles(found).main
    return devices.Device.open(info)


def cmd_sweep(args, rows_of: Callable | None = None) -> int:
    """``ssr-cl sweep``; ``rows_of(scene, grid, methods)``, when given, computes the rows instead
    of ``run_sweep`` on one device (``cli`` passes ``farm.sweep_on_cluster`` for Dask)."""
    from ssr_cl.errors import UsageError
    from ssr_cl.ssr_methods import METHODS
    from ssr_cl.scene import load_scene

    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        raise UsageError(f"--methods {args.methods!r}: choose from {', '.join(METHODS)}")
    w = args.width or (160 if args.quick else 480)
    h = args.height or (90 if args.quick else 270)
    if w < 8 or h < 8:
        raise UsageError(f"--width/--height {w}x{h}: at least 8x8 pixels")
    grid = SweepGrid.quick() if args.quick else SweepGrid()
    if args.repeats:
        grid = dataclasses.replace(grid, repeats=max(1, args.repeats))
    from ssr_cl.overrides import parse_set

    scene = load_scene(args.scene, parse_set(args.overrides)).with_size(w, h)
    if rows_of is not None:  # --workers/--scheduler: the rows come from a Dask cluster
        rows = rows_of(scene, grid, methods)
    else:
        device = _pick_device(args)
        rows = run_sweep(scene, device, grid, methods, progress=lambda s: print(f"sweep: {s}", file=sys.stderr))
    stem = Path(args.output)
    stem.parent.mkdir(parents=True, exist_ok=True)
    data = {"rows": rows, "targets": target_check(rows)}
    tmp = stem.with_name(f".{stem.name}.json.tmp")
    tmp.write_text(json.dumps(data, indent=1, default=_json_default), encoding="utf-8")
    tmp.replace(stem.with_suffix(".json"))
    write_csv(rows, stem.with_suffix(".csv"))
    plot = plot_sweep(rows, stem.with_suffix(".png"), title=f"{scene.source} {w}x{h}")
    if plot is None:
        from ssr_cl.log import warn

        warn(f"{stem.with_suffix('.png')} not written: {plot_unavailable()}; pip install matplotlib")
    print_summary(rows, data["targets"])
    print(f"wrote {stem.with_suffix('.json')}, {stem.with_suffix('.csv')}" + (f", {plot}" if plot else ""))
    return 0


def print_summary(rows, targets, file=None) -> None:
    out = file or sys.stdout
    for method, t in targets.items():
        c = t["converged"]
        print(f"{method}: converged {c['time_ms']:.1f} ms, RMSE vs ref {c['ref_rmse']:.4f}", file=out)
        b = t["best_within_tolerance"]
        if b:
            print(f"  fastest within {t['tolerance']:.0%} of it: {setting_label(b)}: {b['time_ms']:.2f} ms "
                  f"({t['time_ratio']:.3f} of converged), RMSE {b['ref_rmse']:.4f}, "
                  f"target <= {t['time_fraction']:g}x time {'met' if t['met'] else 'NOT met'}", file=out)
        else:
            print(f"  no point within {t['tolerance']:.0%} of the converged error", file=out)


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(type(o).__name__)
