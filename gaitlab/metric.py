"""Cost metric along a gait: per-phase regression of power (eq. 14, App. A eq. 23-25) and hypothesized costs.

Power P = r_dot^T M(r) r_dot is expanded about the cycle point theta_m with r_dot = theta_dot_m + delta_dot
(eq. 23) and regressed per phase bin on (eq. 24)

    [1, dd, dd (x^) dd, delta, delta (x) dd, delta (x) (dd (x^) dd)],    dd = delta_dot,

where (x^) keeps the upper-triangular products i <= j; the unknowns (eq. 25) number
1 + d + d(d+1)/2 + d + d^2 + d * d(d+1)/2 (405 for d = 8; the paper's count uses binom(d, 2)). M is read from
the third block and dM from the sixth; the other blocks (M theta_dot theta_dot, ...) stay free, as in
eq. 24. The regression shares the binned ridge engine of gaitlab.connection; with ~d^3/2 unknowns the
ridge strength chosen from held-out blocks matters.

Cost hypotheses are objects with `metric(r, phi) -> (..., d, d)`, `metric_derivative(r, phi) ->
(..., d, d, d)` (dM[..., i, j, k] = dM_ij / dr_k) and `to_dict()`.
"""

from __future__ import annotations

import json
import warnings
from abc import ABC, abstractmethod
from collections import namedtuple
from collections.abc import Mapping, Sequence
from dataclasses import replace
from functools import cache
from itertools import combinations_with_replacement
from pathlib import Path

import numpy as np

from gaitlab.connection import PhaseBinnedRegression, prediction_inputs
from gaitlab.errors import InputError

MetricCoefficients = namedtuple("MetricCoefficients", "M dM")


