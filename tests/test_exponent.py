"""The power exponent fit (gaitlab.exponent), the power-law measured cost (metric.PowerLawCost) and the
measured efficiency in the model's cost, against independent truth: synthetic powers of known degree, the
modified simulator's drag exponent, closed-form cycle costs, and the eigenvalues of a projected metric."""

from types import SimpleNamespace

import numpy as np
import pytest

from gaitlab.bodies import Departures
from gaitlab.efficiency import measured_cycles
from gaitlab.exponent import PowerExponent, check_exponent
from gaitlab.gaits import Gait, parse_gait_spec
from gaitlab.metric import IdentityCost, PowerLawCost
from gaitlab.model import LocalModel
from gaitlab.simulate import simulate
from gaitlab.swimmer import Swimmer
from gaitlab.table import from_frame


def simulated(departures=None, seed=0, cycles=30):
    par, p = parse_gait_spec("circle:1", 2)
    return simulate(Swimmer(3), Gait(par, p), cycles, seed=seed, departures=departures)


def trial(departures=None, seed=0, cycles=30):
    return from_frame(simulated(departures, seed, cycles))


@pytest.fixture(scope="module")
def frame():
    return simulated()


@pytest.fixture(scope="module")
def ideal(frame):
    table = from_frame(frame)
    return table, LocalModel(cost="identity").fit(table)


@pytest.mark.parametrize("k", [2.0, 2.7, 3.5])
def test_exponent_of_a_synthetic_power_law_is_recovered(ideal, k):
    # P = (r_dot^T M0 r_dot)^(k/2) exactly: only the right k makes P^(2/k) a quadratic form
    table, model = ideal
    M0 = np.array([[2.0, 0.3], [0.3, 1.0]])
    rdot = table.shape_velocities()
    power = np.einsum("ni,ij,nj->n", rdot, M0, rdot) ** (k / 2)
    fit = PowerExponent().fit(model.phase_, table.shapes(), rdot, power, model.cycle_)
    assert fit.exponent_ == pytest.approx(k, abs=0.01)
    assert fit.interval_[0] <= k + 0.01 and fit.interval_[1] >= k - 0.01


def test_exponent_of_the_quadratic_drag_body_is_three():
    table = trial(Departures(drag_exponent=3.0), seed=1)
    model = LocalModel(cost="measured").fit(table)
    assert model.cost_.exponent == pytest.approx(3.0, abs=0.03)
    info = model.quality_["cost"]["power_exponent"]
    assert info["fitted"] and info["interval"][0] <= info["value"] <= info["interval"][1]


def test_a_named_exponent_is_used_and_checked(ideal):
    table, _ = ideal
    model = LocalModel(cost="measured", power_exponent=2.0).fit(table)
    assert model.cost_.exponent == 2.0 and model.quality_["cost"]["power_exponent"] == {"value": 2.0, "fitted": False}
    # k = 2 named: the metric is the one of P itself (the projection leaves a positive definite M unchanged)
    if model.cost_.projection_["projected_phases"] == 0:
        phi = np.linspace(0, 2 * np.pi, 9)
        r = model.cycle_.shape(phi) + 0.01
        assert np.allclose(model.cost_.metric(r, phi), model.metric_.metric_at(r, phi))
    for bad in (1.0, "3", np.nan, True):
        with pytest.raises(ValueError, match="power_exponent"):
            check_exponent(bad)
    with pytest.raises(ValueError, match="power_exponent"):
        LocalModel(cost="measured", power_exponent=0.5).fit(table)


def test_power_law_cost_projects_an_indefinite_metric():
    # M(phi) = diag(1, -0.01 + 0.02 cos phi): indefinite where cos phi < 0.5; floor = 1e-3 x largest (1)
    def coefficients(phi):
        phi = np.asarray(phi, float)
        M = np.zeros(phi.shape + (2, 2))
        M[..., 0, 0] = 1.0
        M[..., 1, 1] = -0.01 + 0.02 * np.cos(phi)
        return SimpleNamespace(M=M, dM=np.zeros(phi.shape + (2, 2, 2)))

    reg = SimpleNamespace(
        fit_=object(),
        dim_=2,
        coefficients=coefficients,
        cycle_=SimpleNamespace(shape=lambda phi: np.zeros(np.shape(phi) + (2,))),
        phase_bins_=np.zeros(8),
        smoothing_order_=0,
        ridge_=0.0,
        min_eigenvalue_=-0.03,
    )
    with pytest.warns(UserWarning, match="not positive definite"):
        cost = PowerLawCost(reg, exponent=3.0)
    grid = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    assert cost.projection_["projected_phases"] == int(np.sum(-0.01 + 0.02 * np.cos(grid) < 1e-3))
    assert cost.projection_["min_eigenvalue"] == pytest.approx(-0.03, abs=1e-4)
    M = cost.metric(np.zeros((64, 2)), grid)
    assert np.linalg.eigvalsh(M).min() >= 1e-3 * (1 - 1e-12)
    kept = -0.01 + 0.02 * np.cos(grid) >= 1e-3
    assert np.allclose(M[kept, 1, 1], (-0.01 + 0.02 * np.cos(grid))[kept])  # positive definite phases unchanged
    assert cost.to_dict()["power_exponent"] == {"value": 3.0, "fitted": False}


