"""Limit-cycle model theta(phi) of a rhythmic shape trajectory (paper sec. 4).

Two Fourier series are fitted against phase: theta0(phi) ~ r to the shapes, and omega(phi) ~ dr/dphi =
r_dot / phi_dot to the shape velocities.  The analytic integral of omega is a second estimate of every
non-constant harmonic of the cycle; the two are combined harmonic by harmonic with inverse-variance
weights (the matched filter of sec. 4), the constant term coming from theta0 alone.  The order is chosen by
cross-validation over whole cycles.  The per-phase covariance C(phi) of the offset delta = r - theta(phi)
(used by the step-size rule, eq. 22) is estimated in phase bins and Fourier-smoothed through its Cholesky
factor, so it stays symmetric positive definite.

Fourier coefficients are in gaitlab.fourier's column order: theta(phi) = c_0 + sum_n (c_{2n-1} cos n phi +
c_{2n} sin n phi).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import scipy.linalg

from gaitlab.constants import TWO_PI
from gaitlab.errors import InputError
from gaitlab.fourier import (
    fold_grams,
    fold_labels,
    fourier_derivative_design,
    fourier_design,
    fourier_design_by_recurrence,
    leading_blocks,
    smallest_adequate,
)
from gaitlab.phase import cycle_groups

_CV_SAMPLES = 60_000  # LimitCycle order selection uses at most about this many (strided) samples
_ORDERS_PER_SOLVE = 5  # LimitCycle._select solves this many orders' held-out fits together (padded)
_MIN_RATE_FRACTION = 0.1  # samples with phase_rate below this fraction of its median are left out of omega


def _integral_coefficients(omega: np.ndarray) -> np.ndarray:
    """Coefficients (..., p, m) of the antiderivative of a Fourier series (constant term dropped -> 0):
    a cos n phi + b sin n phi integrates to (-b/n) cos n phi + (a/n) sin n phi."""
    order = (omega.shape[-2] - 1) // 2
    n = np.arange(1, order + 1)[:, None]
    out = np.zeros_like(omega)
    out[..., 1::2, :] = -omega[..., 2::2, :] / n
    out[..., 2::2, :] = omega[..., 1::2, :] / n
    return out


def _integral_variances(var_omega: np.ndarray) -> np.ndarray:
    """Variances of `_integral_coefficients` (the constant, which it does not estimate, gets inf)."""
    order = (var_omega.shape[-2] - 1) // 2
    n2 = (np.arange(1, order + 1) ** 2)[:, None]
    out = np.full_like(var_omega, np.inf)
    out[..., 1::2, :] = var_omega[..., 2::2, :] / n2
    out[..., 2::2, :] = var_omega[..., 1::2, :] / n2
    return out


def _cluster_variance(X: np.ndarray, resid: np.ndarray, groups: np.ndarray, gram_inv: np.ndarray) -> np.ndarray:
    """Cluster-robust (sandwich) variance of least-squares coefficients, clusters = cycles: (p, m).

    Residuals within a cycle are correlated (slow shape noise), so the i.i.d. formula sigma^2 (X^T X)^-1
    would understate the variance of theta0 relative to that of the integrated omega."""
    starts = np.concatenate([[0], np.flatnonzero(np.diff(groups)) + 1])  # groups are contiguous runs
    n_groups = len(starts)
    p, m = X.shape[1], resid.shape[1]
    u = np.empty((n_groups, p, m))
    for j in range(m):  # loop over shape dimensions only
        u[:, :, j] = np.add.reduceat(X * resid[:, j : j + 1], starts, axis=0) @ gram_inv.T
    correction = n_groups / max(n_groups - 1, 1)
    return correction * np.sum(u**2, axis=0)


def _as_phase_rate(phase_rate: npt.ArrayLike, n: int) -> np.ndarray:
    rate = np.asarray(phase_rate, dtype=float)
    if rate.ndim == 0:
        rate = np.full(n, float(rate))
    if rate.shape != (n,):
        raise InputError(f"phase_rate must be a scalar or shape ({n},), got shape {rate.shape}")
    bad = np.flatnonzero(~np.isfinite(rate))
    if len(bad):
        raise InputError(f"phase_rate must be finite; rows {bad[0]}..{bad[-1]} are not")
    if not np.median(rate) > 0:
        raise InputError(f"phase_rate must be positive on the whole (median {np.median(rate):.3g})")
    return rate


class LimitCycle:
    """Limit cycle theta(phi) from theta0 (fit to r) and the integral of omega (fit to dr/dphi), matched-filtered.

    Parameters
    ----------
    order : Fourier order; None chooses it by cross-validation over cycles (orders 1..max_order).
    max_order : largest order considered when `order` is None.
    covariance_bins : number of phase bins for C(phi); None picks from the data (8..32).
    covariance_order : Fourier order used to smooth the Cholesky factor of C(phi) across bins; None -> bins//6.

    Learned: `order_`, `coefficients_` (2K+1, d) combined, `theta0_coefficients_`, `omega_coefficients_`,
    `coefficient_variances_` (theta0 and integral-of-omega variances), `phase_rate_` (mean dphi/dt),
    `residual_std_` (d,) of r - theta(phi), `rate_residual_std_` (d,) of dr/dphi - theta'(phi),
    `cv_errors_`, `covariance_bins_`, `covariance_coefficients_`, `rate_excluded_fraction_` (samples left
    out of the omega fit because their phase rate is below 10 % of its median: reversals, pauses).
    """

    def __init__(
        self,
        order: int | None = None,
        max_order: int = 30,
        covariance_bins: int | None = None,
        covariance_order: int | None = None,
    ) -> None:
        self.order = order
        self.max_order = max_order
        self.covariance_bins = covariance_bins
        self.covariance_order = covariance_order

    # ------------------------------------------------------------------ fitting
    def fit(
        self, phase: npt.ArrayLike, r: npt.ArrayLike, r_dot: npt.ArrayLike, phase_rate: npt.ArrayLike
    ) -> LimitCycle:
        """Fit theta(phi) (sec. 4): phase (n,) wrapped or unwrapped, r and r_dot (n, d), phase_rate dphi/dt."""
        phase = np.asarray(phase, dtype=float)
        if phase.ndim != 1:
            raise InputError(f"phase must be 1-D (n,), got shape {phase.shape}")
        n = len(phase)
        r = np.asarray(r, dtype=float)
        r_dot = np.asarray(r_dot, dtype=float)
        if r.ndim == 1:
            r = r[:, None]
        if r_dot.ndim == 1:
            r_dot = r_dot[:, None]
        for name, arr in (("r", r), ("r_dot", r_dot)):
            if arr.shape[0] != n or arr.ndim != 2:
                raise InputError(f"{name} must have shape ({n}, d) to match phase, got {arr.shape}")
        if r.shape != r_dot.shape:
            raise InputError(f"r {r.shape} and r_dot {r_dot.shape} must have the same shape")
        for name, arr in (("phase", phase), ("r", r), ("r_dot", r_dot)):
            bad = ~np.isfinite(arr.reshape(n, -1)).all(axis=1)
            if bad.any():
                rows = np.flatnonzero(bad)
                raise InputError(f"{name} has non-finite values in rows {rows[0]}..{rows[-1]}")
        rate = _as_phase_rate(phase_rate, n)
        # omega needs dr/dphi = r_dot / phase_rate: leave out reversals and pauses (rate < 10 % of typical)
        use = rate > _MIN_RATE_FRACTION * np.median(rate)
        y = np.where(use[:, None], r_dot / np.where(use, rate, 1.0)[:, None], 0.0)
        groups = cycle_groups(phase)
        n_cycles = int(groups.max()) + 1
        if self.order is None:
            if n_cycles < 4:  # cross-validation leaves whole cycles out: 3 full cycles and the partial ends
                raise InputError(
                    f"the data span {np.ptp(phase) / TWO_PI:.1f} cycles of phase; choosing the cycle's Fourier "
                    "order needs at least 3 (record more cycles, or pass order= explicitly)"
                )
            max_order = int(min(self.max_order, max((n // 8 - 1) // 2, 1)))
            s = slice(None, None, max(1, n // _CV_SAMPLES))  # order selection on a strided subsample
            self.order_, self.cv_errors_ = self._select(phase[s], r[s], y[s], use[s], groups[s], max_order)
        else:
            if int(self.order) < 1:
                raise InputError(f"order must be >= 1, got {self.order}")
            self.order_, self.cv_errors_ = int(self.order), None
        if n < 2 * (2 * self.order_ + 1):
            raise InputError(
                f"{n} samples are too few for Fourier order {self.order_} (need >= {2 * (2 * self.order_ + 1)})"
            )
        if use.sum() < 2 * (2 * self.order_ + 1):
            raise InputError(f"only {int(use.sum())} samples have a usable phase_rate (> 10 % of its median)")
        phi = np.mod(phase, TWO_PI)
        X = fourier_design(phi, self.order_)
        gram_inv = np.linalg.pinv(X.T @ X)
        theta0 = gram_inv @ (X.T @ r)
        var0 = _cluster_variance(X, r - X @ theta0, groups, gram_inv)
        Xu = X[use]
        gram_inv_u = np.linalg.pinv(Xu.T @ Xu)
        omega = gram_inv_u @ (Xu.T @ y[use])
        var_w = _cluster_variance(Xu, y[use] - Xu @ omega, groups[use], gram_inv_u)
        self.theta0_coefficients_ = theta0
        self.omega_coefficients_ = omega
        self.coefficients_, var_int = self._combine(theta0, omega, var0, var_w)
        self.coefficient_variances_ = {"theta0": var0, "integral": var_int}
        self.phase_rate_ = float(np.mean(rate))
        self.dim_ = r.shape[1]
        self.residual_std_ = np.std(r - X @ self.coefficients_, axis=0)
        self.rate_residual_std_ = np.std(
            y[use] - fourier_derivative_design(phi[use], self.order_) @ self.coefficients_, axis=0
        )
        self.rate_excluded_fraction_ = float(1.0 - use.mean())
        self._fit_covariance(phi, r - X @ self.coefficients_)
        return self

    @staticmethod
    def _combine(theta0, omega, var0, var_w):
        """Matched filter: inverse-variance average of theta0 and integral(omega), harmonic by harmonic."""
        integral = _integral_coefficients(omega)
        var_int = _integral_variances(var_w)
        w0 = 1.0 / np.maximum(var0, 1e-300)
        w1 = np.where(np.isfinite(var_int), 1.0 / np.maximum(var_int, 1e-300), 0.0)
        return (w0 * theta0 + w1 * integral) / (w0 + w1), var_int

    def _select(self, phase, r, y, use, groups, max_order):
        """Order by cross-validation over blocks of cycles of the matched-filter estimate, scored on held-out
        r and dr/dphi (samples `use` only), each normalized by its variance (i.i.d. variances inside the CV).

        Several orders and every fold at once: order k's normal equations are the leading 2k+1 block of the
        largest order's, solved as that block padded with the identity (``leading_blocks``), and the derivative
        design's Gram matrices are the weighted design's, permuted and scaled by the harmonic numbers."""
        phi = np.mod(phase, TWO_PI)
        folds = fold_labels(groups, 5)
        n_folds = int(folds.max()) + 1
        X = fourier_design_by_recurrence(phi, max_order)
        d = r.shape[1]
        if use.all():  # one pass: the rate's weights are all 1, so its Gram matrices are the shapes'
            G, B, YY2, counts = fold_grams(X, np.concatenate([r, y], axis=1), folds, n_folds, None)
            Br, By, RR, YY, Gw, counts_y = B[..., :d], B[..., d:], YY2[:, :d], YY2[:, d:], G, counts
        else:
            G, Br, RR, counts = fold_grams(X, r, folds, n_folds, None)
            Gw, By, YY, counts_y = fold_grams(X, y, folds, n_folds, use.astype(float))
        # d/dphi of column 2n-1 (cos) is -n x column 2n (sin), of column 2n n x column 2n-1; the constant's is 0
        P = 2 * max_order + 1
        harmonic = np.arange(1, max_order + 1, dtype=float)
        source, factor = np.zeros(P, dtype=int), np.zeros(P)
        source[1::2], factor[1::2] = np.arange(2, P, 2), -harmonic
        source[2::2], factor[2::2] = np.arange(1, P, 2), harmonic
        GD = factor[:, None] * factor[None, :] * Gw[:, source][:, :, source]  # held-out dr/dphi error: D^T D
        BD = factor[:, None] * By[:, source]  # D^T y
        scale_r = np.maximum(r.var(axis=0), 1e-300)
        scale_y = np.maximum(y[use].var(axis=0), 1e-300)
        errors = np.full((max_order + 1, n_folds), np.nan)
        ntr = (counts.sum() - counts)[None, :, None]
        ntr_y = (counts_y.sum() - counts_y)[None, :, None]
        G_train, Gw_train, Br_train, By_train = G.sum(0) - G, Gw.sum(0) - Gw, Br.sum(0) - Br, By.sum(0) - By
        for first in range(1, max_order + 1, _ORDERS_PER_SOLVE):  # a few orders per solve: padding costs little
            orders = np.arange(first, min(first + _ORDERS_PER_SOLVE, max_order + 1))
            sizes = 2 * orders + 1
            P = int(sizes[-1])
            inside = np.arange(P) < sizes[:, None]  # (orders, P)
            gi = np.linalg.inv(leading_blocks(G_train[:, :P, :P], sizes))  # (orders, folds, P, P)
            giw = gi if Gw is G else np.linalg.inv(leading_blocks(Gw_train[:, :P, :P], sizes))
            b0 = np.where(inside[:, None, :, None], Br_train[None, :, :P], 0.0)
            bw = np.where(inside[:, None, :, None], By_train[None, :, :P], 0.0)
            t0, om = gi @ b0, giw @ bw  # zero beyond each order's columns
            s0 = (RR.sum(0) - RR - np.einsum("kfpm,kfpm->kfm", t0, b0)) / np.maximum(ntr - sizes[:, None, None], 1)
            sw = (YY.sum(0) - YY - np.einsum("kfpm,kfpm->kfm", om, bw)) / np.maximum(ntr_y - sizes[:, None, None], 1)
            var0 = np.diagonal(gi, axis1=-2, axis2=-1)[..., None] * s0[:, :, None, :]
            varw = np.diagonal(giw, axis1=-2, axis2=-1)[..., None] * sw[:, :, None, :]
            theta, _ = self._combine(t0, om, var0, varw)  # zero beyond each order's columns, as t0 and om
            fit_r = np.einsum("kfpm,kfpm->kfm", theta, G[:, :P, :P] @ theta)
            fit_y = np.einsum("kfpm,kfpm->kfm", theta, GD[:, :P, :P] @ theta)
            sse_r = RR - 2 * np.einsum("kfpm,fpm->kfm", theta, Br[:, :P]) + fit_r
            sse_y = YY - 2 * np.einsum("kfpm,fpm->kfm", theta, BD[:, :P]) + fit_y
            errors[orders] = (
                np.sum(sse_r / scale_r, axis=-1) / counts + np.sum(sse_y / scale_y, axis=-1) / np.maximum(counts_y, 1)
            ) / (2 * d)
        return smallest_adequate(errors), errors.mean(axis=1)

    def _fit_covariance(self, phi: np.ndarray, delta: np.ndarray) -> None:
        """Per-bin covariance of delta about the bin mean, Cholesky factor smoothed by a Fourier series."""
        n, d = delta.shape
        bins = self.covariance_bins
        if bins is None:
            bins = int(np.clip(n // (10 * (d + 1) ** 2), 8, 32))
        bins = int(bins)
        if bins < 3:
            raise InputError(f"covariance_bins must be >= 3, got {bins}")
        label = np.minimum((phi / TWO_PI * bins).astype(int), bins - 1)
        counts = np.bincount(label, minlength=bins)
        if counts.min() < d + 1:
            raise InputError(
                f"phase bin {int(np.argmin(counts))} of {bins} holds {counts.min()} samples; "
                f"need >= {d + 1} for a {d}x{d} covariance (fewer covariance_bins or more data)"
            )
        members = (label == np.arange(bins)[:, None]).astype(float)  # (bins, n): per-bin sums as one product
        means = members @ delta / counts[:, None]
        centred = delta - means[label]
        outer = (members @ (centred[:, :, None] * centred[:, None, :]).reshape(n, d * d)).reshape(bins, d, d)
        cov = outer / (counts - 1)[:, None, None]
        floor = 1e-9 * max(float(np.mean(np.trace(cov, axis1=1, axis2=2))) / d, 1e-300)
        chol = np.linalg.cholesky(cov + floor * np.eye(d))
        centres = (np.arange(bins) + 0.5) * TWO_PI / bins
        k = self.covariance_order if self.covariance_order is not None else max(bins // 6, 1)
        k = int(min(k, (bins - 1) // 2))
        X = fourier_design(centres, k)
        tril = np.tril_indices(d)
        coef = scipy.linalg.lstsq(X, chol[:, tril[0], tril[1]])[0]
        self.covariance_bins_ = bins
        self.covariance_bin_values_ = cov
        self.covariance_coefficients_ = coef
        self._covariance_floor = floor
        self._tril = tril

    # ------------------------------------------------------------------ evaluation
    def _check(self) -> None:
        if not hasattr(self, "coefficients_"):
            raise InputError("LimitCycle is not fitted; call fit(phase, r, r_dot, phase_rate) first")

    def shape(self, phi: npt.ArrayLike) -> np.ndarray:
        """theta(phi) -> (..., d)."""
        self._check()
        return fourier_design(phi, self.order_) @ self.coefficients_

    def derivative(self, phi: npt.ArrayLike) -> np.ndarray:
        """d theta / d phi -> (..., d) (analytic derivative of the series)."""
        self._check()
        return fourier_derivative_design(phi, self.order_) @ self.coefficients_

    def offset(self, phase: npt.ArrayLike, r: npt.ArrayLike) -> np.ndarray:
        """delta = r - theta(phase) -> (n, d)."""
        r = np.asarray(r, dtype=float)
        theta = self.shape(phase)
        if r.shape != theta.shape:
            raise InputError(f"r must have shape {theta.shape} to match phase, got {r.shape}")
        return r - theta

    def covariance(self, phi: npt.ArrayLike) -> np.ndarray:
        """Noise covariance C(phi) of delta -> (..., d, d), symmetric positive definite."""
        self._check()
        phi = np.asarray(phi, dtype=float)
        k = (self.covariance_coefficients_.shape[0] - 1) // 2
        values = fourier_design(phi, k) @ self.covariance_coefficients_
        d = self.dim_
        L = np.zeros(phi.shape + (d, d))
        L[..., self._tril[0], self._tril[1]] = values
        return L @ np.swapaxes(L, -1, -2) + self._covariance_floor * np.eye(d)
