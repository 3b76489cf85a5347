"""LimitCycle against synthetic cycles with known Fourier coefficients and known noise."""

import warnings

import numpy as np
import pytest

from gaitlab.cycle import LimitCycle
from gaitlab.fourier import fourier_derivative_design, fourier_design
from gaitlab.phase import cycle_groups

ORDER = 3
# a known order-3 cycle in d = 2 (rows: constant, cos1, sin1, cos2, sin2, cos3, sin3)
COEF = np.array([[0.2, -0.1], [1.0, 0.1], [0.0, 0.8], [0.3, -0.2], [-0.2, 0.25], [0.15, 0.0], [0.0, -0.12]])


def samples(seed: int, cycles: int = 40, spc: int = 100, sigma_r: float = 0.1, sigma_v: float = 0.1):
    """Phase along `cycles` cycles (unwrapped, slightly jittered), noisy r and noisy dr/dt at phase rate 2."""
    rng = np.random.default_rng(seed)
    n = cycles * spc
    phase = np.sort(np.linspace(0, 2 * np.pi * cycles, n, endpoint=False) + rng.uniform(0, 2 * np.pi / spc, n))
    rate = 2.0
    r = fourier_design(phase, ORDER) @ COEF + sigma_r * rng.standard_normal((n, 2))
    r_dot = rate * (fourier_derivative_design(phase, ORDER) @ COEF) + sigma_v * rng.standard_normal((n, 2))
    return phase, r, r_dot, rate


GRID = np.linspace(0, 2 * np.pi, 400, endpoint=False)
TRUE = fourier_design(GRID, ORDER) @ COEF


def test_recovers_known_cycle_within_noise_prediction():
    phase, r, r_dot, rate = samples(0)
    cycle = LimitCycle().fit(phase, r, r_dot, rate)
    n, p = len(phase), 2 * ORDER + 1
    # theta0 alone has mean-square error about sigma_r^2 p / n per dimension; the combination is no worse
    bound = 3 * 0.1 * np.sqrt(p / n)
    assert np.sqrt(np.mean((cycle.shape(GRID) - TRUE) ** 2)) < bound
    assert cycle.coefficients_.shape == (2 * cycle.order_ + 1, 2)
    assert cycle.phase_rate_ == pytest.approx(2.0)
    assert cycle.residual_std_ == pytest.approx([0.1, 0.1], rel=0.1)
    assert cycle.rate_residual_std_ == pytest.approx([0.05, 0.05], rel=0.15)  # sigma_v / rate


def test_derivative_is_the_analytic_derivative():
    phase, r, r_dot, rate = samples(1)
    cycle = LimitCycle(order=5).fit(phase, r, r_dot, rate)
    h = 1e-5
    fd = (cycle.shape(GRID + h) - cycle.shape(GRID - h)) / (2 * h)
    assert np.allclose(cycle.derivative(GRID), fd, atol=1e-7)
    true_derivative = fourier_derivative_design(GRID, ORDER) @ COEF
    assert np.sqrt(np.mean((cycle.derivative(GRID) - true_derivative) ** 2)) < 0.02
    assert cycle.shape(np.zeros((4, 3))).shape == (4, 3, 2)


def test_matched_filter_beats_theta0_on_held_out_cycles():
    """Noisy shapes, accurate velocities: the integral of omega carries most of the information."""
    phase, r, r_dot, rate = samples(2, cycles=20, sigma_r=0.3, sigma_v=0.03)
    cycle = LimitCycle(order=ORDER).fit(phase, r, r_dot, rate)
    theta0 = lambda phi: fourier_design(phi, ORDER) @ cycle.theta0_coefficients_  # noqa: E731
    hphase, hr, _, _ = samples(3, cycles=200, sigma_r=0.3, sigma_v=0.03)
    mse_combined = np.mean((hr - cycle.shape(hphase)) ** 2)
    mse_theta0 = np.mean((hr - theta0(hphase)) ** 2)
    assert mse_combined < mse_theta0
    # the constant term comes from theta0 in both; every harmonic must improve a lot
    err_combined = np.sum((cycle.coefficients_[1:] - COEF[1:]) ** 2)
    err_theta0 = np.sum((cycle.theta0_coefficients_[1:] - COEF[1:]) ** 2)
    assert err_combined < 0.1 * err_theta0


