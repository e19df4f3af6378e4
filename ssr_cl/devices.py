"""OpenCL device discovery, ``--main-device``/``--ssr-device`` SPEC parsing and role choice.

Importing this module makes no OpenCL call and keeps no device state: pyopencl is imported
lazily, and every function takes the device list it works on. The one piece of module state is
a flag that records that :func:`list_devices` asked the ICD loader for platforms, so that
:func:`configure_cpu_split` can tell when it comes too late.

SPEC (the value of ``--main-device`` and ``--ssr-device``), resolved by :func:`resolve_spec`:

* ``P:D``  platform and device indices, as in ``PYOPENCL_CTX`` and ``ssr-cl devices``;
* ``P``    a platform index, if that platform has exactly one device;
* ``gpu``, ``cpu``, ``accelerator``, ``igpu`` (a GPU with host-unified memory),
  ``dgpu`` (a GPU without it): a kind. When several devices are of that kind the strongest
  (see :func:`strength`) is taken; this is not an error;
* anything else: a case-insensitive substring of the device name or of the platform name.
  It must match exactly one device: PoCL's two ``pthread`` devices have identical names, so an
  ambiguous substring is an error that lists the devices and asks for ``P:D``.

Roles (:func:`choose_roles`): the *main* device renders the G-buffer and the lighting, the *ssr*
device runs the SSR ray march. See :func:`choose_roles` for the heuristic.
"""

from __future__ import annotations

import os
import re
import warnings
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, MutableMapping, Sequence

from ssr_cl.errors import DeviceError

__all__ = [
    "DeviceInfo",
    "Roles",
    "Device",
    "KINDS",
    "CpuSplitWarning",
    "list_devices",
    "resolve_spec",
    "strength",
    "choose_roles",
    "configure_cpu_split",
    "cpu_split_active",
    "describe_devices",
    "devices_as_json",
]

#: The kind words a SPEC may be (besides indices and name substrings).
KINDS = ("gpu", "cpu", "accelerator", "igpu", "dgpu")

#: The ``POCL_DEVICES`` value of ``--cpu-split`` (``basic`` runs on the enqueuing thread,
#: ``pthread`` on its own worker thread: two cores really work side by side).
CPU_SPLIT_DEVICES = "basic pthread"

_PIP_HINT = "install a driver for your GPU, or `pip install pocl-binary-distribution` for a CPU device"

# Set once list_devices() has asked the ICD loader for platforms: from then on PoCL (if it is
# installed) has read POCL_DEVICES and changing it has no effect.
_platforms_queried = False


class CpuSplitWarning(UserWarning):
    """``--cpu-split`` found ``POCL_DEVICES`` already set by the user and left it alone."""


# --------------------------------------------------------------------------------------------
# Device descriptions


@dataclass(frozen=True)
class DeviceInfo:
    """What ``ssr-cl devices`` shows about one OpenCL device, plus its pyopencl handle.

    ``index`` is ``"P:D"`` (platform index, device index within it) as in ``PYOPENCL_CTX``.
    ``type`` is ``'gpu'``, ``'cpu'``, ``'accelerator'``, ``'custom'`` or ``'other'``.
    ``host_unified_memory`` is the integrated-GPU hint (CPU devices report it too).
    Tests build fakes with ``cl_device=None``.
    """

    index: str
    platform_index: int
    platform_name: str
    name: str
    type: str
    compute_units: int = 1
    global_mem: int = 0
    max_alloc: int = 0
    host_unified_memory: bool = False
    opencl_version: str = ""
    max_clock_mhz: int = 0
    driver_version: str = ""
    platform_version: str = ""  # CL_PLATFORM_VERSION, e.g. "OpenCL 3.0 PoCL 3.0-rc2  Linux, ..."
    cl_device: Any = field(default=None, compare=False, repr=False)

    @property
    def device_index(self) -> int:
        return int(self.index.split(":")[1])

    @property
    def is_gpu(self) -> bool:
        return self.type == "gpu"

    @property
    def is_igpu(self) -> bool:
        """A GPU that shares memory with the host (an integrated GPU)."""
        return self.type == "gpu" and self.host_unified_memory

    @property
    def is_dgpu(self) -> bool:
        """A GPU with memory of its own (a discrete GPU)."""
        return self.type == "gpu" and not self.host_unified_memory

    @property
    def kind(self) -> str:
        """``'dgpu'``, ``'igpu'``, or the type for anything that is not a GPU."""
        if self.type == "gpu":
            return "igpu" if self.host_unified_memory else "dgpu"
        return self.type

    @property
    def is_pocl(self) -> bool:
        p = self.platform_name.lower()
        return "portable computing language" in p or "pocl" in p

    @property
    def pocl_driver(self) -> str | None:
        """``'basic'`` or ``'pthread'`` for those PoCL CPU devices (their names start so)."""
        if not self.is_pocl:
            return None
        for driver in ("basic", "pthread"):
            if self.name.lower().startswith(driver + "-"):
                return driver
        return None

    @property
    def label(self) -> str:
        """``"0:1 pthread-AMD EPYC"``: the index and the name, as error messages list devices."""
        return f"{self.index} {self.name}"


