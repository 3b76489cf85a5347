"""Tests of gaitlab.steps: the Mahalanobis distance of eq. 22 and the step rules."""

from __future__ import annotations

import numpy as np
import pytest

from gaitlab import gaits, steps


def test_mahalanobis_distance_closed_form_and_paper_step():
    par = gaits.EllipseBumps(2, 10)
    p0 = np.zeros(par.n_params)
    p0[1] = p0[1 + 13] = 1.0  # amplitudes
    sigma2 = 0.04
    cov = np.broadcast_to(sigma2 * np.eye(2), (256, 2, 2))
    p = p0.copy()
    p[0] = 0.1  # shift joint 0 by 0.1 at every phase
    assert float(steps.mahalanobis_distance(par, p0, p, cov)) == pytest.approx(0.01 / sigma2)
    grad = np.random.default_rng(5).standard_normal(par.n_params)
    p_alpha, alpha, z = steps.paper_step(par, p0, grad, cov, threshold=9.5, tolerance=0.05)
    assert abs(z / 9.5 - 1) <= 0.05
    assert float(steps.mahalanobis_distance(par, p0, p_alpha, cov)) == pytest.approx(z)
    np.testing.assert_allclose(p_alpha, p0 + alpha * grad)


# ------------------------------------------------------------------ the trust rule on made-up numbers
LAST = {
    "measured_efficiency": 0.10,
    "measured_se": 0.001,
    "model_efficiency": 0.10,
    "predicted_next": 0.12,
    "Z": 9.0,
    "radius": 10.0,
}  # promised gain 0.02; noise allowance 2 hypot(0.001, 0.001) = 0.00283


@pytest.mark.parametrize(
    "measured, last, radius, expected",
    [
        (0.12, LAST, 10.0, ("confirmed", 20.0)),  # gain 0.02 >= 0.75 * 0.02 - 0.00283
        (0.12, {**LAST, "Z": 4.0}, 10.0, ("kept", 10.0)),  # agreed, but the step used < half the radius
        (0.105, LAST, 10.0, ("kept", 10.0)),  # 0.00217 <= gain 0.005 < 0.01217
        (0.101, LAST, 10.0, ("short", 5.0)),  # gain 0.001 < 0.25 * 0.02 - 0.00283
        (0.098, LAST, 10.0, ("short", 5.0)),  # a loss within the noise is short, not worse
        (0.09, LAST, 10.0, ("worse", 2.5)),  # gain -0.01 < -0.00283
        (0.09, LAST, 2.0, ("worse", 1.0)),  # floor: radius_bounds[0]
        (0.12, LAST, 150.0, ("confirmed", 200.0)),  # ceiling: radius_bounds[1]
        (0.12, None, 10.0, ("first", 10.0)),  # no step to judge yet
        (0.12, {**LAST, "predicted_next": None}, 10.0, ("first", 10.0)),
    ],
)
def test_trust_radius_follows_the_measured_gain(measured, last, radius, expected):
    verdict, new = steps.TrustRegionStep().update_radius(radius, last, measured, 0.001)
    assert (verdict, new) == (expected[0], pytest.approx(expected[1]))


def _context(gradient, radius, sigma2=0.04):
    """A 3-link ellipse gait under the true swimmer, a constant covariance sigma2 I and a made-up gradient."""
    from gaitlab.efficiency import MeasuredCycles, SwimmerField, efficiency_and_gradient
    from gaitlab.swimmer import Swimmer

    par = gaits.EllipseBumps(2, 4)
    p = np.zeros(par.n_params)
    p[1] = p[1 + 7] = 0.8  # amplitudes
    p[2] = 1.0  # joint 0 leads by 1 rad
    field = SwimmerField(Swimmer(3))
    evaluation = efficiency_and_gradient(field, par, p)
    if gradient == "downhill":
        evaluation = type(evaluation)(**{**evaluation.__dict__, "gradient": -evaluation.gradient})
    measured = MeasuredCycles(np.zeros((3, 3)), np.ones(3), "x")
    cov = lambda phi: np.broadcast_to(sigma2 * np.eye(2), (len(phi), 2, 2))  # noqa: E731
    return steps.StepContext(par, p, field, cov, evaluation, measured, "x", 256, None, radius), field


def test_trust_step_accepts_an_uphill_step_inside_the_radius():
    context, field = _context("uphill", radius=2.0)
    step = steps.TrustRegionStep(inner_iterations=0).propose(context)
    from gaitlab.efficiency import efficiency

    assert step.report["direction"] == "gradient" and step.report["trust"] == "first" and step.radius == 2.0
    assert 0 < step.z <= 2.0 * 1.05
    assert float(
        steps.mahalanobis_distance(context.parameterization, context.params, step.params, context.covariance)
    ) == pytest.approx(step.z)
    assert float(efficiency(field, context.parameterization, step.params)) > context.evaluation.efficiency


def test_trust_step_refuses_every_downhill_candidate():
    context, _ = _context("downhill", radius=2.0)
    step = steps.TrustRegionStep(inner_iterations=0).propose(context)
    assert step.report["direction"] == "none" and step.z == 0.0
    np.testing.assert_array_equal(step.params, context.params)


def test_paper_step_lands_on_its_threshold():
    context, _ = _context("uphill", radius=9.5)
    step = steps.PaperStep(threshold=3.0).propose(context)
    assert abs(step.z / 3.0 - 1.0) <= 0.05 and step.radius == 3.0 and step.report == {"radius": 3.0}


def test_the_inner_ascent_does_not_hide_a_bug_in_the_field():
    from gaitlab.efficiency import SwimmerField
    from gaitlab.swimmer import Swimmer

    class Broken(SwimmerField):
        def steps(self, r_mid, dr, phi_mid, dphi, derivatives=True):
            if derivatives:  # only inside the ascent's objective, which once caught every ValueError
                raise ValueError("operands could not be broadcast together")  # a shape bug, not bad input
            return super().steps(r_mid, dr, phi_mid, dphi, derivatives)

    context, _ = _context("uphill", radius=2.0)
    phi = np.linspace(0.0, 2 * np.pi, 256, endpoint=False)
    c_inv = np.broadcast_to(np.eye(2) / 0.04, (256, 2, 2))
    with pytest.raises(ValueError, match="broadcast"):
        steps.trust_region_ascent(
            Broken(Swimmer(3)), context.parameterization, context.params, c_inv, phi, 2.0, context.params
        )
