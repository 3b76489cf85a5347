"""Efficiency of a gait and its exact gradient for any parameterization (paper sec. 3.1, eq. 9), under the
true swimmer or a fitted local model, and the efficiency measured from a recording's whole cycles.

One discretization serves the true swimmer and the fitted local model, the same as
``Swimmer.evaluate_cycle``: the cycle is sampled at ``phi_k = 2 pi k / K`` (k = 0..K, closed), segment k
uses the midpoint shape ``(r_k + r_{k+1}) / 2`` and the increment ``dr_k = r_{k+1} - r_k``; its body motion
``xi_k`` is exponentiated and the segments are multiplied in SE(2) (``g_net = exp(xi_0) ... exp(xi_{K-1})``,
eq. 5); the cost is ``s = sum_k sqrt(dr_k^T M dr_k)`` (eq. 2). The gradient of ``gamma = g_net[e] / s``
(eq. 9) is exact for this discretization: the derivative of each exponential is its right Jacobian, carried
to the end of the cycle by the adjoint of the remaining product, and the cost's goes through ``M`` and
``dM``. It is formed first with respect to every sampled shape (the parameterization-free gradient, a
shape-space field over phase) and then contracted with the parameterization's Jacobian: all parameters in
one vectorized evaluation.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import optimize as sp_optimize

from gaitlab import se2
from gaitlab.constants import DIRECTIONS, NOISE_FREE_SAMPLES, TWO_PI, direction_index
from gaitlab.contracts import (
    CostMetric,
    CycleCostField,
    FittedLocalModel,
    GaitFamily,
    MetricField,
    MotionField,
    Parameterization,
    TrueModel,
)
from gaitlab.errors import InputError, NoMotionError
from gaitlab.phase import cycle_starts
from gaitlab.power import recovered_fraction
from gaitlab.table import TrajectoryTable

if TYPE_CHECKING:
    from gaitlab.bodies import Body


def _direction_row(g_net: NDArray, direction: str) -> NDArray:
    """Rows w (..., 3) with d g_net[e] = w . eta for g_net exp(eta) (first order), g_net (..., 3)."""
    c, s = np.cos(g_net[..., 2]), np.sin(g_net[..., 2])
    zero, one = np.zeros_like(c), np.ones_like(c)
    rows = {"x": (c, -s, zero), "y": (s, c, zero), "theta": (zero, zero, one)}[direction]
    return np.stack(rows, axis=-1)


def _row_adjoint(w: NDArray, h: NDArray) -> NDArray:
    """Rows w^T Ad_h (..., 3) for rows w (..., 3) and poses h (..., 3) (se2.adjoint, without the matrices)."""
    c, s = np.cos(h[..., 2]), np.sin(h[..., 2])
    w0, w1 = w[..., 0], w[..., 1]
    return np.stack([w0 * c + w1 * s, w1 * c - w0 * s, w0 * h[..., 1] - w1 * h[..., 0] + w[..., 2]], axis=-1)


RIGHT_JACOBIAN_TAIL = 1e-17  # bound on the dropped terms of _row_right_jacobian's series, relative to |u|


def right_jacobian_terms(xi: NDArray, terms: int = 16, tail: float = RIGHT_JACOBIAN_TAIL) -> int:
    """How many terms of the series sum_n (-ad_xi)^n / (n + 1)! leave a remainder below ``tail`` |u| (at most
    ``terms``): on rows, |u (-ad_xi)^n|_inf <= |u|_inf c^n with c = max(|w|, |v_x| + |v_y|) over all xi, so
    the terms after N sum to at most c^(N+1) / (N+2)! / (1 - c / (N+3)) |u|_inf. A sampled cycle's segments
    have c of a few hundredths, and 8 terms leave less than 1e-18 (the full 16 are summed for c >= 1)."""
    c = float(np.max(np.maximum(np.abs(xi[..., 2]), np.abs(xi[..., 0]) + np.abs(xi[..., 1])), initial=0.0))
    bound = 1.0
    for n in range(1, terms + 1):  # bound = c^n / (n + 1)!, the size of term n
        bound *= c / (n + 1)
        if c < n + 3 and bound * c / (n + 2) / (1.0 - c / (n + 3)) <= tail:
            return n
    return terms


def _row_right_jacobian(u: NDArray, xi: NDArray, terms: int = 16) -> NDArray:
    """Rows u^T J_r(xi) (..., 3): se2.right_jacobian's series sum_n (-ad_xi)^n / (n + 1)! (the same terms),
    applied to the rows term by term instead of summing 3 x 3 matrices, up to the terms that can still
    change the result by more than RIGHT_JACOBIAN_TAIL of |u| (``right_jacobian_terms``)."""
    vx, vy, w = xi[..., 0], xi[..., 1], xi[..., 2]
    shape = np.broadcast_shapes(u.shape, xi.shape)
    total = np.array(np.broadcast_to(u, shape))
    t0, t1 = total[..., 0].copy(), total[..., 1].copy()  # the current term's components (the third is not needed)
    for n in range(1, right_jacobian_terms(xi, terms) + 1):  # term <- term (-ad_xi) / (n + 1)
        t0, t1, t2 = (-t1 * w) / (n + 1), (t0 * w) / (n + 1), (t1 * vx - t0 * vy) / (n + 1)
        total[..., 0] += t0
        total[..., 1] += t1
        total[..., 2] += t2
    return total


# ------------------------------------------------------------------------------------- motion fields
class SwimmerField:
    """Per-segment body motion and metric of the true swimmer (a TrueModel): xi_k = A(r_mid) dr_k (eq. 1)."""

    offset = 0.0  # a true model's phase is the gait's

    def __init__(self, swimmer: TrueModel):
        self.swimmer = swimmer
        self.dim = int(swimmer.dim)

    def steps(self, r_mid: NDArray, dr: NDArray, phi_mid: NDArray, dphi: NDArray, derivatives: bool = True):
        A = self.swimmer.connection(r_mid)
        xi = np.einsum("...ai,...i->...a", A, dr)
        if not derivatives:
            return xi, None, None
        dA = self.swimmer.connection_derivative(r_mid)  # [..., a, i, j] = d A^a_i / d r_j
        return xi, np.einsum("...aij,...i->...aj", dA, dr), A

    def metric(self, r_mid: NDArray, phi_mid: NDArray, derivatives: bool = True):
        M = self.swimmer.metric(r_mid)
        return M, (self.swimmer.metric_derivative(r_mid) if derivatives else None)


def _per_segment(coef: NDArray, v: NDArray) -> NDArray:
    """sum_j coef[k, m, j] v[..., k, j] -> (..., K, m) for per-segment coefficients coef (K, m, j) shared by
    every cycle of v (..., K, j): one BLAS product per segment over all cycles (an einsum broadcasting coef
    over the cycles does not use BLAS)."""
    K, j = v.shape[-2:]
    lead = v.shape[:-2]
    cycles = np.moveaxis(v.reshape((-1, K, j)), 0, -1)  # (K, j, cycles)
    return np.moveaxis(coef @ cycles, -1, 0).reshape(lead + (K, coef.shape[1]))


def _model_steps(
    coefficients: tuple, omega: float, r_mid: NDArray, dr: NDArray, dphi: NDArray, derivatives: bool
) -> tuple[NDArray, NDArray | None, NDArray | None]:
    """Eq. 12's per-segment body motion from the connection's Taylor coefficients along the cycle
    (C, B, A, dA, theta, theta') at the segments' model phases (ModelField); the coefficients are shared by
    every cycle of r_mid, dr (..., K, d)."""
    C, B, A, dA, theta, dtheta = coefficients
    K, d = r_mid.shape[-2:]
    delta = r_mid - theta
    e = dr - dtheta * dphi[:, None]
    tau = (dphi / omega)[:, None]
    dA_delta = _per_segment(dA.reshape(K, 3 * d, d), delta).reshape(delta.shape[:-1] + (3, d))  # dA[.., j] delta_j
    xi = (C + _per_segment(B, delta)) * tau + np.einsum("...ai,...i->...a", A + dA_delta, e)
    if not derivatives:
        return xi, None, None
    dA_e = _per_segment(np.swapaxes(dA, -1, -2).reshape(K, 3 * d, d), e).reshape(e.shape[:-1] + (3, d))
    dxi_dr = B * tau[..., None] + dA_e  # dA[.., i, :] e_i
    dxi_ddr = A + dA_delta
    return xi, dxi_dr, dxi_ddr


def _linearized_metric(
    theta: NDArray, M0: NDArray, dM0: NDArray, r_mid: NDArray, derivatives: bool
) -> tuple[NDArray, NDArray | None]:
    """M(r) = M(theta) + dM(theta) (r - theta) (..., K, d, d) and dM, the cycle's dM(theta) (K, d, d, d) that
    every cycle of r_mid (..., K, d) shares (ModelField.metric, ReplicateFields.cycle_cost)."""
    K, d = r_mid.shape[-2:]
    M = M0 + _per_segment(dM0.reshape(K, d * d, d), r_mid - theta).reshape(r_mid.shape[:-1] + (d, d))
    return M, (dM0 if derivatives else None)


COST_STEP = 1e-4  # central-difference step (rad) of a hypothesis' d2M from its exact dM (ModelField cost_order=2)


class CostExpansion:
    """A cost metric expanded about the cycle: theta (K, d), M (K, d, d) and dM (K, d, d, d) of ``cost`` at the
    cycle's shapes theta and phases phi and, with ``order`` 2, d2M (K, d, d, d, d) (d2M[..., i, j, k, l] =
    d^2 M_ij / dr_k dr_l) by central differences of the exact dM (ModelField ``cost_order``). ``metric``
    gives M(r) = M + dM delta (+ 1/2 d2M[delta, delta]) and its dM(r), delta = r_mid - theta; ``cost`` the
    cycles' cost sum_k sqrt(dr_k^T M(r_mid,k) dr_k) (eq. 2) and its derivatives from the same expansion
    without dM(r) itself, which is (..., K, d, d, d) per cycle: to second order d cost / d r_mid needs only
    dr^T dM(r)_l dr = dr^T dM_l dr + (d2M[dr, dr] delta)_l, and d2M enters through two products per segment
    with the pairs delta_k delta_l and dr_i dr_j (k <= l, i <= j)."""

    def __init__(self, cost: Any, theta: NDArray, phi: NDArray, order: int):
        M0, dM0 = cost.metric_and_derivative(theta, phi)
        self.theta, self.M, self.dM = theta, np.asarray(M0, dtype=float), np.asarray(dM0, dtype=float)
        self.d2M: NDArray | None = None
        if order < 2:
            return
        K, d = theta.shape
        shifted = theta[None] + COST_STEP * np.concatenate([np.eye(d), -np.eye(d)])[:, None, :]  # (2d, K, d)
        dM = np.asarray(cost.metric_and_derivative(shifted, np.broadcast_to(phi, shifted.shape[:-1]))[1], dtype=float)
        d2M = np.moveaxis((dM[:d] - dM[d:]) / (2 * COST_STEP), 0, -1)  # (K, d, d, d, d): the last axis l
        self.d2M = 0.5 * (d2M + np.swapaxes(d2M, -1, -2))
        i, j = np.triu_indices(d)
        twice = np.where(i == j, 1.0, 2.0)
        # N_ab = d2M_abkl delta_k delta_l over pairs k <= l (d2M is symmetric in k, l): (K, a b, pairs)
        self._pairs_of_delta = np.ascontiguousarray(self.d2M[..., i, j].reshape(K, d * d, i.size) * twice)
        # T_lm = d2M_ijlm dr_i dr_j over pairs i <= j (X_ij + X_ji off the diagonal), rows the pairs l <= m
        upper = self.d2M[:, i, j] + np.where((i == j)[None, :, None, None], 0.0, self.d2M[:, j, i])  # (K, P, d, d)
        self._pairs_of_step = np.ascontiguousarray(np.swapaxes(upper[..., i, j], -1, -2))  # (K, pairs lm, pairs ij)
        full = np.empty((d, d), dtype=np.intp)
        full[i, j] = full[j, i] = np.arange(i.size)
        self._pair = (i, j, full)

    def metric(self, r_mid: NDArray, derivatives: bool) -> tuple[NDArray, NDArray | None]:
        """M(r) (..., K, d, d) at the segments' midpoints r_mid (..., K, d) and its shape derivative: the
        expansion's (K, d, d, d), which every cycle shares, to first order, else dM + d2M[delta] per cycle."""
        if self.d2M is None:
            return _linearized_metric(self.theta, self.M, self.dM, r_mid, derivatives)
        delta = r_mid - self.theta
        slope = self.dM + np.einsum("...ijkl,...l->...ijk", self.d2M, delta)  # dM at r_mid
        M = self.M + 0.5 * np.einsum("...ijk,...k->...ij", self.dM + slope, delta)
        return M, (slope if derivatives else None)

    def cost(self, r_mid: NDArray, dr: NDArray, derivatives: bool) -> tuple[NDArray, NDArray | None, NDArray | None]:
        """(cost (...), d cost / d r_mid, d cost / d dr (..., K, d)) of cycles with segments r_mid, dr
        (..., K, d) under the expanded metric (``_metric_cost``'s, without forming dM(r))."""
        if self.d2M is None:
            return _metric_cost(*_linearized_metric(self.theta, self.M, self.dM, r_mid, derivatives), dr)
        K, d = r_mid.shape[-2:]
        i, j, full = self._pair
        delta = r_mid - self.theta
        lead = delta.shape[:-1]
        M = self.M + _per_segment(self.dM.reshape(K, d * d, d), delta).reshape(lead + (d, d))
        M += 0.5 * _per_segment(self._pairs_of_delta, delta[..., i] * delta[..., j]).reshape(lead + (d, d))
        Mdr = np.einsum("...kij,...kj->...ki", M, dr)
        seg = np.sqrt(np.maximum(np.sum(dr * Mdr, -1), 0.0))
        cost = seg.sum(-1)
        if not derivatives:
            return cost, None, None
        inv = np.divide(1.0, seg, out=np.zeros_like(seg), where=seg > 0)
        outer = (dr[..., :, None] * dr[..., None, :]).reshape(lead + (d * d,))
        quad = _per_segment(np.swapaxes(self.dM.reshape(K, d * d, d), -1, -2), outer)  # dr^T dM_l dr
        T = _per_segment(self._pairs_of_step, dr[..., i] * dr[..., j])[..., full]  # (..., K, d, d) d2M[dr, dr]
        quad += np.einsum("...lm,...m->...l", T, delta)
        return cost, 0.5 * quad * inv[..., None], Mdr * inv[..., None]


