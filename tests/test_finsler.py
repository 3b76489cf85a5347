"""The Finsler measured cost (gaitlab.finsler) against independent truth: synthetic powers that are known sums
of |c_j(r)^T r_dot|^3 (resistive drag of exponent 3 without the body's own motion) and known quadratic forms
(k = 2), finite differences of the fitted F^2, and the drag-law simulator's own dissipation (gaitlab.bodies)."""

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from gaitlab.errors import InputError
from gaitlab.finsler import FinslerMetricRegression, measured_metric, quartic_tensor, rational_hessian
from gaitlab.metric import PowerLawCost, ShapeMetricRegression
from gaitlab.model import LocalModel

D = 3


class Ellipse:
    """A closed cycle theta(phi) in a 3-d shape space (the fits read its shape and direction)."""

    def shape(self, phi):
        phi = np.asarray(phi, dtype=float)[..., None]
        return np.concatenate([0.8 * np.cos(phi), 0.5 * np.sin(phi), 0.3 * np.cos(2 * phi)], axis=-1)

    def derivative(self, phi):
        phi = np.asarray(phi, dtype=float)[..., None]
        return np.concatenate([-0.8 * np.sin(phi), 0.5 * np.cos(phi), -0.6 * np.sin(2 * phi)], axis=-1)


def samples(n, seed, spread=0.4):
    """Shapes near the cycle and velocities about its own, spread as the simulator's exploration noise."""
    rng = np.random.default_rng(seed)
    phi = rng.uniform(0, 2 * np.pi, n)
    cycle = Ellipse()
    r = cycle.shape(phi) + 0.1 * rng.normal(size=(n, D))
    r_dot = cycle.derivative(phi) + spread * rng.normal(size=(n, D))
    return phi, r, r_dot


def forms(r):
    """Six linear forms c_j(r) (..., 6, D), linear in the shape."""
    rng = np.random.default_rng(42)
    c0, c1 = rng.normal(size=(6, D)), 0.3 * rng.normal(size=(6, D, D))
    return c0 + np.einsum("jab,...b->...ja", c1, r)


def cubic_power(r, r_dot):
    """P = sum_j |c_j(r)^T r_dot|^3: homogeneous of degree 3, not a quadratic form in any power."""
    return np.sum(np.abs(np.einsum("...ja,...a->...j", forms(r), r_dot)) ** 3, axis=-1)


def quadratic_power(r, r_dot):
    c = forms(r)
    return np.einsum("...ja,...jb,...a,...b->...", c, c, r_dot, r_dot)


def fitted(regression, power, k, seed=0, n=4000, noise=0.0):
    phi, r, r_dot = samples(n, seed)
    target = power(r, r_dot) ** (2.0 / k)
    target = target * (1 + noise * np.random.default_rng(seed + 1).normal(size=n))
    with threadpool_limits(limits=1, user_api="blas"):  # as LocalModel.fit runs them
        return regression.fit(phi, r, r_dot, target, Ellipse())


@pytest.fixture(scope="module")
def cubic_fits():
    return (
        fitted(FinslerMetricRegression(), cubic_power, 3.0),
        fitted(ShapeMetricRegression(), cubic_power, 3.0),
    )


def relative_rms(error, truth):
    return float(np.sqrt(np.mean(error**2) / np.mean(truth**2)))


def test_rational_hessian_is_the_hessian_of_q_over_n():
    rng = np.random.default_rng(3)
    c = rng.normal(size=15)  # the 15 quartic monomials of a 3-vector
    A = rng.normal(size=(D, D))
    N0 = A @ A.T + np.eye(D)
    T = quartic_tensor(c, D)
    u = rng.normal(size=D)

    def f(v):
        return np.einsum("ijkl,i,j,k,l->", T, v, v, v, v) / (v @ N0 @ v)

    h, eye = 1e-4, np.eye(D)
    fd = np.array(
        [
            [f(u + h * a + h * b) - f(u + h * a - h * b) - f(u - h * a + h * b) + f(u - h * a - h * b) for b in eye]
            for a in eye
        ]
    ) / (4 * h * h)
    np.testing.assert_allclose(rational_hessian(T, N0, u), fd, atol=1e-6 * np.abs(fd).max())


