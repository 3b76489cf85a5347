"""LocalModel on the simulator: held-out accuracy against the swimmer's known connection (sec. 6.1), the
measured metric against the recorded power, evaluate against the swimmer's own cycle evaluation."""

import numpy as np
import pytest

from gaitlab.metric import DiagonalCost, IdentityCost
from gaitlab.model import LocalModel, connection_along_cycle, section61_predictions, spectral_derivative
from gaitlab.simulate import simulate
from gaitlab.studies.accuracy import accuracy_gait
from gaitlab.swimmer import Swimmer
from gaitlab.table import validate

THREE = Swimmer(3)


@pytest.fixture(scope="module")
def trials():
    df = simulate(THREE, accuracy_gait(3), 30, seed=11, trials=2)
    return validate(df, df.attrs["gaitlab"]).trials()


@pytest.fixture(scope="module")
def model(trials):
    return LocalModel().fit(trials[0])


def _r2(pred, truth):
    return 1 - np.sum((pred - truth) ** 2, axis=0) / np.sum((truth - truth.mean(0)) ** 2, axis=0)


def test_heldout_trial_data_driven_beats_template(model, trials):
    pred = section61_predictions(model, trials[1], THREE)
    err = {k: np.sqrt(np.mean((pred[k] - pred["ground_truth"]) ** 2, axis=0)) for k in ("data_driven", "template")}
    assert err["data_driven"][0] <= 0.5 * err["template"][0]
    assert (err["data_driven"] <= 0.5 * err["template"]).all()
    measured = trials[1].body_velocities()
    assert (_r2(pred["data_driven"], measured) > _r2(pred["template"], measured)).all()
    q = model.quality_
    for comp in ("x", "y", "theta"):
        assert q["r2_heldout"]["data_driven"][comp] > q["r2_heldout"]["template"][comp]
        assert q["r2_insample"]["data_driven"][comp] > q["r2_insample"]["template"][comp]
    assert q["metric_r2_heldout"] > 0.99 and q["cost"]["kind"] == "measured"


def test_metric_predicts_cycle_cost_on_heldout_cycles(model, trials):
    test = trials[1]
    phase = model.phaser_.transform(test)
    _, power = model.predict(phase, test.shapes(), test.shape_velocities())
    dt = np.diff(test.times())
    cut = np.flatnonzero(np.diff(np.floor(phase / (2 * np.pi))) > 0) + 1

    def cycle_costs(p):
        s = np.sqrt(np.clip(p, 0, None))
        cum = np.concatenate([[0.0], np.cumsum(0.5 * (s[1:] + s[:-1]) * dt)])
        return np.diff(cum[cut])

    measured, predicted = cycle_costs(test.power()), cycle_costs(power)
    assert measured.size >= 25
    assert np.max(np.abs(predicted / measured - 1)) < 0.02


def test_measured_metric_along_the_cycle_matches_the_swimmer(model):
    phi = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    M_true = THREE.metric(model.cycle_.shape(phi))
    M = model.metric_.coefficients(phi).M
    assert np.linalg.norm(M - M_true) < 0.03 * np.linalg.norm(M_true)
    assert model.quality_["metric"]["signal_to_noise"]["M"] > 10


def test_evaluate_on_the_fitted_cycle_matches_the_swimmer(model):
    K = 256
    shapes = model.cycle_.shape(2 * np.pi * np.arange(K) / K)
    ev = model.evaluate(shapes)
    truth = THREE.evaluate_cycle(np.concatenate([shapes, shapes[:1]]))
    np.testing.assert_allclose(ev.displacement, truth.displacement, atol=0.05 * np.abs(truth.displacement[0]))
    assert ev.cost == pytest.approx(truth.cost, rel=0.02)
    assert ev.efficiency == pytest.approx(ev.displacement[0] / ev.cost)
    batch = model.evaluate(np.stack([shapes, 0.9 * shapes]))
    np.testing.assert_allclose(batch.displacement[0], ev.displacement, rtol=1e-12)
    smaller = THREE.evaluate_cycle(np.concatenate([0.9 * shapes, 0.9 * shapes[:1]]))
    assert batch.cost[1] == pytest.approx(smaller.cost, rel=0.03)
    with pytest.raises(ValueError, match="direction"):
        model.evaluate(shapes, direction="z")


def test_body_velocity_per_phase_on_the_cycle_is_C_over_rate(model):
    phi = np.linspace(0, 2 * np.pi, 50, endpoint=False)
    per_phase = model.body_velocity_per_phase(model.cycle_.shape(phi), model.cycle_.derivative(phi), phi)
    np.testing.assert_allclose(per_phase, model.coefficients(phi).C / model.phase_rate_, rtol=1e-10, atol=1e-14)


