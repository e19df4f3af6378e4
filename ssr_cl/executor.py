"""The one executor: it walks a compiled plan's steps for a frame over N device stages.

``FrameExecutor`` holds one ``DeviceStage`` a device key (its own context, buffers, programs),
one ``transfer.Staging`` a crossing edge, and runs any ``Plan`` whose devices it holds:

- ``RunPass``: the pass on its stage, after its inputs are ready there and the stage's camera;
- ``ReadRecord``: a blocking read of a small record (the compaction's region) to the host; every
  stage's passes then see it in ``ctx.records``, and the copies after it carry only the part of
  an image the region bounds (``Copy.region``);
- ``Copy``: source image -> the frame's staging slot -> destination image. The destination
  waits on the source's copy through a ``bridge`` user event (out of a CPU device), or, where
  it is the home device or a PoCL ``basic`` device (which must never wait on a user event,
  PoCL issue 1177), on the host; out of a GPU into another device, on a ``transfer.HostGate``
  that the host completes once the downloads have ended, so that the destination's commands
  are queued meanwhile (``transfer.orders_on_host``, ``completed_by_host``). ``lag`` 1 (a
  history edge) uploads the previous frame's slot instead, so that the source device works on
  frame N while the home device merges frame N-1's result; its download, of this frame's
  image for the next frame, is the ``Stash`` after its producer;
- ``ReadBack``: the images read back (the ``--aov`` groups) into the home stage's reused host
  arrays, then copied into the frame; or, after ``read_into_ring`` (sequences), non-blocking
  into a slot of pinned host images on a queue of their own, handed over without a copy. The
  bytes of every read-back are counted in ``ledger`` (direction ``"readback"``).

No pass is special here: what a pass reads, writes and how its images cross is the plan's.
Single, hybrid, ``--place``, ``--adapt`` and ``--mode auto`` are policies that choose which plan
(placement and lag) a frame runs (``ssr_cl.pipeline``, ``ssr_cl.balanced``).

Timing: every pass and copy is timed by its profiling event. Events on a device that runs a
lagged pass (one whose result home takes from the previous frame) finish after their frame
is handed back, so they are reported with the next frame, the one that merges them: a hybrid
lag-1 frame N carries the SSR time of frame N-1, as the paper's pipeline measures it.

Failures: when a device other than home fails (a build error, a failed copy or command), the
executor warns once, drops the plans that use that device and renders on the home device
from that frame on; every frame is still produced.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

import numpy as np
import pyopencl as cl

from ssr_cl.camera import CameraMatrices
from ssr_cl.errors import SsrError, UsageError
from ssr_cl.features import build_options
from ssr_cl.fill import fill
from ssr_cl.graph.packing import Pack, common_groups, layout
from ssr_cl.graph.packing import same_edge_copies as _same_edge_copies
from ssr_cl.graph.plan import Copy, Plan, ReadBack, ReadRecord, RunPass, Stash
from ssr_cl.graph.region import Region
from ssr_cl.programs import ProgramCache
from ssr_cl.scene import Camera as SceneCamera
from ssr_cl.passes.base import timed_events
from ssr_cl.stage import DeviceStage, Frame, event_ms, event_span_ns
from ssr_cl.trace import Trace
from ssr_cl.transfer import CopyLedger, HostGate, Staging, bridge, completed_by_host, orders_on_host, span_bytes

_STATUS = cl.event_info.COMMAND_EXECUTION_STATUS

FAULT_ENV = "SSR_CL_FAULT"  # test hook: "build" or "copy:K" (fail the other devices at frame K)

# host decoding of each record image (``Port.record``)
RECORDS: dict[str, Callable] = {"ssr_region": Region.from_array}


class InjectedFault(SsrError):
    """A failure of a second device made on purpose by a test (``SSR_CL_FAULT``)."""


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
        try:
            return cls(kind, int(frame or 0))
        except ValueError:
            raise UsageError(f"{FAULT_ENV}={text!r}: K must be an integer") from None


class DeviceFailure(SsrError):
    """A device other than home failed during a frame (the executor falls back)."""

    def __init__(self, device: str, message: str):
        super().__init__(message)
        self.device = device


def _wait(events: Sequence[cl.Event]) -> None:
    """Host wait on events of one context; an empty list waits for nothing."""
    if events:
        cl.wait_for_events(list(events))


def _finished(events: Sequence[cl.Event]) -> bool:
    """Whether every one of ``events`` has completed (one status query each, no wait)."""
    return all(ev.get_info(_STATUS) == cl.command_execution_status.COMPLETE for ev in events)


def _failed(events: Sequence[cl.Event]) -> bool:
    return any(ev.command_execution_status < 0 for ev in events)


@dataclass
class _Timed:
    """A finished-later command: which device ran it, what to call it, where it adds up."""

    device: str
    name: str  # trace slice name
    key: str  # Frame.timings_ms key it adds to
    events: list
    track: str  # trace track ("<device> device" or "copies")


@dataclass
class _FrameState:
    """What one frame leaves behind: its late events (reported with the next frame), every
    event still to be kept alive, and its downloads (a lag-1 copy uploads them next frame)."""

    late: list[_Timed] = field(default_factory=list)
    keep: list = field(default_factory=list)


class FrameExecutor:
    """Stages for a set of devices, and ``render(k, camera, plan)`` for any plan over them."""

    def __init__(self, scene, settings, passes: Mapping[str, object], plans: Sequence[Plan],
                 devices: Mapping[str, object], bvh, features, fault: Fault | None = None,
                 warn: Callable[[str], None] | None = None, home: str = "main"):
        """``devices``: device key -> an open ``devices.Device``; every key of every plan must be
        there. The home stage is made first and must work; a failure to set up another stage
        (or an injected build fault) drops the plans that use it, with one warning."""
        self.scene = scene
        self.settings = settings
        self.passes = dict(passes)
        self.features = features
        self._features = features.as_dict()  # frozen (features.SceneFeatures)
        self.fault = fault
        self.warn = warn or (lambda message: None)
        self.home = home
        self.width, self.height = scene.camera.width, scene.camera.height
        self.trace = Trace()
        self.ledger = CopyLedger()
        self.failed: set[str] = set()
        self.records: dict[str, object] = {}
        self._frames: dict[int, _FrameState] = {}
        self._camera_memo: list = []  # up to two (scene.Camera, its matrices, packed): see _matrices
        self._upcoming = None  # the next frame's camera (render's upcoming), until its matrices are made
        self._downloads: dict[tuple, dict[int, tuple]] = {}  # (image, src, dst) -> frame -> (events, span, packed, bytes)
        self._remote: dict[int, dict[str, dict[str, float]]] = {}  # frame -> device -> times reported
        plans = list(plans)
        keys = list(dict.fromkeys([home, *(k for p in plans for k in p.device_keys)]))
        self.packs: dict[tuple[str, str], Pack] = self._packs(plans, devices)
        self.stages: dict[str, DeviceStage] = {}
        self.staging: dict[tuple[str, str], Staging] = {}
        for key in keys:
            if key == home:
                self.stages[key] = self._make_stage(key, devices[key], plans, bvh)
                continue
            try:
                if fault is not None and fault.kind == "build":
                    programs = ProgramCache(devices[key].context, fail_builds=True)
                else:
                    programs = None
                self.stages[key] = self._make_stage(key, devices[key], plans, bvh, programs)
            except (SsrError, cl.Error) as error:
                self._drop(key, f"the {self._what(key, plans)} could not be set up ({error})")
        self.plans = [p for p in plans if self.runs(p)]
        for plan in self.plans:
            for c in plan.transfers:
                edge = (c.src, c.dst)
                if edge not in self.staging:
                    self.staging[edge] = Staging(self.stages[c.src], self.stages[c.dst],
                                                 [plan.ports[i.image] for i in plan.transfers
                                                  if (i.src, i.dst) == edge], self.width, self.height,
                                                 pack=self.packs.get(edge))
        for key, stage in self.stages.items():
            self.trace.add_device(f"{key} device", stage.queue)
        self.ring = None  # a ReadbackRing once ``read_into_ring`` is called (sequences)
        self._half: dict[str, cl.Buffer] = {}  # image -> its device half buffer (--half read-back)
        self._reading: dict[str, list] = {}  # read-back image -> its last read's events (ring)
        self._waited = HostWaits()  # the frame being rendered's blocked host time
        self._late_frame: int | None = None  # see _render
        self._open_gates: list[HostGate] = []  # this frame's host gates not completed yet (_gate)

    def read_into_ring(self, n_slots: int, half: Sequence[str] = ()) -> None:
        """Read the outputs of every frame from now on into a ring of ``n_slots`` pinned host
        images on a queue of their own, without waiting: frames come back with their reads
        pending (``Frame.wait``) and must be released (``Frame.release``). The float32 images
        named in ``half`` are converted to float16 on the home device first
        (``kernels/readback.cl``): half the bytes cross, and the host converts nothing."""
        import dataclasses

        from ssr_cl.readback import ReadbackRing

        home = self.stages[self.home]
        names = dict.fromkeys(n for plan in self.plans for n in plan.read_back)
        ports = {n: home.ports[n] for n in names}
        self._half = {}
        for n in names:
            if n in half and np.dtype(ports[n].dtype) == np.float32:
                ports[n] = dataclasses.replace(ports[n], dtype=np.float16)
                self._half[n] = cl.Buffer(home.device.context, cl.mem_flags.READ_WRITE,
                                          ports[n].nbytes(self.width, self.height))
        if self._half:
            self._to_half = home.programs.kernel("readback", "to_half")
        self.ring = ReadbackRing(home.device, ports, self.width, self.height, n_slots)
        self.trace.add_device("read-back", self.ring.queue)

    def _read_ring(self, home, image: str, waits, slot) -> list:
        """Enqueue the read of ``image`` into ``slot`` (through its half buffer, if it has one)."""
        source = home.images[image]
        if image in self._half:
            n = slot.arrays[image].size
            buffer = self._half[image]
            self._to_half.set_args(np.uint32(n), source, buffer)
            convert = cl.enqueue_nd_range_kernel(  # after this half buffer's previous read
                home.queue, self._to_half, (-(-n // 256) * 256,), (256,),
                wait_for=[*(waits or []), *self._reading.get(image, [])] or None)
            waits, source = [convert], buffer
        return [cl.enqueue_copy(self.ring.queue, slot.arrays[image], source, is_blocking=False,
                                wait_for=list(waits) if waits else None)]

    # ------------------------------------------------------------------ set-up

    def _what(self, key: str, plans) -> str:
        names = sorted({p for plan in plans for p in plan.passes_on(key)})
        return f"{'/'.join(names) or 'second'} device {key}"

    def _packs(self, plans, devices) -> dict[tuple[str, str], Pack]:
        """The pack of each edge whose images every plan copies together
        (``graph.packing``), laid out for both of its devices' sub-buffer alignment."""
        out = {}
        for edge, names in common_groups(plans).items():
            if not all(key in devices for key in edge):
                continue
            align = max([256, *(devices[key].queue.device.mem_base_addr_align // 8 for key in edge)])
            ports = next(p.ports for p in plans if names[0] in p.ports)
            out[edge] = layout(edge, names, ports, self.width, self.height, align)
        return out

    def _make_stage(self, key, device, plans, bvh, programs=None) -> DeviceStage:
        names = list(dict.fromkeys(p for plan in plans for p in plan.passes_on(key)))
        receives = {c.image for plan in plans for c in plan.transfers if c.dst == key}
        if key == self.home:
            receives |= {w for plan in plans for w in plan.wanted}
        geometry = any(getattr(self.passes[n], "needs_geometry", False) for n in names)
        stage = DeviceStage(device, self.scene, bvh, self.passes, names, self.width, self.height,
                            self.settings, with_geometry=geometry, programs=programs,
                            features=self.features.as_dict(), receives=sorted(receives),
                            packs=[p for p in self.packs.values() if key in p.edge],
                            records=sorted({s.image for plan in plans for s in plan.steps
                                            if isinstance(s, ReadRecord) and s.device == key}))
        stage.build_all()
        return stage

    def runs(self, plan: Plan) -> bool:
        """Whether every device of ``plan`` has a working stage here."""
        return all(k in self.stages and k not in self.failed for k in plan.device_keys)

    def _drop(self, key: str, reason: str) -> None:
        if key not in self.failed:
            self.warn(f"{reason}; continuing in single mode on the {self.home} device")
        self.failed.add(key)

    def fall_back(self, key: str, reason: str) -> None:
        """Stop using device ``key`` (after a failure): let its queued work end, warn once."""
        self.drain()
        self._drop(key, reason)

    # ------------------------------------------------------------------ one frame

    def render(self, k: int, camera, plan: Plan, upcoming=None) -> Frame:
        """Frame ``k`` by ``plan``; raises ``DeviceFailure`` when a device other than home
        fails (the caller falls back and renders the frame again). A read-back slot the
        failed frame took goes back to the ring, after its reads. ``upcoming``: the next
        frame's camera, if known (a sequence), whose matrices are made while the host waits."""
        held: list = []
        self._upcoming = upcoming
        try:
            return self._render(k, camera, plan, held)
        except BaseException:
            self._settle_gates(raise_failure=False)  # nothing may stay behind a gate never completed
            for slot, reads in held:
                try:
                    _wait(reads)
                except cl.Error:
                    pass
                slot.release()
            raise

    def _matrices(self, camera) -> tuple[CameraMatrices, np.ndarray]:
        """The camera's matrices and packed struct. A frozen ``scene.Camera`` (tuples inside)
        made already, the last frame's or the one made ahead for this frame (``upcoming``), is not
        built again: ~0.17 ms of numpy a frame, a tenth of a GPU frame's host time; on an H200's
        host the frame's start to its first enqueue took 340 us (docs/gpu.md)."""
        for memo in self._camera_memo:
            if memo[0] is camera:
                return memo[1], memo[2]
        cam = CameraMatrices.from_camera(camera, self.width, self.height)
        packed = cam.pack()
        if isinstance(camera, SceneCamera):  # this frame's and the next one's
            self._camera_memo = [*self._camera_memo[-1:], (camera, cam, packed)]
        return cam, packed

    def _render(self, k: int, camera, plan: Plan, held: list) -> Frame:
        start = time.perf_counter()
        self._waited = waited = HostWaits()
        # the frame whose late commands (the lagged devices' work) this one reports: while the host
        # waits at a gate, if they have finished by then (off the path of the next enqueue)
        self._late_frame = k - 1 if plan.lagged_passes else None
        cam, packed = self._matrices(camera)
        home = self.stages[plan.home]
        state = self._frames.setdefault(k, _FrameState())
        lagged_devices = {plan.devices[p] for p in plan.lagged_passes}
        timed: list[_Timed] = []  # reported with this frame
        ready: dict[tuple[str, str], list] = {}  # (image, device) -> events that make it valid there
        cameras = {}  # device key -> this frame's camera upload there, made before its first pass:
        # on two contexts of one GPU, a context's commands between the other's make the GPU switch
        extra: dict = {"copies": []}
        reads: list[cl.Event] = []
        slot = None
        waited_slots: set[tuple[str, str]] = set()
        batch = _CopyBatch()  # this frame's downloads an edge, enqueued together, and their one gate
        uploaded: set[int] = set()  # the copies of a batch, made at its first copy's step
        source = k
        for index, step in enumerate(plan.steps):
            if self._open_gates:
                self._poll_gates()
            if isinstance(step, RunPass):
                stage = self.stages[step.device]
                obj = self.passes[step.pass_name]
                if step.device not in cameras:
                    cameras[step.device] = ev = stage.set_camera(cam, packed=packed)
                    state.keep.append(ev)
                waits = [cameras[step.device]]
                for p in obj.inputs:
                    waits += ready.get((p.name, step.device), [])
                if step.device == plan.home:  # a read-back image is overwritten after its read
                    for p in obj.outputs:
                        waits += self._reading.get(p.name, [])
                ev = self._guard(step.device, lambda: stage.run(step.pass_name, waits))
                for p in obj.outputs:
                    ready[(p.name, step.device)] = [ev]
                item = _Timed(step.device, step.pass_name, step.pass_name, timed_events(obj, ev),
                              f"{step.device} device")
                (state.late if step.device in lagged_devices else timed).append(item)
                if step.device != plan.home:
                    state.keep.append(ev)
            elif isinstance(step, ReadRecord):
                stage = self.stages[step.device]
                host = stage.host[step.image]
                self._settle_gates()  # before the host blocks: nothing it waits for may wait on them
                made = ready.get((step.image, step.device)) or []
                if made and not _finished(made):  # the host is about to block on the device
                    self._while_waiting()
                with waited.on("record"):  # a blocking read: the device's work up to it first
                    cl.enqueue_copy(stage.queue, host, stage.images[step.image], wait_for=made or None)
                value = RECORDS.get(step.image, lambda a: a.copy())(host)
                self.records[step.image] = value
                for s in self.stages.values():
                    s.ctx.records[step.image] = value
                if isinstance(value, Region):
                    extra["ssr_region"] = value.as_header()
            elif isinstance(step, Copy):
                if self.fault and self.fault.kind == "copy" and self.fault.frame == k:
                    raise DeviceFailure(step.src if step.src != plan.home else step.dst,
                                        f"injected copy failure at frame {k}")
                if id(step) in uploaded:
                    continue
                if step.lag == 0 and (step.src, step.dst) not in batch.downloads:
                    edge = _same_edge_copies(plan.steps, index) or [step]  # it starts with this one
                    for later in edge:
                        batch.add(later, self._download(later, k, plan, ready, state, timed, lagged_devices,
                                                        waited_slots, batch))
                    # their uploads too, one after the other: the destination's work of the frame
                    # starts with every copy into it, not with a copy between its kernels (where a
                    # GPU shared by two contexts switched to the other context's work)
                    for later in edge:
                        self._copy(later, k, plan, ready, state, timed, lagged_devices, waited_slots, extra, batch)
                        uploaded.add(id(later))
                    continue
                came = self._copy(step, k, plan, ready, state, timed, lagged_devices, waited_slots, extra, batch)
                if step.lag:
                    source = came
            elif isinstance(step, Stash):  # this frame's image of a history edge, for the next frame
                self._download(step.copy, k, plan, ready, state, timed, lagged_devices, waited_slots, batch)
            elif isinstance(step, ReadBack):
                waits = ready.get((step.image, step.device))
                if self.ring is None:
                    reads += home.read([step.image], waits)
                else:
                    if slot is None:
                        self._settle_gates()  # the writer may wait for reads behind them
                        slot = self.ring.acquire()  # back-pressure: the writer holds them all
                        held.append((slot, reads))
                    got = self._read_ring(home, step.image, waits, slot)
                    self._reading[step.image] = got
                    reads += got
                nbytes = (slot.arrays if slot is not None else home.host)[step.image].nbytes
                self.ledger.count(k, "readback", plan.home, nbytes)
        self._settle_gates()
        if self.ring is None:
            with waited.on("readback"):
                _wait(reads)
        wall = (time.perf_counter() - start) * 1e3

        timings: dict[str, float] = {}
        with waited.on("report"):  # its own commands finish (their counters are read)
            self._report(timed, k, timings)
        if plan.lagged_passes and 0 <= source != k:
            self._report_late(source)
            # the lagged devices' times of the frame whose result this one merges (reported
            # already when that frame ran synchronously: a lag-0 frame before a lag-1 one)
            for device in lagged_devices:
                for key, ms in self._remote.get(source, {}).get(device, {}).items():
                    timings[key] = timings.get(key, 0.0) + ms
        if self.ring is None:
            timings["readback"] = sum(event_ms(e) for e in reads)
        timings["frame_wall"] = wall
        self._retire(k)
        if self.ring is None:
            images = {n: home.host[n].copy() for n in plan.read_back}
        else:  # the ring's pinned arrays themselves, filled when ``reads`` complete
            images = {n: slot.arrays[n] for n in plan.read_back} if slot is not None else {}
        if plan.transfers:
            others = [key for key in plan.device_keys if key != plan.home]
            extra.update({
                "lag": 1 if plan.lagged_passes else 0,
                "ssr_source_frame": source if plan.lagged_passes else k,
                # bytes this frame's copies put into Shared Data: from home, and from the others
                "bytes_to_ssr": self.ledger.bytes_moved(k, "download", plan.home),
                "bytes_to_main": sum(self.ledger.bytes_moved(k, "download", key) for key in others),
            })
        else:
            del extra["copies"]
        extra["placement"] = dict(plan.devices)
        extra["host_wait_ms"] = waited.as_dict()
        extra["readback_bytes"] = self.ledger.bytes_moved(k, "readback", plan.home)
        return Frame(images, timings, plan.passes, cam, extra,
                     pending=reads if self.ring is not None else [], slot=slot)

    def _guard(self, device: str, enqueue):
        """Run an enqueue on ``device``; an OpenCL error of a device other than home is that
        device's failure."""
        try:
            return enqueue()
        except cl.Error as error:
            if device == self.home:
                raise
            raise DeviceFailure(device, str(error)) from None

    def _download(self, step: Copy, k: int, plan: Plan, ready, state: _FrameState, timed, lagged_devices,
                  waited_slots, batch: "_CopyBatch") -> list:
        """Enqueue the download of frame ``k``'s image of ``step`` into its staging slot; its new
        events (none for a packed image whose pack this frame's batch downloaded already)."""
        edge = self.staging[(step.src, step.dst)]
        port = plan.ports[step.image]
        region = self.records.get("ssr_region") if step.region else None
        span = region.span(step.region) if isinstance(region, Region) else None
        if (step.src, step.dst) not in waited_slots:
            with self._waited.on("slot"):  # not behind a gate: those of older frames are settled
                edge.slot(k).wait_readers()  # frame k-2's readers of this slot are done with it
            waited_slots.add((step.src, step.dst))
        packed = _packed(edge.pack, step, port, span, self.height)
        fresh = True
        if packed:  # the whole pack in one command, at its first image this frame
            fresh = (step.src, step.dst) not in batch.pack_downloads
            if fresh:
                waits = list(dict.fromkeys(ev for n in edge.pack.names for ev in ready.get((n, step.src), [])))
                batch.pack_downloads[(step.src, step.dst)] = self._guard(
                    step.src, lambda: edge.download_pack(k, waits))
            downloads = batch.pack_downloads[(step.src, step.dst)]
        else:
            downloads = self._guard(step.src, lambda: edge.download(step.image, k,
                                                                    ready.get((step.image, step.src)), span))
        nbytes = span_bytes(port, self.width, self.height, span)
        self.ledger.count(k, "download", step.src, nbytes)
        self._downloads.setdefault((step.image, step.src, step.dst), {})[k] = (downloads, span, packed, nbytes)
        for old in [f for f in self._downloads[(step.image, step.src, step.dst)] if f < k - 1]:
            del self._downloads[(step.image, step.src, step.dst)][old]
        if packed and not fresh:
            return []  # its pack's download is enqueued, timed and kept already
        name = edge.pack.label if packed else step.image
        down = _Timed(step.src, f"{name} {step.src}->shared", _copy_key(step.src, plan.home, "download"),
                      downloads, "copies")
        if step.src != plan.home:
            state.keep.extend(downloads)
        (state.late if step.src in lagged_devices and step.src != plan.home else timed).append(down)
        return downloads

    def _copy(self, step: Copy, k: int, plan: Plan, ready, state: _FrameState, timed, lagged_devices,
              waited_slots, extra, batch: "_CopyBatch") -> int:
        """Enqueue one copy of frame ``k`` (its download, unless the batch of its edge made it
        already); returns the frame whose image the destination got."""
        edge = self.staging[(step.src, step.dst)]
        port = plan.ports[step.image]
        if not step.lag and not batch.has(step):  # a lag-1 copy's download is its Stash
            self._download(step, k, plan, ready, state, timed, lagged_devices, waited_slots, batch)
        # upload the image of frame k (lag 0) or k - 1 (lag 1) to the destination
        source = k - step.lag
        got = self._downloads.get((step.image, step.src, step.dst), {}).get(source) if source >= 0 else None
        dst = self.stages[step.dst]
        fills = []
        if step.fill is not None:  # the rows the copy does not carry (kernels/fill.cl)
            fills = self._guard(step.dst, lambda: fill(dst.queue, dst.programs, dst.images[step.image], step.fill,
                                                       port.nbytes(self.width, self.height)))
        if got is None:  # nothing of that frame (the first frame of a pipelined run): the fill only
            ready[(step.image, step.dst)] = fills
            return -1
        events, got_span, packed, nbytes = got
        uploaded = batch.pack_uploads.get((step.src, step.dst)) if packed else None
        if uploaded is None:
            gate = batch.gate(step, lambda downloads: self._gate(step, plan, downloads)) if batch.has(step) \
                and source == k else self._gate(step, plan, events)
            if packed:  # the whole pack in one command, at its first image this frame
                uploads = self._guard(step.dst, lambda: edge.upload_pack(source, gate))
                batch.pack_uploads[(step.src, step.dst)] = uploads
            else:
                uploads = self._guard(step.dst, lambda: edge.upload(step.image, source, [*fills, *gate],
                                                                    got_span))
            name = edge.pack.label if packed else step.image
            up = _Timed(step.dst, f"shared->{name} {step.dst}", _copy_key(step.dst, plan.home, "upload"),
                        [*fills, *uploads], "copies")  # the fill of the rows not carried is the copy's work
            if step.dst != plan.home:
                state.keep.extend([*gate, *uploads, *fills])
            (state.late if step.dst in lagged_devices and step.dst != plan.home else timed).append(up)
        else:
            uploads = uploaded  # its pack came with an earlier image of the frame
        self.ledger.count(source, "upload", step.dst, nbytes)
        ready[(step.image, step.dst)] = [*fills, *uploads] if uploads else fills
        extra["copies"].append({"image": step.image, "src": step.src, "dst": step.dst, "frame": source,
                                "lag": step.lag, "bytes": nbytes})
        return source

    def _gate(self, step: Copy, plan: Plan, downloads) -> list:
        """What the destination's upload waits on. Where ``transfer.orders_on_host`` (into home
        or a PoCL ``basic`` device, or out of a GPU): into home or ``basic``, nothing after a host
        wait; into another device a ``transfer.HostGate``, which the host completes once the
        downloads have finished (``_poll_gates``, ``_settle_gates``), so that the destination's
        commands of the frame are enqueued while they run. Else a bridge: a user event of its
        context that a runtime callback completes."""
        if not downloads:
            return []
        if _finished(downloads):
            # finished already (PoCL's basic device runs a copy inside its enqueue): there is
            # nothing to order, and a bridge (a user event and a callback an event) costs more
            return []
        src_info, dst_info = self.stages[step.src].device.info, self.stages[step.dst].device.info
        if orders_on_host(src_info, dst_info, step.dst == plan.home):
            if completed_by_host(dst_info, step.dst == plan.home):
                gate = HostGate(downloads, self.stages[step.dst].device.context, step.src)
                self._open_gates.append(gate)
                return [gate.user]
            self._settle_gates()
            self._while_waiting()
            try:
                with self._waited.on("gate"):
                    _wait(downloads)
            except cl.Error as error:
                raise DeviceFailure(step.src, f"a copy from device {step.src} failed ({error})") from None
            if _failed(downloads):
                raise DeviceFailure(step.src, f"a copy from device {step.src} failed")
            return []
        return [bridge(downloads, self.stages[step.dst].device.context)]

    def _poll_gates(self) -> None:
        """Complete the host gates whose downloads have ended (a look at each, no wait)."""
        for gate in [g for g in self._open_gates if g.poll()]:
            self._open_gates.remove(gate)
            if gate.failed:
                raise DeviceFailure(gate.source, f"a copy from device {gate.source} failed")

    def _settle_gates(self, raise_failure: bool = True) -> None:
        """Wait for the downloads of every open host gate and complete it: before the host
        blocks on anything else (what it waits for may be behind a gate: a deadlock otherwise),
        at the frame's end, on a failure and in ``drain``; after the work ``_while_waiting`` puts
        where the host blocks. ``raise_failure``: a failed download is its device's failure."""
        if not self._open_gates:
            return
        if raise_failure and not all(g.poll() for g in self._open_gates):
            self._while_waiting()  # if it raises, the gates stay open for render's clean-up
        gates, self._open_gates = self._open_gates, []
        with self._waited.on("gate"):
            for gate in gates:
                gate.settle()  # raises nothing: a failed wait fails the gate
        failed = next((g for g in gates if g.failed), None)
        if failed is not None and raise_failure:
            raise DeviceFailure(failed.source, f"a copy from device {failed.source} failed")

    def _report(self, items: Sequence[_Timed], frame: int, timings: dict) -> None:
        """Add finished commands to ``timings`` and the trace; a failed one is its device's.
        Each event's profiling counters are read once, for both (a frame has tens of events);
        the host waits once a device (one context), not once an item."""
        by_device: dict[str, list] = {}
        for item in items:
            by_device.setdefault(item.device, []).extend(item.events)
        for device, events in by_device.items():
            if not events:
                continue
            try:
                cl.wait_for_events(events)
            except cl.Error as error:
                raise DeviceFailure(device, f"a command of device {device} failed ({error})") from None
        for item in items:
            if not item.events:
                continue
            for ev in item.events:
                status = ev.get_info(_STATUS)
                if status < 0:
                    raise DeviceFailure(item.device, f"a command of device {item.device} ended with status "
                                                     f"{status}")
            spans = [event_span_ns(ev) for ev in item.events]
            ms = sum((end - start) * 1e-6 for start, end in spans)
            timings[item.key] = timings.get(item.key, 0.0) + ms
            if item.device != self.home:
                remote = self._remote.setdefault(frame, {}).setdefault(item.device, {})
                remote[item.key] = remote.get(item.key, 0.0) + ms
            if self.trace.record:
                clock = f"{item.device} device"
                for start, end in spans:
                    self.trace.add_command(item.track, item.name, start, end, clock=clock, frame=frame)

    def _while_waiting(self) -> None:
        """Host work that can go where the host is about to block on the device (the record's
        read, a gate whose copies are still running), rather than where the device waits for the
        host: the late report of the previous frame, if its commands have finished, and the
        matrices of the next frame's camera (``render(..., upcoming=)``). Once a frame."""
        if self._late_frame is not None:
            self._report_late(self._late_frame, wait=False)
            self._late_frame = None
        if self._upcoming is not None:
            self._matrices(self._upcoming)
            self._upcoming = None

    def _report_late(self, frame: int, wait: bool = True) -> None:
        """Report frame ``frame``'s late commands once; with ``wait=False`` only if every one has
        finished already (a look at each status, where waiting could hold up the frame)."""
        state = self._frames.get(frame)
        if state is None or not state.late:
            return
        if not wait and not _finished([ev for item in state.late for ev in item.events]):
            return
        self._report(state.late, frame, {})
        state.late = []

    def _retire(self, k: int) -> None:
        """Forget the frames whose events are all reported: those before k, and k itself when
        nothing of it is late. Their events are finished; waiting makes sure before they are
        dropped (pyopencl's event destructor would wait holding the GIL, which the callback
        completing a bridge needs)."""
        for f in [f for f in self._remote if f < k - 1]:
            del self._remote[f]
        for f in sorted(self._frames):
            state = self._frames[f]
            if f < k or not state.late:
                for ev in state.keep:
                    try:
                        ev.wait()
                    except cl.Error:
                        pass
                del self._frames[f]

    # ------------------------------------------------------------------ teardown, description

    def drain(self) -> None:
        """Let every queued command finish (or fail) before buffers can be released; their late
        times are not reported."""
        self._settle_gates(raise_failure=False)
        for state in self._frames.values():
            for ev in state.keep:
                try:
                    ev.wait()
                except cl.Error:
                    pass
        self._frames.clear()
        self._downloads.clear()
        queues = [stage.queue for stage in self.stages.values()]
        if self.ring is not None:
            queues.append(self.ring.queue)
        for q in queues:
            try:
                q.finish()
            except cl.Error:
                pass
        self._reading.clear()

    def describe(self, plan: Plan) -> dict:
        """Features and build options of the passes ``plan`` runs, for the EXR header and -v."""
        options = {}
        features = self._features  # made once: ``as_dict`` deep-copies, and this runs every frame
        for key in plan.device_keys:
            stage = self.stages[key]
            options.update(build_options({p: self.passes[p] for p in plan.passes_on(key)},
                                         features, stage.queue.device))
        return {"features": dict(features),
                "build_options": {k: " ".join(v) or "(none)" for k, v in options.items()}}


class HostWaits:
    """The host's blocked time in one frame, by what it waited for (``Frame.extra
    ["host_wait_ms"]``): ``record`` the blocking read of a record (the main device's work up to
    the compaction), ``gate`` host waits ordering a copy (``transfer.orders_on_host``: into
    home or a PoCL ``basic`` device, out of a GPU), ``slot`` a staging slot's readers of two
    frames back, ``readback`` a frame's read-back (without the ring), ``report`` the frame's own
    commands finishing before their counters are read. While the host waits it enqueues
    nothing: where a device then runs dry, the period grows by the wait (docs/gpu.md)."""

    KINDS = ("record", "gate", "slot", "readback", "report")

    def __init__(self):
        self.ms = dict.fromkeys(self.KINDS, 0.0)
        self._kind, self._start = "", 0.0

    def on(self, kind: str) -> "HostWaits":
        """``with waits.on(kind):`` around one blocking call (not nested: one at a time). Itself,
        not a generator context manager: those cost the frame tens of microseconds each."""
        self._kind = kind
        return self

    def __enter__(self) -> None:
        self._start = time.perf_counter()

    def __exit__(self, *exc) -> bool:
        self.ms[self._kind] += (time.perf_counter() - self._start) * 1e3
        return False

    def as_dict(self) -> dict[str, float]:
        return dict(self.ms)


class _CopyBatch:
    """The lag-0 copies of one frame along each edge (source -> destination device): their
    downloads are enqueued together, at the edge's first copy, and every upload waits on one
    gate over all of them (one bridge, or one host wait), not one a copy. A bridge completes
    through a callback of the OpenCL runtime's thread, which needs the GIL: on an H100 host
    NVIDIA's driver ran it ~0.5 ms after the event it waits on, and ~5.7 ms later while the
    main thread ran Python (``docs/gpu.md``); a hybrid frame made 5 of them."""

    def __init__(self):
        self.downloads: dict[tuple[str, str], list] = {}  # edge -> this frame's downloads, in order
        self._members: set[tuple[str, str, str]] = set()
        self._gates: dict[tuple[str, str], list] = {}
        self.pack_downloads: dict[tuple[str, str], list] = {}  # edge -> this frame's download of its pack
        self.pack_uploads: dict[tuple[str, str], list] = {}  # edge -> this frame's upload of its pack

    def add(self, step: Copy, downloads) -> None:
        self.downloads.setdefault((step.src, step.dst), []).extend(downloads)
        self._members.add((step.image, step.src, step.dst))

    def has(self, step: Copy) -> bool:
        return (step.image, step.src, step.dst) in self._members

    def gate(self, step: Copy, make) -> list:
        """The edge's gate, made once by ``make(all of the edge's downloads)``."""
        edge = (step.src, step.dst)
        if edge not in self._gates:
            self._gates[edge] = make(self.downloads[edge])
        return self._gates[edge]


def _packed(pack: Pack | None, step: Copy, port, span, height: int) -> bool:
    """Whether this copy goes as part of its edge's pack: a lag-0 copy of one of its images
    that carries the whole image (a part goes on its own, so that no frame moves more bytes)."""
    if pack is None or step.lag or step.image not in pack.names:
        return False
    return span is None or (span[0] <= 0 and span[1] >= height)


def _copy_key(device: str, home: str, direction: str) -> str:
    """The ``Frame.timings_ms`` key of a copy's half (``adapt.StageTimes`` reads them): from the
    home device to shared, shared to another device, another device to shared, shared to home."""
    if direction == "download":
        return "download_to_shared" if device == home else "download_from_ssr"
    return "upload_from_shared" if device == home else "upload_to_ssr"
