"""Per-phase regression of the connection and its shape derivative (paper sec. 5.2, eq. 10-13).

At M evenly spaced phases phi_m the samples whose (wrapped) phase lies within half a window of phi_m are
regressed on the re-centred Taylor expansion of eq. 12,

    xi^k ~ C^k + B^k_j delta^j + A^k_i delta_dot^i + dA^k_ij delta_dot^i delta^j,

with delta = r - theta_m and delta_dot = r_dot - theta_dot_m (theta_dot_m = theta'(phi_m) * phase rate).
Neighbourhoods are chosen by phase window, not by ||r - theta_m|| < delta_max: a phase window guarantees
every bin the same share of the data, and because delta contains the along-cycle offset
theta'(phi_m)(phi_n - phi_m), the regression is local-linear in phase as well as in the off-cycle offset.
The price is a window-width bias in dA along the cycle tangent (delta and delta_dot are collinear along
phase, so the along-phase curvature of C leaks into that component): the default takes as many bins
(8..96, each window one bin wide) as leave ~5 samples per unknown (benchmarks/RESULTS.md, ## Model).
All bins are solved in one batched ridge solve (column-standardized normal equations, intercept not
penalized); the ridge strength is chosen by the error on 3 contiguous held-out blocks of data, walking a
log grid from 1e-3 in the improving direction. The per-bin estimates are smoothed across phase with a
Fourier series whose order is chosen by generalized cross-validation (footnote 3: coefficients at any
phase).

Radial companions (consistency). A Taylor model fitted to a noise cloud of covariance S about the cycle
estimates noise-averaged coefficients: the omitted 1/2 d2A[delta, delta] terms put 1/2 d2A : S into C and A
and the cubic ones into B (measured: model efficiency 0.6 % low at default noise, the bias growing as
noise^2 and not with the data). The connection's design therefore also carries q X_k for the columns
X_k = 1, delta, delta_dot, with q = delta^T S_m^-1 delta (S_m the bin's second moment of delta,
`bin_precision`): for Gaussian offsets the least-squares projection of any even (odd) Taylor remainder on
(X_k, q X_k) has no component left at delta = 0, so C, B and A are the values on the cycle to the next
order. q vanishes on the cycle, so the efficiency code (C, B, A, dA) is unchanged; `predict` includes them.
The companions of B and A cost variance (a factor about (d + 2) / 2): they carry a fixed prior of
RADIAL_PRIOR samples per unknown toward zero (`penalty`), whose share, and the bias it leaves, falls as
1 / n (consistent), while the intercept's companion is free.

Replicates. Per resampling unit (a whole cycle) the fit keeps the unit's leave-one-out influence on every
bin's penalized normal equations (`UnitStatistics`), so `bootstrap_coefficients(weights)` re-weights cycles
without refitting (one step from the fit with the jackknife's covariance, or the exact re-solve with
`exact_replicates=True`).

Measurement noise. `fit(..., noise=(var_r, var_r_dot))` corrects eq. 13's normal matrix for white tracking
noise on r and r_dot (adjusted least squares, `ConnectionRegression.noise_correction`; gaitlab.tracking_noise
estimates the level), with windows EIV_WINDOW_FACTOR times as wide as the default (overlapping, the bins
as many: the corrected solve's small-sample bias) and the ridge EIV_RIDGE; its held-out errors use the
corrected normal matrices (errors against the noise-free regressors). Directions whose signal share the
data do not show (`reliability_floor`) are held at RELIABILITY_Z sampling errors, and its replicates
leave each cycle out exactly with that cycle's own share of the correction (`_corrected_influence`).

The engine (`fit_binned_regression`) is shared with the metric regression (gaitlab.metric).
"""

from __future__ import annotations

from collections import namedtuple
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from threadpoolctl import ThreadpoolController

from gaitlab.constants import TWO_PI
from gaitlab.errors import InputError
from gaitlab.fourier import fourier_design
from gaitlab.phase import cycle_groups

MIN_BINS = 8  # fewest phase bins (and windows no wider than 2 pi / MIN_BINS)
MAX_BINS = 96  # narrower windows cut the window-width bias of dA (see benchmarks)
MAX_DEFAULT_WINDOW = np.pi / 2  # widest phase window chosen automatically for a sparse bin
N_FOLDS = 3
RIDGE_GRID = (0.0, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 1e-1)  # per sample, on standardized columns
RIDGE_START = 4  # the held-out search starts at 1e-3
RIDGE_FLOOR = 1e-12  # keeps "ridge=0" (least squares) solvable
EIV_WINDOW_FACTOR = 10.0  # a noise-corrected fit's windows hold this many times the samples (RESULTS.md)
RELIABILITY_Z = 2.0  # a noise-corrected fit's reliabilities are floored at this many sampling errors
EIV_RIDGE = 1e-5  # ridge of a noise-corrected fit unless set: a held-out choice favours attenuation (RESULTS.md)
RADIAL_PRIOR = 1.0  # prior weight of the radial companions of B and A, in samples per unknown (see penalty)

ConnectionCoefficients = namedtuple("ConnectionCoefficients", "C B A dA")


def count_cycles(phase: np.ndarray) -> float:
    """Cycles covered by a phase record: forward phase increments summed, jumps (trial starts, wraps) skipped."""
    steps = np.angle(np.exp(1j * np.diff(np.asarray(phase, dtype=float))))
    return float(steps[steps > 0].sum() / TWO_PI)


@dataclass(frozen=True)
class BinnedFit:
    """Result of `fit_binned_regression` (per-bin estimates, their Fourier smoothing and diagnostics)."""

    phase_bins: np.ndarray  # (M,) bin centres
    window: float
    bin_coefficients: np.ndarray  # (M, p, q)
    bin_std_errors: np.ndarray | None  # (M, p, q); None, like the other diagnostics, for a coefficients-only fit
    fourier: np.ndarray  # (2K+1, p, q)
    smoothing_order: int
    ridge: float
    cv_scores: dict  # ridge -> normalized held-out SSE
    heldout_r2: np.ndarray | None  # (q,) R^2 of each bin's regression on the blocks left out of its fit
    heldout_r2_mean: np.ndarray | None  # (q,) the same for the per-bin mean alone (the data's template, eq. 17)
    conditioning: np.ndarray | None  # (M,) condition number of the column-standardized design
    residuals: np.ndarray  # (M, q) in-bin residual RMS
    samples_per_bin: np.ndarray  # (M,)
    n_cycles: float
    units: UnitStatistics | None = None  # per-unit sufficient statistics for cheap bootstrap replicates

    def at(self, phi: np.ndarray) -> np.ndarray:
        """Fourier-interpolated coefficients at phi: (..., p, q)."""
        return np.tensordot(fourier_design(phi, self.smoothing_order), self.fourier, axes=1)  # BLAS, not einsum

    def predict(self, phi: np.ndarray, X: np.ndarray) -> np.ndarray:
        """Design rows X (..., p) times the coefficients at their phases phi (...,): (..., q), without the
        coefficients at every phase: sum_f design_f(phi) (X @ fourier_f), one BLAS product of X with all
        Fourier terms' coefficients."""
        F, p, q = self.fourier.shape
        design = fourier_design(phi, self.smoothing_order).reshape(-1, F)
        terms = (X.reshape(-1, p) @ self.fourier.transpose(1, 0, 2).reshape(p, F * q)).reshape(-1, F, q)
        return np.einsum("nf,nfq->nq", design, terms).reshape(X.shape[:-1] + (q,))


