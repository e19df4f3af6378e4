"""Schedules: how the frames of a sequence run on the devices.

- ``single``: every pass on the main device, frame after frame.
- ``hybrid``: the SSR pass on the second device, its inputs and result crossing through Shared
  Data (``ssr_cl.transfer``); ``lag 0`` waits for the reflection of the same frame, ``lag 1``
  merges frame N with the reflection of frame N-1, as in the paper.
"""

from __future__ import annotations

from ssr_cl.devices import Device
from ssr_cl.errors import UsageError
from ssr_cl.render import SingleDeviceRenderer


class SingleSchedule:
    def __init__(self, scene, settings, roles):
        self.scene = scene
        self.device = Device.open(roles.main)
        self.renderer = SingleDeviceRenderer(self.device, scene, settings)

    def frames(self, n: int):
        for index in range(n):
            yield index, self.renderer.render(self.scene.camera_at(index, n))

    def write_trace(self, path) -> None:
        raise UsageError("--trace needs --mode hybrid")


def make_renderer(scene, settings, roles):
    if settings.mode == "single":
        return SingleSchedule(scene, settings, roles)
    raise UsageError(f"--mode {settings.mode} is not available yet")