_TIER = {"dgpu": 4, "igpu": 3, "accelerator": 2, "cpu": 1}


def strength(info: DeviceInfo) -> tuple[int, int]:
    """Sort key of a device's expected speed: discrete GPU > integrated GPU > accelerator >
    CPU > anything else, then compute units x clock (MHz). Ties go to the first listed."""
    return (_TIER.get(info.kind, 0), max(info.compute_units, 1) * max(info.max_clock_mhz, 1))


def _strongest(candidates: Iterable[DeviceInfo]) -> DeviceInfo | None:
    best = None
    for d in candidates:  # first of equals wins: max() semantics, but explicit
        if best is None or strength(d) > strength(best):
            best = d
    return best


# --------------------------------------------------------------------------------------------
# Discovery


def _import_cl():
    try:
        import pyopencl as cl
    except ImportError as e:  # pragma: no cover - pyopencl is a dependency
        raise DeviceError(f"pyopencl is not installed ({e}); `pip install pyopencl`") from e
    return cl


def _type_name(cl, t: int) -> str:
    # Test single bits: pyopencl's to_string() turns a plain CPU (2) into "ALL | CPU".
    dt = cl.device_type
    if t & dt.GPU:
        return "gpu"
    if t & dt.ACCELERATOR:
        return "accelerator"
    if t & dt.CPU:
        return "cpu"
    if t & getattr(dt, "CUSTOM", 1 << 4):
        return "custom"
    return "other"


def _get(obj, attr: str, default):
    try:
        return getattr(obj, attr)
    except Exception:  # a driver may refuse a deprecated query (host_unified_memory in 3.0)
        return default


def list_devices() -> list[DeviceInfo]:
    """Every device of every OpenCL platform, in ``P:D`` order.

    A platform that fails to list its devices is skipped. No platform or no device at all is a
    :class:`DeviceError` that says how to get one (``pip install pocl-binary-distribution``).
    """
    global _platforms_queried
    cl = _import_cl()
    if not _platforms_queried:
        from ssr_cl.pocl_cache import ensure_room

        ensure_room()  # PoCL reads POCL_CACHE_DIR as it loads, below
    _platforms_queried = True
    try:
        platforms = cl.get_platforms()
    except cl.Error as e:
        raise DeviceError(f"no OpenCL platform found ({e}); {_PIP_HINT}") from e
    out: list[DeviceInfo] = []
    for p_i, platform in enumerate(platforms):
        try:
            devices = platform.get_devices()
            pname = platform.name.strip()
            pversion = str(_get(platform, "version", "")).strip()
        except cl.Error:
            continue
        for d_i, dev in enumerate(devices):
            out.append(
                DeviceInfo(
                    index=f"{p_i}:{d_i}",
                    platform_index=p_i,
                    platform_name=pname,
                    name=str(_get(dev, "name", "?")).strip(),
                    type=_type_name(cl, int(_get(dev, "type", 0))),
                    compute_units=int(_get(dev, "max_compute_units", 1)),
                    global_mem=int(_get(dev, "global_mem_size", 0)),
                    max_alloc=int(_get(dev, "max_mem_alloc_size", 0)),
                    host_unified_memory=bool(_get(dev, "host_unified_memory", False)),
                    opencl_version=str(_get(dev, "version", "")).strip(),
                    max_clock_mhz=int(_get(dev, "max_clock_frequency", 0)),
                    driver_version=str(_get(dev, "driver_version", "")).strip(),
                    platform_version=pversion,
                    cl_device=dev,
                )
            )
    if not out:
        raise DeviceError(f"no OpenCL device found on {len(platforms)} platform(s); {_PIP_HINT}")
    return out


