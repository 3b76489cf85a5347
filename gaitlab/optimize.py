"""Efficiency of a gait, its exact gradient for any parameterization, step rules and the ask/tell optimizer
(paper sec. 3.1, eq. 9; sec. 7, eq. 22).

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

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import optimize as sp_optimize

from gaitlab import se2
from gaitlab.phase import Phaser
from gaitlab.table import TrajectoryTable, validate

TWO_PI = 2.0 * np.pi
DIRECTIONS = {"x": 0, "y": 1, "theta": 2}
DEFAULT_SAMPLES = 256


# ------------------------------------------------------------------------------------------ SE(2) helpers
def _ad(xi: NDArray) -> NDArray:
    """ad_xi (..., 3, 3) with [xi, eta] = ad_xi eta, se(2) in (x, y, theta) coordinates."""
    vx, vy, w = xi[..., 0], xi[..., 1], xi[..., 2]
    z = np.zeros_like(w)
    return np.stack([np.stack([z, -w, vy], -1), np.stack([w, z, -vx], -1), np.stack([z, z, z], -1)], axis=-2)


def right_jacobian(xi: ArrayLike, terms: int = 16) -> NDArray:
    """Right Jacobian of the SE(2) exponential, exp(xi + eta) = exp(xi) exp(J_r(xi) eta) + O(|eta|^2).

    ``J_r = sum_n (-ad_xi)^n / (n + 1)!`` summed by Horner's rule; exact to rounding for |xi| < 1 (the
    per-segment motions of a sampled cycle are far smaller).
    """
    xi = np.asarray(xi, dtype=float)
    minus_ad = -_ad(xi)
    eye = np.broadcast_to(np.eye(3), minus_ad.shape)
    out = np.array(eye)
    for n in range(terms, 0, -1):
        out = eye + minus_ad @ out / (n + 1)
    return out


def _direction_index(direction: str) -> int:
    if direction not in DIRECTIONS:
        raise ValueError(f"direction must be one of {tuple(DIRECTIONS)}; got {direction!r}")
    return DIRECTIONS[direction]


def _direction_row(g_net: NDArray, direction: str) -> NDArray:
    """Row w with d g_net[e] = w . eta for g_net exp(eta) (first order)."""
    c, s = np.cos(g_net[2]), np.sin(g_net[2])
    return {"x": np.array([c, -s, 0.0]), "y": np.array([s, c, 0.0]), "theta": np.array([0.0, 0.0, 1.0])}[direction]


# ------------------------------------------------------------------------------------- motion fields
class SwimmerField:
    """Per-segment body motion and metric of the true swimmer: xi_k = A(r_mid) dr_k (eq. 1)."""

    def __init__(self, swimmer: Any):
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


class ModelField:
    """Per-segment body motion of the fitted local model (eq. 12) at model phase ``phi + offset``.

    With delta = r_mid - theta(phi_m) and e = dr - theta'(phi_m) dphi (the offset of the shape increment
    from the cycle's), xi_k = (C + B delta) dphi / omega + A e + dA[delta, e]: the regression's body
    velocity paced at the fitted phase rate omega, times the segment's duration dphi / omega. The cost
    metric is the model's cost hypothesis, linearized about the cycle (see ``metric``).
    """

    def __init__(self, model: Any, offset: float = 0.0):
        self.model = model
        self.offset = float(offset)
        self._cost_cache: dict = {}
        self._coef_cache: dict = {}
        self.dim = int(np.asarray(model.cycle_.shape(np.zeros(1))).shape[-1])

    def steps(self, r_mid: NDArray, dr: NDArray, phi_mid: NDArray, dphi: NDArray, derivatives: bool = True):
        key = phi_mid.tobytes()
        if key not in self._coef_cache:
            phi_m = phi_mid + self.offset
            coef = self.model.coefficients(phi_m)
            self._coef_cache[key] = tuple(np.asarray(c, dtype=float) for c in (coef.C, coef.B, coef.A, coef.dA)) + (
                np.asarray(self.model.cycle_.shape(phi_m), dtype=float),
                np.asarray(self.model.cycle_.derivative(phi_m), dtype=float),
            )
        C, B, A, dA, theta, dtheta = self._coef_cache[key]
        omega = float(self.model.phase_rate_)
        delta = r_mid - theta
        e = dr - dtheta * dphi[:, None]
        tau = (dphi / omega)[:, None]
        xi = (
            (C + np.einsum("...aj,...j->...a", B, delta)) * tau
            + np.einsum("...ai,...i->...a", A, e)
            + np.einsum("...aij,...j,...i->...a", dA, delta, e)
        )
        if not derivatives:
            return xi, None, None
        dxi_dr = B * tau[..., None] + np.einsum("...aij,...i->...aj", dA, e)
        dxi_ddr = A + np.einsum("...aij,...j->...ai", dA, delta)
        return xi, dxi_dr, dxi_ddr

    def metric(self, r_mid: NDArray, phi_mid: NDArray, derivatives: bool = True):
        """The cost hypothesis linearized about the fitted cycle like the connection (eq. 10, 14):
        M(r) = M(theta) + dM(theta) (r - theta), with M and dM at theta(phi_m) computed once per phase grid
        (exact for a measured metric, which is this linearization; cheap for a hypothesis like the swimmer's)."""
        key = phi_mid.tobytes()
        if key not in self._cost_cache:
            phi_m = phi_mid + self.offset
            theta = np.asarray(self.model.cycle_.shape(phi_m), dtype=float)
            M0, dM0 = self.model.cost_.metric_and_derivative(theta, phi_m)
            self._cost_cache[key] = (theta, np.asarray(M0, dtype=float), np.asarray(dM0, dtype=float))
        theta, M0, dM0 = self._cost_cache[key]
        M = M0 + np.einsum("...ijk,...k->...ij", dM0, r_mid - theta)
        return M, (np.broadcast_to(dM0, M.shape + (M.shape[-1],)) if derivatives else None)


def _field(model_or_swimmer: Any, phase_offset: float | None, parameterization: Any, p: NDArray) -> Any:
    """A motion field for a Swimmer (true model) or a fitted LocalModel (phase aligned to the gait); a
    SwimmerField / ModelField is used as it is (its caches are kept)."""
    if isinstance(model_or_swimmer, (SwimmerField, ModelField)):
        return model_or_swimmer
    if hasattr(model_or_swimmer, "connection_derivative") and hasattr(model_or_swimmer, "evaluate_cycle"):
        return SwimmerField(model_or_swimmer)
    if hasattr(model_or_swimmer, "coefficients") and hasattr(model_or_swimmer, "cycle_"):
        if phase_offset is None:
            phase_offset = align_phase(model_or_swimmer, parameterization, p)
        return ModelField(model_or_swimmer, phase_offset)
    raise ValueError(
        f"model_or_swimmer must be a Swimmer or a fitted LocalModel; got {type(model_or_swimmer).__name__}"
    )


def cycle_phases(samples: int) -> NDArray:
    """The closed sampling phi_k = 2 pi k / K, k = 0..K."""
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 8:
        raise ValueError(f"samples must be an integer >= 8; got {samples!r}")
    return np.linspace(0.0, TWO_PI, int(samples) + 1)


def _segments(shapes: NDArray, phi: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    r_mid = 0.5 * (shapes[..., 1:, :] + shapes[..., :-1, :])
    return r_mid, np.diff(shapes, axis=-2), 0.5 * (phi[1:] + phi[:-1]), np.diff(phi)


def _cycle_efficiency(field: Any, shapes: NDArray, phi: NDArray, direction: str) -> tuple[NDArray, NDArray, NDArray]:
    """(efficiency (...), g_net (..., 3), cost (...)) of closed cycles shapes (..., K+1, d); no gradient."""
    index = _direction_index(direction)
    r_mid, dr, phi_mid, dphi = _segments(shapes, phi)
    xi = field.steps(r_mid, dr, phi_mid, dphi, derivatives=False)[0]
    g_net = se2.path_product(xi)
    M = field.metric(r_mid, phi_mid, derivatives=False)[0]
    cost = np.sqrt(np.maximum(np.einsum("...ki,...kij,...kj->...k", dr, M, dr), 0.0)).sum(-1)
    efficiency = np.divide(g_net[..., index], cost, out=np.zeros_like(cost), where=cost > 0)
    return efficiency, g_net, cost


def _cycle_gradient(field: Any, shapes: NDArray, phi: NDArray, direction: str):
    """Efficiency of one closed cycle (K+1, d) and its exact gradient with respect to every sample.

    g_net = P_{k-1} exp(xi_k) S_k with S_k the product after k, so perturbing xi_k by eta moves g_net to
    g_net exp(Ad_{S_k^-1} J_r(xi_k) eta) (S_k^-1 = g_net^-1 P_k). Eq. 9 combines the displacement's and the
    cost's derivatives.
    """
    index = _direction_index(direction)
    r_mid, dr, phi_mid, dphi = _segments(shapes, phi)
    xi, dxi_dr, dxi_ddr = field.steps(r_mid, dr, phi_mid, dphi, derivatives=True)
    partial = se2.cumulative_product(xi)
    g_net = partial[-1]
    carry = se2.adjoint(se2.compose(se2.inverse(g_net), partial)) @ right_jacobian(xi)  # (K, 3, 3)
    dg_dxi = _direction_row(g_net, direction) @ carry  # (K, 3)
    dg_drmid = np.einsum("ka,kaj->kj", dg_dxi, dxi_dr)
    dg_ddr = np.einsum("ka,kaj->kj", dg_dxi, dxi_ddr)

    M, dM = field.metric(r_mid, phi_mid, derivatives=True)
    Mdr = np.einsum("kij,kj->ki", M, dr)
    seg = np.sqrt(np.maximum(np.einsum("ki,ki->k", dr, Mdr), 0.0))
    inv = np.divide(1.0, seg, out=np.zeros_like(seg), where=seg > 0)
    cost = seg.sum()
    if cost <= 0:
        raise ValueError("the gait does not move (zero cost): efficiency and its gradient are undefined")
    ds_ddr = Mdr * inv[:, None]
    ds_drmid = 0.5 * np.einsum("ki,kijl,kj->kl", dr, dM, dr) * inv[:, None]

    forward = g_net[index]
    gamma = forward / cost
    dgam_drmid = dg_drmid / cost - gamma / cost * ds_drmid
    dgam_ddr = dg_ddr / cost - gamma / cost * ds_ddr
    grad = np.zeros_like(shapes)
    grad[:-1] += 0.5 * dgam_drmid - dgam_ddr
    grad[1:] += 0.5 * dgam_drmid + dgam_ddr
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


def efficiency_and_gradient(
    model_or_swimmer: Any,
    parameterization: Any,
    p: ArrayLike,
    direction: str = "x",
    samples: int = DEFAULT_SAMPLES,
    phase_offset: float | None = None,
) -> GaitEvaluation:
    """Efficiency gamma(p) under a Swimmer (true model) or a fitted LocalModel and its exact gradient.

    For a model the gait's phase is matched to the model's phase (``align_phase``) unless
    ``phase_offset`` (model phase minus gait phase) is given.
    """
    p = np.asarray(p, dtype=float)
    if p.shape != (parameterization.n_params,):
        raise ValueError(f"p must have shape ({parameterization.n_params},); got {p.shape}")
    field = _field(model_or_swimmer, phase_offset, parameterization, p)
    phi = cycle_phases(samples)
    shapes = parameterization.shapes(p, phi)
    gamma, g_net, cost, grad = _cycle_gradient(field, shapes, phi, direction)
    jac = parameterization.jacobian(p, phi)  # (K+1, d, n)
    gradient = np.einsum("kd,kdn->n", grad, jac)
    dphi = TWO_PI / samples
    fieldv = np.concatenate([grad[:1] + grad[-1:], grad[1:-1]]) / dphi
    offset = getattr(field, "offset", 0.0)
    return GaitEvaluation(float(gamma), g_net, float(cost), gradient, fieldv, phi[:-1], float(offset))


def efficiency(
    model_or_swimmer: Any,
    parameterization: Any,
    p: ArrayLike,
    direction: str = "x",
    samples: int = DEFAULT_SAMPLES,
    phase_offset: float | None = None,
) -> NDArray:
    """Efficiency of gaits p (..., n_params) in one batched evaluation (no gradient)."""
    p = np.asarray(p, dtype=float)
    field = _field(model_or_swimmer, phase_offset, parameterization, p.reshape(-1, p.shape[-1])[0])
    phi = cycle_phases(samples)
    return _cycle_efficiency(field, parameterization.shapes(p, phi), phi, direction)[0]


def shape_field_gradient(
    model_or_swimmer: Any, shapes: ArrayLike, direction: str = "x", phase_offset: float = 0.0
) -> tuple[float, NDArray]:
    """Efficiency of a sampled closed cycle (K+1, d) at phi_k = 2 pi k / K and its field gradient (K, d)."""
    shapes = np.asarray(shapes, dtype=float)
    if shapes.ndim != 2 or shapes.shape[0] < 9:
        raise ValueError(f"shapes must have shape (K+1, d) with K >= 8; got {shapes.shape}")
    field = _field(model_or_swimmer, phase_offset, None, None)
    phi = cycle_phases(shapes.shape[0] - 1)
    gamma, _, _, grad = _cycle_gradient(field, shapes, phi, direction)
    return float(gamma), np.concatenate([grad[:1] + grad[-1:], grad[1:-1]]) / (phi[1] - phi[0])


# --------------------------------------------------------------------------------------- phase alignment
def align_phase(model: Any, parameterization: Any, p: ArrayLike, samples: int = 512) -> float:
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

    res = sp_optimize.minimize_scalar(mismatch, bounds=(shift - step, shift + step), method="bounded",
                                      options={"xatol": 1e-6})
    return float(np.mod(res.x + np.pi, TWO_PI) - np.pi)


# ------------------------------------------------------------------------------------- true-model optimum
def true_optimum(
    swimmer: Any,
    parameterization: Any,
    p0: ArrayLike,
    direction: str = "x",
    samples: int = DEFAULT_SAMPLES,
    maxiter: int = 500,
) -> tuple[NDArray, float]:
    """The ceiling: maximize gamma(p) under the swimmer's true connection and metric (L-BFGS-B with the
    exact gradient) from p0. Returns (params, efficiency)."""
    p0 = np.asarray(p0, dtype=float)
    field = SwimmerField(swimmer)
    phi = cycle_phases(samples)

    def objective(p: NDArray) -> tuple[float, NDArray]:
        shapes = parameterization.shapes(p, phi)
        try:
            gamma, _, _, grad = _cycle_gradient(field, shapes, phi, direction)
        except ValueError:
            return 0.0, np.zeros_like(p)
        return -gamma, -np.einsum("kd,kdn->n", grad, parameterization.jacobian(p, phi))

    res = sp_optimize.minimize(objective, p0, jac=True, method="L-BFGS-B", options={"maxiter": maxiter, "ftol": 1e-13, "gtol": 1e-9})
    return res.x, float(-res.fun)


# ------------------------------------------------------------------------------- step size (eq. 22)
def _covariance_inverse(covariance: Any, phi: NDArray, offset: float = 0.0) -> NDArray:
    C = np.asarray(covariance(phi + offset) if callable(covariance) else covariance, dtype=float)
    if C.ndim != 3 or C.shape[0] != phi.size or C.shape[1] != C.shape[2]:
        raise ValueError(f"covariance must give (K, d, d) = ({phi.size}, d, d) matrices; got shape {C.shape}")
    return np.linalg.inv(C)


def mahalanobis_distance(
    parameterization: Any,
    p0: ArrayLike,
    p: ArrayLike,
    covariance: Any,
    samples: int = DEFAULT_SAMPLES,
    phase_offset: float = 0.0,
) -> NDArray:
    """Z = (1 / 2 pi) integral (theta_p - theta_p0)^T C^-1 (theta_p - theta_p0) dphi (eq. 22).

    ``covariance`` is a callable phi -> C(phi) (K, d, d) in model phase (e.g. ``LocalModel.covariance``,
    evaluated at gait phase + ``phase_offset``) or an array (K, d, d) at phi_k = 2 pi k / K.
    ``p`` may have leading batch axes; returns Z of shape ``p.shape[:-1]``.
    """
    phi = np.linspace(0.0, TWO_PI, samples, endpoint=False)
    return _mahalanobis(parameterization, np.asarray(p0, float), np.asarray(p, float), _covariance_inverse(covariance, phi, phase_offset), phi)


def _mahalanobis(parameterization: Any, p0: NDArray, p: NDArray, c_inv: NDArray, phi: NDArray) -> NDArray:
    diff = parameterization.shapes(p, phi) - parameterization.shapes(p0, phi)
    return np.einsum("...ki,kij,...kj->...", diff, c_inv, diff) / phi.size


def _step_to_threshold(
    z_of: Callable[[float], float], threshold: float, tolerance: float, max_iter: int = 100
) -> tuple[float, float]:
    """Bisection for alpha with |Z(alpha) / threshold - 1| <= tolerance (Z presumed increasing, sec. 7.2)."""
    z1 = z_of(1.0)
    if not np.isfinite(z1) or z1 <= 0:
        raise ValueError("the step direction does not change the gait (Z = 0): no step size can be chosen")
    hi = float(np.sqrt(threshold / z1))  # exact when the gait is linear in the parameters
    z_hi = z_of(hi)
    lo = 0.0
    while z_hi < threshold:
        lo, hi = hi, 2.0 * hi
        z_hi = z_of(hi)
    if abs(z_hi / threshold - 1.0) <= tolerance:
        return hi, z_hi
    for _ in range(max_iter):
        mid = 0.5 * (lo + hi)
        z_mid = z_of(mid)
        if abs(z_mid / threshold - 1.0) <= tolerance:
            return mid, z_mid
        if z_mid < threshold:
            lo = mid
        else:
            hi = mid
    return mid, z_mid


def paper_step(
    parameterization: Any,
    p0: ArrayLike,
    gradient: ArrayLike,
    covariance: Any,
    threshold: float = 9.5,
    tolerance: float = 0.05,
    samples: int = DEFAULT_SAMPLES,
    phase_offset: float = 0.0,
) -> tuple[NDArray, float, float]:
    """The paper's step (sec. 7.2): p_alpha = p0 + alpha grad with Z(alpha) = threshold within tolerance
    (bisection). Returns (p_alpha, alpha, Z(alpha))."""
    p0 = np.asarray(p0, dtype=float)
    gradient = np.asarray(gradient, dtype=float)
    phi = np.linspace(0.0, TWO_PI, samples, endpoint=False)
    c_inv = _covariance_inverse(covariance, phi, phase_offset)
    alpha, z = _step_to_threshold(
        lambda a: float(_mahalanobis(parameterization, p0, p0 + a * gradient, c_inv, phi)), threshold, tolerance
    )
    return p0 + alpha * gradient, alpha, z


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


def measured_cycles(table: Any, phase: ArrayLike, direction: str = "x", cost: Any = None) -> MeasuredCycles:
    """Cut a table into whole cycles by its (unwrapped, per-sample) estimated phase and measure each cycle:
    g_start^-1 g_end from the poses and integral sqrt(P) dt (trapezoid) from the power column, or from
    ``cost.metric(r, phase)`` applied to the shape velocities when the table has no power."""
    _direction_index(direction)
    phase = np.asarray(phase, dtype=float)
    if phase.shape != (table.n_rows,):
        raise ValueError(f"phase must have one value per row ({table.n_rows}); got shape {phase.shape}")
    if not table.has_pose:
        raise ValueError("the table has no pose columns (x, y, theta): displacement cannot be measured")
    poses, t = table.poses(), table.times()
    if table.has_power:
        power = table.power()
    elif cost is not None:
        rdot = table.shape_velocities()
        power = np.einsum("ni,nij,nj->n", rdot, np.asarray(cost.metric(table.shapes(), phase)), rdot)
    else:
        raise ValueError("the table has no power column and no cost model was given")
    rate = np.sqrt(np.maximum(power, 0.0))
    trial = table.trial_labels()
    displacement, cycle_cost = [], []
    for tid in np.unique(trial):
        rows = np.flatnonzero(trial == tid)
        count = np.floor(phase[rows] / TWO_PI)
        cut = rows[np.flatnonzero(np.diff(count) > 0) + 1]
        if cut.size < 2:
            continue
        tt, ss = t[rows], rate[rows]
        cum = np.zeros(rows.size)
        cum[1:] = np.cumsum(0.5 * (ss[1:] + ss[:-1]) * np.diff(tt))
        local = cut - rows[0]
        displacement.append(se2.compose(se2.inverse(poses[cut[:-1]]), poses[cut[1:]]))
        cycle_cost.append(cum[local[1:]] - cum[local[:-1]])
    if not displacement:
        raise ValueError("the table holds no complete cycle of the estimated phase")
    return MeasuredCycles(np.concatenate(displacement), np.concatenate(cycle_cost), direction)


# ----------------------------------------------------------------------------------------- optimizer
STEP_RULES = ("paper", "trust")


class ChannelPhaser(Phaser):
    """A gaitlab.phase.Phaser trained and evaluated on a subset ``channels`` of the shape channels."""

    def __init__(self, channels: list[int], **settings: Any):
        super().__init__(**settings)
        self.channels = list(channels)

    def fit(self, trials: Any, times: Any = None) -> ChannelPhaser:
        if isinstance(trials, TrajectoryTable):
            return super().fit(trials.select_shapes(self.channels), times)
        return super().fit([np.asarray(x)[:, self.channels] for x in trials], times)

    def transform(self, X: Any, times: Any = None) -> NDArray:
        if isinstance(X, TrajectoryTable):
            return super().transform(X.select_shapes(self.channels), times)
        return super().transform(np.asarray(X)[:, self.channels], times)


def _as_table(table: Any) -> Any:
    if isinstance(table, TrajectoryTable):
        return table
    if hasattr(table, "columns"):
        return validate(table, table.attrs.get("gaitlab") if hasattr(table, "attrs") else None)
    raise ValueError(f"table must be a TrajectoryTable or a pandas DataFrame; got {type(table).__name__}")


class GaitOptimizer:
    """Ask/tell gradient ascent on gait efficiency with a local model per trial (sec. 7).

    ``ask()`` returns the gait to command (a ``gaitlab.gaits.Gait``); ``tell(table)`` fits a LocalModel on
    the trial, aligns the model's phase with the commanded gait's, computes the efficiency gradient and the
    step, and returns a report (predicted and measured efficiency, step size, Z, gradient norm).

    Step rules:
    - ``"paper"`` (sec. 7.2): along the gradient to Z(alpha) = ``threshold`` (eq. 22) within ``tolerance``.
    - ``"trust"``: a trust region in the metric of eq. 22. Candidates p + alpha grad with Z up to the radius
      (``line_search_points`` halvings) are ranked by the model's predicted efficiency, then the best is refined by ``inner_iterations`` of
      L-BFGS-B on the model's exact gradient inside Z <= radius. The radius starts at ``threshold`` and
      follows the next trial's measured efficiency: x 1/4 when it fell (beyond twice its standard error),
      x 1/2 when it gained less than a quarter of the predicted gain, x 2 when it gained at least three
      quarters and the step used at least half the radius (bounds ``radius_bounds``).

    ``cost`` is the LocalModel's cost ("measured" or a hypothesis spec); ``model_options`` go to LocalModel.
    The model's phase is estimated on the joints the commanded gait drives (``channel_fraction``).
    """

    def __init__(
        self,
        parameterization: Any,
        p0: ArrayLike,
        step: str = "paper",
        cost: Any = "measured",
        direction: str = "x",
        threshold: float = 9.5,
        tolerance: float = 0.05,
        samples: int = DEFAULT_SAMPLES,
        radius_bounds: tuple[float, float] = (1.0, 200.0),
        model_options: dict | None = None,
        line_search_points: int = 8,
        inner_iterations: int = 20,
        channel_fraction: float = 0.25,
    ):
        if step not in STEP_RULES:
            raise ValueError(f"step must be one of {STEP_RULES}; got {step!r}")
        _direction_index(direction)
        p0 = np.array(p0, dtype=float)
        if p0.shape != (parameterization.n_params,):
            raise ValueError(f"p0 must have shape ({parameterization.n_params},); got {p0.shape}")
        if not threshold > 0 or not 0 < tolerance < 1:
            raise ValueError(f"threshold must be > 0 and tolerance in (0, 1); got {threshold}, {tolerance}")
        self.parameterization = parameterization
        self.params = p0
        self.step = step
        self.cost = cost
        self.direction = direction
        self.threshold = float(threshold)
        self.tolerance = float(tolerance)
        self.samples = int(samples)
        self.radius_bounds = (float(radius_bounds[0]), float(radius_bounds[1]))
        self.model_options = dict(model_options or {})
        self.line_search_points = int(line_search_points)
        self.inner_iterations = int(inner_iterations)
        self.channel_fraction = float(channel_fraction)
        self.radius = float(threshold)
        self.iteration = 0
        self.history: list[dict] = []

    # ------------------------------------------------------------------ ask / tell
    def ask(self) -> Any:
        """The gait to command next (phase 0 of the gait is the gait's own phase origin)."""
        from gaitlab.gaits import Gait

        return Gait(self.parameterization, self.params.copy())

    def driven_channels(self) -> list[int]:
        """Joints the commanded gait moves: standard deviation over phase >= ``channel_fraction`` of the
        largest joint's."""
        phi = np.linspace(0.0, TWO_PI, 128, endpoint=False)
        spread = self.parameterization.shapes(self.params, phi).std(axis=0)
        return np.flatnonzero(spread >= self.channel_fraction * spread.max()).tolist()

    def fit_model(self, table: Any) -> Any:
        """LocalModel of one trial. Its phase is estimated from the joints the commanded gait drives only:
        at a reciprocal start of a 9-link swimmer six of eight joints carry nothing but noise, which the
        Phaser's channel combination does not reject (circular phase error 1.8 rad on pair:1,6)."""
        from gaitlab.model import LocalModel

        options = dict(self.model_options)
        channels = self.driven_channels()
        if len(channels) < self.parameterization.dim and "phaser" not in options:
            options["phaser"] = ChannelPhaser(channels)
        return LocalModel(cost=self.cost, **options).fit(table)

    def tell(self, table: Any) -> dict:
        """Fit the trial of the gait from ``ask()``, step, and report."""
        table = _as_table(table)
        par, p = self.parameterization, self.params
        model = self.fit_model(table)
        offset = align_phase(model, par, p)
        field = ModelField(model, offset)
        evaluation = efficiency_and_gradient(field, par, p, self.direction, self.samples)
        measured = measured_cycles(table, model.phase_, self.direction, model.cost_)
        predicted = self.history[-1]["predicted_next"] if self.history else None
        report = {
            "iteration": self.iteration,
            "params": p.tolist(),
            "phase_offset": offset,
            "model_efficiency": evaluation.efficiency,
            "predicted_efficiency": predicted,
            "measured_efficiency": measured.efficiency,
            "measured_se": measured.standard_error,
            "gradient_norm": float(np.linalg.norm(evaluation.gradient)),
            "field_norm": float(np.sqrt(np.mean(np.sum(evaluation.field**2, -1)) * TWO_PI)),
        }
        if self.step == "paper":
            p_next, alpha, z = paper_step(
                par, p, evaluation.gradient, model.covariance, self.threshold, self.tolerance, self.samples, offset
            )
            report["radius"] = self.threshold
        else:
            p_next, alpha, z = self._trust_step(model, field, evaluation, measured, report)
        report["step"] = float(np.linalg.norm(p_next - p))
        report["alpha"] = float(alpha)
        report["Z"] = float(z)
        report["predicted_next"] = float(efficiency(field, par, p_next, self.direction, self.samples))
        self.history.append(report)
        self.params = np.asarray(p_next, dtype=float)
        self.iteration += 1
        return dict(report)

    def _trust_step(self, model: Any, field: ModelField, evaluation: GaitEvaluation, measured: MeasuredCycles,
                    report: dict) -> tuple[NDArray, float, float]:
        """Line search on the model's prediction inside Z <= radius along the gradient, refined by L-BFGS-B
        ascent on the model inside the region; the radius follows how well the last step's predicted gain
        showed up in this trial's measured efficiency."""
        par, p = self.parameterization, self.params
        lo, hi = self.radius_bounds
        verdict = "first"
        last = self.history[-1] if self.history else None
        if last is not None and last.get("predicted_next") is not None:
            gain = measured.efficiency - last["measured_efficiency"]
            promised = last["predicted_next"] - last["model_efficiency"]
            noise = 2.0 * np.hypot(measured.standard_error, last["measured_se"])
            used = last["Z"] >= 0.5 * last["radius"]
            if gain < -noise:
                verdict, self.radius = "worse", max(lo, 0.25 * self.radius)
            elif gain < 0.25 * promised - noise:
                verdict, self.radius = "short", max(lo, 0.5 * self.radius)
            elif gain >= 0.75 * promised - noise and used:
                verdict, self.radius = "confirmed", min(hi, 2.0 * self.radius)
            else:
                verdict = "kept"
        report["trust"] = verdict
        report["radius"] = self.radius

        phi = np.linspace(0.0, TWO_PI, self.samples, endpoint=False)
        offset = field.offset
        c_inv = _covariance_inverse(model.covariance, phi, offset)
        d = evaluation.gradient
        alpha_max, _ = _step_to_threshold(
            lambda a: float(_mahalanobis(par, p, p + a * d, c_inv, phi)), self.radius, self.tolerance
        )
        fractions = 2.0 ** -np.arange(self.line_search_points)[::-1]
        candidates = np.concatenate([p[None, :], p + (alpha_max * fractions)[:, None] * d])
        predicted = efficiency(field, par, candidates, self.direction, self.samples)
        best = int(np.argmax(predicted))
        p_next, label = candidates[best], ("none" if best == 0 else "gradient")
        if self.inner_iterations > 0:
            ascent = trust_region_ascent(field, par, p, c_inv, phi, self.radius, p_next, self.direction,
                                         self.samples, self.inner_iterations)
            if float(efficiency(field, par, ascent, self.direction, self.samples)) > predicted[best]:
                p_next, label = ascent, "ascent"
        report["direction"] = label
        z = float(_mahalanobis(par, p, p_next, c_inv, phi))
        alpha = float(np.linalg.norm(p_next - p) / np.linalg.norm(evaluation.gradient))
        return p_next, alpha, z

    # ------------------------------------------------------------------ state
    _SETTINGS = ("step", "direction", "threshold", "tolerance", "samples", "radius_bounds", "model_options",
                 "line_search_points", "inner_iterations", "channel_fraction")

    def to_json(self) -> str:
        """The whole state as JSON (floats round-trip exactly, so a resumed run continues identically)."""
        import json

        if not isinstance(self.cost, str):
            raise ValueError("only a cost given by its spec string (e.g. 'measured', 'swimmer') can be saved")
        state = {
            "version": 1,
            "parameterization": self.parameterization.to_dict(),
            "params": self.params.tolist(),
            "cost": self.cost,
            "settings": {k: getattr(self, k) for k in self._SETTINGS},
            "radius": self.radius,
            "iteration": self.iteration,
            "history": self.history,
        }
        return json.dumps(state)

    @classmethod
    def from_json(cls, text: str) -> GaitOptimizer:
        import json

        from gaitlab.gaits import parameterization_from_dict

        try:
            state = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"optimizer state is not valid JSON: {exc}") from exc
        missing = {"version", "parameterization", "params", "cost", "settings", "radius", "iteration",
                   "history"} - set(state)
        if missing:
            raise ValueError(f"optimizer state lacks {sorted(missing)}")
        settings = dict(state["settings"])
        settings["radius_bounds"] = tuple(settings["radius_bounds"])
        opt = cls(parameterization_from_dict(state["parameterization"]), state["params"], cost=state["cost"], **settings)
        opt.radius = float(state["radius"])
        opt.iteration = int(state["iteration"])
        opt.history = list(state["history"])
        return opt

    def save(self, path: Any) -> None:
        """Write the state JSON atomically (temporary file, fsync, rename)."""
        from gaitlab.io import atomic_write_text

        atomic_write_text(path, self.to_json())

    @classmethod
    def load(cls, path: Any) -> GaitOptimizer:
        from pathlib import Path

        return cls.from_json(Path(path).read_text())


def trust_region_ascent(
    field: Any, parameterization: Any, p0: NDArray, c_inv: NDArray, phi_z: NDArray, radius: float,
    start: NDArray, direction: str = "x", samples: int = DEFAULT_SAMPLES, maxiter: int = 20,
) -> NDArray:
    """Maximize a field's efficiency over p inside Z(p0, p) <= radius (eq. 22): L-BFGS-B on the exact
    gradient with a quadratic penalty on Z beyond the radius, then pulled back onto the boundary along
    the segment from p0 if it still lies outside."""
    phi = cycle_phases(samples)
    if phi_z.size != samples or not np.allclose(phi_z, phi[:-1]):
        raise ValueError("trust_region_ascent: c_inv must be given at the efficiency's phases 2 pi k / samples")
    base = parameterization.shapes(p0, phi_z)
    scale = max(abs(float(_cycle_efficiency(field, parameterization.shapes(start, phi), phi, direction)[0])), 1e-3)

    def z_and_grad(shapes: NDArray, jac: NDArray) -> tuple[float, NDArray]:
        diff = shapes[:-1] - base
        w = np.einsum("kij,kj->ki", c_inv, diff)
        return float(np.sum(diff * w) / phi_z.size), 2.0 * np.einsum("kdn,kd->n", jac[:-1], w) / phi_z.size

    def z_only(p: NDArray) -> float:
        diff = parameterization.shapes(p, phi_z) - base
        return float(np.einsum("ki,kij,kj->", diff, c_inv, diff) / phi_z.size)

    def objective(p: NDArray) -> tuple[float, NDArray]:
        shapes = parameterization.shapes(p, phi)
        jac = parameterization.jacobian(p, phi)
        try:
            gamma, _, _, grad = _cycle_gradient(field, shapes, phi, direction)
        except ValueError:
            return 1e3, np.zeros_like(p)
        g = np.einsum("kd,kdn->n", grad, jac)
        z, dz = z_and_grad(shapes, jac)
        excess = max(0.0, z / radius - 1.0)
        return -gamma / scale + 1e3 * excess**2, -g / scale + 2e3 * excess * dz / radius

    res = sp_optimize.minimize(objective, start, jac=True, method="L-BFGS-B", options={"maxiter": maxiter})
    p = res.x
    if z_only(p) > radius:
        t, _ = _step_to_threshold(lambda a: z_only(p0 + a * (p - p0)), radius, 0.01)
        p = p0 + min(t, 1.0) * (p - p0)
    return p


# ------------------------------------------------------------------------------ simulated optimization
_OPTIMA: dict = {}


def cached_true_optimum(links: int, start: str, direction: str = "x", samples: int = DEFAULT_SAMPLES) -> tuple[NDArray, float]:
    """true_optimum for a link count and start spec, computed once per process."""
    from gaitlab.gaits import parse_gait_spec
    from gaitlab.swimmer import Swimmer

    key = (links, start, direction, samples)
    if key not in _OPTIMA:
        parameterization, p0 = parse_gait_spec(start, links - 1)
        _OPTIMA[key] = true_optimum(Swimmer(links), parameterization, p0, direction, samples)
    params, value = _OPTIMA[key]
    return params.copy(), value


def trial_seed(seed: int, iteration: int) -> int:
    """Independent, reproducible simulator seed of trial ``iteration`` of a run seeded ``seed``."""
    return int(np.random.SeedSequence([int(seed), int(iteration)]).generate_state(1)[0])


def run_simulated_optimization(
    links: int,
    start: str,
    iterations: int = 30,
    cycles: int = 30,
    seed: int = 0,
    noise_scale: float = 1.0,
    step: str = "trust",
    progress: Callable[[dict], None] | None = None,
    state_path: Any = None,
    cost: str = "swimmer",
    optimum: bool = True,
    samples: int = DEFAULT_SAMPLES,
    **settings: Any,
) -> dict:
    """Optimize a gait of a ``links``-link swimmer in the simulator loop (sec. 8); returns the result JSON
    ``{"parameterization", "history": [{"iteration", "params", "true_efficiency", "measured_efficiency",
    "predicted_efficiency", "cot", "step", "Z", ...}], "final": {"params", "true_efficiency", "cot"},
    "optimum": {"params", "efficiency", "cot"}}``. ``true_efficiency`` is ``Swimmer.evaluate_cycle`` of
    the commanded gait without noise. ``cost`` is the optimizer's cost hypothesis: by default the swimmer's
    viscous power (the simulator's true cost, a named hypothesis); "measured" fits the metric from the
    power column instead (slower, and at 9 links its gradient is far noisier). ``final`` is the gait the
    optimizer proposes after the last trial. With ``state_path`` the optimizer state is saved after every trial
    and a run finds and resumes it (same seeds, so it ends where an uninterrupted run ends).
    ``progress(entry)`` is called after every trial.
    """
    from pathlib import Path

    from gaitlab.gaits import parse_gait_spec
    from gaitlab.simulate import simulate
    from gaitlab.swimmer import Swimmer

    swimmer = Swimmer(links)
    parameterization, p0 = parse_gait_spec(start, links - 1)
    if state_path is not None and Path(state_path).is_file():
        opt = GaitOptimizer.load(state_path)
        if opt.parameterization.to_dict() != parameterization.to_dict():
            raise ValueError(f"state file {state_path} holds a different parameterization")
    else:
        opt = GaitOptimizer(parameterization, p0, step=step, cost=cost, samples=samples, **settings)
    phi = cycle_phases(samples)

    def truth(p: NDArray) -> tuple[float, float, list]:
        ev = swimmer.evaluate_cycle(parameterization.shapes(p, phi), opt.direction)
        return float(ev.efficiency), float(ev.cost), np.asarray(ev.displacement).tolist()

    for i in range(opt.iteration, iterations):
        gait = opt.ask()
        frame = simulate(swimmer, gait, cycles, seed=trial_seed(seed, i), noise_scale=noise_scale)
        report = opt.tell(frame)
        gamma, s, disp = truth(np.asarray(report["params"]))
        report.update(true_efficiency=gamma, cost=s, displacement=disp, cot=cost_of_transport(gamma))
        opt.history[-1].update(true_efficiency=gamma, cost=s, displacement=disp, cot=report["cot"])
        if state_path is not None:
            opt.save(state_path)
        if progress is not None:
            progress(dict(report))
    gamma, s, _ = truth(opt.params)
    result = {
        "parameterization": parameterization.to_dict(),
        "settings": {"links": links, "start": start, "iterations": iterations, "cycles": cycles, "seed": seed,
                     "noise_scale": noise_scale, "step": opt.step, "cost": opt.cost, "samples": samples},
        "history": [dict(h) for h in opt.history[:iterations]],
        "final": {"params": opt.params.tolist(), "true_efficiency": gamma, "cot": cost_of_transport(gamma)},
        "optimum": None,
    }
    if optimum:
        params, value = cached_true_optimum(links, start, opt.direction, samples)
        result["optimum"] = {"params": params.tolist(), "efficiency": value, "cot": cost_of_transport(value)}
    return result


def cost_of_transport(gamma: float) -> float:
    """COT = 1 / gamma; infinite for a gait that does not move forward (gamma <= 1e-12)."""
    return 1.0 / gamma if gamma > 1e-12 else float("inf")
