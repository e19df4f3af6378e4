"""One pass's kernels against a variant source, alternated launch by launch in one process.

    python -m bench.kernel_ab --pass ssr --variant MY_SSR.cl [--scene scenes/mirror_floor.toml]
                              [--width 1280 --height 720] [--device SPEC] [--rounds 20] [--json OUT]
    python -m bench.kernel_ab --pass ssr --bundles 1   # or 2: the checkout's ssr_hiz8 stepping
                                                       # that many segments a work-item
    python -m bench.kernel_ab --pass ssr --variant OLD_SSR.cl --bundles 1   # both sides with 1

For trying a kernel change on a shared, noisy machine: a run of ``bench.frame_budget --before``
compares processes seconds apart, and the host's speed moves by more than a 5 % change between
them. Here one frame is rendered (``SingleDeviceRenderer``, ``RenderSettings()``), then the pass
``--pass`` runs again on that frame's images with the checkout's program and with the variant
source (the pass's kernel file replaced by ``--variant``, built with the same options and
includes), in pairs of alternating order (ABBA). Reported: each side's median device time (all
of the pass's timed commands), and the median and quartiles of the pairs' ratios, variant over
checkout. The variant's outputs are compared with the checkout's bit for bit first (a change that
should not change the image); ``--allow-different`` times it anyway. The pass must be one whose
inputs it does not write (every pass but ``compact``, whose counters a second run would add to).
The same source against itself gave 0.98 (quartiles 0.96-1.03) over 12 pairs here.
``--bundles N`` (the ssr pass of the hiz method) makes the variant the checkout's own source with
``SsrPass(bundles=N)``: N 8-pixel segments a work-item of ``ssr_hiz8``, where the checkout side
has what ``SsrPass.segments_for`` picks for the device; with ``--variant``, both sides step N
(a change to one form of the march timed where the device would pick the other).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_SCENE = ROOT / "scenes" / "mirror_floor.toml"


class VariantPrograms:
    """A ``ProgramCache`` stand-in whose kernel file ``stem`` is built from ``source``; every
    other program is the real cache's."""

    def __init__(self, real, stem: str, source: str):
        self.real, self.stem, self.source = real, stem, source
        self._kernels: dict = {}

    def kernel(self, name: str, kernel_name: str | None = None, defines=None):
        if name != self.stem:
            return self.real.kernel(name, kernel_name, defines)
        import pyopencl as cl

        from ssr_cl.programs import define_options, kernel_dir

        key = (kernel_name or name, define_options(defines))
        if key not in self._kernels:
            options = [*define_options(defines), *self.real.extra_options, "-I", str(kernel_dir())]
            program = cl.Program(self.real.context, self.source).build(options=options)
            self._kernels[key] = cl.Kernel(program, kernel_name or name)
        return self._kernels[key]

    def program(self, name: str, defines=None):
        return self.real.program(name, defines)


