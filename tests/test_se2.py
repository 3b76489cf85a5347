"""SE(2) group algebra against matrix Lie-group truth (scipy expm, homogeneous matrices)."""

import numpy as np
import pytest
from scipy.linalg import expm

from gaitlab import se2

RNG = np.random.default_rng(20180101)


def hom(g):
    """Homogeneous 3x3 matrix of a pose (x, y, theta)."""
    x, y, th = g
    return np.array([[np.cos(th), -np.sin(th), x], [np.sin(th), np.cos(th), y], [0.0, 0.0, 1.0]])


def from_hom(H):
    return np.array([H[0, 2], H[1, 2], np.arctan2(H[1, 0], H[0, 0])])


def hat(xi):
    vx, vy, w = xi
    return np.array([[0.0, -w, vx], [w, 0.0, vy], [0.0, 0.0, 0.0]])


def random_xi(n, wmax=3.0):
    xi = RNG.normal(size=(n, 3))
    xi[:, 2] = RNG.uniform(-wmax, wmax, n)
    return xi


@pytest.mark.parametrize("w", [0.0, 1e-12, 3e-5, 1e-4, 1.0001e-4, 1e-2, 1.0, 3.0, -2.5])
def test_exp_matches_matrix_exponential(w):
    xi = np.array([0.7, -1.3, w])
    expected = from_hom(expm(hat(xi)))
    np.testing.assert_allclose(se2.exp(xi), expected, rtol=0, atol=1e-13)


def test_exp_log_round_trip_vectorized():
    xi = random_xi(500).reshape(5, 100, 3)
    xi[0, :10, 2] = RNG.normal(scale=1e-6, size=10)  # near-zero rotations use the series
    np.testing.assert_allclose(se2.log(se2.exp(xi)), xi, atol=1e-12)
    g = np.concatenate([RNG.normal(size=(200, 2)), RNG.uniform(-np.pi + 1e-3, np.pi - 1e-3, (200, 1))], -1)
    np.testing.assert_allclose(se2.exp(se2.log(g)), g, atol=1e-12)


def test_log_wraps_theta():
    g = np.array([0.3, -0.2, 0.4 + 4 * np.pi])
    xi = se2.log(g)
    assert abs(xi[2] - 0.4) < 1e-12
    np.testing.assert_allclose(se2.exp(xi)[:2], g[:2], atol=1e-12)


def test_compose_inverse_identities():
    g1, g2, g3 = (np.concatenate([RNG.normal(size=(50, 2)), RNG.uniform(-3, 3, (50, 1))], -1) for _ in range(3))
    for a, b in zip(g1[:5], g2[:5], strict=True):
        np.testing.assert_allclose(hom(se2.compose(a, b)), hom(a) @ hom(b), atol=1e-13)
    np.testing.assert_allclose(se2.compose(g1, se2.inverse(g1)), 0.0, atol=1e-13)
    np.testing.assert_allclose(se2.compose(se2.inverse(g1), g1), 0.0, atol=1e-13)
    left = se2.compose(se2.compose(g1, g2), g3)
    right = se2.compose(g1, se2.compose(g2, g3))
    np.testing.assert_allclose(left, right, atol=1e-12)
    # broadcasting: one pose against many
    np.testing.assert_allclose(se2.compose(g1[0], g2), np.stack([se2.compose(g1[0], b) for b in g2]), atol=1e-14)


def test_adjoint_conjugation():
    g = np.concatenate([RNG.normal(size=(40, 2)), RNG.uniform(-3, 3, (40, 1))], -1)
    xi = random_xi(40, wmax=2.0)
    lhs = se2.compose(se2.compose(g, se2.exp(xi)), se2.inverse(g))
    rhs = se2.exp(np.einsum("nij,nj->ni", se2.adjoint(g), xi))
    np.testing.assert_allclose(lhs[:, :2], rhs[:, :2], atol=1e-12)
    np.testing.assert_allclose(np.angle(np.exp(1j * (lhs[:, 2] - rhs[:, 2]))), 0.0, atol=1e-12)
    # Ad is a homomorphism: Ad_{g1 g2} = Ad_g1 Ad_g2
    np.testing.assert_allclose(
        se2.adjoint(se2.compose(g[:-1], g[1:])), se2.adjoint(g[:-1]) @ se2.adjoint(g[1:]), atol=1e-12
    )


