"""Timing and reporting helpers shared by the benchmark suite.

- ``profile_events(enqueue, warmup, repeats)``: run an OpenCL command ``warmup`` times
  untimed, then ``repeats`` times, each timed by its own profiling event (device time, not
  wall clock); returns a ``Timing`` (median, min, max, every sample, in milliseconds).
- ``time_wall(fn, warmup, repeats)``: the same for host code, by ``time.perf_counter``.
- ``device_info(device)`` / ``host_info()``: what ran it: device, platform, PoCL version and
  build, ICD loader environment; CPU model, cores, load average, package versions.
- ``print_table(rows, columns)`` and ``write_json(path, data)`` (atomic: temp file + rename).

Every benchmark records which PoCL ran it (docs/pocl.md: PyPI's PoCL 3.0-rc2 and Debian's 3.1
differ by up to 10x on the same kernel).
"""

from __future__ import annotations

import json
import os
import platform
import re
import statistics
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

ROOT = Path(__file__).resolve().parent.parent

__all__ = [
    "Timing",
    "profile_events",
    "time_wall",
    "event_ms",
    "device_info",
    "host_info",
    "pocl_version",
    "print_table",
    "write_json",
    "open_device",
    "pick_device",
]


@dataclass
class Timing:
    """Samples in milliseconds; ``median`` is the figure a benchmark reports."""

    samples_ms: list[float] = field(default_factory=list)
    warmup: int = 0
    source: str = "opencl-profiling"  # or "wall-clock"
    #: CPU time (user + system) this process spent per timed run, all its threads together:
    #: on a CPU device the core-milliseconds of a run, which neighbours on a shared machine
    #: inflate far less than the elapsed time (they take cores away, not instructions).
    process_cpu_ms: float | None = None

    @property
    def median(self) -> float:
        return statistics.median(self.samples_ms) if self.samples_ms else float("nan")

    @property
    def min(self) -> float:
        return min(self.samples_ms) if self.samples_ms else float("nan")

    @property
    def max(self) -> float:
        return max(self.samples_ms) if self.samples_ms else float("nan")

    def as_dict(self) -> dict:
        d = asdict(self)
        d.update(median_ms=self.median, min_ms=self.min, max_ms=self.max, repeats=len(self.samples_ms))
        return d


#: the halves of a copy as ``Frame.timings_ms`` names them, and whether each runs on the home
#: device (``ssr_cl.executor._copy_key``)
COPY_HALVES = {"download_to_shared": True, "upload_from_shared": True,
               "upload_to_ssr": False, "download_from_ssr": False}
NOT_A_STAGE = ("frame_wall", "readback", "bridge")


def stage_split_ms(timings, placement, home: str = "main", readback: bool = False) -> tuple[float, float]:
    """One frame's (home stage, second stage) in ms: every timed pass on the device it ran on
    (``placement``, ``Frame.extra["placement"]``: pass -> device key; a pass not listed ran on
    home), each half of a copy on its own device, and with ``readback`` the read-back on home.
    The pipelined ideal of a hybrid sequence is the larger of the two. Every pass counts, the
    SSR device's pyramids (``hiz``, ``mips``) too."""
    first = second = 0.0
    for key, ms in timings.items():
        if key in NOT_A_STAGE and not (readback and key == "readback"):
            continue
        on_home = COPY_HALVES[key] if key in COPY_HALVES else placement.get(key, home) == home
        if on_home:
            first += ms
        else:
            second += ms
    return first, second


def without_editable_finders() -> None:
    """Drop setuptools' editable-install finders from the import machinery: they map
    ``ssr_cl.kernels`` to the installed checkout's ``kernels/``, which a revision older than the
    fix in ``ssr_cl.programs`` (sources beside the package first) would otherwise build, running
    its own Python against this checkout's kernels."""
    sys.meta_path[:] = [f for f in sys.meta_path if "Editable" not in getattr(f, "__name__", type(f).__name__)]
    sys.path_hooks[:] = [h for h in sys.path_hooks if "Editable" not in getattr(h, "__name__", repr(h))]
    sys.path_importer_cache.clear()