# --------------------------------------------------------------------------------------------
# SPEC parsing

_KIND_WORDS = {
    "gpu": "GPU",
    "cpu": "CPU device",
    "accelerator": "accelerator",
    "igpu": "integrated GPU (GPU with host-unified memory)",
    "dgpu": "discrete GPU (GPU without host-unified memory)",
}


def build_problem(info: DeviceInfo) -> str | None:
    """Why ``info``'s OpenCL compiler cannot build a kernel here, in one line; None where it can
    (or where ``info`` is a test's stand-in with no device).

    Builds ``kernels/build_probe.cl`` (one line) in a context of its own. A driver can list a
    device whose compiler fails on every program: PyPI's PoCL 3.0-rc2 (LLVM 14) on a CPU its
    LLVM does not know (AMD Zen 5: "unknown target CPU 'generic'"). Such a device gets no role
    by auto choice, and naming it is a clear error (:func:`choose_roles`)."""
    if info.cl_device is None:
        return None
    cl = _import_cl()
    from ssr_cl.programs import kernel_source  # pyopencl only once a device is probed

    try:
        context = cl.Context([info.cl_device])
        cl.Program(context, kernel_source("build_probe")).build()
    except cl.Error as error:
        text = str(error)
        said = [ln.strip()[len("error:"):].strip() for ln in text.splitlines()
                if ln.strip().startswith("error:")]
        return said[0] if said else (text.strip().splitlines() or ["the build failed"])[0]
    return None


def buildable(devices: Sequence[DeviceInfo]) -> tuple[list[DeviceInfo], dict[str, str]]:
    """The devices whose compiler builds a kernel, and the others' problems by index."""
    problems = {d.index: why for d in devices if (why := build_problem(d)) is not None}
    return [d for d in devices if d.index not in problems], problems


def _build_hint(problems: Mapping[str, str], devices: Sequence[DeviceInfo]) -> str:
    """``problems`` as one sentence, with the way out for a PoCL too old for this CPU."""
    names = {d.index: d for d in devices}
    parts = []
    for k, why in problems.items():
        d = names[k]
        parts.append(f"{k} {d.name} ({short_platform_version(d.platform_version) or d.platform_name}): {why}")
    hint = "; ".join(parts)
    if any("unknown target CPU" in why for why in problems.values()):
        hint += (" (this PoCL's LLVM does not know this CPU: install a PoCL built on a newer "
                 "LLVM, such as Debian's or Ubuntu's `apt-get install pocl-opencl-icd`)")
    return hint


def _matches_kind(info: DeviceInfo, kind: str) -> bool:
    if kind in ("igpu", "dgpu"):
        return info.kind == kind
    return info.type == kind


def _listing(devices: Sequence[DeviceInfo]) -> str:
    return ", ".join(d.label for d in devices) if devices else "none"