def analytic_path(t):
    x, y, th = np.cos(t), np.sin(2 * t), 3 * t + np.sin(t)
    dx, dy, dth = -np.sin(t), 2 * np.cos(2 * t), 3 + np.cos(t)
    xi = np.stack([np.cos(th) * dx + np.sin(th) * dy, -np.sin(th) * dx + np.cos(th) * dy, dth], -1)
    return np.stack([x, y, th], -1), xi


def test_body_velocity_analytic_path_second_order_irregular():
    errors = []
    for n in (200, 400, 800):
        t = np.linspace(0, 4, n) + 0.3 * (4 / n) * np.sin(17 * np.arange(n))  # irregular, still increasing
        poses, xi = analytic_path(t)
        poses[:, 2] = np.angle(np.exp(1j * poses[:, 2]))  # wrapped input: must be unwrapped inside
        est = se2.body_velocity(poses, t)
        errors.append(np.abs(est - xi).max())
    assert errors[0] < 5e-3
    assert errors[0] / errors[1] > 3.0 and errors[1] / errors[2] > 3.0  # second order


def test_body_velocity_trailing_batch_axes():
    t = np.linspace(0, 2, 300)
    poses, _ = analytic_path(t)
    batch = np.stack([poses, poses + [1.0, 2.0, 0.0]], axis=1)  # (n, 2, 3): translation does not matter
    est = se2.body_velocity(batch, t)
    assert est.shape == (300, 2, 3)
    np.testing.assert_allclose(est[:, 0], est[:, 1], atol=1e-10)


def test_path_product_matches_sequential_compose():
    xi = random_xi(3 * 37).reshape(3, 37, 3) * 0.3
    expected = []
    for row in xi:
        g = np.zeros(3)
        partial = []
        for step in row:
            g = se2.compose(g, se2.exp(step))
            partial.append(g)
        expected.append(partial)
    expected = np.array(expected)
    np.testing.assert_allclose(se2.cumulative_product(xi), expected, atol=1e-12)
    np.testing.assert_allclose(se2.path_product(xi), expected[:, -1], atol=1e-12)


def test_path_product_of_split_constant_velocity_is_exp():
    xi = np.array([1.0, 0.5, 2.0])
    steps = np.tile(xi / 64, (64, 1))
    np.testing.assert_allclose(se2.path_product(steps), se2.exp(xi), atol=1e-13)


def test_complex_step_through_exp():
    xi = np.array([0.4, -0.8, 1.2])
    h = 1e-20
    for k in range(3):
        dxi = np.zeros(3)
        dxi[k] = 1.0
        cs = se2.exp(xi + 1j * h * dxi).imag / h
        fd = (se2.exp(xi + 1e-6 * dxi) - se2.exp(xi - 1e-6 * dxi)) / 2e-6
        np.testing.assert_allclose(cs, fd, atol=1e-8)


@pytest.mark.parametrize(
    "call",
    [
        lambda: se2.exp(np.zeros(2)),
        lambda: se2.log(np.zeros((4, 2))),
        lambda: se2.compose(np.zeros(3), np.array([0.0, np.nan, 0.0])),
        lambda: se2.inverse([1.0, np.inf, 0.0]),
        lambda: se2.path_product(np.zeros(3)),
        lambda: se2.body_velocity(np.zeros((5, 3)), np.array([0.0, 1, 1, 2, 3])),
        lambda: se2.body_velocity(np.zeros((5, 3)), np.arange(4.0)),
        lambda: se2.body_velocity(np.zeros((5, 3)), np.array([0.0, 1, np.nan, 2, 3])),
    ],
)
def test_bad_input_raises(call):
    with pytest.raises(ValueError):
        call()


def test_right_jacobian_matches_finite_differences():
    rng = np.random.default_rng(1)
    for scale in (1e-3, 0.3, 0.9):
        xi = scale * rng.standard_normal(3)
        J = se2.right_jacobian(xi)
        h = 1e-6
        for j in range(3):
            e = np.zeros(3)
            e[j] = h
            # exp(xi)^-1 exp(xi + e) = exp(J e) to first order; log of it / h is column j of J
            col = se2.log(se2.compose(se2.inverse(se2.exp(xi)), se2.exp(xi + e))) / h
            np.testing.assert_allclose(col, J[:, j], atol=1e-6)
