"""ssr_cl.adapt on a simulated clock: stage times are injected (with noise from fixed seeds),
no OpenCL. The simulated devices follow the same cost shape as the model but at a different
scale (the online correction has to find it), so the tests exercise the feedback, not a model
that is right by construction."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ssr_cl.adapt import (
    CostModel, MovingAverage, SsrController, StageTimes, TimeCoeffs, build_ladder,
    effective_steps, reflective_pixels,
)
from ssr_cl.errors import UsageError
from ssr_cl.passes.ssr import SsrParams
from ssr_cl.ssr_methods import METHODS

PIXELS = 120_000  # reflective pixels of the simulated frames (about mirror_floor at 640x360)


# ---------------------------------------------------------------------------------- helpers


def synthetic_rows(coeffs: dict[str, TimeCoeffs], noise=0.0, seed=0, pixels=(30_000, 120_000)):
    """Sweep rows over a grid, times from known coefficients, error falling with effort."""
    rng = np.random.default_rng(seed)
    rows = []
    for method, c in coeffs.items():
        for px in pixels:
            for s in (0.025, 0.05, 0.1, 0.2):
                for d in (2.5, 5.0, 10.0):
                    for n in (32, 64, 128, 256):
                        p = SsrParams(step_length=s, max_distance=d, max_steps=n)
                        t = c(px, effective_steps(p, method)) * (1 + noise * rng.standard_normal())
                        err = 0.05 * s / (1 + d) + 1.0 / n  # smaller step, longer rays, more steps: better
                        rows.append(dict(method=method, step_length=s, max_distance=d, max_steps=n,
                                         ssr_ms=t, rmse_vs_converged=err, pixels=px))
    return rows


TRUE = {"linear": TimeCoeffs(2.0, 150.0, 9.0), "dda": TimeCoeffs(1.0, 400.0, 3.0)}


@pytest.fixture
def model():
    return CostModel.fit(synthetic_rows(TRUE))


class SimHybrid:
    """Main device with a load (ms) and a second device running SSR ``scale`` x the model."""

    def __init__(self, model, scale=1.3, copy_ms=6.0, noise=0.05, seed=1):
        self.model, self.scale, self.copy_ms, self.noise = model, scale, copy_ms, noise
        self.rng = np.random.default_rng(seed)

    def jitter(self, v):
        return v * max(0.2, 1 + self.noise * self.rng.standard_normal())

    def ssr_ms(self, params):
        return self.jitter(self.model.base_ms(params, PIXELS) * self.scale)

    def true_stage_ms(self, params):
        return self.model.base_ms(params, PIXELS) * self.scale + self.copy_ms


def run_controller(ctrl, sim, load, frames, lag=1):
    """Drive the controller; returns the rung index used per frame. ``load(k)``: main ms."""
    used, pending = [], None
    for k in range(frames):
        params = ctrl.params
        ssr = sim.ssr_ms(params)
        main = sim.jitter(load(k))
        if lag == 1:  # the SSR timing of frame k arrives with frame k + 1, with frame k's params
            ran, pending = pending, (ssr, params)
            if ran is None:
                ctrl.observe(main, None, pixels=PIXELS)
            else:
                ctrl.observe(main, ran[0], copy_ms=sim.copy_ms, pixels=PIXELS, params=ran[1])
        else:
            ctrl.observe(main, ssr, copy_ms=sim.copy_ms, pixels=PIXELS, params=params)
        used.append(ctrl.index)
        assert 0 <= ctrl.index < len(ctrl.ladder)
        assert ctrl.params in ctrl.ladder
    return used


def changes(seq):
    return sum(1 for a, b in zip(seq, seq[1:]) if a != b)


# ---------------------------------------------------------------------------------- cost model


def test_fit_recovers_known_coefficients_exactly():
    m = CostModel.fit(synthetic_rows(TRUE))
    for method, c in TRUE.items():
        got = m.time[method]
        assert got.a_ms == pytest.approx(c.a_ms, rel=1e-6, abs=1e-9)
        assert got.c_ms_per_mpix == pytest.approx(c.c_ms_per_mpix, rel=1e-6)
        assert got.b_ms_per_mpix_step == pytest.approx(c.b_ms_per_mpix_step, rel=1e-6)
        assert m.fit_stats[method]["r2"] == pytest.approx(1.0)


def test_fit_recovers_coefficients_under_noise():
    # 3 % noise on 96 rows a method: the per-step cost (what ranks the settings) within 3 %
    m = CostModel.fit(synthetic_rows(TRUE, noise=0.03, seed=7))
    for method, c in TRUE.items():
        assert m.time[method].b_ms_per_mpix_step == pytest.approx(c.b_ms_per_mpix_step, rel=0.03)
        p = SsrParams(step_length=0.05, max_distance=10.0, max_steps=256)
        assert m.base_ms(p, PIXELS, method) == pytest.approx(c(PIXELS, effective_steps(p, method)), rel=0.03)


def test_fit_with_one_pixel_count_folds_the_per_pixel_term_into_the_constant():
    rows = synthetic_rows({"linear": TRUE["linear"]}, pixels=(100_000,))
    m = CostModel.fit(rows)
    c = m.time["linear"]
    assert c.c_ms_per_mpix == 0
    assert c.a_ms == pytest.approx(2.0 + 150.0 * 0.1)
    assert c.b_ms_per_mpix_step == pytest.approx(9.0)


def test_fit_keeps_coefficients_non_negative():
    rows = [dict(method="linear", step_length=0.1, max_distance=10.0, max_steps=n, ssr_ms=50.0 - 0.01 * n,
                 rmse_vs_converged=0.01, pixels=px) for n in (16, 32, 64) for px in (1e4, 1e5)]
    c = CostModel.fit(rows).time["linear"]
    assert min(c.a_ms, c.c_ms_per_mpix, c.b_ms_per_mpix_step) >= 0


def test_fit_rejects_bad_rows():
    with pytest.raises(UsageError, match="lacks field 'ssr_ms'"):
        CostModel.fit([dict(method="linear", step_length=0.1, max_distance=1.0, max_steps=8, pixels=1,
                            rmse_vs_converged=0.1)])
    with pytest.raises(UsageError, match="no rows"):
        CostModel.fit([])
    with pytest.raises(UsageError, match="unknown SSR method"):
        CostModel.fit([dict(method="cone", step_length=0.1, max_distance=1.0, max_steps=8, pixels=1,
                            ssr_ms=1.0, rmse_vs_converged=0.1)])


def test_save_load_round_trip(tmp_path, model):
    path = tmp_path / "model.json"
    model.save(path)
    back = CostModel.load(path)
    assert back.time == model.time
    assert back.fit_stats == model.fit_stats
    assert len(back.rows) == len(model.rows)
    for p in (SsrParams(), SsrParams(step_length=0.07, max_distance=3.3, max_steps=99),
              SsrParams(step_length=1.0, max_distance=math.inf, max_steps=4096)):
        for method in ("linear", "dda"):
            assert back.base_ms(p, PIXELS, method) == model.base_ms(p, PIXELS, method)
            assert back.predict_error(p, method) == model.predict_error(p, method)
    assert not list(tmp_path.glob("*.tmp"))
    assert CostModel.fit(back.rows).time == model.time  # the rows kept in the file refit the same


def test_load_errors_are_one_line_usage_errors(tmp_path):
    with pytest.raises(UsageError, match="cannot read"):
        CostModel.load(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    with pytest.raises(UsageError, match="not JSON"):
        CostModel.load(bad)
    bad.write_text(json.dumps({"format": "something else"}))
    with pytest.raises(UsageError, match="not an SSR cost model"):
        CostModel.load(bad)


def test_default_model_ships_with_every_method_and_says_where_it_came_from():
    m = CostModel.load()
    assert set(m.time) == set(METHODS) and set(m.error) == set(METHODS)
    assert "mirror_floor" in m.source["what"]
    assert m.source["measured"]["hiz"]["by"] == "python -m bench.cost_model"
    p = SsrParams()
    assert m.base_ms(p, PIXELS) > 0 and m.predict_error(p) >= 0
    # more steps never predicted cheaper
    cheap, dear = SsrParams(max_steps=32), SsrParams(max_steps=256)
    assert m.base_ms(cheap, PIXELS) < m.base_ms(dear, PIXELS)


def test_error_table_interpolates_and_clamps(model):
    at = dict(step_length=0.05, max_distance=5.0)
    e64 = model.predict_error(SsrParams(**at, max_steps=64))
    e128 = model.predict_error(SsrParams(**at, max_steps=128))
    assert e64 == pytest.approx(0.05 * 0.05 / 6 + 1 / 64)  # a grid point: the table's value
    mid = model.predict_error(SsrParams(**at, max_steps=90))
    assert min(e64, e128) < mid < max(e64, e128)
    # outside the grid: clamped to its edge
    assert model.predict_error(SsrParams(**at, max_steps=4096)) == model.predict_error(SsrParams(**at, max_steps=256))
    assert model.predict_error(SsrParams(step_length=0.05, max_distance=math.inf, max_steps=64)) == \
        model.predict_error(SsrParams(step_length=0.05, max_distance=10.0, max_steps=64))


def test_error_table_with_holes_uses_present_corners_or_nearest():
    rows = [dict(method="linear", step_length=s, max_distance=5.0, max_steps=n, ssr_ms=1.0, pixels=1000,
                 rmse_vs_converged=e) for s, n, e in ((0.05, 32, 0.3), (0.1, 64, 0.1))]
    m = CostModel.fit(rows)
    # (0.05, 64) and (0.1, 32) are missing: a point between uses the corners that exist
    v = m.predict_error(SsrParams(step_length=0.07, max_distance=5.0, max_steps=45))
    assert 0.1 <= v <= 0.3
    assert m.predict_error(SsrParams(step_length=0.1, max_distance=5.0, max_steps=32)) in (0.1, 0.3)


def test_update_scales_predictions_to_observations(model):
    p = SsrParams()
    base = model.predict_ms(p, PIXELS)
    rng = np.random.default_rng(3)
    for _ in range(40):
        model.update(base * 1.5 * (1 + 0.02 * rng.standard_normal()), p, PIXELS)
    assert model.scale == pytest.approx(1.5, rel=0.02)
    assert model.predict_ms(p, PIXELS) == pytest.approx(1.5 * base, rel=0.02)
    model.update(float("nan"), p, PIXELS)
    model.update(-1.0, p, PIXELS)
    assert model.scale == pytest.approx(1.5, rel=0.02)
    model.reset_scale()
    assert model.scale == 1.0


def test_effective_steps_matches_the_kernel():
    assert effective_steps(SsrParams(step_length=0.05, max_distance=10.0, max_steps=256)) == 200
    assert effective_steps(SsrParams(step_length=0.05, max_distance=10.0, max_steps=64)) == 64
    assert effective_steps(SsrParams(step_length=0.3, max_distance=1.0, max_steps=64)) == 4  # ceil
    assert effective_steps(SsrParams(max_distance=math.inf, max_steps=77)) == 77
    assert effective_steps(SsrParams(max_steps=77), "dda") == 77


def test_reflective_pixels():
    depth = np.array([[1.0, np.inf], [2.0, 3.0]], dtype=np.float32)
    orm = np.zeros((3, 2, 2), np.float32)
    orm[1] = [[0.1, 0.0], [0.9, 0.59]]
    assert reflective_pixels(depth, orm, 0.6) == 2


def test_moving_average_window():
    avg = MovingAverage(3)
    assert avg.mean is None
    for v in (1, 2, 3, 4, None, float("inf")):
        avg.add(v)
    assert avg.mean == 3 and len(avg) == 3


# ---------------------------------------------------------------------------------- ladder


@pytest.mark.parametrize("method", ["linear", "dda"])
def test_ladder_is_cheapest_first_with_falling_error(model, method):
    ladder = build_ladder(model, method)
    assert len(ladder) >= 3
    costs = [model.base_ms(p, PIXELS, method) for p in ladder]
    errors = [model.predict_error(p, method) for p in ladder]
    assert costs == sorted(costs)
    assert all(b < a for a, b in zip(errors, errors[1:]))
    assert all(p.thickness == SsrParams().thickness for p in ladder)


def test_ladder_keeps_the_base_fields():
    base = SsrParams(thickness=0.3, refine_steps=2)
    assert all(p.thickness == 0.3 and p.refine_steps == 2 for p in build_ladder(CostModel.load(), base=base))


# ---------------------------------------------------------------------------------- controller


def _ladder_controller(model, **kw):
    return SsrController(build_ladder(model, "linear"), model, "linear", **kw)


@pytest.mark.parametrize("lag", [0, 1])
def test_controller_converges_to_the_best_rung_that_fits(model, lag):
    ctrl = _ladder_controller(model)
    sim = SimHybrid(model, scale=1.3, noise=0.05)
    load = 0.8 * sim.true_stage_ms(ctrl.ladder[-2]) + 0.2 * sim.true_stage_ms(ctrl.ladder[-3])
    used = run_controller(ctrl, sim, lambda k: load, 200, lag=lag)
    final = used[-1]
    budget = load * (1 - ctrl.margin)
    assert sim.true_stage_ms(ctrl.ladder[final]) <= budget * 1.02  # fits (1 % band, 1 % noise left)
    if final + 1 < len(ctrl.ladder):  # and the next rung would not fit with room
        assert sim.true_stage_ms(ctrl.ladder[final + 1]) > budget * (1 - ctrl.band_under)
    assert changes(used[100:]) == 0
    assert ctrl.model.scale == pytest.approx(1.3, rel=0.1)


@pytest.mark.parametrize("noise,seed", [(0.05, 11), (0.10, 12), (0.20, 13)])
def test_controller_does_not_oscillate_under_noise(model, noise, seed):
    ctrl = _ladder_controller(model, start=0)
    sim = SimHybrid(model, scale=1.0, noise=noise, seed=seed)
    # the main load right at a rung's edge, where a controller without dead bands would flap
    load = sim.true_stage_ms(ctrl.ladder[2]) / (1 - ctrl.margin)
    used = run_controller(ctrl, sim, lambda k: load, 300)
    assert changes(used) <= 3
    assert ctrl.changes == changes(used)
    # changes are spaced by at least the dwell
    at = [k for k, (a, b) in enumerate(zip(used, used[1:])) if a != b]
    assert all(b - a >= ctrl.dwell for a, b in zip(at, at[1:]))


def test_controller_respects_the_ladder_bounds(model):
    ctrl = _ladder_controller(model, start=2)
    sim = SimHybrid(model, noise=0.05)
    used = run_controller(ctrl, sim, lambda k: 10_000.0, 120)  # a very slow main device
    assert used[-1] == len(ctrl.ladder) - 1
    assert "best rung" in ctrl.history[-1].reason
    used = run_controller(ctrl, sim, lambda k: 1.0, 120)  # a very fast one: SSR never fits
    assert used[-1] == 0
    assert "cheapest rung" in ctrl.history[-1].reason


def test_controller_reacts_to_a_load_step_up_and_down(model):
    ctrl = _ladder_controller(model, start=0)
    sim = SimHybrid(model, scale=1.2, noise=0.05, seed=5)
    # low: rung 1 fits with more than the 10 % room an upward move needs; high: every rung fits
    low = sim.true_stage_ms(ctrl.ladder[1]) / (1 - ctrl.margin) * 1.15
    high = sim.true_stage_ms(ctrl.ladder[-1]) / (1 - ctrl.margin) * 1.2

    def load(k):
        return high if 150 <= k < 300 else low

    used = run_controller(ctrl, sim, load, 450)
    before, during, after = used[149], used[299], used[449]
    assert before == 1
    assert during == len(ctrl.ladder) - 1
    assert after == before
    # reacts within a few dwell periods, and settles
    assert used.index(during, 150) < 150 + 3 * ctrl.dwell
    down = next(k for k in range(300, 450) if used[k] < during)
    assert down < 300 + ctrl.dwell
    assert all(u == after for u in used[300 + 3 * ctrl.dwell:])
    assert changes(used) <= 6


def test_controller_reasons_and_decisions(model):
    ctrl = _ladder_controller(model, start=0)
    d = ctrl.observe(50.0, None, pixels=PIXELS)
    assert d.reason == "measuring" and not d.changed
    sim = SimHybrid(model, noise=0.0)
    run_controller(ctrl, sim, lambda k: 10_000.0, 40, lag=0)
    moves = [h for h in ctrl.history if h.changed]
    assert moves and "rung 0 ->" in moves[0].reason and "up" in moves[0].reason
    assert {"step_length", "max_distance", "max_steps", "reason"} <= set(moves[0].as_dict())


def test_controller_with_a_fixed_budget(model):
    ctrl = _ladder_controller(model, budget_ms=1e6)
    run_controller(ctrl, SimHybrid(model), lambda k: 1.0, 60)
    assert ctrl.index == len(ctrl.ladder) - 1


def test_controller_from_model_starts_at_the_fixed_setting():
    m = CostModel.load()
    base = SsrParams()
    ctrl = SsrController.from_model(m, "linear", base)
    assert m.base_ms(ctrl.params, PIXELS) <= m.base_ms(base, PIXELS)
    assert ctrl.params in ctrl.ladder


def test_controller_observe_times_from_hybrid_timings(model):
    timings = {"gbuffer": 20.0, "lighting": 10.0, "pack": 2.0, "merge": 3.0, "readback": 1.0,
               "download_to_shared": 4.0, "upload_from_shared": 0.5, "ssr": 30.0, "upload_to_ssr": 3.0,
               "download_from_ssr": 1.0, "frame_wall": 45.0}
    t = StageTimes.from_timings(timings, "hybrid", pixels=PIXELS)
    assert t.main_ms == 36.0 and t.main_stage_ms == 40.5 and t.ssr_copy_ms == 4.0
    ctrl = _ladder_controller(model)
    ctrl.observe_times(t)
    assert ctrl.main.mean == 40.5 and ctrl.current.mean == 34.0
    single = StageTimes.from_timings({"gbuffer": 1.0, "ssr": 2.0}, "single")
    assert single.ssr_copy_ms is None and single.main_stage_ms == 1.0
    assert single.pyramid_ms is None and single.ssr_fixed_ms is None
    with pytest.raises(UsageError):
        StageTimes.from_timings({}, "auto")


def test_stage_times_count_compaction_and_the_pyramids(model):
    """compact is main's; hiz and mips are the SSR pass's unless placed elsewhere, and they are
    the part of the SSR stage that no rung changes (the controller predicts the march only)."""
    timings = {"gbuffer": 20.0, "lighting": 10.0, "compact": 1.0, "merge": 3.0, "hiz": 2.5, "mips": 1.5,
               "ssr": 30.0, "upload_to_ssr": 3.0, "download_from_ssr": 1.0, "download_to_shared": 4.0}
    t = StageTimes.from_timings(timings, "hybrid", pixels=PIXELS)
    assert t.main_ms == 34.0 and t.pyramid_ms == 4.0
    assert t.ssr_copy_ms == 4.0 and t.ssr_fixed_ms == 8.0
    ctrl = _ladder_controller(model)
    ctrl.observe_times(t)
    assert ctrl.current.mean == 38.0  # the measured SSR stage: march, pyramids and copies
    assert ctrl.predicted_stage_ms(ctrl.index) == pytest.approx(
        8.0 + model.base_ms(ctrl.params, PIXELS) * ctrl.rung_ratio[ctrl.index])
    # --place hiz=main: that pyramid is main's work
    placed = StageTimes.from_timings(timings, "hybrid", placement={"ssr": "ssr", "hiz": "main", "mips": "ssr"})
    assert placed.main_ms == 36.5 and placed.pyramid_ms == 1.5
    # single mode: everything on main, the pyramids still beside the SSR pass
    single = StageTimes.from_timings({"gbuffer": 1.0, "hiz": 0.5, "ssr": 2.0}, "single",
                                     placement={"gbuffer": "main", "hiz": "main", "ssr": "main"})
    assert single.main_ms == 1.0 and single.pyramid_ms == 0.5 and single.ssr_fixed_ms == 0.5


def test_controller_does_not_trade_error_for_nothing(model):
    """Over budget with no rung predicted to fit: the controller moves to the cheapest rung only
    when that saves at least MIN_SAVING of the SSR stage. A ladder whose rungs cost nearly the
    same (hiz: its time hardly depends on its step cap) stays where it is."""
    from ssr_cl.adapt import MIN_SAVING, TimeCoeffs

    flat = CostModel({"linear": TimeCoeffs(20.0, 0.0, 1e-6)}, model.error)  # cost ~ independent of steps
    ladder = build_ladder(model, "linear")
    ctrl = SsrController(ladder, flat, "linear", start=len(ladder) - 1)
    sim = SimHybrid(flat, noise=0.02)
    used = run_controller(ctrl, sim, lambda k: 5.0, 80)  # main stage far under the SSR stage
    assert used[-1] == len(ladder) - 1 and changes(used) == 0
    assert f"save under {MIN_SAVING:.0%}" in ctrl.history[-1].reason
    # the shipped model, where the cheapest rung saves much: it does go down
    ctrl = _ladder_controller(model, start=len(ladder) - 1)
    used = run_controller(ctrl, SimHybrid(model, noise=0.02), lambda k: 1.0, 80)
    assert used[-1] == 0