def resolve_spec(spec: str, devices: Sequence[DeviceInfo], flag: str = "device") -> DeviceInfo:
    """The one device that SPEC names (grammar in the module docstring).

    ``flag`` names the option in error messages (``"--main-device"``). Nothing matched, or a
    name substring / platform index that fits more than one device, is a one-line
    :class:`DeviceError` listing the devices there are. A kind (``gpu``, ``cpu``,
    ``accelerator``, ``igpu``, ``dgpu``) that fits several devices picks the strongest.
    """
    raw = spec
    spec = (spec or "").strip()
    head = f"{flag} {raw!r}"
    devices = list(devices)
    if not devices:
        raise DeviceError(f"{head}: there are no OpenCL devices; {_PIP_HINT}")
    if not spec:
        raise DeviceError(f"{head}: empty device spec; devices: {_listing(devices)}")

    m = re.fullmatch(r"(\d+)\s*:\s*(\d+)", spec)
    if m:
        want = f"{int(m.group(1))}:{int(m.group(2))}"
        for d in devices:
            if d.index == want:
                return d
        raise DeviceError(f"{head}: no device {want}; devices: {_listing(devices)}")

    if re.fullmatch(r"\d+", spec):
        p = int(spec)
        found = [d for d in devices if d.platform_index == p]
        if len(found) == 1:
            return found[0]
        if not found:
            raise DeviceError(f"{head}: no platform {p}; devices: {_listing(devices)}")
        raise DeviceError(
            f"{head}: platform {p} has {len(found)} devices ({_listing(found)}); use P:D"
        )

    low = spec.lower()
    if low in KINDS:
        found = [d for d in devices if _matches_kind(d, low)]
        if not found:
            raise DeviceError(f"{head}: no {_KIND_WORDS[low]}; devices: {_listing(devices)}")
        return _strongest(found)

    found = [d for d in devices if low in d.name.lower() or low in d.platform_name.lower()]
    if len(found) == 1:
        return found[0]
    if not found:
        raise DeviceError(
            f"{head}: matches no device ({_listing(devices)}); "
            f"use P:D, a name substring, or one of {', '.join(KINDS)}"
        )
    raise DeviceError(f"{head}: matches {len(found)} devices ({_listing(found)}); use P:D")


# --------------------------------------------------------------------------------------------
# Roles


@dataclass(frozen=True)
class Roles:
    """Which device renders (``main``) and which reflects (``ssr``), and why."""

    main: DeviceInfo
    ssr: DeviceInfo
    reason: str
    placed: Mapping[str, DeviceInfo] = field(default_factory=dict)  # --place device key -> device

    def device_of(self, key: str) -> DeviceInfo:
        """The device of a placement key: ``main``, ``ssr`` or a ``--place`` key."""
        if key == "main":
            return self.main
        if key == "ssr":
            return self.ssr
        return self.placed[key]

    def with_placed(self, placed: Mapping[str, DeviceInfo]) -> "Roles":
        return Roles(self.main, self.ssr, self.reason, dict(placed))

    @property
    def same_device(self) -> bool:
        """Both roles on one device: then it gets two contexts, still copied between."""
        return self.main.index == self.ssr.index

    def role_of(self, info: DeviceInfo) -> str:
        """``'main'``, ``'ssr'``, ``'main+ssr'`` or ``'-'``."""
        m, s = info.index == self.main.index, info.index == self.ssr.index
        return "main+ssr" if m and s else "main" if m else "ssr" if s else "-"


def resolve_placement(place: Mapping[str, str], devices: Sequence[DeviceInfo], roles: Roles,
                      hybrid: bool = False) -> tuple[tuple[tuple[str, str], ...], Roles]:
    """``--place`` SPECs (pass -> SPEC) resolved to device keys: ``main`` for the main device,
    ``ssr`` for the SSR device of a hybrid run, else after the device's ``P:D`` index. Returns the
    (pass, key) pairs and ``roles`` with the placed devices added. ``P:D`` is keyed ``pPdD``
    (``p0d2``): EXR attribute names use ``:`` as their separator."""
    keys, placed = [], {}
    for name, spec in place.items():
        info = resolve_spec(spec, devices, f"--place {name}")
        if (why := build_problem(info)) is not None:
            raise DeviceError(f"--place {name}={spec}: {_build_hint({info.index: why}, devices)}")
        if info.index == roles.main.index:
            key = "main"
        elif hybrid and info.index == roles.ssr.index:
            key = "ssr"
        else:
            key = "p{}d{}".format(*info.index.split(":"))  # no ':' (EXR attribute paths use it)
            placed[key] = info
        keys.append((name, key))
    return tuple(keys), roles.with_placed(placed)


def _describe(d: DeviceInfo) -> str:
    words = {"dgpu": "discrete GPU", "igpu": "integrated GPU", "cpu": "CPU"}
    return f"{d.index} {d.name} ({words.get(d.kind, d.kind)})"