def test_measured_cost_is_time_at_unit_power(ideal, frame):
    # a constant power P0 over a cycle of duration T costs P0^(1/k) T
    table, model = ideal
    base = measured_cycles(table, model.phase_, "x", SimpleNamespace(exponent=3.0), source="power")
    constant = frame.copy()
    constant["power"] = 8.0
    const = from_frame(constant)
    cycles = measured_cycles(const, model.phase_, "x", SimpleNamespace(exponent=3.0), source="power")
    t = table.times()
    starts = np.flatnonzero(np.diff(np.floor(model.phase_ / (2 * np.pi))) > 0) + 1
    assert np.allclose(cycles.cost, 2.0 * np.diff(t[starts]))  # 8^(1/3) = 2
    assert np.allclose(cycles.displacement, base.displacement)


def test_measured_efficiency_under_a_hypothesis_uses_the_shape_velocities(ideal):
    # identity cost: the cycle cost is the integral of |r_dot| dt, not of sqrt(P)
    table, model = ideal
    cycles = measured_cycles(table, model.phase_, "x", IdentityCost(2), source="cost")
    speed = np.linalg.norm(table.shape_velocities(), axis=1)
    t = table.times()
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(t))])
    starts = np.flatnonzero(np.diff(np.floor(model.phase_ / (2 * np.pi))) > 0) + 1
    assert np.allclose(cycles.cost, np.diff(cum[starts]))
    power_based = measured_cycles(table, model.phase_, "x", IdentityCost(2), source="power")
    assert abs(power_based.efficiency / cycles.efficiency - 1) > 0.1
    with pytest.raises(ValueError, match="source"):
        measured_cycles(table, model.phase_, "x", IdentityCost(2), source="both")


def test_separate_ridge_metric_matches_the_swimmer_metric_along_the_cycle(ideal):
    # independent truth: the simulated swimmer's own M(theta(phi)); the fitted layout is eq. 24's
    from gaitlab.metric import SeparateRidgeMetricRegression

    table, model = ideal
    reg = SeparateRidgeMetricRegression(backfit=1).fit(
        model.phase_, table.shapes(), table.shape_velocities(), table.power(), model.cycle_
    )
    phi = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    M_true = Swimmer(3).metric(model.cycle_.shape(phi))
    M = reg.coefficients(phi).M
    assert np.linalg.norm(M - M_true) / np.linalg.norm(M_true) < 0.02
    predicted = reg.predict(model.phase_, table.shapes(), table.shape_velocities())
    assert np.allclose(table.power() - predicted, reg.residuals_, atol=1e-9 * np.abs(table.power()).max())
    assert reg.dm_ridge_ >= 0 and set(reg.signal_to_noise_) == {"M", "dM"}


def test_separate_ridge_metric_of_a_constant_quadratic_power_has_no_shape_derivative(ideal):
    from gaitlab.metric import SeparateRidgeMetricRegression

    table, model = ideal
    M0 = np.array([[2.0, 0.3], [0.3, 1.0]])
    rdot = table.shape_velocities()
    power = np.einsum("ni,ij,nj->n", rdot, M0, rdot)
    reg = SeparateRidgeMetricRegression().fit(model.phase_, table.shapes(), rdot, power, model.cycle_)
    co = reg.coefficients(np.linspace(0, 2 * np.pi, 8, endpoint=False))
    assert np.allclose(co.M, M0, atol=1e-3 * np.abs(M0).max())
    assert np.abs(co.dM).max() < 1e-3


def test_homogeneous_features_are_the_products_of_their_definition():
    # rows [1, rdot_i rdot_j (i <= j), delta_k rdot_i rdot_j (k outermost)], written out by loops
    from gaitlab.exponent import homogeneous_features, homogeneous_unknowns

    rng = np.random.default_rng(3)
    delta, r_dot = rng.normal(size=(2, 5, 3)), rng.normal(size=(2, 5, 3))
    pairs = [(i, j) for i in range(3) for j in range(i, 3)]
    for a in range(2):
        for n in range(5):
            quad = [r_dot[a, n, i] * r_dot[a, n, j] for i, j in pairs]
            row = [1.0] + quad + [delta[a, n, k] * q for k in range(3) for q in quad]
            np.testing.assert_array_equal(homogeneous_features(delta, r_dot)[a, n], row)
    assert homogeneous_features(delta, r_dot).shape == (2, 5, homogeneous_unknowns(3))


