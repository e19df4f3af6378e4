"""Loading and building the OpenCL programs of ``kernels/``.

(The module is not called ``kernels`` because ``ssr_cl.kernels`` is the package of sources.)

The ``.cl`` and ``.h`` files ship inside the installed package as ``ssr_cl.kernels`` (setup.cfg
maps the top-level ``kernels/`` there) and are found through ``importlib.resources``, so a wheel
install finds them too. Programs are built with ``-I`` pointing at that folder (``#include
"common.h"``) and with sorted ``-D`` options; a ``ProgramCache`` belongs to one context and
builds each (file, options) pair once. When ``ssr_cl`` is imported from a source tree (a
checkout, an editable install, ``python -m bench.run`` from the repository root, another
revision's tree first on ``PYTHONPATH``), that tree's own top-level ``kernels/`` is used, so
the Python and the kernels always come from the same revision.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import sys
import tempfile
import threading
import time
import warnings
from importlib import resources
from pathlib import Path
from typing import Mapping

import numpy as np
import pyopencl as cl

from ssr_cl.errors import KernelBuildError

KERNEL_PACKAGE = "ssr_cl.kernels"


def _kernel_files_root():
    """The kernel sources that belong to this ``ssr_cl``: the ``kernels/`` beside the package
    when it was imported from a source tree (a checkout, an editable install, a ``git archive``
    of a revision on ``PYTHONPATH``), else the installed ``ssr_cl.kernels`` (a wheel).

    The tree's own folder comes first: an editable install maps ``ssr_cl.kernels`` to *its*
    checkout, so a second tree on ``PYTHONPATH`` (``bench.frame_budget --before``) would
    otherwise run its Python against the installed checkout's kernels."""
    beside = Path(__file__).resolve().parent.parent / "kernels"
    if (beside / "common.h").is_file():
        return beside
    return resources.files(KERNEL_PACKAGE)


def kernel_dir() -> Path:
    """The folder holding the kernel sources."""
    return Path(str(_kernel_files_root()))


def kernel_source(name: str) -> str:
    """Source text of ``kernels/<name>.cl``."""
    return (_kernel_files_root() / f"{name}.cl").read_text(encoding="utf-8")


def kernel_files() -> list[str]:
    """Names of every ``.cl`` and ``.h`` file shipped with the package."""
    return sorted(
        p.name for p in _kernel_files_root().iterdir() if p.name.endswith((".cl", ".h"))
    )


def quick_scalar_args(kernel: cl.Kernel) -> cl.Kernel:
    """``kernel`` whose ``set_args`` hands numpy scalars (``np.int32(n)``...) straight to
    ``clSetKernelArg`` as their bytes, and sets only the arguments that changed since its last
    call. pyopencl's generic ``set_arg`` first tries each one as a memory object, SVM pointer,
    local memory and sampler and only then takes its buffer, the same bytes, at about 8 us a
    scalar (pyopencl 2026.1; 0.1 us this way): 50 us a pyramid level's launch, a millisecond a
    frame. An OpenCL kernel keeps its arguments from one launch to the next (a launch takes
    them as they are when it is enqueued), and a frame sets the same buffers again and again: a
    hybrid frame made 131 ``clSetKernelArg`` calls, 1 of which changed a value (mirror_floor
    320x180, lag 1, both roles on one device). An argument is
    the same when it is the same object (buffers, local memory), or a numpy scalar of the same
    type and bytes. ``kernel.set_arg`` forgets the argument it sets, so that a later
    ``set_args`` sets it again. Kept as it is where pyopencl has no ``_set_arg_buf``."""
    set_buf = getattr(kernel, "_set_arg_buf", None)
    if set_buf is None:
        return kernel
    set_arg, count, generic = kernel.set_arg, kernel.num_args, np.generic
    unset = object()
    last: list = [unset] * count  # what each argument was last set to: an object, or (type, bytes)

    def set_args(*args):
        if len(args) != count:
            raise TypeError(f"{kernel.function_name}: {len(args)} arguments given, the kernel takes {count}")
        for index, arg in enumerate(args):
            if isinstance(arg, generic):
                value = (type(arg), arg.tobytes())
                if last[index] != value:
                    set_buf(index, arg)
                    last[index] = value
            elif arg is not last[index]:
                set_arg(index, arg)
                last[index] = arg

    def set_one(index, arg):
        last[index] = unset
        set_arg(index, arg)

    kernel.set_args = set_args
    kernel.set_arg = set_one
    return kernel


