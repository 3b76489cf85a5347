"""Tests of gaitlab.steps: the Mahalanobis distance of eq. 22 and the step rules."""

from __future__ import annotations

import numpy as np
import pytest

from gaitlab import gaits
from gaitlab import steps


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
