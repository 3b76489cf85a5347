"""Tracking (measurement) noise: its level from the data, and the connection fit's correction, against the
simulator's known noise level and the swimmer's known connection."""

import warnings

import numpy as np
import pytest
import scipy.linalg

from gaitlab.connection import RELIABILITY_Z, ConnectionRegression, reliability_floor
from gaitlab.errors import InputError
from gaitlab.gaits import Gait, parse_gait_spec
from gaitlab.model import LocalModel
from gaitlab.simulate import simulate
from gaitlab.studies.simulated import cached_true_optimum
from gaitlab.swimmer import Swimmer
from gaitlab.table import validate
from gaitlab.tracking_noise import NOISE_Z, derivative_noise_gain, second_difference_variance

PHI = np.linspace(0, 2 * np.pi, 64, endpoint=False)


def optimum_table(cycles: int, seed: int, shape_noise: float, samples_per_cycle: int = 30, scale: float = 1.0):
    popt, _ = cached_true_optimum(3, "pair:0,1")
    par0, _ = parse_gait_spec("pair:0,1", 2)
    pose = (shape_noise / 10, shape_noise / 10, shape_noise)
    gait = Gait(par0, scale * popt)
    frame = simulate(
        Swimmer(3), gait, cycles, seed=seed, samples_per_cycle=samples_per_cycle, shape_noise=shape_noise,
        pose_noise=pose,
    )  # fmt: skip
    return validate(frame, frame.attrs["gaitlab"]).trials()[0]


def fit(table, **options) -> LocalModel:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return LocalModel(cost="swimmer", **options).fit(table)


def test_second_differences_separate_white_noise_from_a_random_walk_and_smooth_motion():
    rng = np.random.default_rng(0)
    n, sigma = 20_000, 0.02
    t = np.arange(n) * 0.2
    walk = np.cumsum(0.01 * rng.normal(size=(n, 2)), axis=0)  # Brownian-like, variance 1e-4 per step
    smooth = 0.05 * np.column_stack([np.sin(0.3 * t), np.cos(0.7 * t)])
    e = walk + smooth + sigma * rng.normal(size=(n, 2))
    np.testing.assert_allclose(second_difference_variance(e), sigma**2, rtol=0.06)
    assert np.all(np.abs(second_difference_variance(walk + smooth)) < 0.03 * sigma**2)  # no white noise: ~0


@pytest.mark.parametrize("sigma", [0.01, 0.03])
def test_noise_level_recovers_the_simulated_tracking_noise(sigma):
    model = fit(optimum_table(60, 11, sigma))
    level = model.tracking_noise_
    assert level.detected and level.z > NOISE_Z
    se = (level.high - level.low) / (2 * 1.96)  # the interval's standard error
    assert np.all(np.abs(level.sigma - sigma) < np.minimum(2.5 * se, 0.25 * sigma))
    np.testing.assert_allclose(model.shape_noise_, level.sigma)  # corrected for the estimate
    assert model.quality_["tracking_noise"]["estimate"]["detected"] is True


@pytest.mark.parametrize("samples_per_cycle", [30, 200])
def test_clean_recordings_show_no_noise_and_are_fitted_exactly_as_without_the_option(samples_per_cycle):
    table = optimum_table(30, 3, 0.0, samples_per_cycle)
    auto, off = fit(table), fit(table, shape_noise=None)
    assert not auto.tracking_noise_.detected and auto.shape_noise_ is None
    assert auto.tracking_noise_.low.max() < 0.003  # the interval reaches down to (about) no noise
    for a, b in zip(auto.coefficients(PHI), off.coefficients(PHI), strict=True):
        np.testing.assert_array_equal(a, b)


def test_bad_shape_noise_settings_are_refused_by_name():
    table = optimum_table(10, 0, 0.0)
    for bad in ("loud", -0.1, float("nan")):
        with pytest.raises(InputError, match="shape_noise"):
            fit(table, shape_noise=bad)


def _a_ratio(model: LocalModel) -> float:
    """The fitted A along the fitted cycle projected on the swimmer's: 1 without attenuation."""
    A = Swimmer(3).connection(model.cycle_.shape(PHI))
    return float(np.sum(model.coefficients(PHI).A * A) / np.sum(A * A))


@pytest.mark.slow
def test_the_correction_removes_the_attenuation_of_A_and_its_error_shrinks_with_cycles():
    """3-link optimum, 30 samples per cycle, 0.03 rad: least squares keeps A at about 0.6 of the swimmer's
    however long the recording; the corrected fit's A is about 1, its spread over seeds falling with the
    cycles (4 seeds per length)."""
    ratios = {}
    for cycles in (60, 240):
        tables = [optimum_table(cycles, 100 + s, 0.03) for s in range(4)]
        ratios[cycles] = (
            np.array([_a_ratio(fit(t, shape_noise=None)) for t in tables]),
            np.array([_a_ratio(fit(t)) for t in tables]),
        )
    for ls, corrected in ratios.values():
        assert ls.mean() < 0.8  # attenuated, at every length
        assert abs(corrected.mean() - 1) < 0.5 * abs(ls.mean() - 1)
    assert abs(ratios[240][1].mean() - 1) < 0.15
    assert np.abs(ratios[240][1] - 1).mean() < np.abs(ratios[60][1] - 1).mean() + 0.05