def _upper(d: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Upper-triangular index pairs (i <= j) and the multiplicity of M_ij in r^T M r (1 on, 2 off diagonal)."""
    i, j = np.triu_indices(d)
    return i, j, np.where(i == j, 1.0, 2.0)


def metric_features(delta: np.ndarray, delta_dot: np.ndarray) -> np.ndarray:
    """Design rows of eq. 24 (..., p); delta (x) y is flattened with delta's index outermost."""
    return _design_blocks(delta, delta_dot, head=True, dm=True)


def _design_blocks(delta: np.ndarray, delta_dot: np.ndarray, head: bool, dm: bool) -> np.ndarray:
    """The intercept and eq. 24's blocks before dM (``head``: dd, dd (x^) dd, delta, delta (x) dd) and/or
    its dM block delta (x) (dd (x^) dd), written into one array (no per-block temporaries)."""
    d = delta.shape[-1]
    i, j, _ = _upper(d)
    t = i.size
    lead = delta.shape[:-1]
    quad = delta_dot[..., i] * delta_dot[..., j]
    width = 1 + (d + t + d + d * d if head else 0) + (d * t if dm else 0)
    out = np.empty(lead + (width,))
    out[..., 0] = 1.0
    at = 1
    if head:
        for block in (delta_dot, quad, delta):
            out[..., at : at + block.shape[-1]] = block
            at += block.shape[-1]
        np.multiply(delta[..., :, None], delta_dot[..., None, :], out=out[..., at : at + d * d].reshape(lead + (d, d)))
        at += d * d
    if dm:
        np.multiply(delta[..., :, None], quad[..., None, :], out=out[..., at:].reshape(lead + (d, t)))
    return out


def metric_unknowns(d: int) -> int:
    """Number of unknowns per phase bin in eq. 24-25."""
    t = d * (d + 1) // 2
    return 1 + d + t + d + d * d + d * t


def _check_spd(M: np.ndarray, name: str) -> None:
    if not np.allclose(M, np.swapaxes(M, -1, -2), rtol=1e-8, atol=1e-10):
        raise InputError(f"{name}: metric matrix is not symmetric")
    if np.linalg.eigvalsh(M).min() <= 0:
        raise InputError(
            f"{name}: metric matrix is not positive definite (min eigenvalue {np.linalg.eigvalsh(M).min():.3g})"
        )


@cache
def _symmetrizer(d: int) -> np.ndarray:
    """S (t, d * d) with M.ravel() = u @ S for the upper triangle u (t,) of a symmetric M (M_ij, i <= j)."""
    i, j, _ = _upper(d)
    S = np.zeros((i.size, d * d))
    S[np.arange(i.size), i * d + j] = 1.0
    S[np.arange(i.size), j * d + i] = 1.0
    return S


@cache
def _unpacking(d: int) -> np.ndarray:
    """E (t, d * d) with M.ravel() = m @ E for eq. 24's coefficients m (t,) of dd (x^) dd: each M_ij = M_ji
    is its coefficient over its multiplicity in r^T M r (1 on, 2 off the diagonal; exact in binary)."""
    i, j, mult = _upper(d)
    E = np.zeros((i.size, d * d))
    E[np.arange(i.size), i * d + j] = 1.0 / mult
    E[np.arange(i.size), j * d + i] = 1.0 / mult
    return E


def metric_matrix(values: np.ndarray, d: int) -> np.ndarray:
    """M (..., d, d) alone from eq. 24's coefficients (..., p) (``metric_coefficients``' M)."""
    t = d * (d + 1) // 2
    return (values[..., 1 + d : 1 + d + t] @ _unpacking(d)).reshape(values.shape[:-1] + (d, d))


def metric_coefficients(values: np.ndarray, d: int) -> MetricCoefficients:
    """M (..., d, d) and dM (..., d, d, d) (dM[..., i, j, k] = dM_ij / dr_k) from eq. 24's coefficients
    (..., p) at some phases (third and sixth blocks), by one product with the unpacking matrix each."""
    t = d * (d + 1) // 2
    lead = values.shape[:-1]
    E = _unpacking(d)
    M = metric_matrix(values, d)
    dm = values[..., 1 + 2 * d + t + d * d :].reshape(lead + (d, t)) @ E  # (..., k, d * d)
    dM = np.ascontiguousarray(np.moveaxis(dm.reshape(lead + (d, d, d)), -3, -1))
    return MetricCoefficients(M=M, dM=dM)


class MetricRegression(PhaseBinnedRegression):
    """Data-driven metric M(phi) and dM(phi) along the fitted cycle from a power column (eq. 14, 23-25).

    Settings as ConnectionRegression; the defaults aim at ~3 samples per unknown and refuse below 1.5.
    """

    TARGET_PER_UNKNOWN = 3.0
    MIN_PER_UNKNOWN = 1.5

    features = staticmethod(metric_features)
    unknowns = staticmethod(metric_unknowns)

    def fit(
        self,
        phase: np.ndarray,
        r: np.ndarray,
        r_dot: np.ndarray,
        power: np.ndarray,
        cycle,
        groups: np.ndarray | None = None,
        units: np.ndarray | None = None,
    ) -> MetricRegression:
        """Fit eq. 24 per phase bin; power (n,) is the instantaneous cost rate P = s_dot^2 (measured values
        may dip below zero with sensor noise; they are regressed as they are). groups, units as in
        ConnectionRegression.fit (no measurement-noise correction: eq. 24's squares of delta_dot need higher
        Hermite terms, not implemented)."""
        fit = self._fit_bins(phase, r, r_dot, power, "power", 1, cycle, groups, units)
        self.residuals_ = fit.residuals[:, 0]
        d = self.dim_
        t = d * (d + 1) // 2
        blocks = {"M": slice(1 + d, 1 + d + t), "dM": slice(1 + 2 * d + t + d * d, None)}
        self.signal_to_noise_ = None
        if fit.bin_std_errors is not None:  # median over bins of |block estimate| / |its standard error|
            est, se = fit.bin_coefficients[..., 0], fit.bin_std_errors[..., 0]
            norms = {
                k: (np.linalg.norm(est[:, b], axis=1), np.linalg.norm(se[:, b], axis=1)) for k, b in blocks.items()
            }
            self.signal_to_noise_ = {  # an exact fit (zero standard error) has infinite signal/noise
                k: float(np.median(np.divide(v, e, out=np.full_like(v, np.inf), where=e > 0)))
                for k, (v, e) in norms.items()
            }
        grid = np.linspace(0.0, 2 * np.pi, 64, endpoint=False)
        self.min_eigenvalue_ = float(np.linalg.eigvalsh(self.coefficients(grid).M).min())
        self.warnings_ = []
        if self.min_eigenvalue_ <= 0:
            self.warnings_.append(
                f"MetricRegression: fitted M(phi) is not positive definite along the cycle (min eigenvalue "
                f"{self.min_eigenvalue_:.3g}); costs of gaits far from the cycle are unreliable"
            )
        for message in self.warnings_:
            warnings.warn(message, stacklevel=2)
        return self

    def coefficients(self, phi: np.ndarray) -> MetricCoefficients:
        """M (..., d, d) symmetric and dM (..., d, d, d) with dM[..., i, j, k] = dM_ij/dr_k, at phase phi."""
        return metric_coefficients(self.fit_.at(phi)[..., 0], self.dim_)

    def matrix(self, phi: np.ndarray) -> np.ndarray:
        """M (..., d, d) alone at phase phi (``coefficients``' M, without dM)."""
        return metric_matrix(self.fit_.at(phi)[..., 0], self.dim_)

    def metric_at(self, r: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """Linearized metric M(phi) + dM(phi) (r - theta(phi)) (eq. 14), (..., d, d)."""
        co = self.coefficients(phi)
        return co.M + np.einsum("...ijk,...k->...ij", co.dM, np.asarray(r, float) - self.cycle_.shape(phi))

    def predict(self, phase: np.ndarray, r: np.ndarray, r_dot: np.ndarray) -> np.ndarray:
        """Power (...,) from eq. 24 expanded at each sample's own phase."""
        phase, r, r_dot = prediction_inputs(phase, r, r_dot, self.dim_)
        return np.einsum("...p,...p->...", self._design_at(phase, r, r_dot), self.fit_.at(phase)[..., 0])


def _without_dm(delta: np.ndarray, delta_dot: np.ndarray) -> np.ndarray:
    return _design_blocks(delta, delta_dot, head=True, dm=False)


def _dm_only(delta: np.ndarray, delta_dot: np.ndarray) -> np.ndarray:
    return _design_blocks(delta, delta_dot, head=False, dm=True)


class _MetricBlocks(PhaseBinnedRegression):
    """A part of eq. 24's design regressed on its own (SeparateRidgeMetricRegression)."""

    TARGET_PER_UNKNOWN = MetricRegression.TARGET_PER_UNKNOWN
    MIN_PER_UNKNOWN = MetricRegression.MIN_PER_UNKNOWN

    def fit_target(self, phase, r, r_dot, y, cycle, groups=None, units=None) -> _MetricBlocks:
        self._fit_bins(phase, r, r_dot, y, "power", 1, cycle, groups, units)
        return self

    def predict_target(self, phase, r, r_dot) -> np.ndarray:
        phase, r, r_dot = prediction_inputs(phase, r, r_dot, self.dim_)
        return np.einsum("...p,...p->...", self._design_at(phase, r, r_dot), self.fit_.at(phase)[..., 0])


class _NoDMRegression(_MetricBlocks):
    features = staticmethod(_without_dm)
    unknowns = staticmethod(lambda d: 1 + 2 * d + d * (d + 1) // 2 + d * d)


class _DMRegression(_MetricBlocks):
    features = staticmethod(_dm_only)
    unknowns = staticmethod(lambda d: 1 + d * d * (d + 1) // 2)


class SeparateRidgeMetricRegression(MetricRegression):
    """Eq. 24 with the shape derivative dM regularized on its own: the blocks without dM (M and the free
    blocks, 1 + 2d + d(d+1)/2 + d^2 unknowns) are fitted first, with their own ridge and phase bins chosen
    by held-out error, and dM (d * d(d+1)/2 unknowns, the bulk at 9 links) is then fitted to their
    residual power with its own held-out ridge, bins and smoothing; ``backfit`` more rounds alternate the
    two. So the noisy dM no longer sets the shrinkage of M. The dM features (delta (x) dd (x^) dd) are of
    third order in the noise and nearly uncorrelated with the others, so one round is close to the joint
    fit. Learned as MetricRegression (``ridge_``, ``phase_bins_``, ``smoothing_order_`` and the held-out
    R^2 are the M blocks'), plus ``dm_ridge_``, ``dm_phase_bins_``, ``dm_smoothing_order_``."""

    def __init__(
        self,
        phase_bins: int | None = None,
        window: float | None = None,
        smoothing_order: int | None = None,
        ridge: float | None = None,
        diagnostics: bool = True,
        exact_replicates: bool = False,
        backfit: int = 0,
    ) -> None:
        super().__init__(phase_bins, window, smoothing_order, ridge, diagnostics, exact_replicates)
        self.backfit = backfit

    def fit(self, phase, r, r_dot, power, cycle, groups=None, units=None) -> SeparateRidgeMetricRegression:
        power = np.asarray(power, dtype=float)
        dm_part = np.zeros_like(power)
        for _ in range(1 + max(int(self.backfit), 0)):
            base = _NoDMRegression(
                phase_bins=self.phase_bins,
                window=self.window,
                smoothing_order=self.smoothing_order,
                ridge=self.ridge,
                diagnostics=self.diagnostics,
                exact_replicates=self.exact_replicates,
            ).fit_target(phase, r, r_dot, power - dm_part, cycle, groups, units)
            m_part = base.predict_target(phase, r, r_dot)
            dm = _DMRegression(
                diagnostics=self.diagnostics,
                ridge=self.ridge,
                smoothing_order=None if self.diagnostics else self.smoothing_order,
                exact_replicates=self.exact_replicates,
            ).fit_target(phase, r, r_dot, power - m_part, cycle, groups, units)
            dm_part = dm.predict_target(phase, r, r_dot)
        self.base_, self.dm_ = base, dm
        d = base.dim_
        k = max(base.fit_.smoothing_order, dm.fit_.smoothing_order)
        self.fit_ = replace(
            base.fit_, fourier=self._joined(base.fit_.fourier, dm.fit_.fourier), smoothing_order=k, units=None
        )
        for name in (
            "cycle_",
            "phase_rate_",
            "dim_",
            "phase_bins_",
            "window_",
            "ridge_",
            "conditioning_",
            "samples_per_bin_",
            "n_cycles_",
            "n_units_",
            "precision_",
            "radial_",
        ):
            setattr(self, name, getattr(base, name))
        self.smoothing_order_ = k
        self.dm_ridge_, self.dm_phase_bins_ = dm.ridge_, dm.phase_bins_
        self.dm_smoothing_order_ = dm.smoothing_order_
        self.residuals_ = power - m_part - dm_part
        self.signal_to_noise_ = None
        if base.fit_.bin_std_errors is not None and dm.fit_.bin_std_errors is not None:
            t = d * (d + 1) // 2

            def snr(fit, block):
                est, se = fit.bin_coefficients[..., 0][:, block], fit.bin_std_errors[..., 0][:, block]
                norm, err = np.linalg.norm(est, axis=1), np.linalg.norm(se, axis=1)
                return float(np.median(np.divide(norm, err, out=np.full_like(norm, np.inf), where=err > 0)))

            self.signal_to_noise_ = {"M": snr(base.fit_, slice(1 + d, 1 + d + t)), "dM": snr(dm.fit_, slice(1, None))}
        grid = np.linspace(0.0, 2 * np.pi, 64, endpoint=False)
        self.min_eigenvalue_ = float(np.linalg.eigvalsh(self.coefficients(grid).M).min())
        self.warnings_ = []
        return self

    def _joined(self, base: np.ndarray, dm: np.ndarray) -> np.ndarray:
        """Fourier coefficients (..., 2K+1, p, 1) of eq. 24's full design from the two parts' (the dM part's
        intercept adds to the base's)."""
        kb, kd = (base.shape[-3] - 1) // 2, (dm.shape[-3] - 1) // 2
        k, nb = max(kb, kd), base.shape[-2]
        out = np.zeros(base.shape[:-3] + (2 * k + 1, nb + dm.shape[-2] - 1, 1))
        out[..., : 2 * kb + 1, :nb, :] = base
        out[..., : 2 * kd + 1, 0, :] += dm[..., :, 0, :]
        out[..., : 2 * kd + 1, nb:, :] = dm[..., :, 1:, :]
        return out

    def bootstrap_coefficients(self, weights: np.ndarray, exact: bool = False) -> np.ndarray:
        """As MetricRegression's, from the two parts' replicates (each part re-weighted on the target it was
        fitted to)."""
        return self._joined(
            self.base_.bootstrap_coefficients(weights, exact), self.dm_.bootstrap_coefficients(weights, exact)
        )


def shape_monomials(degree: int, d: int, curved: int | None = None) -> list[tuple[int, ...]]:
    """The monomials of a d-dimensional shape offset up to ``degree``, as index tuples (() is the constant);
    with ``curved`` those of degree 2 and more only where they hold one of the first ``curved`` coordinates."""
    top = d if curved is None else int(curved)
    monomials = (m for k in range(int(degree) + 1) for m in combinations_with_replacement(range(d), k))
    return [m for m in monomials if len(m) < 2 or m[0] < top]


def monomial_values(x: np.ndarray, monomials: list[tuple[int, ...]]) -> np.ndarray:
    """Values (..., nb) of the monomials at offsets x (..., d)."""
    out = np.ones((len(monomials),) + x.shape[:-1])  # each monomial's values contiguous, then moved last
    for b, m in enumerate(monomials):
        for i in m:
            out[b] *= x[..., i]
    return np.moveaxis(out, 0, -1)


def monomial_derivatives(x: np.ndarray, monomials: list[tuple[int, ...]]) -> np.ndarray:
    """Derivatives (..., nb, d) of the monomials at offsets x (..., d)."""
    d = x.shape[-1]
    out = np.zeros((len(monomials), d) + x.shape[:-1])  # each derivative's values contiguous, then moved last
    for b, m in enumerate(monomials):
        for pos, i in enumerate(m):
            rest = m[:pos] + m[pos + 1 :]
            term = x[..., rest[0]] if rest else 1.0
            for j in rest[1:]:
                term = term * x[..., j]
            out[b, i] += term
    return np.moveaxis(out, (0, 1), (-2, -1))


class ShapeMetricRegression:
    """The metric as a function of the shape, fitted from a power column over all samples (not per phase bin):
    ``P = r_dot^T M(r) r_dot`` with ``M(r) = sum_b m_b(r - c) M_b``, the m_b the monomials of the offset from
    the data's mean shape c up to ``degree``, each M_b symmetric; P is regressed on ``r_dot (x^) r_dot (x)
    m(r - c)`` (36 x 45 = 1620 unknowns for d = 8 at degree 2).

    M(r) is a property of the body, not of the gait: one regression in shape coordinates uses every sample
    for every coefficient, and the shape derivative dM is the derivative of the fitted M (not a separate
    block of unknowns, as eq. 24's dM(phi) is), so M and dM along the cycle are consistent. It is the
    Taylor expansion of eq. 14 taken about one shape instead of about each cycle point, one order higher.

    Settings: ``degree`` (None: chosen among ``degrees`` by held-out error; a degree whose unknowns exceed
    a third of the samples or MAX_UNKNOWNS, the compute bound, is skipped: at d = 8 degree 3 has 5940),
    ``ridge`` (None: chosen from RIDGE_GRID by held-out error; per sample, on columns scaled to unit mean
    square), ``blocks`` (the held-out scheme: that many contiguous blocks of samples, each predicted from
    a fit without it), ``curved_axes`` (None: the monomials of degree 2 and more in every shape coordinate;
    a number q: in the offset's first q principal axes only, the plane a cycle of Fourier order 1 sweeps
    at q = 2, with M linear in the rest: 36 x 12 = 432 unknowns for d = 8 at degree 2 and q = 2, so the
    fit costs a tenth of the full degree 2's).
    ``fit(phase, r, r_dot, power, cycle, groups=None, units=None)`` as MetricRegression's (phase and groups
    are not used: M depends on the shape only; the cycle gives M and dM along the cycle, ``coefficients``).
    Learned: ``degree_``, ``ridge_``, ``center_`` (d,), ``axes_`` (d, d) (the offset's coordinates' axes,
    columns: the principal axes of the recorded shapes with ``curved_axes``, else the identity),
    ``coef_`` (d(d+1)/2, nb) (M_b's upper triangles),
    ``heldout_r2_`` (of the chosen fit), ``heldout_errors_`` ({(degree, ridge): held-out SSE / SST}),
    ``min_eigenvalue_`` (of M along the cycle), ``signal_to_noise_`` ({"M", "dM"}: norm of the constant and
    of the linear coefficients over their standard errors, cluster-robust by resampling unit),
    ``influence_`` (U, p) (each resampling unit's shift of the coefficients, H^-1 X_u^T e_u),
    ``n_units_``, ``residuals_``, ``cycle_``, ``dim_``, ``warnings_``.
    """

    RIDGE_GRID = (1e-10, 1e-9, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2)
    MAX_UNKNOWNS = 2000
    PER_UNKNOWN = 3.0

    def __init__(
        self,
        degree: int | None = None,
        ridge: float | None = None,
        degrees: tuple = (1, 2, 3, 4),
        blocks: int = 3,
        curved_axes: int | None = None,
    ) -> None:
        self.degree = degree
        self.ridge = ridge
        self.degrees = degrees
        self.blocks = blocks
        self.curved_axes = curved_axes

    def _offset(self, r: np.ndarray) -> np.ndarray:
        """The monomials' coordinates x = axes_^T (r - center_) (..., d) of shapes r (..., d)."""
        return (np.asarray(r, dtype=float) - self.center_) @ self.axes_

    def _set_axes(self, r: np.ndarray) -> None:
        """``center_`` and ``axes_`` from the recorded shapes r (n, d) (principal axes with ``curved_axes``)."""
        self.center_ = r.mean(axis=0)
        self.axes_ = np.eye(r.shape[1])
        if self.curved_axes is not None:
            if isinstance(self.curved_axes, bool) or int(self.curved_axes) != self.curved_axes or self.curved_axes < 0:
                raise InputError(
                    f"{type(self).__name__}: curved_axes must be an integer >= 0; got {self.curved_axes!r}"
                )
            self.axes_ = np.linalg.svd(r - self.center_, full_matrices=False)[2].T  # largest spread first

    def _design(self, r: np.ndarray, r_dot: np.ndarray, monomials: list) -> np.ndarray:
        i, j, mult = _upper(r.shape[-1])
        quad = r_dot[..., i] * r_dot[..., j] * mult
        basis = monomial_values(self._offset(r), monomials)
        return (quad[..., :, None] * basis[..., None, :]).reshape(r.shape[:-1] + (-1,))

    def fit(self, phase, r, r_dot, power, cycle, groups=None, units=None) -> ShapeMetricRegression:
        r = np.asarray(r, dtype=float)
        r_dot = np.asarray(r_dot, dtype=float)
        y = np.asarray(power, dtype=float).ravel()
        n, d = r.shape
        if r_dot.shape != r.shape or y.size != n:
            raise InputError(f"ShapeMetricRegression: r {r.shape}, r_dot {r_dot.shape}, power {y.shape} disagree")
        degrees = (self.degree,) if self.degree is not None else tuple(self.degrees)
        if not degrees or any(isinstance(k, bool) or int(k) != k or k < 0 for k in degrees):
            raise InputError(f"ShapeMetricRegression: degrees must be integers >= 0; got {degrees!r}")
        ridges = (self.ridge,) if self.ridge is not None else self.RIDGE_GRID
        if any(not np.isfinite(lam) or lam < 0 for lam in ridges):
            raise InputError(f"ShapeMetricRegression: ridge must be >= 0; got {self.ridge!r}")
        t = d * (d + 1) // 2

        def allowed(degree: int) -> bool:
            unknowns = t * len(shape_monomials(degree, d, self.curved_axes))
            return unknowns * self.PER_UNKNOWN <= n and unknowns <= self.MAX_UNKNOWNS

        if not any(allowed(int(k)) for k in degrees):
            raise InputError(
                f"ShapeMetricRegression: {n} samples are too few for degree {min(degrees)} at d = {d} (or its "
                f"unknowns exceed {self.MAX_UNKNOWNS})"
            )
        self._set_axes(r)
        self.dim_, self.cycle_ = d, cycle
        folds = np.array_split(np.arange(n), max(int(self.blocks), 2))
        sst = float(np.sum((y - y.mean()) ** 2)) or 1.0
        errors: dict = {}
        best = None
        for degree in degrees:
            if not allowed(int(degree)):
                continue
            monomials = shape_monomials(int(degree), d, self.curved_axes)
            X, scale, G, b, G_all, b_all = self._fold_systems(self._design(r, r_dot, monomials), y, folds)
            sse = dict.fromkeys(ridges, 0.0)
            for k, f in enumerate(folds):  # one eigendecomposition per fold serves every ridge
                w, V = np.linalg.eigh(G_all - G[k])
                rhs = V.T @ (b_all - b[k])
                n_train = n - f.size
                for lam in ridges:
                    beta = V @ (rhs / (w + max(lam, 1e-14) * n_train))
                    sse[lam] += float(np.sum((X[f] @ beta - y[f]) ** 2))
            for lam in ridges:
                errors[(int(degree), float(lam))] = sse[lam] / sst
                if best is None or sse[lam] / sst < best[0]:
                    best = (sse[lam] / sst, int(degree), float(lam), monomials, X, scale, G_all, b_all)
        assert best is not None  # some degree is allowed
        err, self.degree_, self.ridge_, self.monomials_, X, scale, G_all, b_all = best
        H = G_all + max(self.ridge_, 1e-14) * n * np.eye(G_all.shape[0])
        beta_s = np.linalg.solve(H, b_all)
        self.coef_ = (beta_s / scale).reshape(t, len(self.monomials_))
        self.heldout_errors_, self.heldout_r2_ = errors, 1.0 - err
        self._set_residuals_and_influence(X, y, beta_s, H, scale, units)
        self._diagnose(np.sqrt(np.sum(self.influence_**2, axis=0)).reshape(t, -1), "fitted M(r)")
        return self

    @staticmethod
    def _fold_systems(X: np.ndarray, y: np.ndarray, folds: Sequence) -> tuple:
        """(X scaled to unit RMS columns in place, the scale, each fold's Gram G_f and X_f^T y_f, their sums):
        the normal equations every held-out fit of one design is solved from."""
        scale = np.sqrt(np.mean(X**2, axis=0))
        scale[scale == 0] = 1.0
        X /= scale
        G = [X[f].T @ X[f] for f in folds]
        b = [X[f].T @ y[f] for f in folds]
        return X, scale, G, b, sum(G), sum(b)

    def _set_residuals_and_influence(
        self,
        X: np.ndarray,
        y: np.ndarray,
        beta_s: np.ndarray,
        H: np.ndarray,
        scale: np.ndarray,
        units: np.ndarray | None,
    ) -> None:
        """``residuals_`` of the scaled fit X beta_s and each resampling unit's influence on the coefficients,
        ``influence_`` (U, p) (the replicates' one linear step, and a standard error robust to the residuals'
        correlation within a unit)."""
        self.residuals_ = y - X @ beta_s
        units = np.zeros(y.shape[0], dtype=np.int64) if units is None else np.asarray(units, dtype=np.int64)
        self.n_units_ = int(units.max()) + 1
        scores = np.zeros((self.n_units_, X.shape[1]))
        np.add.at(scores, units, X * self.residuals_[:, None])
        self.influence_ = (np.linalg.solve(H, scores.T) / scale[:, None]).T  # (U, p): coefficient shift per unit

    def _diagnose(self, se: np.ndarray, what: str) -> None:
        """Signal/noise of M (the constant monomial) and dM (the linear ones) from the coefficients' standard
        errors ``se`` (t, monomials), and the smallest eigenvalue of ``what`` along the cycle, with a warning
        where it is not positive definite."""
        constant, linear = [0], [k for k, m in enumerate(self.monomials_) if len(m) == 1]

        def snr(cols: list) -> float:
            e = float(np.linalg.norm(se[:, cols])) if cols else 0.0
            return float(np.linalg.norm(self.coef_[:, cols]) / e) if e > 0 else float("inf")

        self.signal_to_noise_ = {"M": snr(constant), "dM": snr(linear)}
        grid = np.linspace(0.0, 2 * np.pi, 64, endpoint=False)
        self.min_eigenvalue_ = float(np.linalg.eigvalsh(self.coefficients(grid).M).min())
        self.warnings_ = []
        if self.min_eigenvalue_ <= 0:
            self.warnings_.append(
                f"{type(self).__name__}: {what} is not positive definite along the cycle (min eigenvalue "
                f"{self.min_eigenvalue_:.3g})"
            )

    def _check(self) -> None:
        if not hasattr(self, "coef_"):
            raise InputError("ShapeMetricRegression is not fitted")

    def _matrices(self, upper: np.ndarray) -> np.ndarray:
        """Symmetric matrices (..., d, d) from upper triangles (..., t) (M_ij, i <= j), by one product."""
        d = self.dim_
        return (upper @ _symmetrizer(d)).reshape(upper.shape[:-1] + (d, d))

    def metric(self, r: np.ndarray) -> np.ndarray:
        """M(r) (..., d, d) at shapes r (..., d)."""
        self._check()
        return self._matrices(monomial_values(self._offset(r), self.monomials_) @ self.coef_.T)

    def metric_derivative(self, r: np.ndarray) -> np.ndarray:
        """dM (..., d, d, d), dM[..., i, j, k] = dM_ij / dr_k, at shapes r (..., d)."""
        self._check()
        up = np.swapaxes(monomial_derivatives(self._offset(r), self.monomials_), -1, -2) @ self.coef_.T  # (..., l, t)
        up = self.axes_ @ up  # d/dr_k = sum_l axes_kl d/dx_l
        return np.moveaxis(self._matrices(up), -3, -1)

    def coefficients(self, phi: np.ndarray) -> MetricCoefficients:
        """M and dM at the cycle points theta(phi) (as MetricRegression.coefficients)."""
        return self.at(self.cycle_.shape(np.asarray(phi, dtype=float)), phi)

    def at(self, r: np.ndarray, phi: np.ndarray | None = None) -> MetricCoefficients:
        """M(r) and dM(r) at shapes r (..., d), exactly (phi is not needed: M is a function of the shape)."""
        return MetricCoefficients(M=self.metric(r), dM=self.metric_derivative(r))

    def metric_at(self, r: np.ndarray, phi: np.ndarray | None = None) -> np.ndarray:
        """M(r) (..., d, d): the shape's own metric (phi is not needed)."""
        return self.metric(r)

    def predict(self, phase: np.ndarray, r: np.ndarray, r_dot: np.ndarray) -> np.ndarray:
        """Power r_dot^T M(r) r_dot (...,) (phase is not used)."""
        r_dot = np.asarray(r_dot, dtype=float)
        return np.einsum("...i,...ij,...j->...", r_dot, self.metric(r), r_dot)

    def replicates(self, weights: np.ndarray, exact: bool = False) -> list:
        """B copies whose coefficients move by one linear step of the normal equations reweighted by
        ``weights`` (B, n_units_) per resampling unit: coef + H^-1 sum_u (w_bu - 1) X_u^T e_u, H the fitted
        system (the one-step bootstrap of the regressions in gaitlab.connection with H kept)."""
        import copy

        self._check()
        if exact:
            raise InputError("ShapeMetricRegression: exact replicates (a re-solve per replicate) are not implemented")
        weights = np.asarray(weights, dtype=float)
        if weights.ndim != 2 or weights.shape[1] != self.n_units_:
            raise InputError(f"replicate weights must have shape (B, {self.n_units_}); got {weights.shape}")
        out = []
        for shift in (weights - 1.0) @ self.influence_:
            rep = copy.copy(self)
            rep.coef_ = self.coef_ + shift.reshape(self.coef_.shape)
            out.append(rep)
        return out

    def summary(self) -> dict:
        """The fit's choices and diagnostics, JSON-able (LocalModel.quality_["metric"], the cost's to_dict)."""
        self._check()
        return {
            "regression": "shape polynomial (one regression of P on r_dot r_dot m(r - c))",
            "degree": int(self.degree_),
            "curved_axes": None if self.curved_axes is None else int(self.curved_axes),
            "unknowns": int(self.coef_.size),
            "heldout_r2": float(self.heldout_r2_),
            "ridge": float(self.ridge_),
            "min_eigenvalue": self.min_eigenvalue_,
            "signal_to_noise": self.signal_to_noise_,
        }


class CostModel(ABC):
    """A cost hypothesis: metric(r, phi) (..., d, d) and metric_derivative(r, phi) (..., d, d, d); the
    default derivative is zero (a metric constant in shape)."""

    dim: int

    @abstractmethod
    def metric(self, r: np.ndarray, phi: np.ndarray | None = None) -> np.ndarray:
        """M at shapes r (..., d) and phases phi (...,)."""

    def metric_derivative(self, r: np.ndarray, phi: np.ndarray | None = None) -> np.ndarray:
        """dM[..., i, j, k] = dM_ij / dr_k."""
        r = np.asarray(r, dtype=float)
        return np.zeros(r.shape[:-1] + (self.dim,) * 3)

    def metric_and_derivative(self, r: np.ndarray, phi: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(metric, metric_derivative) at the same shapes; a model that computes both in one pass overrides it."""
        return self.metric(r, phi), self.metric_derivative(r, phi)

    @abstractmethod
    def to_dict(self) -> dict:
        """JSON-able description."""


class MatrixCost(CostModel):
    """Constant SPD metric M (the cost is a weighted joint-space path length)."""

    def __init__(self, M: np.ndarray) -> None:
        M = np.asarray(M, dtype=float)
        if M.ndim != 2 or M.shape[0] != M.shape[1] or M.shape[0] < 1:
            raise InputError(f"MatrixCost: expected a square (d, d) matrix, got shape {M.shape}")
        if not np.isfinite(M).all():
            raise InputError("MatrixCost: matrix has non-finite entries")
        _check_spd(M, "MatrixCost")
        self.M = M
        self.dim = M.shape[0]

    def metric(self, r, phi=None):
        r = np.asarray(r, dtype=float)
        return np.broadcast_to(self.M, r.shape[:-1] + self.M.shape).copy()

    def to_dict(self) -> dict:
        return {"kind": "matrix", "dim": self.dim, "matrix": self.M.tolist()}


class IdentityCost(MatrixCost):
    """Joint-space path length (identity metric)."""

    def __init__(self, dim: int) -> None:
        if int(dim) < 1:
            raise InputError(f"IdentityCost: dim must be >= 1, got {dim}")
        super().__init__(np.eye(int(dim)))

    def to_dict(self) -> dict:
        return {"kind": "identity", "dim": self.dim}


class DiagonalCost(MatrixCost):
    """Diagonal metric diag(weights), weights > 0."""

    def __init__(self, weights) -> None:
        w = np.asarray(weights, dtype=float).ravel()
        if w.size < 1 or not np.isfinite(w).all() or (w <= 0).any():
            raise InputError(f"DiagonalCost: weights must be finite and > 0, got {w.tolist()}")
        super().__init__(np.diag(w))

    def to_dict(self) -> dict:
        return {"kind": "diagonal", "dim": self.dim, "weights": np.diag(self.M).tolist()}


class SwimmerCost(CostModel):
    """The N-link viscous swimmer's power metric (gaitlab.swimmer) at the given shapes."""

    def __init__(self, links: int, drag_ratio: float = 2.0) -> None:
        from gaitlab.swimmer import Swimmer

        self.swimmer = Swimmer(int(links), drag_ratio=float(drag_ratio))
        self.links = int(links)
        self.drag_ratio = float(drag_ratio)
        self.dim = self.swimmer.dim

    def metric(self, r, phi=None):
        return self.swimmer.metric(r)

    def metric_derivative(self, r, phi=None):
        return self.swimmer.metric_derivative(r)

    def metric_and_derivative(self, r, phi=None):
        return self.swimmer.metric_and_derivative(r)  # one forward-mode pass gives both

    def to_dict(self) -> dict:
        return {"kind": "swimmer", "dim": self.dim, "links": self.links, "drag_ratio": self.drag_ratio}


class MeasuredCost(CostModel):
    """The metric fitted from a power column: M(phi) + dM(phi) (r - theta(phi)) (eq. 14) of a per-phase
    regression; a regression in shape coordinates (ShapeMetricRegression) gives M(r) and dM(r) at the shape
    itself (``ShapeMetricRegression.at``): a known function of the shape, as a cost hypothesis is."""

    def __init__(self, regression: MetricRegression | ShapeMetricRegression) -> None:
        if not (hasattr(regression, "fit_") or hasattr(regression, "coef_")):  # fitted per phase or in shape
            raise InputError("MeasuredCost: the MetricRegression is not fitted")
        self.regression = regression
        self.dim = regression.dim_

    def metric(self, r, phi=None):
        if phi is None:
            raise InputError("MeasuredCost.metric needs the phase phi of each shape")
        return self.regression.metric_at(r, phi)

    def metric_derivative(self, r, phi=None):
        return self.metric_and_derivative(r, phi)[1]

    def metric_and_derivative(self, r, phi=None):
        """(metric, metric_derivative) from one evaluation of the regression's coefficients."""
        if phi is None:
            raise InputError("MeasuredCost.metric_and_derivative needs the phase phi of each shape")
        r = np.asarray(r, dtype=float)
        if isinstance(self.regression, ShapeMetricRegression):
            return tuple(self.regression.at(r, phi))
        co = self.regression.coefficients(phi)
        M = co.M + np.einsum("...ijk,...k->...ij", co.dM, r - self.regression.cycle_.shape(phi))
        return M, np.broadcast_to(co.dM, r.shape[:-1] + co.dM.shape[-3:]).copy()

    def to_dict(self) -> dict:
        reg = self.regression
        if isinstance(reg, ShapeMetricRegression):
            return {"kind": "measured", "dim": self.dim, **reg.summary()}
        return {
            "kind": "measured",
            "dim": self.dim,
            "phase_bins": int(reg.phase_bins_.size),
            "smoothing_order": int(reg.smoothing_order_),
            "ridge": float(reg.ridge_),
            "min_eigenvalue": reg.min_eigenvalue_,
        }


class PowerLawCost(MeasuredCost):
    """The measured cost of a power homogeneous of degree ``exponent`` k in the shape velocity (gaitlab.exponent):
    ``regression`` is fitted to ``P^(2/k)``, so the segment cost ``sqrt(dr^T M dr)`` is ``P^(1/k) dt``, the
    time at unit power (k = 2: eq. 2, the MeasuredCost of P itself).

    M(phi) along the cycle is made positive definite by projection: its eigenvalues are raised to at least
    ``floor`` times the largest eigenvalue along the cycle (``projection_`` reports by how much M moved,
    and a warning says so when it did); dM is kept. ``exponent_fit`` is the PowerExponent that chose k
    (None when k was named)."""

    def __init__(
        self,
        regression: MetricRegression | ShapeMetricRegression,
        exponent: float = 2.0,
        exponent_fit=None,
        floor: float = 1e-3,
    ) -> None:
        super().__init__(regression)
        self.exponent = float(exponent)
        self.exponent_fit = exponent_fit
        self.floor = float(floor)
        grid = np.linspace(0.0, 2 * np.pi, 64, endpoint=False)
        matrix = getattr(regression, "matrix", None)  # M alone (MetricRegression.matrix), else coefficients' M
        eig = np.linalg.eigvalsh(matrix(grid) if matrix is not None else regression.coefficients(grid).M)
        self._minimum = self.floor * max(float(eig.max()), 1e-300)
        # Frobenius norms from the eigenvalues (the eigenvectors are orthonormal): |P(M) - M| = |max(w, m) - w|
        change = np.linalg.norm(np.maximum(eig, self._minimum) - eig, axis=-1) / np.linalg.norm(eig, axis=-1)
        self.projection_ = {
            "min_eigenvalue": float(eig.min()),
            "floor": self._minimum,
            "projected_phases": int(np.sum(eig.min(axis=-1) < self._minimum)),
            "of_phases": int(grid.size),
            "max_relative_change": float(change.max()),
        }
        self.warnings_ = []
        if self.projection_["projected_phases"]:
            self.warnings_.append(
                f"PowerLawCost: fitted M(phi) was not positive definite at {self.projection_['projected_phases']} of "
                f"{grid.size} cycle phases (min eigenvalue {eig.min():.3g}); projected onto eigenvalues >= "
                f"{self._minimum:.3g} ({self.floor:g} x the largest): M moved by up to "
                f"{100 * change.max():.2g} % (Frobenius)"
            )
            warnings.warn(self.warnings_[-1], stacklevel=2)

    def _project(self, M: np.ndarray) -> np.ndarray:
        return _project(M, self._minimum)

    def metric(self, r, phi=None):
        return self.metric_and_derivative(r, phi)[0]

    def metric_and_derivative(self, r, phi=None):
        """(metric, metric_derivative) from one evaluation of the regression's coefficients."""
        if phi is None:
            raise InputError("PowerLawCost.metric needs the phase phi of each shape")
        r = np.asarray(r, dtype=float)
        if isinstance(self.regression, ShapeMetricRegression):  # M(r) at the shape itself (not projected)
            return tuple(self.regression.at(r, phi))
        co = self.regression.coefficients(phi)
        M = self._project(co.M) + np.einsum("...ijk,...k->...ij", co.dM, r - self.regression.cycle_.shape(phi))
        return M, np.broadcast_to(co.dM, r.shape[:-1] + co.dM.shape[-3:]).copy()

    def to_dict(self) -> dict:
        out = super().to_dict()
        exponent = (
            self.exponent_fit.to_dict() if self.exponent_fit is not None else {"value": self.exponent, "fitted": False}
        )
        out.update(
            kind="measured",
            power_exponent=exponent,
            projection=self.projection_,
            cost="integral of P^(1/k) dt (time at unit power); M fitted to P^(2/k)",
        )
        return out


def _project(M: np.ndarray, minimum: float, below: bool = False) -> np.ndarray:
    """M (..., d, d) with every eigenvalue raised to at least ``minimum`` (all of M rebuilt from its
    eigenvectors), or M itself when none is below it: a Cholesky factorization of M - minimum I, far
    cheaper than the eigendecomposition, shows the common case (skipped when ``below``: some eigenvalue is
    known to be below the floor)."""
    if not below:
        try:
            np.linalg.cholesky(M - minimum * np.eye(M.shape[-1]))
            return M
        except np.linalg.LinAlgError:
            pass  # some eigenvalue is at or below the floor (or within rounding of it): decide exactly
    w, V = np.linalg.eigh(M)
    if w.min() >= minimum:
        return M
    return np.einsum("...ij,...j,...kj->...ik", V, np.maximum(w, minimum), V)


def stackable_costs(costs: Sequence[CostModel]) -> bool:
    """Whether ``stacked_metric_fourier`` takes the costs: measured costs of one class (and so one exponent
    rule) whose regressions are replicates of one fit (one class, cycle and Fourier coefficient layout), as
    ``LocalModel.replicates`` makes them."""
    head = costs[0] if costs else None
    if not isinstance(head, MeasuredCost):
        return False
    first = head.regression
    for c in costs:
        reg = getattr(c, "regression", None)
        fit = getattr(reg, "fit_", None)
        if (
            type(c) is not type(costs[0])
            or type(reg) is not type(first)
            or reg.cycle_ is not first.cycle_
            or fit is None
            or fit.smoothing_order != first.fit_.smoothing_order
            or fit.fourier.shape != first.fit_.fourier.shape
        ):
            return False
    return True


def stacked_metric_fourier(costs: Sequence[CostModel], phi: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
    """B measured costs that are replicates of one fitted metric (``stackable_costs``) along the cycle:
    (Fourier order K, M (B, ..., d, d) at the cycle theta(phi) as each cost's ``metric`` gives it (a
    PowerLawCost's projected), dM's Fourier coefficients (2K + 1, B, d, d, d) across phase), so that each
    cost's metric_and_derivative(r, phi) is (M + dM(phi) (r - theta(phi)), dM(phi)) (eq. 14)."""
    if not stackable_costs(costs):
        raise InputError("stacked_metric_fourier: the costs are not replicates of one measured metric")
    from gaitlab.fourier import fourier_design

    first = costs[0]
    assert isinstance(first, MeasuredCost)  # stackable_costs
    order = int(first.regression.fit_.smoothing_order)
    d = first.dim
    t = d * (d + 1) // 2
    regressions = [c.regression for c in costs if isinstance(c, MeasuredCost)]  # all of them (stackable_costs)
    stack = np.stack([reg.fit_.fourier[..., 0] for reg in regressions], axis=1)  # (2K+1, B, p)
    m_block = np.tensordot(fourier_design(phi, order), stack[..., : 1 + d + t], axes=1)  # (..., B, up to M's block)
    at_phi = metric_matrix(np.moveaxis(m_block, -2, 0), d)  # (B, ..., d, d)
    if isinstance(first, PowerLawCost):
        floors = np.array([c._minimum for c in costs])  # type: ignore[attr-defined]
        # projected on the cost's own check grid: decided by the eigendecomposition; the others are checked
        # together by one Cholesky factorization (M - floor I positive definite: M is kept, as _project does)
        decide = np.array([c.projection_["projected_phases"] > 0 for c in costs])  # type: ignore[attr-defined]
        if not decide.all():
            rest = at_phi[~decide] - floors[~decide].reshape((-1,) + (1,) * (at_phi.ndim - 1)) * np.eye(d)
            try:
                np.linalg.cholesky(rest)
            except np.linalg.LinAlgError:
                decide[:] = True
        at_phi = np.array(at_phi)
        for b in np.flatnonzero(decide):
            at_phi[b] = _project(at_phi[b], floors[b], below=True)
    return order, at_phi, metric_coefficients(stack, d).dM


def stackable_shape_costs(costs: Sequence[CostModel]) -> bool:
    """Whether ``stacked_shape_metric`` takes the costs: measured costs of one class whose regressions are
    ShapeMetricRegression replicates of one fit (one cycle, monomials, centre and axes; only ``coef_``
    differs), as ``LocalModel.replicates`` makes them."""
    head = costs[0] if costs else None
    if not isinstance(head, MeasuredCost) or type(head.regression) is not ShapeMetricRegression:
        return False
    first = head.regression
    return all(
        type(c) is type(head)
        and type(c.regression) is ShapeMetricRegression
        and c.regression.cycle_ is first.cycle_
        and c.regression.monomials_ == first.monomials_
        and c.regression.center_ is first.center_
        and c.regression.axes_ is first.axes_
        for c in costs
    )


def stacked_shape_metric(costs: Sequence[CostModel], r: np.ndarray, v: np.ndarray | None = None) -> tuple:
    """B measured costs in shape coordinates that are replicates of one fit (``stackable_shape_costs``) at
    shapes r (..., d), in one product over their stacked coefficients: (M (B, ..., d, d) as each cost's
    ``metric`` gives it, and with vectors v (..., d) the power's shape
    derivative v^T dM_l(r) v (B, ..., d), else None)."""
    if not stackable_shape_costs(costs):
        raise InputError("stacked_shape_metric: the costs are not replicates of one metric in shape coordinates")
    regs = [
        c.regression for c in costs if isinstance(c, MeasuredCost) and isinstance(c.regression, ShapeMetricRegression)
    ]
    first = regs[0]
    d = first.dim_
    x = first._offset(r)
    lead, n = x.shape[:-1], len(first.monomials_)
    coef = np.stack([reg.coef_ for reg in regs])  # (B, t, n)
    values = monomial_values(x, first.monomials_).reshape(-1, n)  # (N, n)
    M = first._matrices(np.swapaxes(coef @ values.T, -1, -2)).reshape((len(regs),) + lead + (d, d))
    if v is None:
        return M, None
    i, j, mult = _upper(d)
    v = np.broadcast_to(np.asarray(v, dtype=float), lead + (d,)).reshape(-1, d)
    weighted = (v[:, i] * v[:, j] * mult) @ coef  # (B, N, n): sum_t v_i v_j mult_t coef_tn
    slope = (weighted[..., None, :] @ monomial_derivatives(x, first.monomials_).reshape(-1, n, d))[..., 0, :]
    return M, (slope @ first.axes_.T).reshape((len(regs),) + lead + (d,))


COST_SPECS = '"identity", "diagonal:w1,...,wd", "matrix:file.json", "swimmer", "swimmer:RATIO", "measured"'


def parse_cost(
    spec: str | Mapping, dim: int, measured: MetricRegression | None = None, *, files: bool = True
) -> CostModel:
    """The one reader of cost specs: a spec string (see COST_SPECS) or a mapping (a CostModel's ``to_dict()``,
    e.g. ``{"kind": "matrix", "matrix": [[...]]}``) for a d = dim shape space. "measured" needs the fitted
    MetricRegression of a table with a power column; ``files=False`` refuses "matrix:FILE" (a server never
    reads a file named by a request). Raises InputError with ``field="cost"``."""
    try:
        return _parse_cost(spec, int(dim), measured, files)
    except InputError as exc:
        raise InputError(str(exc), field="cost") from None


def check_cost(spec: str | Mapping, dim: int, has_power: bool, *, files: bool = True) -> None:
    """Validate a cost spec for a table with ``dim`` shape columns before any fit (InputError, field "cost"):
    "measured" needs a power column; every other spec is parsed (and the hypothesis built) by parse_cost."""
    if _kind(spec) == "measured":
        if not has_power:
            raise InputError(
                "cost 'measured' fits the metric from the power column, and the table has none; "
                f"name a hypothesis ({COST_SPECS})",
                field="cost",
            )
        if isinstance(spec, str) and spec.strip().partition(":")[2]:
            raise InputError("cost 'measured' takes no argument", field="cost")
        return
    parse_cost(spec, dim, files=files)


def _kind(spec: object) -> str | None:
    if isinstance(spec, str):
        return spec.strip().partition(":")[0].lower()
    return spec.get("kind") if isinstance(spec, Mapping) else None


def _cost_from_mapping(spec: Mapping, dim: int, measured: MetricRegression | None) -> CostModel:
    kind = spec.get("kind")
    try:
        if kind == "identity":
            cost: CostModel = IdentityCost(spec.get("dim", dim))
        elif kind == "diagonal":
            cost = DiagonalCost(spec["weights"])
        elif kind == "matrix":
            cost = MatrixCost(np.asarray(spec["matrix"], dtype=float))
        elif kind == "swimmer":
            cost = SwimmerCost(int(spec.get("links", dim + 1)), float(spec.get("drag_ratio", 2.0)))
        elif kind == "measured":
            return _parse_cost("measured", dim, measured, False)
        else:
            raise InputError(f"cost: unknown kind {kind!r}; expected identity, diagonal, matrix, swimmer or measured")
    except KeyError as exc:
        raise InputError(f"cost {dict(spec)!r}: kind {kind!r} needs {exc}") from None
    except (TypeError, ValueError) as exc:
        if isinstance(exc, InputError):
            raise
        raise InputError(f"cost {dict(spec)!r}: {exc}") from None
    if cost.dim != dim:
        raise InputError(f"cost {kind!r} has dimension {cost.dim}; the shape space has {dim}")
    return cost


def _parse_cost(spec: str | Mapping, dim: int, measured: MetricRegression | None, files: bool) -> CostModel:
    if isinstance(spec, Mapping):
        return _cost_from_mapping(spec, dim, measured)
    if not isinstance(spec, str) or not spec.strip():
        raise InputError(f"cost: expected one of {COST_SPECS}, got {spec!r}")
    kind, _, arg = spec.strip().partition(":")
    kind = kind.lower()
    if kind == "identity" and not arg:
        return IdentityCost(dim)
    if kind == "diagonal":
        try:
            weights = [float(w) for w in arg.split(",")]
        except ValueError:
            raise InputError(f"cost {spec!r}: diagonal weights must be numbers, e.g. diagonal:1,2") from None
        if len(weights) != dim:
            raise InputError(f"cost {spec!r}: {len(weights)} weights for a {dim}-dimensional shape space")
        return DiagonalCost(weights)
    if kind == "matrix":
        if not files:
            raise InputError(
                f'cost {spec!r}: a matrix is given inline ({{"kind": "matrix", "matrix": [[...]]}}) here, not as a file'
            )
        path = Path(arg)
        if not arg or not path.is_file():
            raise InputError(f"cost {spec!r}: matrix file {arg!r} not found")
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise InputError(f"cost {spec!r}: {path} is not JSON ({exc})") from None
        matrix = np.asarray(data["matrix"] if isinstance(data, dict) and "matrix" in data else data, dtype=float)
        if matrix.shape != (dim, dim):
            raise InputError(f"cost {spec!r}: matrix has shape {matrix.shape}, expected ({dim}, {dim})")
        return MatrixCost(matrix)
    if kind == "swimmer":
        try:
            ratio = float(arg) if arg else 2.0
        except ValueError:
            raise InputError(f"cost {spec!r}: drag ratio must be a number, e.g. swimmer:2") from None
        if not ratio > 0:
            raise InputError(f"cost {spec!r}: drag ratio must be > 0")
        return SwimmerCost(dim + 1, drag_ratio=ratio)
    if kind == "measured" and not arg:
        if measured is None:
            raise InputError(f"cost 'measured' needs a power column in the table (or name a hypothesis: {COST_SPECS})")
        return MeasuredCost(measured)
    raise InputError(f"cost: unknown spec {spec!r}; expected one of {COST_SPECS}")