def define_options(defines: Mapping[str, object] | None) -> tuple[str, ...]:
    """``{"HAS_SHADOWS": 1}`` -> ``("-DHAS_SHADOWS=1",)``, sorted so equal sets give equal keys."""
    if not defines:
        return ()
    return tuple(sorted(f"-D{k}={int(v) if isinstance(v, bool) else v}" for k, v in defines.items()))


class ProgramCache:
    """The built programs of one OpenCL context, keyed by (file stem, build options)."""

    def __init__(self, context: cl.Context, fail_builds: bool = False, extra_options: tuple[str, ...] = ()):
        """``extra_options``: added to every build of this cache (tests/oclgrind_run.py builds
        with ``-cl-opt-disable`` so that Oclgrind's uninitialised-value check sees every read)."""
        self.context = context
        self.extra_options = tuple(extra_options)
        self.build_seconds: dict[tuple[str, tuple[str, ...]], float] = {}
        self._programs: dict[tuple[str, tuple[str, ...]], cl.Program] = {}
        self._kernels: dict[tuple[str, str, tuple[str, ...]], cl.Kernel] = {}
        self._fail_builds = fail_builds  # fault injection for tests of the fallback path

    def program(self, name: str, defines: Mapping[str, object] | None = None) -> cl.Program:
        options = define_options(defines)
        key = (name, options)
        if key not in self._programs:
            self._programs[key] = self._build(name, options)
        return self._programs[key]

    def kernel(self, name: str, kernel_name: str | None = None, defines=None) -> cl.Kernel:
        """The ``cl.Kernel`` object of one program, made once. A kernel holds its arguments,
        so one cache must serve one thread (each device has its own)."""
        key = (name, kernel_name or name, define_options(defines))
        if key not in self._kernels:
            self._kernels[key] = quick_scalar_args(cl.Kernel(self.program(name, defines), kernel_name or name))
        return self._kernels[key]

    def _build(self, name: str, options: tuple[str, ...]) -> cl.Program:
        source = kernel_source(name)
        if self._fail_builds:
            source = "#error injected build failure\n" + source
        flags = [*options, *self.extra_options, "-I", str(kernel_dir())]
        start = time.perf_counter()
        try:
            with warnings.catch_warnings(), _compiler_stderr() as printed:
                warnings.simplefilter("ignore", cl.CompilerWarning)
                program = cl.Program(self.context, source).build(options=flags)
        except cl.RuntimeError as error:
            text = str(error) + (f"\n\ncompiler stderr:\n{printed[0]}" if printed and printed[0] else "")
            log = _write_build_log(name, options, self.context, text)
            raise KernelBuildError(
                f"kernels/{name}.cl failed to build on {_device_names(self.context)}; build log: {log}"
            ) from None
        self.build_seconds[(name, options)] = time.perf_counter() - start
        return program


_STDERR_LOCK = threading.Lock()


@contextlib.contextmanager
def _compiler_stderr():
    """Keep what the OpenCL compiler prints on file descriptor 2 (PoCL's clang writes "1 error
    generated." there itself) out of the terminal: yields a list that holds the text afterwards
    (the build log keeps it). One build at a time redirects; a concurrent one runs unredirected
    rather than waiting."""
    printed: list[str] = []
    if not _STDERR_LOCK.acquire(blocking=False):
        yield printed
        return
    try:
        try:
            sys.stderr.flush()
            saved = os.dup(2)
        except (OSError, ValueError):
            yield printed
            return
        with tempfile.TemporaryFile() as sink:
            os.dup2(sink.fileno(), 2)
            try:
                yield printed
            finally:
                os.dup2(saved, 2)
                os.close(saved)
                sink.seek(0)
                printed.append(sink.read().decode("utf-8", "replace").strip())
    finally:
        _STDERR_LOCK.release()


def _device_names(context: cl.Context) -> str:
    return ", ".join(d.name.strip() for d in context.devices)


def _write_build_log(name: str, options: tuple[str, ...], context: cl.Context, text: str) -> Path:
    digest = hashlib.sha1(" ".join(options).encode()).hexdigest()[:8]
    path = Path(tempfile.gettempdir()) / f"ssr-cl-build-{name}-{digest}.log"
    path.write_text(
        f"kernels/{name}.cl options={' '.join(options)} devices={_device_names(context)}\n\n{text}\n",
        encoding="utf-8",
    )
    return path
