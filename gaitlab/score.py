"""Scoring a recorded gait under a hypothesized cost (paper sec. 1, 7; the biologist's question): is the
observed cycle a near-optimal gait of efficiency under this cost, and if not, which change improves it?

The recording is fitted once with a LocalModel. The observed cycle theta(phi) is written exactly in a
Fourier parameterization of its own order (its coefficients are the parameters), in the model's phase.
Efficiency and its gradient (eq. 9) come from gaitlab.efficiency on the local model.

The effect size is the *headroom*: the model's predicted relative efficiency gain (over |gamma|) of the best
gait inside the neighbourhood where the model is trusted: a trust region Z <= radius of eq. 22, Z measured
in the noise covariance C(phi) of the recording. The default radius is the shape dimension d, the mean Z
of the recorded offsets themselves (delta ~ N(0, C) has E[delta^T C^-1 delta] = d): the region the data
explore. (The paper's step threshold Z = 9.5 reaches beyond the data.) In coordinates x whitened by that
metric (Z = |x|^2) the model's gain is expanded to second order, g . x + x^T H x / 2 (H by central
differences of the exact gradient), and maximized over |x|^2 <= radius (the trust-region subproblem).

The model the headroom is evaluated on is second order where the headroom needs it. Eq. 12 is first order in
the offset from the cycle, and so was the cost: at the 9-link optimum its curvature along the ray to the
region's boundary was a third of the truth's (a bias of the model's form: it does not shrink with the data,
and the replicates cannot see it; benchmarks/RESULTS.md, ## Score calibration). (1) A cost hypothesis, a
known function of the shape, is expanded to second order about the cycle (ModelField ``cost_order=2``), and so
is the measured cost, whose metric LocalModel fits in shape coordinates (metric.ShapeMetricRegression, M(r) a
polynomial in r, evaluated exactly at every shape: at the 9-link optimum the per-phase eq. 24 metric's dM was
noise, 100 % off the truth, and its headroom 2-3 points above the true one; RESULTS.md, ## Score calibration);
(2) after the first search, the connection's second derivative along the best gait's shape change w(phi) is
estimated from the recording (gaitlab.curvature: the connection regression again, with the families a^2 r_dot,
a the offset's coordinate along w in units of the noise's spread), and the headroom, its interval and the
next gait are found again on that model (``CurvedField``); where that search's best gait leaves w's span, the
fit and search are repeated in the span of both directions (with their cross family; ``CURVATURE_DIRECTIONS``:
at the 9-link optimum, 120 cycles, the search on one direction moves to another whose curvature the model
lacks; with the true second derivative in the two directions the headroom was within 0.13 point of the truth,
RESULTS.md), and kept where it lowers the headroom (at 30 cycles the wider fit's noise raised it instead).
Not done: the second derivative across the rest of the region; its own sampling noise in the interval; (2)
under the measurement-noise correction or a body lag (the connection there is fitted to other data).

Sampling noise comes from replicates over whole cycles (a moving-block bootstrap: ``_replicates``): the
model's own re-weighted replicates where it has them, else refits of the cycle, connection and (measured)
metric with the original fit's settings. A maximum over a neighbourhood is biased upward under noise (the
noise alone raises it): with gradient noise e of covariance S (whitened), E|g + e|^2 = |g|^2 + tr S. The
headroom h (the model's best gain by the optimizer's rule) is corrected by the replicates' excess of the
quadratic model's maximum q about the debiased gradient g~ (g shrunk to |g~|^2 = |g|^2 - tr S, S the
replicates' covariance: ``debiased_gradient``): h_c = h - (mean_b q(g~ + g_b - g, H_b) - q(g~, H)), H_b
the Hessian with replicate b's curvature along the maximizer. About g itself the excess falls short where
the noise is comparable to the gradient: on the boundary q = sqrt(R)|g|, the bias sqrt(R)(sqrt(|g|^2 +
tr S) - |g|) against an excess sqrt(R)(sqrt(|g|^2 + 2 tr S) - sqrt(|g|^2 + tr S)) about g (0.41 of it at
g = 0); about g~ the two agree, and for an interior maximum (quadratic in g) the excess is -tr(H^-1 S) / 2
about any centre. The interval is h_c -+ z sd_b(q_b), cut at 0. It covers sampling noise, not the model's
own bias (what is left of it after the second-order terms above: benchmarks/RESULTS.md).
Verdicts: "near-optimal" when the whole interval is below ``margin``, "not-optimal" when the whole interval
is above it and the gradient is beyond its noise (the replicates' test, p < 1 - level), else "inconclusive"
with the reason; a next gait is proposed only for a gain beyond the noise (the interval above 0 and the test
passed). The test's covariance is scaled by the AR(1) inflation of the gradient's own per-cycle influences
(``gradient_correlation``; refits: of the shape offsets, ``cycle_correlation``). The test guards the maximum's
anisotropy: under tracking noise the replicates' spread lies in a few
directions, and a gradient along them can exceed the interval's Euclidean debiasing by chance (3-link
optimum, 30 cycles, 0.03 rad: 2 of 10 seeds 'not-optimal' at p = 0.85 and 0.98, their steps losing 0.8 and
2.1 %). Error rates are measured in
benchmarks/bench_score_calibration.py.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from gaitlab import efficiency as eff
from gaitlab.constants import NOISE_FREE_SAMPLES, TWO_PI
from gaitlab.curvature import CurvedField, fit_directional_curvature
from gaitlab.defaults import DEFAULTS
from gaitlab.errors import InputError
from gaitlab.gaits import Fourier, cycle_parameterization
from gaitlab.metric import ShapeMetricRegression
from gaitlab.model import COMPONENTS, LocalModel, trial_phase_rate
from gaitlab.optimize import _as_table
from gaitlab.power import describe_negative_work, drawn_power
from gaitlab.steps import trust_region_ascent

MARGIN = 0.02  # default relative efficiency gain that counts as worth changing the gait for
MIN_CYCLES = 10  # fewer whole cycles than this: inconclusive (the bootstrap has too few blocks)
COST_TOLERANCE = 0.10  # measured cost: the fitted metric's cost of the recorded cycles may differ this much
HESSIAN_STEP = 1.0  # central-difference step of the headroom's Hessian, in whitened units (Z = 1)
CURVATURE_DIRECTIONS = 2  # most best-gait directions the connection's second derivative is fitted in (RESULTS.md)
SPAN_TOLERANCE = 0.1  # a best gait this close (relative) to the fitted directions' span ends the iteration
VERDICT_KINDS = ("near-optimal", "not-optimal", "inconclusive")
NAMED_DIRECTIONS = ("amplitude", "wavenumber")
CORRELATION_UNITS = 120  # delete-one replicates of the gradient test's correlation, at most (gradient_correlation)


# ------------------------------------------------------------------------------------------ the report
@dataclass(frozen=True)
class DirectionalScore:
    """Gradient, headroom and verdict restricted to named directions of gait space (``names``): a gait
    p + sum_i a_i v_i with ``vectors`` v_i (params of the report's parameterization per unit a_i)."""

    names: list
    vectors: list
    represented: list  # share of each named tangent the cycle's parameterization represents
    gradient: list  # d gamma / d a_i
    headroom: float
    headroom_raw: float
    headroom_ci: list
    verdict_kind: str
    verdict_reason: str
    verdict: str

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class ScoreReport(Mapping):
    """The score of a recorded gait (``score_gait``). Read as a mapping (``report["verdict"]``) or as
    ``to_dict()`` (JSON-ready: lists, floats, strings, None)."""

    direction: str
    cost: Any
    cycles: int
    block: int
    level: float
    bootstrap: int
    refits: int
    efficiency: float
    efficiency_ci: list
    efficiency_source: str
    negative_work: str
    efficiency_measured_power: float | None
    efficiency_measured_power_ci: list | None
    model_efficiency: float
    model_efficiency_ci: list
    cost_check: dict | None
    model_error: dict
    parameterization: dict
    params: list
    gradient: list
    gradient_norm: float
    gradient_bootstrap_std: list
    phi: list
    field: list
    cycle_correlation: float
    variance_inflation: float
    t2: float
    p_value: float
    stationary: bool
    margin: float
    headroom: float
    headroom_raw: float
    headroom_ci: list
    verdict_kind: str
    verdict_reason: str
    verdict: str
    step_proposed: bool
    step: float
    alpha: float
    Z: float
    threshold: float
    next_params: list | None
    next_efficiency: float
    directions: DirectionalScore | None
    warnings: list
    body_lag: dict | None = None  # the model's body lag (gaitlab.lag.LagEstimate.to_dict)

    def to_dict(self) -> dict:
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["directions"] = None if self.directions is None else self.directions.to_dict()
        return out

    def __getitem__(self, key: str) -> Any:
        if key not in self._keys():
            raise KeyError(key)
        return self.directions.to_dict() if key == "directions" and self.directions else getattr(self, key)

    def __iter__(self) -> Iterator[str]:
        return iter(self._keys())

    def __len__(self) -> int:
        return len(self._keys())

    @classmethod
    def _keys(cls) -> tuple:
        return tuple(f.name for f in fields(cls))


# ----------------------------------------------------------------------------------- cycle and replicates
@dataclass(frozen=True)
class _Refit:
    """The parts of a LocalModel the efficiency evaluation reads, refitted on a bootstrap replicate."""

    cycle_: Any
    connection_: Any
    cost_: Any
    phase_rate_: float

    def coefficients(self, phi: NDArray) -> Any:
        return self.connection_.coefficients(phi)


def _cycle_labels(table: Any, phase: NDArray) -> NDArray:
    """One integer label per row: (trial, whole cycles of estimated phase)."""
    trial = table.trial_labels()
    count = np.floor(phase / TWO_PI).astype(np.int64)
    count -= count.min()
    return trial.astype(np.int64) * (count.max() + 1) + count


class _Bootstrap:
    """Refits of the cycle, connection and (measured) metric on cycles resampled with replacement."""

    def __init__(self, model: Any, table: Any):
        from gaitlab.connection import ConnectionRegression
        from gaitlab.cycle import LimitCycle
        from gaitlab.metric import MetricRegression, PowerLawCost

        self.model = model
        self.phase = np.asarray(model.phase_, dtype=float)
        self.r, self.r_dot = table.shapes(), table.shape_velocities()
        self.xi = table.body_velocities()
        self.power: NDArray | None = None  # the recorded power, kept when the metric is measured
        self.rate = trial_phase_rate(table, self.phase)  # the pace LocalModel fits its cycle with
        labels = _cycle_labels(table, self.phase)
        order = np.argsort(labels, kind="stable")
        uniq, starts = np.unique(labels[order], return_index=True)
        self.rows = np.split(order, starts[1:])
        trial = table.trial_labels()
        self.trial_of_cycle = np.array([trial[rows[0]] for rows in self.rows])
        self.n_cycles = uniq.size
        self.block = block_length(self.n_cycles)
        con = model.connection_
        self._cycle = lambda: LimitCycle(order=int(model.cycle_.order_))
        self._connection = lambda: ConnectionRegression(
            phase_bins=int(con.phase_bins_.size),
            window=con.window_,
            smoothing_order=int(con.smoothing_order_),
            ridge=con.ridge_,
            diagnostics=False,
        )
        if model.metric_ is not None:
            met = model.metric_
            power = drawn_power(table.power(), model.negative_work, table.sample_durations())
            k = float(getattr(model.cost_, "exponent", 2.0))
            power = np.sign(power) * np.abs(power) ** (2.0 / k)  # the refits regress what the model's metric did
            self.power = power
            self._metric = lambda cyc, rows: PowerLawCost(
                MetricRegression(
                    phase_bins=int(met.phase_bins_.size),
                    window=met.window_,
                    smoothing_order=int(met.smoothing_order_),
                    ridge=met.ridge_,
                    diagnostics=False,
                ).fit(self.phase[rows], self.r[rows], self.r_dot[rows], power[rows], cyc),
                k,
            )
        else:
            self._metric = lambda cyc, rows: model.cost_

    def blocks(self, rng: np.random.Generator) -> NDArray:
        """Cycle indices of a moving-block bootstrap replicate (blocks of ``block`` consecutive cycles, so
        the noise's correlation from cycle to cycle is kept)."""
        return block_indices(rng, self.n_cycles, self.block)

    def replicate(self, rng: np.random.Generator) -> _Refit:
        import warnings

        pick = self.blocks(rng)
        rows = np.concatenate([self.rows[i] for i in pick])
        ph = self.phase[rows]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a replicate's fit warnings repeat the original fit's
            cyc = self._cycle().fit(ph, self.r[rows], self.r_dot[rows], self.rate[rows])
            con = self._connection().fit(ph, self.r[rows], self.r_dot[rows], self.xi[rows], cyc)
            cost = self._metric(cyc, rows)
        return _Refit(cyc, con, cost, float(cyc.phase_rate_))


def cheap_replicates(model: Any) -> bool:
    """Whether the fitted model makes bootstrap replicates without refitting (LocalModel.replicates over
    per-cycle sufficient statistics; see LocalModel.replicates and the gaitlab.connection module docstring)."""
    return hasattr(model, "replicates") and hasattr(model, "n_units_")


def _replicates(model: Any, boot: _Bootstrap, count: int, rng: np.random.Generator) -> list:
    """``count`` moving-block bootstrap replicates of the fitted model over whole cycles, the one place that
    makes them: the model's own re-weighted replicates (the same gait's cycle, regressions re-weighted by
    each cycle's bootstrap count) when it offers them, else refits of cycle, connection and metric."""
    if cheap_replicates(model):
        picks = block_indices(rng, int(model.n_units_), boot.block, count)
        weights = np.stack([np.bincount(pick, minlength=int(model.n_units_)) for pick in picks]).astype(float)
        return list(model.replicates(weights))
    return [boot.replicate(rng) for _ in range(count)]


def block_length(n_cycles: int) -> int:
    """Moving-block length n^(1/3) (rounded up), the usual rate for a block bootstrap of a mean."""
    return max(1, int(np.ceil(n_cycles ** (1.0 / 3.0))))


def block_indices(rng: np.random.Generator, n: int, block: int, size: Any = None) -> NDArray:
    """Moving-block bootstrap indices into 0..n-1: ceil(n / block) blocks of consecutive items with uniform
    random starts, cut to n; ``size`` adds leading replicate axes."""
    lead = () if size is None else tuple(np.atleast_1d(size))
    count = -(-n // block)
    starts = rng.integers(0, n - block + 1, lead + (count,))
    return (starts[..., :, None] + np.arange(block)).reshape(lead + (count * block,))[..., :n]


def cycle_correlation(boot: _Bootstrap, cycle: Any) -> tuple[float, float]:
    """Lag-one correlation rho of the per-cycle mean offsets from the fitted cycle (consecutive cycles of a
    trial) and the variance inflation (1 + rho) / (1 - rho) / f_block of an AR(1) series' mean that a
    moving-block bootstrap of block b (which keeps f_block = 1 + 2 sum_{k<b} (1 - k/b) rho^k) misses."""
    means = np.stack([(boot.r[rows] - cycle.shape(boot.phase[rows])).mean(0) for rows in boot.rows])
    means = means - means.mean(0)
    same = np.diff(boot.trial_of_cycle) == 0
    num = np.sum(means[:-1][same] * means[1:][same])
    den = np.sum(means**2)
    return _ar1_inflation(num / den if den > 0 else 0.0, boot.block)


def _ar1_inflation(rho: float, block: int) -> tuple[float, float]:
    """rho clipped to [0, 0.95] and the AR(1) inflation (1 + rho) / (1 - rho) / f_block (cycle_correlation)."""
    rho = float(np.clip(rho, 0.0, 0.95))
    k = np.arange(1, block)
    f_block = 1.0 + 2.0 * np.sum((1.0 - k / block) * rho**k)
    return rho, float(max(1.0, (1.0 + rho) / (1.0 - rho) / f_block))


def gradient_correlation(
    model: Any, table: Any, shared: dict, cost_order: int, evaluate: Any, grads: NDArray, block: int
) -> tuple[float, float]:
    """Lag-one correlation of the gradient's per-cycle influences (consecutive cycles of a trial, in the
    metric of the replicates' covariance ``grads`` (B, n)) and its AR(1) inflation (``_ar1_inflation``): the
    correlation a moving-block bootstrap of the gradient misses is the gradient's own, not the shape offsets'
    (cycle_correlation). The influences are the delete-one replicates (weight 0 on cycle u) of a model with
    cheap replicates (beyond CORRELATION_UNITS cycles, of pairs of consecutive cycles spread over the
    recording); ``evaluate(field, p)`` gives (efficiencies, gradients). Measured under tracking noise
    (3 links, 0.03 rad, 30 and 120 cycles, 28 seeds): -0.34 to 0.00, where the offsets' rho is 0.6-0.8 (an
    inflation of 1.6-4.3 that made the gradient test conservative: p 0.6-1.0 at the optimum; RESULTS.md)."""
    U = int(model.n_units_)
    first = np.arange(U - 1)
    if U > CORRELATION_UNITS:  # pairs of consecutive cycles spread over the recording
        first = np.unique(np.linspace(0, U - 2, CORRELATION_UNITS // 2).round().astype(np.int64))
    units = np.unique(np.concatenate([first, first + 1]))
    weights = np.ones((units.size, U))
    weights[np.arange(units.size), units] = 0.0
    _, left_out = _over_replicates(_replicate_fields(model, model.replicates(weights), shared, cost_order), evaluate)
    trial = np.zeros(U, dtype=np.int64)
    trial[np.asarray(model.cycle_units_)] = table.trial_labels()
    first = first[trial[first] == trial[first + 1]]
    centred = grads - grads.mean(0)
    vals, vecs = np.linalg.eigh(centred.T @ centred / max(len(grads) - 1, 1))
    keep = vals > 1e-12 * max(vals.max(), 1e-300)
    z = (left_out - left_out.mean(0)) @ (vecs[:, keep] / np.sqrt(vals[keep]))
    at = np.searchsorted(units, first)
    den = float(np.mean(np.sum(z**2, 1)))
    num = float(np.mean(np.sum(z[at] * z[at + 1], 1))) if first.size else 0.0
    return _ar1_inflation(num / den if den > 0 else 0.0, block)


def _significance(
    gradient: NDArray, replicates: NDArray, inflation: float = 1.0, shrink: float = 0.2
) -> tuple[float, float]:
    """Bootstrap test of 'true gradient = 0': T^2 = g^T S^-1 g with S the replicates' covariance shrunk
    toward its diagonal and scaled by ``inflation``; p = share of centred replicate statistics
    (g_b - g)^T S^-1 (g_b - g) (under the same scaling) >= T^2, at the resolution 1 / (replicates + 1)."""
    centred = replicates - gradient
    S = centred.T @ centred / max(len(replicates) - 1, 1)
    S = (1.0 - shrink) * S + shrink * np.diag(np.diag(S))
    gradient = gradient / np.sqrt(inflation)
    vals, vecs = np.linalg.eigh(S)
    keep = vals > 1e-12 * max(vals.max(), 1e-300)
    W = vecs[:, keep] / np.sqrt(vals[keep])
    t2 = float(np.sum((gradient @ W) ** 2))
    t2_b = np.sum((centred @ W) ** 2, axis=1)
    return t2, float((1 + np.sum(t2_b >= t2)) / (1 + len(t2_b)))


# ------------------------------------------------------------------------------ the trusted neighbourhood
class Subspace:
    """A gait parameterization restricted to p = base + basis @ x (a Parameterization itself, n_params =
    basis columns). ``c_inv`` (K, d, d) is the eq. 22 metric's C^-1 at phi_k = 2 pi k / K; with ``basis``
    whitened by it, Z(x) = |x|^2."""

    def __init__(self, parameterization: Any, base: NDArray, basis: NDArray, c_inv: NDArray):
        self.parent = parameterization
        self.base = np.asarray(base, dtype=float)
        self.basis = np.asarray(basis, dtype=float)
        self.c_inv = np.asarray(c_inv, dtype=float)
        self.dim = parameterization.dim
        self.n_params = self.basis.shape[1]
        self._fixed: dict = {}

    def params(self, x: Any) -> NDArray:
        """Parent parameters of x (..., n_params)."""
        return self.base + np.asarray(x, dtype=float) @ self.basis.T

    def shapes(self, x: Any, phi: Any) -> NDArray:
        return self.parent.shapes(self.params(x), phi)

    def jacobian(self, x: Any, phi: Any) -> NDArray:
        """d r / d x (..., K, dim, n_params); for a Fourier parent (whose Jacobian is independent of p) one
        (K, dim, n_params) product per phase grid, broadcast over the leading axes of x (a read-only view)."""
        params = self.params(x)
        if not isinstance(self.parent, Fourier):
            return self.parent.jacobian(params, phi) @ self.basis
        phi = np.asarray(phi, dtype=float)
        key = phi.tobytes()
        if key not in self._fixed:
            self._fixed = {key: self.parent.jacobian(self.base, phi) @ self.basis}  # the latest grid only
        fixed = self._fixed[key]
        return np.broadcast_to(fixed, params.shape[:-1] + fixed.shape)


def _z_metric(parameterization: Any, p0: NDArray, covariance: Any, samples: int) -> tuple[NDArray, NDArray]:
    """Q with Z(p0 + dp) = dp^T Q dp (eq. 22; exact for a parameterization linear in p, as Fourier is) and
    C^-1 at phi_k = 2 pi k / samples."""
    phi = np.linspace(0.0, TWO_PI, samples, endpoint=False)
    c_inv = np.linalg.inv(np.asarray(covariance(phi), dtype=float))
    J = parameterization.jacobian(p0, phi)  # (K, d, n)
    return np.einsum("kin,kij,kjm->nm", J, c_inv, J, optimize=True) / samples, c_inv  # pairwise: 10 -> 0.3 ms


def trusted_subspace(
    parameterization: Any,
    p0: NDArray,
    covariance: Any,
    vectors: NDArray | None = None,
    samples: int = NOISE_FREE_SAMPLES,
) -> Subspace:
    """The gait space about p0 (or its span of ``vectors`` (n, m)) in coordinates whitened by the eq. 22
    metric of ``covariance`` (phi -> C(phi)), so the trusted neighbourhood Z <= threshold is the ball
    |x|^2 <= threshold. Directions that do not change the shape are dropped."""
    Q, c_inv = _z_metric(parameterization, p0, covariance, samples)
    V = np.eye(p0.size) if vectors is None else np.asarray(vectors, dtype=float)
    vals, vecs = np.linalg.eigh(V.T @ Q @ V)
    keep = vals > 1e-10 * max(vals.max(), 1e-300)
    return Subspace(parameterization, p0, V @ (vecs[:, keep] / np.sqrt(vals[keep])), c_inv)


def trust_region_gain(g: NDArray, H: NDArray, radius: float) -> tuple[NDArray, NDArray]:
    """max over |x|^2 <= radius of g . x + x^T H x / 2 (the trust-region subproblem), for g (..., k) and
    symmetric H (..., k, k): (values (...), maximizers (..., k)). Interior when H < 0 and |H^-1 g|^2 <=
    radius; else x = (mu I - H)^-1 g on the boundary, mu > max(0, max eig H) by bisection on
    |x(mu)|^2 = radius (in mu's distance from that bound)."""
    H = np.asarray(H, dtype=float)
    lam, U = np.linalg.eigh(0.5 * (H + np.swapaxes(H, -1, -2)))
    g = np.asarray(g, dtype=float)
    lead = np.broadcast_shapes(g.shape[:-1], lam.shape[:-1])
    lam, U = np.broadcast_to(lam, lead + lam.shape[-1:]), np.broadcast_to(U, lead + U.shape[-2:])
    gu = np.einsum("...i,...ij->...j", np.broadcast_to(g, lead + g.shape[-1:]), U)
    # mu = max(0, max eig H) + delta; the gaps mu - lam_i = gap_i + delta are formed without cancellation (a
    # curvature of 3.7e39 once left mu - lam below its rounding and the bracket unable to grow), and
    # delta = |g| / sqrt(radius) already gives |x|^2 <= radius: the bracket [0, that] needs no growing
    gap = np.maximum(lam.max(-1), 0.0)[..., None] - lam
    size = lambda delta: np.sum((gu / np.maximum(gap + delta[..., None], 1e-300)) ** 2, -1)  # noqa: E731
    lo = np.zeros(lead)
    hi = np.linalg.norm(gu, axis=-1) / np.sqrt(radius) + 1e-300
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        big = size(mid) > radius
        lo, hi = np.where(big, mid, lo), np.where(big, hi, mid)
    xu = gu / np.maximum(gap + hi[..., None], 1e-300)
    with np.errstate(divide="ignore", invalid="ignore"):
        inner = -gu / lam
    fits = (lam.max(-1) < 0) & (np.sum(inner**2, -1) <= radius)  # interior solution where it fits
    xu = np.where(fits[..., None], inner, xu)
    values = np.sum(gu * xu, -1) + 0.5 * np.sum(lam * xu**2, -1)
    return np.maximum(values, 0.0), np.einsum("...j,...ij->...i", xu, U)


def _hessian(field: Any, space: Subspace, direction: str, samples: int, step: float = HESSIAN_STEP) -> NDArray:
    """d^2 gamma / dx^2 at x = 0 by central differences of the exact gradient (step in whitened units)."""
    k = space.n_params
    steps = step * np.eye(k)
    gradients = eff.efficiencies_and_gradients(field, space, np.concatenate([steps, -steps]), direction, samples)[1]
    H = (gradients[:k] - gradients[k:]).T / (2 * step)  # column i: the gradient's change along e_i
    return 0.5 * (H + H.T)


def best_gait_in_region(
    field: Any,
    space: Subspace,
    radius: float,
    direction: str = "x",
    samples: int = NOISE_FREE_SAMPLES,
    start: NDArray | None = None,
    iterations: int = 20,
    extra: NDArray | None = None,
    gradient: NDArray | None = None,
) -> tuple[NDArray, float, float]:
    """The optimizer's trust-region rule inside |x|^2 <= radius: the current gait, a line search along
    ``start`` (e.g. the quadratic model's maximizer) and along the gradient to the boundary, ranked by the
    field's efficiency, then L-BFGS-B ascent on the exact gradient inside the region
    (optimize.trust_region_ascent). Returns (x, efficiency there, efficiency at x = 0); never worse than
    x = 0. ``gradient``: the field's gradient at x = 0 when the caller has it."""
    k = space.n_params
    g = (
        gradient
        if gradient is not None
        else eff.efficiency_and_gradient(field, space, np.zeros(k), direction, samples).gradient
    )
    rays = [g * np.sqrt(radius) / max(np.linalg.norm(g), 1e-300)]
    for ray in (start, extra):
        if ray is not None and np.linalg.norm(ray) > 0:
            rays.append(np.asarray(ray, dtype=float))
    fractions = 2.0 ** -np.arange(6)[::-1]
    candidates = np.concatenate([np.zeros((1, k))] + [fractions[:, None] * ray for ray in rays])
    values = eff.efficiency(field, space, candidates, direction, samples)
    best = int(np.argmax(values))
    x, value = candidates[best], float(values[best])
    if iterations > 0:
        phi = np.linspace(0.0, TWO_PI, samples, endpoint=False)
        ascent = trust_region_ascent(
            field, space, np.zeros(k), space.c_inv, phi, radius, x, direction, samples, iterations
        )
        ascent_value = float(eff.efficiency(field, space, ascent, direction, samples))
        if ascent_value > value:
            x, value = ascent, ascent_value
    return x, value, float(values[0])


def headroom_of(
    model_or_swimmer: Any,
    space: Subspace,
    radius: float,
    direction: str = "x",
    samples: int = NOISE_FREE_SAMPLES,
    iterations: int = 50,
) -> float:
    """Best relative efficiency gain inside |x|^2 <= radius for a fitted model (phase offset 0) or the true
    Swimmer: the same rule the score's headroom uses (the truth for the calibration study)."""
    field = eff._field(model_or_swimmer, 0.0, space, np.zeros(space.n_params))
    _, value, base = best_gait_in_region(field, space, radius, direction, samples, iterations=iterations)
    return (value - base) / abs(base)


# ------------------------------------------------------------------------------------ named directions
def direction_vectors(
    parameterization: Any, p0: NDArray, cycle: Any, directions: Sequence[Any], samples: int = NOISE_FREE_SAMPLES
) -> tuple[list[str], NDArray, NDArray]:
    """Named directions of gait space as parameter vectors (n, m) of ``parameterization`` at p0 (the
    cycle's own parameters), by least squares of each shape-space tangent dr(phi) on the parameterization's
    Jacobian; also the share of each tangent's mean square the parameterization represents.

    A direction is "amplitude" (dr = theta(phi) - mean theta: the oscillation scaled about its mean, per
    unit relative change; a serpenoid's d/d log A), "wavenumber" (dr_j = -(2 pi j / d) theta_j'(phi): joint
    j's phase lag 2 pi w j / d grown per unit of w; a serpenoid's d/d waves exactly), a callable phi ->
    dr (K, d), an array (K, d) of dr at phi_k = 2 pi k / K, or an array (n_params,) of parameters.
    """
    phi = np.linspace(0.0, TWO_PI, samples, endpoint=False)
    J = parameterization.jacobian(p0, phi).reshape(samples * parameterization.dim, -1)
    theta = np.asarray(cycle.shape(phi), dtype=float)
    names, vectors, represented = [], [], []
    for k, item in enumerate(directions):
        if isinstance(item, str):
            key = item.strip().lower().replace("_", "").replace("-", "")
            if key == "amplitude":
                tangent = theta - theta.mean(0)
            elif key == "wavenumber":
                d = theta.shape[1]
                tangent = -(TWO_PI * np.arange(d) / d) * np.asarray(cycle.derivative(phi), dtype=float)
            else:
                raise InputError(
                    f"direction {item!r} is not a named direction; use one of {NAMED_DIRECTIONS}, "
                    "a callable phi -> dr (K, d) or an array"
                )
            name = key
        elif callable(item):
            tangent, name = np.asarray(item(phi), dtype=float), getattr(item, "__name__", f"direction {k}")
        else:
            arr, name = np.asarray(item, dtype=float), f"direction {k}"
            if arr.shape == (parameterization.n_params,):
                vectors.append(arr)
                names.append(name)
                represented.append(1.0)
                continue
            if arr.ndim != 2 or arr.shape[1] != parameterization.dim:
                raise InputError(
                    f"direction {k}: an array must have shape ({parameterization.n_params},) "
                    f"(parameters) or (K, {parameterization.dim}) (shape change at phi_k = 2 pi k / K); "
                    f"got {arr.shape}"
                )
            grid = np.linspace(0.0, TWO_PI, arr.shape[0], endpoint=False)
            tangent = np.stack([np.interp(phi, grid, arr[:, j], period=TWO_PI) for j in range(arr.shape[1])], -1)
        if tangent.shape != (samples, parameterization.dim) or not np.all(np.isfinite(tangent)):
            raise InputError(
                f"direction {name!r} must give finite shape changes of shape "
                f"({samples}, {parameterization.dim}); got {tangent.shape}"
            )
        total = float(np.sum(tangent**2))
        if total <= 0:
            raise InputError(f"direction {name!r} does not change the gait (zero tangent)")
        v, *_ = np.linalg.lstsq(J, tangent.ravel(), rcond=None)
        fitted = J @ v
        names.append(name)
        vectors.append(v)
        represented.append(float(np.sum(fitted * tangent.ravel()) / total))
    if not vectors:
        raise InputError("directions must name at least one direction")
    return names, np.stack(vectors, axis=1), np.array(represented)


# ------------------------------------------------------------------------------------------ efficiencies
def _without_power(table: Any) -> Any:
    """The table without its power column (to measure its cost under a named hypothesis)."""
    from gaitlab.table import TrajectoryTable

    return TrajectoryTable._trusted(table.data.drop(columns=["power"]), dict(table.metadata))


def _recorded_efficiency(measured: Any, rng: np.random.Generator, bootstrap: int, tail: float) -> tuple[float, NDArray]:
    """A recording's efficiency with its moving-block bootstrap percentile interval over cycles, widened
    about the estimate by t_{m-1} / z for the m blocks it rests on."""
    n = measured.cost.size
    block = block_length(n)
    effs = measured.resample(block_indices(rng, n, block, bootstrap))
    value = measured.efficiency
    widen = stats.t.ppf(1.0 - tail, max(-(-n // block) - 1, 1)) / stats.norm.ppf(1.0 - tail)
    return value, value + widen * (np.quantile(effs, [tail, 1.0 - tail]) - value)


def _cost_check(
    model: Any, table: Any, boot: _Bootstrap, rng: np.random.Generator, bootstrap: int, tail: float
) -> dict:
    """Measured cost: the fitted metric's cost of the recorded cycles, sum sqrt(P_model) dt, against the
    recorded sum sqrt(P) dt (whole cycles), with a block-bootstrap interval of their ratio. Consistent unless
    the whole interval lies outside 1 -+ COST_TOLERANCE."""
    t = table.times()
    dt = np.gradient(t)
    predicted = np.sqrt(np.maximum(model.metric_.predict(boot.phase, boot.r, boot.r_dot), 0.0)) * dt
    assert boot.power is not None, "the cost check is of a measured metric, whose replicates keep the power"
    recorded = np.sqrt(np.maximum(boot.power, 0.0)) * dt
    per_pred = np.array([predicted[rows].sum() for rows in boot.rows])
    per_rec = np.array([recorded[rows].sum() for rows in boot.rows])
    ratio = float(per_pred.sum() / per_rec.sum())
    idx = block_indices(rng, per_pred.size, boot.block, bootstrap)
    ci = np.quantile(per_pred[idx].sum(-1) / per_rec[idx].sum(-1), [tail, 1.0 - tail])
    consistent = not (ci[0] > 1 + COST_TOLERANCE or ci[1] < 1 - COST_TOLERANCE)
    return {
        "predicted_over_recorded": ratio,
        "ci": [float(ci[0]), float(ci[1])],
        "tolerance": COST_TOLERANCE,
        "consistent": bool(consistent),
    }


def model_error(model: Any, table: Any) -> dict:
    """The connection's error in physical units beside its R^2 (deliverable of issue 13): per body-velocity
    component, RMS error held out (from the held-out R^2 and the component's spread) and in sample, per
    cycle (velocity x the cycle's period 2 pi / omega): body lengths per cycle for x, y (the table's length
    unit; the swimmer's body length is 1), rad per cycle for theta. A negative R^2 gets a plain note."""
    con = model.connection_
    xi = table.body_velocities()
    period = TWO_PI / float(model.phase_rate_)
    spread = xi.std(axis=0)
    r2 = np.asarray(con.fit_.heldout_r2, dtype=float) if con.fit_.heldout_r2 is not None else np.full(3, np.nan)
    insample = np.sqrt(np.mean(np.asarray(con.residuals_) ** 2, axis=0))
    out: dict = {"period": period, "notes": []}
    for k, name in enumerate(COMPONENTS):
        unit = "rad per cycle" if name == "theta" else "body lengths per cycle"
        heldout = float(np.sqrt(max(1.0 - r2[k], 0.0)) * spread[k] * period)
        out[name] = {
            "r2_heldout": float(r2[k]),
            "rms_heldout": heldout,
            "rms_insample": float(insample[k] * period),
            "spread": float(spread[k] * period),
            "unit": unit,
        }
        if r2[k] < 0:
            out["notes"].append(
                f"{name}: R^2 = {r2[k]:.2g} is negative because the {name} body velocity barely varies (spread "
                f"{spread[k] * period:.3g} {unit}); its RMS error {heldout:.3g} {unit} is the meaningful figure"
            )
    return out


# ------------------------------------------------------------------------------------------ the verdict
@dataclass(frozen=True)
class _Headroom:
    raw: float
    value: float
    ci: tuple[float, float]
    x: NDArray  # the best gait's coordinates in the space
    best_efficiency: float


def _curvature(field: Any, space: Subspace, u: NDArray, step: float, direction: str, samples: int) -> NDArray:
    """Secant curvature of gamma along the unit vector u: (gamma(s u) - 2 gamma(0) + gamma(-s u)) / s^2
    (one per model of a batched field, eff.ReplicateFields)."""
    e = eff.efficiency(field, space, np.array([-step * u, 0 * u, step * u]), direction, samples)
    return (e[..., 0] - 2 * e[..., 1] + e[..., 2]) / step**2


def _replicate_fields(model: Any, replicas: list, shared: dict, cost_order: int, chunk: int = 100) -> list:
    """Motion fields of the replicates, in order: ReplicateFields of up to ``chunk`` replicates each when they
    are the model's own re-weighted replicates (one cycle: evaluated together), else one ModelField per
    refit (its own cycle); ``shared`` is the model's cost cache (the replicates that keep its cost)."""
    if eff.ReplicateFields.stackable(replicas) and all(r.cycle_ is model.cycle_ for r in replicas):
        cache = shared if all(r.cost_ is model.cost_ for r in replicas) else None
        return [
            eff.ReplicateFields(replicas[i : i + chunk], 0.0, cache, cost_order) for i in range(0, len(replicas), chunk)
        ]
    return [
        eff.ModelField(r, 0.0, shared if r.cycle_ is model.cycle_ and r.cost_ is model.cost_ else None, cost_order)
        for r in replicas
    ]


def _over_replicates(fields_b: list, evaluate: Any) -> tuple:
    """``evaluate(field, p)`` for every replicate field (``_replicate_fields``) at its cycle's gait p,
    stacked along the replicates: a ReplicateFields gives its models' results at once."""
    parts = []
    for f in fields_b:
        cycle = (f.models[0] if isinstance(f, eff.ReplicateFields) else f.model).cycle_
        out = evaluate(f, cycle_parameterization(cycle.coefficients_)[1])
        out = out if isinstance(out, tuple) else (out,)
        parts.append(tuple(np.asarray(o) if isinstance(f, eff.ReplicateFields) else np.asarray(o)[None] for o in out))
    return tuple(np.concatenate(column) for column in zip(*parts, strict=True))


def _headroom(
    field: Any,
    space: Subspace,
    gamma: float,
    grads_x: NDArray,
    gammas: NDArray,
    fields_b: list,
    radius: float,
    direction: str,
    samples: int,
    z: float,
    iterations: int,
    curve: Any = None,
) -> _Headroom:
    """The headroom in ``space`` (module docstring): the model's best gain in |x|^2 <= radius (the
    optimizer's rule), corrected by the replicates' excess of the quadratic model's maximum, and its
    interval. ``grads_x`` (B, k), ``gammas`` (B,) are the replicates' gradients (whitened) and efficiencies;
    each replicate's quadratic model is the original's Hessian with its own secant curvature along the
    original maximizer (the direction that carries the headroom), so the curvature's noise is in the
    interval too. ``curve`` (directions X (k, n) -> a field, or None): the field with the connection's
    second derivative estimated in the span of the best gait's direction (gaitlab.curvature), with which
    the headroom is evaluated again (the first-order model's missing curvature; module docstring); while the
    best gait leaves the span of the directions fitted, up to CURVATURE_DIRECTIONS, again in the span of
    them and the new one, kept where it lowers the raw headroom (the missing curvature the directions add is
    concave about an optimum; a rise is the search finding the added families' sampling noise: RESULTS.md)."""
    hr = _headroom_of_field(
        field, field, space, gamma, grads_x, gammas, fields_b, radius, direction, samples, z, iterations
    )
    found: list = []  # the best gaits' directions the second derivative is fitted in
    while curve is not None and np.any(hr.x) and len(found) < CURVATURE_DIRECTIONS and not _in_span(hr.x, found):
        curved = curve(np.array(found + [hr.x]))
        if curved is None:
            return hr
        wider = _headroom_of_field(
            curved, field, space, gamma, grads_x, gammas, fields_b, radius, direction, samples, z, iterations, hr.x
        )
        if found and wider.raw > hr.raw:  # a direction more raised the headroom: its families' noise, not curvature
            return hr
        found.append(hr.x)
        hr = wider
    return hr


def _in_span(x: NDArray, directions: list, tolerance: float = SPAN_TOLERANCE) -> bool:
    """Whether x (k,) lies in the span of ``directions`` to ``tolerance`` of its length (its residual off
    their least-squares span)."""
    if not directions:
        return False
    X = np.array(directions).T
    residual = x - X @ np.linalg.lstsq(X, x, rcond=None)[0]
    return bool(np.linalg.norm(residual) <= tolerance * np.linalg.norm(x))


def _headroom_of_field(
    field: Any,
    first_order: Any,
    space: Subspace,
    gamma: float,
    grads_x: NDArray,
    gammas: NDArray,
    fields_b: list,
    radius: float,
    direction: str,
    samples: int,
    z: float,
    iterations: int,
    start: NDArray | None = None,
) -> _Headroom:
    """``_headroom`` under ``field``; the replicates' curvature noise about ``first_order`` (the field the
    replicates share the form of); ``start`` an extra ray for the search."""
    g = eff.efficiency_and_gradient(field, space, np.zeros(space.n_params), direction, samples).gradient
    H = _hessian(field, space, direction, samples)
    _, x_q = trust_region_gain(g, H, radius)
    u = x_q / max(np.linalg.norm(x_q), 1e-300) if np.linalg.norm(x_q) > 0 else np.eye(space.n_params)[0]
    step = 0.5 * np.sqrt(radius)
    kappa = float(_curvature(first_order, space, u, step, direction, samples))
    (kappa_b,) = _over_replicates(fields_b, lambda f, _: _curvature(f, space, u, step, direction, samples))
    H_b = H + (kappa_b - kappa)[:, None, None] * np.outer(u, u)
    q_tilde, q_b = noise_excess(g, H, grads_x, H_b, radius)
    q_b = q_b / np.abs(gammas)
    excess = float(np.mean(q_b)) - q_tilde / abs(gamma)
    x, best, base = best_gait_in_region(
        field, space, radius, direction, samples, start=x_q, iterations=iterations, extra=start, gradient=g
    )
    raw = max((best - base) / abs(base), 0.0)
    value = max(raw - excess, 0.0)
    spread = z * float(np.std(q_b, ddof=1))
    return _Headroom(raw, value, (max(value - spread, 0.0), value + spread), x, best)


def _curvature_stage(model: Any, boot: _Bootstrap, space: Subspace, field: Any) -> Any:
    """directions X (k, n) of ``space`` -> ``field`` with the connection's second derivative in their span
    (gaitlab.curvature), fitted on the recording; None where that regression does not apply (a connection
    fitted under the measurement-noise correction or to de-lagged data, or a field of refits) or its bins
    cannot hold it."""
    if not isinstance(field, eff.ModelField) or getattr(model, "shape_noise_", None) is not None:
        return None
    if getattr(getattr(model, "body_lag_", None), "cycles", 0.0):
        return None

    def curve(X: NDArray) -> Any:
        U = np.linalg.qr(np.asarray(X, dtype=float).T)[0]  # (n, k) orthonormal
        zero = np.zeros(space.n_params)

        def directions(phi: NDArray) -> NDArray:
            return np.asarray(space.jacobian(zero, phi)) @ U

        try:
            fit = fit_directional_curvature(model, boot.phase, boot.r, boot.r_dot, boot.xi, directions)
        except InputError:
            return None
        return CurvedField(field, fit)

    return curve


def noise_excess(g: NDArray, H: NDArray, replicates: NDArray, H_b: NDArray, radius: float) -> tuple[float, NDArray]:
    """The trust-region maxima (module docstring) of the quadratic model about the debiased gradient g~,
    q(g~, H), and of the replicates about it, q(g~ + g_b - g, H_b) (B,): mean_b of the latter minus the
    former is the noise's excess of the maximum (g (k,), replicates g_b (B, k), H (k, k), H_b (B, k, k))."""
    g_tilde = debiased_gradient(g, replicates)
    q_tilde, _ = trust_region_gain(g_tilde, H, radius)
    q_b, _ = trust_region_gain(g_tilde + (replicates - g), H_b, radius)
    return float(q_tilde), q_b


def debiased_gradient(g: NDArray, replicates: NDArray) -> NDArray:
    """The gradient g (k,) shrunk to the unbiased estimate of its squared length, |g|^2 - tr S (S the
    replicates' covariance (B, k), in the whitened coordinates where the trusted region is a ball):
    g sqrt(max(0, 1 - tr S / |g|^2)). Under noise e of covariance S, E|g + e|^2 = |g|^2 + tr S."""
    centred = replicates - replicates.mean(0)
    trace = float(np.sum(centred**2) / max(len(replicates) - 1, 1))
    size = float(g @ g)
    return g * np.sqrt(max(0.0, 1.0 - trace / size)) if size > 0 else g


def _verdict(headroom: _Headroom, margin: float, blockers: list[str], noise: str | None = None) -> tuple[str, str]:
    """The verdict kind and its reason; ``noise`` (the gradient test's words, when its p-value says the gradient
    is within its noise) keeps a headroom above the margin from reading 'not-optimal' (``score_gait``)."""
    lo, hi = headroom.ci
    if blockers:
        return "inconclusive", "; ".join(blockers)
    if hi < margin:
        return "near-optimal", f"the whole headroom interval [{lo:.3g}, {hi:.3g}] is below the margin {margin:.3g}"
    if lo > margin and noise is not None:
        return (
            "inconclusive",
            f"the headroom interval [{lo:.3g}, {hi:.3g}] is above the margin {margin:.3g}, but {noise}",
        )
    if lo > margin:
        return "not-optimal", f"the whole headroom interval [{lo:.3g}, {hi:.3g}] is above the margin {margin:.3g}"
    return "inconclusive", (
        f"interval too wide: the headroom interval [{lo:.3g}, {hi:.3g}] contains the margin "
        f"{margin:.3g}; record more cycles"
    )


def _words(kind: str, reason: str, headroom: _Headroom, what: str) -> str:
    lo, hi = headroom.ci
    figures = f"headroom {headroom.value:.2%} (95% interval {lo:.2%} to {hi:.2%})"
    if kind == "near-optimal":
        return (
            f"near-optimal{what}: no gait the model trusts is predicted to be more than the margin better; "
            f"{figures}; {reason}"
        )
    if kind == "not-optimal":
        return f"not optimal{what}: a gait the model trusts is predicted to be better; {figures}; {reason}"
    return f"inconclusive{what}: {reason}; {figures}"


def score_gait(
    table: Any,
    cost: Any = "measured",
    direction: str = "x",
    bootstrap: int = 200,
    seed: int = 0,
    record: Any = None,
    refits: int | None = None,
    level: float = 0.95,
    samples: int = NOISE_FREE_SAMPLES,
    model: Any = None,
    margin: float = MARGIN,
    radius: float | None = None,
    directions: Sequence[Any] | None = None,
    ascent_iterations: int = 20,
    negative_work: Any = "none",
    power_exponent: float | None = None,
    body_lag: float | str | None = DEFAULTS.body_lag,
) -> ScoreReport:
    """Score a recorded gait under a cost hypothesis (spec string or CostModel; "measured" fits the metric
    from the power column).

    Efficiency: ``efficiency`` is the recording's own, total net displacement along ``direction`` over total
    cost of its whole cycles under the named cost (the hypothesis applied to the shape velocities; the power
    column under "measured"), with a moving-block bootstrap interval ``efficiency_ci`` (``bootstrap``
    replicates). With a power column ``efficiency_measured_power`` is the power-based one.
    ``model_efficiency`` is the local model's efficiency of the fitted cycle (eq. 9) with
    ``model_efficiency_ci`` from ``refits`` replicates (default 200 when the model makes cheap re-weighted
    replicates, else 40 refits). Under "measured", ``cost_check`` compares the fitted
    metric's cost of the recorded cycles with the recorded cost. ``model_error``: the connection's RMS
    errors in body lengths (rad) per cycle beside its R^2.

    Gradient: ``parameterization``/``params`` (Fourier of the observed cycle, model phase), ``gradient``,
    ``field`` (the parameterization-free gradient (K, d) at ``phi``); ``t2``/``p_value`` its bootstrap
    significance, ``stationary`` = p >= 1 - level.

    Verdict (module docstring): ``headroom`` (bias-corrected), ``headroom_raw`` (the model's best gain in
    the trust region Z <= ``radius``, default the shape dimension; reported as ``threshold``),
    ``headroom_ci``, ``margin``, ``verdict_kind`` with
    ``verdict_reason``, and ``verdict`` in words. Next gait: the optimizer's trust-region rule; proposed
    (``step_proposed``) only when the headroom interval excludes 0, else ``next_params`` is None and
    ``next_efficiency`` the current model efficiency.
    ``directions`` (see ``direction_vectors``) adds the same analysis restricted to them (``directions``).
    ``model`` is an already fitted LocalModel of ``table``; ``power_exponent`` the measured cost's power degree
    k (None: fitted, gaitlab.exponent), ``body_lag`` its body lag (gaitlab.lag). With ``record`` a path, a
    Rerun recording.
    """
    table = _as_table(table)
    for name, value in (("bootstrap", bootstrap), ("refits", 10 if refits is None else refits)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 10:
            raise InputError(f"{name} must be an integer >= 10; got {value!r}")
    if not 0.5 < level < 1:
        raise InputError(f"level must be in (0.5, 1); got {level!r}")
    if not (isinstance(margin, (int, float)) and 0 < margin < 1):
        raise InputError(f"margin must be a relative gain in (0, 1); got {margin!r}")
    if radius is not None and not (isinstance(radius, (int, float)) and radius > 0):
        raise InputError(f"radius must be a positive Z (eq. 22); got {radius!r}")
    model = (
        LocalModel(cost=cost, negative_work=negative_work, power_exponent=power_exponent, body_lag=body_lag).fit(table)
        if model is None
        else model
    )
    if refits is None:
        refits = 200 if cheap_replicates(model) else 40
    region = float(table.dim if radius is None else radius)
    par, p = cycle_parameterization(model.cycle_.coefficients_)
    shared: dict = {}  # the cost along the cycle, shared by the replicates that keep cycle and cost
    named = model.metric_ is None  # a cost hypothesis
    # a known function of the shape (a hypothesis, or a measured M(r) in shape coordinates): second order
    of_shape = named or isinstance(model.metric_, ShapeMetricRegression)
    field = eff.ModelField(model, 0.0, shared, cost_order=2 if of_shape else 1)
    evaluation = eff.efficiency_and_gradient(field, par, p, direction, samples)
    rng = np.random.default_rng(seed)
    tail = 0.5 * (1.0 - level)
    z = float(stats.norm.ppf(1.0 - tail))

    boot = _Bootstrap(model, table)
    replicas = _replicates(model, boot, refits, rng)
    fields_b = _replicate_fields(model, replicas, shared, field.cost_order)  # their caches are reused by the headroom
    model_effs, grads = _over_replicates(
        fields_b, lambda f, p_b: eff.efficiencies_and_gradients(f, par, p_b, direction, samples)
    )
    model_ci = np.quantile(model_effs, [tail, 1.0 - tail])
    rho, inflation = cycle_correlation(boot, model.cycle_)
    if cheap_replicates(model) and getattr(model, "cycle_units_", None) is not None:
        inflation = gradient_correlation(
            model,
            table,
            shared,
            field.cost_order,
            lambda f, p_b: eff.efficiencies_and_gradients(f, par, p_b, direction, samples),
            grads,
            boot.block,
        )[1]
    t2, p_value = _significance(evaluation.gradient, grads, inflation)
    stationary = p_value >= 1.0 - level

    eff_power = eff_power_ci = None
    if table.has_pose and table.has_power:
        measured_power = eff.measured_cycles(table, model.phase_, direction, model.cost_, model.negative_work)
        if measured_power.cost.size >= 2:
            eff_power, eff_power_ci = _recorded_efficiency(measured_power, rng, bootstrap, tail)
    measured = None
    if table.has_pose:
        measured = eff.measured_cycles(
            _without_power(table) if named and table.has_power else table, model.phase_, direction, model.cost_
        )
    if measured is not None and measured.cost.size >= 2:
        recorded, recorded_ci = _recorded_efficiency(measured, rng, bootstrap, tail)
        source = "recording"
    else:
        recorded, recorded_ci, source = evaluation.efficiency, model_ci, "model"
    cost_check = None if named else _cost_check(model, table, boot, rng, bootstrap, tail)

    blockers = []
    if boot.n_cycles < MIN_CYCLES:
        blockers.append(f"too few cycles: {boot.n_cycles} whole cycles < {MIN_CYCLES}")
    if cost_check is not None and not cost_check["consistent"]:
        lo_c, hi_c = cost_check["ci"]
        blockers.append(
            f"model not trustworthy: the fitted metric's cost of the recorded cycles is "
            f"{cost_check['predicted_over_recorded']:.3g} x the recorded cost (interval {lo_c:.3g} to {hi_c:.3g}, "
            f"tolerance {COST_TOLERANCE:.0%})"
        )

    def analyse(vectors: NDArray | None) -> tuple[Subspace, _Headroom, str, str, bool]:
        space = trusted_subspace(par, p, model.covariance, vectors, samples)
        grads_x = grads @ space.basis
        # the gradient in this space against its replicates (the test of eq. 9's stationarity, restricted)
        p_space = (
            p_value if vectors is None else _significance(evaluation.gradient @ space.basis, grads_x, inflation)[1]
        )
        within = p_space >= 1.0 - level
        noise = f"the gradient is within its noise (p = {p_space:.3g} >= {1.0 - level:.3g})" if within else None
        hr = _headroom(
            field,
            space,
            evaluation.efficiency,
            grads_x,
            model_effs,
            fields_b,
            region,
            direction,
            samples,
            z,
            ascent_iterations,
            curve=_curvature_stage(model, boot, space, field),
        )
        kind, reason = _verdict(hr, margin, blockers, noise)
        return space, hr, kind, reason, within

    space, hr, kind, reason, within = analyse(None)
    proposed = hr.ci[0] > 0 and not within  # a gain beyond the noise: the headroom's interval and the gradient's test
    p_next = space.params(hr.x) if proposed else p
    next_eff = hr.best_efficiency if proposed else evaluation.efficiency
    verdict = _words(kind, reason, hr, "")
    if proposed:
        verdict += (
            f"; the proposed change within the trusted region (Z = {float(hr.x @ hr.x):.3g} <= {region:g}) "
            f"is predicted to raise the model's efficiency from {evaluation.efficiency:.4g} to {next_eff:.4g}"
        )
    else:
        verdict += "; no change is proposed: no gait in the trusted region is predicted to gain beyond the noise"

    restricted = None
    if directions is not None:
        names, vectors, represented = direction_vectors(par, p, model.cycle_, list(directions), samples)
        sub, hr_d, kind_d, reason_d, _ = analyse(vectors)
        restricted = DirectionalScore(
            names=names,
            vectors=vectors.T.tolist(),
            represented=represented.tolist(),
            gradient=(vectors.T @ evaluation.gradient).tolist(),
            headroom=hr_d.value,
            headroom_raw=hr_d.raw,
            headroom_ci=list(hr_d.ci),
            verdict_kind=kind_d,
            verdict_reason=reason_d,
            verdict=_words(kind_d, reason_d, hr_d, " along " + ", ".join(names)),
        )

    report = ScoreReport(
        direction=direction,
        cost=model.cost_.to_dict() if hasattr(model.cost_, "to_dict") else str(cost),
        cycles=int(boot.n_cycles),
        block=int(boot.block),
        level=level,
        bootstrap=int(bootstrap),
        refits=int(refits),
        efficiency=float(recorded),
        efficiency_ci=[float(recorded_ci[0]), float(recorded_ci[1])],
        efficiency_source=source,
        negative_work=describe_negative_work(model.negative_work),
        efficiency_measured_power=None if eff_power is None else float(eff_power),
        efficiency_measured_power_ci=None if eff_power_ci is None else [float(v) for v in eff_power_ci],
        model_efficiency=evaluation.efficiency,
        model_efficiency_ci=[float(model_ci[0]), float(model_ci[1])],
        cost_check=cost_check,
        model_error=model_error(model, table),
        parameterization=par.to_dict(),
        params=p.tolist(),
        gradient=evaluation.gradient.tolist(),
        gradient_norm=float(np.linalg.norm(evaluation.gradient)),
        gradient_bootstrap_std=np.std(grads, axis=0, ddof=1).tolist(),
        phi=evaluation.phi.tolist(),
        field=evaluation.field.tolist(),
        cycle_correlation=rho,
        variance_inflation=inflation,
        t2=t2,
        p_value=p_value,
        stationary=bool(stationary),
        margin=float(margin),
        headroom=hr.value,
        headroom_raw=hr.raw,
        headroom_ci=list(hr.ci),
        verdict_kind=kind,
        verdict_reason=reason,
        verdict=verdict,
        step_proposed=bool(proposed),
        step=float(np.linalg.norm(p_next - p)),
        alpha=float(np.linalg.norm(p_next - p) / max(float(np.linalg.norm(evaluation.gradient)), 1e-300)),
        Z=float(hr.x @ hr.x) if proposed else 0.0,
        threshold=region,
        next_params=p_next.tolist() if proposed else None,
        next_efficiency=float(next_eff),
        directions=restricted,
        warnings=list(getattr(model, "quality_", {}).get("warnings", [])),
        body_lag=getattr(model, "quality_", {}).get("body_lag"),
    )
    if record is not None:
        from gaitlab.recording import record_score

        record_score(report, table, path=record, model=model)
    return report
