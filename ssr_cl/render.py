"""One frame on one device: the passes of the compiled graph, run in order, timed.

``DeviceStage`` is what a device holds for a scene: its program cache, the scene geometry,
the camera buffer and one buffer per image of the passes placed on it, all made once.
``SingleDeviceRenderer`` runs the whole graph on one stage (``--mode single``); the hybrid
schedules in ``ssr_cl.pipeline`` drive two stages with the same passes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
import pyopencl as cl

from ssr_cl.bvh import build_bvh
from ssr_cl.camera import CAMERA_DTYPE, CameraMatrices
from ssr_cl.geometry import upload_scene
from ssr_cl.graph import Plan, RunPass, compile_graph
from ssr_cl.passes.base import PassContext, Port, allocate
from ssr_cl.passes.gbuffer import GBufferPass
from ssr_cl.passes.lighting import LightingPass
from ssr_cl.passes.merge import MergePass
from ssr_cl.passes.pack import PackPass
from ssr_cl.passes.reference import ReferencePass
from ssr_cl.passes.ssr import SsrPass
from ssr_cl.programs import ProgramCache
from ssr_cl.settings import RenderSettings

# Images read back for the EXR (DESIGN.md "EXR channels"); "ref" only with --reference.
OUTPUT_IMAGES = ("beauty", "depth", "normal", "position", "albedo", "orm", "material", "direct", "ssr")


def scene_reflects(scene, settings: RenderSettings) -> bool:
    """Whether any material is smooth enough for the SSR pass (``roughness < cut-off``)."""
    used = np.unique(scene.material_ids)
    return any(scene.materials[i].roughness < settings.roughness_cutoff for i in used)


def build_passes(scene, settings: RenderSettings) -> dict[str, object]:
    """The pass objects this scene needs, by name; the graph connects them by port names."""
    reflects = scene_reflects(scene, settings)
    passes = {
        "gbuffer": GBufferPass(),
        "lighting": LightingPass(scene.lights, scene.environment),
        "merge": MergePass(scene.environment, with_ssr=reflects),
    }
    if reflects:
        passes["pack"] = PackPass()
        passes["ssr"] = SsrPass(settings.ssr_method, settings.ssr)
    if settings.reference:
        passes["reference"] = ReferencePass(scene.lights, scene.environment)
    return passes


def port_table(passes: Mapping[str, object]) -> dict[str, tuple[tuple[str, ...], tuple[str, ...]]]:
    return {
        name: (tuple(p.name for p in obj.inputs), tuple(p.name for p in obj.outputs))
        for name, obj in passes.items()
    }


def wanted_images(passes: Mapping[str, object], settings: RenderSettings) -> tuple[str, ...]:
    produced = {p.name for obj in passes.values() for p in obj.outputs}
    wanted = [w for w in OUTPUT_IMAGES if w in produced]
    if settings.reference:
        wanted.append("ref")
    return tuple(wanted)


def event_ms(event: cl.Event) -> float:
    """Device time of a finished command from its profiling counters, in milliseconds."""
    return (event.profile.end - event.profile.start) * 1e-6


@dataclass
class Frame:
    """What one rendered frame hands back: host images by port name, and its timings."""

    images: dict[str, np.ndarray]
    timings_ms: dict[str, float]
    passes: tuple[str, ...]
    camera: CameraMatrices
    extra: dict = field(default_factory=dict)


class DeviceStage:
    """The resources of one scene on one device, made once and reused every frame."""

    def __init__(self, device, scene, bvh, passes: Mapping[str, object], names: Sequence[str],
                 width: int, height: int, settings: RenderSettings, with_geometry: bool = True,
                 programs: ProgramCache | None = None):
        self.device = device
        self.passes = {n: passes[n] for n in names}
        self.programs = programs or ProgramCache(device.context)
        ports: dict[str, Port] = {}
        for obj in passes.values():  # every image a pass here reads or writes
            for p in (*obj.inputs, *obj.outputs):
                ports.setdefault(p.name, p)
        used = {p.name for n in names for p in (*passes[n].inputs, *passes[n].outputs)}
        self.ports = {k: v for k, v in ports.items() if k in used}
        self.images = allocate(device.context, list(self.ports.values()), width, height)
        self.geometry = upload_scene(device.context, scene, bvh) if with_geometry else None
        self.camera = cl.Buffer(device.context, cl.mem_flags.READ_ONLY, CAMERA_DTYPE.itemsize)
        self.ctx = PassContext(device.queue, self.programs, width, height, self.camera,
                               self.geometry, settings)
        self.host = {k: p.empty(width, height) for k, p in self.ports.items()}

    @property
    def queue(self) -> cl.CommandQueue:
        return self.device.queue

    def set_camera(self, camera: CameraMatrices, wait_for=None) -> cl.Event:
        return cl.enqueue_copy(self.queue, self.camera, camera.pack(), is_blocking=False,
                               wait_for=wait_for)

    def run(self, name: str, wait_for=None) -> cl.Event:
        return self.passes[name].run(self.ctx, self.images, wait_for)

    def read(self, names: Sequence[str], wait_for=None) -> list[cl.Event]:
        """Non-blocking read-back of images into this stage's reused host arrays."""
        return [cl.enqueue_copy(self.queue, self.host[n], self.images[n], is_blocking=False,
                                wait_for=wait_for) for n in names]

    def build_all(self) -> None:
        """Build every program up front, so that build time never counts as frame time."""
        for obj in self.passes.values():
            self.programs.program(obj.kernel_file, obj.defines(self.ctx.features))


class SingleDeviceRenderer:
    """``--mode single``: the paper's render graph on one device."""

    def __init__(self, device, scene, settings: RenderSettings, bvh=None):
        self.scene = scene
        self.settings = settings
        self.width, self.height = scene.camera.width, scene.camera.height
        self.bvh = bvh if bvh is not None else build_bvh(scene.triangles)
        self.passes = build_passes(scene, settings)
        self.wanted = wanted_images(self.passes, settings)
        self.plan: Plan = compile_graph(port_table(self.passes), self.wanted)
        self.stage = DeviceStage(device, scene, self.bvh, self.passes, self.plan.passes,
                                 self.width, self.height, settings)
        self.stage.build_all()

    def render(self, camera=None) -> Frame:
        cam = CameraMatrices.from_camera(camera or self.scene.camera, self.width, self.height)
        start = time.perf_counter()
        events: dict[str, cl.Event] = {"camera": self.stage.set_camera(cam)}
        last = events["camera"]
        for step in self.plan.steps:
            assert isinstance(step, RunPass)  # one device: no transfers
            last = events[step.pass_name] = self.stage.run(step.pass_name, [last])
        reads = self.stage.read(self.wanted, [last])
        cl.wait_for_events(reads)
        wall = (time.perf_counter() - start) * 1e3
        timings = {name: event_ms(ev) for name, ev in events.items() if name != "camera"}
        timings["readback"] = sum(event_ms(e) for e in reads)
        timings["frame_wall"] = wall
        images = {n: self.stage.host[n].copy() for n in self.wanted}
        return Frame(images, timings, self.plan.passes, cam)
