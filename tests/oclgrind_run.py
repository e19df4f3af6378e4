"""Every kernel of ssr-cl once on a tiny scene, for the memory check under Oclgrind.

Run as ``oclgrind --data-races --uninitialized python tests/oclgrind_run.py`` (tests/test_oclgrind.py
does, and parses what Oclgrind reports). Without Oclgrind it runs on the first OpenCL device
found, which makes it a quick smoke test too.

The scene (9x7 pixels: not a multiple of the 8-pixel lanes nor of the 4x2 G-buffer tiles, so
every tail path runs) has a mirror floor, a glossy box, a rough sphere, a point light with
shadows and a directional light. Kernels run, by variant of the build options:

- gbuffer with GBUFFER_LANES 8 (CPU packets) and 1 (GPU path);
- lighting with shadows (SHADE_LANES 1), without shadows in 8 and 1 lanes, lights baked into
  the program and passed as a table;
- the pack in lighting's tail (LIGHT_PACK, every lighting variant) and as its own pass,
  compact (the reflective segments; SSR then marches only those), hiz (the depth pyramid
  of the default method), merge (SHADE_LANES 8 and 1), reference;
- ssr: ssr_linear8, ssr_linear, ssr_dda, ssr_hiz and ssr_hiz8 with two bundles a work-item
  (as two 8-lane marches and as one of 16; after their pyramid), each with and without
  SSR_WRITE_DEBUG, on the packed G-buffer of the frame and on one with NaN/Inf/garbage planted
  in it;
- readback's to_half (the --half read-back) over a length that is not a multiple of its
  work-group, values beyond the half range included, against numpy's float16.
- fill's fill_words (the SSR outputs outside the compacted segments, a copy's rows not
  carried) over counts that end inside a work-item and a group, with a guard past the end.
- the textured variant (HAS_TEXTURES, BVH_ALPHA, HAS_EMISSION): the scene plus a quad with a
  base colour texture of odd size whose alpha masks it, metallic-roughness, normal and emissive
  maps, UVs beyond [0, 1] (wrapping), in both G-buffer lane widths.

Prints one line per kernel run and ``oclgrind_run: ok`` at the end; exit status 0.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
import pyopencl as cl

from ssr_cl import devices
from ssr_cl.camera import CameraMatrices
from ssr_cl.devices import Device
from ssr_cl.passes.base import PassContext, allocate
from ssr_cl.passes.hiz import HizPass
from ssr_cl.passes.ssr import SsrParams, SsrPass
from ssr_cl.programs import ProgramCache
from ssr_cl.renderer import SingleDeviceRenderer
from ssr_cl.scene import scene_from_dict
from ssr_cl.settings import RenderSettings
from ssr_cl.stage import DeviceStage

WIDTH, HEIGHT = 9, 7

SCENE = {
    "camera": {"position": [0.0, 1.2, 3.0], "look_at": [0.0, 0.4, 0.0], "fov_y": 60.0,
               "near": 0.05, "far": 50.0, "width": WIDTH, "height": HEIGHT},
    "environment": {"color": [0.1, 0.2, 0.3]},
    "lights": [
        {"type": "point", "position": [1.0, 3.0, 2.0], "intensity": 20.0, "shadows": True},
        {"type": "directional", "direction": [-0.3, -1.0, -0.2], "intensity": 1.0},
    ],
    "materials": [
        {"name": "mirror", "base_color": [0.9, 0.9, 0.9], "roughness": 0.0, "metalness": 1.0},
        {"name": "glossy", "base_color": [0.8, 0.2, 0.1], "roughness": 0.3},
        {"name": "rough", "base_color": [0.2, 0.8, 0.2], "roughness": 0.9},
    ],
    "objects": [
        {"mesh": "plane", "size": [6.0, 6.0], "material": "mirror"},
        {"mesh": "box", "extents": [0.6, 0.6, 0.6], "translate": [-0.6, 0.3, 0.0], "material": "glossy"},
        {"mesh": "sphere", "radius": 0.35, "subdivisions": 1, "translate": [0.6, 0.35, -0.3],
         "material": "rough"},
    ],
}

# (label, features of the render): the build-option variants of gbuffer, lighting and merge
VARIANTS = (
    ("defaults (gbuffer 8 lanes, shadows)", {}),
    ("gbuffer 1 lane, no shadows, shade 1 lane, light table", {"gbuffer_lanes": 1, "shadows": False,
                                                               "shade_lanes": 1, "bake_lights": False}),
    ("no shadows, shade 8 lanes", {"gbuffer_lanes": 8, "shadows": False, "shade_lanes": 8}),
)
# image sizes: 1x1, a thin odd one, and two that are multiples of neither the lanes nor the tiles
SIZES = ((9, 7), (1, 1), (3, 5), (17, 2))
# SSR parameter sets run on every packed G-buffer (the defaults, then extremes)
SSR_PARAMS = (
    SsrParams(max_steps=64, jitter=0.5),
    SsrParams(step_length=1e-6, max_distance=1e30, max_steps=32, thickness=0.0, refine_steps=16,
              edge_fade=0.0, distance_fade=0.0),
    SsrParams(step_length=100.0, max_distance=0.01, stride=1024.0, start_offset=0.0),
)
# (method, lanes, bundles, wide_march): ssr_hiz8 with two bundles, as two 8-lane marches and one
# of 16 lanes
SSR_KERNELS = (("linear", 8, None, None), ("linear", 1, None, None), ("dda", 1, None, None),
               ("hiz", 1, None, None), ("hiz", 8, 2, False), ("hiz", 8, 2, True))
PASSES = ("gbuffer", "lighting with the pack in its tail", "compact", "hiz", "ssr", "merge", "reference")  # a frame's, for the log
UNINIT_TARGETS = ("gbuffer", "lighting", "pack", "compact", "hiz", "mips", "merge", "reference", "ssr_linear8",
                  "ssr_hiz8", "ssr_hiz8x2", "ssr_linear", "ssr_dda", "ssr_hiz")
# The build of every kernel under the uninitialized-value plugin. -cl-opt-disable: an optimised
# build folds an uninitialised read into a constant and the plugin reports nothing (the
# injected kernel, tests/oclgrind_inject.cl, gives 0 reports without it). -DSH_INLINE=inline:
# at -cl-opt-disable, shading.h's force-inlined functions leave an intrinsic Oclgrind 21.10
# cannot run (llvm.experimental.noalias.scope.decl); plain inline changes no value.
UNINIT_OPTIONS = ("-cl-opt-disable", "-DSH_INLINE=inline")
INJECT_SOURCE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "oclgrind_inject.cl")

# Written into every buffer before a kernel runs; any left afterwards is an element the kernel
# did not write (a later pass would read it uninitialised). float32/int32: a NaN whose int
# value no kernel writes; float16 planes: a half NaN.
POISON32 = np.uint32(0x7FC0DEAD)
POISON16 = np.uint16(0x7E01)


def log(msg: str) -> None:
    print(f"oclgrind_run: {msg}", flush=True)


def fail(msg: str):
    raise SystemExit(f"oclgrind_run: FAILED: {msg}")


def poison(queue, images: dict, ports) -> None:
    """Fill with the poison pattern by a host copy: after clEnqueueFillBuffer, Oclgrind 21.10's
    uninitialized-value plugin reports the values a later kernel writes there as uninitialised
    (a false report, seen with a kernel storing (float)i), so that a pass of two kernels (hiz:
    spans, then the reductions that read them) would be reported."""
    for port in ports:
        pattern = POISON16 if np.dtype(port.dtype).itemsize == 2 else POISON32
        buf = images[port.name]
        cl.enqueue_copy(queue, buf, np.full(buf.size // pattern.itemsize, pattern))
    queue.finish()


def read_back(queue, images: dict, ports, width: int, height: int) -> dict[str, np.ndarray]:
    out = {}
    for port in ports:
        out[port.name] = port.empty(width, height)
        cl.enqueue_copy(queue, out[port.name], images[port.name])
    queue.finish()
    return out


def check_written(what: str, arrays: dict[str, np.ndarray], ports) -> None:
    """Every element written (no poison left); float outputs finite (depth may be +inf)."""
    for port in ports:
        a = arrays[port.name]
        if port.name == "ssr_segments":  # a list: only its first `count` entries are written
            region = arrays.get("ssr_region")
            a = a.ravel()[: int(region[0]) if region is not None else 0]
        if np.dtype(port.dtype).kind == "i":
            left = int(np.count_nonzero(a.view(np.uint32) == POISON32))
        else:
            left = int(np.count_nonzero(np.isnan(a)))
            if port.pyramid:  # the depth pyramid: background cells are (+inf, -inf), never NaN
                pass
            elif port.name not in ("depth", "ssr_depth") and not np.all(np.isfinite(a)):
                fail(f"{what}: {port.name} has non-finite values")
        if left:
            fail(f"{what}: {left} elements of {port.name} not written (or NaN)")


def scene_of_size(width: int, height: int):
    data = {**SCENE, "camera": {**SCENE["camera"], "width": width, "height": height}}
    return scene_from_dict(data, f"oclgrind_run {width}x{height}")


def render_variant(device, scene, features, fuse_pack: bool = True) -> tuple[SingleDeviceRenderer, dict[str, np.ndarray]]:
    """One frame with every pass, each output poisoned first and checked written after;
    ``fuse_pack`` False: the pack as a pass of its own instead of lighting's tail."""
    renderer = SingleDeviceRenderer(device, scene, RenderSettings(reference=True, fuse_pack=fuse_pack))
    stage = renderer.stage
    stage.ctx.features = {**stage.ctx.features, **features}
    w, h = renderer.width, renderer.height
    ports = list(stage.ports.values())
    poison(stage.queue, stage.images, ports)
    renderer.render()
    host = read_back(stage.queue, stage.images, ports, w, h)
    check_written(f"{w}x{h} {features}", host, ports)
    return renderer, host


