"""Schedules: policies that choose, frame by frame, which plan the one executor runs.

- ``single``: every pass on the main device (and any ``--place``), frame after frame.
- ``hybrid``: the SSR pass on the second device (its own context), its packed inputs and its
  result crossing through Shared Data (``ssr_cl.transfer``). ``lag 0`` waits for the
  reflection of the same frame (the image equals ``single``); ``lag 1`` merges frame N with
  the reflection computed from frame N-1's G-buffer, as in the paper, so the second device
  reflects frame N while the main device renders frame N+1. The first frame of a lag-1 run
  has no reflection (confidence 0: the merge shows the environment); the last SSR is drained.
  Lag 1 is the graph's history edge (``Node("merge", history=("ssr",))``), not a branch here.

Order of work in a hybrid frame N (lag 1), as the plan's steps enqueue it::

    main:  camera, gbuffer, lighting, pack, compact | download packed -> slot N%2 |          | merge(N) with SSR(N-1)
    ssr:                                            |   (gate) upload, ssr, download -> slot |  ... runs on while main renders N+1

On PoCL's split CPU the main device is ``basic``, which runs each command inside the enqueue
call and must not wait on user events, so host-side waits order its work; the SSR device
(``pthread``) waits on user events completed by callbacks (``transfer.bridge``).
If the second device fails (a build error, a failed copy or command), the run goes on in
single mode on the main device with a one-line warning, and every frame is still produced.
"""

from __future__ import annotations

import dataclasses
import statistics

from ssr_cl import log
from ssr_cl.bvh import build_bvh
from ssr_cl.camera import is_cut
from ssr_cl.devices import Device
from ssr_cl.errors import DeviceError
from ssr_cl.executor import DeviceFailure, Fault, FrameExecutor, InjectedFault  # noqa: F401 - re-exported
from ssr_cl.features import scene_features
from ssr_cl.graph.placement import policy_placement
from ssr_cl.memory import check_roles, estimate_for_schedule
from ssr_cl.renderer import build_passes, compile_for, wanted_images
from ssr_cl.stage import Frame


def steady_state_ms(frame_ms: list[float], warmup: int = 2) -> float:
    """Median frame time with the first ``warmup`` frames left out (when there are more)."""
    body = frame_ms[warmup:] if len(frame_ms) > warmup else frame_ms
    return statistics.median(body) if body else float("nan")


def _cameras(scene, n: int, start: int, stop: int):
    """(k, camera of frame k, camera of frame k + 1 or None) for frames ``start .. stop - 1`` of
    an ``n``-frame sequence, each camera made once: the executor makes a frame's matrices ahead,
    while it waits, from the object it is then given."""
    upcoming = scene.camera_at(start, n) if start < stop else None
    for k in range(start, stop):
        camera, upcoming = upcoming, scene.camera_at(k + 1, n) if k + 1 < stop else None
        yield k, camera, upcoming


