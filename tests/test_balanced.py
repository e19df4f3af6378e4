"""Run-time balancing in the real pipeline: --adapt and --mode auto on a device.

The controller and the chooser themselves are tested on a simulated clock (test_adapt.py);
these tests check the schedule around them: settings really change the SSR that runs, a
switch to hybrid starts with a synchronous frame (no frame without its reflection), and a
switch away drains the second device.
"""

from pathlib import Path

import numpy as np
import pytest

from ssr_cl.mode_choice import ModeDecision
from ssr_cl.balanced import BalancedSchedule
from ssr_cl.devices import Roles
from ssr_cl.errors import UsageError
from ssr_cl.pipeline import SingleSchedule
from ssr_cl.scene import load_scene
from ssr_cl.settings import RenderSettings

SCENES = Path(__file__).resolve().parent.parent / "scenes"


def _roles(device):
    return Roles(device.info, device.info, "test")


class ScriptedChooser:
    """Stands in for mode_choice.ModeChooser: the modes of a script, one a frame."""

    def __init__(self, script):
        self.script = list(script)
        self.mode = self.script[0]
        self.seen = []

    def probe_due(self):
        return None

    def observe(self, times, params=None, probe=False):
        self.seen.append(times.mode)
        nxt = self.script[min(len(self.seen), len(self.script) - 1)]
        changed, self.mode = nxt != self.mode, nxt
        return ModeDecision(mode=nxt, changed=changed, reason=f"script: {nxt}")


def test_auto_switches_keep_every_frame_reflected(device):
    scene = load_scene(SCENES / "mirror_floor.toml").with_size(48, 27)
    n = 7
    script = ["single", "single", "hybrid", "hybrid", "hybrid", "single", "hybrid"]
    # lag 1 given: seven frames of the path move the view past the default lag's cut (CUT_SHIFT)
    schedule = BalancedSchedule(scene, RenderSettings(mode="auto", lag=1), _roles(device), log=lambda m: None)
    schedule.chooser = ScriptedChooser(script)
    frames = [f for _, f in schedule.frames(n)]
    modes = [f.extra["balance"]["mode"] for f in frames]
    lags = [f.extra["balance"]["lag"] for f in frames]
    assert modes == script
    # the first hybrid frame after single frames is synchronous; then pipelined
    assert lags == [0, 0, 0, 1, 1, 0, 0]
    single = [f for _, f in SingleSchedule(scene, RenderSettings(), _roles(device)).frames(n)]
    for k, frame in enumerate(frames):
        source = k - lags[k] if modes[k] == "hybrid" else k
        np.testing.assert_array_equal(frame.images["ssr"], single[source].images["ssr"], err_msg=f"frame {k}")
        assert frame.images["ssr"][3].max() > 0.5, "every frame has its reflection"


def test_adapt_changes_the_ssr_that_runs(device):
    scene = load_scene(SCENES / "mirror_floor.toml").with_size(48, 27)
    logs = []
    schedule = BalancedSchedule(scene, RenderSettings(mode="hybrid", adapt=True), _roles(device),
                                log=logs.append)
    ladder = schedule.controller.ladder
    frames = [f for _, f in schedule.frames(12)]
    for f in frames:
        rec = f.extra["balance"]
        assert any(rec["ssr_step_length"] == pytest.approx(r.step_length) and rec["ssr_max_steps"] == r.max_steps
                   for r in ladder), "the setting stays on the ladder"
    # the stages' SSR parameters follow the controller's choice
    assert schedule.hybrid.ssr_stage.ctx.settings.ssr == schedule.params
    assert all("adapt" in f.extra["balance"] for f in frames[1:])


def test_adapt_needs_two_devices(device):
    scene = load_scene(SCENES / "mirror_floor.toml").with_size(16, 9)
    with pytest.raises(UsageError, match="--mode hybrid or auto"):
        BalancedSchedule(scene, RenderSettings(mode="single", adapt=True), _roles(device))


def test_auto_says_how_it_starts_and_its_first_verdict(device):
    scene = load_scene(SCENES / "mirror_floor.toml").with_size(48, 27)
    logs = []
    schedule = BalancedSchedule(scene, RenderSettings(mode="auto"), _roles(device), log=logs.append)
    for _ in schedule.frames(10):
        pass
    assert logs[0].startswith("mode: auto starts in hybrid")
    verdicts = [m for m in logs[1:] if m.startswith("mode: frame ")]
    assert verdicts, logs
    assert any(word in verdicts[0] for word in ("stay", "switch to", "better than")), verdicts[0]
    assert "single" in verdicts[0] and "hybrid" in verdicts[0] and " ms" in verdicts[0]


def test_adapt_renders_a_cut_at_lag_0_at_the_default_lag(device):
    """--adapt's own frame loop takes the default lag's cut rule too (HybridSchedule.frames): a
    3-frame path moves the view past CUT_SHIFT each frame, a 60-frame one does not; an explicit
    lag 1 pipelines after the first hybrid frame whatever the camera does."""
    scene = load_scene(SCENES / "mirror_floor.toml").with_size(48, 27)

    def lags(n, take, lag=None):
        schedule = BalancedSchedule(scene, RenderSettings(mode="hybrid", adapt=True, lag=lag), _roles(device),
                                    log=lambda m: None)
        out = []
        for k, frame in schedule.frames(n):
            out.append(frame.extra["balance"]["lag"])
            if len(out) == take:
                break
        return out

    assert lags(3, 3) == [0, 0, 0]
    assert lags(60, 3) == [0, 1, 1]
    assert lags(3, 3, lag=1) == [0, 1, 1]
