"""MetricRegression (eq. 14, 23-25) against a known metric M(r) = M0 + M1 r; cost hypotheses and parse_cost."""

import json

import numpy as np
import pytest

from gaitlab.metric import (
    DiagonalCost,
    IdentityCost,
    MatrixCost,
    MeasuredCost,
    MetricRegression,
    ShapeMetricRegression,
    SwimmerCost,
    metric_features,
    metric_unknowns,
    parse_cost,
)
from tests.test_connection import synthetic

PHI = np.linspace(0, 2 * np.pi, 40, endpoint=False)


def known_metric(d, seed=5):
    rng = np.random.default_rng(seed)
    L = rng.normal(size=(d, d))
    M0 = L @ L.T + d * np.eye(d)
    M1 = 0.3 * rng.normal(size=(d, d, d))
    M1 = M1 + M1.transpose(1, 0, 2)
    return M0, M1, lambda r: M0 + np.einsum("ijk,...k->...ij", M1, r)


def power_data(d, cycles, noise=0.0, seed=0):
    t, r, r_dot, _, cyc, *_ = synthetic(d, cycles, seed=seed)
    M0, M1, Mf = known_metric(d)
    P = np.einsum("ni,nij,nj->n", r_dot, Mf(r), r_dot)
    P = P + noise * np.random.default_rng(seed + 100).normal(size=P.size)
    return t, r, r_dot, P, cyc, M1, Mf