def archive_revision(rev: str, into: Path) -> Path:
    """``ssr_cl`` and ``kernels`` of git revision ``rev`` under ``into`` (a ``--before`` side)."""
    import io
    import subprocess
    import tarfile

    try:
        data = subprocess.run(["git", "archive", "--format=tar", rev, "ssr_cl", "kernels"], cwd=ROOT,
                              check=True, capture_output=True).stdout
    except (OSError, subprocess.CalledProcessError) as e:
        raise SystemExit(f"bench: cannot archive revision {rev!r}: {e}") from None
    with tarfile.open(fileobj=io.BytesIO(data)) as tar:
        tar.extractall(into, filter="data")
    return into


def run_in_tree(script: Path, tree: Path, args: list[str], timeout: float) -> dict:
    """``script --worker OUT ARGS`` in a subprocess whose ``ssr_cl`` and ``kernels`` are those
    under ``tree`` (first on ``PYTHONPATH``, ahead of what the caller's ``PYTHONPATH`` holds,
    such as a folder of wheels; the script drops the editable finders); its JSON,
    checked to name the tree's ``ssr_cl`` and ``kernels`` (keys of the same names)."""
    import subprocess

    env = dict(os.environ)
    kept = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]  # where the deps may live
    env["PYTHONPATH"] = os.pathsep.join([str(tree), str(ROOT), *kept])
    with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as tmp:
        out = Path(tmp.name)
    try:
        proc = subprocess.run([sys.executable, str(Path(script).resolve()), "--worker", str(out), *args],
                              cwd=tree, env=env, capture_output=True, text=True, timeout=timeout)
        if proc.returncode != 0:
            raise SystemExit(f"bench: a run of {Path(script).stem} failed:\n{proc.stderr[-2000:]}")
        res = json.loads(out.read_text(encoding="utf-8"))
        for what in ("ssr_cl", "kernels"):  # both sides of a comparison run their own tree
            if not Path(res[what]).is_relative_to(Path(tree).resolve()):
                raise SystemExit(f"bench: the run of {tree} used {what} from {res[what]}")
        return res
    finally:
        out.unlink(missing_ok=True)


def event_ms(event) -> float:
    """Device time of a finished command (profiling end - start), in milliseconds."""
    return (event.profile.end - event.profile.start) * 1e-6


def profile_events(enqueue: Callable[[], Any], warmup: int = 2, repeats: int = 5) -> Timing:
    """Median of ``repeats`` runs of ``enqueue()`` (which returns a ``cl.Event``, or a list of
    them in order: a pass of several kernels, whose time is their sum) after ``warmup`` untimed
    ones. Each run is waited for before the next is enqueued, so the samples do not overlap; the
    queue must have profiling enabled."""
    def run():
        out = enqueue()
        events = list(out) if isinstance(out, (list, tuple)) else [out]
        events[-1].wait()
        return events

    for _ in range(max(0, warmup)):
        run()
    samples = []
    n = max(1, repeats)
    cpu0 = _process_cpu_s()
    for _ in range(n):
        samples.append(sum(event_ms(ev) for ev in run()))
    cpu = (_process_cpu_s() - cpu0) * 1e3 / n
    return Timing(samples, warmup, "opencl-profiling", cpu)


def time_wall(fn: Callable[[], Any], warmup: int = 1, repeats: int = 5) -> tuple[Timing, Any]:
    """Median wall-clock time of ``fn()``; returns the timing and the last result."""
    result = None
    for _ in range(max(0, warmup)):
        result = fn()
    samples = []
    n = max(1, repeats)
    cpu0 = _process_cpu_s()
    for _ in range(n):
        t0 = time.perf_counter()
        result = fn()
        samples.append((time.perf_counter() - t0) * 1e3)
    cpu = (_process_cpu_s() - cpu0) * 1e3 / n
    return Timing(samples, warmup, "wall-clock", cpu), result


def _process_cpu_s() -> float:
    import resource

    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def pocl_version(platform_version: str) -> str | None:
    """``"OpenCL 3.0 PoCL 3.1+debian  Linux, ..."`` -> ``"3.1+debian"``; None for no PoCL."""
    m = re.search(r"PoCL\s+(\S+)", platform_version or "")
    return m.group(1) if m else None


def _pocl_origin(version: str | None) -> str | None:
    if version is None:
        return None
    if "debian" in version or "ubuntu" in version:
        return "distribution package (pocl-opencl-icd)"
    return "PyPI (pocl-binary-distribution)"


