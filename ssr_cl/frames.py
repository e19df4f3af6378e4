"""Frames to files: the EXR channels and header of a rendered frame, and sequences of them.

``frame_channels`` and ``frame_header`` turn a ``render.Frame`` into what docs/channels.md
promises; ``render_to_files`` renders one frame or a sequence along the scene's
camera path with a progress bar, writing each file atomically as soon as it is done.
"""

from __future__ import annotations

import dataclasses
import os
import queue
import sys
import threading
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ssr_cl.errors import SsrError
from ssr_cl.aov import AOV_GROUPS, OPTIONAL_IMAGES, resolve
from ssr_cl.exr import FLOAT32_CHANNELS, GROUPS, channels_from_planes, frame_path, write_exr, write_preview


def frame_channels(frame, groups=None) -> dict[str, np.ndarray]:
    """The EXR channels of the ``--aov`` groups ``groups`` (default: every contract group but
    ``ref``, and ``ref`` when the frame has it); SSR channels are zero where no SSR pass ran.
    Float32 images are passed on as they are (views, no copy); debug images stay out."""
    images = frame.images
    if groups is None:
        groups = resolve(None, "ref" in images)
    h, w = frame.camera.height, frame.camera.width
    planes = {}
    for group in groups:
        image, exr_group = AOV_GROUPS[group]
        if image in images:
            a = np.asarray(images[image])  # float32, or float16 read back for --half: as it is
            planes[exr_group] = a if a.dtype in (np.float16, np.float32) else a.astype(np.float32)
        elif group == "ssr":
            planes[exr_group] = np.zeros((4, h, w), np.float32)
        elif image in OPTIONAL_IMAGES:
            continue  # a scene without emissive materials writes no emission channels
        else:
            raise ValueError(f"frame has no {image!r} image for the output group {group!r}")
    return channels_from_planes(planes)


def half_images(settings) -> tuple[str, ...]:
    """The images a ``--half`` render reads back as float16 (converted on the device): those of
    its groups with no channel that stays float32 (``exr.FLOAT32_CHANNELS``)."""
    if not settings.half:
        return ()
    return tuple(AOV_GROUPS[g][0] for g in settings.output_groups
                 if not FLOAT32_CHANNELS & set(GROUPS[AOV_GROUPS[g][1]]))


def render_channels(scene, settings=None, roles=None) -> dict[str, np.ndarray]:
    """One frame of ``scene`` as the EXR would hold it: channel name -> ``(H, W)`` float32, the
    ``--aov`` groups of ``settings`` only (read back only those). ``roles``: the devices
    (default: the auto choice)."""
    from ssr_cl import devices
    from ssr_cl.schedules import make_renderer
    from ssr_cl.settings import RenderSettings

    settings = settings or RenderSettings()
    roles = roles or devices.choose_roles(devices.list_devices(), None, None)
    renderer = make_renderer(scene, settings, roles)
    for _, frame in renderer.frames(1):
        return frame_channels(frame.wait(), settings.output_groups)
    raise SsrError("the renderer returned no frame")


def _without_none(value):
    """EXR attributes have no null: leave unmeasured values (None) out of the header."""
    if isinstance(value, dict):
        return {k: _without_none(v) for k, v in value.items() if v is not None}
    return value


def _placement_header(frame, roles) -> dict:
    """The devices, the placement of every pass and this frame's copies (bytes each), as EXR
    attributes (``devices:main``, ``placement:ssr``, ``copies:ssr_depth main->ssr``)."""
    extra = dict(frame.extra)
    placement = extra.pop("placement", {}) or {}
    copies = extra.pop("copies", []) or []
    keys = dict.fromkeys(["main", *placement.values()])
    devices = {}
    for key in keys:
        try:
            devices[key] = roles.device_of(key).label
        except (KeyError, AttributeError):
            devices[key] = key
    if "ssr" not in devices:
        devices["ssr"] = roles.ssr.label  # the SSR role's device, even where SSR ran on main
    header = {"devices": devices, "placement": {p: k for p, k in placement.items()}}
    if copies:
        header["copies"] = {f"{c['image']} {c['src']}->{c['dst']}": int(c["bytes"]) for c in copies}
    return header, extra


