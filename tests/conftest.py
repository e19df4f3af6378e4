"""Shared fixtures: one OpenCL device per test, parametrised over the devices found
(as pyopencl's ``ctx_factory`` does), and small helpers to run a pass on numpy inputs."""

from __future__ import annotations

import os

import pytest

from ssr_cl import devices as devmod


def _device_infos():
    try:
        return devmod.list_devices()
    except Exception:  # no OpenCL at all: device tests are skipped, the others run
        return []


_INFOS = _device_infos() if os.environ.get("SSR_CL_TEST_NO_DEVICES") != "1" else []


@pytest.fixture(params=_INFOS or [None], ids=[i.label for i in _INFOS] or ["no-device"])
def device(request):
    """An ssr_cl Device (own context, profiling queue) on each OpenCL device found."""
    if request.param is None:
        pytest.skip("no OpenCL device")
    return devmod.Device.open(request.param)
