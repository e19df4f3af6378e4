"""Schedules: how the frames of a sequence run on the devices.

- ``single``: every pass on the main device, frame after frame.
- ``hybrid``: the SSR pass on the second device (its own context), its packed inputs and its
  result crossing through Shared Data (``ssr_cl.transfer``). ``lag 0`` waits for the
  reflection of the same frame (the image equals ``single``); ``lag 1`` merges frame N with
  the reflection computed from frame N-1's G-buffer, as in the paper, so the second device
  reflects frame N while the main device renders frame N+1. The first frame of a lag-1 run
  has no reflection (confidence 0: the merge shows the environment); the last SSR is drained.

Order of work in a hybrid frame N (lag 1)::

    main:  camera, gbuffer, lighting, pack | download packed -> slot N%2 |          | merge(N) with SSR(N-1)
    ssr:                                   |   (gate) upload, ssr, download -> slot |  ... runs on while main renders N+1

On PoCL's split CPU the main device is ``basic``, which runs each command inside the enqueue
call and must not wait on user events, so host-side waits order its work; the SSR device
(``pthread``) waits on user events completed by callbacks (``transfer.bridge``).
If the second device fails (a build error, a failed copy or command), the run goes on in
single mode on the main device with a one-line warning, and every frame is still produced.
"""

from __future__ import annotations

import dataclasses
import os
import statistics
import time
from dataclasses import dataclass

import pyopencl as cl

from ssr_cl.bvh import build_bvh
from ssr_cl.camera import CameraMatrices
from ssr_cl.devices import Device
from ssr_cl.errors import SsrError, UsageError
from ssr_cl import log
from ssr_cl.features import build_options, scene_features
from ssr_cl.graph import RunPass, compile_graph
from ssr_cl.memory import check_roles, estimate_for_schedule
from ssr_cl.passes.compact import Region
from ssr_cl.passes.ssr import SsrPass
from ssr_cl.programs import ProgramCache
from ssr_cl.render import SingleDeviceRenderer, build_passes, port_table, read_region, wanted_images
from ssr_cl.stage import DeviceStage, Frame, event_ms
from ssr_cl.trace import Trace
from ssr_cl.transfer import SharedData, bridge

FAULT_ENV = "SSR_CL_FAULT"  # test hook: "build" or "copy:K" (fail the SSR device at frame K)


class InjectedFault(SsrError):
    """A failure of the second device made on purpose by a test (``SSR_CL_FAULT``)."""


@dataclass(frozen=True)
class Fault:
    kind: str  # "build" | "copy"
    frame: int = 0

    @classmethod
    def from_env(cls, environ=os.environ) -> "Fault | None":
        text = environ.get(FAULT_ENV, "").strip()
        if not text:
            return None
        kind, _, frame = text.partition(":")
        if kind not in ("build", "copy"):
            raise UsageError(f"{FAULT_ENV}={text!r}: use 'build' or 'copy:K'")
        return cls(kind, int(frame or 0))


def steady_state_ms(frame_ms: list[float], warmup: int = 2) -> float:
    """Median frame time with the first ``warmup`` frames left out (when there are more)."""
    body = frame_ms[warmup:] if len(frame_ms) > warmup else frame_ms
    return statistics.median(body) if body else float("nan")


class SingleSchedule:
    mode = "single"

    def __init__(self, scene, settings, roles, bvh=None):
        check_roles(roles, estimate_for_schedule(scene, settings, "single"))  # before any allocation
        self.scene = scene
        self.device = Device.open(roles.main)
        self.renderer = SingleDeviceRenderer(self.device, scene, settings, bvh)
        self.trace = Trace()
        self.trace.add_device("main device", self.device.queue)
        self.frame_ms: list[float] = []

    def frames(self, n: int):
        for index in range(n):
            frame = self.renderer.render(self.scene.camera_at(index, n))
            self.frame_ms.append(frame.timings_ms["frame_wall"])
            for name, ev in frame.extra.pop("events", {}).items():
                self.trace.add_event("main device", name, ev, frame=index)
            frame.extra.update(self.renderer.describe())
            yield index, frame

    def write_trace(self, path) -> None:
        self.trace.write(path)


