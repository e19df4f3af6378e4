"""Frames to files: the EXR channels and header of a rendered frame, and sequences of them.

``frame_channels`` and ``frame_header`` turn a ``render.Frame`` into what DESIGN.md "EXR
channels" promises; ``render_to_files`` renders one frame or a sequence along the scene's
camera path with a progress bar, writing each file atomically as soon as it is done.
"""

from __future__ import annotations

import dataclasses
import queue
import sys
import threading
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ssr_cl.exr import GROUPS, channels_from_planes, frame_path, write_exr, write_preview

# render image name -> EXR channel group (exr.GROUPS)
_GROUP_OF = {"material": "id"}


def frame_channels(frame) -> dict[str, np.ndarray]:
    """Every contract channel of one frame; SSR channels are zero where no SSR pass ran."""
    images = dict(frame.images)
    h, w = images["depth"].shape
    if "ssr" not in images:
        images["ssr"] = np.zeros((4, h, w), np.float32)
    planes = {_GROUP_OF.get(k, k): v.astype(np.float32) for k, v in images.items()
              if _GROUP_OF.get(k, k) in GROUPS}  # debug images (prim, ssr_status...) stay out
    return channels_from_planes(planes)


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
    return _without_none({
        "worldToCamera": cam.world_to_view,
        "worldToNDC": cam.world_to_clip,
        "ssr": {k: v for k, v in dataclasses.asdict(settings.ssr).items()},
        "ssr_method": settings.ssr_method,
        "mode": settings.mode,
        **placed,
        "passes": ",".join(frame.passes),
        "time_ms": {k: float(v) for k, v in frame.timings_ms.items()},
        **extra,
    })


def write_frame(path, frame, settings, roles, preview=None) -> None:
    write_exr(path, frame_channels(frame), frame_header(frame, settings, roles), half=settings.half)
    if preview:
        write_preview(preview, frame.images["beauty"][:3])


class FrameWriter:
    """Writes frames on a background thread, in order, so that file I/O overlaps rendering.

    At most ``depth`` frames wait in the queue (the renderer blocks beyond that); the first
    error stops the writer and is raised again by ``submit`` or ``close``.
    """

    def __init__(self, settings, roles, trace=None, depth: int = 2):
        self.settings, self.roles, self.trace = settings, roles, trace
        self._queue: queue.Queue = queue.Queue(maxsize=depth)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._work, name="ssr-cl-writer", daemon=True)
        self._thread.start()

    def _work(self) -> None:
        while (job := self._queue.get()) is not None:
            if self._error is not None:
                continue  # drain after a failure; nothing more is written
            index, path, frame, preview = job
            start = time.perf_counter_ns()
            try:
                write_frame(path, frame, self.settings, self.roles, preview)
            except BaseException as error:  # re-raised on the rendering thread
                self._error = error
            if self.trace is not None:
                self.trace.add_span("host", f"write {Path(path).name}", start, time.perf_counter_ns(),
                                    frame=index)

    def _check(self) -> None:
        if self._error is not None:
            raise self._error

    def submit(self, index, path, frame, preview=None) -> None:
        self._check()
        self._queue.put((index, path, frame, preview))

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join()
        self._check()


def print_timings(frame, file=sys.stderr) -> None:
    parts = ", ".join(f"{k} {v:.2f} ms" for k, v in frame.timings_ms.items())
    print(f"times: {parts}", file=file)


def frame_complete(path, width: int, height: int) -> bool:
    """Whether ``path`` is a finished EXR of this size: it exists and reads back in full."""
    from ssr_cl.errors import SsrError
    from ssr_cl.exr import read_exr

    if not Path(path).is_file():
        return False
    try:
        channels, _ = read_exr(path)
    except SsrError:
        return False
    return "R" in channels and channels["R"].shape == (height, width)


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
                    trace=None, verbose=False, resume=False) -> list:
    """Render ``frames`` frames of ``scene`` to ``output`` (numbered when ``frames > 1``).

    ``resume``: frames whose EXR is already complete (:func:`frame_complete`) are not written
    again, and the run stops after the last missing one; when none is missing nothing is
    rendered. Frames before a missing one are still rendered (not written): the schedules
    render a sequence in order, and a lag-1 hybrid frame needs its predecessor's reflection.
    Returns the paths written by this call.
    """
    from ssr_cl.errors import SsrError
    from ssr_cl.schedules import make_renderer

    def path_of(index):
        return output if frames == 1 else Path(frame_path(output, index, frames))

    missing = list(range(frames))
    if resume:
        w, h = scene.camera.width, scene.camera.height
        missing = [i for i in range(frames) if not frame_complete(path_of(i), w, h)]
        if verbose:
            print(f"resume: {frames - len(missing)} of {frames} frames already complete", file=sys.stderr)
        if not missing:
            return []

    for target in (output, preview, trace):
        if target:
            try:
                Path(target).parent.mkdir(parents=True, exist_ok=True)
            except OSError as error:
                raise SsrError(f"cannot create the folder of {target}: {error.strerror}") from None
    renderer = make_renderer(scene, settings, roles)
    writer = FrameWriter(settings, roles, renderer.trace)
    written = []
    progress = tqdm(total=frames, desc="frames", unit="frame", disable=frames == 1, file=sys.stderr)
    try:
        wanted = set(missing)
        for index, frame in _frames(renderer, scene, settings, frames):
            if index in wanted:
                path = path_of(index)
                png = preview if frames == 1 or not preview else frame_path(preview, index, frames)
                writer.submit(index, path, frame, png)
                written.append(path)
            if verbose:
                print_timings(frame)
            progress.update(1)
            if index >= missing[-1]:
                break  # the rest is complete already (resume)
    finally:
        progress.close()
        writer.close()
        if trace:
            renderer.write_trace(trace)
    return written