def device_info(device) -> dict:
    """What ran a benchmark: an ``ssr_cl.devices.Device`` (or a bare ``cl.Device``)."""
    cl_dev = getattr(getattr(device, "info", None), "cl_device", None) or device
    plat = cl_dev.platform
    pver = plat.version.strip()
    pv = pocl_version(pver)
    info = {
        "index": getattr(getattr(device, "info", None), "index", None),
        "name": cl_dev.name.strip(),
        "type": _device_type(cl_dev),
        "compute_units": int(cl_dev.max_compute_units),
        "device_version": cl_dev.version.strip(),
        "driver_version": cl_dev.driver_version.strip(),
        "platform_name": plat.name.strip(),
        "platform_version": pver,
        "platform_vendor": plat.vendor.strip(),
        "pocl_version": pv,
        "pocl_origin": _pocl_origin(pv),
        "preferred_vector_width_float": int(cl_dev.preferred_vector_width_float),
        "native_vector_width_float": int(cl_dev.native_vector_width_float),
    }
    if pv is not None:
        info["pocl_env"] = {k: v for k, v in os.environ.items() if k.startswith("POCL_")}
    return info


def _device_type(cl_dev) -> str:
    import pyopencl as cl

    t = int(cl_dev.type)
    for name in ("GPU", "CPU", "ACCELERATOR"):
        if t & getattr(cl.device_type, name):
            return name.lower()
    return "other"


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "?"


def _version(mod: str) -> str | None:
    try:
        from importlib.metadata import version

        return version(mod)
    except Exception:
        return None


def host_info() -> dict:
    """The machine and the packages: noisy shared hosts make the load average worth keeping."""
    try:
        load = list(os.getloadavg())
    except OSError:
        load = None
    return {
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "hostname": platform.node(),
        "os": platform.platform(),
        "cpu": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "load_average": load,
        "python": sys.version.split()[0],
        "packages": {p: _version(p) for p in (
            "numpy", "pyopencl", "pocl-binary-distribution", "trimesh", "embreex")},
        "icd_env": {k: v for k, v in os.environ.items() if k.startswith("OCL_ICD")},
    }


def pick_device(spec: str | None, infos=None):
    """The ``DeviceInfo`` of a ``--device`` SPEC (``P:D``, a name substring, ``cpu``...), or the
    first device listed that can build kernels (``ssr_cl.devices.build_problem``) when ``spec``
    is None."""
    from ssr_cl.devices import list_devices, resolve_spec
    from ssr_cl.errors import DeviceError

    infos = list_devices() if infos is None else infos
    if spec is not None:
        return resolve_spec(spec, infos, "--device")
    try:
        from ssr_cl.devices import buildable
    except ImportError:  # an older revision's ssr_cl (bench.frame_budget --before): no probe
        return infos[0]
    usable, problems = buildable(infos)
    if not usable:
        raise DeviceError(f"no OpenCL device here can build kernels: {problems}")
    return usable[0]


def open_device(spec: str | None):
    """An opened ``ssr_cl.devices.Device`` for :func:`pick_device`'s choice."""
    from ssr_cl.devices import Device

    return Device.open(pick_device(spec))


def all_device_specs() -> list[str]:
    """``P:D`` of every device listed that can build kernels (``--device all``)."""
    from ssr_cl.devices import buildable, list_devices

    return [d.index for d in buildable(list_devices())[0]]


def _fmt(v) -> str:
    if isinstance(v, float):
        if v != v:
            return "-"
        return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"
    return "-" if v is None else str(v)


def print_table(rows: Sequence[dict], columns: Iterable[str], file=None) -> None:
    """A plain-text table of ``rows`` (dicts) with the given column keys."""
    cols = list(columns)
    cells = [[_fmt(r.get(c)) for c in cols] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) if cells else len(c)
              for i, c in enumerate(cols)]
    out = file or sys.stdout
    print("  ".join(c.ljust(w) for c, w in zip(cols, widths)), file=out)
    print("  ".join("-" * w for w in widths), file=out)
    for row in cells:
        print("  ".join(v.ljust(w) for v, w in zip(row, widths)), file=out)


def write_json(path: str | os.PathLike, data: Any) -> Path:
    """Write ``data`` as indented JSON atomically (temporary file in the same folder, rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(data, f, indent=2, default=_json_default)
            f.write("\n")
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


def _json_default(o):
    try:
        import numpy as np

        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:
        pass
    if isinstance(o, Path):
        return str(o)
    if isinstance(o, Timing):
        return o.as_dict()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
