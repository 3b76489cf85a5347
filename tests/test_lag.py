"""The lag-aware connection (gaitlab.lag) against independent truth: the smoother's exactness on cubics,
the de-lagged target of a closed-form lagged signal, and on the simulator's lagging body (gaitlab.bodies) the
fitted time constant, the de-lagged connection against the swimmer's own A, and lag = 0 as today's fit."""

import numpy as np
import pytest

from gaitlab.bodies import Departures
from gaitlab.constants import TWO_PI
from gaitlab.errors import InputError
from gaitlab.gaits import Gait, parse_gait_spec
from gaitlab.lag import (
    LAG_WINDOW,
    LAG_Z,
    LagRegression,
    check_lag,
    integrate_per_trial,
    pooled_lag,
    smooth_per_trial,
)
from gaitlab.model import LocalModel
from gaitlab.optimize import GaitOptimizer
from gaitlab.simulate import simulate
from gaitlab.swimmer import Swimmer
from gaitlab.table import from_frame

THREE = Swimmer(3)
PAR, P0 = parse_gait_spec("serpenoid:0.9,-0.5", 2)
PHI = np.linspace(0.0, TWO_PI, 64, endpoint=False)


def _table(cycles: int, lag: float, seed: int = 0):
    return from_frame(simulate(THREE, Gait(PAR, P0), cycles, seed=seed, departures=Departures(lag_cycles=lag)))


def _connection_error(model) -> float:
    """Relative RMS error of the fitted A along the fitted cycle against the swimmer's A there."""
    A, truth = model.coefficients(PHI).A, THREE.connection(model.cycle_.shape(PHI))
    return float(np.sqrt(np.mean((A - truth) ** 2) / np.mean(truth**2)))


def test_smoother_is_exact_on_cubics_per_trial():
    t = np.concatenate([np.arange(40) * 0.1, np.arange(30) * 0.1])
    labels = np.repeat([0, 1], [40, 30])
    y = np.column_stack([1 + t - 2 * t**2 + 0.5 * t**3, np.where(labels == 0, t**2, -t)])
    dy = np.column_stack([1 - 4 * t + 1.5 * t**2, np.where(labels == 0, 2 * t, -1.0)])
    np.testing.assert_allclose(smooth_per_trial(t, labels, y), y, atol=1e-9)
    np.testing.assert_allclose(smooth_per_trial(t, labels, y, deriv=1), dy, atol=1e-8)


def test_delagged_target_recovers_the_input_of_a_closed_form_lag():
    """tau xi' + xi = u with u = sin(w t) + 0.3 cos(3 w t): the steady state xi is closed form; the
    de-lagged target D[integral xi dt + tau xi] equals u to the filter's and the running sum's error
    (smooth signals: O(h^2) for the sum, larger within half a window of the trial's ends, where the
    Savitzky-Golay fit is one-sided), and the regressor D[integral r_dot dt] is r_dot the same way."""
    tau, w, h = 0.6, 1.0, TWO_PI / 200
    t = np.arange(2000) * h
    labels = np.zeros(t.size, dtype=int)

    def response(a, omega, phase):  # steady state of tau x' + x = a sin(omega t + phase)
        return a * np.sin(omega * t + phase - np.arctan(omega * tau)) / np.sqrt(1 + (omega * tau) ** 2)

    u = np.sin(w * t) + 0.3 * np.cos(3 * w * t)
    xi = (response(1.0, w, 0.0) + response(0.3, 3 * w, np.pi / 2))[:, None]
    target = smooth_per_trial(t, labels, integrate_per_trial(t, labels, xi) + tau * xi, deriv=1)[:, 0]
    error = np.abs(target - u)
    assert np.max(error[LAG_WINDOW:-LAG_WINDOW]) < 1e-3 and np.max(error) < 3e-3
    assert np.max(np.abs(xi[:, 0] - u)) > 0.3  # the lag itself is large
    rdot = smooth_per_trial(t, labels, integrate_per_trial(t, labels, u[:, None]), deriv=1)[:, 0]
    assert np.max(np.abs(rdot - u)[LAG_WINDOW:-LAG_WINDOW]) < 1e-3


def test_fitted_lag_recovers_the_simulated_lag_and_its_error_shrinks():
    fits = {c: LocalModel(cost="swimmer", body_lag="fit").fit(_table(c, 0.1)) for c in (15, 60)}
    for model in fits.values():
        lag = model.body_lag_
        assert lag.rule == "fitted" and lag.cycles == lag.estimate
        low, high = lag.interval
        assert low < 0.1 < high  # the interval covers the simulated lag (the first estimator's 0.103 did not)
    assert fits[60].body_lag_.std_error < 0.7 * fits[15].body_lag_.std_error  # ~ 1 / sqrt(cycles): 0.5 expected
    # the connection at the fitted lag is as close to the swimmer's own A as at the simulated one (measured:
    # 0.012 at 60 cycles either way); the lag-blind fit learns an attenuated one
    blind = LocalModel(cost="swimmer").fit(_table(60, 0.1))
    assert _connection_error(fits[60]) < 0.025 and _connection_error(blind) > 0.5


