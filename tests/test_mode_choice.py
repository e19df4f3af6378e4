"""ModeChooser (``--mode auto``) on a simulated clock: stage times are injected, no OpenCL.

The simulator (:class:`SimModes`) is the chooser's own frame-time model with known truths and
noise, plus what the chooser must learn rather than assume: the host overhead, and the
interference ``rho`` (main passes slower while the second device runs beside them, as two
CPU devices sharing cores are)."""

import math

import numpy as np
import pytest

from ssr_cl.adapt import CostModel, StageTimes
from ssr_cl.errors import UsageError
from ssr_cl.mode_choice import ModeChooser
from ssr_cl.passes.ssr import SsrParams

PIXELS = 120_000  # reflective pixels of the simulated frames (about mirror_floor at 640x360)


@pytest.fixture
def model():
    return CostModel.default()


class SimModes:
    """Main device: ``load`` ms of passes (x ``rho`` while SSR runs beside it in lag 1) + SSR in
    single; second device: SSR ``slow`` x slower; fixed copies; ``noise`` relative per frame."""

    def __init__(self, model, slow=1.2, noise=0.05, seed=2, reflects=True, host_ms=2.0, rho=1.0, ssr_ms=60.0,
                 pyramid_ms=None):
        self.model, self.slow, self.noise, self.reflects, self.host_ms = model, slow, noise, reflects, host_ms
        self.pyramid_ms = pyramid_ms  # the SSR pass's pyramids on the main device (x slow on the second)
        self.rho = rho
        self.rng = np.random.default_rng(seed)
        self.params = SsrParams(step_length=0.05, max_distance=5.0, max_steps=64)
        self.ssr_main = ssr_ms  # SSR on the main device; this machine's PoCL split: ~70 ms on both
        self.copies = dict(download_ms=5.0, upload_ms=5.0, download2_ms=1.0, upload2_ms=1.0, bridge_ms=0.5)

    def j(self, v):
        return v * max(0.2, 1 + self.noise * self.rng.standard_normal())

    def main_ms(self, mode, load, lag=1, overlap=None):
        """Main passes: x rho while the previous frame's SSR runs beside them (hybrid lag 1
        after a lag-1 frame; ``overlap`` None: steady state)."""
        overlap = (mode == "hybrid" and lag == 1) if overlap is None else overlap
        return load * self.rho if (overlap and self.reflects) else load

    def true_ms(self, mode, load, lag=1):
        """Frame time without noise and host overhead."""
        ssr = self.ssr_main + (self.pyramid_ms or 0.0) if self.reflects else 0.0
        c = self.copies
        if mode == "single":
            return load + ssr
        if not self.reflects:
            return load
        main_side = self.main_ms(mode, load, lag) + c["download_ms"] + c["upload2_ms"]
        second = c["upload_ms"] + ssr * self.slow + c["download2_ms"]
        if lag == 1:
            return max(main_side, second) + c["bridge_ms"]
        return main_side + second + c["bridge_ms"]

    def frame(self, mode, load, lag=1, overlap=None):
        true_main = self.main_ms(mode, load, lag, overlap)
        main = self.j(true_main)
        wall = self.true_ms(mode, load, lag) - true_main + main + self.host_ms
        pyramid = self.pyramid_ms if self.reflects else None
        if mode == "single":
            ssr = self.j(self.ssr_main) if self.reflects else None
            return StageTimes("single", main, ssr, frame_ms=wall, pixels=PIXELS if self.reflects else 0,
                              pyramid_ms=None if pyramid is None else self.j(pyramid))
        if not self.reflects:
            return StageTimes("hybrid", main, None, frame_ms=wall, pixels=0)
        c = {k: self.j(v) for k, v in self.copies.items()}
        return StageTimes("hybrid", main, self.j(self.ssr_main * self.slow), frame_ms=wall, pixels=PIXELS,
                          pyramid_ms=None if pyramid is None else self.j(pyramid * self.slow), **c)

    def even_load(self):
        """The load where both modes cost the same (lag 1)."""
        loads = np.linspace(1, 300, 3000)
        return float(loads[np.argmin([abs(self.true_ms("single", x) - self.true_ms("hybrid", x)) for x in loads])])


def run_modes(chooser, sim, load, frames):
    """Drive the chooser as ``BalancedSchedule`` does: probes, a lag-0 hybrid frame after single
    ones; the main passes overlap an SSR from the second pipelined frame on. Returns (modes run
    outside probes, probe count, every frame's wall time)."""
    modes, probes, walls, last, last_lag = [], 0, [], None, 0
    for k in range(frames):
        probe = chooser.probe_due()
        mode = probe or chooser.mode
        lag = 1 if (mode == "hybrid" and last == "hybrid") else 0
        t = sim.frame(mode, load(k), lag=lag, overlap=(lag == 1 and last_lag == 1))
        last_lag = lag
        walls.append(t.frame_ms)
        chooser.observe(t, params=sim.params, probe=probe is not None)
        if probe:
            probes += 1
        else:
            modes.append(mode)
        last = mode
    return modes, probes, walls