def _corrected_refit_change(model: LocalModel, table, u: int) -> tuple[np.ndarray, np.ndarray]:
    """The change of the connection's Fourier coefficients when cycle u is left out: by a corrected refit on
    the recording without it (same bins, window, smoothing order, ridge and noise; its own reliability floor)
    and by the fit's replicate with weight 0 on u."""
    con = model.connection_
    var = model.shape_noise_**2
    noise = (var, var * derivative_noise_gain(table))
    r, r_dot, xi, units = table.shapes(), table.shape_velocities(), table.body_velocities(), model.cycle_units_
    keep = units != u
    refit = ConnectionRegression(
        phase_bins=con.phase_bins_.size,
        window=con.window_,
        smoothing_order=con.smoothing_order_,
        ridge=con.ridge_,
        diagnostics=False,
    ).fit(
        model.phase_[keep],
        r[keep],
        r_dot[keep],
        xi[keep],
        model.cycle_,
        units=np.unique(units[keep], return_inverse=True)[1],
        noise=noise,
    )
    weights = np.ones((1, model.n_units_))
    weights[0, u] = 0.0
    return con.fit_.fourier - refit.fit_.fourier, con.fit_.fourier - con.bootstrap_coefficients(weights)[0]


def test_a_corrected_fits_replicate_leaving_a_cycle_out_is_the_corrected_refit_without_it():
    """The jackknife influences of the noise-corrected connection (connection._corrected_influence) against
    the independent truth, a corrected refit on the recording without that cycle (same bins, window,
    smoothing order, ridge and noise): equal up to the refit's recomputed column scales (ridge 1e-5)."""
    table = optimum_table(30, 5, 0.03)
    model = fit(table)
    for u in (0, 11, model.n_units_ - 1):
        change, replicate_change = _corrected_refit_change(model, table, u)
        assert np.linalg.norm(change) > 0.03 * np.linalg.norm(model.connection_.fit_.fourier)  # a cycle matters
        assert np.linalg.norm(replicate_change - change) < 1e-3 * np.linalg.norm(change)


@pytest.mark.parametrize("seed", [155354277, 1377655659])
def test_where_the_reliability_floor_binds_a_cycle_left_out_is_its_corrected_refit(seed):
    """At half amplitude (3 links, 30 cycles, 0.03 rad; the calibration's simulations of seeds 4 and 5) the
    reliability floor holds weak directions, and a cycle that carries much of one's signal leaves it below
    its sampling error: the refit without it floors it again. The most influential cycle's replicate against
    that refit (independent truth): equal to 1e-3. With the whole fit's floor kept (the earlier replicates)
    its change was 13-25 x the refit's on the gradient and 7-22 x the median cycle's."""
    table = optimum_table(30, seed, 0.03, scale=0.5)
    model = fit(table)
    assert model.shape_noise_ is not None
    influence = model.connection_.fit_.units.influence
    sizes = np.sqrt((influence**2).reshape(model.n_units_, -1).sum(1))
    u = int(np.argmax(sizes))
    change, replicate_change = _corrected_refit_change(model, table, u)
    assert np.linalg.norm(replicate_change - change) < 1e-3 * np.linalg.norm(change)
    assert sizes.max() < 6 * np.median(sizes)  # no one cycle carries the replicates' spread


def test_the_reliability_floor_raises_only_the_directions_the_data_do_not_show():
    """reliability_floor against closed form: a design whose centred covariance C and noise-corrected C_hat
    have known generalized eigenvalues (reliabilities) 0.9 and 0.01 along known directions; after the floor
    they are 0.9 and RELIABILITY_Z sqrt(2 / n), and a design with both above the floor is left alone."""
    rng = np.random.default_rng(4)
    n = 200.0
    level = RELIABILITY_Z * np.sqrt(2.0 / n)
    L = rng.normal(size=(2, 2)) + 2 * np.eye(2)
    V = np.linalg.qr(rng.normal(size=(2, 2)))[0]
    mean = np.array([0.3, -0.2])

    def gram(reliabilities):
        C = L @ L.T
        C_hat = L @ V @ np.diag(reliabilities) @ V.T @ L.T
        out = []
        for cov in (C, C_hat):
            G = np.empty((3, 3))
            G[0, 0], G[0, 1:], G[1:, 0] = n, n * mean, n * mean
            G[1:, 1:] = n * (cov + np.outer(mean, mean))
            out.append(G[None])
        return out, C, C_hat

    (G, G_hat), C, C_hat = gram([0.9, 0.01])
    floor = reliability_floor(G, G_hat, np.array([n]))[0]
    assert np.all(floor[0] == 0) and np.all(floor[:, 0] == 0)  # the intercept is not touched
    raised = scipy.linalg.eigh(C_hat + floor[1:, 1:] / n, C, eigvals_only=True)
    np.testing.assert_allclose(raised, [level, 0.9], rtol=1e-9)
    (G, G_hat), *_ = gram([0.9, 0.5])
    np.testing.assert_array_equal(reliability_floor(G, G_hat, np.array([n])), 0.0)
