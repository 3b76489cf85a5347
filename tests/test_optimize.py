"""Tests of gaitlab.optimize: exact gradients against finite differences, the true-model optimum, the
step rules of eq. 22 and the ask/tell optimizer."""

from __future__ import annotations

import numpy as np
import pytest

from gaitlab import gaits, se2
from gaitlab import optimize as opt
from gaitlab.swimmer import Swimmer


@pytest.fixture(scope="module")
def three():
    return Swimmer(3)


def _fd_efficiency(swimmer, par, p, idx, h=1e-6, direction="x", samples=opt.DEFAULT_SAMPLES):
    phi = opt.cycle_phases(samples)
    out = []
    for i in idx:
        e = np.zeros_like(p)
        e[i] = h
        up = swimmer.evaluate_cycle(par.shapes(p + e, phi), direction).efficiency
        dn = swimmer.evaluate_cycle(par.shapes(p - e, phi), direction).efficiency
        out.append((up - dn) / (2 * h))
    return np.array(out)


def test_right_jacobian_matches_finite_differences():
    rng = np.random.default_rng(1)
    for scale in (1e-3, 0.3, 0.9):
        xi = scale * rng.standard_normal(3)
        J = opt.right_jacobian(xi)
        h = 1e-6
        for j in range(3):
            e = np.zeros(3)
            e[j] = h
            # exp(xi)^-1 exp(xi + e) = exp(J e) to first order; log of it / h is column j of J
            col = se2.log(se2.compose(se2.inverse(se2.exp(xi)), se2.exp(xi + e))) / h
            np.testing.assert_allclose(col, J[:, j], atol=1e-6)


@pytest.mark.parametrize("direction", ["x", "y", "theta"])
def test_gradient_matches_finite_differences_three_links(three, direction):
    par, p0 = gaits.parse_gait_spec("pair:0,1", 2)
    rng = np.random.default_rng(2)
    p = p0 + 0.2 * rng.standard_normal(p0.shape)
    ev = opt.efficiency_and_gradient(three, par, p, direction=direction)
    ref = three.evaluate_cycle(par.shapes(p, opt.cycle_phases(opt.DEFAULT_SAMPLES)), direction)
    assert ev.efficiency == pytest.approx(float(ref.efficiency), rel=1e-12)
    assert ev.cost == pytest.approx(float(ref.cost), rel=1e-12)
    idx = np.arange(par.n_params)
    fd = _fd_efficiency(three, par, p, idx, direction=direction)
    np.testing.assert_allclose(ev.gradient, fd, rtol=1e-5, atol=1e-8 * np.abs(fd).max())


def test_gradient_matches_finite_differences_nine_links_and_field():
    swimmer = Swimmer(9)
    par, p0 = gaits.parse_gait_spec("pair:1,6", 8)
    rng = np.random.default_rng(3)
    p = p0 + 0.1 * rng.standard_normal(p0.shape)
    ev = opt.efficiency_and_gradient(swimmer, par, p)
    assert ev.gradient.shape == (264,)
    idx = rng.choice(par.n_params, 12, replace=False)
    np.testing.assert_allclose(ev.gradient[idx], _fd_efficiency(swimmer, par, p, idx), rtol=1e-5, atol=1e-9)
    # the field over phase is the parameterization-free gradient: d gamma/dp = integral G . dr/dp dphi
    jac = par.jacobian(p, ev.phi)
    np.testing.assert_allclose(np.einsum("kd,kdn->n", ev.field, jac) * (2 * np.pi / ev.phi.size), ev.gradient,
                               rtol=1e-9, atol=1e-12)