def test_spectral_derivative_is_exact_for_trig_polynomials():
    phi = 2 * np.pi * np.arange(64) / 64
    shapes = np.stack([np.sin(3 * phi), np.cos(phi) + 0.5 * np.sin(5 * phi)], axis=-1)
    expected = np.stack([3 * np.cos(3 * phi), -np.sin(phi) + 2.5 * np.cos(5 * phi)], axis=-1)
    np.testing.assert_allclose(spectral_derivative(shapes), expected, atol=1e-10)


def test_hypothesis_costs_tables_without_power_and_pose(trials):
    data = trials[0].data.drop(columns=["power"])
    no_power = validate(data, trials[0].metadata)
    with pytest.raises(ValueError, match="needs a power column"):
        LocalModel().fit(no_power)
    model = LocalModel(cost="identity").fit(no_power)
    r_dot = no_power.shape_velocities()[:10]
    _, power = model.predict(model.phase_[:10], no_power.shapes()[:10], r_dot)
    np.testing.assert_allclose(power, np.sum(r_dot**2, axis=1))
    assert model.metric_ is None and model.quality_["metric_r2_heldout"] is None
    weighted = LocalModel(cost=DiagonalCost([1.0, 4.0])).fit(no_power)
    _, power = weighted.predict(weighted.phase_[:10], no_power.shapes()[:10], r_dot)
    np.testing.assert_allclose(power, r_dot[:, 0] ** 2 + 4 * r_dot[:, 1] ** 2)
    with pytest.raises(ValueError, match="dimension 2"):
        LocalModel(cost=IdentityCost(3)).fit(no_power)
    shape_only = validate(data.drop(columns=["x", "y", "theta", "xi_x", "xi_y", "xi_theta"]), trials[0].metadata)
    with pytest.raises(ValueError, match="no pose"):
        LocalModel(cost="identity").fit(shape_only)
    with pytest.raises(ValueError, match="not fitted"):
        LocalModel().predict(np.zeros(1), np.zeros((1, 2)), np.zeros((1, 2)))


def test_fits_a_list_of_tables(trials):
    model = LocalModel(cost="swimmer").fit(list(trials))
    assert model.phase_.shape == (trials[0].n_rows + trials[1].n_rows,)
    assert model.quality_["cycles"] == pytest.approx(60, abs=2)
    assert model.covariance(np.zeros(3)).shape == (3, 2, 2)


def test_refuses_too_few_cycles_for_nine_links():
    df = simulate(Swimmer(9), accuracy_gait(9), 6, seed=2)
    with pytest.raises(ValueError, match=r"d=8.*need at least \d+ cycles"):
        LocalModel(cost="swimmer").fit(validate(df, df.attrs["gaitlab"]))


def test_connection_along_cycle_matches_direct_evaluation_and_converges(model):
    """The spline of A, dA over cycle phase equals the swimmer's own values at the cycle points: exact at its
    nodes, and its error falls by about 2^4 per doubling of the grid (a cubic spline of a smooth function)."""
    phase = np.random.default_rng(3).uniform(0, 4 * np.pi, 500)
    theta = model.cycle_.shape(phase)
    A0, dA0 = THREE.connection(theta), THREE.connection_derivative(theta)
    errors = []
    for grid in (32, 64, 128):
        A, dA = connection_along_cycle(THREE, model.cycle_, phase, grid=grid)
        errors.append(max(np.abs(A - A0).max() / np.abs(A0).max(), np.abs(dA - dA0).max() / np.abs(dA0).max()))
    assert errors[-1] < 1e-5
    assert 8 < errors[0] / errors[1] < 32 and 8 < errors[1] / errors[2] < 32
    nodes = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    A, dA = connection_along_cycle(THREE, model.cycle_, nodes, grid=64)
    np.testing.assert_allclose(dA, THREE.connection_derivative(model.cycle_.shape(nodes)), rtol=0, atol=1e-12)


