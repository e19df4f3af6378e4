"""One frame on one device: the passes of the compiled graph, run in order, timed.

``build_passes`` picks the passes a scene needs; ``SingleDeviceRenderer`` runs the whole graph on one stage (``--mode single``); the hybrid
schedules in ``ssr_cl.pipeline`` drive two stages with the same passes.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Mapping

import pyopencl as cl

from ssr_cl.bvh import build_bvh
from ssr_cl.features import SceneFeatures, build_options, scene_features
from ssr_cl.camera import CameraMatrices
from ssr_cl.graph import Plan, RunPass, compile_graph
from ssr_cl.passes.compact import CompactPass, Region
from ssr_cl.passes.gbuffer import GBufferPass
from ssr_cl.passes.lighting import LightingPass
from ssr_cl.passes.merge import MergePass
from ssr_cl.passes.pack import PackPass
from ssr_cl.passes.reference import ReferencePass
from ssr_cl.passes.ssr import SsrPass
from ssr_cl.settings import RenderSettings
from ssr_cl.stage import DeviceStage, Frame, event_ms

# Images read back for the EXR (DESIGN.md "EXR channels"); "ref" only with --reference.
OUTPUT_IMAGES = ("beauty", "depth", "normal", "position", "albedo", "orm", "material", "direct", "ssr")


def build_passes(scene, settings: RenderSettings, features: SceneFeatures | None = None) -> dict[str, object]:
    """The pass objects this scene needs, by name; the graph connects them by port names.
    A scene with no surface smoother than the roughness cut-off gets no pack, compact or SSR pass;
    otherwise the SSR pass marches only the segments the compact pass lists."""
    features = features or scene_features(scene, settings.roughness_cutoff)
    reflects = features.reflective
    passes = {
        "gbuffer": GBufferPass(),
        "lighting": LightingPass(scene.lights, scene.environment),
        "merge": MergePass(scene.environment, with_ssr=reflects, roughness_cutoff=settings.roughness_cutoff),
    }
    if reflects:
        passes["pack"] = PackPass()
        if settings.compact:
            passes["compact"] = CompactPass(settings.ssr_method, settings.ssr, scene.camera.far)
        passes["ssr"] = SsrPass(settings.ssr_method, settings.ssr, debug=settings.ssr_debug,
                                compact=settings.compact, lanes="auto")
    if settings.reference:
        passes["reference"] = ReferencePass(scene.lights, scene.environment, settings.roughness_cutoff)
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
    if settings.ssr_debug and "ssr" in passes:
        wanted += [p.name for p in passes["ssr"].debug_outputs]
    return tuple(wanted)


def read_region(stage: DeviceStage, wait_for) -> Region:
    """What the compact pass found (a small blocking read), handed to the SSR pass's launch."""
    region = CompactPass.read_region(stage.queue, stage.images, stage.host["ssr_region"], wait_for)
    stage.ctx.dispatch["ssr"] = {"segments": region.segments}
    return region


class SingleDeviceRenderer:
    """``--mode single``: the paper's render graph on one device."""

    def __init__(self, device, scene, settings: RenderSettings, bvh=None,
                 features: SceneFeatures | None = None):
        """``features`` overrides what the scene is found to use (tests of the pruning)."""
        self.scene = scene
        self.settings = settings
        self.width, self.height = scene.camera.width, scene.camera.height
        self.bvh = bvh if bvh is not None else build_bvh(scene.triangles)
        self.features = features or scene_features(scene, settings.roughness_cutoff)
        self.passes = build_passes(scene, settings, self.features)
        self.wanted = wanted_images(self.passes, settings)
        self.plan: Plan = compile_graph(port_table(self.passes), self.wanted)
        self.stage = DeviceStage(device, scene, self.bvh, self.passes, self.plan.passes,
                                 self.width, self.height, settings, features=self.features.as_dict())
        self.stage.build_all()
        self.build_options = build_options({n: self.passes[n] for n in self.plan.passes},
                                           self.features.as_dict(), device.queue.device)

    def render(self, camera=None) -> Frame:
        cam = CameraMatrices.from_camera(camera or self.scene.camera, self.width, self.height)
        start = time.perf_counter()
        events: dict[str, cl.Event] = {"camera": self.stage.set_camera(cam)}
        last = events["camera"]
        region = None
        for step in self.plan.steps:
            assert isinstance(step, RunPass)  # one device: no transfers
            last = events[step.pass_name] = self.stage.run(step.pass_name, [last])
            if step.pass_name == "compact":
                region = read_region(self.stage, [last])
        reads = self.stage.read(self.wanted, [last])
        cl.wait_for_events(reads)
        wall = (time.perf_counter() - start) * 1e3
        timings = {name: event_ms(ev) for name, ev in events.items() if name != "camera"}
        timings["readback"] = sum(event_ms(e) for e in reads)
        timings["frame_wall"] = wall
        images = {n: self.stage.host[n].copy() for n in self.wanted}
        events.pop("camera")
        extra = {"events": events}
        if region is not None:
            extra["ssr_region"] = region.as_header()
        return Frame(images, timings, self.plan.passes, cam, extra)

    def set_ssr_params(self, params) -> None:
        """SSR parameters for the next frames (``--adapt``); kernels take them as arguments."""
        self.stage.ctx.settings = dataclasses.replace(self.stage.ctx.settings, ssr=params)

    def set_lights(self, lights) -> None:
        """Lights for the next frames (``bench.ramp``'s load); the lighting program of the new
        table is built on first use, once per table."""
        self.passes["lighting"].set_lights(lights)
        self.build_options["lighting"] = build_options({"lighting": self.passes["lighting"]},
                                                       self.features.as_dict(), self.stage.queue.device)["lighting"]

    def describe(self) -> dict:
        """Features and build options, for the EXR header and ``-v``."""
        return {"features": self.features.as_dict(),
                "build_options": {k: " ".join(v) or "(none)" for k, v in self.build_options.items()}}