class ShapeCost:
    """A measured metric in shape coordinates (metric.ShapeMetricRegression) at the segments' own shapes, with
    CostExpansion's ``metric`` and ``cost`` (ModelField at ``cost_order`` 2): exact, its M(r) being a
    polynomial in r, so it needs no expansion about the cycle."""

    def __init__(self, cost: Any, phi: NDArray):
        self.measured, self.phi = cost, phi

    def metric(self, r_mid: NDArray, derivatives: bool) -> tuple[NDArray, NDArray | None]:
        M, dM = self.measured.metric_and_derivative(r_mid, np.broadcast_to(self.phi, r_mid.shape[:-1]))
        return M, (dM if derivatives else None)

    def cost(self, r_mid: NDArray, dr: NDArray, derivatives: bool) -> tuple[NDArray, NDArray | None, NDArray | None]:
        return _metric_cost(*self.metric(r_mid, derivatives), dr)


class ModelField:
    """Per-segment body motion of the fitted local model (eq. 12) at model phase ``phi + offset``.

    With delta = r_mid - theta(phi_m) and e = dr - theta'(phi_m) dphi (the offset of the shape increment
    from the cycle's), xi_k = (C + B delta) dphi / omega + A e + dA[delta, e]: the regression's body
    velocity paced at the fitted phase rate omega, times the segment's duration dphi / omega. The cost
    metric is the model's cost hypothesis, expanded about the cycle to ``cost_order`` 1 (linearized, the
    default) or 2 (see ``metric``). ``cost_cache`` may be one dict shared by fields of the same cycle, offset
    and cost (bootstrap replicates that keep the cycle and a cost hypothesis): the cost along the cycle is
    then computed once for all of them.

    A model of a lagging body (``body_lag_.cycles`` = tau > 0, gaitlab.lag) has the body's quasi-static
    connection; its steps are then mixed along the cycle by the lag's periodic steady state with that tau
    (``mix``: gaitlab.bodies.lag_filter, as BodyField mixes the true body's), so the model's efficiency is
    the lagging body's, not the quasi-static body's (the two optima differ: benchmarks/RESULTS.md, ## Beyond
    the ideal swimmer). Without a lag ``mix`` is the identity.
    """

    def __init__(
        self, model: FittedLocalModel, offset: float = 0.0, cost_cache: dict | None = None, cost_order: int = 1
    ):
        self.model = model
        self.offset = float(offset)
        self.cost_order = int(cost_order)
        self._cost_cache: dict = {} if cost_cache is None else cost_cache
        self._coef_cache: dict = {}
        self.dim = int(np.asarray(model.cycle_.shape(np.zeros(1))).shape[-1])
        lag = getattr(model, "body_lag_", None)
        self.lag_cycles = float(lag.cycles) if lag is not None else 0.0

    def mix(self, xi: NDArray) -> NDArray:
        """The lagged body's per-segment motion from the quasi-static steps (the identity without a lag)."""
        from gaitlab.bodies import lag_filter

        return lag_filter(xi, self.lag_cycles)

    def mix_adjoint(self, weights: NDArray) -> NDArray:
        from gaitlab.bodies import lag_filter_adjoint

        return lag_filter_adjoint(weights, self.lag_cycles)

    def steps(self, r_mid: NDArray, dr: NDArray, phi_mid: NDArray, dphi: NDArray, derivatives: bool = True):
        key = phi_mid.tobytes()
        if key not in self._coef_cache:
            phi_m = phi_mid + self.offset
            coef = self.model.coefficients(phi_m)
            self._coef_cache[key] = tuple(np.asarray(c, dtype=float) for c in (coef.C, coef.B, coef.A, coef.dA)) + (
                np.asarray(self.model.cycle_.shape(phi_m), dtype=float),
                np.asarray(self.model.cycle_.derivative(phi_m), dtype=float),
            )
        return _model_steps(self._coef_cache[key], float(self.model.phase_rate_), r_mid, dr, dphi, derivatives)

    def metric(self, r_mid: NDArray, phi_mid: NDArray, derivatives: bool = True):
        """The cost hypothesis linearized about the fitted cycle like the connection (eq. 10, 14):
        M(r) = M(theta) + dM(theta) (r - theta), with M and dM at theta(phi_m) computed once per phase grid
        (exact for a measured metric, which is this linearization; cheap for a hypothesis like the swimmer's).
        With ``cost_order`` 2 a hypothesis is expanded to second order, M + dM delta + 1/2 d2M[delta, delta]:
        a named cost is a known function of the shape, and the linearization drops its curvature off the
        cycle (at the 9-link optimum most of the first-order model's excess headroom: RESULTS.md). A measured
        metric in shape coordinates (metric.ShapeMetricRegression) is one too, and at ``cost_order`` 2 it is
        evaluated at the segments' shapes themselves (exact for its polynomial: ``ShapeCost``)."""
        return self._expansion(phi_mid).metric(r_mid, derivatives)

    def _expansion(self, phi_mid: NDArray) -> CostExpansion | ShapeCost:
        if self.cost_order >= 2 and _shape_metric(self.model.cost_):
            return ShapeCost(self.model.cost_, phi_mid + self.offset)
        key = phi_mid.tobytes() + bytes([self.cost_order])
        if key not in self._cost_cache:
            phi_m = phi_mid + self.offset
            theta = np.asarray(self.model.cycle_.shape(phi_m), dtype=float)
            self._cost_cache[key] = CostExpansion(self.model.cost_, theta, phi_m, self.cost_order)
        return self._cost_cache[key]

    def cycle_cost(self, r_mid: NDArray, dr: NDArray, phi_mid: NDArray, dphi: NDArray, derivatives: bool = True):
        """(cost (...), d cost / d r_mid, d cost / d dr) of the cycles under ``metric`` (CostExpansion.cost: to
        second order without the per-cycle dM(r))."""
        return self._expansion(phi_mid).cost(r_mid, dr, derivatives)