def _pick_ssr(devices: Sequence[DeviceInfo], main: DeviceInfo) -> tuple[DeviceInfo, str]:
    others = [d for d in devices if d.index != main.index]
    igpus = [d for d in others if d.is_igpu]
    if igpus:
        s = _strongest(igpus)
        return s, f"ssr {_describe(s)} is an integrated GPU, as in the paper's hybrid"
    if others:
        # A PoCL `basic` device deadlocks when its commands wait on a user event (the
        # cross-context fence), so it is the last choice for the SSR side.
        non_basic = [d for d in others if d.pocl_driver != "basic"]
        s = _strongest(non_basic or others)
        why = f"ssr {_describe(s)} is the strongest other device (no integrated GPU besides main)"
        if s.pocl_driver == "basic":
            why += "; note PoCL's basic device deadlocks when commands wait on user events"
        return s, why
    return main, "ssr runs on the main device too, in a second context (the only device)"


def choose_roles(
    devices: Sequence[DeviceInfo],
    main_spec: str | None = None,
    ssr_spec: str | None = None,
    problems: Mapping[str, str] | None = None,
) -> Roles:
    """Give the main and SSR roles to devices.

    Auto choice:

    * CPU split: on a machine with no GPU where PoCL lists both a ``basic-`` and a
      ``pthread-`` device (``--cpu-split``), main = ``basic`` (it runs on the enqueuing
      thread) and SSR = ``pthread`` (its own worker thread; only it may wait on user events).
    * Otherwise main = the strongest device (:func:`strength`: discrete GPU first), and SSR =
      the strongest integrated GPU other than main, else the strongest other device (a PoCL
      ``basic`` device last), else main itself (two contexts on one device).

    An explicit ``main_spec``/``ssr_spec`` (see :func:`resolve_spec`) fixes that role; the
    other one is then chosen as above among the remaining devices.

    Only devices whose compiler builds a kernel get a role. ``problems``: what
    :func:`buildable` already found for ``devices`` (index -> why), so that a caller that has
    probed them (``ssr-cl devices``, for its table) does not probe them again; None: probe here.
    """
    devices = list(devices)
    if not devices:
        raise DeviceError(f"no OpenCL device found; {_PIP_HINT}")
    main = resolve_spec(main_spec, devices, "--main-device") if main_spec is not None else None
    ssr = resolve_spec(ssr_spec, devices, "--ssr-device") if ssr_spec is not None else None

    def problem(d: DeviceInfo) -> str | None:
        return build_problem(d) if problems is None else problems.get(d.index)

    for flag, given in (("--main-device", main), ("--ssr-device", ssr)):
        if given is not None and (why := problem(given)) is not None:
            raise DeviceError(f"{flag} {given.index}: {_build_hint({given.index: why}, devices)}")
    if main is None or ssr is None:  # an auto choice: only among devices that build kernels
        listed = devices
        if problems is None:
            devices, problems = buildable(devices)
        else:
            devices = [d for d in devices if d.index not in problems]
        if not devices:
            raise DeviceError(f"no OpenCL device here can build kernels: {_build_hint(problems, listed)}")

    if main is not None and ssr is not None:
        reason = f"main {_describe(main)} and ssr {_describe(ssr)} as given on the command line"
        if main.index == ssr.index:
            reason += " (one device, two contexts)"
        return Roles(main, ssr, reason)

    if main is None and ssr is None:
        has_gpu = any(d.is_gpu for d in devices)
        basics = [d for d in devices if d.pocl_driver == "basic"]
        pthreads = [d for d in devices if d.pocl_driver == "pthread"]
        if basics and pthreads and not has_gpu:
            m, s = _strongest(basics), _strongest(pthreads)
            return Roles(
                m,
                s,
                f"CPU split: main {m.index} {m.name} is PoCL's basic device (runs on the "
                f"enqueuing thread), ssr {s.index} {s.name} is the pthread device (its own "
                f"worker thread), so the two really run side by side",
            )
        main = _strongest(devices)
        head = f"main {_describe(main)} is the strongest device"
        s, why = _pick_ssr(devices, main)
        return Roles(main, s, f"{head}; {why}")

    if main is not None:
        s, why = _pick_ssr(devices, main)
        return Roles(main, s, f"main {_describe(main)} as given; {why}")

    # Only --ssr-device given: main is the strongest of the others (the same one if alone).
    others = [d for d in devices if d.index != ssr.index]
    if not others:
        why = "main runs on it too, in a second context (the only device)"
        return Roles(ssr, ssr, f"ssr {_describe(ssr)} as given; {why}")
    m = _strongest(others)
    why = f"main {_describe(m)} is the strongest other device"
    return Roles(m, ssr, f"ssr {_describe(ssr)} as given; {why}")


