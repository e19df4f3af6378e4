"""Every bundled scene renders, in single and hybrid mode, with no NaN or Inf in any channel
(depth is +inf exactly where nothing was hit, as the EXR contract says)."""

from pathlib import Path

import numpy as np
import pytest

from ssr_cl.devices import Roles
from ssr_cl.frames import frame_channels
from ssr_cl.pipeline import HybridSchedule, SingleSchedule
from ssr_cl.scene import load_scene
from ssr_cl.settings import RenderSettings

SCENES = sorted((Path(__file__).resolve().parent.parent / "scenes").glob("*.toml"))


@pytest.mark.parametrize("path", SCENES, ids=[p.stem for p in SCENES])
@pytest.mark.parametrize("mode", ["single", "hybrid"])
def test_bundled_scene_is_finite(device, path, mode):
    scene = load_scene(path).with_size(40, 24)
    roles = Roles(device.info, device.info, "test")
    settings = RenderSettings(mode=mode, reference=True)
    schedule = (SingleSchedule if mode == "single" else HybridSchedule)(scene, settings, roles)
    _, frame = next(schedule.frames(1))
    channels = frame_channels(frame)
    miss = channels["id"] < 0
    for name, plane in channels.items():
        if name == "Z":
            assert np.isposinf(plane[miss]).all() and np.isfinite(plane[~miss]).all()
        else:
            assert np.isfinite(plane).all(), f"{path.name}: {name}"
    assert (channels["ssr.A"] >= 0).all() and (channels["ssr.A"] <= 1).all()
    assert (channels["ref.A"] >= 0).all() and (channels["ref.A"] <= 1).all()
    assert (~miss).any(), "the camera sees the scene"
