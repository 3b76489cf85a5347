"""Tests of gaitlab.efficiency: exact gradients against finite differences, the true-model optimum,
phase alignment and measured cycles."""

from __future__ import annotations

import numpy as np
import pytest

from gaitlab import efficiency as eff
from gaitlab import gaits
from gaitlab.constants import NOISE_FREE_SAMPLES
from gaitlab.errors import InputError
from gaitlab.swimmer import Swimmer


@pytest.fixture(scope="module")
def three():
    return Swimmer(3)


def _fd_efficiency(swimmer, par, p, idx, h=1e-6, direction="x", samples=NOISE_FREE_SAMPLES):
    phi = eff.cycle_phases(samples)
    out = []
    for i in idx:
        e = np.zeros_like(p)
        e[i] = h
        up = swimmer.evaluate_cycle(par.shapes(p + e, phi), direction).efficiency
        dn = swimmer.evaluate_cycle(par.shapes(p - e, phi), direction).efficiency
        out.append((up - dn) / (2 * h))
    return np.array(out)


@pytest.mark.parametrize("direction", ["x", "y", "theta"])
def test_gradient_matches_finite_differences_three_links(three, direction):
    par, p0 = gaits.parse_gait_spec("pair:0,1", 2)
    rng = np.random.default_rng(2)
    p = p0 + 0.2 * rng.standard_normal(p0.shape)
    ev = eff.efficiency_and_gradient(three, par, p, direction=direction)
    ref = three.evaluate_cycle(par.shapes(p, eff.cycle_phases(NOISE_FREE_SAMPLES)), direction)
    assert ev.efficiency == pytest.approx(float(ref.efficiency), rel=1e-12)
    assert ev.cost == pytest.approx(float(ref.cost), rel=1e-12)
    idx = np.arange(par.n_params)
    fd = _fd_efficiency(three, par, p, idx, direction=direction)
    np.testing.assert_allclose(ev.gradient, fd, rtol=1e-5, atol=1e-8 * np.abs(fd).max())


def test_batched_efficiency_is_each_gaits_and_bad_shapes_are_named(three):
    from gaitlab.errors import InputError

    par, p0 = gaits.parse_gait_spec("pair:0,1", 2)
    batch = p0 + 0.1 * np.random.default_rng(3).standard_normal((2, 3, p0.size))
    single = [[eff.efficiency_and_gradient(three, par, q).efficiency for q in row] for row in batch]
    np.testing.assert_allclose(eff.efficiency(three, par, batch), single, rtol=1e-12)
    for bad in (p0[:-1], np.float64(1.0)):
        with pytest.raises(InputError, match="p must have shape"):
            eff.efficiency(three, par, bad)
    with pytest.raises(InputError, match=rf"p must have shape \({p0.size},\)"):
        eff.efficiency_and_gradient(three, par, batch)


def test_gradient_matches_finite_differences_nine_links_and_field():
    swimmer = Swimmer(9)
    par, p0 = gaits.parse_gait_spec("pair:1,6", 8)
    rng = np.random.default_rng(3)
    p = p0 + 0.1 * rng.standard_normal(p0.shape)
    ev = eff.efficiency_and_gradient(swimmer, par, p)
    assert ev.gradient.shape == (264,)
    idx = rng.choice(par.n_params, 12, replace=False)
    np.testing.assert_allclose(ev.gradient[idx], _fd_efficiency(swimmer, par, p, idx), rtol=1e-5, atol=1e-9)
    # the field over phase is the parameterization-free gradient: d gamma/dp = integral G . dr/dp dphi
    jac = par.jacobian(p, ev.phi)
    np.testing.assert_allclose(
        np.einsum("kd,kdn->n", ev.field, jac) * (2 * np.pi / ev.phi.size), ev.gradient, rtol=1e-9, atol=1e-12
    )


def test_shape_field_gradient_matches_perturbation(three):
    par, p0 = gaits.circle(0.8)
    phi = eff.cycle_phases(128)
    shapes = par.shapes(p0, phi)
    _, field = eff.shape_field_gradient(three, shapes)
    # perturb with a smooth bump in shape space; first-order change = integral G . dr dphi
    bump = 1e-5 * np.stack([np.cos(2 * phi), np.sin(3 * phi)], -1)
    up = three.evaluate_cycle(shapes + bump).efficiency
    dn = three.evaluate_cycle(shapes - bump).efficiency
    predicted = np.sum(field * bump[:-1]) * (phi[1] - phi[0])
    assert (up - dn) / 2 == pytest.approx(predicted, rel=1e-5)