@pytest.mark.slow
def test_fitted_lag_at_nine_links_covers_the_simulated_lag_and_finds_none_on_the_ideal_body():
    """9 links, where the first estimator's design (chosen on the lagged y) gave 0.121-0.125 at any length."""
    nine = Swimmer(9)
    par, p0 = parse_gait_spec("serpenoid:0.6,-1", 8)

    def lag_of(cycles: int, lag: float):
        frame = simulate(nine, Gait(par, p0), cycles, seed=0, departures=Departures(lag_cycles=lag))
        return LocalModel(cost="swimmer", body_lag="fit").fit(from_frame(frame)).body_lag_

    fitted = lag_of(60, 0.1)
    assert fitted.rule == "fitted" and fitted.interval[0] < 0.1 < fitted.interval[1]
    ideal = lag_of(30, 0.0)
    assert ideal.rule.startswith("not significant") and ideal.cycles == 0.0


def test_fit_pair_equals_two_fits_of_the_same_design():
    table = _table(15, 0.1)
    model = LocalModel(cost="swimmer").fit(table)
    args = (model.phase_, table.shapes(), table.shape_velocities())
    y, z = table.body_velocities(), np.sin(model.phase_)[:, None] * table.shape_velocities()[:, [0, 1, 0]]
    settings = dict(phase_bins=24, window=TWO_PI / 24, smoothing_order=11, ridge=1e-3, diagnostics=False)
    pair = LagRegression(**settings).fit_pair(*args, y, z, model.cycle_, model.cycle_units_)
    for k, target in enumerate((y, z)):
        single = LagRegression(**settings).fit(*args, target, model.cycle_, units=model.cycle_units_)
        np.testing.assert_allclose(pair.predict(*args)[:, 3 * k : 3 * k + 3], single.predict(*args), atol=1e-10)


def test_delagged_connection_converges_to_the_swimmers_at_the_true_lag():
    """Named at the simulated tau, the de-lagged A converges to the swimmer's A as cycles grow (measured:
    relative error 0.03-0.04 at 15 cycles, 0.012-0.015 at 60, 0.007-0.008 at 120)."""
    errors = [_connection_error(LocalModel(cost="swimmer", body_lag=0.1).fit(_table(c, 0.1))) for c in (15, 60)]
    assert errors[1] < 0.025 and errors[1] < 0.6 * errors[0]


def test_no_lag_is_todays_fit_exactly():
    table = _table(30, 0.0)
    today = LocalModel(cost="swimmer", body_lag=None).fit(table)
    for lag in (0.0, "fit", "auto"):
        model = LocalModel(cost="swimmer", body_lag=lag).fit(table)
        assert model.body_lag_.cycles == 0.0
        np.testing.assert_array_equal(model.connection_.fit_.fourier, today.connection_.fit_.fourier)
    fitted = LocalModel(cost="swimmer", body_lag="auto").fit(table).body_lag_
    assert fitted.rule.startswith("not significant") and abs(fitted.estimate) < 3 * fitted.std_error
    assert today.body_lag_.rule == "off" and today.quality_["body_lag"]["cycles"] == 0.0
    off = LocalModel(cost="swimmer", body_lag="off").fit(table)
    assert off.body_lag_.rule == "off"
    np.testing.assert_array_equal(off.connection_.fit_.fourier, today.connection_.fit_.fourier)


def test_auto_keeps_the_noise_correction_of_a_lag_free_tracked_recording():
    """A tracked recording of the lag-free body (30 samples per cycle, 0.03 rad): "auto" finds no lag and fits
    exactly what the model without a lag model fits, the tracking-noise correction included; "fit" (the
    lag model asked for) drops the correction, and a named shape_noise makes "auto" yield."""
    frame = simulate(
        THREE, Gait(PAR, P0), 40, seed=2, samples_per_cycle=30, shape_noise=0.03, pose_noise=(0.003, 0.003, 0.03)
    )
    table = from_frame(frame)
    none = LocalModel(cost="swimmer", body_lag=None).fit(table)
    auto = LocalModel(cost="swimmer", body_lag="auto").fit(table)
    assert none.shape_noise_ is not None  # the noise is detected and corrected
    assert auto.body_lag_.cycles == 0.0 and auto.body_lag_.estimate is not None
    np.testing.assert_array_equal(auto.shape_noise_, none.shape_noise_)
    np.testing.assert_array_equal(auto.connection_.fit_.fourier, none.connection_.fit_.fourier)
    assert LocalModel(cost="swimmer", body_lag="fit").fit(table).shape_noise_ is None
    named = LocalModel(cost="swimmer", body_lag="auto", shape_noise=0.03).fit(table)
    assert named.body_lag_.rule == "off" and named.shape_noise_ is not None


