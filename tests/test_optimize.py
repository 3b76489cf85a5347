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
    gamma, field = opt.shape_field_gradient(three, shapes)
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


def test_preconditioned_direction_is_steepest_in_the_mahalanobis_metric():
    par = gaits.Fourier(2, 2)
    p0 = np.zeros(par.n_params)
    phi = np.linspace(0, 2 * np.pi, 256, endpoint=False)
    scale = 0.01 * (1.5 + np.cos(phi))
    cov = np.einsum("k,ij->kij", scale, np.diag([1.0, 4.0]))
    rng = np.random.default_rng(6)
    grad = rng.standard_normal(par.n_params)
    d = opt.preconditioned_direction(par, p0, grad, cov)

    def gain_at_unit_z(v):
        z = float(opt.mahalanobis_distance(par, p0, p0 + v, cov))
        return grad @ v / np.sqrt(z)

    best = gain_at_unit_z(d)
    others = [gain_at_unit_z(rng.standard_normal(par.n_params)) for _ in range(200)]
    assert best > max(others)
    assert best >= gain_at_unit_z(grad)
