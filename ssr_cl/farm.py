"""Sequences and sweeps on Dask: ``--workers N`` (a local cluster) and ``--scheduler ADDRESS``.

The client side (the ``ssr-cl`` process); what runs on the workers is ``ssr_cl.farm_tasks``.
The client loads the scene and builds its BVH once, scatters both to every worker
(``broadcast``), and submits tasks; Dask does the scheduling, the retries of a lost worker's
tasks and the data movement. Each worker opens its own OpenCL devices and keeps one renderer
(or one ``SweepSession``) a run, made at its first task and dropped at the end, so neither the
scene nor the programs are rebuilt a task.

- ``render --frames N``: the frames still to write go out in chunks of consecutive frames.
  At lag 1 (the default of a sequence) a chunk whose plan has a history edge (hybrid) first
  renders, and does not write, the frame before it, so frame ``a`` merges the reflection of
  frame ``a - 1`` as in the one-process run and every written frame equals that run's bit for
  bit; a single-device plan has no history edge and no lead frame. Workers write the EXRs themselves
  (``frames.FrameWriter``: temporary file, then rename) to the output path, which must be
  storage every worker sees. A task skips the frames of its chunk that this run has written
  already (complete, ``frames.frame_complete``, and not the file that was there before the
  run: ``file_stamp``), so a chunk retried after its worker was lost writes only what that
  worker had not, and a frame is never written twice.
- ``sweep``: per SSR method, one task renders the converged point, then batches of the grid's
  points run on any worker against its reflection; the rows come back to the client, which
  writes the CSV, JSON and plot as the one-process sweep does. Times in the rows are the
  workers' own (a worker of a split CPU has fewer PoCL threads than one process).
- A worker lost mid-run: Dask runs its tasks again elsewhere; the run ends normally with one
  warning line, after the client has checked that every frame (or point) is accounted for.

Dask is imported only here and only when a run asks for it (``FarmOptions.from_args`` is
None without the flags). ``--adapt`` and ``--mode auto`` decide each frame from the timings of
all the frames before it, a chain that chunks would break: they are refused with a usage error.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from ssr_cl.errors import SsrError, UsageError
from ssr_cl.farm_tasks import (DeviceFlags, SequenceJob, _forget, file_stamp, render_chunk,
                               sweep_converged, sweep_points)

#: PoCL 3.x (PyPI's 3.0, Debian's 3.1) reads POCL_MAX_PTHREAD_COUNT for its pthread device's
#: thread count (measured here: compute units 2 -> 1); PoCL 4 and later read
#: POCL_CPU_MAX_CU_NUM. Both are set for a local worker; each PoCL ignores the other's.
POCL_THREAD_VARS = ("POCL_MAX_PTHREAD_COUNT", "POCL_CPU_MAX_CU_NUM")

#: How long the client waits for a scheduler to answer, and for a cluster with no worker.
CONNECT_TIMEOUT_S = 30.0
NO_WORKER_TIMEOUT_S = 120.0
#: How often the client looks at the cluster while it waits for tasks.
WAIT_POLL_S = 5.0
RESUBMITS = 4  # chunks the scheduler cancelled (lost input), submitted again at most this often in all
#: Frames a task when neither --chunk nor anything else says: at most this many.
MAX_CHUNK = 16


# --------------------------------------------------------------------------------------------
# options and the pure parts (no Dask, no OpenCL)


@dataclass(frozen=True)
class FarmOptions:
    """Where a run's tasks go: ``workers`` local worker processes, or the cluster of the
    scheduler at ``scheduler``; ``chunk`` frames a task (None: ``default_chunk``)."""

    workers: int | None = None
    scheduler: str | None = None
    chunk: int | None = None
    verbose: bool = False

    def __post_init__(self):
        if self.workers is not None and self.scheduler is not None:
            raise UsageError("--workers and --scheduler: give one (--workers starts a local cluster, "
                             "--scheduler uses an existing one)")
        if self.workers is not None and self.workers < 1:
            raise UsageError(f"--workers {self.workers}: at least 1")
        if self.chunk is not None and self.chunk < 1:
            raise UsageError(f"--chunk {self.chunk}: at least 1")

    @classmethod
    def from_args(cls, args) -> "FarmOptions | None":
        """The options of parsed arguments; None when neither ``--workers`` nor ``--scheduler``
        was given (the run stays in one process and Dask is not imported)."""
        workers, scheduler = getattr(args, "workers", None), getattr(args, "scheduler", None)
        if workers is None and scheduler is None:
            if getattr(args, "chunk", None) is not None:
                raise UsageError("--chunk: only with --workers or --scheduler")
            return None
        return cls(workers, scheduler, getattr(args, "chunk", None), bool(getattr(args, "verbose", False)))


def pocl_thread_env(workers: int, cores: int | None = None, cpu_split: bool = False) -> dict[str, str]:
    """Environment of a local worker so that ``workers`` of them share the CPU's cores:
    ``cores // workers`` PoCL threads each (at least 1). ``--cpu-split`` gives each worker
    PoCL's ``basic`` + ``pthread`` pair (``devices.configure_cpu_split``), one thread each."""
    if cpu_split:
        from ssr_cl.devices import CPU_SPLIT_DEVICES

        return {"POCL_DEVICES": CPU_SPLIT_DEVICES, **{v: "1" for v in POCL_THREAD_VARS}}
    cores = cores or os.cpu_count() or 1
    per = str(max(1, cores // max(1, workers)))
    return {v: per for v in POCL_THREAD_VARS}


def default_chunk(frames: int, workers: int) -> int:
    """Frames a task: about two chunks a worker (load balance), at most ``MAX_CHUNK``
    (progress, and what a lost worker costs). At lag 1 each chunk renders one frame more."""
    return max(1, min(MAX_CHUNK, math.ceil(frames / (2 * max(1, workers)))))


def chunk_ranges(indices, size: int) -> list[tuple[int, int]]:
    """``[start, stop)`` ranges of at most ``size`` consecutive frames covering ``indices``
    (sorted, unique; a gap starts a new range)."""
    out: list[tuple[int, int]] = []
    for i in sorted(set(indices)):
        if out and out[-1][1] == i and i - out[-1][0] < size:
            out[-1] = (out[-1][0], i + 1)
        else:
            out.append((i, i + 1))
    return out


def lost_worker_note(events, since: float) -> str | None:
    """The warning line for the workers the scheduler removed unexpectedly after ``since``
    (its ``remove-worker`` events: ``(time, event)`` pairs as the scheduler logs them), else None."""
    lost = [e for t, e in events if t >= since and isinstance(e, dict)
            and e.get("action") == "remove-worker" and not e.get("expected")]
    if not lost:
        return None
    tasks = sum(len(e.get("processing-tasks") or ()) for e in lost)
    return (f"{len(lost)} Dask worker{'s were' if len(lost) > 1 else ' was'} lost during the run; "
            f"{tasks} task{'s' if tasks != 1 else ''} ran again on the others, nothing is missing")


# --------------------------------------------------------------------------------------------
# the cluster


def _import_distributed():
    try:
        import distributed
    except ImportError:
        raise UsageError("--workers/--scheduler need Dask: pip install 'ssr-cl[dask]'") from None
    return distributed


def local_cluster(workers: int, cpu_split: bool = False, dashboard: bool = False):
    """A local Dask cluster of ``workers`` processes, one thread each, PoCL threads split
    between them (``pocl_thread_env``); the dashboard on a free port when asked for."""
    distributed = _import_distributed()
    return distributed.LocalCluster(
        n_workers=workers, threads_per_worker=1, processes=True,
        dashboard_address=":0",  # the scheduler's HTTP server always runs: on a free port
        scheduler_kwargs={"dashboard": dashboard},  # the bokeh pages only when asked for
        env=pocl_thread_env(workers, cpu_split=cpu_split),
        silence_logs=logging.ERROR)


@contextlib.contextmanager
def connect(options: FarmOptions, cpu_split: bool = False, say=None):
    """A ``distributed.Client`` on a local cluster (``--workers``) or on the scheduler at
    ``--scheduler``; closed (and the local cluster stopped) on the way out."""
    distributed = _import_distributed()
    say = say or _say
    for name in ("distributed", "tornado"):
        logging.getLogger(name).setLevel(logging.ERROR)  # the one warning line is ours
    with contextlib.ExitStack() as stack:
        if options.scheduler is None:
            try:
                cluster = stack.enter_context(local_cluster(options.workers, cpu_split, options.verbose))
            except OSError as error:
                raise SsrError(f"--workers {options.workers}: cannot start a local Dask cluster ({error})") from None
            client = stack.enter_context(distributed.Client(cluster, timeout=CONNECT_TIMEOUT_S))
        else:
            try:
                client = stack.enter_context(distributed.Client(options.scheduler, timeout=CONNECT_TIMEOUT_S))
            except (OSError, TimeoutError, ValueError) as error:
                raise SsrError(f"--scheduler {options.scheduler}: cannot reach the Dask scheduler "
                               f"({str(error).splitlines()[0] if str(error) else type(error).__name__})") from None
            try:
                client.wait_for_workers(1, timeout=NO_WORKER_TIMEOUT_S)
            except (TimeoutError, OSError):
                raise SsrError(f"--scheduler {options.scheduler}: no Dask worker joined within "
                               f"{NO_WORKER_TIMEOUT_S:g} s") from None
        if options.verbose:
            n = len(client.scheduler_info().get("workers", {}))
            import importlib.util

            local_without_bokeh = options.scheduler is None and importlib.util.find_spec("bokeh") is None
            where = "not served (pip install bokeh)" if local_without_bokeh else client.dashboard_link
            say(f"dask: {n} worker{'s' if n != 1 else ''} at {client.scheduler.address}, dashboard {where}")
        yield client


def _say(message: str) -> None:
    from ssr_cl.log import say

    say(message)


def _workers(client) -> int:
    return max(1, len(client.scheduler_info().get("workers", {})))


def _wait_all(client, futures, on_done, label: str, resubmit=None, retries: int = RESUBMITS) -> None:
    """Wait for every future, calling ``on_done(future)`` as each finishes (its error is
    raised here); fails when the cluster has had no worker for ``NO_WORKER_TIMEOUT_S``. A
    future the scheduler cancelled (a worker killed while it held the task's only copy of its
    input: "already forgotten") is replaced by ``resubmit(future)``, at most ``retries`` times
    in all; without ``resubmit`` the cancellation is raised."""
    from concurrent.futures import CancelledError

    from distributed import wait

    pending = set(futures)
    alone_since = None
    while pending:
        try:
            done, pending = wait(pending, timeout=WAIT_POLL_S, return_when="FIRST_COMPLETED")
        except TimeoutError:
            done = set()
        except CancelledError:
            cancelled = {f for f in pending if f.cancelled()}
            if resubmit is None or not cancelled or retries < len(cancelled):
                raise
            retries -= len(cancelled)
            pending = (pending - cancelled) | {resubmit(f) for f in cancelled}
            continue
        for future in done:
            on_done(future)
        if done:
            alone_since = None
            continue
        if client.scheduler_info().get("workers"):
            alone_since = None
        elif alone_since is None:
            alone_since = time.monotonic()
        elif time.monotonic() - alone_since > NO_WORKER_TIMEOUT_S:
            raise SsrError(f"{label}: the Dask cluster has had no worker for {NO_WORKER_TIMEOUT_S:g} s")


def _result(future):
    """A task's result; a Dask failure (a worker killed on every try) becomes one line."""
    try:
        return future.result()
    except SsrError:
        raise
    except Exception as error:
        from distributed import KilledWorker

        if isinstance(error, KilledWorker):
            raise SsrError(f"Dask task {future.key} lost its worker on every try: {error}") from None
        raise


def _scheduler_time(client) -> float:
    """The scheduler's clock (its events carry its own time stamps, not the client's)."""

    def now(dask_scheduler=None):
        import time as clock

        return clock.time()

    return client.run_on_scheduler(now)


def _removed_workers(client, since: float) -> list:
    """The scheduler's ``remove-worker`` events since ``since``, as plain data. (Not
    ``Client.get_events("all")``: a broadcast scatter logs a ``replicate`` event holding
    ``WorkerState`` objects, which the scheduler then fails to send.) The function is nested
    so that cloudpickle sends it by value: a remote scheduler need not have ssr_cl installed."""

    def removed(dask_scheduler=None):
        out = []
        for t, e in dask_scheduler.get_events("all"):
            if t >= since and isinstance(e, dict) and e.get("action") == "remove-worker":
                out.append((t, {"action": "remove-worker", "expected": bool(e.get("expected")),
                                "worker": str(e.get("worker")),
                                "processing-tasks": [str(k) for k in e.get("processing-tasks") or ()]}))
        return out

    return client.run_on_scheduler(removed)


def _forget_everywhere(client, token: str) -> None:
    with contextlib.suppress(Exception):
        client.run(_forget, token)


# --------------------------------------------------------------------------------------------
# sequences


def check_sequence_settings(settings, frames: int) -> None:
    if settings.adapt or settings.mode == "auto":
        raise UsageError("--workers/--scheduler: --adapt and --mode auto choose each frame from the "
                         "timings of all the frames before it; run them in one process")
    if frames < 2:
        raise UsageError("--workers/--scheduler spread a sequence over a cluster: use --frames N with N >= 2")


def render_sequence(scene, settings, flags: DeviceFlags, output, frames: int, options: FarmOptions,
                    preview=None, resume: bool = False, say=None) -> list[Path]:
    """``render --frames`` on a Dask cluster; returns the paths written (as ``render_to_files``).

    ``resume``: frames whose EXR is complete are not rendered again, and no chunk covers them."""
    from tqdm import tqdm

    from ssr_cl.bvh import build_bvh
    from ssr_cl.exr import frame_path
    from ssr_cl.frames import frame_complete

    say = say or _say
    check_sequence_settings(settings, frames)
    output = Path(output).resolve()  # the workers' working folder need not be ours
    preview = str(Path(preview).resolve()) if preview else None
    w, h = scene.camera.width, scene.camera.height
    missing = list(range(frames))
    if resume:
        missing = [i for i in missing if not frame_complete(frame_path(output, i, frames), w, h)]
        if options.verbose:
            say(f"resume: {frames - len(missing)} of {frames} frames already complete")
        if not missing:
            return []
    for target in (output, preview):
        if target:
            try:
                Path(target).parent.mkdir(parents=True, exist_ok=True)
            except OSError as error:
                raise SsrError(f"cannot create the folder of {target}: {error.strerror}") from None
    lag = settings.lag if settings.lag is not None else 1
    job = SequenceJob(settings, flags, str(output), frames, preview, lag)
    # files there before the run are written again (as one process does), not taken as done
    before = {i: stamp for i in missing if (stamp := file_stamp(job.path(i))) is not None}
    bvh = build_bvh(scene.triangles)
    token = uuid.uuid4().hex[:12]
    with connect(options, flags.cpu_split, say) as client:
        since = _scheduler_time(client)
        shipped = client.scatter((scene, bvh), broadcast=True, hash=False)
        size = options.chunk or default_chunk(len(missing), _workers(client))
        ranges = chunk_ranges(missing, size)
        spans = {}

        def submit(a, b, data, attempt=0):
            key = f"ssr-cl-frames-{a}-{b}-{token}" + (f"-again{attempt}" if attempt else "")
            spans[key] = (a, b, attempt)
            return client.submit(render_chunk, token, job, data, a, b,
                                 {i: before[i] for i in range(a, b) if i in before}, pure=False, key=key)

        def resubmit(future):  # the chunk skips what its lost run wrote (render_chunk)
            a, b, attempt = spans[future.key]
            again = submit(a, b, client.scatter((scene, bvh), broadcast=True, hash=False), attempt + 1)
            futures.append(again)  # cancelled with the rest on a failure
            return again

        futures = [submit(a, b, shipped) for a, b in ranges]
        progress = tqdm(total=len(missing), desc="frames", unit="frame", file=sys.stderr)
        results = []

        def done(future):
            result = _result(future)
            results.append(result)
            progress.update(result["stop"] - result["start"])

        try:
            _wait_all(client, futures, done, "render", resubmit)
        except BaseException:
            client.cancel(futures)
            raise
        finally:
            progress.close()
            _forget_everywhere(client, token)
        note = lost_worker_note(_removed_workers(client, since), since)
    if options.verbose:
        made = [a for r in results for a in r["renderer_made_on"]]
        extra = sum(r["rendered"] - len(r["written"]) for r in results)
        say(f"dask: {len(ranges)} chunks of up to {size} frames; {len(made)} renderers made, on "
            f"{len(set(made))} workers; {extra} frames rendered and not written (lead frames)")
    accounted = {i for r in results for i in (*r["written"], *r["found"])}
    lost = sorted(set(missing) - accounted)
    if lost:
        raise SsrError(f"frames {lost[:5]}{'...' if len(lost) > 5 else ''} were not written by any worker")
    if note:
        say(f"warning: {note}")
    written = sorted(i for r in results for i in r["written"])
    return [Path(frame_path(output, i, frames)) for i in written]


# --------------------------------------------------------------------------------------------
# sweeps


def sweep_on_cluster(scene, flags: DeviceFlags, grid, methods, options: FarmOptions, say=None) -> list[dict]:
    """``run_sweep``'s rows, in its order, with the points run as Dask tasks."""
    from tqdm import tqdm

    from ssr_cl.sweep import finish_rows

    say = say or _say
    token = uuid.uuid4().hex[:12]
    with connect(options, flags.cpu_split, say) as client:
        since = _scheduler_time(client)
        shipped = client.scatter(scene, broadcast=True, hash=False)
        workers = _workers(client)
        plan: list[tuple[str, object, list]] = []  # method, converged future, [(points, future)]
        every = []
        for method in methods:
            conv = client.submit(sweep_converged, token, flags, shipped, method, grid, pure=False,
                                 key=f"ssr-cl-sweep-{method}-converged-{token}")
            points = grid.points(method)
            size = max(1, math.ceil(len(points) / (4 * workers)))
            batches = [points[i:i + size] for i in range(0, len(points), size)]
            futures = [client.submit(sweep_points, token, flags, shipped, method, b, grid, conv, pure=False,
                                     key=f"ssr-cl-sweep-{method}-{i}-{token}") for i, b in enumerate(batches)]
            plan.append((method, conv, list(zip(batches, futures))))
            every += [conv, *futures]
        total = sum(len(grid.points(m)) + 1 for m in methods)
        progress = tqdm(total=total, desc="points", unit="point", file=sys.stderr)
        got: dict = {}

        def done(future):
            value = _result(future)
            got[future.key] = value
            progress.update(1 if isinstance(value, dict) else len(value))

        try:
            _wait_all(client, every, done, "sweep")
        except BaseException:
            client.cancel(every)
            raise
        finally:
            progress.close()
            _forget_everywhere(client, token)
        note = lost_worker_note(_removed_workers(client, since), since)
    rows, builds, meta = [], {}, None
    for method, conv, pairs in plan:
        c = got[conv.key]
        rows.append(c["row"])
        builds[method] = c["builds"]
        meta = meta or c["meta"]
        for points, future in pairs:
            batch = got[future.key]
            if len(batch) != len(points):
                raise SsrError(f"sweep: a task of {method} returned {len(batch)} rows for {len(points)} points")
            rows.extend(batch)
    if note:
        say(f"warning: {note}")
    meta = dict(meta, build_s=builds,
                farm={"workers": workers, "scheduler": options.scheduler or "local",
                      "note": "times are each worker's own"})
    return finish_rows(rows, meta)