# --------------------------------------------------------------------------------------------
# --cpu-split


def _pocl_loaded() -> bool:
    """Whether PoCL is already loaded into this process (then POCL_DEVICES is read)."""
    if _platforms_queried:
        return True
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as f:
            return any("libpocl" in line for line in f)
    except OSError:  # not Linux: only our own flag tells
        return False


def cpu_split_active(environ: MutableMapping[str, str] | None = None) -> bool:
    """Whether the environment asks PoCL for the ``basic pthread`` split."""
    env = os.environ if environ is None else environ
    return " ".join(env.get("POCL_DEVICES", "").split()) == CPU_SPLIT_DEVICES


def configure_cpu_split(environ: MutableMapping[str, str] = os.environ) -> None:
    """``--cpu-split``: make PoCL show a ``basic`` and a ``pthread`` device, one core each.

    Sets ``POCL_DEVICES="basic pthread"`` and ``POCL_MAX_PTHREAD_COUNT=1``. PoCL reads them
    when it loads, at the first ``cl.get_platforms()`` of the process, so this must run
    before any device is listed or opened: if PoCL is loaded already (and the variables are
    not already set to these values) it raises :class:`DeviceError`. If the user set
    ``POCL_DEVICES`` to something else, both variables are left as they are and a
    :class:`CpuSplitWarning` says so. Calling it twice is harmless.
    """
    current = environ.get("POCL_DEVICES")
    if current is not None and current.strip():
        if cpu_split_active(environ):
            if environ.get("POCL_MAX_PTHREAD_COUNT") != "1":
                warnings.warn(
                    "--cpu-split: POCL_DEVICES is already 'basic pthread' but "
                    f"POCL_MAX_PTHREAD_COUNT is {environ.get('POCL_MAX_PTHREAD_COUNT')!r}; "
                    "left as set",
                    CpuSplitWarning,
                    stacklevel=2,
                )
            return
        warnings.warn(
            f"--cpu-split: POCL_DEVICES is already set to {current!r}; left as set "
            "(unset it to get the basic+pthread split)",
            CpuSplitWarning,
            stacklevel=2,
        )
        return
    if environ is os.environ and _pocl_loaded():
        raise DeviceError(
            "--cpu-split must be set before any OpenCL device is opened "
            "(PoCL is loaded already and has read POCL_DEVICES)"
        )
    environ["POCL_DEVICES"] = CPU_SPLIT_DEVICES
    environ["POCL_MAX_PTHREAD_COUNT"] = "1"


# --------------------------------------------------------------------------------------------
# Opened devices


@dataclass
class Device:
    """One device with a context of its own and a profiling command queue.

    ``Device.open(info)`` makes a fresh context each call: two calls on one device give two
    contexts, which share nothing (the same model as two different devices).
    """

    info: DeviceInfo
    context: Any
    queue: Any

    @classmethod
    def open(cls, info: DeviceInfo) -> "Device":
        if info.cl_device is None:
            raise DeviceError(
                f"device {info.label} has no OpenCL handle (not from list_devices())"
            )
        cl = _import_cl()
        try:
            ctx = cl.Context([info.cl_device])
            queue = cl.CommandQueue(
                ctx, info.cl_device, properties=cl.command_queue_properties.PROFILING_ENABLE
            )
        except cl.Error as e:
            raise DeviceError(f"cannot open device {info.label}: {e}") from e
        return cls(info, ctx, queue)

    @property
    def name(self) -> str:
        return self.info.name

    def __repr__(self) -> str:
        ptr = getattr(self.context, "int_ptr", id(self.context))
        return f"<Device {self.info.index} {self.info.name!r} ({self.info.kind}) ctx=0x{ptr:x}>"


# --------------------------------------------------------------------------------------------
# `ssr-cl devices`