def test_replicates_feed_the_efficiency_code_and_unit_weights_reproduce_the_fit(model, trials):
    from gaitlab.efficiency import efficiency_and_gradient
    from gaitlab.gaits import cycle_parameterization

    par, p = cycle_parameterization(model.cycle_.coefficients_)
    assert model.cycle_units_.shape == model.phase_.shape and model.n_units_ >= 30
    weights = np.ones((3, model.n_units_))
    weights[1] = np.random.default_rng(0).poisson(1.0, model.n_units_)
    weights[2, : model.n_units_ // 2] = 2.0
    weights[2, model.n_units_ // 2 :] = 0.0
    reps = model.replicates(weights)
    base = efficiency_and_gradient(model, par, p, "x", 128, phase_offset=0.0)
    evs = [efficiency_and_gradient(rep, par, p, "x", 128, phase_offset=0.0) for rep in reps]
    assert evs[0].efficiency == pytest.approx(base.efficiency, rel=1e-12)  # unit weights: the fit itself
    np.testing.assert_allclose(evs[0].gradient, base.gradient, rtol=1e-9, atol=1e-12)
    for ev in evs[1:]:  # resampled cycles: a different model, the same gait
        assert ev.efficiency != base.efficiency and abs(ev.efficiency / base.efficiency - 1) < 0.05
    assert reps[1].metric_ is not None and reps[1].covariance(np.zeros(1)).shape == (1, 2, 2)


def test_connection_converges_to_the_swimmers_along_the_cycle():
    """Against the true connection: A along the fitted cycle, error shrinking as the recording grows."""
    phi = np.linspace(0.0, 2 * np.pi, 64, endpoint=False)
    errors = []
    for cycles in (10, 60):
        err = []
        for seed in (1, 2):
            df = simulate(THREE, accuracy_gait(3), cycles, seed=seed, samples_per_cycle=100)
            m = LocalModel(cost="swimmer").fit(validate(df, df.attrs["gaitlab"]))
            A = THREE.connection(m.cycle_.shape(phi))
            err.append(np.linalg.norm(m.coefficients(phi).A - A) / np.linalg.norm(A))
        errors.append(np.mean(err))
    assert errors[1] < 0.02 and errors[1] < 0.6 * errors[0]


def test_bad_settings_are_input_errors_naming_the_setting(trials):
    from gaitlab.errors import InputError
    from gaitlab.metric import SeparateRidgeMetricRegression

    with pytest.raises(InputError, match="shape_noise"):  # a complex number was a TypeError from float()
        LocalModel(cost="swimmer", shape_noise=1j).fit(trials[0])
    silent = SeparateRidgeMetricRegression(diagnostics=False, ridge=1e-3, smoothing_order=3)
    with pytest.raises(InputError, match="diagnostics=True"):  # was a TypeError on the missing held-out R^2
        LocalModel(metric=silent).fit(trials[0])
    from gaitlab.connection import ConnectionRegression

    quiet = ConnectionRegression(diagnostics=False, ridge=1e-3, smoothing_order=3)
    with pytest.raises(InputError, match="connection regression must be fitted with diagnostics=True"):
        LocalModel(cost="swimmer", connection=quiet).fit(trials[0])  # was a TypeError on conditioning_ None


def test_fitted_phase_is_the_phasers_transform_of_each_table(trials):
    """The fit takes its training phases from the Phaser's own fit (fit_transform, each trial's analytic signal
    once); they are the fitted Phaser's transform of each table, trials in place, on a two-trial table."""
    two = validate(simulate(THREE, accuracy_gait(3), 12, seed=5, trials=2))
    model = LocalModel(cost="identity").fit([two, trials[0]])
    again = np.concatenate([model.phaser_.transform(two), model.phaser_.transform(trials[0])])
    np.testing.assert_allclose(model.phase_, again, rtol=1e-14, atol=1e-12)


def test_cycle_units_number_the_sorted_distinct_table_trial_cycle_keys():
    """cycle_units_of's numbering (one sort of the rows) against numpy's np.unique over key rows: tables of
    unsorted, large and negative trial ids and negative phases."""
    from gaitlab.model import cycle_units_of

    class Labels:
        def __init__(self, labels):
            self.labels = labels

        def trial_labels(self):
            return self.labels

    rng = np.random.default_rng(0)
    for _ in range(20):
        n1, n2 = rng.integers(1, 300, 2)
        tables = [Labels(rng.integers(-3, 4, n1)), Labels(rng.integers(0, 10**12, n2))]
        phases = [rng.uniform(-20, 60, n1), rng.uniform(-5, 40, n2)]
        keys = np.concatenate(
            [
                np.column_stack([np.full(len(ph), k), t.trial_labels(), np.floor(ph / (2 * np.pi))]).astype(np.int64)
                for k, (t, ph) in enumerate(zip(tables, phases, strict=True))
            ]
        )
        expected = np.unique(keys, axis=0, return_inverse=True)[1].ravel()
        np.testing.assert_array_equal(cycle_units_of(tables, phases), expected)