def _shape_metric(cost: Any) -> bool:
    """Whether ``cost`` is a measured metric fitted in shape coordinates (a polynomial M(r), exact at any r)."""
    from gaitlab.metric import MeasuredCost, ShapeMetricRegression

    return isinstance(cost, MeasuredCost) and type(cost.regression) is ShapeMetricRegression


class ReplicateFields:
    """The ModelFields of B fitted models that share one cycle and phase rate (bootstrap replicates of one
    LocalModel: ``LocalModel.replicates``), evaluated together: ``steps`` and ``cycle_cost`` put the models
    on a leading axis B in front of the cycles' own axes, so one ``cycle_efficiency`` / ``cycle_gradient``
    (or ``efficiencies_and_gradients``) call evaluates every model, results (B, ...).

    Eq. 12's motion is linear in the connection's coefficients, and those are Fourier series in phase
    (ConnectionRegression's smoothing), so xi_k, d xi / d r_mid and d xi / d dr of all models come from
    products of the segments' design (Fourier design times delta_k, e_k: eq. 12's regressors) with the
    models' stacked Fourier coefficients, without the coefficients of every model at every phase; the
    arithmetic is ModelField's otherwise. A cost hypothesis all models share (one object) is evaluated once
    along the cycle (``cost_cache`` as ModelField's); the models' own measured metrics the same way
    (``gaitlab.metric.stacked_metric_fourier``). Models that are not replicates of one regression are
    refused (``stackable``). A CycleCostField (contracts): its cost comes whole from ``cycle_cost``, and its
    segments are mixed by the fitted lag as ModelField's (the identity without one). ``cost_order``: the expansion of a
    cost the models share (ModelField's)."""

    def __init__(self, models: Sequence[Any], offset: float = 0.0, cost_cache: dict | None = None, cost_order: int = 1):
        self.models = list(models)
        if not self.stackable(self.models):
            raise InputError(
                "ReplicateFields: the models must be replicates of one fitted model (one cycle and phase rate, "
                "connection regressions of one Fourier layout, one cost or measured metrics of one layout)"
            )
        first = self.models[0]
        self.size = len(self.models)
        self.offset = float(offset)
        self.cost_order = int(cost_order)
        self.dim = d = int(np.asarray(first.cycle_.shape(np.zeros(1))).shape[-1])
        self._omega = float(first.phase_rate_)
        lag = getattr(first, "body_lag_", None)
        self.lag_cycles = float(lag.cycles) if lag is not None else 0.0
        self._shared_cost = all(m.cost_ is first.cost_ for m in self.models)
        self._shape_costs = not self._shared_cost and _shape_metric(first.cost_)
        if self._shape_costs and self.cost_order < 2:
            raise InputError(
                "ReplicateFields: measured metrics in shape coordinates are evaluated exactly (cost_order 2)"
            )
        self._cost_cache: dict = {} if cost_cache is None or not self._shared_cost else cost_cache
        self._grids: dict = {}
        con = first.connection_
        self._order = int(con.fit_.smoothing_order)
        stack = np.stack([m.connection_.fit_.fourier for m in self.models])  # (B, F, p, 3)
        co = con._unpack(stack)  # the regression's own layout: C (B, F, 3), B (B, F, 3, d), A, dA (B, F, 3, d, d)
        F, nb = stack.shape[1], self.size
        # Fourier coefficients with (f, regressor) as rows and (model, output...) as columns: xi^a is linear
        # in eq. 12's regressors (tau, tau delta_j, e_i, e_i delta_j) with coefficients (C, B, A, dA)^a
        unknowns = np.concatenate([co.C[..., None], co.B, co.A, co.dA.reshape(co.dA.shape[:-2] + (d * d,))], -1)
        self._motion = np.transpose(unknowns, (1, 3, 0, 2)).reshape(F * unknowns.shape[-1], nb * 3)
        self._A = np.moveaxis(co.A, 0, 1).reshape(F, nb * 3 * d)
        self._B = np.moveaxis(co.B, 0, 1).reshape(F, nb * 3 * d)
        self._dA_j = np.transpose(co.dA, (1, 4, 0, 2, 3)).reshape(F * d, nb * 3 * d)  # rows (f, j), cols (b, a, i)
        self._dA_i = np.transpose(co.dA, (1, 3, 0, 2, 4)).reshape(F * d, nb * 3 * d)  # rows (f, i), cols (b, a, j)

    @staticmethod
    def stackable(models: Sequence[Any]) -> bool:
        """Whether the models can be evaluated together: one cycle object, phase rate and body lag, connections of one
        regression class and Fourier layout, and one shared cost or measured costs of one layout."""
        if not models:
            return False
        first = models[0]
        con = getattr(first, "connection_", None)
        fit = getattr(con, "fit_", None)
        if fit is None or not hasattr(con, "_unpack"):
            return False
        for m in models:
            c = getattr(m, "connection_", None)
            f = getattr(c, "fit_", None)
            if (
                m.cycle_ is not first.cycle_
                or m.phase_rate_ != first.phase_rate_
                or getattr(m, "body_lag_", None) != getattr(first, "body_lag_", None)
                or type(c) is not type(con)
                or f is None
                or f.smoothing_order != fit.smoothing_order
                or f.fourier.shape != fit.fourier.shape
            ):
                return False
        if all(m.cost_ is first.cost_ for m in models):
            return True
        from gaitlab.metric import stackable_costs, stackable_shape_costs

        return stackable_costs([m.cost_ for m in models]) or stackable_shape_costs([m.cost_ for m in models])

    def _grid(self, phi_mid: NDArray) -> dict:
        """The connection's design at the segments' model phases and the cycle there (cached per grid)."""
        key = phi_mid.tobytes()
        if key not in self._grids:
            from gaitlab.fourier import fourier_design

            phi_m = phi_mid + self.offset
            cycle = self.models[0].cycle_
            design = fourier_design(phi_m, self._order)
            K, nb, d = phi_m.size, self.size, self.dim
            self._grids[key] = {
                "design": design,
                "theta": np.asarray(cycle.shape(phi_m), dtype=float),
                "dtheta": np.asarray(cycle.derivative(phi_m), dtype=float),
                "A": (design @ self._A).reshape(K, nb, 3, d),
                "B": (design @ self._B).reshape(K, nb, 3, d),
            }
        return self._grids[key]

    def _regressors(self, design: NDArray, v: NDArray) -> NDArray:
        """(S * K, F * n) rows design_kf v_skj of cycles' per-segment vectors v (S, K, n)."""
        S, K, d = v.shape
        return (design[None, :, :, None] * v[:, :, None, :]).reshape(S * K, -1)

    def _front(self, a: NDArray, lead: tuple) -> NDArray:
        """(S, K, B, ...) -> (B, *lead, K, ...)."""
        out = np.moveaxis(a, 2, 0)
        return out.reshape(out.shape[:1] + lead + out.shape[2:])

    def steps(self, r_mid: NDArray, dr: NDArray, phi_mid: NDArray, dphi: NDArray, derivatives: bool = True):
        grid = self._grid(phi_mid)
        lead, K, d, nb = r_mid.shape[:-2], r_mid.shape[-2], self.dim, self.size
        delta = (r_mid - grid["theta"]).reshape(-1, K, d)
        e = (dr - grid["dtheta"] * dphi[:, None]).reshape(-1, K, d)
        S = delta.shape[0]
        tau = np.broadcast_to((dphi / self._omega)[:, None], (S, K, 1))
        regressors = np.concatenate(
            [tau, tau * delta, e, (e[..., :, None] * delta[..., None, :]).reshape(S, K, -1)], -1
        )
        xi = (self._regressors(grid["design"], regressors) @ self._motion).reshape(S, K, nb, 3)
        if not derivatives:
            return self._front(xi, lead), None, None
        dxi_ddr = grid["A"] + (self._regressors(grid["design"], delta) @ self._dA_j).reshape(S, K, nb, 3, d)
        dxi_dr = grid["B"] * tau[..., None, None] + (self._regressors(grid["design"], e) @ self._dA_i).reshape(
            S, K, nb, 3, d
        )
        return self._front(xi, lead), self._front(dxi_dr, lead), self._front(dxi_ddr, lead)

    def mix(self, xi: NDArray) -> NDArray:
        """The models' lag (their fitted model's ``body_lag_``) as ModelField.mix; the identity without one."""
        from gaitlab.bodies import lag_filter

        return lag_filter(xi, self.lag_cycles)

    def mix_adjoint(self, weights: NDArray) -> NDArray:
        from gaitlab.bodies import lag_filter_adjoint

        return lag_filter_adjoint(weights, self.lag_cycles)

    def cycle_cost(self, r_mid: NDArray, dr: NDArray, phi_mid: NDArray, dphi: NDArray, derivatives: bool = True):
        """(cost (B, ...) or (...) for a shared hypothesis, d cost / d r_mid, d cost / d dr) of the cycles:
        sum_k sqrt(dr_k^T M(r_mid,k) dr_k) with each model's cost expanded about the cycle (ModelField)."""
        phi_m = phi_mid + self.offset
        if self._shared_cost:
            key = phi_mid.tobytes() + bytes([self.cost_order])
            if key not in self._cost_cache:
                theta = np.asarray(self.models[0].cycle_.shape(phi_m), dtype=float)
                self._cost_cache[key] = CostExpansion(self.models[0].cost_, theta, phi_m, self.cost_order)
            return self._cost_cache[key].cost(r_mid, dr, derivatives)
        if self._shape_costs:  # the models' M(r) at the segments' shapes (ModelField's at cost_order 2)
            from gaitlab.metric import stacked_shape_metric

            M, slope = stacked_shape_metric([m.cost_ for m in self.models], r_mid, dr if derivatives else None)
            Mdr = np.einsum("b...kij,...kj->b...ki", M, dr)
            seg = np.sqrt(np.maximum(np.sum(dr * Mdr, -1), 0.0))
            if slope is None:
                return seg.sum(-1), None, None
            inv = np.divide(1.0, seg, out=np.zeros_like(seg), where=seg > 0)
            return seg.sum(-1), 0.5 * slope * inv[..., None], Mdr * inv[..., None]
        grid = self._grid(phi_mid)
        if "metric" not in grid:
            from gaitlab.fourier import fourier_design
            from gaitlab.metric import stacked_metric_fourier

            order, M0, dM_f = stacked_metric_fourier([m.cost_ for m in self.models], phi_m)
            F, nb, d = dM_f.shape[0], self.size, self.dim
            i, j = np.triu_indices(d)
            grid["metric"] = {
                "design": fourier_design(phi_m, order),
                "M0": np.moveaxis(M0, 0, 1),  # (K, B, d, d)
                "upper": (i, j, np.where(i == j, 1.0, 2.0)),
                # dr^T dM_l dr = sum over i <= j of mult_ij dM_ijl dr_i dr_j: rows (f, i <= j), columns (b, l)
                "dM_quad": np.transpose(dM_f[:, :, i, j, :], (0, 2, 1, 3)).reshape(F * i.size, nb * d),
                # (dM[delta] dr)_i = sum_jl dM_ijl delta_l dr_j: rows (f, l, j), columns (b, i)
                "dM_lj": np.transpose(dM_f, (0, 4, 3, 1, 2)).reshape(F * d * d, nb * d),
            }
        met = grid["metric"]
        lead, K, d, nb = r_mid.shape[:-2], r_mid.shape[-2], self.dim, self.size
        delta = (r_mid - grid["theta"]).reshape(-1, K, d)
        step = dr.reshape(-1, K, d)
        S = delta.shape[0]
        i, j, mult = met["upper"]
        M0dr = np.einsum("kbij,skj->skbi", met["M0"], step)
        quad = (self._regressors(met["design"], step[..., i] * step[..., j] * mult) @ met["dM_quad"]).reshape(
            S, K, nb, d
        )  # dr^T dM_l dr
        power = np.einsum("skbi,ski->skb", M0dr, step) + np.einsum("skbl,skl->skb", quad, delta)  # dr^T M(r_mid) dr
        seg = np.sqrt(np.maximum(power, 0.0))
        cost = self._front(seg.sum(1)[:, None], lead)[..., 0]  # (B, ...)
        if not derivatives:
            return cost, None, None
        inv = np.divide(1.0, seg, out=np.zeros_like(seg), where=seg > 0)
        pairs = (delta[..., :, None] * step[..., None, :]).reshape(S, K, d * d)  # delta_l dr_j
        Mdr = M0dr + (self._regressors(met["design"], pairs) @ met["dM_lj"]).reshape(S, K, nb, d)
        return cost, self._front(0.5 * quad * inv[..., None], lead), self._front(Mdr * inv[..., None], lead)