def test_stacked_replicate_metrics_are_each_replicates_projection(ideal):
    # replicates of a measured metric with a floor above the smallest eigenvalue at some phases and below
    # it at others (the median over phases of smallest / largest eigenvalue): the stacked M(theta(phi)) of
    # all replicates is each cost's own metric there, and that is the eigenvalue clip of its definition
    # (V max(w, floor) V^T), M itself where no eigenvalue is below the floor (to rounding: a replicate
    # projected anywhere is rebuilt from its eigenvectors at every phase)
    import warnings

    from gaitlab.metric import SeparateRidgeMetricRegression, stacked_metric_fourier

    table, model = ideal
    reg = SeparateRidgeMetricRegression().fit(
        model.phase_, table.shapes(), table.shape_velocities(), table.power(), model.cycle_, units=model.cycle_units_
    )
    phi = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    w = np.linalg.eigvalsh(reg.coefficients(phi).M)
    floor = float(np.median(w[:, 0]) / w.max())
    weights = np.random.default_rng(4).poisson(1.0, (6, reg.n_units_)).astype(float)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        costs = [PowerLawCost(rep, 2.0, floor=floor) for rep in reg.replicates(weights)]
    theta = model.cycle_.shape(phi)
    _, stacked, _ = stacked_metric_fourier(costs, phi)
    raw = np.stack([c.regression.coefficients(phi).M for c in costs])
    floors = np.array([c._minimum for c in costs])[:, None]
    w, V = np.linalg.eigh(raw)
    low = w.min(-1) < floors
    assert low.any() and not low.all()  # both kinds of phase are compared
    clipped = np.einsum("bkij,bkj,bklj->bkil", V, np.maximum(w, floors[..., None]), V)
    np.testing.assert_allclose(stacked, clipped, rtol=0, atol=1e-13 * np.abs(raw).max())
    np.testing.assert_allclose(stacked[~low], raw[~low], rtol=0, atol=1e-14 * np.abs(raw).max())
    for b, cost in enumerate(costs):
        np.testing.assert_allclose(stacked[b], cost.metric(theta, phi), rtol=0, atol=1e-14 * np.abs(raw).max())
    assert np.linalg.eigvalsh(stacked).min(-1).min() >= floors.min() * (1 - 1e-12)


def test_hermite_gram_is_unbiased_for_the_noise_free_normal_matrix():
    # independent truth: the noise-free Gram matrix of known z; the Hermite estimates from z plus Gaussian
    # noise average to it (to their Monte Carlo error), the raw noisy Gram does not
    from gaitlab.exponent import hermite_gram, homogeneous_exponents, homogeneous_features

    rng = np.random.default_rng(5)
    d, n, draws = 2, 40, 4000
    z = rng.normal(size=(n, 2 * d))
    variances = np.array([0.02, 0.03, 0.2, 0.1])
    exps = homogeneous_exponents(d)
    clean = homogeneous_features(z[:, :d], z[:, d:])
    np.testing.assert_allclose(np.prod(z[:, None, :] ** exps[None], axis=-1), clean)  # the exponents are the design's
    groups = np.zeros(n, dtype=int)
    truth = clean.T @ clean
    grams, raw = [], []
    for _ in range(draws):
        zn = z + rng.normal(size=z.shape) * np.sqrt(variances)
        grams.append(hermite_gram(zn, exps, variances, groups, 1)[0])
        x = homogeneous_features(zn[:, :d], zn[:, d:])
        raw.append(x.T @ x)
    grams, raw = np.array(grams), np.array(raw)
    se = grams.std(axis=0) / np.sqrt(draws)
    assert np.all(np.abs(grams.mean(axis=0) - truth) <= 4.5 * se + 1e-9)
    assert np.abs(raw.mean(axis=0) - truth).max() > 20 * se.max()  # the noise biases the raw Gram
    np.testing.assert_allclose(hermite_gram(z, exps, np.zeros(2 * d), groups, 1)[0], truth, rtol=1e-12)


def test_exponent_under_tracking_noise_is_corrected_toward_the_bodys():
    # independent truth: the simulator's drag exponent (2 ideal, 3 quadratic drag); 0.03 rad at 30 samples per
    # cycle puts the least-squares fit near the candidate grid's top (4.2-4.5), the corrected fit within 0.35
    par, p = parse_gait_spec("pair:0,1", 2)
    noise = dict(samples_per_cycle=30, shape_noise=0.03, pose_noise=(0.003, 0.003, 0.03))
    for k in (2.0, 3.0):
        frame = simulate(Swimmer(3), Gait(par, p), 30, seed=0, departures=Departures(drag_exponent=k), **noise)
        table = from_frame(frame)
        corrected = LocalModel(cost="measured").fit(table)
        info = corrected.quality_["cost"]["power_exponent"]
        assert abs(info["value"] - k) < 0.35 and "tracking noise" in info["method"]
        assert corrected.cost_.exponent_fit.noise_corrected_
        plain = LocalModel(cost="measured", shape_noise=None).fit(table)
        assert abs(plain.cost_.exponent - k) > 1.0