@pytest.mark.slow
def test_true_optimum_is_stationary_and_better(three):
    par, p0 = gaits.parse_gait_spec("pair:0,1", 2)
    p_opt, gamma = eff.true_optimum(three, par, p0, samples=96)
    ev = eff.efficiency_and_gradient(three, par, p_opt, samples=96)
    assert gamma == pytest.approx(ev.efficiency)
    assert gamma > 0.1  # the 3-link optimum with this parameterization (COT about 9)
    ev0 = eff.efficiency_and_gradient(three, par, p0 + 0.01, samples=96)
    assert np.linalg.norm(ev.gradient) < 1e-3 * np.linalg.norm(ev0.gradient)
    rng = np.random.default_rng(4)
    others = eff.efficiency(three, par, p_opt + 0.02 * rng.standard_normal((20, par.n_params)), samples=96)
    assert np.all(others < gamma)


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
    offset = eff.align_phase(model, par, p)
    ev = eff.efficiency_and_gradient(model, par, p, phase_offset=offset)
    h = 1e-6
    for i in (0, 1, 2, 5, 36, 40):
        e = np.zeros_like(p)
        e[i] = h
        up, dn = eff.efficiency(model, par, np.stack([p + e, p - e]), phase_offset=offset)
        assert ev.gradient[i] == pytest.approx((up - dn) / (2 * h), rel=1e-5, abs=1e-9)


def test_model_gradient_agrees_with_true_gradient_at_low_noise(ellipse_trial):
    swimmer, par, p, _, model = ellipse_trial
    ev = eff.efficiency_and_gradient(model, par, p)
    truth = eff.efficiency_and_gradient(swimmer, par, p)
    cosine = ev.gradient @ truth.gradient / np.linalg.norm(ev.gradient) / np.linalg.norm(truth.gradient)
    assert cosine > 0.95
    assert ev.efficiency == pytest.approx(truth.efficiency, rel=0.02)


def test_align_phase_recovers_a_shift_of_the_commanded_gait(ellipse_trial):
    _, par, p, _, model = ellipse_trial
    base = eff.align_phase(model, par, p)
    shifted = p.copy()
    shifted[[2, 35]] += 0.7  # r(phi) -> r(phi + 0.7) (no bumps)
    assert np.angle(np.exp(1j * (eff.align_phase(model, par, shifted) - (base + 0.7)))) == pytest.approx(0, abs=0.01)


def test_measured_cycles_match_the_noise_free_efficiency_at_low_noise(ellipse_trial):
    swimmer, par, p, table, model = ellipse_trial
    measured = eff.measured_cycles(table, model.phase_)
    truth = eff.efficiency(swimmer, par, p)
    assert measured.cost.size >= 28
    assert measured.efficiency == pytest.approx(float(truth), rel=0.02)
    assert 0 < measured.standard_error < 0.01 * abs(measured.efficiency)


@pytest.fixture(scope="module", params=["swimmer", "measured"])
def replicated(request):
    """A LocalModel of 30 cycles at the 3-link optimum (cost hypothesis or measured metric) and 12 of its
    re-weighted moving-block bootstrap replicates (LocalModel.replicates)."""
    import warnings

    from gaitlab.gaits import cycle_parameterization
    from gaitlab.model import LocalModel
    from gaitlab.score import block_indices
    from gaitlab.simulate import simulate
    from gaitlab.studies.simulated import cached_true_optimum
    from gaitlab.table import from_frame

    par, _ = gaits.parse_gait_spec("pair:0,1", 2)
    p_opt, _ = cached_true_optimum(3, "pair:0,1")
    table = from_frame(simulate(Swimmer(3), gaits.Gait(par, p_opt), 30, seed=5))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = LocalModel(cost=request.param).fit(table)
        picks = block_indices(np.random.default_rng(1), model.n_units_, 4, 12)
        weights = np.stack([np.bincount(pick, minlength=model.n_units_) for pick in picks]).astype(float)
        reps = model.replicates(weights)
    fpar, fp = cycle_parameterization(model.cycle_.coefficients_)
    return model, reps, fpar, fp