def check_samples(name: str, x: np.ndarray, n: int, cols: int | None = None) -> np.ndarray:
    """x as a float (n, cols) matrix of finite values, else ValueError naming `name` and the bad rows."""
    x = np.asarray(x, dtype=float)
    if x.ndim != 2 or (cols is not None and x.shape[1] != cols):
        raise InputError(f"{name}: expected shape (n, {cols if cols is not None else 'd'}), got {x.shape}")
    if x.shape[0] != n:
        raise InputError(f"{name}: {x.shape[0]} rows, but phase has {n}")
    bad = ~np.isfinite(x).reshape(n, -1).all(axis=1)
    if bad.any():
        rows = np.flatnonzero(bad)
        raise InputError(f"{name}: {rows.size} non-finite rows (first rows {rows[:5].tolist()})")
    return x


@dataclass(frozen=True)
class Penalty:
    """Ridge on the column-standardized normal equations: `per_sample[k] * n + absolute[k]` on the
    diagonal of column k (the intercept, k = 0, is free). per_sample is the ridge (floored); absolute is
    the radial companions' prior (see `penalty`)."""

    per_sample: np.ndarray  # (p,)
    absolute: np.ndarray  # (p,)

    def diagonal(self, n: np.ndarray) -> np.ndarray:
        """(..., p - 1) diagonal shift of columns 1..p-1 for bins holding n (...,) samples."""
        return self.per_sample[1:] * np.asarray(n)[..., None] + self.absolute[1:]

    def add_to(self, Gs: np.ndarray, n: np.ndarray) -> np.ndarray:
        """Gs (..., p, p) plus the penalty (a copy)."""
        out = Gs.copy()
        k = np.arange(1, Gs.shape[-1])
        out[..., k, k] += self.diagonal(n)
        return out


def penalty(lam: float, p: int, radial: int) -> Penalty:
    """The ridge lam (floored) on every standardized column, plus a prior of RADIAL_PRIOR samples per
    unknown pulling the radial companions of B and A (the last `radial` columns but the first, the
    intercept's) toward zero. The prior's weight is fixed while the data grow, so its share, and the
    noise-averaging bias it leaves in B and A, falls as 1 / n (consistent), while on a short recording it
    keeps their variance (a factor (d + 2) / 2 and more, free) from swamping the gradient."""
    absolute = np.zeros(p)
    if radial > 1:  # the intercept's companion (first of them) is left free: C's bias is the efficiency's
        absolute[p - radial + 1 :] = RADIAL_PRIOR * p
    return Penalty(per_sample=np.full(p, max(lam, RIDGE_FLOOR)), absolute=absolute)


# The binned fit is thousands of small batched solves, which a multi-threaded OpenBLAS makes about ten times
# slower (measured on 2 cores, d = 8): it runs with single-threaded BLAS, whoever calls it.
_BLAS = ThreadpoolController()