def frame_header(frame, settings, roles) -> dict:
    cam = frame.camera
    placed, extra = _placement_header(frame, roles)
    times = {k: float(v) for k, v in frame.timings_ms.items()}
    waited = extra.pop("host_wait_ms", None)  # measured as the times are: beside them
    if waited:
        times["host_wait"] = {k: float(v) for k, v in waited.items()}
    return _without_none({
        "worldToCamera": cam.exr_world_to_camera,  # OpenEXR's conventions (docs/channels.md)
        "worldToNDC": cam.exr_world_to_ndc,
        "ssr": {k: v for k, v in dataclasses.asdict(settings.ssr).items()},
        "ssr_method": settings.ssr_method,
        "reference_spp": settings.reference_spp if settings.reference else None,
        "mode": settings.mode,
        **placed,
        "passes": ",".join(frame.passes),
        "aov": ",".join(settings.output_groups),
        "time_ms": times,
        **extra,
    })


def write_frame(path, frame, settings, roles, preview=None, exr_threads: int = 0) -> None:
    frame.wait()
    write_exr(path, frame_channels(frame, settings.output_groups), frame_header(frame, settings, roles),
              half=settings.half, compression=settings.compression, threads=exr_threads)
    if preview:
        if "beauty" not in frame.images:
            raise SsrError(f"--preview {preview}: the beauty is not an --aov group of this render")
        write_preview(preview, frame.images["beauty"][:3])


class FrameWriter:
    """Writes frames on ``writers`` background threads, so that file I/O overlaps rendering
    and several files are compressed at once (OpenImageIO releases the GIL while it writes).

    A frame may come with its read-back still pending (``Frame.wait``) and its images in a
    read-back ring slot: the writer waits, writes and gives the slot back (``Frame.release``),
    also after a failure. At most ``depth`` frames wait in the queue (the renderer blocks
    beyond that; the ring's slots bound memory too). The first error stops the writers (what
    is queued is released, not written) and is raised again by ``submit`` or ``close``.
    ``writers`` threads finish files in any order; each file is still atomic.
    """

    def __init__(self, settings, roles, trace=None, depth: int = 2, writers: int = 1, exr_threads: int = 0):
        """``exr_threads`` > 0: OpenEXR's (process-wide) thread pool for the encoding."""
        self.settings, self.roles, self.trace = settings, roles, trace
        self.exr_threads = exr_threads
        self._queue: queue.Queue = queue.Queue(maxsize=depth)
        self._error: BaseException | None = None
        self._threads = [threading.Thread(target=self._work, args=(i,), name=f"ssr-cl-writer-{i}", daemon=True)
                         for i in range(max(1, writers))]
        for thread in self._threads:
            thread.start()

    def _work(self, number: int) -> None:
        track = "host" if len(self._threads) == 1 else f"writer {number}"  # one trace track a thread
        while (job := self._queue.get()) is not None:
            index, path, frame, preview = job
            try:
                if self._error is not None:
                    continue  # drain after a failure; nothing more is written
                start = time.perf_counter_ns()
                try:
                    write_frame(path, frame, self.settings, self.roles, preview, self.exr_threads)
                except BaseException as error:  # re-raised on the rendering thread
                    self._error = self._error or error
                if self.trace is not None:
                    self.trace.add_span(track, f"write {Path(path).name}", start, time.perf_counter_ns(),
                                        frame=index)
            finally:
                try:
                    frame.release()
                except BaseException as error:
                    self._error = self._error or error

    def _check(self) -> None:
        if self._error is not None:
            raise self._error

    def submit(self, index, path, frame, preview=None) -> None:
        self._check()
        self._queue.put((index, path, frame, preview))

    def close(self) -> None:
        for _ in self._threads:
            self._queue.put(None)
        for thread in self._threads:
            thread.join()
        self._check()


