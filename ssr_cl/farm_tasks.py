"""What runs on a Dask worker for ``ssr_cl.farm``: the tasks and what a worker keeps.

- ``render_chunk``: frames ``start .. stop - 1`` of a sequence, written by the worker
  (``frames.FrameWriter``: temporary file, then rename), the lead frame first where the plan
  has a history edge; frames this run wrote already (a chunk retried after its worker was
  lost) are skipped, frames there before the run are written again (``file_stamp``).
- ``sweep_converged`` / ``sweep_points``: rows of a sweep from the worker's ``SweepSession``.
- One renderer (or ``SweepSession``) a worker and run (``_session``), made at the first task
  from the scattered scene and BVH and the device flags resolved on the worker
  (``DeviceFlags``), used by one task at a time, dropped by ``_forget`` at the end.

Imported by workers through the pickled task functions; Dask itself only inside the tasks.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import threading
import time
from dataclasses import dataclass


@dataclass(frozen=True)
class DeviceFlags:
    """The device flags of the command line, resolved again on every worker (a worker of a
    remote cluster lists its own devices)."""

    main_device: str | None = None
    ssr_device: str | None = None
    place: tuple[str, ...] = ()
    cpu_split: bool = False
    device: str | None = None  # sweep's --device

    @classmethod
    def from_args(cls, args) -> "DeviceFlags":
        return cls(getattr(args, "main_device", None), getattr(args, "ssr_device", None),
                   tuple(getattr(args, "place", None) or ()), bool(getattr(args, "cpu_split", False)),
                   getattr(args, "device", None))


# --------------------------------------------------------------------------------------------
# what a worker keeps for a run


def _sessions(worker) -> dict:
    return worker.__dict__.setdefault("_ssr_cl_sessions", {})


_SESSIONS_LOCK = threading.Lock()


@contextlib.contextmanager
def _session(token: str, make, made: list | None = None):
    """This worker's object for run ``token``, made by ``make()`` at its first task (then
    ``made`` gets the worker's address), held by one task at a time: a worker started with
    several threads (``dask worker --nthreads 4``) runs tasks side by side, and a renderer
    is not to be shared by two of them."""
    from distributed import get_worker

    worker = get_worker()
    with _SESSIONS_LOCK:
        entry = _sessions(worker).setdefault(token, [None, threading.Lock()])
    with entry[1]:
        if entry[0] is None:
            entry[0] = make()
            if made is not None:
                made.append(worker.address)
        yield entry[0]


def _forget(token: str, dask_worker=None) -> bool:
    """Drop run ``token``'s renderer or sweep session (its OpenCL contexts) on a worker."""
    with _SESSIONS_LOCK:
        return _sessions(dask_worker).pop(token, None) is not None


def _open_roles(flags: DeviceFlags, hybrid: bool):
    """The worker's roles and ``--place`` device keys, from its own device list (as ``cli``)."""
    import warnings

    from ssr_cl import devices
    from ssr_cl.graph.placement import parse_place

    if flags.cpu_split:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", devices.CpuSplitWarning)
            devices.configure_cpu_split()
    found = devices.list_devices()
    roles = devices.choose_roles(found, flags.main_device, flags.ssr_device)
    place = parse_place(list(flags.place))
    if not place:
        return roles, ()
    keys, roles = devices.resolve_placement(place, found, roles, hybrid=hybrid)
    return roles, keys


# --------------------------------------------------------------------------------------------
# sequences


@dataclass(frozen=True)
class SequenceJob:
    """What every chunk of one ``render --frames`` run shares (sent with each task; small)."""

    settings: object  # RenderSettings, ``place`` resolved on each worker
    flags: DeviceFlags
    output: str
    frames: int
    preview: str | None
    lag: int

    def path(self, index: int) -> str:
        from ssr_cl.exr import frame_path

        return frame_path(self.output, index, self.frames)


def _make_renderer(job: SequenceJob, scene, bvh):
    from ssr_cl.schedules import make_renderer

    roles, keys = _open_roles(job.flags, job.settings.mode != "single")
    settings = dataclasses.replace(job.settings, place=keys)
    return make_renderer(scene, settings, roles, bvh), settings, roles