@_BLAS.wrap(limits=1, user_api="blas")
def fit_binned_regression(
    phase: np.ndarray,
    targets: np.ndarray,
    features: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray],
    n_unknowns: int,
    *,
    phase_bins: int | None,
    window: float | None,
    smoothing_order: int | None,
    ridge: float | None,
    groups: np.ndarray | None,
    target_per_unknown: float,
    min_per_unknown: float,
    min_cycles: float,
    label: str,
    diagnostics: bool = True,
    radial: int = 0,
    units: np.ndarray | None = None,
    exact_replicates: bool = False,
    correction: Callable[[np.ndarray], np.ndarray] | None = None,
) -> BinnedFit:
    """Batched per-phase-bin ridge regression of targets (n, q) on features(centres, bin_index, sample_index).

    `features(centres, m_idx, n_idx)` returns the design rows (pairs, p) of the (bin, sample) pairs, given
    the M bin-centre phases.
    Raises ValueError with the number of cycles needed when the record has fewer than `min_cycles` cycles
    (each cycle gives every bin one visit, and successive visits are what vary the off-cycle offset) or
    some bin has fewer than `min_per_unknown * p` samples.
    With ``diagnostics=False`` (a refit with the ridge and smoothing order of an earlier fit, as a bootstrap
    makes) only the coefficients are computed: no held-out blocks, standard errors or conditioning.
    ``radial``: the last `radial` design columns are radial companions (`penalty`); ``units`` (n,) integer
    resampling units: per-unit statistics for replicates (``exact_replicates``: also per-unit Gram
    matrices); ``correction``: G -> G_hat applied to the raw normal matrices before solving (errors in
    variables; the ridge is then EIV_RIDGE unless given, held-out errors those of the corrected system on
    the corrected fold matrices: an estimate of the error against the noise-free design)."""
    if not diagnostics and (ridge is None or smoothing_order is None):
        raise InputError(f"{label}: a fit without diagnostics needs ridge and smoothing_order (an earlier fit's)")
    phase = np.asarray(phase, dtype=float)
    n, p = phase.shape[0], n_unknowns
    q = targets.shape[1]
    cycles = count_cycles(phase)
    per_cycle = n / max(cycles, 1e-12)
    need_n = MIN_BINS * min_per_unknown * p
    need_cycles = int(np.ceil(max(need_n / per_cycle, min_cycles))) if per_cycle > 0 else None
    if round(cycles, 1) < min_cycles or n < need_n:  # rounding: an estimated phase may span 3.97 of 4 cycles
        raise InputError(
            f"{label}: {n} samples over {cycles:.2f} cycles cannot identify {p} unknowns per phase bin "
            f"(at least {min_cycles:g} cycles, and each of {MIN_BINS} bins needs >= {min_per_unknown:g} x {p} "
            f"samples); need at least {need_cycles} cycles at {per_cycle:.0f} samples per cycle"
        )

    M = int(phase_bins) if phase_bins is not None else int(np.clip(n // (target_per_unknown * p), MIN_BINS, MAX_BINS))
    if M < 3:
        raise InputError(f"{label}: phase_bins must be >= 3, got {phase_bins}")
    h = TWO_PI / M
    if window is None:
        w = max(h, min(TWO_PI * target_per_unknown * p / n, TWO_PI / MIN_BINS))
    else:
        w = float(window)
        if not 0.0 < w <= TWO_PI:
            raise InputError(f"{label}: window must be in (0, 2 pi], got {window}")

    psi = np.mod(phase, TWO_PI)

    def pairs(w: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(sample, bin) pairs: bin centres within w/2 of the sample's wrapped phase; samples per bin."""
        first = np.ceil((psi - w / 2) / h)
        cand = first[:, None] + np.arange(int(np.floor(w / h)) + 2)
        ok = cand * h - psi[:, None] <= w / 2 + 1e-12
        if w >= TWO_PI:
            ok &= cand - first[:, None] < M
        n_idx, j = np.nonzero(ok)
        m_idx = np.mod(cand[n_idx, j], M).astype(int)
        return n_idx, m_idx, np.bincount(m_idx, minlength=M)

    n_idx, m_idx, counts = pairs(w)
    # A default window widens where the estimated phase runs fast (few samples per bin there), up to
    # MAX_DEFAULT_WINDOW; a window the caller set is kept as given.
    while window is None and counts.min() < min_per_unknown * p and w < MAX_DEFAULT_WINDOW:
        w = min(MAX_DEFAULT_WINDOW, 1.25 * w * min_per_unknown * p / max(counts.min(), 1))
        n_idx, m_idx, counts = pairs(w)
    if counts.min() < min_per_unknown * p:
        m = int(np.argmin(counts))
        raise InputError(
            f"{label}: phase bin {m} (phase {m * h - w / 2:.2f}..{m * h + w / 2:.2f} rad) has {counts[m]} samples, "
            f"needs >= {min_per_unknown:g} x {p}; record more cycles (about {need_cycles}) or set a wider window"
        )

    # Folds: the given groups, else contiguous blocks of samples (neighbouring cycles are correlated).
    if not diagnostics:
        F, fold = 1, np.zeros(n, dtype=int)
    elif groups is not None:
        g = np.unique(np.asarray(groups), return_inverse=True)[1].ravel()
        F = int(min(N_FOLDS, g.max() + 1))
        fold = g % F
    else:
        F = N_FOLDS
        fold = (np.arange(n) * F) // n
    X = features(np.arange(M) * h, m_idx, n_idx)
    if correction is not None and ridge is None:
        ridge = EIV_RIDGE
    p = X.shape[1]  # the unknowns plus the prior-held radial companions (not counted in the data checks)
    Y = targets[n_idx]
    key = m_idx * F + fold[n_idx]
    order = np.argsort(key, kind="stable")
    key = key[order]
    kc = np.bincount(key, minlength=M * F)
    pos = np.arange(key.size) - np.concatenate(([0], np.cumsum(kc)[:-1]))[key]
    Xp = np.zeros((M * F, max(int(kc.max()), 1), p))
    Yp = np.zeros((M * F, Xp.shape[1], q))
    Xp[key, pos] = X[order]
    Yp[key, pos] = Y[order]
    Xt = Xp.transpose(0, 2, 1)
    G = (Xt @ Xp).reshape(M, F, p, p)
    b = (Xt @ Yp).reshape(M, F, p, q)
    # the system solved: the noise-corrected normal matrix under errors in variables, else G itself
    GZ, bZ = (correction(G), b) if correction is not None else (G, b)
    yy = (Yp**2).sum(axis=1).reshape(M, F, q)
    nf = kc.reshape(M, F).astype(float)

    # Column standardization per bin (centred std of the whole bin); the intercept is not penalized.
    Gt, bt, nt = G.sum(1), b.sum(1), nf.sum(1)
    mean = Gt[:, 0, :] / nt[:, None]
    scale = np.sqrt(np.maximum(np.einsum("mii->mi", Gt) / nt[:, None] - mean**2, 0.0))
    scale[scale <= 1e-12 * max(scale.max(), 1e-300)] = 1.0
    scale[:, 0] = 1.0
    sst = np.maximum(yy.sum((0, 1)) - bt[:, 0].sum(0) ** 2 / nt.sum(), 1e-300)  # (q,) about the mean

    outer = scale[:, :, None] * scale[:, None, :]
    Gts, bts = Gt / outer, bt / scale[:, :, None]
    # the system solved: the data's own normal equations unless noise-corrected (Z = X without instruments)
    Ats, ats = (Gts, bts) if correction is None else (GZ.sum(1) / outer, bZ.sum(1) / scale[:, :, None])
    floor = np.zeros_like(Ats)
    if correction is not None:  # no direction's reliability below its sampling error
        floor = reliability_floor(Gts, Ats, nt)
        Ats = Ats + floor
    if diagnostics:  # each fold's normal equations (noise-corrected, if so), and the solved system of the others
        Gs, bs = GZ / outer[:, None], bZ / scale[:, None, :, None]
        Gtr, btr, ntr = Ats[:, None] - Gs, ats[:, None] - bs, nt[:, None] - nf
        if correction is not None:  # each fold's share of the floor leaves with it
            Gtr = Gtr - floor[:, None] * (nf / nt[:, None])[..., None, None]

    diag = np.arange(1, p)

    def heldout_sse(lam: float) -> np.ndarray:
        """(q,) squared error on each left-out block of the bins fitted on the other blocks."""
        shift = penalty(lam, p, radial).diagonal(ntr)
        Gtr[..., diag, diag] += shift  # penalize in place (no copy of the M x F normal matrices)
        try:
            theta = np.linalg.solve(Gtr, btr)
        finally:
            Gtr[..., diag, diag] -= shift
        sse = (
            yy
            - 2 * np.einsum("mfpq,mfpq->mfq", theta, bs)
            + np.einsum("mfpq,mfpr,mfrq->mfq", theta, Gs, theta, optimize=True)
        )
        return sse.sum((0, 1))

    sse_by_lam: dict = {}
    if ridge is None:
        # Walk the grid from its middle in the improving direction until the error rises (unimodal in lam).
        scores = {}

        def score(i: int) -> float:
            lam = RIDGE_GRID[i]
            if lam not in scores:
                sse_by_lam[lam] = heldout_sse(lam)
                scores[lam] = float((sse_by_lam[lam] / sst).sum())
            return scores[lam]

        i = RIDGE_START
        step = 1 if score(i + 1) < score(i) else -1
        while 0 <= i + step < len(RIDGE_GRID) and score(i + step) < score(i):
            i += step
        lam_best = RIDGE_GRID[i]
    else:
        if ridge < 0:
            raise InputError(f"{label}: ridge must be >= 0, got {ridge}")
        lam_best = float(ridge)
        scores = {}
        if diagnostics:
            sse_by_lam[lam_best] = heldout_sse(lam_best)

    pen = penalty(lam_best, p, radial)
    H = pen.add_to(Ats, nt)
    if diagnostics:
        inv = np.linalg.inv(H)
        beta_s = inv @ ats
    else:
        beta_s = np.linalg.solve(H, ats)
    sse = (
        yy.sum(1)
        - 2 * np.einsum("mpq,mpq->mq", beta_s, bts)
        + np.einsum("mpq,mpr,mrq->mq", beta_s, Gts, beta_s, optimize=True)
    )
    beta = beta_s / scale[:, :, None]
    se = heldout_r2 = heldout_r2_mean = conditioning = None
    if diagnostics:
        sigma2 = np.maximum(sse, 0.0) / np.maximum(nt[:, None] - p, 1.0)
        se = np.sqrt(np.einsum("mii->mi", inv)[:, :, None] * sigma2[:, None, :]) / scale[:, :, None]
        mean_tr = bs[:, :, 0].sum(1)[:, None] - bs[:, :, 0]
        mean_tr = mean_tr / np.maximum(ntr, 1.0)[..., None]
        sse_mean = (yy - 2 * mean_tr * bs[:, :, 0] + nf[..., None] * mean_tr**2).sum((0, 1))
        heldout_r2, heldout_r2_mean = 1 - sse_by_lam[lam_best] / sst, 1 - sse_mean / sst
        ms = mean[:, 1:] / scale[:, 1:]
        eig = np.linalg.eigvalsh(Gts[:, 1:, 1:] / nt[:, None, None] - ms[:, :, None] * ms[:, None, :])
        conditioning = np.sqrt(np.abs(eig[:, -1]) / np.maximum(eig[:, 0], 1e-300))

    # Fourier smoothing across phase; order by GCV on standard-error-normalized estimates.
    centres = np.arange(M) * h
    Yb = beta.reshape(M, p * q)
    k_max = (M - 2) // 2  # keep 2K+1 < M so the GCV denominator stays positive
    if smoothing_order is not None:
        if not 0 <= smoothing_order <= k_max:
            raise InputError(
                f"{label}: smoothing_order must be in 0..{k_max} for {M} phase bins, got {smoothing_order}"
            )
        K = int(smoothing_order)
    else:
        assert se is not None  # the order is chosen only with diagnostics on (checked on entry)
        wts = 1.0 / np.maximum(np.mean(se.reshape(M, p * q) ** 2, axis=0), 1e-300)
        gcv = []
        for k in range(k_max + 1):
            basis = fourier_design(centres, k)
            res = Yb - basis @ np.linalg.lstsq(basis, Yb, rcond=None)[0]
            gcv.append(float((res**2 * wts).sum() / (M * (1 - (2 * k + 1) / M) ** 2)))
        K = int(np.argmin(gcv))
    smoother = np.linalg.pinv(fourier_design(centres, K))  # (2K+1, M): bin estimates -> Fourier coefficients
    fourier = (smoother @ Yb).reshape(2 * K + 1, p, q)
    stats = None
    if units is not None:
        units = np.asarray(units)
        if exact_replicates and correction is not None:
            raise InputError(f"{label}: exact replicates are for least-squares fits, not noise-corrected ones")
        stats = _unit_statistics(
            units[n_idx],
            int(units.max()) + 1,
            m_idx,
            X,
            Y,
            beta,
            beta_s,
            scale,
            H,
            pen,
            smoother,
            M,
            exact_replicates,
            correction,
            (Gts, Ats - floor, floor, nt),
            inv if diagnostics else None,
        )
    return BinnedFit(
        phase_bins=centres,
        window=w,
        bin_coefficients=beta,
        bin_std_errors=se,
        fourier=fourier,
        smoothing_order=K,
        ridge=lam_best,
        cv_scores=scores,
        heldout_r2=heldout_r2,
        heldout_r2_mean=heldout_r2_mean,
        conditioning=conditioning,
        residuals=np.sqrt(np.maximum(sse, 0.0) / nt[:, None]),
        samples_per_bin=counts,
        n_cycles=cycles,
        units=stats,
    )


@dataclass(frozen=True)
class UnitStatistics:
    """Per resampling unit (a cycle) sufficient statistics of a binned fit, for bootstrap replicates that
    re-weight units instead of refitting.

    influence (U, 2K+1, p, q): minus the change of the Fourier coefficients when unit u is left out (its
    jackknife influence): H_m^-1 s_mu mapped through the bins' standardization and the Fourier smoother,
    where s_mu = X_mu^T (I - P_mu)^-1 e_mu - ridge * n_mu * beta_m is the unit's share of bin m's
    penalized normal equations at its leave-one-out residuals (P_mu = X_mu H_m^-1 X_mu^T, its leverage;
    `_leave_one_out_residuals`). `linear` replicates, beta + sum_u (w_u - 1) influence_u, are thus exact
    for a unit left out (at the fit's standardization and ridge) and carry the jackknife's covariance.
    The fitted residuals e_mu alone (the first-order step of the reweighted equations) are shrunk by the
    leverage, p / U per unit on average (e.g. 14 columns per bin over 30 cycles at 3 links): their
    replicates' spread was 0.5-0.6 of the seed-to-seed spread at 30 cycles (benchmarks/RESULTS.md,
    ## Score calibration).
    With exact statistics also grams (M, U, p, p), moments (M, U, p, q), counts (M, U) of the raw design,
    and the penalty, smoother and fitted coefficients to re-solve the reweighted equations exactly."""

    n_units: int
    fourier: np.ndarray  # (2K+1, p, q) the fit's own
    influence: np.ndarray  # (U, 2K+1, p, q)
    penalty: Penalty
    smoother: np.ndarray  # (2K+1, M)
    grams: np.ndarray | None = None  # (M, U, p, p)
    moments: np.ndarray | None = None  # (M, U, p, q)
    counts: np.ndarray | None = None  # (M, U)

    def linear(self, weights: np.ndarray) -> np.ndarray:
        """(B, 2K+1, p, q) one-step replicates for unit weights (B, U): fourier + sum_u (w_u - 1) influence_u."""
        return self.fourier + np.einsum("bu,ukpq->bkpq", weights - 1.0, self.influence, optimize=True)

    def exact(self, weights: np.ndarray) -> np.ndarray:
        """(B, 2K+1, p, q) replicates re-solving each bin's reweighted normal equations (standardization
        and ridge recomputed as a refit on data with unit u repeated w_u times would)."""
        if self.grams is None or self.moments is None or self.counts is None:
            raise InputError("exact replicates need the per-unit Gram matrices: fit with exact_replicates=True")
        out = np.empty((len(weights),) + self.fourier.shape)
        M, _, p, q = self.moments.shape
        for i, w in enumerate(weights):
            G = np.einsum("u,mupr->mpr", w, self.grams)
            b = np.einsum("u,mupq->mpq", w, self.moments)
            n = self.counts @ w
            if np.any(n <= 0):
                raise InputError("a replicate's weights leave a phase bin without samples")
            mean = G[:, 0, :] / n[:, None]
            scale = np.sqrt(np.maximum(np.einsum("mii->mi", G) / n[:, None] - mean**2, 0.0))
            scale[scale <= 1e-12 * max(scale.max(), 1e-300)] = 1.0
            scale[:, 0] = 1.0
            Gs = G / (scale[:, :, None] * scale[:, None, :])
            beta = np.linalg.solve(self.penalty.add_to(Gs, n), b / scale[:, :, None]) / scale[:, :, None]
            out[i] = (self.smoother @ beta.reshape(M, p * q)).reshape(self.fourier.shape)
        return out


def _unit_statistics(
    unit: np.ndarray,
    U: int,
    m_idx: np.ndarray,
    X: np.ndarray,
    Y: np.ndarray,
    beta: np.ndarray,
    beta_s: np.ndarray,
    scale: np.ndarray,
    H: np.ndarray,
    pen: Penalty,
    smoother: np.ndarray,
    M: int,
    exact: bool,
    correction: Callable[[np.ndarray], np.ndarray] | None,
    systems: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    H_inv: np.ndarray | None = None,
) -> UnitStatistics:
    """UnitStatistics of a fit from its (pair) design X, targets Y and pair units; one bin at a time (memory
    stays at one bin's pairs x p x q). correction: the errors-in-variables fit's G -> G_hat (None for least
    squares), whose influences are `_corrected_influence`; systems: its bins' standardized raw normal
    matrices, corrected ones (before the floor), `reliability_floor` (each (M, p, p)) and samples (M,).
    A unit's score is the sum of its pairs' rows (sorted by unit, np.add.reduceat); the bins' influences
    go through the Fourier smoother in one product at the end."""
    p, q = X.shape[1], Y.shape[1]
    ridge = pen.per_sample.copy()
    ridge[0] = 0.0
    per_bin = np.zeros((M, U, p, q))  # each bin's influence of each unit on its standardized coefficients
    grams = np.zeros((M, U, p, p)) if exact else None
    moments = np.zeros((M, U, p, q)) if exact else None
    counts = np.zeros((M, U))
    order = np.lexsort((unit, m_idx))  # by bin, then by unit within a bin
    bounds = np.searchsorted(m_idx[order], np.arange(M + 1))
    for m in range(M):
        rows = order[bounds[m] : bounds[m + 1]]
        u_rows = unit[rows]
        counts[m] = np.bincount(u_rows, minlength=U)
        Xm = X[rows]
        present = np.flatnonzero(counts[m])
        if correction is not None:
            raw, corrected, floor, n = (part[m] for part in systems)
            infl = _corrected_influence(
                Xm, Y[rows], u_rows, U, correction, scale[m], beta_s[m], H[m], ridge, (raw, corrected, floor, n)
            )
        else:
            Xs = Xm / scale[m]
            H_inv_m = H_inv[m] if H_inv is not None else np.linalg.inv(H[m])
            e = _leave_one_out_residuals(Xs, Y[rows] - Xm @ beta[m], u_rows, H_inv_m)
            starts = np.searchsorted(u_rows, present)
            score = np.zeros((U, p * q))
            score[present] = np.add.reduceat((Xs[:, :, None] * e[:, None, :]).reshape(rows.size, p * q), starts)
            score = score.reshape(U, p, q)
            score -= (ridge[:, None] * beta_s[m])[None] * counts[m][:, None, None]
            infl = (H_inv_m @ score.transpose(1, 0, 2).reshape(p, U * q)).reshape(p, U, q).transpose(1, 0, 2)
        per_bin[m] = infl / scale[m][None, :, None]
        if grams is not None and moments is not None:  # exact replicates
            for u in present:
                xu = X[rows[u_rows == u]]
                grams[m, u] = xu.T @ xu
                moments[m, u] = xu.T @ Y[rows[u_rows == u]]
    influence = np.moveaxis((smoother @ per_bin.reshape(M, -1)).reshape((-1, U, p, q)), 1, 0)
    fourier = (smoother @ beta.reshape(M, p * q)).reshape(-1, p, q)
    return UnitStatistics(
        n_units=U,
        fourier=fourier,
        influence=influence,
        penalty=pen,
        smoother=smoother,
        grams=grams,
        moments=moments,
        counts=counts if exact else None,
    )


def reliability_floor(Gs: np.ndarray, G_hat: np.ndarray, n: np.ndarray) -> np.ndarray:
    """(M, p, p) what an errors-in-variables fit adds to its corrected normal matrices G_hat (standardized,
    (M, p, p), with the raw Gs and n samples per bin) so that no direction's reliability falls below its
    sampling error. The reliability of a direction v of the design's centred columns is its signal share
    v^T C_hat v / v^T C v (C the observed covariance, C_hat the noise-corrected one; 1 without noise, 0
    where the noise is all there is); adjusted least squares divides the least-squares estimate by it, so
    where it is near 0 (a weak signal: the shape velocity's off-cycle part at half amplitude, 30 samples
    per cycle, 0.03 rad) the estimate and its replicates diverge. An observed variance has relative
    sampling error sqrt(2 / n), so reliabilities below RELIABILITY_Z sqrt(2 / n) are raised to it (the
    generalized eigenvalues of (C_hat, C)); the floor falls as n^-1/2, so the fit stays consistent."""
    p = Gs.shape[-1]
    mean = Gs[:, 0, 1:] / n[:, None]
    centred = mean[:, :, None] * mean[:, None, :]
    C = Gs[:, 1:, 1:] / n[:, None, None] - centred
    C_hat = G_hat[:, 1:, 1:] / n[:, None, None] - centred
    L = np.linalg.cholesky(C + 1e-12 * np.eye(p - 1))
    L_inv = np.linalg.inv(L)
    s, V = np.linalg.eigh(L_inv @ C_hat @ np.swapaxes(L_inv, -1, -2))
    raise_by = np.maximum(RELIABILITY_Z * np.sqrt(2.0 / n)[:, None] - s, 0.0)
    LV = L @ V
    out = np.zeros_like(Gs)
    out[:, 1:, 1:] = n[:, None, None] * np.einsum("mik,mk,mjk->mij", LV, raise_by, LV)
    return out


def _corrected_influence(
    X: np.ndarray,
    Y: np.ndarray,
    unit: np.ndarray,
    U: int,
    correction: Callable[[np.ndarray], np.ndarray],
    scale: np.ndarray,
    beta_s: np.ndarray,
    H: np.ndarray,
    ridge: np.ndarray,
    system: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
) -> np.ndarray:
    """(U, p, q) one bin's jackknife influences in an errors-in-variables fit (raw pair design X, targets Y,
    pair units; column scales, standardized coefficients beta_s and solved system H; ``system`` the bin's
    standardized raw and corrected normal matrices, its reliability floor and samples): the exact change of
    the coefficients when unit u is left out, H_(-u)^-1 s_u, as a corrected refit without u makes it. The
    correction is linear in the Gram matrix, so each unit carries its own corrected share G_hat_u =
    correction(X_u^T X_u), and the refit's floor is `reliability_floor` of what is left: H_(-u) = H - G_hat_u
    - ridge n_u - floor + floor_(-u), s_u = X_u^T Y_u - (H - H_(-u)) beta (standardized). Woodbury's
    (I - P_uu)^-1 of the least-squares path would downdate the noisy X_u^T X_u, more than the corrected
    system holds of that unit; and a floor kept at the whole fit's where a cycle carries most of a weak
    direction's signal leaves that direction's reliability below its sampling error: at half amplitude
    (3 links, 30 cycles, 0.03 rad) such a cycle's influence on the gradient was 13-25 x its refit's."""
    raw, corrected, floor, n = system
    outer = scale[:, None] * scale[None, :]
    present = np.unique(unit)
    grams = np.stack([X[unit == u].T @ X[unit == u] for u in present])
    moments = np.stack([X[unit == u].T @ Y[unit == u] for u in present]) / scale[:, None]
    g_raw, g_hat = grams / outer, correction(grams) / outer
    n_u = grams[:, 0, 0]
    floor_u = reliability_floor(raw - g_raw, corrected - g_hat, n - n_u)
    leaves = g_hat + n_u[:, None, None] * np.diag(ridge) + floor - floor_u  # what each unit takes with it
    out = np.zeros((U, X.shape[1], Y.shape[1]))
    out[present] = np.linalg.solve(H - leaves, moments - leaves @ beta_s)
    return out


def _leave_one_out_residuals(Xs: np.ndarray, e: np.ndarray, unit: np.ndarray, H_inv: np.ndarray) -> np.ndarray:
    """One bin's residuals e (n, q) of its pairs (standardized design Xs (n, p), solved system H^-1) as
    they would be in a fit without their own unit: (I - P_uu)^-1 e_u, P_uu = X_u H^-1 X_u^T (the unit's
    leverage). H^-1 X_u^T (I - P_uu)^-1 e_u is the exact change of the bin's coefficients when unit u is
    left out (Woodbury), at the fit's standardization and ridge."""
    order = np.argsort(unit, kind="stable")
    _, start, count = np.unique(unit[order], return_index=True, return_counts=True)
    slot = np.repeat(np.arange(count.size), count)
    pos = np.arange(unit.size) - np.repeat(start, count)
    Xu = np.zeros((count.size, int(count.max()), Xs.shape[1]))
    Eu = np.zeros((count.size, int(count.max()), e.shape[1]))
    Xu[slot, pos] = Xs[order]
    Eu[slot, pos] = e[order]
    leverage = Xu @ H_inv @ Xu.transpose(0, 2, 1)  # padding rows and columns are zero: I - P is regular there
    out = np.empty_like(e)
    out[order] = np.linalg.solve(np.eye(Xu.shape[1]) - leverage, Eu)[slot, pos]
    return out


def prediction_inputs(phase, r, r_dot, d: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """phase broadcast to r's leading axes, r and r_dot (..., d) as floats; ValueError naming the shapes."""
    phase = np.asarray(phase, dtype=float)
    r, r_dot = np.asarray(r, dtype=float), np.asarray(r_dot, dtype=float)
    try:
        ok = (
            r.shape[-1] == d
            and r_dot.shape == r.shape
            and np.broadcast_shapes(phase.shape, r.shape[:-1]) == r.shape[:-1]
        )
    except (ValueError, IndexError):
        ok = False
    if not ok:
        raise InputError(
            f"predict: need r and r_dot (..., {d}) and phase broadcastable to r's leading axes; "
            f"got r {r.shape}, r_dot {r_dot.shape}, phase {phase.shape}"
        )
    return np.broadcast_to(phase, r.shape[:-1]), r, r_dot


def bin_precision(delta: np.ndarray, m_idx: np.ndarray, M: int) -> np.ndarray:
    """(M, d, d) inverse second moment about the cycle point, E[delta delta^T]^-1, of each phase bin's
    (sample, bin) pairs: the metric of the radial companions (floored at 1e-9 of its mean trace)."""
    d = delta.shape[1]
    counts = np.bincount(m_idx, minlength=M).astype(float)
    order = np.argsort(m_idx, kind="stable")
    present = np.flatnonzero(counts)
    S = np.zeros((M, d * d))
    sorted_delta = delta[order]
    S[present] = np.add.reduceat(
        (sorted_delta[:, :, None] * sorted_delta[:, None, :]).reshape(-1, d * d),
        np.searchsorted(m_idx[order], present),
    )  # each bin's sum of delta delta^T
    S = S.reshape(M, d, d) / np.maximum(counts, 1.0)[:, None, None]
    S += 1e-9 * max(float(np.trace(S, axis1=1, axis2=2).mean()) / d, 1e-300) * np.eye(d)
    return np.linalg.inv(S)


def interpolate_bins(values: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Periodic piecewise-linear interpolation in phase of per-bin values (M, ...) given at 2 pi m / M."""
    M = values.shape[0]
    x = np.mod(np.asarray(phi, dtype=float), TWO_PI) * (M / TWO_PI)
    k = np.minimum(np.floor(x).astype(int), M - 1)
    t = (x - k).reshape(k.shape + (1,) * (values.ndim - 1))
    return (1.0 - t) * values[k] + t * values[(k + 1) % M]


def cycle_units(phase: np.ndarray) -> np.ndarray:
    """Resampling units 0..U-1, one per whole cycle: a new unit where floor(phase / 2 pi) changes or the
    phase jumps by more than pi (gaitlab.phase.cycle_groups)."""
    return cycle_groups(np.asarray(phase, dtype=float)).astype(np.int64)


def min_cycles(d: int) -> float:
    """Fewest cycles accepted for a d-dimensional shape space: d + 2 (at least 3). Measured (benchmarks):
    the relative dA error at default noise is ~0.5 at d + 2 cycles and halves by 8 (d = 2) or 20 (d = 8)."""
    return float(max(3, d + 2))


def connection_features(delta: np.ndarray, delta_dot: np.ndarray) -> np.ndarray:
    """Design rows of eq. 13: [1, delta, delta_dot, delta_dot (x) delta] (..., 1 + 2d + d^2);
    the outer product is flattened as index i*d + j for delta_dot_i delta_j."""
    outer = (delta_dot[..., :, None] * delta[..., None, :]).reshape(delta.shape[:-1] + (-1,))
    ones = np.ones(delta.shape[:-1] + (1,))
    return np.concatenate([ones, delta, delta_dot, outer], axis=-1)


class PhaseBinnedRegression:
    """Shared settings and fit of the per-phase regressions (connection, eq. 12-13; metric, eq. 24).

    Subclasses give the design rows `features(delta, delta_dot) -> (..., p)` and `unknowns(d) -> p`.
    Settings: `phase_bins` M (default: as many as give ~TARGET_PER_UNKNOWN samples per unknown, 8..96),
    `window` phase width of each bin's neighbourhood in rad (default max(2 pi/M, width holding
    ~TARGET_PER_UNKNOWN samples per unknown)), `smoothing_order` Fourier order across phase (default GCV),
    `ridge` (default chosen from held-out blocks; 0 = least squares), `diagnostics` (default True: held-out
    R^2, standard errors and conditioning; False, for resampling refits with an earlier fit's ridge and
    smoothing order: coefficients only, about four times faster).
    """

    TARGET_PER_UNKNOWN = 5.0
    MIN_PER_UNKNOWN = 3.0
    features: Callable[[np.ndarray, np.ndarray], np.ndarray]  # set by subclasses: design rows (..., p)
    unknowns: Callable[[int], int]  # set by subclasses: p for shape dimension d

    def __init__(
        self,
        phase_bins: int | None = None,
        window: float | None = None,
        smoothing_order: int | None = None,
        ridge: float | None = None,
        diagnostics: bool = True,
        exact_replicates: bool = False,
    ) -> None:
        self.phase_bins = phase_bins
        self.window = window
        self.smoothing_order = smoothing_order
        self.ridge = ridge
        self.diagnostics = diagnostics
        self.exact_replicates = exact_replicates

    def _fit_bins(
        self, phase, r, r_dot, y: np.ndarray, name: str, columns: int, cycle, groups, units=None, noise=None
    ) -> BinnedFit:
        """Check the samples, regress the response y (n, columns), called ``name`` in errors, per phase bin
        on the re-centred design; set the learned state."""
        phase = check_samples("phase", np.reshape(phase, (-1, 1)), np.size(phase))[:, 0]
        n = phase.size
        r = check_samples("r", r, n)
        d = r.shape[1]
        r_dot = check_samples("r_dot", r_dot, n, d)
        y = np.asarray(y, dtype=float)
        y = check_samples(name, y[:, None] if y.ndim == 1 else y, n, columns)
        rate = float(cycle.phase_rate_)
        if units is None:
            units = cycle_units(phase)
        units = np.asarray(units)
        if units.shape != (n,) or not np.issubdtype(units.dtype, np.integer) or units.min() < 0:
            raise InputError(
                f"units: expected ({n},) non-negative integer labels (one resampling unit, e.g. a "
                f"cycle, per sample), got {units.dtype} {units.shape}"
            )

        correction = None
        if noise is not None:
            correction = self.noise_correction(d, *(np.broadcast_to(np.asarray(v, float), (d,)) for v in noise))
        self.radial_ = self.radial_columns(d) if noise is None else 0
        precision = {}

        def design(centres, m_idx, n_idx):
            theta, theta_dot = cycle.shape(centres)[m_idx], cycle.derivative(centres)[m_idx] * rate
            delta = r[n_idx] - theta
            precision["bins"] = bin_precision(delta, m_idx, centres.size) if self.radial_ else None
            pm = None if precision["bins"] is None else precision["bins"][m_idx]
            return self._augmented(delta, r_dot[n_idx] - theta_dot, pm)

        window = self.window
        if noise is not None and window is None:  # overlapping windows, bins as many as least squares would use
            per_window = self.unknowns(d) * self.TARGET_PER_UNKNOWN * EIV_WINDOW_FACTOR
            window = float(np.clip(TWO_PI * per_window / n, TWO_PI / MAX_BINS, MAX_DEFAULT_WINDOW))
        fit = fit_binned_regression(
            phase,
            y,
            design,
            self.unknowns(d) + min(self.radial_, 1),
            phase_bins=self.phase_bins,
            window=window,
            smoothing_order=self.smoothing_order,
            ridge=self.ridge,
            groups=groups,
            target_per_unknown=self.TARGET_PER_UNKNOWN,
            min_per_unknown=self.MIN_PER_UNKNOWN,
            min_cycles=min_cycles(d),
            label=f"{type(self).__name__} (d={d})",
            diagnostics=self.diagnostics,
            radial=self.radial_,
            units=units,
            exact_replicates=self.exact_replicates,
            correction=correction,
        )
        self.fit_ = fit
        self.precision_ = precision["bins"]
        self.cycle_ = cycle
        self.phase_rate_ = rate
        self.dim_ = d
        self.phase_bins_ = fit.phase_bins
        self.window_ = fit.window
        self.smoothing_order_ = fit.smoothing_order
        self.ridge_ = fit.ridge
        self.conditioning_ = fit.conditioning
        self.samples_per_bin_ = fit.samples_per_bin
        self.n_cycles_ = fit.n_cycles
        self.n_units_ = fit.units.n_units
        return fit

    def bootstrap_coefficients(self, weights: np.ndarray, exact: bool = False) -> np.ndarray:
        """Fourier coefficients (B, 2K+1, p, q) (layout of `fit_.fourier`) of B replicate fits that weight
        resampling unit u (a cycle, see `fit`'s units) by weights[b, u] >= 0, without refitting: bins,
        window, smoothing order, ridge and the cycle are the fit's. Default: one step from the fit along
        the units' leave-one-out influences (`UnitStatistics`; exact for a unit left out, at the fit's
        column scales; the multiplier bootstrap of the per-bin regressions with the jackknife's
        covariance). exact=True re-solves the reweighted normal equations (fit with
        exact_replicates=True), equal to a refit on the data with every unit repeated w_u times (for the
        connection, a refit that keeps the fit's radial metric S, `precision_`: a refit re-estimates it
        from the resampled cycles)."""
        w = np.asarray(weights, dtype=float)
        if w.ndim != 2 or w.shape[1] != self.n_units_ or not np.isfinite(w).all() or (w < 0).any():
            raise InputError(
                f"weights: expected finite (B, {self.n_units_}) weights >= 0 (one per resampling "
                f"unit), got shape {w.shape}"
            )
        return self.fit_.units.exact(w) if exact else self.fit_.units.linear(w)

    def replicates(self, weights: np.ndarray, exact: bool = False) -> list:
        """B fitted copies of this regression whose coefficients are `bootstrap_coefficients(weights)`
        (shallow copies: they share everything else with this fit)."""
        import copy
        from dataclasses import replace

        out = []
        for fourier in self.bootstrap_coefficients(weights, exact):
            rep = copy.copy(self)
            rep.fit_ = replace(self.fit_, fourier=fourier, units=None)
            out.append(rep)
        return out

    def _design_at(self, phase: np.ndarray, r: np.ndarray, r_dot: np.ndarray) -> np.ndarray:
        """Design rows of each sample expanded at its own phase (footnote 3)."""
        cycle = self.cycle_
        precision = None if self.precision_ is None else interpolate_bins(self.precision_, phase)
        return self._augmented(r - cycle.shape(phase), r_dot - cycle.derivative(phase) * self.phase_rate_, precision)

    def _augmented(self, delta: np.ndarray, delta_dot: np.ndarray, precision: np.ndarray | None) -> np.ndarray:
        """`features` plus the radial companions X_k q, q = delta^T S^-1 delta (S the bin's second moment of
        delta, `bin_precision`), of the first `radial_columns` design columns (module docstring)."""
        X = self.features(delta, delta_dot)
        k = self.radial_
        if not k:
            return X
        assert precision is not None  # radial companions are fitted with their bins' precision
        q = np.einsum("...i,...ij,...j->...", delta, precision, delta)
        return np.concatenate([X, X[..., :k] * q[..., None]], axis=-1)

    @staticmethod
    def radial_columns(d: int) -> int:
        """How many leading design columns get a radial companion (0: none; subclasses override)."""
        return 0

    @staticmethod
    def noise_correction(d: int, var_delta: np.ndarray, var_delta_dot: np.ndarray):
        """G -> G_hat, the normal matrix corrected for measurement noise (see ConnectionRegression); a
        design without one raises."""
        raise InputError("this regression has no measurement-noise correction")


class ConnectionRegression(PhaseBinnedRegression):
    """Data-driven first-order model of the connection along a gait cycle (eq. 12-13); settings as
    PhaseBinnedRegression, with ~5 samples per unknown by default (refused below 3).
    Learned: `coefficients(phi)`, `conditioning_` and `residuals_` (n_bins, 3) per bin, `fit_` (BinnedFit)."""

    features = staticmethod(connection_features)

    @staticmethod
    def unknowns(d: int) -> int:
        return 1 + 2 * d + d * d

    @staticmethod
    def radial_columns(d: int) -> int:
        """C, B and A (the columns 1, delta, delta_dot) get radial companions: see the module docstring."""
        return 1 + 2 * d

    def fit(
        self,
        phase: np.ndarray,
        r: np.ndarray,
        r_dot: np.ndarray,
        xi: np.ndarray,
        cycle,
        groups: np.ndarray | None = None,
        units: np.ndarray | None = None,
        noise: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> ConnectionRegression:
        """Fit eq. 12 per phase bin. phase (n,) (wrapped or unwrapped), r, r_dot (n, d), xi (n, 3) body
        velocity; cycle has shape(phi), derivative(phi), phase_rate_. groups (n,) optional held-out blocks;
        units (n,) resampling units 0..U-1 of `bootstrap_coefficients` (default: cycles, `cycle_units`);
        noise (var_r, var_r_dot) (d,) or scalars: variances of white measurement noise on r and on r_dot
        (independent of each other at a sample, as a symmetric derivative filter makes them), for the
        errors-in-variables fit (`noise_correction`; eq. 13's design without radial companions, ridge
        EIV_RIDGE unless set)."""
        self.residuals_ = self._fit_bins(phase, r, r_dot, xi, "xi", 3, cycle, groups, units, noise).residuals
        return self

    @staticmethod
    def noise_correction(d: int, var_delta: np.ndarray, var_delta_dot: np.ndarray):
        """The adjusted-least-squares correction of eq. 13's normal matrix for white Gaussian measurement
        noise u on the 2d regressors z = (delta, delta_dot), independent across coordinates (variances s_v).

        Every column of eq. 13 is a product of distinct coordinates (1, z_v, z_v z_w), so an entry of the
        observed X^T X is sum_n prod_{v in S_k & S_l} (z_v + u_v)^2 prod_{v in S_k ^ S_l} (z_v + u_v), whose
        noise bias is removed by the Hermite identity E[(z + u)^2 - s] = z^2: G_hat_kl = sum over subsets T of
        the shared coordinates of (-1)^|T| prod_T s_v G_raw[S_k - T, S_l - T], and every S_k - T is again a
        column of eq. 13. X^T y needs no correction (the response's noise, from the pose, is independent).
        Then E[G_hat] = E[X_true^T X_true] and G_hat b = X^T y is consistent: the measurement noise no longer
        biases A, B and dA toward zero (the errors-in-variables attenuation). Returns G -> G_hat for raw
        normal matrices (..., p, p) whose column 0 is the intercept (G[..., 0, 0] = n)."""
        s = np.concatenate([np.asarray(var_delta, float), np.asarray(var_delta_dot, float)])  # z = (delta, delta_dot)
        sets = (
            [()]
            + [(j,) for j in range(d)]
            + [(d + i,) for i in range(d)]
            + [(j, d + i) for i in range(d) for j in range(d)]
        )  # column 1 + 2d + i d + j: delta_dot_i delta_j
        column = {frozenset(v): k for k, v in enumerate(sets)}
        single = []
        for v in range(2 * d):
            rows = [k for k, S in enumerate(sets) if v in S]
            src = [column[frozenset(sets[k]) - {v}] for k in rows]
            single.append((s[v], np.array(rows), np.array(src)))
        pairs = np.array([column[frozenset((j, d + i))] for i in range(d) for j in range(d)])
        pair_var = np.array([s[d + i] * s[j] for i in range(d) for j in range(d)])

        def correct(G: np.ndarray) -> np.ndarray:
            out = G.copy()
            for var, rows, src in single:
                out[..., rows[:, None], rows[None, :]] -= var * G[..., src[:, None], src[None, :]]
            out[..., pairs, pairs] += pair_var * G[..., 0, 0][..., None]
            return out

        return correct

    def _unpack(self, beta: np.ndarray) -> ConnectionCoefficients:
        d = self.dim_
        bt = np.swapaxes(beta, -1, -2)  # (..., 3, p)
        return ConnectionCoefficients(
            C=bt[..., 0],
            B=bt[..., 1 : 1 + d],
            A=bt[..., 1 + d : 1 + 2 * d],
            dA=bt[..., 1 + 2 * d : 1 + 2 * d + d * d].reshape(bt.shape[:-1] + (d, d)),
        )

    def coefficients(self, phi: np.ndarray) -> ConnectionCoefficients:
        """C (...,3), B (...,3,d), A (...,3,d), dA (...,3,d,d) (dA[k,i,j] = dA^k_i/dr_j) at phase phi."""
        return self._unpack(self.fit_.at(phi))

    def radial_coefficients(self, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Coefficients (R_C (..., 3), R_B (..., 3, d), R_A (..., 3, d)) of the radial companions at phase
        phi: `predict` adds q (R_C + R_B delta + R_A delta_dot), q = delta^T S(phi)^-1 delta (zero on the
        cycle, where C, B, A, dA alone give the body velocity and its first derivatives)."""
        d = self.dim_
        bt = np.swapaxes(self.fit_.at(phi), -1, -2)[..., self.unknowns(d) :]
        return bt[..., 0], bt[..., 1 : 1 + d], bt[..., 1 + d : 1 + 2 * d]

    def bin_coefficients(self) -> ConnectionCoefficients:
        """The unsmoothed per-bin estimates at `phase_bins_`."""
        return self._unpack(self.fit_.bin_coefficients)

    def predict(self, phase: np.ndarray, r: np.ndarray, r_dot: np.ndarray) -> np.ndarray:
        """Body velocity (..., 3) from eq. 12 expanded at each sample's own phase (footnote 3)."""
        phase, r, r_dot = prediction_inputs(phase, r, r_dot, self.dim_)
        return self.fit_.predict(phase, self._design_at(phase, r, r_dot))
