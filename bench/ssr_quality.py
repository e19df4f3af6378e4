"""SSR quality at the defaults, per bundled scene: coverage, wrong colours, time (issue 13).

    python -m bench.ssr_quality [--quick] [--json OUT] [--scenes a,b] [--methods linear,dda,hiz]
                                [--width W --height H] [--set name=value ...] [--device SPEC]
                                [--pictures DIR]

Each scene is rendered once with the ray-traced reference (``SingleDeviceRenderer``, as
``ssr_cl.sweep`` does), then the SSR pass alone runs per method at ``SsrParams()`` (plus any
``--set``): the debug build once for ``ssr_status`` (``sweep._SsrRunner.outputs``), the
production kernel ``repeats`` times for its time (``sweep._SsrRunner.time``, OpenCL profiling).

Over the *near-mirror* pixels (geometry with roughness <= 0.2) whose reference hit is visible
on screen (``ref.A > 0.5``, as the sweep decides it):

- ``coverage``: the share of them where SSR reports a hit;
- ``off_share``: of those hits, the share whose SSR colour (``ssr.rgb``, the lit colour at the
  hit pixel) differs from the reference's (``ref.rgb``) by more than 0.1 in some channel after
  ``sweep.tonemap`` (``x / (1 + x)``);
- ``false_hits``: hits on near-mirror pixels whose reference hit is *not* on screen, as a
  share of all their hits (SSR shows something where the truth is off screen);
- ``off_floor``: ``off_share`` of the method's converged march (``ssr_methods`` registry:
  linear 5 mm steps, dda 1 px, no distance limit, 4096 steps; other parameters the same):
  what is off whatever the march does. With ``--camera-colour`` SSR shows the colour the
  camera saw at the hit pixel, while the reference shades the hit as seen along the
  reflected ray, so view-dependent highlights (a metal wall's specular seen in a mirror) are
  off: that was most of the floor before re-shading (the default: the lights' highlights are
  shaded at the hit along the reflected ray, ``SsrPass(reshade_lights=...)``);
- ``off_vs_conv``: of the hits that the converged march also finds, the share whose colour
  differs from the converged march's by more than 0.1 tone-mapped: the tracer's own error
  (streaks, bands, rings, moiré), the part a march setting can remove.

``--pictures DIR`` writes ``DIR/ssr_quality_SCENE.png``: a row a method, with the beauty
(merged with that method's reflection), its ``ssr`` (rgb times confidence), the reference's
``ref`` (rgb times A) and a map of the near-mirror pixels: green found and right, red found and
off, yellow visible in the reference but missed, blue found where the reference is off screen.

``--reference-spp N`` (N > 1) adds the *glossy error*: the tone-mapped RMSE over glossy pixels
(roughness above 0.2 and under the cut-off) where SSR and a GGX reference of N rays a pixel
both see a hit, for the default method with cone-traced colour and with the mirror ray's
colour (``--set`` applies to both).

The SSR runs use the mirror ray's colour (no cone lookup, ``_SsrRunner(cone=False)``): the
reference of these metrics is the mirror ray's hit, which a cone's intended blur would count
as error; glossy pixels are measured against the GGX reference instead (below).

The issue's targets: on glossy_corridor and heavy, ``off_share`` <= 1 % and ``coverage`` >= 90 %.
Images are 480x270 (``--quick``: 240x135), or the scene's own size when smaller; ``--width``
and ``--height`` together give the size exactly.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCENES = ("glossy_corridor", "heavy", "mirror_floor", "grazing", "thin_objects", "offscreen")
NEAR_MIRROR = 0.2  # roughness at or below which a pixel counts as a near-mirror
OFF = 0.1  # tone-mapped colour difference that counts as wrong
TARGETS = {"glossy_corridor": (0.90, 0.01), "heavy": (0.90, 0.01)}  # coverage >=, off_share <=


def quality(images, out, near_mirror: float = NEAR_MIRROR, off: float = OFF, conv=None) -> dict:
    """Coverage, off share and false hits (module docstring) of one SSR run ``out`` (debug
    outputs) on a frame's ``images`` (depth, orm, ref); with ``conv`` (the outputs of a
    converged run) also ``off_vs_conv``."""
    import numpy as np

    from ssr_cl.sweep import tonemap

    depth, rough, ref = images["depth"], images["orm"][1], images["ref"]
    mirror = np.isfinite(depth) & (depth > 0) & (rough <= near_mirror)
    visible = ref[3] > 0.5
    pool = mirror & visible
    hit = out["ssr_status"] == 1
    found = pool & hit
    diff = np.abs(tonemap(out["ssr"][:3]) - tonemap(ref[:3])).max(axis=0)
    wrong = found & ~(diff <= off)  # NaN counts as wrong
    n_pool, n_found = int(pool.sum()), int(found.sum())
    n_mirror_hits = int((mirror & hit).sum())
    vs_conv = None
    if conv is not None:
        both = found & (conv["ssr_status"] == 1)
        d = np.abs(tonemap(out["ssr"][:3]) - tonemap(conv["ssr"][:3])).max(axis=0)
        vs_conv = int((both & ~(d <= off)).sum()) / int(both.sum()) if both.any() else None
    return {
        "off_vs_conv": vs_conv,
        "near_mirror_pixels": int(mirror.sum()),
        "visible_pixels": n_pool,
        "found": n_found,
        "coverage": n_found / n_pool if n_pool else None,
        "off": int(wrong.sum()),
        "off_share": int(wrong.sum()) / n_found if n_found else None,
        "false_hits": int((mirror & hit & ~visible).sum()) / n_mirror_hits if n_mirror_hits else None,
    }


def glossy_error(images, ref, near_mirror: float = NEAR_MIRROR) -> dict:
    """Tone-mapped RMSE of the SSR colour of a frame's *glossy* pixels (roughness above
    ``near_mirror`` and under the SSR cut-off) where both SSR and the GGX reference see a hit
    on screen (confidence > 0.5, ``ref.A`` > 0.5), against that reference (``ref`` of a render
    with ``--reference-spp N``)."""
    import numpy as np

    from ssr_cl.sweep import tonemap

    rough, depth = images["orm"][1], images["depth"]
    ssr = images["ssr"].astype(np.float64)
    pool = np.isfinite(depth) & (depth > 0) & (rough > near_mirror) & (rough < 0.6) & (ref[3] > 0.5) & (ssr[3] > 0.5)
    if not pool.any():
        return {"glossy_pixels": 0, "glossy_rmse": None}
    d = tonemap(ssr[:3]) - tonemap(ref[:3])
    return {"glossy_pixels": int(pool.sum()), "glossy_rmse": float(np.sqrt(np.mean(d[:, pool] ** 2)))}


def measure_glossy(scene, device, params, spp: int) -> dict:
    """The glossy error (``glossy_error``) of the default method with cone tracing on and off,
    against one GGX reference of ``spp`` rays a pixel."""
    from ssr_cl.renderer import SingleDeviceRenderer
    from ssr_cl.settings import RenderSettings

    out = {}
    ref = None
    for cone in (True, False):
        frame = SingleDeviceRenderer(device, scene, RenderSettings(reference=True, reference_spp=spp,
                                                                   ssr=params, cone=cone)).render()
        ref = frame.images["ref"] if ref is None else ref
        out["cone" if cone else "mirror_colour"] = glossy_error(frame.images, ref)
    out["reference_spp"] = spp
    return out


def measure_scene(path, device, params, methods, size, repeats, warmup, reference_spp: int = 0,
                  exact_size: bool = False, reshade: bool = True) -> dict:
    """Render ``path`` once with the reference, then each method's SSR at ``params``; with
    ``reference_spp`` > 1 also the glossy error of the default method (``measure_glossy``)."""
    from ssr_cl.renderer import SingleDeviceRenderer
    from ssr_cl.scene import load_scene
    from ssr_cl.settings import RenderSettings
    from ssr_cl.sweep import _SsrRunner

    scene = load_scene(path)
    w, h = scene.camera.width, scene.camera.height
    if w * h > size[0] * size[1] or exact_size:
        w, h = size
    scene = scene.with_size(w, h)
    t0 = time.perf_counter()
    renderer = SingleDeviceRenderer(device, scene, RenderSettings(reference=True, ssr=params, reshade=reshade))
    frame = renderer.render()
    render_s = time.perf_counter() - t0
    runner = _SsrRunner(renderer.stage, w, h, renderer.passes.get("ssr"))
    result = {"width": w, "height": h, "render_s": render_s, "methods": {}}
    from ssr_cl.ssr_methods import method as ssr_method

    for method in methods:
        samples = runner.time(method, params, warmup, repeats)
        out = runner.outputs(method, params)
        conv = runner.outputs(method, params.replace(**ssr_method(method).converged))
        q = quality(frame.images, out, conv=conv)
        q.update(off_floor=quality(frame.images, conv)["off_share"], ssr_ms=statistics.median(samples),
                 samples_ms=samples)
        result["methods"][method] = q
    if reference_spp > 1:
        result["glossy"] = measure_glossy(scene, device, params, reference_spp)
    return result, frame, runner


def picture(path, frame, outs: dict) -> None:
    """The rows of ``--pictures`` (module docstring) for one scene; ``outs``: method -> debug
    outputs of that method's SSR run."""
    import numpy as np

    from ssr_cl.exr import tonemap, write_png
    from ssr_cl.sweep import tonemap as tm01

    im = frame.images
    direct, ref = im["direct"], im["ref"]
    rough = im["orm"][1]
    mirror = np.isfinite(im["depth"]) & (im["depth"] > 0) & (rough <= NEAR_MIRROR)
    visible = ref[3] > 0.5
    rows = []
    for method, out in outs.items():
        ssr = out["ssr"].astype(np.float32)
        refl = ssr[:3] * ssr[3]
        # the beauty's own merge weights are the merge pass's; here the reflection is shown
        # added over direct, as a preview of what this method contributes
        beauty = direct + refl * (rough <= NEAR_MIRROR)
        hit = out["ssr_status"] == 1
        off = np.abs(tm01(ssr[:3]) - tm01(ref[:3])).max(axis=0) > OFF
        code = np.zeros(im["depth"].shape + (3,), np.uint8)
        code[mirror & hit & visible & ~off] = (40, 170, 60)
        code[mirror & hit & visible & off] = (220, 40, 40)
        code[mirror & ~hit & visible] = (240, 210, 40)
        code[mirror & hit & ~visible] = (60, 90, 230)
        rows.append(np.concatenate([tonemap(beauty), tonemap(refl), tonemap(ref[:3] * ref[3]), code], axis=1))
    gap = np.full((2,) + rows[0].shape[1:], 255, np.uint8)
    write_png(path, np.concatenate([r for row in rows for r in (row, gap)][:-1], axis=0))