def test_auto_gives_no_lag_model_where_the_estimate_cannot_run():
    """Irregular sampling: "fit" refuses the recording, "auto" fits it without a lag model and says why."""
    frame = simulate(THREE, Gait(PAR, P0), 12, seed=1)
    frame = frame.drop(index=frame.index[3::7]).reset_index(drop=True)  # irregular sampling
    table = from_frame(frame)
    with pytest.raises(InputError, match="regular sampling"):
        LocalModel(cost="swimmer", body_lag="fit").fit(table)
    auto = LocalModel(cost="swimmer", body_lag="auto").fit(table)
    assert auto.body_lag_.cycles == 0.0 and auto.body_lag_.rule.startswith("not estimated")
    none = LocalModel(cost="swimmer", body_lag=None).fit(table)
    np.testing.assert_array_equal(auto.connection_.fit_.fourier, none.connection_.fit_.fourier)


def test_named_lag_is_used_as_given():
    model = LocalModel(cost="swimmer", body_lag=0.1).fit(_table(8, 0.1))
    assert model.body_lag_.rule == "named" and model.body_lag_.cycles == 0.1 and model.body_lag_.estimate is None
    assert model.quality_["body_lag"]["interval_95"] is None


def test_lag_settings_are_read_as_given():
    assert [check_lag(v) for v in ("auto", "fit", "off", None, 0.1, 0)] == ["auto", "fit", None, None, 0.1, 0.0]


@pytest.mark.parametrize("bad", [-0.1, 11.0, "Auto", "yes", True, float("nan")])
def test_bad_lag_is_refused(bad):
    with pytest.raises(InputError, match="body_lag must be"):
        check_lag(bad)
    with pytest.raises(InputError, match="body_lag must be"):
        LocalModel(body_lag=bad).fit(_table(8, 0.0))


def test_lag_needs_regular_sampling_and_no_noise_correction():
    t = np.cumsum(np.r_[0.0, np.full(20, 0.1), np.full(20, 0.13)])
    with pytest.raises(InputError, match="regular sampling"):
        smooth_per_trial(t, np.zeros(t.size, dtype=int), np.zeros((t.size, 1)))
    with pytest.raises(InputError, match=f"at least {LAG_WINDOW} samples"):
        smooth_per_trial(t[:5], np.zeros(5, dtype=int), np.zeros((5, 1)))
    with pytest.raises(InputError, match="lag and shape_noise"):
        LocalModel(cost="swimmer", body_lag="fit", shape_noise=0.01).fit(_table(8, 0.0))


def test_optimizer_reports_the_lag_of_each_trial():
    opt = GaitOptimizer(PAR, P0, cost="swimmer", body_lag="fit")
    gait = opt.ask()
    report = opt.tell(simulate(THREE, gait, 15, seed=3, departures=Departures(lag_cycles=0.1))).to_dict()
    assert report["body_lag"]["rule"] == "fitted" and abs(report["body_lag"]["cycles"] - 0.1) < 0.01


