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

Tracking noise (``fit(..., noise=(var_r, var_r_dot))``, gaitlab.tracking_noise; LocalModel passes the level
its connection is corrected for). White noise on the recorded shapes enters the regressors (delta and,
through the derivative filter, r_dot), not the power: least squares then attenuates the quadratic form and
the profile prefers the k whose P^(2/k) varies least with the shape velocity. The fit is corrected as the
connection is (errors in variables, adjusted least squares): every column is a monomial in z = (delta,
r_dot), so every entry of X^T X is one, and its noise-free value has the unbiased estimate ``sum_n prod_c
He_{e_c}(z_nc; s_c)`` (He_e the Hermite polynomial of variance s_c: E[He_e(z + u; s)] = z^e for u ~ N(0, s);
`hermite_gram`), with the connection's reliability floor (gaitlab.connection.reliability_floor) on
directions the noise swamps; the profile's SSE is the corrected one, ``y^T y - 2 beta^T X^T y + beta^T G_hat
beta`` at the corrected beta (the residual against the noise-free regressors). Measured on the 3-link
swimmer at 0.03 rad (RESULTS.md, ## Beyond the ideal swimmer): at a pair start k = 1.82-1.95 for a k = 2 body
and 2.73-2.92 for k = 3 at 30 samples per cycle (1.84-1.85, 2.75-2.79 at 200) where least squares gives
4.2-4.5 (the grid's top); not unbiased, and on the larger gaits an optimization commands (halfway to the
optimum and at it, 3 seeds each) it sits at the grid's floor 1.5 where least squares sits at its top 4.5,
both intervals excluding 2. What limits it: the off-cycle shape velocity that identifies k (RMS 0.066-0.072 rad per unit
time at 30 samples per cycle) is no larger than the velocity estimate's error, the tracking noise through the
filter (0.048) plus the filter's own smoothing of the exploration noise (0.055-0.060, there on a clean
recording too, where the simulator's velocity columns are used instead). X^T y is left as observed: with the
squared columns' noise shift removed as well (unbiased for white noise alone: k = 1.96-2.12 and 2.94-3.17 on
synthetic powers with white regressor noise) the simulated recordings give 3.2-4.5.
"""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats

from gaitlab.connection import check_samples, fit_binned_regression, min_cycles, reliability_floor
from gaitlab.errors import InputError

__all__ = [
    "EXPONENT_GRID",
    "PowerExponent",
    "homogeneous_features",
    "homogeneous_unknowns",
    "check_exponent",
    "hermite_gram",
]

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


def homogeneous_exponents(d: int) -> NDArray:
    """(p, 2d) the exponents of each column of `homogeneous_features` in z = (delta, r_dot)."""
    i, j = np.triu_indices(d)
    quad = np.zeros((i.size, 2 * d), dtype=int)
    np.add.at(quad, (np.arange(i.size), d + i), 1)
    np.add.at(quad, (np.arange(i.size), d + j), 1)
    shifted = np.repeat(quad[None], d, axis=0)
    shifted[np.arange(d), :, np.arange(d)] += 1
    return np.concatenate([np.zeros((1, 2 * d), dtype=int), quad, shifted.reshape(-1, 2 * d)])


def _hermite(z: NDArray, s: NDArray, order: int) -> NDArray:
    """(n, c, order + 1) He_e(z; s) for e = 0..order: He_0 = 1, He_1 = z, He_{e+1} = z He_e - e s He_{e-1}."""
    out = np.empty(z.shape + (order + 1,))
    out[..., 0] = 1.0
    out[..., 1] = z
    for e in range(1, order):
        out[..., e + 1] = z * out[..., e] - e * s * out[..., e - 1]
    return out


def hermite_gram(z: NDArray, exponents: NDArray, variances: NDArray, groups: NDArray, n_groups: int) -> NDArray:
    """(n_groups, p, p) unbiased estimates of the noise-free normal matrices sum_n x(z_n) x(z_n)^T of a design
    whose columns are the monomials ``prod_c z_c^exponents[k, c]``, from z observed with independent Gaussian
    noise of ``variances`` (c,): entry (k, l) is ``sum_n prod_c He_{e_kc + e_lc}(z_nc; s_c)``, summed over the
    rows of each group (module docstring)."""
    p = exponents.shape[0]
    a, b = np.triu_indices(p)
    pair = exponents[a] + exponents[b]  # (entries, c)
    used = pair.max(axis=0)
    H = _hermite(z, np.asarray(variances, float), int(used.max()))
    out = np.zeros((n_groups, a.size))
    for g in range(n_groups):
        rows = groups == g
        prod = np.ones((int(rows.sum()), a.size))
        for c in np.flatnonzero(used):
            prod *= H[rows, c][:, pair[:, c]]
        out[g] = prod.sum(axis=0)
    gram = np.zeros((n_groups, p, p))
    gram[:, a, b] = out
    gram[:, b, a] = out
    return gram


class PowerExponent:
    """Estimator of the power's speed exponent k (module docstring).

    Settings: ``grid`` (candidate exponents, increasing), ``level`` (of the likelihood-ratio interval).
    Learned: ``exponent_``, ``interval_`` (low, high; a bound at the grid's end means "at least/most"),
    ``profile_`` (grid -> log-likelihood per sample), ``samples_`` (positive powers used), ``noise_corrected_``
    (whether the fit was corrected for tracking noise).
    """

    TARGET_PER_UNKNOWN = 3.0
    MIN_PER_UNKNOWN = 1.5

    def __init__(self, grid: tuple[float, ...] = EXPONENT_GRID, level: float = 0.95) -> None:
        self.grid = grid
        self.level = level

    def fit(
        self,
        phase: NDArray,
        r: NDArray,
        r_dot: NDArray,
        power: NDArray,
        cycle: Any,
        noise: tuple[ArrayLike, ArrayLike] | None = None,
    ) -> PowerExponent:
        """Fit k. ``noise`` (var_r, var_r_dot), (d,) or scalars: variances of white tracking noise on r and on
        r_dot (independent at a sample), for the errors-in-variables correction (module docstring)."""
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
        variances = None
        if noise is not None:
            variances = np.concatenate([np.broadcast_to(np.asarray(v, float), (d,)) for v in noise])
            if not np.all(np.isfinite(variances)) or np.any(variances < 0):
                raise ValueError(f"PowerExponent: noise variances must be finite and >= 0; got {noise!r}")
            if not np.any(variances > 0):
                variances = None
        designs: dict = {}  # the two passes bin the same samples alike: their design is built once
        corrected: dict = {}  # (bin index, corrected normal matrices) of a design, under tracking noise

        def design(centres, m_idx, n_idx):
            key = (centres.tobytes(), m_idx.tobytes(), n_idx.tobytes())
            if key not in designs:
                delta = r[n_idx] - cycle.shape(centres)[m_idx]
                designs[key] = homogeneous_features(delta, r_dot[n_idx])
                if variances is not None:
                    z = np.concatenate([delta, r_dot[n_idx]], axis=1)
                    gram = hermite_gram(z, homogeneous_exponents(d), variances, m_idx, centres.size)
                    corrected[key] = (m_idx, n_idx, designs[key], gram)
            if variances is not None:  # the system of the fit being made, for corrected_sse
                corrected["last"] = corrected[key]
            return designs[key]

        def corrected_sse(targets: NDArray) -> NDArray:
            """(q,) the errors-in-variables fit's SSE against the noise-free regressors, summed over bins."""
            m_idx, n_idx, X, G_hat = corrected["last"]
            M, p = G_hat.shape[0], X.shape[1]
            Y = targets[n_idx]
            G = np.zeros((M, p, p))
            b = np.zeros((M, p, Y.shape[1]))
            yy = np.zeros((M, Y.shape[1]))
            for m in range(M):
                rows = m_idx == m
                G[m] = X[rows].T @ X[rows]
                b[m] = X[rows].T @ Y[rows]
                yy[m] = np.sum(Y[rows] ** 2, axis=0)
            n_m = G[:, 0, 0]
            mean = G[:, 0, :] / n_m[:, None]
            scale = np.sqrt(np.maximum(np.einsum("mii->mi", G) / n_m[:, None] - mean**2, 0.0))
            scale[scale <= 1e-12 * max(scale.max(), 1e-300)] = 1.0
            scale[:, 0] = 1.0
            outer = scale[:, :, None] * scale[:, None, :]
            Gs, Hs, bs = G / outer, G_hat / outer, b / scale[:, :, None]
            Hs = Hs + reliability_floor(Gs, Hs, n_m)
            system = Hs.copy()
            idx = np.arange(1, p)
            system[:, idx, idx] += RIDGE * n_m[:, None]
            beta = np.linalg.solve(system, bs)
            sse = yy - 2 * np.einsum("mpq,mpq->mq", beta, bs) + np.einsum("mpq,mpr,mrq->mq", beta, Hs, beta)
            return np.maximum(sse, 1e-300).sum(axis=0)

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
            if variances is None:
                sse = np.sum(fit.residuals**2 * counts[:, None], axis=0) * scale**2  # over (bin, sample) pairs
            else:
                sse = corrected_sse(targets) * scale**2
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
        self.noise_corrected_ = variances is not None
        return self

    def to_dict(self) -> dict:
        return {
            "value": self.exponent_,
            "interval": list(self.interval_),
            "level": self.level,
            "fitted": True,
            "method": "Box-Cox profile likelihood of P^(2/k) as a quadratic form in r_dot per phase bin"
            + (", corrected for tracking noise (errors in variables)" if self.noise_corrected_ else ""),
            "samples": self.samples_,
        }
