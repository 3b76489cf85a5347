"""The power's speed exponent k, estimated from a power column (a body that is only nearly geometric).

A body whose power is homogeneous of degree k in the shape velocity has ``P^(2/k) = r_dot^T M(r) r_dot``
exactly (k = 2 is the viscous swimmer's eq. 2; quadratic drag gives k = 3), and its rate-independent cost is
the time at unit power ``s = integral P^(1/k) dt = integral sqrt(r_dot^T M r_dot) dt`` (gaitlab.power). So
the metric regression of eq. 24 fitted to ``P^(2/k)`` in place of P gives a model cost of unchanged form
and the efficiency's exact gradient (gaitlab.efficiency) carries over as it is.

k is identified by the homogeneity: the exploration noise moves the shape velocity over a range of speeds
in every phase bin, and only the right k makes ``P^(2/k)`` a quadratic form in ``r_dot`` (no constant or
linear term, unlike the free blocks of eq. 24 that would absorb a wrong k locally). Per phase bin (the
binned ridge engine of gaitlab.connection, all candidate k in one batched solve) ``P^(2/k)`` is regressed
on the homogeneous design ``[1, (r_dot (x^) r_dot), delta (x) (r_dot (x^) r_dot)]`` (the intercept only
for the engine's centring), and k is chosen by the Box-Cox profile likelihood of the transformation
``P -> P^(2/k)`` (Box & Cox 1964):

    l(k) = -(n/2) log(SSE_k / (lambda^2 n)) + (lambda - 1) sum log P,      lambda = 2/k,

maximized on a grid and refined by a parabola through the best three points. The interval is the
likelihood-ratio set ``2 (l_max - l(k)) <= chi2_1(level)``, with the samples counted once (each sample
lies in ~window/bin-width phase bins) but otherwise treated as independent, so it is narrower than it
should be where the power's residuals are correlated in time. Only positive powers enter (a signed power
is first made effective by the cost's negative-work rule, gaitlab.power).
"""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from gaitlab.connection import check_samples, fit_binned_regression, min_cycles
from gaitlab.errors import InputError

__all__ = ["EXPONENT_GRID", "PowerExponent", "homogeneous_features", "homogeneous_unknowns", "check_exponent"]

RIDGE = 1e-6  # per sample on standardized columns: fixed, so every candidate k is fitted alike (a ridge chosen
# by the total held-out error of all columns would follow the wrong k's and bias the comparison)
EXPONENT_GRID = tuple(np.round(np.arange(1.5, 4.51, 0.125), 6))  # candidate k (25 columns of one solve)


def check_exponent(value: Any, name: str = "power_exponent") -> float:
    """A power exponent k: a finite number in [1.25, 6]."""
    k = float(value) if isinstance(value, numbers.Real) and not isinstance(value, bool) else np.nan
    if not np.isfinite(k) or not 1.25 <= k <= 6.0:
        raise InputError(
            f"{name} must be a number in [1.25, 6] (the power's degree in the shape velocity; "
            f"2 = viscous, 3 = quadratic drag); got {value!r}"
        )
    return k


def homogeneous_features(delta: NDArray, r_dot: NDArray) -> NDArray:
    """Rows ``[1, quad, delta (x) quad]`` with quad the upper-triangular products of r_dot (i <= j), written
    into one array (no per-block temporaries)."""
    d = r_dot.shape[-1]
    i, j = np.triu_indices(d)
    t = i.size
    lead = r_dot.shape[:-1]
    out = np.empty(lead + (1 + t + d * t,))
    out[..., 0] = 1.0
    quad = np.multiply(r_dot[..., i], r_dot[..., j], out=out[..., 1 : 1 + t])
    np.multiply(delta[..., :, None], quad[..., None, :], out=out[..., 1 + t :].reshape(lead + (d, t)))
    return out


def homogeneous_unknowns(d: int) -> int:
    t = d * (d + 1) // 2
    return 1 + t + d * t


