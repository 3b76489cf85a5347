"""Tests of gaitlab.fourier: the column order of the one Fourier basis, its derivative, and order selection."""

import numpy as np

from gaitlab.fourier import (
    fold_labels,
    fourier_derivative_design,
    fourier_design,
    fourier_design_by_recurrence,
    leading_blocks,
    select_order,
)


def test_column_order_is_constant_then_cos_sin_per_harmonic():
    b = fourier_design(np.array([0.0, np.pi / 2]), 2)
    np.testing.assert_allclose(b, [[1, 1, 0, 1, 0], [1, 0, 1, -1, 0]], atol=1e-12)


def test_derivative_design_matches_central_differences():
    phi, h = np.linspace(0.0, 2 * np.pi, 37), 1e-6
    numeric = (fourier_design(phi + h, 4) - fourier_design(phi - h, 4)) / (2 * h)
    np.testing.assert_allclose(fourier_derivative_design(phi, 4), numeric, atol=1e-8)


def test_select_order_finds_the_order_of_a_noisy_series():
    rng = np.random.default_rng(0)
    phase = np.linspace(0.0, 40 * 2 * np.pi, 8000, endpoint=False)
    coef = np.array([0.5, 1.0, -0.4, 0.0, 0.6, 0.3, -0.8])
    y = fourier_design(phase, 3) @ coef + 0.1 * rng.standard_normal(phase.size)
    groups = np.floor(phase / (2 * np.pi)).astype(int)
    order, errors = select_order(np.mod(phase, 2 * np.pi), y[:, None], groups, max_order=8)
    assert order == 3 and errors.shape == (9,)


def test_design_by_recurrence_equals_the_direct_design():
    """cos n phi + i sin n phi by repeated products with e^{i phi} (cross-validation's design) against the
    direct cosines and sines: equal to rounding accumulated over 30 products, and order 0 is the constant."""
    phi = np.random.default_rng(1).uniform(0.0, 2 * np.pi, 500)
    np.testing.assert_allclose(fourier_design_by_recurrence(phi, 30), fourier_design(phi, 30), rtol=0, atol=1e-13)
    X0 = fourier_design_by_recurrence(phi, 0)
    assert X0.shape == (500, 1) and np.all(X0 == 1.0)


def test_leading_blocks_solve_each_block_alone():
    """A padded block solves (and inverts) as the ridged block itself, with the identity beyond it."""
    rng = np.random.default_rng(3)
    Z = rng.standard_normal((2, 40, 9))
    G = np.swapaxes(Z, -1, -2) @ Z
    sizes = np.array([1, 3, 7, 9])
    A = leading_blocks(G, sizes)
    b = rng.standard_normal((2, 9, 2))
    for k, p in enumerate(sizes):
        block = G[:, :p, :p] + 1e-10 * np.trace(G[:, :p, :p], axis1=1, axis2=2)[:, None, None] / p * np.eye(p)
        np.testing.assert_array_equal(A[k][:, :p, :p], block)
        np.testing.assert_array_equal(A[k][:, p:, p:], np.broadcast_to(np.eye(9 - p), (2, 9 - p, 9 - p)))
        assert not A[k][:, :p, p:].any() and not A[k][:, p:, :p].any()
        x = np.linalg.solve(A[k], np.where(np.arange(9)[:, None] < p, b, 0.0))
        np.testing.assert_allclose(x[:, :p], np.linalg.solve(block, b[:, :p]), rtol=1e-10, atol=1e-12)
        assert not x[:, p:].any()


def test_select_order_errors_are_each_orders_held_out_refit():
    """select_order's errors against an explicit refit of every order on the other folds (the direct design,
    one least-squares solve per order and fold), weighted, scored on the fold left out."""
    rng = np.random.default_rng(5)
    phase = np.linspace(0.0, 25 * 2 * np.pi, 3000, endpoint=False) + 0.05 * rng.standard_normal(3000)
    y = np.column_stack([np.cos(2 * phase), np.sin(phase) ** 3]) + 0.2 * rng.standard_normal((3000, 2))
    groups = np.floor(phase / (2 * np.pi)).astype(int)
    w = rng.uniform(0.5, 2.0, 3000)
    phi = np.mod(phase, 2 * np.pi)
    order, errors = select_order(phi, y, groups, max_order=7, weights=w, min_order=1)
    folds = fold_labels(groups, 5)
    scale = y.var(axis=0)
    for k in range(1, 8):
        X = fourier_design(phi, k)
        total = []
        for f in range(5):
            train, test = folds != f, folds == f
            sw = np.sqrt(w[train])[:, None]
            beta = np.linalg.lstsq(X[train] * sw, y[train] * sw, rcond=None)[0]
            sse = (w[test][:, None] * (y[test] - X[test] @ beta) ** 2).sum(0)
            total.append(np.sum(sse / scale) / w[test].sum())
        np.testing.assert_allclose(errors[k], np.mean(total), rtol=1e-8)
    assert np.isnan(errors[0]) and order == 3