@pytest.mark.parametrize("d", [2, 3])
def test_recovers_quadratic_plus_linear_metric(d):
    t, r, r_dot, P, cyc, M1, Mf = power_data(d, 12)
    reg = MetricRegression().fit(t, r, r_dot, P, cyc)
    co = reg.coefficients(PHI)
    np.testing.assert_allclose(co.M, Mf(cyc.shape(PHI)), atol=1e-4 * np.abs(Mf(cyc.shape(PHI))).max())
    np.testing.assert_allclose(co.dM, np.broadcast_to(M1, co.dM.shape), atol=1e-3 * np.abs(M1).max())
    np.testing.assert_allclose(co.M, np.swapaxes(co.M, -1, -2))
    t2, r2, rd2, P2, *_ = power_data(d, 3, seed=9)
    np.testing.assert_allclose(reg.predict(t2, r2, rd2), P2, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(reg.metric_at(r2[:50], t2[:50]), Mf(r2[:50]), atol=1e-4)
    assert reg.min_eigenvalue_ > 0
    assert reg.signal_to_noise_["M"] > 1e3 and reg.signal_to_noise_["dM"] > 1e3  # exact data


def test_noisy_power_recovery_and_held_out_cost():
    t, r, r_dot, P, cyc, M1, Mf = power_data(2, 30, noise=0.01)
    reg = MetricRegression().fit(t, r, r_dot, P, cyc)
    co = reg.coefficients(PHI)
    M_true = Mf(cyc.shape(PHI))
    assert np.abs(co.M - M_true).max() < 0.05 * np.abs(M_true).max()
    assert reg.signal_to_noise_["M"] > reg.signal_to_noise_["dM"]  # dM is the weakly excited block
    t2, r2, rd2, P2, *_ = power_data(2, 5, seed=4)
    dt = t2[1] - t2[0]
    cost_pred = np.sqrt(np.clip(reg.predict(t2, r2, rd2), 0, None)).sum() * dt
    cost_true = np.sqrt(P2).sum() * dt
    assert abs(cost_pred / cost_true - 1) < 0.002


def test_feature_count_and_refusal():
    assert metric_unknowns(8) == 1 + 8 + 36 + 8 + 64 + 288
    x = metric_features(np.ones((5, 3)), np.ones((5, 3)))
    assert x.shape == (5, metric_unknowns(3))
    t, r, r_dot, P, cyc, *_ = power_data(6, 8)
    with pytest.raises(ValueError, match=r"MetricRegression \(d=6\).*need at least \d+ cycles"):
        MetricRegression().fit(t, r, r_dot, P, cyc)
    t, r, r_dot, P, cyc, *_ = power_data(2, 6)
    with pytest.raises(ValueError, match=r"power: 1 non-finite rows \(first rows \[3\]\)"):
        MetricRegression().fit(t, r, r_dot, np.where(np.arange(P.size) == 3, np.inf, P), cyc)


def test_measured_cost_is_the_linearized_metric():
    t, r, r_dot, P, cyc, M1, Mf = power_data(2, 10)
    cost = MeasuredCost(MetricRegression().fit(t, r, r_dot, P, cyc))
    shapes = cyc.shape(PHI) + 0.05
    np.testing.assert_allclose(cost.metric(shapes, PHI), Mf(shapes), atol=1e-4)
    np.testing.assert_allclose(cost.metric_derivative(shapes, PHI), np.broadcast_to(M1, (40, 2, 2, 2)), atol=1e-3)
    assert cost.to_dict()["kind"] == "measured"
    with pytest.raises(ValueError, match="phase"):
        cost.metric(shapes)
    with pytest.raises(ValueError, match="not fitted"):
        MeasuredCost(MetricRegression())


def test_hypothesis_costs_and_spd_checks():
    r = np.zeros((7, 3))
    np.testing.assert_array_equal(IdentityCost(3).metric(r), np.broadcast_to(np.eye(3), (7, 3, 3)))
    np.testing.assert_array_equal(DiagonalCost([1, 2, 3]).metric(r)[0], np.diag([1.0, 2, 3]))
    assert DiagonalCost([1, 2, 3]).metric_derivative(r).shape == (7, 3, 3, 3)
    with pytest.raises(ValueError, match="symmetric"):
        MatrixCost([[1.0, 0.5], [0.0, 1.0]])
    with pytest.raises(ValueError, match="positive definite"):
        MatrixCost([[1.0, 2.0], [2.0, 1.0]])
    with pytest.raises(ValueError, match="> 0"):
        DiagonalCost([1.0, -1.0])
    sw = SwimmerCost(4, drag_ratio=3.0)
    shapes = np.random.default_rng(0).normal(size=(5, 3))
    M = sw.metric(shapes)
    assert M.shape == (5, 3, 3) and (np.linalg.eigvalsh(M) > 0).all()
    h = 1e-6
    fd = (sw.metric(shapes + h * np.eye(3)[1]) - sw.metric(shapes - h * np.eye(3)[1])) / (2 * h)
    np.testing.assert_allclose(sw.metric_derivative(shapes)[..., 1], fd, atol=1e-6)
    both = sw.metric_and_derivative(shapes)  # the one-pass form agrees with the two calls
    np.testing.assert_allclose(both[0], M, rtol=0, atol=1e-14)
    np.testing.assert_allclose(both[1], sw.metric_derivative(shapes), rtol=0, atol=1e-14)
    diagonal = DiagonalCost([1.0, 2.0, 3.0])
    assert [a.shape for a in diagonal.metric_and_derivative(shapes)] == [(5, 3, 3), (5, 3, 3, 3)]
    assert sw.to_dict() == {"kind": "swimmer", "dim": 3, "links": 4, "drag_ratio": 3.0}


def test_parse_cost(tmp_path):
    assert isinstance(parse_cost("identity", 2), IdentityCost)
    np.testing.assert_array_equal(parse_cost("diagonal:1,4", 2).M, np.diag([1.0, 4.0]))
    path = tmp_path / "m.json"
    path.write_text(json.dumps({"matrix": [[2.0, 0.5], [0.5, 1.0]]}))
    np.testing.assert_array_equal(parse_cost(f"matrix:{path}", 2).M, [[2.0, 0.5], [0.5, 1.0]])
    assert parse_cost("swimmer", 2).drag_ratio == 2.0 and parse_cost("swimmer:3.5", 2).drag_ratio == 3.5
    assert parse_cost("swimmer", 2).links == 3
    cases = {
        "diagonal:1,2,3": "3 weights for a 2-dimensional",
        "diagonal:a,b": "numbers",
        f"matrix:{tmp_path / 'missing.json'}": "not found",
        f"matrix:{path}": r"shape \(2, 2\), expected \(3, 3\)",
        "swimmer:fast": "drag ratio must be a number",
        "swimmer:-1": "> 0",
        "measured": "needs a power column",
        "euclid": "unknown spec",
    }
    for spec, message in cases.items():
        dim = 3 if spec.startswith("matrix") and "missing" not in spec else 2
        with pytest.raises(ValueError, match=message):
            parse_cost(spec, dim)
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ValueError, match="not JSON"):
        parse_cost(f"matrix:{tmp_path / 'bad.json'}", 2)


def test_parse_cost_reads_its_own_to_dict_and_names_the_field():
    from gaitlab.errors import InputError
    from gaitlab.metric import check_cost

    r = np.array([[0.3, -0.2], [0.0, 0.5]])
    for cost in (
        IdentityCost(2),
        DiagonalCost([1.0, 3.0]),
        MatrixCost(np.array([[2.0, 0.5], [0.5, 1.0]])),
        SwimmerCost(3, drag_ratio=4.0),
    ):
        again = parse_cost(cost.to_dict(), 2)
        assert type(again) is type(cost)
        np.testing.assert_allclose(again.metric(r), cost.metric(r))
    with pytest.raises(InputError, match="dimension 3") as info:
        parse_cost({"kind": "identity", "dim": 3}, 2)
    assert info.value.field == "cost"
    with pytest.raises(InputError, match="inline"):
        parse_cost("matrix:/etc/passwd", 2, files=False)
    with pytest.raises(InputError, match="not symmetric"):
        parse_cost({"kind": "matrix", "matrix": [[1.0, 0.5], [0.0, 1.0]]}, 2)
    check_cost("measured", 2, has_power=True)
    check_cost("diagonal:1,2", 2, has_power=False)
    for spec, message in (("measured", "power column"), ("measured:x", "no argument"), ("diagonal:1", "1 weights")):
        with pytest.raises(InputError, match=message):
            check_cost(spec, 2, has_power=spec != "measured")