class PowerExponent:
    """Estimator of the power's speed exponent k (module docstring).

    Settings: ``grid`` (candidate exponents, increasing), ``level`` (of the likelihood-ratio interval).
    Learned: ``exponent_``, ``interval_`` (low, high; a bound at the grid's end means "at least/most"),
    ``profile_`` (grid -> log-likelihood per sample), ``samples_`` (positive powers used).
    """

    TARGET_PER_UNKNOWN = 3.0
    MIN_PER_UNKNOWN = 1.5

    def __init__(self, grid: tuple[float, ...] = EXPONENT_GRID, level: float = 0.95) -> None:
        self.grid = grid
        self.level = level

    def fit(self, phase: NDArray, r: NDArray, r_dot: NDArray, power: NDArray, cycle: Any) -> PowerExponent:
        grid = np.asarray(self.grid, dtype=float)
        if grid.ndim != 1 or grid.size < 3 or np.any(np.diff(grid) <= 0) or grid[0] <= 1.0:
            raise ValueError(f"PowerExponent: grid must hold >= 3 increasing exponents > 1; got {self.grid!r}")
        if not 0.5 < self.level < 1:
            raise ValueError(f"PowerExponent: level must be in (0.5, 1); got {self.level!r}")
        phase = check_samples("phase", np.reshape(phase, (-1, 1)), np.size(phase))[:, 0]
        n = phase.size
        r = check_samples("r", r, n)
        d = r.shape[1]
        r_dot = check_samples("r_dot", r_dot, n, d)
        power = check_samples("power", np.reshape(power, (-1, 1)), n)[:, 0]
        keep = power > 0
        if keep.sum() < 0.5 * n:
            raise ValueError(
                f"PowerExponent: only {keep.sum()} of {n} power samples are positive; the exponent "
                "is fitted to the positive (dissipative) power"
            )
        phase, r, r_dot, power = phase[keep], r[keep], r_dot[keep], power[keep]
        log_p = np.log(power)
        designs: dict = {}  # the two passes bin the same samples alike: their design is built once

        def design(centres, m_idx, n_idx):
            key = (centres.tobytes(), m_idx.tobytes(), n_idx.tobytes())
            if key not in designs:
                designs[key] = homogeneous_features(r[n_idx] - cycle.shape(centres)[m_idx], r_dot[n_idx])
            return designs[key]

        def profile(ks: NDArray) -> NDArray:
            """Per-sample Box-Cox log-likelihood at each candidate k (all in one batched fit)."""
            lam = 2.0 / ks
            targets = power[:, None] ** lam[None, :]
            scale = np.sqrt(np.mean(targets**2, axis=0))
            targets = targets / scale  # comparable columns for the shared ridge
            fit = fit_binned_regression(
                phase,
                targets,
                design,
                homogeneous_unknowns(d),
                phase_bins=None,
                window=None,
                smoothing_order=0,
                ridge=RIDGE,
                groups=None,
                target_per_unknown=self.TARGET_PER_UNKNOWN,
                min_per_unknown=self.MIN_PER_UNKNOWN,
                min_cycles=min_cycles(d),
                label=f"PowerExponent (d={d})",
                diagnostics=False,
            )
            counts = fit.samples_per_bin.astype(float)
            sse = np.sum(fit.residuals**2 * counts[:, None], axis=0) * scale**2  # over (bin, sample) pairs
            # the pairs' average, so each sample counts once (a sample lies in ~window / bin width bins)
            return -0.5 * np.log(np.maximum(sse, 1e-300) / (lam**2 * counts.sum())) + (lam - 1.0) * log_p.mean()

        coarse = profile(grid)
        best = int(np.argmax(coarse))
        step = grid[min(best + 1, grid.size - 1)] - grid[max(best - 1, 0)]
        near = np.linspace(max(grid[0], grid[best] - 0.5 * step), min(grid[-1], grid[best] + 0.5 * step), 17)
        ks = np.concatenate([grid, near])
        loglik = np.concatenate([coarse, profile(near)])
        ks, first = np.unique(np.round(ks, 9), return_index=True)  # sorted, a shared point once
        loglik = loglik[first]
        self.profile_ = dict(zip(ks.tolist(), loglik.tolist(), strict=True))
        best = int(np.argmax(loglik))
        k_hat = float(ks[best])
        if 0 < best < ks.size - 1:  # parabola through the best three points
            (x0, x1, x2), (y0, y1, y2) = ks[best - 1 : best + 2], loglik[best - 1 : best + 2]
            a = ((y2 - y1) / (x2 - x1) - (y1 - y0) / (x1 - x0)) / (x2 - x0)
            if a < 0:
                b = (y1 - y0) / (x1 - x0) - a * (x0 + x1)
                k_hat = float(np.clip(-b / (2 * a), x0, x2))
        grid = ks
        fine = np.linspace(grid[0], grid[-1], 601)
        curve = np.interp(fine, grid, loglik)
        top = max(float(np.interp(k_hat, grid, loglik)), float(loglik.max()))
        inside = 2.0 * keep.sum() * (top - curve) <= stats.chi2.ppf(self.level, 1)
        inside |= np.abs(fine - k_hat) <= 0.5 * (fine[1] - fine[0])
        self.exponent_ = k_hat
        self.interval_ = (float(fine[inside].min()), float(fine[inside].max()))
        self.samples_ = int(keep.sum())
        return self

    def to_dict(self) -> dict:
        return {
            "value": self.exponent_,
            "interval": list(self.interval_),
            "level": self.level,
            "fitted": True,
            "method": "Box-Cox profile likelihood of P^(2/k) as a quadratic form in r_dot per phase bin",
            "samples": self.samples_,
        }