class Schedule:
    """The policies' common part: the passes, the plans they may run and one executor.

    ``hybrid`` adds the second device's placement (``--ssr-device``); ``settings.place`` adds
    ``--place``. The single plan (everything on main but ``--place``) is always there: a
    single frame of ``--mode auto`` and the fallback after a failure run it."""

    mode = "single"

    def __init__(self, scene, settings, roles, bvh=None, fault: Fault | None = None, warn=None,
                 hybrid: bool = False):
        check_roles(roles, estimate_for_schedule(scene, settings, "hybrid" if hybrid else "single"))
        self.scene = scene
        self.settings = settings
        self.warn = warn or log.warn
        self.width, self.height = scene.camera.width, scene.camera.height
        self.bvh = bvh if bvh is not None else build_bvh(scene.triangles)
        self.features = scene_features(scene, settings.roughness_cutoff)
        self.passes = build_passes(scene, settings, self.features)
        self.wanted = wanted_images(self.passes, settings)
        self.placements = {"single": policy_placement(False, settings.placement)}
        if hybrid:
            self.placements["hybrid"] = policy_placement(True, settings.placement)
        self._plans = {(name, lag): compile_for(self.passes, settings, placement, lag, roles)
                       for name, placement in self.placements.items() for lag in (0, 1)}
        keys = dict.fromkeys(k for plan in self._plans.values() for k in plan.device_keys)
        devices = {"main": Device.open(roles.main)}
        for key in keys:
            if key == "main":
                continue
            try:
                devices[key] = Device.open(roles.device_of(key))
            except DeviceError as error:
                self.warn(f"device {key} could not be opened ({error}); continuing in single mode "
                          "on the main device")
        runnable = [p for p in self._plans.values() if all(k in devices for k in p.device_keys)]
        self.executor = FrameExecutor(scene, settings, self.passes, runnable, devices, self.bvh,
                                      self.features, fault=fault, warn=self.warn)
        self.trace = self.executor.trace
        self.frame_ms: list[float] = []
        self.lag = 0
        # plan id -> its features and build options for the frames' headers: made once (the
        # passes' defines change only with set_lights), not every frame (~80 us of host time)
        self._descriptions: dict[int, dict] = {}

    # ------------------------------------------------------------------ plans

    def plan(self, name: str, lag: int = 0):
        """The compiled plan of placement ``name`` at ``lag``; the single plan when a device of
        it has failed."""
        plan = self._plans[(name, lag)]
        return plan if self.executor.runs(plan) else self._plans[("single", lag)]

    @property
    def main_stage(self):
        return self.executor.stages["main"]

    def _render(self, k: int, camera, name: str, lag: int, upcoming=None) -> Frame:
        plan = self.plan(name, lag)
        try:
            frame = self.executor.render(k, camera, plan, upcoming)
        except DeviceFailure as failure:
            self.executor.fall_back(failure.device, f"the {failure.device} device failed at frame {k} ({failure})")
            frame = self.executor.render(k, camera, self.plan("single", 0), upcoming)
        if self.executor.failed:
            frame.extra["fallback"] = "single"
        description = self._descriptions.get(id(plan))
        if description is None:
            description = self._descriptions[id(plan)] = self.executor.describe(plan)
        frame.extra.update({key: dict(value) for key, value in description.items()})  # a frame's own
        return frame

    # ------------------------------------------------------------------ public

    def drain(self) -> None:
        self.executor.drain()

    def read_into_ring(self, n_slots: int, half=()) -> None:
        """Frames from now on come back with their read-back pending, in a ring of
        ``n_slots`` pinned host images, ``half`` converted on the device
        (``FrameExecutor.read_into_ring``)."""
        self.executor.read_into_ring(n_slots, half)

    def set_ssr_params(self, params) -> None:
        """SSR parameters for the frames enqueued from now on (``--adapt``)."""
        for stage in self.executor.stages.values():
            stage.ctx.settings = dataclasses.replace(stage.ctx.settings, ssr=params)

    def set_lights(self, lights) -> None:
        """Lights for the frames enqueued from now on (``bench.ramp``'s load)."""
        self.scene = dataclasses.replace(self.scene, lights=tuple(lights))
        self.passes["lighting"].set_lights(lights)
        if getattr(self.passes.get("ssr"), "reshade", False):
            self.passes["ssr"].set_lights(lights)
        self._descriptions.clear()  # the light table is a define of both programs

    def write_trace(self, path) -> None:
        self.trace.write(path)

    def describe(self) -> dict:
        return self.executor.describe(self.plan(self.mode, 0))


