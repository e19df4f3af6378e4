"""The schedule a render's settings ask for: single, hybrid, or balanced (``--adapt``,
``--mode auto``). Above ``pipeline`` and ``balanced``, so that neither imports the other."""

from __future__ import annotations

from ssr_cl.balanced import BalancedSchedule
from ssr_cl.executor import Fault
from ssr_cl.pipeline import HybridSchedule, SingleSchedule


def make_renderer(scene, settings, roles, bvh=None):
    """The schedule for ``settings.mode`` (and ``settings.adapt``)."""
    if settings.mode == "auto" or settings.adapt:
        return BalancedSchedule(scene, settings, roles, bvh, fault=Fault.from_env())
    if settings.mode == "single":
        return SingleSchedule(scene, settings, roles, bvh, fault=Fault.from_env())
    return HybridSchedule(scene, settings, roles, bvh, fault=Fault.from_env())
