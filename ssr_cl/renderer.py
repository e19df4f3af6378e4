"""The passes a scene needs, the images read back, and one frame on one device.

``build_passes`` picks the passes a scene needs; ``compile_for`` compiles them for a placement
and lag; ``SingleDeviceRenderer`` runs the plan with every pass on one device through the one
executor (``ssr_cl.executor``), as ``--mode single`` and the sweep do; the schedules of
``ssr_cl.pipeline`` run the same executor over more devices.
"""

from __future__ import annotations

import dataclasses
from typing import Mapping

from ssr_cl.aov import images_of
from ssr_cl.bvh import build_bvh
from ssr_cl.executor import FrameExecutor
from ssr_cl.features import SceneFeatures, build_options, scene_features
from ssr_cl.graph import Plan, compile_graph
from ssr_cl.passes.compact import CompactPass
from ssr_cl.passes.gbuffer import GBufferPass
from ssr_cl.passes.hiz import HizPass, MipsPass
from ssr_cl.passes.lighting import LightingPass
from ssr_cl.passes.merge import MergePass
from ssr_cl.passes.pack import PackPass
from ssr_cl.passes.reference import ReferencePass
from ssr_cl.passes.ssr import SsrPass
from ssr_cl.settings import RenderSettings
from ssr_cl.ssr_methods import method as ssr_method
from ssr_cl.stage import Frame

# Images read back for the EXR (docs/channels.md); "ref" only with --reference.
OUTPUT_IMAGES = ("beauty", "depth", "normal", "position", "albedo", "orm", "material", "direct",
                 "emission", "ssr")
NO_OUTPUT_IMAGES = ("beauty",)  # --aov with no group: the frame is made, nothing read back


# Lights up to which SSR re-shades its hits (``RenderSettings.reshade``): the bits of the
# lighting pass's shadow mask. A scene with more (or none) reflects the colour the camera saw.
RESHADE_MAX_LIGHTS = 32


def build_passes(scene, settings: RenderSettings, features: SceneFeatures | None = None) -> dict[str, object]:
    """The pass objects this scene needs, by name; the graph connects them by port names.
    A scene with no surface smoother than the roughness cut-off gets no pack, compact or SSR pass;
    otherwise the SSR pass marches only the segments the compact pass lists, and with lights
    (at most ``RESHADE_MAX_LIGHTS``) it re-shades the lights' highlights at its hits. The pack
    of the SSR inputs is the lighting pass's tail (``settings.fuse_pack``), or a pass of its own
    when it is not fused or ``--place`` puts it somewhere."""
    features = features or scene_features(scene, settings.roughness_cutoff)
    reflects = features.reflective
    reshade = reflects and settings.reshade and 0 < len(scene.lights) <= RESHADE_MAX_LIGHTS
    fused = reflects and settings.fuse_pack and "pack" not in settings.placement
    passes = {
        "gbuffer": GBufferPass(emission=features.emission),
        "lighting": LightingPass(scene.lights, scene.environment, with_emission=features.emission,
                                 split=reshade, pack=fused),
        "merge": MergePass(scene.environment, with_ssr=reflects, roughness_cutoff=settings.roughness_cutoff),
    }
    if reflects:
        if not fused:
            passes["pack"] = PackPass(reshade=reshade)
        if settings.compact:
            # the reachable rows bound the copies to a second device: a single schedule has none
            passes["compact"] = CompactPass(settings.ssr_method, settings.ssr, scene.camera.far,
                                            reach=settings.mode != "single")
        if ssr_method(settings.ssr_method).pyramid:
            passes["hiz"] = HizPass()
        cone = settings.cone and features.glossy
        if cone:
            passes["mips"] = MipsPass()
        passes["ssr"] = SsrPass(settings.ssr_method, settings.ssr, debug=settings.ssr_debug,
                                compact=settings.compact, lanes="auto", cone=cone,
                                reshade_lights=scene.lights if reshade else None,
                                light_mask=reshade and passes["lighting"].masked)
    if settings.reference:
        passes["reference"] = ReferencePass(scene.lights, scene.environment, settings.roughness_cutoff,
                                            spp=settings.reference_spp)
    return passes


