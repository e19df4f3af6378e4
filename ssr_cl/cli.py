"""The ``ssr-cl`` command: ``devices`` and ``render`` (``python -m ssr_cl`` is the same).

``main(argv) -> int`` parses, calls the library and turns every ``SsrError`` into one line on
stderr with its exit status (2 for usage, 1 for runtime); ``--debug`` shows tracebacks.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import threading
import warnings
from pathlib import Path

from ssr_cl import __version__
from ssr_cl.errors import SsrError, UsageError
from ssr_cl.farm import FarmOptions
from ssr_cl.settings import COMPRESSIONS, RenderSettings
from ssr_cl.ssr_methods import DEFAULT_METHOD, METHODS

DEFAULT_WRITERS = 2  # frames written at once (docs/results.md "Output path")

PROG = "ssr-cl"


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread as Ctrl-C is: every clean-up that Ctrl-C runs (the
    writer finishes or removes its temporary file) runs for it too; ``main`` exits with 143."""


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """SIGTERM raises :class:`Terminated` (once; a second SIGTERM during the clean-up is
    ignored so that it can finish). Only in the main thread; the old handler comes back."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        raise Terminated()

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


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


def _aov_list(text: str) -> tuple[str, ...]:
    from ssr_cl.aov import parse_aov

    try:
        return parse_aov(text)
    except UsageError as error:
        raise argparse.ArgumentTypeError(str(error).removeprefix("--aov: ")) from None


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
    """The scene of ``render`` and ``plan``: ``--set`` overrides, the bare-mesh options, the size."""
    from ssr_cl.overrides import parse_set
    from ssr_cl.scene import load_scene

    return load_scene(args.scene, parse_set(args.overrides), camera=args.camera, up=args.up,
                      floor=args.floor).with_size(args.width, args.height)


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
    scene_opts = _Parser(add_help=False)
    scene_opts.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                            help="override a scene value (repeatable): camera.fov_y=40, "
                                 "materials.floor.roughness=0.1, lights.0.intensity=20 (docs/scenes.md)")
    farm = _Parser(add_help=False)
    farm.add_argument("--workers", type=_positive_int, metavar="N",
                      help="spread the frames (or sweep points) over a local Dask cluster of N worker processes")
    farm.add_argument("--scheduler", metavar="ADDRESS",
                      help="use the Dask cluster of this scheduler (tcp://HOST:8786) instead")
    farm.add_argument("--chunk", type=_positive_int, metavar="N",
                      help="with --workers/--scheduler: frames a task (default: about two tasks a worker, at most 16)")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    dev = sub.add_parser("devices", parents=[common], help="list OpenCL devices and the auto roles")
    dev.add_argument("--json", action="store_true", help="machine-readable output")

    ren = sub.add_parser("render", parents=[common, scene_opts, farm], help="render a scene to a multi-channel EXR")
    ren.add_argument("scene", help="a scene .toml, or a .glb/.gltf/.obj/.ply mesh")
    ren.add_argument("-o", "--output", required=True, help="output .exr path")
    ren.add_argument("--width", type=_positive_int)
    ren.add_argument("--height", type=_positive_int)
    ren.add_argument("--mode", default="single", choices=("single", "hybrid", "auto"))
    ren.add_argument("--step-length", type=_finite_float, help="RayStepLength, metres (linear march)")
    ren.add_argument("--max-distance", type=_finite_float, help="MaxDistance, metres")
    ren.add_argument("--max-steps", type=_positive_int, help="hard cap on march steps")
    ren.add_argument("--thickness", type=_finite_float, help="depth-buffer thickness, metres")
    ren.add_argument("--ssr-method", default=DEFAULT_METHOD, choices=METHODS)
    ren.add_argument("--reference", action="store_true", help="add the ray-traced reference reflection")
    ren.add_argument("--reference-spp", type=_positive_int, default=1, metavar="N",
                     help="with --reference: N GGX-sampled rays a glossy pixel (1: the mirror ray)")
    ren.add_argument("--lag", type=int, choices=(0, 1), help="hybrid: 0 synchronous, 1 pipelined")
    ren.add_argument("--adapt", action="store_true",
                     help="tune step length / max distance / max steps each frame so the SSR device keeps up")
    ren.add_argument("--frames", type=_positive_int, default=1, help="render a sequence along the camera path")
    ren.add_argument("--resume", action="store_true",
                     help="skip writing frames whose EXR is already complete (an interrupted sequence)")
    ren.add_argument("--preview", metavar="PNG", help="also write a tone-mapped PNG of the beauty")
    ren.add_argument("--trace", metavar="JSON", help="write a Chrome/Perfetto trace of both devices")
    ren.add_argument("--half", action="store_true", help="store EXR channels as half floats (Z, P and id stay float)")
    ren.add_argument("--aov", metavar="LIST", type=_aov_list,
                     help="output groups written and read back, a comma list of "
                          "beauty,Z,N,P,albedo,orm,id,direct,emission,ssr,ref (default: all)")
    ren.add_argument("--compression", default=None, choices=COMPRESSIONS, metavar="NAME",
                     help=f"EXR compression: {'|'.join(COMPRESSIONS)} (default {RenderSettings.compression})")
    ren.add_argument("--writers", type=_positive_int, default=None,
                     help=f"EXR files written at once by a sequence (default {DEFAULT_WRITERS})")
    ren.add_argument("--spp", type=_positive_int, default=1, metavar="N",
                     help="antialiasing: N stratified jittered samples a pixel of the beauty "
                          "(the G-buffer channels stay those of the pixel centres)")
    _add_mesh_options(ren)
    _add_place(ren)

    pln = sub.add_parser("plan", parents=[common, scene_opts], help="print the compiled frame graph: passes, devices, copies")
    pln.add_argument("scene", help="a scene .toml, or a .glb/.gltf/.obj/.ply mesh")
    pln.add_argument("--width", type=_positive_int)
    pln.add_argument("--height", type=_positive_int)
    pln.add_argument("--mode", default="single", choices=("single", "hybrid"))
    pln.add_argument("--lag", type=int, choices=(0, 1), default=0, help="1: the pipelined plan of a sequence")
    pln.add_argument("--reference", action="store_true", help="with the ray-traced reference pass")
    pln.add_argument("--ssr-method", default=DEFAULT_METHOD, choices=METHODS)
    pln.add_argument("--dot", metavar="FILE", help="also write the graph as Graphviz (- for stdout)")
    pln.add_argument("--aov", metavar="LIST", type=_aov_list, help="the output groups read back (default: all)")
    _add_mesh_options(pln)
    _add_place(pln)

    from ssr_cl.sweep import add_sweep_parser

    add_sweep_parser(sub, parents=[common, scene_opts, farm])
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


def _list_devices(args):
    from ssr_cl import devices

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        if args.cpu_split:
            devices.configure_cpu_split()
        found = devices.list_devices()  # may move PoCL's kernel cache (a full disk) with a warning
    for w in caught:
        if issubclass(w.category, UserWarning):
            print(f"{PROG}: warning: {w.message}", file=sys.stderr)
    return devices, found


def _open_roles(args):
    devices, found = _list_devices(args)
    roles = devices.choose_roles(found, args.main_device, args.ssr_device)
    return devices, found, roles


def cmd_devices(args) -> int:
    devices, found = _list_devices(args)
    _, problems = devices.buildable(found)  # each device's probe once, for the table and the roles
    try:
        roles = devices.choose_roles(found, args.main_device, args.ssr_device, problems)
    except devices.DeviceError:  # the table first, then why no roles
        if not args.json:
            print(devices.describe_devices(found, None, problems))
        raise
    if args.json:
        print(json.dumps(devices.devices_as_json(found, roles, problems), indent=2))
    else:
        print(devices.describe_devices(found, roles, problems))
    return 0


def _warn_about(scene) -> None:
    from ssr_cl.log import warn
    from ssr_cl.scene import scene_warnings

    for message in scene_warnings(scene):
        warn(message)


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
    if args.lag == 1 and args.mode == "single":
        RenderSettings(mode=args.mode, lag=args.lag)  # the one-line error, before any loading
    farm = FarmOptions.from_args(args)
    if farm is not None:
        return _render_on_cluster(args, output, farm)
    scene = _load(args)
    scene.check_path(args.frames)  # an error, if any, is the one line: warnings come after it
    devices, found, roles = _open_roles(args)
    place, roles = _placement(args, found, roles, hybrid=args.mode != "single")
    settings = RenderSettings(
        mode=args.mode, ssr_method=args.ssr_method, ssr=_ssr_params(args),
        reference=args.reference or args.reference_spp > 1, reference_spp=args.reference_spp,
        lag=args.lag, half=args.half, adapt=args.adapt, place=place,
        aov=args.aov, **({"compression": args.compression} if args.compression else {}),
        spp=args.spp,
    )
    if args.preview and "beauty" not in settings.output_groups:
        raise UsageError(f"--preview {args.preview}: needs the beauty group in --aov")
    _warn_about(scene)
    if args.verbose:
        print(f"main device {roles.main.label}, ssr device {roles.ssr.label}: {roles.reason}",
              file=sys.stderr)
    render_to_files(scene, settings, roles, output, frames=args.frames, preview=args.preview,
                    trace=args.trace, verbose=args.verbose, resume=args.resume,
                    writers=args.writers or DEFAULT_WRITERS)
    return 0


def _render_on_cluster(args, output: Path, farm) -> int:
    """``render --frames N --workers/--scheduler``: the devices are opened on the workers."""
    from ssr_cl import farm as dask_farm
    from ssr_cl.settings import RenderSettings

    if args.trace:
        raise UsageError("--trace: not with --workers/--scheduler (each worker has its own clock)")
    settings = RenderSettings(
        mode=args.mode, ssr_method=args.ssr_method, ssr=_ssr_params(args),
        reference=args.reference or args.reference_spp > 1, reference_spp=args.reference_spp,
        lag=args.lag, half=args.half, adapt=args.adapt, spp=args.spp,
        aov=args.aov, **({"compression": args.compression} if args.compression else {}),
    )
    dask_farm.check_sequence_settings(settings, args.frames)
    scene = _load(args)
    scene.check_path(args.frames)
    dask_farm.render_sequence(scene, settings, dask_farm.DeviceFlags.from_args(args), output, args.frames,
                              farm, preview=args.preview, resume=args.resume)
    return 0


def cmd_plan(args) -> int:
    from ssr_cl.graph.describe import format_plan, plan_dot
    from ssr_cl.graph.placement import parse_place, policy_placement
    from ssr_cl.renderer import build_passes, compile_for
    from ssr_cl.settings import RenderSettings

    parse_place(args.place)
    scene = _load(args)
    devices, found, roles = _open_roles(args)
    hybrid = args.mode == "hybrid"
    place, roles = _placement(args, found, roles, hybrid=hybrid)
    settings = RenderSettings(mode=args.mode, ssr_method=args.ssr_method, reference=args.reference,
                              lag=args.lag, place=place, aov=args.aov)
    passes = build_passes(scene, settings)
    plan = compile_for(passes, settings, policy_placement(hybrid, settings.placement), args.lag, roles)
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

    farm = FarmOptions.from_args(args)
    if farm is not None and farm.chunk is not None:
        raise UsageError("--chunk: frames a task, for render --frames (a sweep batches its points itself)")
    if farm is None:
        return run(args)
    from ssr_cl import farm as dask_farm

    flags = dask_farm.DeviceFlags.from_args(args)
    return run(args, lambda scene, grid, methods: dask_farm.sweep_on_cluster(scene, flags, grid, methods, farm))


COMMANDS = {"devices": cmd_devices, "render": cmd_render, "plan": cmd_plan, "sweep": cmd_sweep}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    debug = "--debug" in argv
    try:
        with _sigterm_as_interrupt(), warnings.catch_warnings():
            if not debug:  # numpy's overflow/invalid warnings on extreme input: one line is the contract
                warnings.simplefilter("ignore", RuntimeWarning)
            args = build_parser().parse_args(argv)
            status = COMMANDS[args.command](args)
            sys.stdout.flush()  # a closed pipe shows here, not in the interpreter's final flush
            return status
    except BrokenPipeError:
        # the reader went away (``ssr-cl devices --json | head``): end quietly, as a shell tool
        # does; stdout goes to devnull so that the interpreter's final flush says nothing either
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        return 128 + signal.SIGPIPE
    except SsrError as error:
        if debug:
            raise
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return error.exit_status
    except Terminated:
        print(f"{PROG}: terminated", file=sys.stderr)
        return 128 + signal.SIGTERM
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