def planted(packed: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The packed G-buffer with NaN, Inf, negative and out-of-range values planted in it."""
    bad = {k: v.copy() for k, v in packed.items()}
    d, n, m, c = bad["ssr_depth"], bad["ssr_normal"], bad["ssr_material"], bad["ssr_color"]
    flat = [a.reshape(a.shape[0], -1) if a.ndim == 3 else a.reshape(1, -1)
            for a in (d, n, m, c)]
    fd, fn, fm, fc = flat
    k = fd.shape[1]
    for j, v in enumerate((np.nan, -np.inf, -1.0, 0.0, np.inf)):
        fd[0, j % k] = v
    fn[:, 1 % k] = np.float16(np.nan)
    fn[:, 2 % k] = np.float16(np.inf)
    fn[0, 3 % k] = np.float16(3.0)
    fm[0, 4 % k] = np.float16(np.nan)
    fm[0, 5 % k] = np.float16(-np.inf)
    fc[:, 6 % k] = np.float16(np.inf)
    fc[1, 7 % k] = np.float16(np.nan)
    return bad


def run_ssr(device, cam: CameraMatrices, packed, method: str, lanes: int, debug: bool,
            params: SsrParams, programs=None, bundles=None, wide_march=None) -> None:
    p = SsrPass(method, params, debug=debug, lanes=lanes, bundles=bundles, wide_march=wide_march)
    w, h = cam.width, cam.height
    cbuf = cl.Buffer(device.context, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR, hostbuf=cam.pack())
    ctx = PassContext(device.queue, programs or ProgramCache(device.context), w, h, cbuf, None, None)
    images = allocate(device.context, p.inputs + p.outputs, w, h)
    for port in p.inputs:
        if port.name in packed:
            cl.enqueue_copy(device.queue, images[port.name], np.ascontiguousarray(packed[port.name], port.dtype))
    poison(device.queue, images, p.outputs)
    if p.entry.pyramid:  # built from the same (maybe planted) inputs, and checked written
        hiz = HizPass()
        poison(device.queue, images, hiz.outputs)
        hiz.run(ctx, images).wait()
        check_written(f"hiz {w}x{h}", read_back(device.queue, images, hiz.outputs, w, h), hiz.outputs)
    p.run(ctx, images).wait()
    out = read_back(device.queue, images, p.outputs, w, h)
    check_written(f"ssr ({p.kernel_name}) {w}x{h}", out, p.outputs)
    steps = out.get("ssr_steps")
    if steps is not None and (steps.min() < 0 or steps.max() > params.max_steps):
        fail(f"ssr ({p.kernel_name}) steps outside [0, {params.max_steps}]")


def packed_of(host) -> dict[str, np.ndarray]:
    return {p.name: host[p.name] for p in SsrPass.inputs}


def run_to_half(device, programs, n: int = 1000) -> None:
    """to_half over ``n`` values in work-groups of 256 (the tail guarded), bit for bit numpy's."""
    src = np.linspace(-7.0e4, 7.0e4, n, dtype=np.float32)
    src[:4] = (np.inf, -np.inf, 1e-8, -0.0)
    ctx, queue = device.context, device.queue
    mf = cl.mem_flags
    a = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=src)
    out = np.full(n + 8, 0x7E01, np.uint16)  # poison, and a guard past the end
    b = cl.Buffer(ctx, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=out)
    kernel = programs.kernel("readback", "to_half")
    kernel.set_args(np.uint32(n), a, b)
    cl.enqueue_nd_range_kernel(queue, kernel, (-(-n // 256) * 256,), (256,)).wait()
    cl.enqueue_copy(queue, out, b)
    with np.errstate(over="ignore"):  # beyond 65504 both give inf
        want = src.astype(np.float16)
    if out[:n].tobytes() != want.tobytes():
        fail("to_half differs from numpy's float16")
    if not (out[n:] == 0x7E01).all():
        fail("to_half wrote past its n values")
    log(f"readback to_half over {n} values")


def run_fill(device, programs) -> None:
    """fill_words (ssr_cl.fill) over word counts that end inside a work-item and a group, with a
    guard past the end."""
    from ssr_cl.fill import fill

    for count in (1, 7, 1283):  # 2-byte values: 0.5, 3.5 and 641.5 words (the tail a fill command)
        out = np.full(count + 8, 0x7E01, np.uint16)
        b = cl.Buffer(device.context, cl.mem_flags.READ_WRITE | cl.mem_flags.COPY_HOST_PTR, hostbuf=out)
        cl.wait_for_events(fill(device.queue, programs, b, np.uint16(0x3C00), 2 * count))
        cl.enqueue_copy(device.queue, out, b)
        if not (out[:count] == 0x3C00).all() or not (out[count:] == 0x7E01).all():
            fail(f"fill of {count} halves differs from np.full, or wrote past them")
    log("fill_words over 1, 7 and 1283 halves")


def textured_scene(width: int, height: int, folder):
    """SCENE plus a textured, masked, emissive quad (the texture code's paths)."""
    import trimesh
    from PIL import Image
    from trimesh.visual.material import PBRMaterial

    rng = np.random.default_rng(0)
    img = lambda c: Image.fromarray((rng.random((3, 5, c)) * 255).astype(np.uint8))  # noqa: E731
    mat = PBRMaterial(baseColorTexture=img(4), metallicRoughnessTexture=img(3), normalTexture=img(3),
                      emissiveTexture=img(3), emissiveFactor=[0.5, 0.5, 0.5], alphaMode="MASK",
                      alphaCutoff=0.5)
    v = np.array([[-1.0, 0.0, 0.5], [1.0, 0.0, 0.5], [1.0, 1.5, 0.5], [-1.0, 1.5, 0.5]])
    uv = np.array([[-1.3, -0.7], [2.1, -0.7], [2.1, 1.9], [-1.3, 1.9]])  # wraps around
    trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 3]], process=False,
                    visual=trimesh.visual.TextureVisuals(uv=uv, material=mat)).export(f"{folder}/quad.glb")
    data = {**SCENE, "camera": {**SCENE["camera"], "width": width, "height": height},
            "objects": [*SCENE["objects"], {"mesh": "quad.glb"}]}
    return scene_from_dict(data, f"oclgrind_run textured {width}x{height}", folder)


