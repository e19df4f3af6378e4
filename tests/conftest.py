"""Shared fixtures: one OpenCL device per test, parametrised over the devices found
(as pyopencl's ``ctx_factory`` does), and small helpers to run a pass on numpy inputs."""

from __future__ import annotations

import os
from types import SimpleNamespace

import pyopencl as cl
import pytest

from ssr_cl import devices as devmod
from ssr_cl.programs import ProgramCache


def _device_infos():
    """The devices kernel tests run on: every PoCL device found (a machine may carry PyPI's
    and Debian's builds), or those of ``SSR_CL_TEST_DEVICES`` (comma-separated SPECs) to test a
    GPU. Simulators such as Oclgrind are left out unless named: they are for the memory check."""
    try:
        found = devmod.list_devices()
    except Exception:  # no OpenCL at all: device tests are skipped, the others run
        return []
    specs = os.environ.get("SSR_CL_TEST_DEVICES", "").strip()
    if specs:
        return [devmod.resolve_spec(s.strip(), found, "SSR_CL_TEST_DEVICES") for s in specs.split(",")]
    usable, problems = devmod.buildable([d for d in found if d.is_pocl])
    _UNBUILDABLE.update(problems)  # said in the report's header and summary
    return usable


_UNBUILDABLE: dict[str, str] = {}  # PoCL devices left out: their compiler builds nothing here
_INFOS = _device_infos() if os.environ.get("SSR_CL_TEST_NO_DEVICES") != "1" else []


def _left_out() -> list[str]:
    return [f"left out (cannot build kernels): {k}: {why}" for k, why in _UNBUILDABLE.items()]


def pytest_report_header(config):
    return _left_out() or None


def pytest_terminal_summary(terminalreporter):
    for line in _left_out():  # also under -q, which prints no header
        terminalreporter.write_line(line)


@pytest.fixture(params=_INFOS or [None], ids=[i.label for i in _INFOS] or ["no-device"])
def device(request):
    """An ssr_cl Device (own context, profiling queue) on each OpenCL device found."""
    if request.param is None:
        pytest.skip("no OpenCL device")
    return devmod.Device.open(request.param)


@pytest.fixture(scope="module", params=_INFOS or [None], ids=[i.label for i in _INFOS] or ["no-device"])
def cl_env(request):
    """A context, a profiling queue and a program cache on each test device, shared by the
    tests of one module (kernel unit tests that feed passes from numpy arrays)."""
    if request.param is None:
        pytest.skip("no OpenCL device")
    context = cl.Context([request.param.cl_device])
    queue = cl.CommandQueue(context, properties=cl.command_queue_properties.PROFILING_ENABLE)
    return SimpleNamespace(device=request.param, context=context, queue=queue, programs=ProgramCache(context))