def compare(scene_path, width: int, height: int, spec: str | None, pass_name: str, variant: Path | None,
            rounds: int, allow_different: bool = False, bundles: int | None = None) -> dict:
    import numpy as np
    import pyopencl as cl

    from ssr_cl.devices import Device
    from ssr_cl.passes.base import timed_events
    from ssr_cl.renderer import SingleDeviceRenderer
    from ssr_cl.scene import load_scene
    from ssr_cl.settings import RenderSettings

    from bench.common import pick_device

    info = pick_device(spec)
    renderer = SingleDeviceRenderer(Device.open(info), load_scene(scene_path).with_size(width, height),
                                    RenderSettings())
    if pass_name not in renderer.passes or pass_name == "compact":
        runs = sorted(p for p in renderer.passes if p != "compact")
        raise SystemExit(f"bench.kernel_ab: --pass {pass_name!r}: not a pass this frame reruns ({', '.join(runs)})")
    renderer.render()
    stage, obj = renderer.stage, renderer.passes[pass_name]
    stem = getattr(obj, "kernel_file", pass_name)
    passes = {"checkout": obj, "variant": obj}
    sides = {"checkout": stage.ctx, "variant": stage.ctx}
    if variant is not None:
        sides["variant"] = dataclasses.replace(
            stage.ctx, programs=VariantPrograms(stage.ctx.programs, stem, Path(variant).read_text(encoding="utf-8")))
    if bundles is not None:  # another count of segments a work-item: the variant's, or both sides'
        if pass_name != "ssr" or getattr(obj, "method", None) != "hiz":
            raise SystemExit("bench.kernel_ab: --bundles is for --pass ssr of the hiz method")

        def with_bundles():
            other = copy.copy(obj)
            other.__dict__.pop("_defined_kernels", None)  # its own program (other defines)
            other.bundles = bundles
            if hasattr(obj, "chain"):
                other.chain = type(obj.chain)()  # its own record of the commands it ran
            return other

        passes["variant"] = with_bundles()
        if variant is None:
            variant = f"--bundles {bundles} (checkout: {obj.segments_for(stage.queue.device)})"
        else:  # the variant source against the checkout's, both with that many
            passes["checkout"] = with_bundles()
            variant = f"{variant}, both with --bundles {bundles}"

    def run(side) -> float:
        pas = passes[side]
        event = pas.run(sides[side], stage.images, None)
        event.wait()
        return sum((e.profile.end - e.profile.start) * 1e-6 for e in timed_events(pas, event))

    def outputs(side) -> dict:
        run(side)
        got = {}
        for port in obj.outputs:
            buf = stage.images[port.name]
            got[port.name] = np.empty(buf.size, np.uint8)
            cl.enqueue_copy(stage.queue, got[port.name], buf)
        return got

    a, b = outputs("checkout"), outputs("variant")
    same = {name: bool(np.array_equal(a[name], b[name])) for name in a}
    if not all(same.values()) and not allow_different:
        raise SystemExit(f"bench.kernel_ab: the variant's outputs differ ({same}); --allow-different times it anyway")
    times: dict[str, list[float]] = {"checkout": [], "variant": []}
    for k in range(rounds):
        for side in (("checkout", "variant") if k % 2 == 0 else ("variant", "checkout")):
            times[side].append(run(side))
    ratios = sorted(v / c for c, v in zip(times["checkout"], times["variant"]))
    q = statistics.quantiles(ratios, n=4) if len(ratios) > 1 else [ratios[0]] * 3
    return {"device": info.name, "pass": pass_name, "kernel_file": stem, "variant": str(variant),
            "outputs_identical": same, "rounds": rounds,
            "checkout_ms": statistics.median(times["checkout"]), "variant_ms": statistics.median(times["variant"]),
            "ratio_median": statistics.median(ratios), "ratio_quartiles": [q[0], q[2]], "samples_ms": times}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.kernel_ab", description=__doc__.splitlines()[0])
    ap.add_argument("--pass", dest="pass_name", default="ssr")
    ap.add_argument("--variant", type=Path, help="the kernel file to try (for the pass's .cl)")
    ap.add_argument("--bundles", type=int, choices=(1, 2),
                    help="the checkout's ssr_hiz8 with this many segments a work-item (with --variant: "
                         "both sides)")
    ap.add_argument("--scene", default=str(DEFAULT_SCENE))
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--device", metavar="SPEC")
    ap.add_argument("--rounds", type=int, default=20)
    ap.add_argument("--allow-different", action="store_true")
    ap.add_argument("--json", metavar="OUT")
    a = ap.parse_args(argv)
    if a.rounds < 1:
        ap.error("--rounds >= 1")
    if a.variant is None and a.bundles is None:
        ap.error("one of --variant and --bundles is required")
    if a.variant is not None and not a.variant.is_file():
        ap.error(f"--variant {a.variant}: no such file")
    r = compare(a.scene, a.width, a.height, a.device, a.pass_name, a.variant, a.rounds, a.allow_different,
                a.bundles)
    print(f"{r['pass']} on {r['device']}: checkout {r['checkout_ms']:.3f} ms, variant {r['variant_ms']:.3f} ms; "
          f"variant / checkout {r['ratio_median']:.3f} (quartiles {r['ratio_quartiles'][0]:.3f}-"
          f"{r['ratio_quartiles'][1]:.3f}) over {r['rounds']} pairs; outputs identical: {r['outputs_identical']}")
    if a.json:
        from bench.common import host_info, write_json

        write_json(a.json, {"benchmark": "kernel_ab", "host": host_info(), **r})
    return 0


if __name__ == "__main__":
    sys.exit(main())