def run_textured(device) -> None:
    import tempfile

    with tempfile.TemporaryDirectory() as folder:
        for width, height in ((9, 7), (3, 5)):
            scene = textured_scene(width, height, folder)
            for label, features in (("gbuffer 8 lanes", {}), ("gbuffer 1 lane", {"gbuffer_lanes": 1})):
                start = time.perf_counter()
                render_variant(device, scene, features)
                log(f"{width}x{height} textured, masked, emissive: {label} "
                    f"({time.perf_counter() - start:.1f} s)")


def run_all(device) -> None:
    run_textured(device)
    programs = ProgramCache(device.context)
    run_to_half(device, programs)
    run_fill(device, programs)
    for width, height in SIZES:
        scene = scene_of_size(width, height)
        cam = CameraMatrices.from_camera(scene.camera)
        packed = None
        for label, features in VARIANTS:
            start = time.perf_counter()
            _, host = render_variant(device, scene, features)
            packed = packed or packed_of(host)
            log(f"{width}x{height} {', '.join(PASSES)}: {label} ({time.perf_counter() - start:.1f} s)")
        start = time.perf_counter()
        render_variant(device, scene, {}, fuse_pack=False)
        log(f"{width}x{height} the pack as its own pass ({time.perf_counter() - start:.1f} s)")
        for name, data in (("frame", packed), ("planted NaN/Inf", planted(packed))):
            start = time.perf_counter()
            for params in SSR_PARAMS:
                for method, lanes, bundles, wide in SSR_KERNELS:
                    for debug in (False, True):
                        run_ssr(device, cam, data, method, lanes, debug, params, programs, bundles, wide)
            log(f"{width}x{height} ssr linear8, linear, dda, hiz, hiz8 (two bundles, 8 and 16 lanes) x {len(SSR_PARAMS)} parameter sets, "
                f"debug on and off, on the {name} G-buffer ({time.perf_counter() - start:.1f} s)")


