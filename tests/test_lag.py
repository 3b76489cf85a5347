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
    LagRegression,
    check_lag,
    integrate_per_trial,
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
    today = LocalModel(cost="swimmer").fit(table)
    for lag in (0.0, "fit"):
        model = LocalModel(cost="swimmer", body_lag=lag).fit(table)
        assert model.body_lag_.cycles == 0.0
        np.testing.assert_array_equal(model.connection_.fit_.fourier, today.connection_.fit_.fourier)
    fitted = LocalModel(cost="swimmer", body_lag="fit").fit(table).body_lag_
    assert fitted.rule.startswith("not significant") and abs(fitted.estimate) < 3 * fitted.std_error
    assert today.body_lag_.rule == "off" and today.quality_["body_lag"]["cycles"] == 0.0


def test_named_lag_is_used_as_given():
    model = LocalModel(cost="swimmer", body_lag=0.1).fit(_table(8, 0.1))
    assert model.body_lag_.rule == "named" and model.body_lag_.cycles == 0.1 and model.body_lag_.estimate is None
    assert model.quality_["body_lag"]["interval_95"] is None


@pytest.mark.parametrize("bad", [-0.1, 11.0, "auto", True, float("nan")])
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