@pytest.mark.parametrize("seed", [4, 5])
def test_order_selection_finds_known_order(seed):
    phase, r, r_dot, rate = samples(seed, sigma_r=0.05, sigma_v=0.05)
    cycle = LimitCycle().fit(phase, r, r_dot, rate)
    assert cycle.order_ in (3, 4)
    assert np.argmin(cycle.cv_errors_[1:]) + 1 >= 3  # orders 1, 2 miss real harmonics


def test_wrapped_and_unwrapped_phase_agree():
    phase, r, r_dot, rate = samples(6)
    a = LimitCycle(order=4).fit(phase, r, r_dot, rate)
    b = LimitCycle(order=4).fit(np.mod(phase, 2 * np.pi), r, r_dot, np.full(len(phase), rate))
    assert np.allclose(a.coefficients_, b.coefficients_)
    assert cycle_groups(np.mod(phase, 2 * np.pi)).max() == cycle_groups(phase).max() == 39


def test_reversals_and_pauses_are_left_out_of_omega():
    """Samples whose phase rate is near zero or negative carry no dr/dphi information; they must not spoil it."""
    phase, r, r_dot, _ = samples(10, sigma_r=0.05, sigma_v=0.05)
    rate = np.full(len(phase), 2.0)
    rate[::10] = -0.5  # 10 % of samples: a reversal (r_dot below is still the forward one: garbage there)
    rate[5::10] = 1e-4  # 10 %: a pause
    cycle = LimitCycle(order=ORDER).fit(phase, r, r_dot, rate)
    assert cycle.rate_excluded_fraction_ == pytest.approx(0.2)
    true_derivative = fourier_derivative_design(GRID, ORDER) @ COEF
    assert np.sqrt(np.mean((cycle.derivative(GRID) - true_derivative) ** 2)) < 0.01
    with pytest.raises(ValueError, match="median"):
        LimitCycle(order=ORDER).fit(phase, r, r_dot, -rate)


def test_offset_is_r_minus_theta():
    phase, r, r_dot, rate = samples(7)
    cycle = LimitCycle(order=3).fit(phase, r, r_dot, rate)
    assert np.allclose(cycle.offset(phase, r), r - cycle.shape(phase))
    with pytest.raises(ValueError, match="shape"):
        cycle.offset(phase, r[:, :1])


def test_covariance_recovers_known_per_phase_covariance():
    rng = np.random.default_rng(8)
    n = 40_000
    phase = np.sort(rng.uniform(0, 2 * np.pi * 50, n))

    def chol(phi):
        L = np.zeros(np.shape(phi) + (2, 2))
        L[..., 0, 0] = 0.10 + 0.05 * np.cos(phi)
        L[..., 1, 0] = 0.03 * np.sin(phi)
        L[..., 1, 1] = 0.08 - 0.02 * np.sin(2 * phi)
        return L

    delta = np.einsum("nij,nj->ni", chol(phase), rng.standard_normal((n, 2)))
    r = fourier_design(phase, ORDER) @ COEF + delta
    r_dot = fourier_derivative_design(phase, ORDER) @ COEF
    cycle = LimitCycle(order=ORDER).fit(phase, r, r_dot, 1.0)
    C = cycle.covariance(GRID)
    L = chol(GRID)
    truth = L @ np.swapaxes(L, -1, -2)
    rel = np.linalg.norm(C - truth, axis=(1, 2)) / np.linalg.norm(truth, axis=(1, 2))
    assert rel.max() < 0.15
    assert np.allclose(C, np.swapaxes(C, -1, -2))
    assert np.linalg.eigvalsh(C).min() > 0


def test_bad_input_raises():
    phase, r, r_dot, rate = samples(9, cycles=5)
    with pytest.raises(ValueError, match="r_dot"):
        LimitCycle(order=2).fit(phase, r, r_dot[:-1], rate)
    with pytest.raises(ValueError, match="phase_rate"):
        LimitCycle(order=2).fit(phase, r, r_dot, -1.0)
    bad = r.copy()
    bad[3] = np.nan
    with pytest.raises(ValueError, match="rows 3..3"):
        LimitCycle(order=2).fit(phase, bad, r_dot, rate)
    with pytest.raises(ValueError, match="not fitted"):
        LimitCycle().shape(GRID)


