"""The written contracts: the library's parts satisfy them, and a part written against a contract alone (a
user's own parameterization) works where the library's do."""

import numpy as np
import pytest

from gaitlab import gaits
from gaitlab.contracts import FittedLocalModel, GaitFamily, MotionField, Parameterization, TrueModel
from gaitlab.efficiency import ModelField, SwimmerField, efficiency_and_gradient
from gaitlab.model import LocalModel
from gaitlab.score import Subspace
from gaitlab.simulate import simulate
from gaitlab.swimmer import Swimmer
from gaitlab.table import from_frame


class AxisEllipse:
    """A parameterization written against the contract only: r(phi) = (a cos phi, b sin phi), p = (a, b)."""

    dim = 2
    n_params = 2

    def shapes(self, p, phi):
        p, phi = np.asarray(p, dtype=float), np.asarray(phi, dtype=float)
        return np.stack([p[..., :1] * np.cos(phi), p[..., 1:] * np.sin(phi)], axis=-1)

    def velocities(self, p, phi):
        p, phi = np.asarray(p, dtype=float), np.asarray(phi, dtype=float)
        return np.stack([-p[..., :1] * np.sin(phi), p[..., 1:] * np.cos(phi)], axis=-1)

    def jacobian(self, p, phi):
        phi = np.asarray(phi, dtype=float)
        jac = np.zeros(phi.shape + (2, 2))
        jac[:, 0, 0], jac[:, 1, 1] = np.cos(phi), np.sin(phi)
        return jac

    def to_dict(self):
        return {"kind": "axis_ellipse", "dim": 2, "order": 1}


def test_the_library_parts_satisfy_their_contracts():
    swimmer = Swimmer(3)
    assert isinstance(swimmer, TrueModel) and not isinstance(swimmer, FittedLocalModel)
    assert all(isinstance(p, Parameterization) for p in (gaits.EllipseBumps(2, 4), gaits.Fourier(2, 3), AxisEllipse()))
    fourier = gaits.Fourier(2, 3)
    n = fourier.n_params
    sub = Subspace(fourier, np.zeros(n), np.eye(n)[:, :4], np.tile(np.eye(2), (8, 1, 1)))
    assert isinstance(sub, GaitFamily) and not isinstance(sub, Parameterization)  # shapes only: not saved
    assert not isinstance(LocalModel(), FittedLocalModel)  # an unfitted model has no cycle_ yet
    table = from_frame(simulate(swimmer, gaits.Gait(*gaits.circle(0.8)), 12, seed=2, noise_scale=0.3))
    model = LocalModel(cost="swimmer").fit(table)
    assert isinstance(model, FittedLocalModel) and not isinstance(model, TrueModel)
    assert isinstance(SwimmerField(swimmer), MotionField) and isinstance(ModelField(model), MotionField)


def test_a_parameterization_written_to_the_contract_gets_exact_gradients():
    swimmer, par, p = Swimmer(3), AxisEllipse(), np.array([0.9, 0.6])
    ev = efficiency_and_gradient(swimmer, par, p)
    h = 1e-6
    for i in range(2):
        e = np.eye(2)[i] * h
        up = efficiency_and_gradient(swimmer, par, p + e).efficiency
        dn = efficiency_and_gradient(swimmer, par, p - e).efficiency
        assert ev.gradient[i] == pytest.approx((up - dn) / (2 * h), rel=1e-6)
    # the same gait written as a library Fourier gait: the same efficiency
    fourier = gaits.Fourier(2, 1)
    q = np.array([0.0, 0.9, 0.0, 0.0, 0.0, 0.6])  # (a0, a1, b1) per joint
    assert efficiency_and_gradient(swimmer, fourier, q).efficiency == pytest.approx(ev.efficiency, rel=1e-12)