def test_lagged_model_efficiency_is_the_lagging_bodys_and_its_gradient_exact():
    """A lag-aware model moves its quasi-static steps through the fitted lag's periodic steady state
    (ModelField.mix), as the lagging body does (gaitlab.bodies.Body, closed form): at 9 links (serpenoid
    0.6, one wave) the lag raises the true efficiency by 1.8 % and turns its gradient (cosine 0.92 with the
    quasi-static body's); the model with the lag is within 1 % of the body's efficiency (measured 0.995)
    where the quasi-static model is 2.2 % off, and its gradient is the closer one. The gradient through the
    mix is exact (finite differences), and a lag -> 0 is the quasi-static model."""
    from gaitlab.bodies import Body
    from gaitlab.efficiency import ModelField, align_phase, efficiency, efficiency_and_gradient

    nine = Swimmer(9)
    par, p = parse_gait_spec("serpenoid:0.6,-1", 8)
    body = Body(nine, Departures(lag_cycles=0.1))
    truth, quasi_static = efficiency_and_gradient(body, par, p), efficiency_and_gradient(nine, par, p)
    frame = simulate(nine, Gait(par, p), 30, seed=0, departures=Departures(lag_cycles=0.1))
    model = LocalModel(cost="swimmer", body_lag=0.1).fit(from_frame(frame))
    field = ModelField(model, align_phase(model, par, p))
    mixed = efficiency_and_gradient(field, par, p)
    field.lag_cycles = 0.0
    plain = efficiency_and_gradient(field, par, p)

    def cosine(a, b):
        return a @ b / np.linalg.norm(a) / np.linalg.norm(b)

    assert truth.efficiency / quasi_static.efficiency > 1.015
    assert abs(mixed.efficiency / truth.efficiency - 1) < 0.01 < abs(plain.efficiency / truth.efficiency - 1) - 0.01
    assert mixed.efficiency / plain.efficiency == pytest.approx(truth.efficiency / quasi_static.efficiency, abs=0.003)
    assert cosine(mixed.gradient, truth.gradient) > cosine(plain.gradient, truth.gradient) + 0.03
    field.lag_cycles = 1e-6
    assert efficiency(field, par, p) == pytest.approx(plain.efficiency, rel=1e-5)
    field.lag_cycles = 0.1
    h = 1e-6
    for i in (0, 1, 3, 9, 20):
        e = np.zeros_like(p)
        e[i] = h
        up, down = efficiency(field, par, np.stack([p + e, p - e]))
        assert mixed.gradient[i] == pytest.approx((up - down) / (2 * h), rel=1e-5, abs=1e-9)


def test_replicates_of_a_lagged_model_carry_its_lag():
    """ReplicateFields evaluates every bootstrap replicate of a lag-aware model as ModelField does (the lag
    in the efficiency), and refuses to stack models of different lags."""
    from gaitlab.efficiency import ModelField, ReplicateFields, align_phase, efficiency

    model = LocalModel(cost="swimmer", body_lag="auto").fit(_table(15, 0.1))
    assert model.body_lag_.rule == "fitted"
    offset = align_phase(model, PAR, P0)
    reps = model.replicates(np.random.default_rng(0).integers(0, 3, size=(3, model.n_units_)).astype(float))
    together = efficiency(ReplicateFields(reps, offset), PAR, P0)
    alone = [efficiency(ModelField(rep, offset), PAR, P0) for rep in reps]
    np.testing.assert_allclose(together, alone, rtol=1e-10)
    unlagged = ModelField(reps[0], offset)
    unlagged.lag_cycles = 0.0
    assert abs(efficiency(unlagged, PAR, P0) - alone[0]) > 1e-4 * abs(alone[0])
    from dataclasses import replace

    other = replace(reps[1], body_lag_=replace(reps[1].body_lag_, cycles=0.0))
    assert not ReplicateFields.stackable([reps[0], other])


def test_pooled_lag_is_the_median_of_the_significant_estimates_when_most_are():
    """Made-up estimates (cycles, se): a drifting tail does not move the median; a lag-free body's single
    false detection is outvoted; half significant is enough; no significant estimate, no lag."""
    lagging = [(0.10, 0.001), (0.102, 0.001), (0.099, 0.002), (0.17, 0.002), (0.30, 0.003)]
    assert pooled_lag(lagging) == (0.102, "pooled: median of 5 significant estimates")
    free = [(0.001, 0.002), (-0.003, 0.002), (0.02, 0.005), (0.0, None), (0.001, 0.001)]
    tau, rule = pooled_lag(free)
    assert tau == 0.0 and rule.startswith("not significant in 4 of 5")
    assert pooled_lag([(0.1, 0.01), (0.02, 0.01)])[0] == 0.1  # half: used (0.02 is below LAG_Z se)
    assert LAG_Z * 0.01 > 0.02 and pooled_lag([(0.02, 0.01)])[0] == 0.0


def test_optimizer_pools_the_lag_over_its_trials():
    """After two trials of a lagging body the third model's lag is the median of the three estimates, and
    each trial reports its own estimate."""
    opt = GaitOptimizer(PAR, P0, cost="swimmer", body_lag="auto")
    for i in range(3):
        opt.tell(simulate(THREE, opt.ask(), 12, seed=10 + i, departures=Departures(lag_cycles=0.1)))
    lags = [h["body_lag"] for h in opt.history]
    assert lags[0]["rule"] == "fitted" and lags[2]["rule"] == "pooled: median of 3 significant estimates"
    assert lags[2]["cycles"] == pytest.approx(np.median([b["estimate"] for b in lags]), abs=1e-12)
    assert all(abs(b["estimate"] - 0.1) < 0.01 for b in lags)