def test_shape_field_gradient_matches_perturbation(three):
    par, p0 = gaits.circle(0.8)
    phi = opt.cycle_phases(128)
    shapes = par.shapes(p0, phi)
    _, field = opt.shape_field_gradient(three, shapes)
    # perturb with a smooth bump in shape space; first-order change = integral G . dr dphi
    bump = 1e-5 * np.stack([np.cos(2 * phi), np.sin(3 * phi)], -1)
    up = three.evaluate_cycle(shapes + bump).efficiency
    dn = three.evaluate_cycle(shapes - bump).efficiency
    predicted = np.sum(field * bump[:-1]) * (phi[1] - phi[0])
    assert (up - dn) / 2 == pytest.approx(predicted, rel=1e-5)


def test_true_optimum_is_stationary_and_better(three):
    par, p0 = gaits.parse_gait_spec("pair:0,1", 2)
    p_opt, gamma = opt.true_optimum(three, par, p0, samples=96)
    ev = opt.efficiency_and_gradient(three, par, p_opt, samples=96)
    assert gamma == pytest.approx(ev.efficiency)
    assert gamma > 0.1  # the 3-link optimum with this parameterization (COT about 9)
    ev0 = opt.efficiency_and_gradient(three, par, p0 + 0.01, samples=96)
    assert np.linalg.norm(ev.gradient) < 1e-3 * np.linalg.norm(ev0.gradient)
    rng = np.random.default_rng(4)
    others = opt.efficiency(three, par, p_opt + 0.02 * rng.standard_normal((20, par.n_params)), samples=96)
    assert np.all(others < gamma)


def test_mahalanobis_distance_closed_form_and_paper_step():
    par = gaits.EllipseBumps(2, 10)
    p0 = np.zeros(par.n_params)
    p0[1] = p0[1 + 13] = 1.0  # amplitudes
    sigma2 = 0.04
    cov = np.broadcast_to(sigma2 * np.eye(2), (256, 2, 2))
    p = p0.copy()
    p[0] = 0.1  # shift joint 0 by 0.1 at every phase
    assert float(opt.mahalanobis_distance(par, p0, p, cov)) == pytest.approx(0.01 / sigma2)
    grad = np.random.default_rng(5).standard_normal(par.n_params)
    p_alpha, alpha, z = opt.paper_step(par, p0, grad, cov, threshold=9.5, tolerance=0.05)
    assert abs(z / 9.5 - 1) <= 0.05
    assert float(opt.mahalanobis_distance(par, p0, p_alpha, cov)) == pytest.approx(z)
    np.testing.assert_allclose(p_alpha, p0 + alpha * grad)


# ------------------------------------------------------------------ with fitted local models
@pytest.fixture(scope="module")
def ellipse_trial():
    """A 3-link ellipse gait (both joints moving, phase offset 1 rad), 30 cycles at 0.3 x the paper's noise."""
    from gaitlab.model import LocalModel
    from gaitlab.simulate import simulate
    from gaitlab.table import from_frame

    swimmer = Swimmer(3)
    par = gaits.EllipseBumps(2, 30)
    p = np.zeros(par.n_params)
    p[[1, 34]] = 0.8
    p[2] = 1.0
    table = from_frame(simulate(swimmer, gaits.Gait(par, p), 30, seed=3, noise_scale=0.3))
    return swimmer, par, p, table, LocalModel(cost="swimmer").fit(table)


def test_model_gradient_matches_model_finite_differences(ellipse_trial):
    _, par, p, _, model = ellipse_trial
    offset = opt.align_phase(model, par, p)
    ev = opt.efficiency_and_gradient(model, par, p, phase_offset=offset)
    h = 1e-6
    for i in (0, 1, 2, 5, 36, 40):
        e = np.zeros_like(p)
        e[i] = h
        up, dn = opt.efficiency(model, par, np.stack([p + e, p - e]), phase_offset=offset)
        assert ev.gradient[i] == pytest.approx((up - dn) / (2 * h), rel=1e-5, abs=1e-9)


def test_model_gradient_agrees_with_true_gradient_at_low_noise(ellipse_trial):
    swimmer, par, p, _, model = ellipse_trial
    ev = opt.efficiency_and_gradient(model, par, p)
    truth = opt.efficiency_and_gradient(swimmer, par, p)
    cosine = ev.gradient @ truth.gradient / np.linalg.norm(ev.gradient) / np.linalg.norm(truth.gradient)
    assert cosine > 0.95
    assert ev.efficiency == pytest.approx(truth.efficiency, rel=0.02)