def _gib(n: int) -> str:
    return f"{n / 2**30:.1f}"


def short_platform_version(version: str) -> str:
    """The platform's own version out of CL_PLATFORM_VERSION, whose form is
    ``OpenCL <major.minor> <platform-specific>``: ``"OpenCL 3.0 PoCL 3.0-rc2  Linux, Release"``
    gives ``"PoCL 3.0-rc2"`` (the text up to the first comma or double space); a version with
    no platform-specific part gives the OpenCL version (``"OpenCL 1.2"``)."""
    text = " ".join(version.split())
    parts = version.strip().split(None, 2)
    if len(parts) < 3 or parts[0] != "OpenCL":
        return text
    rest = parts[2].split(",")[0].split("  ")[0].strip()
    return rest or f"OpenCL {parts[1]}"


def _platform_label(d: DeviceInfo) -> str:
    short = short_platform_version(d.platform_version) if d.platform_version else ""
    return f"{d.platform_name} ({short})" if short else d.platform_name


def describe_devices(devices: Sequence[DeviceInfo], roles: Roles | None,
                     problems: Mapping[str, str] | None = None) -> str:
    """The text of ``ssr-cl devices``: a table, then the auto roles and why; ``problems``
    (:func:`buildable`): the devices that cannot build kernels, and why."""
    problems = problems or {}
    header = ("index", "type", "CUs", "mem GiB", "unified", "platform", "name", "role")
    rows = [
        (
            d.index,
            d.type,
            str(d.compute_units),
            _gib(d.global_mem),
            "yes" if d.host_unified_memory else "no",
            _platform_label(d),
            d.name,
            "cannot build kernels" if d.index in problems else roles.role_of(d) if roles else "-",
        )
        for d in devices
    ]
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    right = {2, 3}  # numbers

    def fmt(r):
        cells = [
            c.rjust(w) if i in right else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths))
        ]
        return "  ".join(cells).rstrip()

    lines = [fmt(header), *(fmt(r) for r in rows)]
    if problems:
        lines.append("")
        lines.append(f"cannot build kernels: {_build_hint(problems, devices)}")
    if roles is not None:
        lines.append("")
        lines.append(f"auto roles: main {roles.main.index}, ssr {roles.ssr.index}: {roles.reason}")
    return "\n".join(lines)


def devices_as_json(devices: Sequence[DeviceInfo], roles: Roles | None,
                    problems: Mapping[str, str] | None = None) -> dict:
    """``ssr-cl devices --json``: the same facts as :func:`describe_devices`, JSON-ready."""
    problems = problems or {}
    return {
        "devices": [
            {
                "index": d.index,
                "platform_index": d.platform_index,
                "device_index": d.device_index,
                "platform": d.platform_name,
                "platform_version": d.platform_version,
                "name": d.name,
                "type": d.type,
                "kind": d.kind,
                "compute_units": d.compute_units,
                "max_clock_mhz": d.max_clock_mhz,
                "global_mem": d.global_mem,
                "global_mem_gib": round(d.global_mem / 2**30, 3),
                "max_alloc": d.max_alloc,
                "host_unified_memory": d.host_unified_memory,
                "opencl_version": d.opencl_version,
                "driver_version": d.driver_version,
                "role": roles.role_of(d) if roles else "-",
                "build_problem": problems.get(d.index),
            }
            for d in devices
        ],
        "roles": None
        if roles is None
        else {
            "main": roles.main.index,
            "ssr": roles.ssr.index,
            "same_device": roles.same_device,
            "reason": roles.reason,
        },
    }


class _CallableModule(type(os)):
    """This module is also the API's ``ssr_cl.devices()`` (README "Python API"): one name for
    both, so that ``from ssr_cl import devices`` keeps giving the module."""

    def __call__(self, cpu_split: bool = False) -> list[DeviceInfo]:
        """Every OpenCL device, as ``ssr-cl devices`` lists them; ``cpu_split`` as
        ``--cpu-split`` (before anything has touched OpenCL in this process)."""
        if cpu_split:
            configure_cpu_split()
        return list_devices()


import sys as _sys  # noqa: E402 - only for the line below

_sys.modules[__name__].__class__ = _CallableModule