def _value(text: str):
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    raise SystemExit(f"--set: {text!r} is not a number")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.ssr_quality", description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="240x135, one timed run")
    ap.add_argument("--json", metavar="OUT", help="write the results as JSON")
    ap.add_argument("--scenes", default=",".join(SCENES), help="comma-separated scene names")
    ap.add_argument("--methods", default="linear,dda,hiz")
    ap.add_argument("--width", type=int)
    ap.add_argument("--height", type=int)
    ap.add_argument("--repeats", type=int)
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="an SsrParams field away from its default (repeatable)")
    ap.add_argument("--device", metavar="SPEC", help="the device (default: the main device)")
    ap.add_argument("--pictures", metavar="DIR", help="write a picture a scene (module docstring)")
    ap.add_argument("--camera-colour", action="store_true",
                    help="SSR shows the colour the camera saw at the hit (RenderSettings(reshade=False)), "
                         "as before re-shading")
    ap.add_argument("--reference-spp", type=int, default=0, metavar="N",
                    help="also the glossy error against a GGX reference of N rays a pixel (0: not)")
    args = ap.parse_args(argv)

    from bench.common import device_info, host_info, print_table, write_json
    from ssr_cl import devices
    from ssr_cl.ssr_params import SsrParams

    size = (args.width or (240 if args.quick else 480), args.height or (135 if args.quick else 270))
    repeats = args.repeats or (1 if args.quick else 3)
    changes = dict(s.split("=", 1) for s in args.set)
    params = SsrParams().replace(**{k: _value(v) for k, v in changes.items()})
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    found = devices.list_devices()
    info = devices.resolve_spec(args.device, found, "--device") if args.device else devices.choose_roles(found).main
    device = devices.Device.open(info)

    rows, scenes = [], {}
    for name in [s.strip() for s in args.scenes.split(",") if s.strip()]:
        res, frame, runner = measure_scene(ROOT / "scenes" / f"{name}.toml", device, params, methods,
                                           size, repeats, 0 if args.quick else 1, args.reference_spp,
                                           exact_size=bool(args.width and args.height),
                                           reshade=not args.camera_colour)
        if "glossy" in res:
            g = res["glossy"]
            fmt = lambda v: "n/a" if v is None else f"{v:.4f}"
            print(f"ssr_quality: {name} glossy pixels {g['cone']['glossy_pixels']}: RMSE vs GGX reference "
                  f"({g['reference_spp']} spp) cone {fmt(g['cone']['glossy_rmse'])}, "
                  f"mirror-ray colour {fmt(g['mirror_colour']['glossy_rmse'])}", file=sys.stderr)
        scenes[name] = res
        if args.pictures:
            Path(args.pictures).mkdir(parents=True, exist_ok=True)
            picture(Path(args.pictures) / f"ssr_quality_{name}.png", frame,
                    {m: runner.outputs(m, params) for m in methods})
        for method, q in res["methods"].items():
            target = TARGETS.get(name)
            met = None if target is None or q["coverage"] is None else (
                q["coverage"] >= target[0] and (q["off_share"] or 0.0) <= target[1])
            q["target_met"] = met
            rows.append({"scene": name, "size": f"{res['width']}x{res['height']}", "method": method,
                         "pixels": q["visible_pixels"], "coverage": q["coverage"],
                         "off_share": q["off_share"], "off_floor": q["off_floor"],
                         "off_vs_conv": q["off_vs_conv"], "false_hits": q["false_hits"],
                         "ssr_ms": q["ssr_ms"], "target": {None: "", True: "met", False: "NOT met"}[met]})
        print(f"ssr_quality: {name} done", file=sys.stderr)
    print_table(rows, ("scene", "size", "method", "pixels", "coverage", "off_share", "off_floor",
                       "off_vs_conv", "false_hits", "ssr_ms", "target"))
    if args.json:
        data = {"params": params.as_dict(), "near_mirror_roughness": NEAR_MIRROR, "off_threshold": OFF,
                "targets": TARGETS, "reshade": not args.camera_colour,
                "device": device_info(device), "host": host_info(),
                "scenes": scenes}
        print(f"wrote {write_json(args.json, data)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
