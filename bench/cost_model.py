"""Measure the rows of the SSR cost model (``ssr_cl.adapt``) for some methods and refit it.

    python -m bench.cost_model [--methods hiz] [--out ssr_cl/data/ssr_cost_model.json]
                               [--scene scenes/mirror_floor.toml] [--device SPEC] [--repeats 3]

For each method, on the scene at 640x360 and 320x180: every setting of the ``--adapt`` ladder's
grid (``adapt.DEFAULT_STEP_LENGTHS`` where the method marches in view-space steps, times
``DEFAULT_MAX_DISTANCES`` times ``DEFAULT_MAX_STEPS``); ``ssr_ms`` is the median of ``repeats``
runs of the SSR pass alone (``sweep._SsrRunner``: OpenCL profiling, the depth pyramid's build
included for hiz) after one warm-up; ``rmse_vs_converged`` the RMSE of ``ssr.rgb * ssr.A`` over
the reflective pixels (finite depth, roughness < 0.6) against the same method at step 0.01 m,
max_distance 20 m, 4096 steps, as the shipped rows were measured. The rows of the other
methods are kept from the existing file and the model is refitted on all of them
(``CostModel.fit``), then written (temporary file, then rename).
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SIZES = ((640, 360), (320, 180))


def measure(method: str, scene_path, device, repeats: int) -> list[dict]:
    import numpy as np

    from ssr_cl import adapt
    from ssr_cl.renderer import SingleDeviceRenderer
    from ssr_cl.scene import load_scene
    from ssr_cl.settings import RenderSettings
    from ssr_cl.ssr_methods import method as ssr_method
    from ssr_cl.ssr_params import SsrParams
    from ssr_cl.sweep import _SsrRunner

    rows = []
    steps = adapt.DEFAULT_STEP_LENGTHS if ssr_method(method).sweep_axis == "step_length" else (0.05,)
    for w, h in SIZES:
        scene = load_scene(scene_path).with_size(w, h)
        renderer = SingleDeviceRenderer(device, scene, RenderSettings(ssr_method=method))
        frame = renderer.render()
        runner = _SsrRunner(renderer.stage, w, h, renderer.passes.get("ssr"))
        mask = np.isfinite(frame.images["depth"]) & (frame.images["orm"][1] < 0.6)
        conv = runner.outputs(method, SsrParams(step_length=0.01, max_distance=20.0, max_steps=4096))
        conv_refl = conv["ssr"][:3].astype(np.float64) * conv["ssr"][3].astype(np.float64)
        for s in steps:
            for d in adapt.DEFAULT_MAX_DISTANCES:
                for n in adapt.DEFAULT_MAX_STEPS:
                    params = SsrParams(step_length=s, max_distance=d, max_steps=n)
                    ms = statistics.median(runner.time(method, params, 1, repeats))
                    out = runner.outputs(method, params)
                    refl = out["ssr"][:3].astype(np.float64) * out["ssr"][3].astype(np.float64)
                    rmse = float(np.sqrt(np.mean((refl - conv_refl)[:, mask] ** 2)))
                    rows.append({"method": method, "step_length": s, "max_distance": d, "max_steps": n,
                                 "ssr_ms": round(ms, 3), "rmse_vs_converged": round(rmse, 6),
                                 "pixels": int(mask.sum()), "width": w, "height": h})
        print(f"cost_model: {method} {w}x{h} done", file=sys.stderr)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.cost_model", description=__doc__.split("\n")[0])
    ap.add_argument("--methods", default="hiz")
    ap.add_argument("--out", default=str(ROOT / "ssr_cl" / "data" / "ssr_cost_model.json"))
    ap.add_argument("--scene", default=str(ROOT / "scenes" / "mirror_floor.toml"))
    ap.add_argument("--device", metavar="SPEC")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)

    from bench.common import device_info, host_info
    from ssr_cl import devices
    from ssr_cl.adapt import CostModel

    found = devices.list_devices()
    info = devices.resolve_spec(args.device, found, "--device") if args.device else devices.choose_roles(found).main
    device = devices.Device.open(info)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    old = CostModel.load(args.out) if Path(args.out).exists() else None
    kept = [r for r in (old.rows or []) if r["method"] not in methods] if old else []
    new = [r for m in methods for r in measure(m, args.scene, device, args.repeats)]
    source = dict(old.source or {}) if old else {}
    source.setdefault("measured", {})
    for m in methods:
        source["measured"][m] = {"by": "python -m bench.cost_model", "device": device_info(device),
                                 "host": host_info(), "sizes": [list(s) for s in SIZES]}
    CostModel.fit(kept + new, source=source).save(args.out)
    print(f"wrote {args.out} ({len(new)} new rows for {', '.join(methods)}, {len(kept)} kept)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
