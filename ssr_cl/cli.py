"""The ``ssr-cl`` command: ``devices`` and ``render`` (``python -m ssr_cl`` is the same).

``main(argv) -> int`` parses, calls the library and turns every ``SsrError`` into one line on
stderr with its exit status (2 for usage, 1 for runtime); ``--debug`` shows tracebacks.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

from ssr_cl import __version__
from ssr_cl.errors import SsrError, UsageError
from ssr_cl.ssr_methods import METHODS

PROG = "ssr-cl"


class _Parser(argparse.ArgumentParser):
    """argparse that raises a one-line UsageError instead of printing usage and exiting."""

    def error(self, message):  # noqa: D401 - argparse's API
        raise UsageError(message)


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text} must be at least 1")
    return value


def _finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if value != value or value in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"{text} is not finite")
    return value


def _non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value} is negative")
    return value


def _add_mesh_options(p) -> None:
    """Options of a bare mesh file (ssr_cl.bare_mesh)."""
    p.add_argument("--camera", type=_non_negative_int, metavar="N",
                   help="bare glTF: look through the file's camera N (default: its first, if any)")
    p.add_argument("--up", default="y", choices=("y", "z"), help="bare mesh: the file's up axis")
    p.add_argument("--floor", default="none", choices=("mirror", "glossy", "none"),
                   help="bare mesh: a ground plane under it that shows reflections")


def _load(args):
    from ssr_cl.scene import load_scene

    return load_scene(args.scene, camera=args.camera, up=args.up, floor=args.floor).with_size(
        args.width, args.height)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="Two-device OpenCL renderer with screen-space reflections.")
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    common = _Parser(add_help=False)
    common.add_argument("-v", "--verbose", action="store_true", help="print per-pass times")
    common.add_argument("--debug", action="store_true", help="tracebacks instead of one-line errors")
    common.add_argument("--cpu-split", action="store_true",
                        help="on a CPU-only machine, run the two devices on separate cores (PoCL basic + pthread)")
    common.add_argument("--main-device", metavar="SPEC", help="P:D, a name substring, gpu, cpu, igpu or dgpu")
    common.add_argument("--ssr-device", metavar="SPEC", help="the device of the SSR pass (same SPEC forms)")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    dev = sub.add_parser("devices", parents=[common], help="list OpenCL devices and the auto roles")
    dev.add_argument("--json", action="store_true", help="machine-readable output")

    ren = sub.add_parser("render", parents=[common], help="render a scene to a multi-channel EXR")
    ren.add_argument("scene", help="a scene .toml, or a .glb/.gltf/.obj/.ply mesh")
    ren.add_argument("-o", "--output", required=True, help="output .exr path")
    ren.add_argument("--width", type=_positive_int)
    ren.add_argument("--height", type=_positive_int)
    ren.add_argument("--mode", default="single", choices=("single", "hybrid", "auto"))
    ren.add_argument("--step-length", type=_finite_float, help="RayStepLength, metres (linear march)")
    ren.add_argument("--max-distance", type=_finite_float, help="MaxDistance, metres")
    ren.add_argument("--max-steps", type=_positive_int, help="hard cap on march steps")
    ren.add_argument("--thickness", type=_finite_float, help="depth-buffer thickness, metres")
    ren.add_argument("--ssr-method", default="linear", choices=METHODS)
    ren.add_argument("--reference", action="store_true", help="add the ray-traced reference reflection")
    ren.add_argument("--lag", type=int, choices=(0, 1), help="hybrid: 0 synchronous, 1 pipelined")
    ren.add_argument("--adapt", action="store_true",
                     help="tune step length / max distance / max steps each frame so the SSR device keeps up")
    ren.add_argument("--frames", type=_positive_int, default=1, help="render a sequence along the camera path")
    ren.add_argument("--resume", action="store_true",
                     help="skip writing frames whose EXR is already complete (an interrupted sequence)")
    ren.add_argument("--preview", metavar="PNG", help="also write a tone-mapped PNG of the beauty")
    ren.add_argument("--trace", metavar="JSON", help="write a Chrome/Perfetto trace of both devices")
    ren.add_argument("--half", action="store_true", help="store EXR channels as half floats (Z and id stay float)")
    ren.add_argument("--spp", type=_positive_int, default=1, metavar="N",
                     help="antialiasing: N stratified jittered samples a pixel of the beauty "
                          "(the G-buffer channels stay those of the pixel centres)")
    _add_mesh_options(ren)
    _add_place(ren)

    pln = sub.add_parser("plan", parents=[common], help="print the compiled frame graph: passes, devices, copies")
    pln.add_argument("scene", help="a scene .toml, or a .glb/.gltf/.obj/.ply mesh")
    pln.add_argument("--width", type=_positive_int)
    pln.add_argument("--height", type=_positive_int)
    pln.add_argument("--mode", default="single", choices=("single", "hybrid"))
    pln.add_argument("--lag", type=int, choices=(0, 1), default=0, help="1: the pipelined plan of a sequence")
    pln.add_argument("--reference", action="store_true", help="with the ray-traced reference pass")
    pln.add_argument("--ssr-method", default="linear", choices=METHODS)
    pln.add_argument("--dot", metavar="FILE", help="also write the graph as Graphviz (- for stdout)")
    _add_mesh_options(pln)
    _add_place(pln)

    from ssr_cl.sweep import add_sweep_parser

    add_sweep_parser(sub, parents=[common])
    return parser


def _add_place(parser) -> None:
    parser.add_argument("--place", action="append", metavar="PASS=SPEC", default=[],
                        help="run PASS on the device SPEC (repeatable); --mode hybrid --ssr-device X "
                             "is --place ssr=X")


def _placement(args, found, roles, hybrid: bool):
    """``--place`` resolved: ((pass, device key), ...) and the roles with the placed devices."""
    from ssr_cl import devices
    from ssr_cl.graph.placement import parse_place

    place = parse_place(args.place)
    if not place:
        return (), roles
    return devices.resolve_placement(place, found, roles, hybrid=hybrid)


def _ssr_params(args):
    from ssr_cl.ssr_params import SsrParams

    overrides = {
        "step_length": args.step_length,
        "max_distance": args.max_distance,
        "max_steps": args.max_steps,
        "thickness": args.thickness,
    }
    return SsrParams(**{k: v for k, v in overrides.items() if v is not None})


def _open_roles(args):
    from ssr_cl import devices

    if args.cpu_split:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            devices.configure_cpu_split()
        for w in caught:
            print(f"{PROG}: warning: {w.message}", file=sys.stderr)
    found = devices.list_devices()
    roles = devices.choose_roles(found, args.main_device, args.ssr_device)
    return devices, found, roles


def cmd_devices(args) -> int:
    devices, found, roles = _open_roles(args)
    if args.json:
        print(json.dumps(devices.devices_as_json(found, roles), indent=2))
    else:
        print(devices.describe_devices(found, roles))
    return 0


def cmd_render(args) -> int:
    from ssr_cl.frames import render_to_files
    from ssr_cl.settings import RenderSettings

    output = Path(args.output)
    if output.suffix.lower() != ".exr":
        raise UsageError(f"-o {args.output}: the output must be an .exr file")
    if args.preview and Path(args.preview).suffix.lower() != ".png":
        raise UsageError(f"--preview {args.preview}: the preview must be a .png file")
    from ssr_cl.graph.placement import parse_place

    parse_place(args.place)  # a malformed --place fails before anything is loaded
    scene = _load(args)
    devices, found, roles = _open_roles(args)
    place, roles = _placement(args, found, roles, hybrid=args.mode != "single")
    settings = RenderSettings(
        mode=args.mode, ssr_method=args.ssr_method, ssr=_ssr_params(args),
        reference=args.reference, lag=args.lag, half=args.half, adapt=args.adapt, place=place,
        spp=args.spp,
    )
    if args.verbose:
        print(f"main device {roles.main.label}, ssr device {roles.ssr.label}: {roles.reason}",
              file=sys.stderr)
    render_to_files(scene, settings, roles, output, frames=args.frames, preview=args.preview,
                    trace=args.trace, verbose=args.verbose, resume=args.resume)
    return 0


def cmd_plan(args) -> int:
    from ssr_cl.graph.describe import format_plan, plan_dot
    from ssr_cl.graph.placement import parse_place, policy_placement
    from ssr_cl.render import build_passes, compile_for
    from ssr_cl.settings import RenderSettings

    parse_place(args.place)
    scene = _load(args)
    devices, found, roles = _open_roles(args)
    hybrid = args.mode == "hybrid"
    place, roles = _placement(args, found, roles, hybrid=hybrid)
    settings = RenderSettings(mode=args.mode, ssr_method=args.ssr_method, reference=args.reference,
                              lag=args.lag, place=place)
    passes = build_passes(scene, settings)
    plan = compile_for(passes, settings, policy_placement(hybrid, settings.placement), args.lag)
    labels = {key: roles.device_of(key).label for key in plan.device_keys}
    w, h = scene.camera.width, scene.camera.height
    title = f"plan of {Path(args.scene).name} at {w}x{h}, mode {args.mode}, lag {args.lag}"
    print(format_plan(plan, w, h, labels, title))
    if args.dot:
        text = plan_dot(plan, w, h, labels)
        if args.dot == "-":
            sys.stdout.write(text)
        else:
            from ssr_cl.exr import atomic_write_text

            atomic_write_text(args.dot, text)
    return 0


def cmd_sweep(args) -> int:
    from ssr_cl.sweep import cmd_sweep as run

    return run(args)


COMMANDS = {"devices": cmd_devices, "render": cmd_render, "plan": cmd_plan, "sweep": cmd_sweep}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    debug = "--debug" in argv
    try:
        args = build_parser().parse_args(argv)
        return COMMANDS[args.command](args)
    except SsrError as error:
        if debug:
            raise
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return error.exit_status
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except Exception as error:  # a bug: still one line, the traceback with --debug
        if debug:
            raise
        message = str(error).splitlines()[0] if str(error) else ""
        print(f"{PROG}: internal error: {type(error).__name__}: {message} (run with --debug for a traceback)",
              file=sys.stderr)
        return 1