# ------------------------------------------------------------------------- metric in shape coordinates
def quadratic_metric(d, seed=7):
    """M(r) = M0 + sum_k M1_k r_k + sum_kl M2_kl r_k r_l, positive definite near r = 0, and its dM."""
    rng = np.random.default_rng(seed)
    L = rng.normal(size=(d, d))
    M0 = L @ L.T + d * np.eye(d)
    M1 = 0.3 * rng.normal(size=(d, d, d))
    M1 = M1 + M1.transpose(1, 0, 2)
    M2 = 0.2 * rng.normal(size=(d, d, d, d))
    M2 = M2 + M2.transpose(1, 0, 2, 3)
    M2 = M2 + M2.transpose(0, 1, 3, 2)

    def M(r):
        return M0 + np.einsum("ijk,...k->...ij", M1, r) + np.einsum("ijkl,...k,...l->...ij", M2, r, r)

    def dM(r):
        return np.broadcast_to(M1, r.shape[:-1] + M1.shape) + 2 * np.einsum("ijkl,...l->...ijk", M2, r)

    return M, dM


@pytest.mark.parametrize("d", [2, 3])
def test_shape_metric_recovers_a_quadratic_metric_and_picks_its_degree(d):
    """Exact power of a metric quadratic in r: held-out error picks degree 2 over 1, and M(r), dM(r) (its
    closed-form derivative) are recovered at shapes of another recording."""
    t, r, r_dot, _, cyc, *_ = synthetic(d, 12, spread=0.3)
    M, dM = quadratic_metric(d)
    P = np.einsum("ni,nij,nj->n", r_dot, M(r), r_dot)
    reg = ShapeMetricRegression(degrees=(1, 2)).fit(t, r, r_dot, P, cyc)
    assert reg.degree_ == 2 and reg.heldout_r2_ > 1 - 1e-8
    assert reg.heldout_errors_[(1, reg.ridge_)] > 1e3 * reg.heldout_errors_[(2, reg.ridge_)]
    _, r2, rd2, *_ = synthetic(d, 2, seed=3, spread=0.3)
    np.testing.assert_allclose(reg.metric(r2), M(r2), atol=1e-5 * np.abs(M(r2)).max())
    np.testing.assert_allclose(reg.metric_derivative(r2), dM(r2), atol=1e-4 * np.abs(dM(r2)).max())
    np.testing.assert_allclose(reg.predict(None, r2, rd2), np.einsum("ni,nij,nj->n", rd2, M(r2), rd2), rtol=1e-5)
    co = reg.coefficients(PHI)  # along the cycle: the metric at the cycle's shapes
    np.testing.assert_allclose(co.M, M(cyc.shape(PHI)), atol=1e-5 * np.abs(co.M).max())
    assert reg.signal_to_noise_["M"] > 1e3 and reg.signal_to_noise_["dM"] > 1e3  # exact data


def test_shape_metric_in_principal_axes_spans_the_same_polynomials():
    """curved_axes = d is the full degree-2 basis rotated to the data's principal axes: it recovers a metric
    quadratic in r as exactly, with dM through the rotation; curved_axes = 1 keeps only the second-order
    monomials that hold the first axis (1 + d + d of them) and recovers a metric curved that way."""
    d = 3
    t, r, r_dot, _, cyc, *_ = synthetic(d, 12, spread=0.3)
    _, r2, _, *_ = synthetic(d, 2, seed=3, spread=0.3)
    M, dM = quadratic_metric(d)
    P = np.einsum("ni,nij,nj->n", r_dot, M(r), r_dot)
    rotated = ShapeMetricRegression(degree=2, curved_axes=d).fit(t, r, r_dot, P, cyc)
    assert len(rotated.monomials_) == 1 + d + d * (d + 1) // 2 and not np.allclose(rotated.axes_, np.eye(d))
    np.testing.assert_allclose(rotated.axes_.T @ rotated.axes_, np.eye(d), atol=1e-12)
    np.testing.assert_allclose(rotated.metric(r2), M(r2), atol=1e-5 * np.abs(M(r2)).max())
    np.testing.assert_allclose(rotated.metric_derivative(r2), dM(r2), atol=1e-4 * np.abs(dM(r2)).max())
    u, c = rotated.axes_[:, 0], r.mean(axis=0)  # the recording's first principal axis and mean shape
    rng = np.random.default_rng(4)
    N = rng.normal(size=(d, d, d))
    N = 0.3 * (N + N.transpose(1, 0, 2))

    def curved(x):  # M0 + (u . y) N[y], y = x - c: second order only through the first axis
        return M(np.zeros(d)) + ((x - c) @ u)[..., None, None] * np.einsum("ijk,...k->...ij", N, x - c)

    P1 = np.einsum("ni,nij,nj->n", r_dot, curved(r), r_dot)
    one = ShapeMetricRegression(degree=2, curved_axes=1).fit(t, r, r_dot, P1, cyc)
    assert len(one.monomials_) == 1 + d + d and one.heldout_r2_ > 1 - 1e-8
    np.testing.assert_allclose(one.metric(r2), curved(r2), atol=1e-5 * np.abs(curved(r2)).max())
    x, h = r2[::50], 1e-6
    fd = np.stack([(one.metric(x + h * e) - one.metric(x - h * e)) / (2 * h) for e in np.eye(d)], axis=-1)
    np.testing.assert_allclose(one.metric_derivative(x), fd, atol=1e-7 * np.abs(fd).max())
    np.testing.assert_array_equal(one.at(x).M, one.metric(x))
    np.testing.assert_array_equal(one.at(x).dM, one.metric_derivative(x))