def _metric_cost(M: NDArray, dM: NDArray | None, dr: NDArray) -> tuple[NDArray, NDArray | None, NDArray | None]:
    """(cost (...), d cost / d r_mid (..., K, d), d cost / d dr) of s = sum_k sqrt(dr_k^T M_k dr_k) (eq. 2)
    for metrics M (..., K, d, d) at the segments' midpoints and their shape derivatives dM (or None):
    dM (..., K, d, d, d), or (K, d, d, d) shared by every cycle of dr (a linearized metric's)."""
    Mdr = np.einsum("...kij,...kj->...ki", M, dr)
    seg = np.sqrt(np.maximum(np.sum(dr * Mdr, -1), 0.0))
    cost = seg.sum(-1)
    if dM is None:
        return cost, None, None
    inv = np.divide(1.0, seg, out=np.zeros_like(seg), where=seg > 0)
    K, d = dr.shape[-2:]
    if dM.ndim == 4 and dr.ndim > 2:  # shared by the cycles: dr^T dM_l dr as one product per segment
        outer = (dr[..., :, None] * dr[..., None, :]).reshape(dr.shape[:-1] + (d * d,))
        quad = _per_segment(np.swapaxes(dM.reshape(K, d * d, d), -1, -2), outer)
    else:
        quad = np.einsum("...kjl,...kj->...kl", np.einsum("...ki,...kijl->...kjl", dr, dM), dr)
    return cost, 0.5 * quad * inv[..., None], Mdr * inv[..., None]