def test_align_phase_recovers_a_shift_of_the_commanded_gait(ellipse_trial):
    _, par, p, _, model = ellipse_trial
    base = opt.align_phase(model, par, p)
    shifted = p.copy()
    shifted[[2, 35]] += 0.7  # r(phi) -> r(phi + 0.7) (no bumps)
    assert np.angle(np.exp(1j * (opt.align_phase(model, par, shifted) - (base + 0.7)))) == pytest.approx(0, abs=0.01)


def test_measured_cycles_match_the_noise_free_efficiency_at_low_noise(ellipse_trial):
    swimmer, par, p, table, model = ellipse_trial
    measured = opt.measured_cycles(table, model.phase_)
    truth = opt.efficiency(swimmer, par, p)
    assert measured.cost.size >= 28
    assert measured.efficiency == pytest.approx(float(truth), rel=0.02)
    assert 0 < measured.standard_error < 0.01 * abs(measured.efficiency)


def test_optimizer_state_round_trips_and_resumes(tmp_path):
    state = tmp_path / "state.json"
    kw = {"links": 3, "start": "pair:0,1", "iterations": 4, "cycles": 10, "seed": 5, "noise_scale": 1.0,
          "step": "trust", "cost": "swimmer", "optimum": False}
    whole = opt.run_simulated_optimization(**kw)

    class Kill(Exception):
        pass

    def die(entry):
        if entry["iteration"] == 1:
            raise Kill

    with pytest.raises(Kill):
        opt.run_simulated_optimization(**kw, state_path=state, progress=die)
    saved = opt.GaitOptimizer.load(state)
    assert saved.iteration == 2 and len(saved.history) == 2
    assert opt.GaitOptimizer.from_json(saved.to_json()).to_json() == saved.to_json()
    resumed = opt.run_simulated_optimization(**kw, state_path=state)
    assert resumed["final"] == whole["final"]
    assert [h["params"] for h in resumed["history"]] == [h["params"] for h in whole["history"]]
    assert [h["true_efficiency"] for h in resumed["history"]] == [h["true_efficiency"] for h in whole["history"]]


def test_three_link_optimization_reaches_the_ceiling(three):
    result = opt.run_simulated_optimization(3, "pair:0,1", iterations=6, cycles=30, seed=0, cost="swimmer",
                                            step="trust")
    history = result["history"]
    assert len(history) == 6 and set(history[0]) >= {"iteration", "params", "true_efficiency",
                                                      "measured_efficiency", "predicted_efficiency", "cot",
                                                      "step", "Z"}
    par, _ = gaits.parse_gait_spec("pair:0,1", 2)
    # true_efficiency is the noise-free evaluation of the commanded gait
    p5 = np.array(history[5]["params"])
    assert history[5]["true_efficiency"] == pytest.approx(float(three.evaluate_cycle(
        par.shapes(p5, opt.cycle_phases(opt.DEFAULT_SAMPLES))).efficiency))
    assert result["final"]["true_efficiency"] >= 0.9 * result["optimum"]["efficiency"]
    assert result["optimum"]["efficiency"] > 0.1


def test_bad_arguments_raise_value_errors():
    par, p0 = gaits.parse_gait_spec("pair:0,1", 2)
    with pytest.raises(ValueError, match="step"):
        opt.GaitOptimizer(par, p0, step="newton")
    with pytest.raises(ValueError, match="p0"):
        opt.GaitOptimizer(par, p0[:-1])
    with pytest.raises(ValueError, match="direction"):
        opt.efficiency_and_gradient(Swimmer(3), par, p0 + 0.1, direction="z")
    with pytest.raises(ValueError, match="state"):
        opt.GaitOptimizer.from_json("{}")