def test_replicate_fields_equal_each_replicate_evaluated_alone(replicated):
    model, reps, par, p = replicated
    order = 1 if model.metric_ is None else 2  # a measured M(r) in shape coordinates: exact (the score's order)
    fields = eff.ReplicateFields(reps, cost_order=order)
    gammas, grads = eff.efficiencies_and_gradients(fields, par, p)
    alone = [eff.efficiency_and_gradient(eff.ModelField(rep, cost_order=order), par, p) for rep in reps]
    assert gammas.shape == (len(reps),) and grads.shape == (len(reps), par.n_params)
    np.testing.assert_allclose(gammas, [a.efficiency for a in alone], rtol=1e-10)
    np.testing.assert_allclose(grads, [a.gradient for a in alone], rtol=1e-10, atol=1e-10 * np.abs(grads).max())
    # several gaits at once (the headroom's secant curvature): (B, gaits)
    rng = np.random.default_rng(2)
    gaits_p = p + 0.02 * rng.standard_normal((3, p.size))
    batched = eff.efficiency(fields, par, gaits_p)
    each = np.array([eff.efficiency(eff.ModelField(rep, cost_order=order), par, gaits_p) for rep in reps])
    assert batched.shape == (len(reps), 3)
    np.testing.assert_allclose(batched, each, rtol=1e-10)
    assert np.ptp(gammas) > 1e-6 * abs(gammas.mean())  # the replicates differ: the comparison is not vacuous


def test_replicate_fields_gradient_matches_finite_differences(replicated):
    model, reps, par, p = replicated
    fields = eff.ReplicateFields(reps[:3], cost_order=1 if model.metric_ is None else 2)
    _, grads = eff.efficiencies_and_gradients(fields, par, p)
    h = 1e-6
    for i in (0, 3, par.n_params - 1):
        e = np.zeros_like(p)
        e[i] = h
        up, dn = eff.efficiency(fields, par, np.stack([p + e, p - e])).T
        np.testing.assert_allclose(grads[:, i], (up - dn) / (2 * h), rtol=1e-5, atol=1e-9)


def test_replicate_fields_refuse_models_of_different_cycles(replicated):
    import copy
    from dataclasses import replace

    model, reps, _, _ = replicated
    other = replace(reps[0], cycle_=copy.copy(model.cycle_))  # an equal cycle, but another fit's object
    assert not eff.ReplicateFields.stackable([reps[0], other])
    with pytest.raises(InputError, match="replicates of one fitted model"):
        eff.ReplicateFields([reps[0], other])


@pytest.mark.parametrize("size", [0.0, 1e-3, 0.05, 0.3, 1.5])
def test_row_right_jacobian_truncated_series_equals_the_full_series(size):
    """The rows u^T J_r(xi) summed only up to the terms that can matter (``right_jacobian_terms``) equal
    u^T of se2.right_jacobian's full 16-term series (independent: 3 x 3 matrices by Horner's rule) to
    1e-15 of |u|, and the truncation's own bound holds against the explicit tail."""
    from gaitlab import se2

    rng = np.random.default_rng(4)
    xi = size * rng.uniform(-1, 1, (50, 3))
    u = rng.standard_normal((50, 3))
    full = np.einsum("ni,nij->nj", u, se2.right_jacobian(xi))
    fast = eff._row_right_jacobian(u, xi)
    assert np.max(np.abs(fast - full)) <= 1e-15 * np.max(np.abs(u))
    n = eff.right_jacobian_terms(xi)
    assert 1 <= n <= 16
    if size <= 0.05:
        assert n <= 9  # a sampled cycle's segments need about half the series
    tail = np.einsum("ni,nij->nj", u, se2.right_jacobian(xi)) - np.einsum(
        "ni,nij->nj", u, se2.right_jacobian(xi, terms=n)
    )
    assert np.max(np.abs(tail)) <= max(eff.RIGHT_JACOBIAN_TAIL, 1e-16) * np.max(np.abs(u)) * 4