class BodyField:
    """Per-segment motion and cost of a modified true body (gaitlab.bodies.Body): quasi-static steps
    xi_qs(r_mid, dr), mixed along the cycle by the lag's periodic steady state (``mix``, a linear circulant
    filter, and its adjoint ``mix_adjoint`` for the gradient), and in place of a metric the body's own
    cost of the whole cycle (``cycle_cost``: gaitlab.power.cycle_cost of its recorded power)."""

    offset = 0.0  # a true model: gait phase is model phase

    def __init__(self, body: Any):
        self.body = body
        self.dim = int(body.dim)

    def steps(self, r_mid: NDArray, dr: NDArray, phi_mid: NDArray, dphi: NDArray, derivatives: bool = True):
        return self.body.cycle_steps(r_mid, dr, derivatives)

    def mix(self, xi: NDArray) -> NDArray:
        from gaitlab.bodies import lag_filter

        return lag_filter(xi, self.body.departures.lag_cycles)

    def mix_adjoint(self, weights: NDArray) -> NDArray:
        from gaitlab.bodies import lag_filter_adjoint

        return lag_filter_adjoint(weights, self.body.departures.lag_cycles)

    def cycle_cost(self, r_mid: NDArray, dr: NDArray, phi_mid: NDArray, dphi: NDArray, derivatives: bool = True):
        return self.body.cycle_cost(r_mid, dr, dphi, derivatives)


