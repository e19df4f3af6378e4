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
``OCLGRIND_UNINITIALIZED=1`` (Oclgrind picks plugins per context from the environment).
Oclgrind 21.10's plugin itself crashes (SIGSEGV in ``Uninitialized::instructionExecuted``) on
kernels with float4/float8 arithmetic, even a one-line ``(float4)(i) + (float4)(0,1,2,3)``:
gbuffer, reference and ssr_linear8 today. Such a crash with no report before it is an xfail
that names the reason; a report is a failure.

Skipped when ``oclgrind`` is not installed, unless ``SSR_CL_REQUIRE_OCLGRIND=1`` (.ci/run sets
it once the package is in), which makes a missing Oclgrind a failure.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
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

UNINIT_TARGETS = ("gbuffer", "lighting", "pack", "compact", "hiz", "merge", "reference", "ssr_linear8",
                  "ssr_linear", "ssr_dda", "ssr_hiz")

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


def _crashed(result) -> bool:
    return result.returncode in (-signal.SIGSEGV, 128 + signal.SIGSEGV, -signal.SIGABRT,
                                 128 + signal.SIGABRT)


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
    if _crashed(r) and f"{target} with the uninitialized-value plugin on" in r.stdout:
        pytest.xfail(f"Oclgrind's uninitialized-value plugin crashed on {target} (Oclgrind 21.10 "
                     "crashes on float4/float8 arithmetic); its outputs are poison-checked instead")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert r.stdout.rstrip().endswith("oclgrind_run: ok"), r.stdout[-2000:]