def port_table(passes: Mapping[str, object]) -> dict[str, tuple[tuple, tuple]]:
    """pass name -> (input ports, output ports), as ``compile_graph`` takes them (it checks each
    consumer's port against its producer's)."""
    return {name: (tuple(obj.inputs), tuple(obj.outputs)) for name, obj in passes.items()}


def read_back_images(passes: Mapping[str, object], settings: RenderSettings) -> tuple[str, ...]:
    """The images read back to the host: those of the ``--aov`` groups that a pass here
    makes (the SSR group of a scene with no SSR pass is written as zeros, nothing to read),
    and the SSR debug images when asked for."""
    produced = {p.name for obj in passes.values() for p in obj.outputs}
    wanted = [w for w in images_of(settings.output_groups) if w in produced]
    if settings.ssr_debug and "ssr" in passes:
        wanted += [p.name for p in passes["ssr"].debug_outputs]
    return tuple(wanted)


def wanted_images(passes: Mapping[str, object], settings: RenderSettings) -> tuple[str, ...]:
    """The images the plan must make (they drive culling): those read back, or the beauty
    alone when nothing is (a benchmark's "no output" mode still renders the frame)."""
    return read_back_images(passes, settings) or NO_OUTPUT_IMAGES


def compile_for(passes: Mapping[str, object], settings: RenderSettings,
                placement: Mapping[str, str] | None = None, lag: int = 0, roles=None) -> Plan:
    """The plan of ``passes`` for the images ``settings`` reads back, placed and lagged.
    ``roles`` (``devices.Roles``): where the plan's device keys are contexts of one physical
    device (both roles on one GPU), each context's work of a frame is ordered together
    (``compile_graph``'s ``group_by_device``)."""
    args = (port_table(passes), wanted_images(passes, settings), placement)
    kw = dict(lag=lag, read_back=read_back_images(passes, settings))
    plan = compile_graph(*args, **kw)
    if roles is not None and len(plan.device_keys) > 1 and one_physical_device(plan.device_keys, roles):
        plan = compile_graph(*args, **kw, group_by_device=True)
    return plan


def one_physical_device(keys, roles) -> bool:
    """Whether every device key of ``keys`` is the same OpenCL device (``P:D``) in ``roles``."""
    return len({roles.device_of(key).index for key in keys}) == 1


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
        self.plan: Plan = compile_for(self.passes, settings)
        self.executor = FrameExecutor(scene, settings, self.passes, [self.plan], {"main": device},
                                      self.bvh, self.features)
        self.stage = self.executor.stages["main"]
        self.trace = self.executor.trace
        self.build_options = build_options({n: self.passes[n] for n in self.plan.passes},
                                           self.features.as_dict(), device.queue.device)

    def render(self, camera=None, index: int = 0) -> Frame:
        return self.executor.render(index, camera or self.scene.camera, self.plan)

    def set_ssr_params(self, params) -> None:
        """SSR parameters for the next frames (``--adapt``); kernels take them as arguments."""
        self.stage.ctx.settings = dataclasses.replace(self.stage.ctx.settings, ssr=params)

    def set_lights(self, lights) -> None:
        """Lights for the next frames (``bench.ramp``'s load); the lighting program of the new
        table is built on first use, once per table (so is a re-shading SSR pass's)."""
        self.passes["lighting"].set_lights(lights)
        if getattr(self.passes.get("ssr"), "reshade", False):
            self.passes["ssr"].set_lights(lights)
        self.build_options["lighting"] = build_options({"lighting": self.passes["lighting"]},
                                                       self.features.as_dict(), self.stage.queue.device)["lighting"]

    def describe(self) -> dict:
        """Features and build options, for the EXR header and ``-v``."""
        return {"features": self.features.as_dict(),
                "build_options": {k: " ".join(v) or "(none)" for k, v in self.build_options.items()}}