def file_stamp(path) -> tuple | None:
    """(inode, mtime, size) of a file, None when there is none: a file replaced by a rename
    gets a new inode, so a changed stamp means that the file was written since."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return (st.st_ino, st.st_mtime_ns, st.st_size)


def render_chunk(token: str, job: SequenceJob, shipped, start: int, stop: int, before=None) -> dict:
    """Task: write frames ``start .. stop - 1`` of the sequence, but those written already in
    this run (complete, and not the file that was there when the run began: ``before`` maps a
    frame to the ``file_stamp`` its file had then), rendering the frame before the first
    of them first where the plan has a history edge. Returns what it did.
    Files are written by ``frames.FrameWriter`` (a background thread), as in one process: an
    EXR write takes longer than rendering the frame at small sizes."""
    scene, bvh = shipped
    made: list[str] = []
    with _session(token, lambda: _make_renderer(job, scene, bvh), made) as (renderer, settings, roles):
        result = _render_chunk(job, renderer, settings, roles, scene, start, stop, before or {})
    return {**result, "renderer_made_on": made}


def _render_chunk(job, renderer, settings, roles, scene, start, stop, before) -> dict:
    from ssr_cl.frames import FrameWriter, frame_complete

    w, h = scene.camera.width, scene.camera.height

    def done_in_this_run(i):  # a retried chunk: its lost worker wrote frame i
        stamp = file_stamp(job.path(i))
        return stamp is not None and stamp != before.get(i) and frame_complete(job.path(i), w, h)

    found = [i for i in range(start, stop) if done_in_this_run(i)]
    todo = [i for i in range(start, stop) if i not in set(found)]
    written: list[int] = []
    rendered = 0
    t0 = time.perf_counter()
    if todo:
        first = todo[0]
        lead = first - 1 if first > 0 and _takes_history(renderer, job.lag) else first
        wanted = set(todo)
        writer = FrameWriter(settings, roles)
        try:
            for index, frame in renderer.frames(job.frames, start=lead, stop=todo[-1] + 1):
                rendered += 1
                if index in wanted:
                    png = None if not job.preview else str(_frame_preview(job, index))
                    writer.submit(index, job.path(index), frame, png)
                    written.append(index)
        finally:
            writer.close()  # every submitted frame is on disk (or its error is raised) here
    return {"start": start, "stop": stop, "written": written, "found": found, "rendered": rendered,
            "seconds": time.perf_counter() - t0}


def _takes_history(renderer, lag: int) -> bool:
    """Whether a frame at ``lag`` reads the previous frame (its plan has a history edge): a
    lag-1 hybrid does; a single-device plan has no crossing, so no edge, and needs no lead."""
    return lag == 1 and bool(renderer.plan(renderer.mode, 1).lagged_passes)


def _frame_preview(job: SequenceJob, index: int):
    from ssr_cl.exr import frame_path

    return frame_path(job.preview, index, job.frames)


# --------------------------------------------------------------------------------------------
# sweeps


def _sweep_session(flags: DeviceFlags, scene):
    from types import SimpleNamespace

    from ssr_cl.sweep import SweepSession, _pick_device

    args = SimpleNamespace(cpu_split=flags.cpu_split, device=flags.device, main_device=flags.main_device)
    return SweepSession(scene, _pick_device(args))


def sweep_converged(token: str, flags: DeviceFlags, scene, method: str, grid) -> dict:
    """Task: the converged row of ``method`` and its reflection (the other points' reference);
    the first task of a method on a worker also times its kernel builds."""
    with _session(token, lambda: _sweep_session(flags, scene)) as session:
        builds = session.build_seconds(method)
        row, refl = session.converged(method, grid)
        return {"row": row, "refl": refl, "builds": builds, "meta": session.meta(grid, {})}


def sweep_points(token: str, flags: DeviceFlags, scene, method: str, points, grid, converged) -> list[dict]:
    """Task: the rows of ``points`` of ``method``, compared with the converged reflection."""
    with _session(token, lambda: _sweep_session(flags, scene)) as session:
        return [session.point(method, p, grid, converged["refl"]) for p in points]