def test_fundamental_tensor_is_half_the_hessian_of_the_fitted_square(cubic_fits):
    """g(r, u) = (1/2) d^2 F^2 / d r_dot^2 and its shape derivative, by central differences of the fitted F^2;
    Euler: u^T g u = F^2(u) and g u = (1/2) dF^2 / d r_dot."""
    fit = cubic_fits[0]
    assert fit.quartic_degree_ >= 0  # the quartic part is in use (else this checks a quadratic form only)
    _, r, u = samples(5, seed=9)
    g, dg = fit.fundamental_tensor(r, u)
    F2 = fit.finsler_square(r, u)
    np.testing.assert_allclose(np.einsum("ni,nij,nj->n", u, g, u), F2, rtol=1e-10)
    h, eye = 1e-5, np.eye(D)
    grad = np.stack([(fit.finsler_square(r, u + h * e) - fit.finsler_square(r, u - h * e)) / (2 * h) for e in eye], -1)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", g, u), 0.5 * grad, rtol=1e-6, atol=1e-8)
    hh = 1e-4
    hess = np.stack(
        [
            np.stack(
                [
                    (
                        fit.finsler_square(r, u + hh * a + hh * b)
                        - fit.finsler_square(r, u + hh * a - hh * b)
                        - fit.finsler_square(r, u - hh * a + hh * b)
                        + fit.finsler_square(r, u - hh * a - hh * b)
                    )
                    / (4 * hh * hh)
                    for b in eye
                ],
                -1,
            )
            for a in eye
        ],
        -2,
    )
    np.testing.assert_allclose(g, 0.5 * hess, rtol=1e-4, atol=1e-5 * np.abs(g).max())
    dg_fd = np.stack(
        [(fit.fundamental_tensor(r + h * e, u)[0] - fit.fundamental_tensor(r - h * e, u)[0]) / (2 * h) for e in eye], -1
    )
    np.testing.assert_allclose(dg, dg_fd, rtol=1e-5, atol=1e-7 * np.abs(dg).max())
    # degree 0 in the direction: the tensor of 2.5 u is the tensor of u
    np.testing.assert_allclose(fit.fundamental_tensor(r, 2.5 * u)[0], g, rtol=1e-10)


def test_recovers_a_sum_of_cubed_linear_forms(cubic_fits):
    """On fresh samples the Finsler fit recovers P^(2/3) and the cost rate's gradients (in r_dot: g u / F, in
    r: u^T dg u / (2 F)) several times closer than the quadratic form fitted to the same data."""
    finsler, quadratic = cubic_fits
    _, r, u = samples(400, seed=11)
    F2 = cubic_power(r, u) ** (2.0 / 3.0)
    errors = {
        name: relative_rms(fit.predict(None, r, u) - F2, F2)
        for name, fit in (("finsler", finsler), ("quadratic", quadratic))
    }
    assert errors["finsler"] < 0.25 * errors["quadratic"], errors
    assert errors["finsler"] < 0.015, errors
    h, eye = 1e-6, np.eye(D)
    F = np.sqrt(F2)
    true_rdot = np.stack(
        [(cubic_power(r, u + h * e) ** (1 / 3) - cubic_power(r, u - h * e) ** (1 / 3)) / (2 * h) for e in eye], -1
    )
    true_r = np.stack(
        [(cubic_power(r + h * e, u) ** (1 / 3) - cubic_power(r - h * e, u) ** (1 / 3)) / (2 * h) for e in eye], -1
    )
    gradient_errors = {}
    for name, fit in (("finsler", finsler), ("quadratic", quadratic)):
        g, dg = fit.fundamental_tensor(r, u) if name == "finsler" else (fit.metric(r), fit.metric_derivative(r))
        Fm = np.sqrt(np.einsum("ni,nij,nj->n", u, g, u))
        by_rdot = np.einsum("nij,nj->ni", g, u) / Fm[:, None]
        by_r = np.einsum("ni,nijk,nj->nk", u, dg, u) / (2 * Fm[:, None])
        gradient_errors[name] = (relative_rms(by_rdot - true_rdot, true_rdot), relative_rms(by_r - true_r, true_r))
    (fr, fs), (qr, qs) = gradient_errors["finsler"], gradient_errors["quadratic"]
    assert fr < 0.5 * qr and fs < 0.7 * qs, gradient_errors
    assert fr < 0.05 and fs < 0.25, gradient_errors
    assert np.isfinite(F).all()