def ring_slots(writers: int, depth: int) -> int:
    """Read-back slots a sequence needs so that only the writers hold the renderer back: one
    a writer, one a queued frame, one for the frame being rendered."""
    return writers + depth + 1


def print_timings(frame, file=sys.stderr) -> None:
    """One ``times:`` line, written through tqdm so that it goes above the progress bar
    instead of being glued onto it (``-v`` with ``--frames``)."""
    parts = ", ".join(f"{k} {v:.2f} ms" for k, v in frame.timings_ms.items())
    tqdm.write(f"times: {parts}", file=file)


def frame_complete(path, width: int, height: int, groups=None) -> bool:
    """Whether ``path`` is a finished EXR of this size: it exists, reads back in full and holds
    the channels of the ``--aov`` groups ``groups`` (default: the beauty)."""
    from ssr_cl.errors import SsrError
    from ssr_cl.exr import read_exr

    if not Path(path).is_file():
        return False
    try:
        channels, _ = read_exr(path)
    except SsrError:
        return False
    names = [c for g in (groups or ("beauty",)) if AOV_GROUPS[g][0] not in OPTIONAL_IMAGES
             for c in GROUPS[AOV_GROUPS[g][1]]]
    return bool(names) and all(n in channels and channels[n].shape == (height, width) for n in names)


def _own_temporaries(output: Path, preview, trace, frames: int) -> list[Path]:
    """The temporary files that an earlier, killed run of this command left: ``exr``'s
    ``.NAME.tmp-XXXXXXXX.SUFFIX`` of this run's frame or preview names, and the trace's
    ``NAME.tmp-PID``. Nothing else in the folders matches."""
    import re

    from ssr_cl.exr import frame_name_pattern, temporary_target
    from ssr_cl.trace import Trace

    def names_of(target):
        if frames == 1:
            return re.compile(re.escape(Path(target).name) + "$")
        return frame_name_pattern(target, frames)

    found = []
    for target in (output, preview):
        if not target:
            continue
        pattern, folder = names_of(target), Path(target).parent
        try:
            entries = list(os.scandir(folder))
        except OSError:
            continue
        for entry in entries:
            name = temporary_target(entry.name)
            if name and pattern.match(name) and entry.is_file(follow_symlinks=False):
                found.append(Path(entry.path))
    if trace:
        pattern = re.compile(Trace.temporary_pattern(trace))
        try:
            found += [Path(e.path) for e in os.scandir(Path(trace).parent)
                      if pattern.match(e.name) and e.is_file(follow_symlinks=False)]
        except OSError:
            pass
    return found


def _complete_frames(output: Path, frames: int, width: int, height: int, groups=None) -> set[int]:
    """Indices of the frames already on disk in full (with the ``--aov`` groups ``groups``):
    found by listing the folder, so the cost follows the files there, not ``frames``."""
    from ssr_cl.exr import frame_name_pattern

    if frames == 1:
        return {0} if frame_complete(output, width, height, groups) else set()
    pattern = frame_name_pattern(output, frames)
    suffix = len(output.suffix)
    done = set()
    try:
        entries = list(os.scandir(output.parent))
    except OSError:
        return done
    for entry in entries:
        if pattern.match(entry.name):
            stem = entry.name[: len(entry.name) - suffix] if suffix else entry.name
            index = int(stem.rsplit(".", 1)[1])
            if index < frames and frame_complete(entry.path, width, height, groups):
                done.add(index)
    return done


def _frames(renderer, scene, settings, n: int):
    """(index, Frame) of the sequence; with ``settings.spp > 1`` each frame is antialiased
    (``ssr_cl.antialias``), its samples rendered synchronously (lag 0) one after another."""
    if settings.spp <= 1:
        yield from renderer.frames(n)
        return
    from ssr_cl.antialias import render_antialiased

    hybrid = hasattr(renderer, "render_frame")
    count = [0]

    def one(camera):
        k = count[0]  # every sample its own frame number (staging slots, SSR jitter)
        count[0] += 1
        return renderer.render_frame(k, camera, 0) if hybrid else renderer.render(camera, k)

    try:
        for index in range(n):
            yield index, render_antialiased(one, scene.camera_at(index, n), settings.spp)
    finally:
        renderer.drain()