Model = TrueModel | FittedLocalModel | MotionField  # what the efficiency is evaluated under


def _field(
    model_or_swimmer: Model, phase_offset: float | None, parameterization: GaitFamily | None, p: NDArray | None
) -> MotionField:
    """A motion field for a true model (a Swimmer, or a modified body gaitlab.bodies.Body) or a fitted local
    model (phase aligned to the gait unless ``phase_offset`` is given); a MotionField (SwimmerField,
    ModelField, BodyField) is used as it is (its caches kept)."""
    from gaitlab.bodies import Body

    if isinstance(model_or_swimmer, (MetricField, CycleCostField)):
        return model_or_swimmer
    if isinstance(model_or_swimmer, Body):
        return BodyField(model_or_swimmer)
    if isinstance(model_or_swimmer, TrueModel):
        return SwimmerField(model_or_swimmer)
    if isinstance(model_or_swimmer, FittedLocalModel):
        if phase_offset is None:
            if parameterization is None or p is None:
                raise InputError("a fitted model's phase offset needs the gait (parameterization, p) or phase_offset")
            phase_offset = align_phase(model_or_swimmer, parameterization, p)
        return ModelField(model_or_swimmer, phase_offset)
    raise InputError(
        "model_or_swimmer must be a Swimmer, a fitted LocalModel or a motion field; "
        f"got {type(model_or_swimmer).__name__}"
    )


def cycle_phases(samples: int) -> NDArray:
    """The closed sampling phi_k = 2 pi k / K, k = 0..K."""
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 8:
        raise InputError(f"samples must be an integer >= 8; got {samples!r}")
    return np.linspace(0.0, TWO_PI, int(samples) + 1)