def test_shape_metric_derivative_is_the_derivative_of_its_metric():
    """dM of a fitted degree-2 model equals central differences of its M (the derivative code, independently)."""
    t, r, r_dot, _, cyc, *_ = synthetic(3, 8, spread=0.3)
    M, _ = quadratic_metric(3, seed=2)
    P = np.einsum("ni,nij,nj->n", r_dot, M(r), r_dot) * (1 + 0.05 * np.sin(3 * r[:, :1]).sum(-1))  # not quadratic
    reg = ShapeMetricRegression(degree=2).fit(t, r, r_dot, P, cyc)
    x, h = r[::97], 1e-6
    fd = np.stack([(reg.metric(x + h * e) - reg.metric(x - h * e)) / (2 * h) for e in np.eye(3)], axis=-1)
    np.testing.assert_allclose(reg.metric_derivative(x), fd, atol=1e-7 * np.abs(fd).max())


def test_shape_metric_replicates_are_the_linearized_weighted_refit():
    """A replicate's coefficients equal the exact refit with those unit weights to first order: the gap
    shrinks as the square of the weights' departure from one."""
    t, r, r_dot, _, cyc, *_ = synthetic(2, 12, spread=0.3)
    M, _ = quadratic_metric(2)
    rng = np.random.default_rng(1)
    P = np.einsum("ni,nij,nj->n", r_dot, M(r), r_dot) + 0.5 * rng.normal(size=t.size)
    units = np.floor(t / (2 * np.pi)).astype(int)
    reg = ShapeMetricRegression(degree=2, ridge=1e-8).fit(t, r, r_dot, P, cyc, units=units)
    same = reg.replicates(np.ones((1, reg.n_units_)))[0]
    np.testing.assert_array_equal(same.coef_, reg.coef_)
    u = rng.normal(size=reg.n_units_)
    gaps = []
    for eps in (0.1, 0.05):
        w = 1 + eps * u
        rep = reg.replicates(w[None])[0]
        Xw = reg._design(r, r_dot, reg.monomials_) * np.sqrt(w[units])[:, None]  # the weighted least squares
        beta = np.linalg.lstsq(Xw, P * np.sqrt(w[units]), rcond=None)[0]
        gaps.append(np.abs(rep.coef_.ravel() - beta).max() / np.abs(beta).max())
    assert gaps[1] < 0.35 * gaps[0]  # second order: halving eps quarters the gap
    with pytest.raises(ValueError, match="exact"):
        reg.replicates(np.ones((1, reg.n_units_)), exact=True)


def test_shape_metric_refusals_and_measured_cost():
    t, r, r_dot, _, cyc, *_ = synthetic(3, 1, spread=0.3, spc=120)  # 120 samples: 3 per unknown at degree 1
    M, _ = quadratic_metric(3)
    P = np.einsum("ni,nij,nj->n", r_dot, M(r), r_dot)
    with pytest.raises(ValueError, match="too few"):
        ShapeMetricRegression(degree=2).fit(t, r, r_dot, P, cyc)
    with pytest.raises(ValueError, match="degrees"):
        ShapeMetricRegression(degrees=(1.5,)).fit(t, r, r_dot, P, cyc)
    with pytest.raises(ValueError, match="not fitted"):
        MeasuredCost(ShapeMetricRegression())
    reg = ShapeMetricRegression(degree=1).fit(t, r, r_dot, P, cyc)
    out = MeasuredCost(reg).to_dict()
    assert out["kind"] == "measured" and out["degree"] == 1 and json.dumps(out)