def render_to_files(scene, settings, roles, output: Path, frames: int = 1, preview=None,
                    trace=None, verbose=False, resume=False, writers: int = 1, depth: int = 1) -> list:
    """Render ``frames`` frames of ``scene`` to ``output`` (numbered when ``frames > 1``).

    The whole camera path is checked first (``Scene.check_path``): a bad frame fails before
    any is written. Frames stream: nothing is sized by ``frames``. A sequence (or a resumed
    run) holds ``OutputLock(output)`` while it writes, so a second run on the same output is
    refused instead of mixing its frames in.

    ``resume``: first removes this run's own stale temporaries (``_own_temporaries``: a killed
    run's half-written frames); then frames whose EXR is already complete
    (:func:`frame_complete`) are not written again, and the run stops after the last missing
    one; when none is missing nothing is rendered. Frames before a missing one are still
    rendered (not written): the schedules render a sequence in order, and a lag-1 hybrid frame
    needs its predecessor's reflection. Returns the paths written by this call.

    Frames are read back into a ring of pinned host images (``ring_slots(writers, depth)``)
    and written by ``writers`` threads, ``depth`` frames queued between them and the renderer.
    """
    from ssr_cl.errors import SsrError
    from ssr_cl.output_lock import OutputLock
    from ssr_cl.schedules import make_renderer

    output = Path(output)

    def path_of(index):
        return output if frames == 1 else Path(frame_path(output, index, frames))

    scene.check_path(frames)
    for target in (output, preview, trace):
        if target:
            try:
                Path(target).parent.mkdir(parents=True, exist_ok=True)
            except OSError as error:
                raise SsrError(f"cannot create the folder of {target}: {error.strerror}") from None
    lock = OutputLock(output).acquire() if frames > 1 or resume else None
    try:
        complete: set[int] = set()
        last = frames - 1  # the last frame to render
        if resume:
            for stale in _own_temporaries(output, preview, trace, frames):
                try:
                    stale.unlink()
                except OSError:
                    pass
            complete = _complete_frames(output, frames, scene.camera.width, scene.camera.height,
                                        settings.output_groups)
            while last >= 0 and last in complete:
                last -= 1
            if verbose:
                tqdm.write(f"resume: {len(complete)} of {frames} frames already complete", file=sys.stderr)
            if last < 0:
                return []
        return _render_frames(scene, settings, roles, frames, path_of, complete, last, preview, trace,
                              verbose, make_renderer, writers, depth)
    finally:
        if lock is not None:
            lock.release()


def _render_frames(scene, settings, roles, frames, path_of, complete, last, preview, trace, verbose,
                   make_renderer, writers: int, depth: int) -> list:
    renderer = make_renderer(scene, settings, roles)
    renderer.trace.record = trace is not None  # a long sequence keeps no trace it will not write
    if settings.spp <= 1:  # antialiased frames are sums of sample frames: read the usual way
        renderer.read_into_ring(min(frames, ring_slots(writers, depth)), half_images(settings))  # a still: 1
    writer = FrameWriter(settings, roles, renderer.trace, depth=depth, writers=writers)
    written = []
    progress = tqdm(total=frames, desc="frames", unit="frame", disable=frames == 1, file=sys.stderr)
    try:
        for index, frame in _frames(renderer, scene, settings, frames):
            if index not in complete:
                path = path_of(index)
                png = preview if frames == 1 or not preview else frame_path(preview, index, frames)
                if verbose:
                    frame.wait()
                    print_timings(frame)
                writer.submit(index, path, frame, png)
                written.append(path)
            else:
                frame.release()
            progress.update(1)
            if index >= last:
                break  # the rest is complete already (resume)
    finally:
        progress.close()
        writer.close()
        if trace:
            renderer.write_trace(trace)
    return written