class HybridSchedule:
    """Two contexts, SSR on the second; see the module docstring for the order of work."""

    mode = "hybrid"

    def __init__(self, scene, settings, roles, bvh=None, fault: Fault | None = None, warn=None):
        check_roles(roles, estimate_for_schedule(scene, settings, "hybrid"))  # before any allocation
        self.scene = scene
        self.settings = settings
        self.fault = fault
        self.warn = warn or log.warn
        self.width, self.height = scene.camera.width, scene.camera.height
        self.bvh = bvh if bvh is not None else build_bvh(scene.triangles)
        self.main = Device.open(roles.main)
        self.features = scene_features(scene, settings.roughness_cutoff)
        self.passes = build_passes(scene, settings, self.features)
        self.wanted = wanted_images(self.passes, settings)
        self.plan = compile_graph(port_table(self.passes), self.wanted, {"main": "main", "ssr": "ssr"})
        self.fallback: SingleDeviceRenderer | None = None  # single frames on the main device
        self.failed = False  # the second device failed: every frame from now on is single
        self.pending: dict[int, dict] = {}  # frame -> SSR-side events still running
        self.finished: dict[int, dict] = {}  # frame -> SSR timings and spans, reflection in its slot
        self.trace = Trace()
        self.trace.add_device("main device", self.main.queue)
        self.frame_ms: list[float] = []
        names = {role: [p for p in self.plan.passes if self.plan.devices[p] == role] for role in ("main", "ssr")}
        self.to_ssr = [t.image for t in self.plan.transfers if t.dst == "ssr"]
        self.to_main = [t.image for t in self.plan.transfers if t.dst == "main"]
        self.main_stage = DeviceStage(self.main, scene, self.bvh, self.passes, names["main"],
                                      self.width, self.height, settings, features=self.features.as_dict(),
                                      receives=self.to_main)
        self.main_stage.build_all()
        self.ssr_stage = None
        if not names["ssr"]:
            self.warn("the scene has no reflective surface: no SSR pass, nothing crosses devices")
            return
        # passes before the first crossing run ahead of it; the rest (merge) after the result
        first_copy = next(i for i, s in enumerate(self.plan.steps) if not isinstance(s, RunPass))
        self.pre = [s.pass_name for s in self.plan.steps[:first_copy] if isinstance(s, RunPass)]
        self.post = [p for p in names["main"] if p not in self.pre]
        try:
            self.ssr_device = Device.open(roles.ssr)
            programs = ProgramCache(self.ssr_device.context, fail_builds=bool(fault and fault.kind == "build"))
            self.ssr_stage = DeviceStage(self.ssr_device, scene, self.bvh, self.passes, names["ssr"],
                                         self.width, self.height, settings, with_geometry=False,
                                         programs=programs, features=self.features.as_dict())
            self.ssr_stage.build_all()
            self.trace.add_device("ssr device", self.ssr_stage.queue)
            ports = self.main_stage.ports | self.ssr_stage.ports
            self.shared = SharedData(self.main_stage, self.ssr_stage,
                                     [ports[n] for n in self.to_ssr], [ports[n] for n in self.to_main],
                                     self.width, self.height)
        except (SsrError, cl.Error) as error:
            self._fall_back(f"the SSR device could not be set up ({error})")

    # ------------------------------------------------------------------ public

    @property
    def bytes_per_frame(self) -> dict[str, int]:
        if self.ssr_stage is None:
            return {"to_ssr": 0, "to_main": 0}
        return {"to_ssr": self.shared.bytes_to_ssr_per_frame, "to_main": self.shared.bytes_to_main_per_frame}

    def frames(self, n: int, lag: int | None = None):
        """Render ``n`` frames along the camera path; yields (index, Frame) in order."""
        lag = self.settings.lag if lag is None else lag
        self.lag = (0 if n == 1 else 1) if lag is None else lag
        try:
            for k in range(n):
                yield k, self.render_frame(k, self.scene.camera_at(k, n), self.lag)
        finally:
            self.drain()

    def render_frame(self, k: int, camera, lag: int) -> Frame:
        """Frame ``k``: hybrid, or single on the main device when there is no SSR pass or the
        second device failed. Lag 1 needs frame k-1 to have been rendered by this method."""
        if self.ssr_stage is None:
            frame = self._render_main_only(camera, k)
        else:
            frame = self._hybrid_frame(k, camera, lag, self.pending)
            if "fallback" not in frame.extra:
                frame.extra.update(self.describe())
        self.frame_ms.append(frame.timings_ms["frame_wall"])
        return frame

    def render_single(self, camera) -> Frame:
        """A single-device frame on the main device (``--mode auto`` switches to these)."""
        if self.fallback is None:
            self.fallback = SingleDeviceRenderer(self.main, self.scene, self.settings, self.bvh)
        frame = self.fallback.render(camera)
        frame.extra.pop("events", None)
        frame.extra.update(self.fallback.describe())
        return frame

    def drain(self) -> None:
        self._drain(self.pending)

    def set_ssr_params(self, params) -> None:
        """SSR parameters for the frames enqueued from now on (``--adapt``)."""
        for stage in (self.main_stage, self.ssr_stage):
            if stage is not None:
                stage.ctx.settings = dataclasses.replace(stage.ctx.settings, ssr=params)
        if self.fallback is not None:
            self.fallback.set_ssr_params(params)

    def set_lights(self, lights) -> None:
        """Lights for the frames enqueued from now on, on the hybrid's main stage and its
        single-frame renderer (made later from ``self.scene``, hence the scene is updated)."""
        self.scene = dataclasses.replace(self.scene, lights=tuple(lights))
        self.passes["lighting"].set_lights(lights)
        if self.fallback is not None:
            self.fallback.set_lights(lights)

    def write_trace(self, path) -> None:
        self.trace.write(path)

    def describe(self) -> dict:
        options = build_options({p: self.passes[p] for p in self.plan.passes if p in self.main_stage.passes},
                                self.features.as_dict(), self.main.queue.device)
        if self.ssr_stage is not None:
            options.update(build_options(self.ssr_stage.passes, self.features.as_dict(),
                                         self.ssr_stage.queue.device))
        return {"features": self.features.as_dict(),
                "build_options": {k: " ".join(v) or "(none)" for k, v in options.items()}}

    # ------------------------------------------------------------------ one frame

    def _hybrid_frame(self, k: int, camera, lag: int, pending: dict) -> Frame:
        start = time.perf_counter()
        main, shared = self.main_stage, self.shared
        cam = CameraMatrices.from_camera(camera, self.width, self.height)
        main_events = {"camera": main.set_camera(cam)}
        last = main_events["camera"]
        for name in self.pre:
            last = main_events[name] = main.run(name, [last])
        # what the SSR of this frame needs: its segments and the rows its rays can read
        region = read_region(main, [last]) if "compact" in self.pre else Region.whole(self.width, self.height)
        spans = self._spans(region)
        # Shared Data: the slot of frame k must no longer be read (frame k-2's copies)
        slot = shared.slot(k)
        slot.wait_readers()
        downloads = shared.download(main, "main", self.to_ssr, k, [last], spans)
        main.queue.flush()
        try:
            pending[k] = self._enqueue_ssr(k, cam, downloads, region, spans)
        except (SsrError, cl.Error) as error:
            self._fall_back(f"the SSR device failed at frame {k} ({error})")
            return self._render_main_only(camera, k)
        # merge with the reflection of frame k - lag (none before the first)
        source = k - lag
        if source < 0:
            waits = [cl.enqueue_fill_buffer(main.queue, main.images[n], SsrPass.FILL[n], 0,
                                            main.ports[n].nbytes(self.width, self.height))
                     for n in self.to_main]
        else:
            try:
                result = self._result_of(source, pending)
            except (SsrError, cl.Error, RuntimeError) as error:
                self._fall_back(f"the SSR device failed at frame {source} ({error})")
                return self._render_main_only(camera, k)
            # rows outside the source frame's reflective rows hold no reflection
            fills = [cl.enqueue_fill_buffer(main.queue, main.images[n], SsrPass.FILL[n], 0,
                                            main.ports[n].nbytes(self.width, self.height))
                     for n in self.to_main]
            waits = [*fills, *shared.upload(main, "main", self.to_main, source, fills,
                                            result["spans"])]
        last = waits[-1]
        for name in self.post:
            last = main_events[name] = main.run(name, [last])
        reads = main.read(self.wanted, [last])
        cl.wait_for_events(reads)
        wall = (time.perf_counter() - start) * 1e3
        for name, ev in main_events.items():
            if name != "camera":
                self.trace.add_event("main device", name, ev, frame=k)
        timings = {name: event_ms(ev) for name, ev in main_events.items() if name != "camera"}
        timings["download_to_shared"] = sum(event_ms(e) for e in downloads)
        if source >= 0:
            timings["upload_from_shared"] = sum(event_ms(e) for e in waits[len(self.to_main):])
        if source >= 0:
            timings.update(result["timings"])
        timings["readback"] = sum(event_ms(e) for e in reads)
        timings["frame_wall"] = wall
        images = {n: main.host[n].copy() for n in self.wanted}
        extra = {"ssr_source_frame": source, "lag": lag, "ssr_region": region.as_header(),
                 "bytes_to_ssr": shared.bytes_moved(k, "download", "main"),
                 "bytes_to_main": shared.bytes_moved(k, "download", "ssr")}
        return Frame(images, timings, self.plan.passes, cam, extra)

    def _spans(self, region) -> dict:
        """Rows of each crossing image that this frame's SSR reads or writes: depth, colour and
        normal where the rays can reach (a hit is tested against its pixel's normal), material
        where a pixel reflects, the segment list up to its count, and the reflection back where
        a pixel reflects."""
        spans = {}
        for name in (*self.to_ssr, *self.to_main):
            if name == "ssr_segments":
                spans[name] = (0, region.segments)
            elif name in ("ssr_depth", "ssr_color", "ssr_normal"):
                spans[name] = region.reach_rows
            else:  # ssr_material, ssr
                spans[name] = region.rows
        return spans

    def _enqueue_ssr(self, k: int, cam: CameraMatrices, downloads, region, spans) -> dict:
        """Queue frame k's SSR on the second device, gated on the packed download."""
        if self.fault and self.fault.kind == "copy" and self.fault.frame == k:
            raise InjectedFault(f"injected copy failure at frame {k}")
        ssr, shared = self.ssr_stage, self.shared
        ssr.ctx.dispatch["ssr"] = {"segments": region.segments}
        gate = bridge(downloads, ssr.device.context)
        camera_ev = ssr.set_camera(cam)
        uploads = shared.upload(ssr, "ssr", self.to_ssr, k, [gate, camera_ev], spans)
        run = ssr.run("ssr", [gate, camera_ev, *uploads])
        results = shared.download(ssr, "ssr", self.to_main, k, [run], spans)
        ssr.queue.flush()
        # camera_ev is kept: pyopencl's event of a host copy waits for it in its destructor while
        # holding the GIL; dropped here it could wait on an earlier frame's gate, which only a
        # Python callback (needing the GIL) completes: a deadlock (seen in the full test run)
        return {"gate": gate, "camera": camera_ev, "uploads": uploads, "run": run, "results": results,
                "downloads": downloads, "spans": spans}

    def _result_of(self, source: int, pending: dict) -> dict:
        """Make sure frame ``source``'s reflection is in its slot; return its SSR timings and
        the spans it was copied with.
        A reflection already waited for (a lag-0 frame followed by a lag-1 frame) is still in
        its slot: the slot is next overwritten by frame source + 2."""
        if source in pending:
            self._finish_ssr(source, pending)
            entry = pending.pop(source)
            self.finished[source] = {"timings": entry["timings"], "spans": entry["spans"]}
            for old in [f for f in self.finished if f < source - 1]:
                del self.finished[old]
        if source in self.finished:
            return self.finished[source]
        raise SsrError(f"the reflection of frame {source} was never computed")

    def _finish_ssr(self, source: int, pending: dict) -> None:
        """Host wait for frame ``source``'s reflection to be in its slot; trace its events."""
        entry = pending[source]
        cl.wait_for_events(entry["results"])
        for ev in (*entry["uploads"], entry["run"], *entry["results"]):
            if ev.command_execution_status < 0:
                raise SsrError(f"SSR command ended with status {ev.command_execution_status}")
        self.trace.add_event("ssr device", "ssr", entry["run"], frame=source)
        for ev in entry["downloads"]:
            self.trace.add_event("copies", "main->shared", ev, clock="main device", frame=source)
        for ev in entry["uploads"]:
            self.trace.add_event("copies", "shared->ssr", ev, clock="ssr device", frame=source)
        for ev in entry["results"]:
            self.trace.add_event("copies", "ssr->shared", ev, clock="ssr device", frame=source)
        entry["timings"] = {
            "ssr": event_ms(entry["run"]),
            "upload_to_ssr": sum(event_ms(e) for e in entry["uploads"]),
            "download_from_ssr": sum(event_ms(e) for e in entry["results"]),
        }

    # ------------------------------------------------------------------ faults and teardown

    def _fall_back(self, reason: str) -> None:
        self.warn(f"{reason}; continuing in single mode on the main device")
        self.ssr_stage = None
        self.failed = True

    def _render_main_only(self, camera, k: int) -> Frame:
        frame = self.render_single(camera)
        if self.failed:
            frame.extra["fallback"] = "single"
        return frame

    def _drain(self, pending: dict) -> None:
        """Let every queued SSR command finish (or fail) before buffers can be released."""
        for entry in pending.values():
            try:
                # the main device's copies complete the gate (or fail it, cutting off the SSR
                # commands that wait on it), then the second device's commands can end
                cl.wait_for_events(entry["downloads"])
                cl.wait_for_events(entry["results"])
            except cl.Error:
                pass
        pending.clear()
        for stage in (self.main_stage, self.ssr_stage):
            if stage is not None:
                stage.queue.finish()


def make_renderer(scene, settings, roles, bvh=None):
    """The schedule for ``settings.mode`` (and ``settings.adapt``)."""
    if settings.mode == "auto" or settings.adapt:
        from ssr_cl.balanced import BalancedSchedule

        return BalancedSchedule(scene, settings, roles, bvh, fault=Fault.from_env())
    if settings.mode == "single":
        return SingleSchedule(scene, settings, roles, bvh)
    return HybridSchedule(scene, settings, roles, bvh, fault=Fault.from_env())
