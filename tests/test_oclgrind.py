"""Kernel memory safety: every kernel under Oclgrind (Debian package ``oclgrind``).

``oclgrind`` runs a program with its OpenCL runtime preloaded (LD_PRELOAD), so pyopencl then
sees one platform, "Oclgrind", that simulates each kernel and reports on stderr every invalid
(out-of-bounds) read or write and, with ``--data-races``, every race. tests/oclgrind_run.py
renders a tiny scene at 9x7, 1x1, 3x5 and 17x2 through gbuffer (8 and 1 lanes), lighting
(shadows, 8 and 1 lanes, baked and tabled lights), pack, compact, merge, reference and the three SSR
kernels (3 parameter sets including the extremes, debug outputs on and off, on the frame's
packed G-buffer and on one with NaN/Inf planted in it); it also poisons every buffer before
each kernel and fails when any element is left unwritten, so no pass ever reads an
uninitialised image element.

The uninitialized-value plugin (``--uninitialized``) runs one kernel a process: the script
renders with it off, then runs the kernel alone in a second context with
``OCLGRIND_UNINITIALIZED=1`` (Oclgrind picks plugins per context from the environment), built
with ``oclgrind_run.UNINIT_OPTIONS``:

- ``-cl-opt-disable``: at the default build the optimiser folds an uninitialised read into a
  constant and the plugin sees nothing (issue 18: a read injected into pack.cl gave 0 reports
  at the default build, 126 at -cl-opt-disable). ``test_injected_uninitialized_reads_are_reported``
  keeps the check from going blind again: tests/oclgrind_inject.cl reads an unset private
  and an unset ``__local`` value on purpose, and both must be reported (at the default build
  they are not).
- ``-DSH_INLINE=inline``: at -cl-opt-disable, the force-inlined functions of shading.h
  (lighting, merge, reference) leave ``llvm.experimental.noalias.scope.decl`` in the IR,
  which Oclgrind 21.10 cannot run; plain ``inline`` computes the same values.

At that build every kernel runs under the plugin with 0 reports (Oclgrind 21.10's crash on
float4/float8 arithmetic at the default build, which made gbuffer, reference and ssr_linear8
xfails, does not happen there): gbuffer, lighting and merge in the three build-option variants
the memory check runs (8 and 1 lanes, shadows on and off, baked lights and a light table),
pack, compact, reference, and each SSR kernel with the three parameter sets, debug outputs on
and off. What the plugin does not see: only the 9x7 image (not 1x1, 3x5 and 17x2) and only
the frame's own packed G-buffer (not the one with NaN/Inf planted); those are covered by the
memory check and its poisoning of every output (no element left unwritten) only.

Skipped when ``oclgrind`` is not installed, unless ``SSR_CL_REQUIRE_OCLGRIND=1`` (.ci/run sets
it once the package is in), which makes a missing Oclgrind a failure.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
SCRIPT = HERE / "oclgrind_run.py"
OCLGRIND = shutil.which("oclgrind")

# What Oclgrind prints for an error of a kernel (and for a runtime API error with --check-api)
REPORT = re.compile(
    r"Invalid (read|write)|Uninitiali[sz]ed|data race|Oclgrind - |Kernel: |"
    r"out of bounds|Work-group divergence|Undefined behaviour",
    re.IGNORECASE,
)

UNINIT_TARGETS = ("gbuffer", "lighting", "pack", "compact", "hiz", "mips", "merge", "reference", "ssr_linear8",
                  "ssr_linear", "ssr_dda", "ssr_hiz", "ssr_hiz8", "ssr_hiz8x2")

pytestmark = pytest.mark.skipif(
    OCLGRIND is None and os.environ.get("SSR_CL_REQUIRE_OCLGRIND") != "1",
    reason="oclgrind is not installed (apt-get install oclgrind)",
)


def run_oclgrind(*args, timeout=300) -> subprocess.CompletedProcess:
    if OCLGRIND is None:
        pytest.fail("SSR_CL_REQUIRE_OCLGRIND=1 but oclgrind is not on PATH")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OCLGRIND_", "POCL_"))}
    env.pop("PYOPENCL_CTX", None)
    return subprocess.run([OCLGRIND, *args], capture_output=True, text=True, env=env,
                          timeout=timeout, cwd=HERE.parent)


def reports(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if REPORT.search(line)]


def test_every_kernel_has_no_invalid_access_or_race():
    r = run_oclgrind("--data-races", sys.executable, str(SCRIPT))
    found = reports(r.stderr)
    assert not found, "Oclgrind reported:\n" + r.stderr[-6000:]
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "oclgrind_run: device" in r.stdout and "Oclgrind" in r.stdout, r.stdout[:500]
    assert r.stdout.rstrip().endswith("oclgrind_run: ok"), r.stdout[-2000:]


@pytest.mark.parametrize("target", UNINIT_TARGETS)
def test_kernel_reads_no_uninitialized_value(target):
    r = run_oclgrind(sys.executable, str(SCRIPT), "--uninitialized", target)
    found = reports(r.stderr)
    assert not found, "Oclgrind reported:\n" + r.stderr[-6000:]
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert f"{target} with the uninitialized-value plugin on, built with -cl-opt-disable" in r.stdout, r.stdout
    assert r.stdout.rstrip().endswith("oclgrind_run: ok"), r.stdout[-2000:]


def _marked_line(marker: str) -> int:
    lines = (HERE / "oclgrind_inject.cl").read_text().splitlines()
    return next(i + 1 for i, line in enumerate(lines) if marker in line)


def test_injected_uninitialized_reads_are_reported():
    """The plugin, at the build the kernels are checked with, reports an unset private and an
    unset __local value (tests/oclgrind_inject.cl): 4 of the 8 items read ``v`` unset, all 8
    read ``tile[0]`` unset."""
    r = run_oclgrind(sys.executable, str(SCRIPT), "--uninitialized", "inject")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "inject with the uninitialized-value plugin on, built with -cl-opt-disable" in r.stdout, r.stdout
    at = re.findall(r"Uninitiali[sz]ed value .*\n(?:\t.*\n)*?\tAt line (\d+) ", r.stderr)
    private, local = _marked_line("INJECT_PRIVATE"), _marked_line("INJECT_LOCAL")
    assert at.count(str(private)) == 4, r.stderr[-4000:]
    assert at.count(str(local)) == 8, r.stderr[-4000:]
