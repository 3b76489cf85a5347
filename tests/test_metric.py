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