def test_shared_coefficients_contract_as_the_broadcast_einsums():
    """The fitted model's per-segment coefficients and linearized metric, shared by a batch of gaits and
    contracted by one product per segment, against the same sums written as broadcast einsums."""
    rng = np.random.default_rng(6)
    K, d, lead = 12, 3, (4, 2)
    C, B, A, dA = (rng.standard_normal((K, 3) + (d,) * n) for n in (0, 1, 1, 2))
    theta, dtheta, r_mid, dr = (
        rng.standard_normal((K, d)),
        rng.standard_normal((K, d)),
        *rng.standard_normal((2,) + lead + (K, d)),
    )
    dphi = np.full(K, 0.1)
    xi, dxi_dr, dxi_ddr = eff._model_steps((C, B, A, dA, theta, dtheta), 2.0, r_mid, dr, dphi, True)
    delta, e, tau = r_mid - theta, dr - dtheta * 0.1, 0.05
    expected_ddr = A + np.einsum("kaij,...kj->...kai", dA, delta)
    np.testing.assert_allclose(dxi_ddr, expected_ddr, rtol=1e-13)
    np.testing.assert_allclose(dxi_dr, B * tau + np.einsum("kaij,...ki->...kaj", dA, e), rtol=1e-13)
    expected_xi = (C + np.einsum("kaj,...kj->...ka", B, delta)) * tau + np.einsum(
        "...kai,...ki->...ka", expected_ddr, e
    )
    np.testing.assert_allclose(xi, expected_xi, rtol=1e-13)
    S = rng.standard_normal((K, d, d))
    M0, dM0 = S @ np.swapaxes(S, -1, -2) + d * np.eye(d), 0.1 * rng.standard_normal((K, d, d, d))
    dM0 = 0.5 * (dM0 + np.swapaxes(dM0, 1, 2))
    M, dM = eff._linearized_metric(theta, M0, dM0, r_mid, True)
    np.testing.assert_allclose(M, M0 + np.einsum("kijl,...kl->...kij", dM0, delta), rtol=1e-13)
    shared = eff._metric_cost(M, dM, dr)
    broadcast = eff._metric_cost(M, np.broadcast_to(dM0, lead + dM0.shape), dr)
    for a, b in zip(shared, broadcast, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-13)


@pytest.mark.parametrize("order", [1, 2])
def test_cost_expansion_cost_equals_the_metric_and_finite_differences(order):
    """CostExpansion.cost (to second order without forming dM(r) per cycle) against the cost of its own
    ``metric`` (M(r) and dM(r) written out: dM + d2M[delta] per cycle) through _metric_cost, and its
    derivatives against central differences of that cost."""
    from gaitlab.metric import SwimmerCost

    K, d = 24, 3
    phi = np.linspace(0.0, 2 * np.pi, K, endpoint=False)
    theta = 0.5 * np.stack([np.cos(phi), np.sin(phi), np.cos(phi + 1.0)], -1)
    expansion = eff.CostExpansion(SwimmerCost(d + 1), theta, phi, order)
    rng = np.random.default_rng(4)
    r_mid = theta + 0.2 * rng.standard_normal((2, 3, K, d))
    dr = 0.1 * rng.standard_normal((2, 3, K, d))
    cost, ds_dr, ds_ddr = expansion.cost(r_mid, dr, derivatives=True)
    M, dM = expansion.metric(r_mid, derivatives=True)
    assert M.shape == (2, 3, K, d, d)
    ref = eff._metric_cost(M, dM, dr)
    for fast, slow in zip((cost, ds_dr, ds_ddr), ref, strict=True):
        np.testing.assert_allclose(fast, slow, rtol=1e-12, atol=1e-14 * np.abs(slow).max())
    if order == 1:  # the linearized metric: the same arithmetic as before
        assert all(np.array_equal(a, b) for a, b in zip((cost, ds_dr, ds_ddr), ref, strict=True))
    assert np.allclose(expansion.cost(r_mid, dr, derivatives=False)[0], cost, rtol=1e-14, atol=0)
    h = 1e-6
    for k, i in ((0, 0), (7, 2), (K - 1, 1)):
        e = np.zeros((K, d))
        e[k, i] = h
        total = lambda r, s: eff._metric_cost(expansion.metric(r, False)[0], None, s)[0]  # noqa: E731
        np.testing.assert_allclose(
            ds_dr[..., k, i], (total(r_mid + e, dr) - total(r_mid - e, dr)) / (2 * h), rtol=1e-6, atol=1e-9
        )
        np.testing.assert_allclose(
            ds_ddr[..., k, i], (total(r_mid, dr + e) - total(r_mid, dr - e)) / (2 * h), rtol=1e-6, atol=1e-9
        )
    if order == 2:  # the second-order terms act (the comparison is not of the linearized metric)
        lin = eff.CostExpansion(SwimmerCost(d + 1), theta, phi, 1).cost(r_mid, dr, derivatives=False)[0]
        assert np.max(np.abs(lin - cost)) > 1e-4 * np.max(np.abs(cost))
