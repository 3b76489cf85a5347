"""Tests of gaitlab.fourier: the column order of the one Fourier basis, its derivative, and order selection."""

import numpy as np

from gaitlab.fourier import fourier_derivative_design, fourier_design, fourier_designs_by_recurrence, select_order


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


def test_designs_by_recurrence_equal_the_direct_designs():
    """cos n phi + i sin n phi by repeated products with e^{i phi} (cross-validation's designs) against the
    direct cosines and sines: equal to rounding accumulated over 30 products, and order 0 is the constant."""
    phi = np.random.default_rng(1).uniform(0.0, 2 * np.pi, 500)
    X, D = fourier_designs_by_recurrence(phi, 30)
    np.testing.assert_allclose(X, fourier_design(phi, 30), rtol=0, atol=1e-13)
    np.testing.assert_allclose(D, fourier_derivative_design(phi, 30), rtol=0, atol=30 * 1e-13)
    X0, D0 = fourier_designs_by_recurrence(phi, 0)
    assert X0.shape == (500, 1) and np.all(X0 == 1.0) and np.all(D0 == 0.0)