# ------------------------------------------------------------------------- on the simulator
def test_limit_cycle_on_simulator_matches_reference_gait():
    simulate = pytest.importorskip("gaitlab.simulate").simulate
    from gaitlab import gaits
    from gaitlab.phase import Phaser
    from gaitlab.swimmer import Swimmer
    from gaitlab.table import validate

    gait = gaits.Gait(*gaits.circle(1.0, gaits.Fourier(2, 3)))
    frame = simulate(Swimmer(3), gait, 30, seed=21)
    table = validate(frame)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        phaser = Phaser().fit(table)
    phase = phaser.transform(table)
    cycle = LimitCycle().fit(phase, table.shapes(), table.shape_velocities(), phaser.quality_["mean_phase_rate"])
    shift = np.angle(np.mean(np.exp(1j * (phase - frame["phase"].to_numpy()))))  # estimated = true + shift
    fitted = cycle.shape(GRID + shift)
    noise_std = 0.025 / np.sqrt(2 * 0.05)  # stationary std of delta per joint (eq. 18)
    rms = np.sqrt(np.mean((fitted - gait.shape(GRID)) ** 2))
    assert rms < noise_std
    assert cycle.order_ >= 1
    assert np.all(cycle.residual_std_ < 1.5 * noise_std)
    # C(phi) holds the off-cycle noise; the component of delta along the cycle is absorbed by the phase
    # estimate, so the trace lies between about half and all of the stationary 2 sigma^2
    trace = np.median(np.trace(cycle.covariance(GRID), axis1=1, axis2=2))
    assert 0.3 * 2 * noise_std**2 < trace < 1.2 * 2 * noise_std**2


def test_too_few_cycles_for_order_selection_is_a_clear_error():
    phi = np.linspace(0.0, 2.5 * 2 * np.pi, 400)
    r = np.stack([np.cos(phi), np.sin(phi)], axis=-1)
    with pytest.raises(ValueError, match="2.5 cycles of phase.*at least 3"):
        LimitCycle().fit(phi, r, np.stack([-np.sin(phi), np.cos(phi)], axis=-1), 1.0)
    assert LimitCycle(order=1).fit(phi, r, np.stack([-np.sin(phi), np.cos(phi)], axis=-1), 1.0).order_ == 1


@pytest.mark.parametrize("all_rates", [True, False])
def test_order_selection_errors_are_each_orders_held_out_matched_filter(all_rates):
    """cv_errors_ against an explicit refit per order and fold (direct designs of r and of dr/dphi, least
    squares on the other folds, i.i.d. coefficient variances, the matched filter), scored on the fold left
    out; with some samples' phase rate below 10 % of the median (left out of omega) and without."""
    from gaitlab.fourier import fold_labels

    phase, r, r_dot, rate = samples(7, cycles=30, sigma_r=0.1, sigma_v=0.1)
    rates = np.full(len(phase), rate)
    if not all_rates:
        rates[::17] = 0.01  # a pause: these samples' dr/dphi is unusable
    cycle = LimitCycle(max_order=6).fit(phase, r, r_dot, rates)
    use = rates > 0.1 * np.median(rates)
    y = np.where(use[:, None], r_dot / rates[:, None], 0.0)
    phi, folds = np.mod(phase, 2 * np.pi), fold_labels(cycle_groups(phase), 5)
    d = r.shape[1]
    for k in range(1, 7):
        X, D = fourier_design(phi, k), fourier_derivative_design(phi, k)
        p, per_fold = 2 * k + 1, []
        for f in range(5):
            train, test, train_y = folds != f, folds == f, (folds != f) & use
            t0, rss0 = np.linalg.lstsq(X[train], r[train], rcond=None)[:2]
            om, rssw = np.linalg.lstsq(X[train_y], y[train_y], rcond=None)[:2]
            var0 = np.diag(np.linalg.inv(X[train].T @ X[train]))[:, None] * rss0 / (train.sum() - p)
            varw = np.diag(np.linalg.inv(X[train_y].T @ X[train_y]))[:, None] * rssw / (train_y.sum() - p)
            theta, _ = LimitCycle._combine(t0, om, var0, varw)
            err_r = np.sum(np.sum((r[test] - X[test] @ theta) ** 2, 0) / r.var(0)) / test.sum()
            test_y = test & use
            err_y = np.sum(np.sum((y[test_y] - D[test_y] @ theta) ** 2, 0) / y[use].var(0)) / test_y.sum()
            per_fold.append((err_r + err_y) / (2 * d))
        np.testing.assert_allclose(cycle.cv_errors_[k], np.mean(per_fold), rtol=1e-7)