class SingleSchedule(Schedule):
    mode = "single"

    def __init__(self, scene, settings, roles, bvh=None, fault: Fault | None = None, warn=None):
        super().__init__(scene, settings, roles, bvh, fault=fault, warn=warn, hybrid=False)

    @property
    def renderer(self) -> "SingleSchedule":
        """Itself: it renders (``render``) and takes lights (``set_lights``) as the one-device
        renderer of earlier releases did."""
        return self

    @property
    def stage(self):
        return self.main_stage

    def render(self, camera=None, k: int = -1) -> Frame:
        return self._render(k, camera or self.scene.camera, "single", 0)

    def frames(self, n: int, start: int = 0, stop: int | None = None):
        """Frames ``start .. stop - 1`` (default all) of an ``n``-frame sequence, in order; a
        farm chunk (``ssr_cl.farm``) renders a part of the sequence this way."""
        lag = self.settings.lag if self.settings.lag is not None else (0 if n == 1 else 1)
        stop = n if stop is None else stop
        try:
            for index, camera, upcoming in _cameras(self.scene, n, start, stop):
                frame = self._render(index, camera, "single", lag, upcoming)
                self.frame_ms.append(frame.timings_ms["frame_wall"])
                yield index, frame
        finally:
            self.drain()


class HybridSchedule(Schedule):
    """The SSR pass on the second device; see the module docstring for the order of work."""

    mode = "hybrid"

    def __init__(self, scene, settings, roles, bvh=None, fault: Fault | None = None, warn=None):
        super().__init__(scene, settings, roles, bvh, fault=fault, warn=warn, hybrid=True)
        if not self._plans[("hybrid", 0)].transfers:
            self.warn("the scene has no reflective surface: no SSR pass, nothing crosses devices")

    # ------------------------------------------------------------------ compatibility views

    @property
    def ssr_stage(self):
        """The second device's stage; None when there is none (no SSR pass) or it failed."""
        plan = self._plans[("hybrid", 0)]
        if not plan.transfers or not self.executor.runs(plan):
            return None
        return self.executor.stages.get("ssr")

    @property
    def failed(self) -> bool:
        return bool(self.executor.failed)

    @property
    def shared(self):
        """Bytes copied by frame, direction and device (``bytes_moved``)."""
        return self.executor.ledger

    @property
    def bytes_per_frame(self) -> dict[str, int]:
        if self.ssr_stage is None:
            return {"to_ssr": 0, "to_main": 0}
        edges = self.executor.staging
        return {"to_ssr": sum(e.bytes_per_frame for (s, _), e in edges.items() if s == "main"),
                "to_main": sum(e.bytes_per_frame for (_, d), e in edges.items() if d == "main")}

    # ------------------------------------------------------------------ frames

    def frames(self, n: int, lag: int | None = None, start: int = 0, stop: int | None = None):
        """Render frames ``start .. stop - 1`` (default all) of an ``n``-frame sequence along the
        camera path; yields (index, Frame) in order. At lag 1 frame ``start`` has no reflection.
        At the default lag (neither ``lag`` nor the settings' given) a frame whose view moved more
        than ``camera.CUT_SHIFT`` from the previous one (a cut, or a camera too fast for the
        previous frame's reflection) is rendered at lag 0, with its own reflection."""
        chosen = self.settings.lag if lag is None else lag
        self.lag = (0 if n == 1 else 1) if chosen is None else chosen
        cuts = chosen is None and self.lag == 1
        previous = None
        try:
            for k, camera, upcoming in _cameras(self.scene, n, start, n if stop is None else stop):
                lag_k = 0 if cuts and is_cut(previous, camera) else self.lag
                yield k, self.render_frame(k, camera, lag_k, upcoming)
                previous = camera
        finally:
            self.drain()

    def render_frame(self, k: int, camera, lag: int, upcoming=None) -> Frame:
        """Frame ``k``: hybrid, or single on the main device when there is no SSR pass or the
        second device failed. Lag 1 needs frame k-1 to have been rendered by this method.
        ``upcoming``: the next frame's camera, when known (``FrameExecutor.render``)."""
        frame = self._render(k, camera, "hybrid", lag, upcoming)
        self.frame_ms.append(frame.timings_ms["frame_wall"])
        return frame

    def render_single(self, camera, k: int = -1) -> Frame:
        """A single-device frame on the main device (``--mode auto`` switches to these)."""
        return self._render(k, camera, "single", 0)