def test_quadratic_power_fit_equals_the_quadratic_form():
    """k = 2: the power is a quadratic form; with 1 % noise the Finsler fit predicts it as well as the
    quadratic fit (within a tenth of the noise level), its fundamental tensor along the cycle is the true
    metric as closely, and with Q excluded (quartic_degree=-1) it is the quadratic fit exactly."""
    finsler = fitted(FinslerMetricRegression(), quadratic_power, 2.0, noise=0.01)
    quadratic = fitted(ShapeMetricRegression(), quadratic_power, 2.0, noise=0.01)
    _, r, u = samples(400, seed=12)
    truth = quadratic_power(r, u)
    e_f = relative_rms(finsler.predict(None, r, u) - truth, truth)
    e_q = relative_rms(quadratic.predict(None, r, u) - truth, truth)
    assert abs(e_f - e_q) < 0.001 and e_f < 0.005, (e_f, e_q)
    phi = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    c = forms(Ellipse().shape(phi))
    M_true = np.einsum("nja,njb->nab", c, c)
    for fit in (finsler, quadratic):
        M = fit.coefficients(phi).M
        assert relative_rms(M - M_true, M_true) < 0.01
    none = fitted(FinslerMetricRegression(quartic_degree=-1), quadratic_power, 2.0, noise=0.01)
    assert none.quartic_coef_ is None and none.degree_ == quadratic.degree_ and none.ridge_ == quadratic.ridge_
    np.testing.assert_allclose(none.coef_, quadratic.coef_, rtol=1e-7, atol=1e-10 * np.abs(quadratic.coef_).max())


def test_replicates_with_unit_weights_are_the_fit(cubic_fits):
    fit = cubic_fits[0]
    phi, r, r_dot = samples(200, seed=0)
    units = (np.arange(200) // 20).astype(int)
    fit = FinslerMetricRegression(degree=1, quartic_degree=0).fit(
        phi, r, r_dot, cubic_power(r, r_dot) ** (2 / 3), Ellipse(), units=units
    )
    same, moved = fit.replicates(np.stack([np.ones(10), np.r_[2.0, np.zeros(9)] * 5]))
    np.testing.assert_allclose(same.finsler_square(r, r_dot), fit.finsler_square(r, r_dot), rtol=1e-12)
    assert not np.allclose(moved.quartic_coef_, fit.quartic_coef_)
    with pytest.raises(InputError, match="shape"):
        fit.replicates(np.ones((2, 3)))


def test_named_forms_and_bad_input():
    assert type(measured_metric("finsler")) is FinslerMetricRegression
    assert type(measured_metric(" Quadratic ")) is ShapeMetricRegression
    with pytest.raises(InputError, match="quadratic, finsler"):
        measured_metric("cubic")
    with pytest.raises(InputError, match="quartic degrees"):
        fitted(FinslerMetricRegression(quartic_degrees=(-2,)), cubic_power, 3.0, n=200)
    with pytest.raises(InputError, match="too few"):
        fitted(FinslerMetricRegression(), cubic_power, 3.0, n=20)


@pytest.mark.slow
def test_drag_law_body_nine_links():
    """The 9-link drag-law body (k = 3, gaitlab.bodies), a reciprocal pair gait with six noise-only joints:
    LocalModel(metric="finsler") fits F^2 at least as closely as the quadratic form, measured against the
    body's own dissipation^(2/3) on another trial of the same gait, and its cost is positive along the cycle.
    (The gain is gait dependent: 6.2 % -> 1.3 % at a 9-link loop's trial-13 gait, none at this one;
    benchmarks/RESULTS.md, ## Beyond the ideal swimmer.)"""
    from gaitlab.bodies import Body, Departures
    from gaitlab.gaits import Gait, parse_gait_spec
    from gaitlab.simulate import simulate
    from gaitlab.swimmer import Swimmer
    from gaitlab.table import from_frame

    swimmer, departures = Swimmer(9), Departures(drag_exponent=3.0)
    par, p = parse_gait_spec("pair:1,6", 8)
    fit_on, other = (
        from_frame(simulate(swimmer, Gait(par, 1.6 * p), 30, seed=s, departures=departures)) for s in (0, 1)
    )
    rows = slice(0, None, 5)
    r, u = other.shapes()[rows], other.shape_velocities()[rows]
    truth = Body(swimmer, departures).dissipation(r, u) ** (2 / 3)
    errors = {}
    for form in ("finsler", "quadratic"):
        model = LocalModel(cost="measured", metric=form, power_exponent=3.0).fit(fit_on)
        assert isinstance(model.cost_, PowerLawCost)
        errors[form] = relative_rms(model.metric_.predict(None, r, u) - truth, truth)
        phi = np.linspace(0, 2 * np.pi, 32, endpoint=False)
        theta_dot = model.cycle_.derivative(phi)
        assert np.all(
            np.einsum("ni,nij,nj->n", theta_dot, model.cost_.metric(model.cycle_.shape(phi), phi), theta_dot) > 0
        )
    assert errors["finsler"] <= 1.02 * errors["quadratic"], errors