def run_uninitialized(info, target: str, options: tuple[str, ...] = UNINIT_OPTIONS) -> None:
    """Render once with Oclgrind's uninitialized-value plugin off, then run ``target`` alone in
    a second context with it on (the plugin is chosen per context from the environment),
    its inputs uploaded: every input is initialised, so any report is the kernel's own. The
    kernel is built with ``options`` (``-cl-opt-disable``: an optimised build folds an
    uninitialised value into a constant and the plugin never sees it)."""
    os.environ.pop("OCLGRIND_UNINITIALIZED", None)
    width, height = SIZES[0]
    scene = scene_of_size(width, height)
    cam = CameraMatrices.from_camera(scene.camera)
    renderer, host = render_variant(Device.open(info), scene, {}, fuse_pack=target != "pack")
    os.environ["OCLGRIND_UNINITIALIZED"] = "1"
    device = Device.open(info)
    programs = ProgramCache(device.context, extra_options=options)
    log(f"{target} with the uninitialized-value plugin on, built with {' '.join(options) or 'no extra options'}")
    if target.startswith("ssr_"):
        method, lanes, bundles, wide = {
            "ssr_linear8": ("linear", 8, None, None), "ssr_linear": ("linear", 1, None, None),
            "ssr_dda": ("dda", 1, None, None), "ssr_hiz": ("hiz", 1, None, None),
            "ssr_hiz8": ("hiz", 8, None, None), "ssr_hiz8x2": ("hiz", 8, 2, True)}[target]
        for params in SSR_PARAMS:
            for debug in (False, True):
                run_ssr(device, cam, packed_of(host), method, lanes, debug, params, programs, bundles, wide)
        log(f"{target}: {len(SSR_PARAMS)} parameter sets, debug outputs on and off")
    else:
        stage = DeviceStage(device, scene, renderer.bvh, renderer.passes, [target], width, height,
                            renderer.settings, programs=programs)
        stage.set_camera(cam).wait()
        obj = renderer.passes[target]
        base = dict(stage.ctx.features)
        for label, features in VARIANTS:  # every build-option variant the memory check runs
            stage.ctx.features = {**base, **features}
            for port in obj.inputs:
                cl.enqueue_copy(stage.queue, stage.images[port.name], host[port.name])
            poison(stage.queue, stage.images, obj.outputs)
            stage.run(target).wait()
            check_written(f"{target} ({label})", read_back(stage.queue, stage.images, obj.outputs, width, height),
                          obj.outputs)
            log(f"{target}: {label}")
    log(f"{target} done ({len(programs.build_seconds)} builds)")


