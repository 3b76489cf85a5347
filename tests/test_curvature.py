"""Tests of gaitlab.curvature (the connection's second derivative in a few directions of gait space) against a
known quadratic connection, of its field's gradient against finite differences, and of the model field's
cost hypothesis to second order against the hypothesis itself (convergence order as the offset shrinks)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from gaitlab import efficiency as eff
from gaitlab.connection import ConnectionRegression
from gaitlab.constants import TWO_PI
from gaitlab.curvature import CurvedField, fit_directional_curvature
from gaitlab.gaits import Fourier
from gaitlab.metric import SwimmerCost

D = 2
RATE = 2.0  # phase rate, rad/s


class Circle:
    """A known limit cycle theta(phi) = 0.6 (cos phi, sin phi) paced at RATE."""

    phase_rate_ = RATE
    order_ = 1

    def shape(self, phi):
        phi = np.asarray(phi, dtype=float)
        return 0.6 * np.stack([np.cos(phi), np.sin(phi)], -1)

    def derivative(self, phi):
        phi = np.asarray(phi, dtype=float)
        return 0.6 * np.stack([-np.sin(phi), np.cos(phi)], -1)


def _quadratic_connection(rng):
    """A(r) = A0 + A1[r] + 1/2 A2[r, r] (3, d): its second derivative A2[a, i, j, l] is known exactly."""
    A0 = rng.normal(size=(3, D))
    A1 = 0.5 * rng.normal(size=(3, D, D))
    A2 = rng.normal(size=(3, D, D, D))
    A2 = 0.5 * (A2 + np.swapaxes(A2, -1, -2))

    def A(r):
        return A0 + np.einsum("aij,...j->...ai", A1, r) + 0.5 * np.einsum("aijl,...j,...l->...ai", A2, r, r)

    return A, A2


@pytest.fixture(scope="module")
def quadratic_data():
    rng = np.random.default_rng(3)
    A, A2 = _quadratic_connection(rng)
    cycle = Circle()
    n = 80 * 300  # 80 cycles of 300 samples
    phase = np.linspace(0.0, 80 * TWO_PI, n, endpoint=False)
    r = cycle.shape(phase) + 0.12 * rng.normal(size=(n, D))
    r_dot = cycle.derivative(phase) * RATE + 0.5 * rng.normal(size=(n, D))
    xi = np.einsum("...ai,...i->...a", A(r), r_dot) + 1e-3 * rng.normal(size=(n, 3))
    con = ConnectionRegression().fit(phase, r, r_dot, xi, cycle)
    return SimpleNamespace(
        phase=phase, r=r, r_dot=r_dot, xi=xi, A2=A2, model=SimpleNamespace(connection_=con, cycle_=cycle)
    )


def test_directional_curvature_recovers_a_known_quadratic_connection(quadratic_data):
    """For an offset delta along w(phi) the families give 1/2 d2A[delta, delta] (3, d), and with two directions
    for any offset in their span (the cross family's d2A[w_1, w_2]), at every phase. The
    error is sampling noise (the omitted a d2A[w, v] and anisotropic d2A[v, v] terms act as noise): measured
    0.12 RMS relative at 80 cycles (and falling as 1 / sqrt(cycles): 0.12 / 0.03 at 40 / 160, unscaled w)."""
    data = quadratic_data

    def one(phi):
        phi = np.asarray(phi, dtype=float)
        return np.stack([1.0 + 0.5 * np.cos(phi), 0.5 + 0 * phi], -1)[..., None]  # (M, d, 1), one harmonic

    phi = np.linspace(0.0, TWO_PI, 7, endpoint=False)
    fit = fit_directional_curvature(data.model, data.phase, data.r, data.r_dot, data.xi, one)
    w = 0.3 * one(phi)[..., 0]  # a gait offset along the direction
    truth = 0.5 * np.einsum("aijl,kj,kl->kai", data.A2, w, w)
    got = fit.second_order(phi, w)
    rms = lambda e, t: np.sqrt(np.mean(e**2) / np.mean(t**2))  # noqa: E731
    assert rms(got - truth, truth) < 0.15

    def two(phi):
        phi = np.asarray(phi, dtype=float)
        return np.broadcast_to(np.array([[1.0, 0.3], [0.2, 1.0]]), phi.shape + (D, D))

    fit2 = fit_directional_curvature(data.model, data.phase, data.r, data.r_dot, data.xi, two)
    for c in ([0.3, 0.0], [0.0, 0.3], [0.2, -0.25]):  # offsets in the span: 1/2 d2A[delta, delta]
        delta = two(phi) @ np.array(c)
        truth = 0.5 * np.einsum("aijl,kj,kl->kai", data.A2, delta, delta)
        assert rms(fit2.second_order(phi, delta) - truth, truth) < 0.15


def test_curved_field_gradient_matches_finite_differences(quadratic_data):
    data = quadratic_data
    model = SimpleNamespace(
        connection_=data.model.connection_,
        cycle_=data.model.cycle_,
        phase_rate_=RATE,
        cost_=SwimmerCost(3),
        coefficients=data.model.connection_.coefficients,
    )
    direction = lambda phi: np.broadcast_to(np.array([1.0, 0.4])[:, None], np.shape(phi) + (D, 1))  # noqa: E731
    fit = fit_directional_curvature(model, data.phase, data.r, data.r_dot, data.xi, direction)
    field = CurvedField(eff.ModelField(model, 0.0, cost_order=2), fit)
    par = Fourier(D, 1)
    p = np.array([0.0, 0.6, 0.0, 0.0, 0.0, 0.6])  # the circle (rows a_0, a_1, b_1 per joint)
    phi = np.linspace(0.0, TWO_PI, 16, endpoint=False)
    np.testing.assert_allclose(par.shapes(p, phi), Circle().shape(phi), atol=1e-12)
    p = p + 0.05 * np.random.default_rng(0).normal(size=p.shape)  # off the cycle: the families act
    ev = eff.efficiency_and_gradient(field, par, p, "x", 128, phase_offset=0.0)
    h = 1e-6
    steps = h * np.eye(p.size)
    numeric = (
        eff.efficiency(field, par, p + steps, "x", 128, 0.0) - eff.efficiency(field, par, p - steps, "x", 128, 0.0)
    ) / (2 * h)
    np.testing.assert_allclose(ev.gradient, numeric, rtol=1e-5, atol=1e-7 * np.abs(numeric).max())


def test_second_order_cost_converges_to_the_hypothesis_at_third_order():
    """ModelField's cost hypothesis off the cycle: linearized it misses the swimmer's own metric by O(s^2),
    to second order by O(s^3) (halving the offset divides the error by about 4 and 8)."""
    cost = SwimmerCost(4)
    model = SimpleNamespace(cycle_=Circle3(), cost_=cost, phase_rate_=RATE)
    phi = np.linspace(0.0, TWO_PI, 32, endpoint=False)
    offset = np.random.default_rng(1).normal(size=(32, 3))
    errors = {1: [], 2: []}
    for s in (0.1, 0.05, 0.025):
        r = model.cycle_.shape(phi) + s * offset
        exact = cost.metric(r)
        for order in (1, 2):
            M, _ = eff.ModelField(model, 0.0, cost_order=order).metric(r, phi)
            errors[order].append(np.max(np.abs(M - exact)))
    ratios = {k: np.array(v[:-1]) / np.array(v[1:]) for k, v in errors.items()}
    assert np.all((ratios[1] > 3.3) & (ratios[1] < 4.8))
    assert np.all((ratios[2] > 6.5) & (ratios[2] < 9.5))
    assert errors[2][-1] < 0.05 * errors[1][-1]


class Circle3(Circle):
    """A 3-dimensional cycle (4-link swimmer shapes) for the cost test."""

    def shape(self, phi):
        phi = np.asarray(phi, dtype=float)
        return 0.5 * np.stack([np.cos(phi), np.sin(phi), np.cos(phi + 1.0)], -1)

    def derivative(self, phi):
        phi = np.asarray(phi, dtype=float)
        return 0.5 * np.stack([-np.sin(phi), np.cos(phi), -np.sin(phi + 1.0)], -1)


def test_curvature_stage_is_skipped_where_the_regression_does_not_apply():
    from gaitlab.score import _curvature_stage

    model = SimpleNamespace(shape_noise_=np.array([0.03]), body_lag_=SimpleNamespace(cycles=0.0))
    field = eff.ModelField(SimpleNamespace(cycle_=Circle(), cost_=None, phase_rate_=RATE))
    assert _curvature_stage(model, None, None, field) is None  # a noise-corrected connection
    model = SimpleNamespace(shape_noise_=None, body_lag_=SimpleNamespace(cycles=0.1))
    assert _curvature_stage(model, None, None, field) is None  # a de-lagged connection


class TaylorSwimmer:
    """The true swimmer's connection expanded about a fitted model's cycle theta(phi): A + dA delta, plus
    1/2 d2A[P delta, P delta] with ``projector`` P(phi) (K, d, d) (None: first order); the swimmer's exact
    metric. d2A by central differences of the swimmer's analytic dA. An independent truth for the headroom's
    second-order stage: what the curvature fit would give with no sampling noise."""

    offset = 0.0

    def __init__(self, swimmer, model, projector=None):
        self.swimmer, self.model, self.projector = swimmer, model, projector
        self.dim = swimmer.dim
        self._grid: dict = {}

    def _at(self, phi):
        key = phi.tobytes()
        if key not in self._grid:
            theta = np.asarray(self.model.cycle_.shape(phi), dtype=float)
            _, _, dA, _ = self.swimmer.derivatives(theta)
            d, h = theta.shape[-1], 1e-4
            moved = self.swimmer.connection_derivative(
                theta[None] + h * np.concatenate([np.eye(d), -np.eye(d)])[:, None]
            )
            d2A = np.moveaxis((moved[:d] - moved[d:]) / (2 * h), 0, -1)
            P = None if self.projector is None else self.projector(phi)
            self._grid = {key: (theta, self.swimmer.connection(theta), dA, 0.5 * (d2A + np.swapaxes(d2A, -1, -2)), P)}
        return self._grid[key]

    def steps(self, r_mid, dr, phi_mid, dphi, derivatives=True):
        theta, A, dA, d2A, P = self._at(phi_mid)
        delta = r_mid - theta
        Ad = A + np.einsum("kaij,...kj->...kai", dA, delta)
        dxi_dr = np.einsum("kaij,...ki->...kaj", dA, dr)
        if P is not None:
            pd = np.einsum("kij,...kj->...ki", P, delta)
            Ad = Ad + 0.5 * np.einsum("kaijl,...kj,...kl->...kai", d2A, pd, pd)
            dxi_dr = dxi_dr + np.einsum("kaijl,...kl,...ki,kjm->...kam", d2A, pd, dr, P)
        return np.einsum("...kai,...ki->...ka", Ad, dr), dxi_dr, Ad

    def metric(self, r_mid, phi_mid, derivatives=True):
        return self.swimmer.metric(r_mid), (self.swimmer.metric_derivative(r_mid) if derivatives else None)


@pytest.mark.slow
def test_second_order_headroom_in_two_directions_reaches_the_true_headroom(monkeypatch):
    """At the 9-link optimum the first-order connection overshoots the true headroom; its exact second
    derivative along the first search's best gait alone still overshoots (the search moves to another
    direction), and fitted again in the span of the first and second best gaits (score.CURVATURE_DIRECTIONS)
    the headroom comes within 0.2 point of the true swimmer's (measured on this cycle: true headroom 1.10 %,
    first order +1.12, one direction +0.60, two +0.05 point). No sampling noise: two identical replicates, the
    exact derivatives."""
    import warnings

    from gaitlab import gaits, score
    from gaitlab.gaits import cycle_parameterization
    from gaitlab.model import LocalModel
    from gaitlab.simulate import simulate
    from gaitlab.studies.simulated import cached_true_optimum
    from gaitlab.swimmer import Swimmer
    from gaitlab.table import from_frame

    swimmer = Swimmer(9)
    par, _ = gaits.parse_gait_spec("pair:1,6", 8)
    p_opt, _ = cached_true_optimum(9, "pair:1,6")
    table = from_frame(simulate(swimmer, gaits.Gait(par, p_opt), 30, seed=5))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = LocalModel(cost="swimmer").fit(table)
    fpar, fp = cycle_parameterization(model.cycle_.coefficients_)
    space = score.trusted_subspace(fpar, fp, model.covariance)
    radius = 8.0
    first = TaylorSwimmer(swimmer, model)

    def curve(X):
        U = np.linalg.qr(np.asarray(X, dtype=float).T)[0]

        def projector(phi):  # onto the directions' span, P-orthogonally (P = C^-1, as gaitlab.curvature)
            W = np.asarray(space.jacobian(np.zeros(space.n_params), phi)) @ U
            P = np.linalg.inv(np.asarray(model.covariance(phi), dtype=float))
            PW = P @ W
            return W @ np.linalg.solve(np.swapaxes(W, -1, -2) @ PW, np.swapaxes(PW, -1, -2))

        return TaylorSwimmer(swimmer, model, projector)

    ev = eff.efficiency_and_gradient(first, space, np.zeros(space.n_params), "x", 256)
    grads, gammas = np.stack([ev.gradient, ev.gradient]), np.array([ev.efficiency, ev.efficiency])
    truth = score.headroom_of(swimmer, space, radius)

    def headroom(directions, with_curve=True):
        monkeypatch.setattr(score, "CURVATURE_DIRECTIONS", directions)
        hr = score._headroom(
            first,
            space,
            ev.efficiency,
            grads,
            gammas,
            [first, first],
            radius,
            "x",
            256,
            1.96,
            20,
            curve if with_curve else None,
        )
        assert hr.ci[0] == pytest.approx(hr.value, abs=1e-5) and hr.value == pytest.approx(hr.raw, abs=1e-5)  # no noise
        return hr.value

    first_order, one, two = headroom(1, with_curve=False), headroom(1), headroom(2)
    assert first_order > truth + 0.008  # the first-order model's missing curvature
    assert one > truth + 0.004  # one direction leaves half of it
    assert abs(two - truth) < 0.002