def _segments(shapes: NDArray, phi: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    r_mid = 0.5 * (shapes[..., 1:, :] + shapes[..., :-1, :])
    return r_mid, np.diff(shapes, axis=-2), 0.5 * (phi[1:] + phi[:-1]), np.diff(phi)


def cycle_efficiency(
    field: MotionField, shapes: NDArray, phi: NDArray, direction: str
) -> tuple[NDArray, NDArray, NDArray]:
    """(efficiency (...), g_net (..., 3), cost (...)) of closed cycles shapes (..., K+1, d); no gradient."""
    index = direction_index(direction)
    r_mid, dr, phi_mid, dphi = _segments(shapes, phi)
    xi = field.steps(r_mid, dr, phi_mid, dphi, derivatives=False)[0]
    whole = field if isinstance(field, CycleCostField) else None
    g_net = se2.path_product(whole.mix(xi) if whole is not None else xi)
    if whole is not None:
        cost = whole.cycle_cost(r_mid, dr, phi_mid, dphi, derivatives=False)[0]
    else:
        cost = _metric_cost(cast(MetricField, field).metric(r_mid, phi_mid, derivatives=False)[0], None, dr)[0]
    forward = g_net[..., index]
    cost = np.broadcast_to(cost, forward.shape)  # a cost shared by a batched field's models
    efficiency = np.divide(forward, cost, out=np.zeros(forward.shape), where=cost > 0)
    return efficiency, g_net, cost


def cycle_gradient(
    field: MotionField, shapes: NDArray, phi: NDArray, direction: str
) -> tuple[Any, NDArray, Any, NDArray]:
    """Efficiency of closed cycles (..., K+1, d) and its exact gradient with respect to every sample:
    (efficiency (...), g_net (..., 3), cost (...), gradient (..., K+1, d)), efficiency and cost 0-d (float
    like) for one cycle; a batched field (``ReplicateFields``) adds its models' axis in front of the
    cycles' (the lead of every result).

    g_net = P_{k-1} exp(xi_k) S_k with S_k the product after k, so perturbing xi_k by eta moves g_net to
    g_net exp(Ad_{S_k^-1} J_r(xi_k) eta) (S_k^-1 = g_net^-1 P_k). Eq. 9 combines the displacement's and the
    cost's derivatives.
    """
    index = direction_index(direction)
    r_mid, dr, phi_mid, dphi = _segments(shapes, phi)
    xi, dxi_dr, dxi_ddr = field.steps(r_mid, dr, phi_mid, dphi, derivatives=True)
    assert dxi_dr is not None and dxi_ddr is not None  # derivatives=True gives them (MotionField)
    # a lagging body: a segment's motion depends on the others'
    whole = field if isinstance(field, CycleCostField) else None  # the cycle's cost: a body's, a model's expansion
    moved = whole.mix(xi) if whole is not None else xi
    partial = se2.cumulative_product(moved)
    g_net = partial[..., -1, :]
    to_end = se2.compose(se2.inverse(g_net)[..., None, :], partial)  # S_k^-1 (..., K, 3)
    dg_dxi = _row_right_jacobian(_row_adjoint(_direction_row(g_net, direction)[..., None, :], to_end), moved)
    if whole is not None:
        dg_dxi = whole.mix_adjoint(dg_dxi)
    dg_drmid = np.einsum("...ka,...kaj->...kj", dg_dxi, dxi_dr)
    dg_ddr = np.einsum("...ka,...kaj->...kj", dg_dxi, dxi_ddr)

    if whole is not None:  # a body's own cost (non-quadratic or signed power), or a model's expanded metric
        cost, ds_drmid, ds_ddr = whole.cycle_cost(r_mid, dr, phi_mid, dphi, derivatives=True)
    else:
        M, dM = cast(MetricField, field).metric(r_mid, phi_mid, derivatives=True)
        assert dM is not None
        cost, ds_drmid, ds_ddr = _metric_cost(M, dM, dr)
    cost = np.asarray(cost)
    if np.any(cost <= 0):
        raise NoMotionError("the gait does not move (zero cost): efficiency and its gradient are undefined")

    forward = g_net[..., index]
    gamma = forward / cost
    scale, slope = (1.0 / cost)[..., None, None], (gamma / cost)[..., None, None]
    # d gamma / d r_mid and / d dr, then onto the samples: r_k gets half of its segments' r_mid parts and the
    # dr parts with signs -1 (segment k) and +1 (segment k - 1); in place (the batched arrays are large)
    half = np.multiply(dg_drmid, scale)
    half -= slope * ds_drmid
    half *= 0.5
    step = np.multiply(dg_ddr, scale)
    step -= slope * ds_ddr
    grad = np.empty(half.shape[:-2] + shapes.shape[-2:])
    np.subtract(half, step, out=grad[..., :-1, :])
    grad[..., -1, :] = 0.0
    half += step
    grad[..., 1:, :] += half
    return gamma, g_net, cost, grad


@dataclass(frozen=True)
class GaitEvaluation:
    """Efficiency of a gait and its exact gradient (eq. 9).

    ``gradient`` is d gamma / d p (n_params,); ``field`` is the parameterization-free gradient, a
    shape-space field G(phi_k) (K, d) at ``phi`` (K,) with d gamma = integral G . delta_r dphi to first
    order (phases of the commanded gait).
    """

    efficiency: float
    displacement: NDArray
    cost: float
    gradient: NDArray
    field: NDArray
    phi: NDArray
    phase_offset: float


def _evaluation(
    model_or_swimmer: Model,
    parameterization: GaitFamily,
    p: ArrayLike,
    samples: int,
    phase_offset: float | None,
    batched: bool,
) -> tuple[NDArray, MotionField, NDArray]:
    """What efficiency, efficiency_and_gradient and efficiencies_and_gradients start from: the gait p as
    floats ((n_params,), or with ``batched`` (..., n_params)), the motion field (a fitted model's phase
    aligned to the first gait unless ``phase_offset`` is given) and the closed phases."""
    p = np.asarray(p, dtype=float)
    n = parameterization.n_params
    if p.shape[-1:] != (n,) or (p.ndim != 1 and not batched):
        raise InputError(f"p must have shape ({'..., ' if batched else ''}{n},); got {p.shape}")
    field = _field(model_or_swimmer, phase_offset, parameterization, p.reshape(-1, n)[0])
    return p, field, cycle_phases(samples)


def efficiency_and_gradient(
    model_or_swimmer: Model,
    parameterization: GaitFamily,
    p: ArrayLike,
    direction: str = "x",
    samples: int = NOISE_FREE_SAMPLES,
    phase_offset: float | None = None,
) -> GaitEvaluation:
    """Efficiency gamma(p) under a Swimmer (true model) or a fitted LocalModel and its exact gradient.

    For a model the gait's phase is matched to the model's phase (``align_phase``) unless
    ``phase_offset`` (model phase minus gait phase) is given.
    """
    p, field, phi = _evaluation(model_or_swimmer, parameterization, p, samples, phase_offset, batched=False)
    shapes = parameterization.shapes(p, phi)
    gamma, g_net, cost, grad = cycle_gradient(field, shapes, phi, direction)
    jac = parameterization.jacobian(p, phi)  # (K+1, d, n)
    gradient = np.einsum("kd,kdn->n", grad, jac)
    dphi = TWO_PI / samples
    fieldv = np.concatenate([grad[:1] + grad[-1:], grad[1:-1]]) / dphi
    return GaitEvaluation(float(gamma), g_net, float(cost), gradient, fieldv, phi[:-1], float(field.offset))


def efficiencies_and_gradients(
    model_or_swimmer: Model,
    parameterization: GaitFamily,
    p: ArrayLike,
    direction: str = "x",
    samples: int = NOISE_FREE_SAMPLES,
    phase_offset: float | None = None,
) -> tuple[NDArray, NDArray]:
    """Efficiencies (...) and exact gradients (..., n_params) of gaits p (..., n_params) in one batched
    evaluation (``efficiency_and_gradient``'s arithmetic); a batched field (``ReplicateFields``) puts its
    models' axis in front: (B, ...) and (B, ..., n_params)."""
    p, field, phi = _evaluation(model_or_swimmer, parameterization, p, samples, phase_offset, batched=True)
    gamma, _, _, grad = cycle_gradient(field, parameterization.shapes(p, phi), phi, direction)
    jac = parameterization.jacobian(p, phi)  # (..., K+1, d, n)
    if jac.ndim > 3 and not any(jac.strides[:-3]):  # one Jacobian broadcast to every gait (a linear family)
        jac = jac[(0,) * (jac.ndim - 3)]
    if jac.ndim == 3:  # one Jacobian for every gait (p of one gait, a batched field's models): one BLAS product
        return gamma, grad.reshape(grad.shape[:-2] + (-1,)) @ jac.reshape(-1, jac.shape[-1])
    return gamma, np.einsum("...kd,...kdn->...n", grad, jac)


def efficiency(
    model_or_swimmer: Model,
    parameterization: GaitFamily,
    p: ArrayLike,
    direction: str = "x",
    samples: int = NOISE_FREE_SAMPLES,
    phase_offset: float | None = None,
) -> NDArray:
    """Efficiency of gaits p (..., n_params) in one batched evaluation (no gradient)."""
    p, field, phi = _evaluation(model_or_swimmer, parameterization, p, samples, phase_offset, batched=True)
    return cycle_efficiency(field, parameterization.shapes(p, phi), phi, direction)[0]


def shape_field_gradient(
    model_or_swimmer: Model, shapes: ArrayLike, direction: str = "x", phase_offset: float = 0.0
) -> tuple[float, NDArray]:
    """Efficiency of a sampled closed cycle (K+1, d) at phi_k = 2 pi k / K and its field gradient (K, d)."""
    shapes = np.asarray(shapes, dtype=float)
    if shapes.ndim != 2 or shapes.shape[0] < 9:
        raise InputError(f"shapes must have shape (K+1, d) with K >= 8; got {shapes.shape}")
    field = _field(model_or_swimmer, phase_offset, None, None)
    phi = cycle_phases(shapes.shape[0] - 1)
    gamma, _, _, grad = cycle_gradient(field, shapes, phi, direction)
    return float(gamma), np.concatenate([grad[:1] + grad[-1:], grad[1:-1]]) / (phi[1] - phi[0])


# --------------------------------------------------------------------------------------- phase alignment
def align_phase(model: FittedLocalModel, parameterization: GaitFamily, p: ArrayLike, samples: int = 512) -> float:
    """Offset (model phase minus gait phase) that best matches the fitted cycle theta(phi + offset) to the
    commanded gait r_p(phi): circular cross-correlation on a grid, refined by a bounded scalar search."""
    phi = np.linspace(0.0, TWO_PI, samples, endpoint=False)
    target = np.asarray(parameterization.shapes(np.asarray(p, dtype=float), phi))
    cyc = np.asarray(model.cycle_.shape(phi), dtype=float)
    a = target - target.mean(0)
    b = cyc - cyc.mean(0)
    corr = np.fft.ifft(np.conj(np.fft.fft(a, axis=0)) * np.fft.fft(b, axis=0), axis=0).real.sum(-1)
    step = TWO_PI / samples
    shift = int(np.argmax(corr)) * step  # b(phi + shift) ~ a(phi)

    def mismatch(offset: float) -> float:
        return float(np.sum((np.asarray(model.cycle_.shape(phi + offset)) - target) ** 2))

    res = sp_optimize.minimize_scalar(
        mismatch, bounds=(shift - step, shift + step), method="bounded", options={"xatol": 1e-6}
    )
    return float(np.mod(res.x + np.pi, TWO_PI) - np.pi)


# ------------------------------------------------------------------------------------- true-model optimum
def true_optimum(
    swimmer: TrueModel | Body,
    parameterization: Parameterization,
    p0: ArrayLike,
    direction: str = "x",
    samples: int = NOISE_FREE_SAMPLES,
    maxiter: int = 500,
) -> tuple[NDArray, float]:
    """The ceiling: maximize gamma(p) under the swimmer's true connection and metric (L-BFGS-B with the
    exact gradient) from p0; ``swimmer`` may also be a modified body (gaitlab.bodies.Body), whose own
    motion and cost are used. Returns (params, efficiency)."""
    p0 = np.asarray(p0, dtype=float)
    from gaitlab.bodies import Body

    field: MotionField = BodyField(swimmer) if isinstance(swimmer, Body) else SwimmerField(swimmer)
    phi = cycle_phases(samples)

    def objective(p: NDArray) -> tuple[float, NDArray]:
        shapes = parameterization.shapes(p, phi)
        try:
            gamma, _, _, grad = cycle_gradient(field, shapes, phi, direction)
        except NoMotionError:
            return 0.0, np.zeros_like(p)
        return -gamma, -np.einsum("kd,kdn->n", grad, parameterization.jacobian(p, phi))

    res = sp_optimize.minimize(
        objective, p0, jac=True, method="L-BFGS-B", options={"maxiter": maxiter, "ftol": 1e-13, "gtol": 1e-9}
    )
    return res.x, float(-res.fun)


# --------------------------------------------------------------------------- measured efficiency (data)
@dataclass(frozen=True)
class MeasuredCycles:
    """Per-cycle net displacement (n, 3) (body frame at each cycle's start) and cost (n,) from a table's
    poses and power, cycles cut where the estimated phase crosses multiples of 2 pi."""

    displacement: NDArray
    cost: NDArray
    direction: str

    @property
    def efficiency(self) -> float:
        """Ratio of sums: total displacement along the direction over total cost."""
        return float(self.displacement[:, DIRECTIONS[self.direction]].sum() / self.cost.sum())

    @property
    def standard_error(self) -> float:
        """Delta-method standard error of the ratio of sums from batch means over blocks of
        ceil(n^(1/3)) consecutive cycles (the shape noise is correlated from one cycle to the next)."""
        d = self.displacement[:, DIRECTIONS[self.direction]]
        resid = d - self.efficiency * self.cost
        block = max(1, int(np.ceil(d.size ** (1.0 / 3.0))))
        sums = np.add.reduceat(resid, np.arange(0, d.size, block))
        m = sums.size
        return float(np.sqrt(np.sum(sums**2) * m / max(m - 1, 1)) / self.cost.sum())

    def resample(self, index: NDArray) -> float:
        """Efficiency of the cycles ``index`` (..., n) (bootstrap replicates)."""
        d = self.displacement[:, DIRECTIONS[self.direction]]
        return d[index].sum(-1) / self.cost[index].sum(-1)


def measured_cycles(
    table: TrajectoryTable,
    phase: ArrayLike,
    direction: str = "x",
    cost: CostMetric | None = None,
    negative_work: Any = "none",
    source: str = "auto",
) -> MeasuredCycles:
    """Cut a table into whole cycles by its (unwrapped, per-sample) estimated phase and measure each cycle:
    g_start^-1 g_end from the poses and its cost, the time at unit power integral P_draw^(1/k) dt (trapezoid;
    k = ``cost.exponent`` of a power-law cost, else 2: eq. 2), either from the power column (``source``
    "power") or from ``cost.metric(r, phase)`` applied to the shape velocities (``source`` "cost", the
    cost hypothesis a model optimizes: its efficiency is then in the model's units). "auto": the power
    column if the table has one. A signed power counts by ``negative_work`` (gaitlab.power: per cycle,
    P_draw = max(P, 0) (1 - f E-/E+); default "none", f = 0: negative power costs nothing)."""
    direction_index(direction)
    if source not in ("auto", "power", "cost"):
        raise InputError(f"source must be 'auto', 'power' or 'cost'; got {source!r}")
    phase = np.asarray(phase, dtype=float)
    if phase.shape != (table.n_rows,):
        raise InputError(f"phase must have one value per row ({table.n_rows}); got shape {phase.shape}")
    poses, t = table.poses(), table.times()
    if poses is None:
        raise InputError("the table has no pose columns (x, y, theta): displacement cannot be measured")
    exponent = 2.0
    if source == "power" or (source == "auto" and table.has_power):
        power = table.power()
        if power is None:
            raise InputError("source 'power': the table has no power column")
        exponent = float(getattr(cost, "exponent", 2.0))
    elif cost is not None:
        rdot = table.shape_velocities()
        power = np.einsum("ni,nij,nj->n", rdot, np.asarray(cost.metric(table.shapes(), phase)), rdot)
    else:
        raise InputError("the table has no power column and no cost model was given")
    recovered = recovered_fraction(negative_work)
    positive, negative = np.maximum(power, 0.0), np.maximum(-power, 0.0)
    series = np.stack([positive ** (1.0 / exponent), positive, negative], axis=-1)  # rate, E+ and E- integrands
    trial = table.trial_labels()
    displacement, cycle_cost = [], []
    for tid in np.unique(trial):
        rows = np.flatnonzero(trial == tid)
        cut = rows[cycle_starts(phase[rows])]
        if cut.size < 2:
            continue
        tt, ss = t[rows], series[rows]
        cum = np.zeros((rows.size, 3))
        cum[1:] = np.cumsum(0.5 * (ss[1:] + ss[:-1]) * np.diff(tt)[:, None], axis=0)
        local = cut - rows[0]
        displacement.append(se2.compose(se2.inverse(poses[cut[:-1]]), poses[cut[1:]]))
        rate, e_plus, e_minus = (cum[local[1:]] - cum[local[:-1]]).T
        share = np.divide(e_minus, e_plus, out=np.zeros_like(e_plus), where=e_plus > 0)
        cycle_cost.append(np.maximum(1.0 - recovered * share, 0.0) ** (1.0 / exponent) * rate)
    if not displacement:
        raise InputError("the table holds no complete cycle of the estimated phase")
    return MeasuredCycles(np.concatenate(displacement), np.concatenate(cycle_cost), direction)