def run_injected(info, options: tuple[str, ...]) -> None:
    """tests/oclgrind_inject.cl (two uninitialised reads on purpose) with the plugin on, built
    with ``options``: Oclgrind must report both (tests/test_oclgrind.py reads its stderr)."""
    os.environ["OCLGRIND_UNINITIALIZED"] = "1"
    device = Device.open(info)
    with open(INJECT_SOURCE, encoding="utf-8") as f:
        program = cl.Program(device.context, f.read()).build(options=list(options))
    n = 8
    values = np.linspace(0.0, 1.0, n, dtype=np.float32)
    mf = cl.mem_flags
    src = cl.Buffer(device.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=values)
    outs = [cl.Buffer(device.context, mf.WRITE_ONLY, values.nbytes) for _ in range(2)]
    log(f"inject with the uninitialized-value plugin on, built with {' '.join(options) or 'no extra options'}")
    program.inject(device.queue, (n,), (n,), outs[0], outs[1], src, np.int32(n)).wait()
    log("inject done")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--uninitialized", metavar="KERNEL", choices=(*UNINIT_TARGETS, "inject"),
                        help="run only this kernel, in a context with OCLGRIND_UNINITIALIZED=1")
    parser.add_argument("--build-options", default=" ".join(UNINIT_OPTIONS),
                        help="with --uninitialized: the extra build options (default: %(default)s)")
    args = parser.parse_args(argv)
    found = devices.list_devices()
    if not found:
        fail("no OpenCL device")
    info = next((d for d in found if "oclgrind" in d.platform_name.lower()), found[0])
    log(f"device {info.label} ({info.platform_name})")
    if args.uninitialized:
        options = tuple(args.build_options.split())
        if args.uninitialized == "inject":
            run_injected(info, options)
        else:
            run_uninitialized(info, args.uninitialized, options)
    else:
        run_all(Device.open(info))
    log("ok")
    return 0


if __name__ == "__main__":
    sys.exit(main())