def test_mode_chooser_picks_single_at_light_load(model):
    sim = SimModes(model)
    assert sim.true_ms("single", 10.0) < sim.true_ms("hybrid", 10.0)
    chooser = ModeChooser(model, start="single")
    modes, probes, _ = run_modes(chooser, sim, lambda k: 10.0, 200)
    assert set(modes) == {"single"} and chooser.switches == 0
    assert 1 <= probes <= (chooser.probe_frames + 2) * (1 + 200 // chooser.probe_every)
    single, hybrid = chooser.estimates()
    assert single == pytest.approx(sim.true_ms("single", 10.0) + sim.host_ms, rel=0.1)
    assert hybrid == pytest.approx(sim.true_ms("hybrid", 10.0) + sim.host_ms, rel=0.1)


def test_estimates_count_the_ssr_pyramids_on_each_device(model):
    """The pyramids (hiz, mips) follow the SSR pass: in single they add to the frame, in hybrid
    to the second stage, where at this load they decide the lag-1 frame (the second stage is
    the longer)."""
    sim = SimModes(model, pyramid_ms=20.0, slow=1.5)
    load = 60.0
    assert sim.copies["upload_ms"] + (sim.ssr_main + 20.0) * 1.5 > load + sim.copies["download_ms"] + 1.0
    chooser = ModeChooser(model, start="single")
    run_modes(chooser, sim, lambda k: load, 200)
    single, hybrid = chooser.estimates()
    assert single == pytest.approx(sim.true_ms("single", load) + sim.host_ms, rel=0.1)
    assert hybrid == pytest.approx(sim.true_ms("hybrid", load) + sim.host_ms, rel=0.1)


def test_an_unmeasured_device_s_pyramids_scale_with_the_ssr_rates(model):
    chooser = ModeChooser(model, start="single")
    chooser.pyramid["single"].add(4.0)
    chooser.rate["single"].add(2.0, 1, 1.0)
    chooser.rate["hybrid"].add(3.0, 1, 1.0)
    assert chooser._pyramid("single") == 4.0
    assert chooser._pyramid("hybrid") == pytest.approx(6.0)  # 1.5x slower SSR there
    chooser.pyramid["hybrid"].add(5.0)
    assert chooser._pyramid("hybrid") == 5.0  # measured wins


def test_mode_chooser_picks_hybrid_at_heavy_load_within_a_few_frames(model):
    sim = SimModes(model)
    heavy = 150.0
    assert sim.true_ms("hybrid", heavy) < 0.8 * sim.true_ms("single", heavy)
    chooser = ModeChooser(model, start="single")
    modes, _, _ = run_modes(chooser, sim, lambda k: heavy, 200)
    assert modes[-1] == "hybrid" and chooser.switches == 1
    # 2 warm-up frames, 1 measured, a 3-frame probe, then a 25 % gain needs 2-3 frames
    assert modes.index("hybrid") <= 2 + 1 + chooser.confirm + 2
    switch = next(h for h in chooser.history if h.changed)
    assert "switch to hybrid" in switch.reason


def test_confirmation_shortens_for_a_clear_gain(model):
    chooser = ModeChooser(model, confirm=6)
    assert chooser.needed_frames(0.07, 0.05) == 6  # within 1.5x the margin: the full count
    assert chooser.needed_frames(0.08, 0.05) == 2
    assert ModeChooser(model, confirm=1).needed_frames(0.60, 0.05) == 1


def test_mode_chooser_follows_a_ramp_up_and_down_without_flapping(model):
    sim = SimModes(model, noise=0.05, seed=9)

    def load(k):  # 10 ms for 100 frames, ramp to 200 over 200, hold 100, ramp back, hold
        if k < 100:
            return 10.0
        if k < 300:
            return 10.0 + 190.0 * (k - 100) / 200
        if k < 400:
            return 200.0
        if k < 600:
            return 200.0 - 190.0 * (k - 400) / 200
        return 10.0

    chooser = ModeChooser(model, start="single")
    modes, _, _ = run_modes(chooser, sim, load, 750)
    assert modes[90] == "single" and modes[370] == "hybrid" and modes[-1] == "single"
    assert chooser.switches == 2
    reasons = [h.reason for h in chooser.history if h.changed]
    assert "switch to hybrid" in reasons[0] and "switch to single" in reasons[1]


@pytest.mark.parametrize("rho", [1.0, 1.3])
@pytest.mark.parametrize("seed", [11, 12])
def test_step_medians_within_5_percent_of_the_better_mode_on_a_load_staircase(model, rho, seed):
    """The ramp benchmark's target on a simulated clock: steps of 18 frames, probes and
    switches included in the frame times, each step's median within 5 % of the better mode's."""
    sim = SimModes(model, noise=0.05, seed=seed, rho=rho)
    light, heavy = 10.0, 150.0
    assert sim.true_ms("single", light) < sim.true_ms("hybrid", light)
    assert sim.true_ms("hybrid", heavy) < sim.true_ms("single", heavy)
    levels, hold = (light, heavy, light, heavy, light), 18
    chooser = ModeChooser(model, start="single")
    _, _, walls = run_modes(chooser, sim, lambda k: levels[k // hold], len(levels) * hold)
    for i, level in enumerate(levels):
        best = min(sim.true_ms("single", level), sim.true_ms("hybrid", level)) + sim.host_ms
        step = float(np.median(walls[i * hold:(i + 1) * hold]))
        assert step <= 1.05 * best * (1 + sim.noise / 2), (i, level, step, best)
    assert chooser.switches <= len(levels) - 1  # no more switches than load steps


@pytest.mark.parametrize("noise,seed", [(0.05, 4), (0.10, 5), (0.20, 6)])
@pytest.mark.parametrize("rho", [1.0, 1.3])
def test_mode_chooser_does_not_flap_at_the_break_even_load(model, noise, seed, rho):
    sim = SimModes(model, noise=noise, seed=seed, rho=rho)
    even = sim.even_load()
    chooser = ModeChooser(model, start="single")
    run_modes(chooser, sim, lambda k: even, 400)
    # either mode is as good here: a switch now and then is harmless, oscillating is not
    switched = [k for k, h in enumerate(chooser.history) if h.changed]
    assert len(switched) <= 3
    assert all(b - a >= 3 * chooser.dwell for a, b in zip(switched, switched[1:])), switched


def test_interference_is_learnt_from_a_single_probe_and_auto_returns_to_single(model):
    """Hybrid looks 30 % faster if the main passes ran as fast beside the SSR as alone; with
    them 1.8x slower there, single is better. Auto may try hybrid once, must learn rho from
    its single probe, go back, and not try again."""
    sim = SimModes(model, noise=0.05, seed=3, rho=1.8)
    load = 110.0
    naive = SimModes(model, rho=1.0)
    assert naive.true_ms("hybrid", load) < 0.8 * naive.true_ms("single", load)
    assert sim.true_ms("single", load) < 0.9 * sim.true_ms("hybrid", load)
    chooser = ModeChooser(model, start="single")
    modes, _, _ = run_modes(chooser, sim, lambda k: load, 400)
    assert modes[-1] == "single" and chooser.switches <= 2
    assert chooser.rho == pytest.approx(1.8, rel=0.15)
    single, hybrid = chooser.estimates()
    assert hybrid == pytest.approx(sim.true_ms("hybrid", load) + sim.host_ms, rel=0.1)
    assert modes[60:].count("hybrid") == 0


def test_a_load_change_triggers_a_probe_of_the_other_mode(model):
    sim = SimModes(model, noise=0.02, seed=8)
    chooser = ModeChooser(model, start="hybrid", probe_every=0)
    run_modes(chooser, sim, lambda k: 150.0, 40)
    probed = chooser.last_probe.get("single")
    assert probed is not None and probed < 10  # the first one: single never measured
    run_modes(chooser, sim, lambda k: 60.0, 20)  # load falls: main average shifts
    assert chooser.load_changed_at is not None and chooser.load_changed_at > 40
    assert chooser.last_probe["single"] > chooser.load_changed_at


def test_mode_chooser_without_reflections_stays_single_and_probes_rarely(model):
    sim = SimModes(model, reflects=False)
    chooser = ModeChooser(model, start="single")
    modes, probes, _ = run_modes(chooser, sim, lambda k: 30.0, 400)
    assert set(modes) == {"single"}
    assert probes <= (chooser.probe_frames + 2) * (1 + 400 // chooser.probe_every)


def test_mode_chooser_from_hybrid_learns_single_by_probe(model):
    sim = SimModes(model)
    chooser = ModeChooser(model, start="hybrid")
    modes, probes, _ = run_modes(chooser, sim, lambda k: 10.0, 150)
    assert probes >= 1 and modes[-1] == "single" and chooser.switches == 1


def test_no_dwell_before_the_first_switch(model):
    chooser = ModeChooser(model, dwell=50)
    sim = SimModes(model)
    modes, _, _ = run_modes(chooser, sim, lambda k: 150.0, 30)
    assert "hybrid" in modes


def test_mode_chooser_arguments():
    with pytest.raises(UsageError):
        ModeChooser(start="auto")
    with pytest.raises(UsageError):
        ModeChooser(lag=2)
    with pytest.raises(UsageError):
        ModeChooser(confirm=0)
    assert math.isclose(ModeChooser().rho, 1.0)
