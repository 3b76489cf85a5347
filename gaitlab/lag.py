"""Body lag: the connection of a body whose velocity lags the shape changes (issue 14, inertia).

A body with light inertia obeys, per body-velocity component, the first-order lag

    tau d xi / dt + xi = A(r) r_dot                                                    (lag)

(gaitlab.bodies simulates it with the time constant ``lag_cycles``). Regressed as it is, eq. 13 learns the
lagged response: the exploration noise's off-cycle velocity is fast (the simulator's r_dot is white), and
the body barely follows it, so A and dA come out attenuated and phase-shifted and the model's efficiency
gradient can point the wrong way (measured: cosine -0.35 .. -0.69 with the true gradient at 3 and 9
links, tau = 0.1 cycle). The quasi-static velocity u = xi + tau xi_dot is what eq. 12 describes.

Differentiating xi needs a filter, and the regression must see the same filter on both sides. Integrated,
(lag) reads  integral xi dt + tau xi = integral A(r) r_dot dt  (up to a constant), so with D the table's
derivative filter (Savitzky-Golay, gaitlab.table.default_window, cubic) the target
D[integral xi dt + tau xi] = D[integral u dt] is the same short filter applied to the quasi-static motion
as the regressor D[integral r_dot dt] is to r_dot (r itself enters smoothed by the matching Savitzky-Golay
smoother S). D spans a few samples, far less than a phase bin, so eq. 12's local expansion holds across it.
Measured (tau = 0.1 cycle, 30 cycles, gradient cosine with the lagging body's true gradient): a derivative
of xi without filtering the regressors alike (central differences, raw r_dot) mixes the white r_dot of
neighbouring samples into the target (cosine -0.0 .. 0.12 at 3 links); S xi + tau D xi on S-smoothed
regressors reaches 0.98-0.996 at 3 links but only 0.55-0.76 at 9 links with the true tau, because D is not
d/dt of S above a few samples' bandwidth (the white noise lives there); the integrated form gives
0.73-0.86 at 9 links with the true tau (A's relative error 0.06-0.07 against 0.09-0.10). At the true tau
the de-lagged A converges to the swimmer's (3 links: relative error 0.03-0.04 at 15 cycles, 0.012-0.015
at 60, 0.007-0.008 at 120).

tau is estimated by equation error: regressions of y = D[integral xi dt] and z = D[xi] on one design (same
bins, window, ridge and smoothing order: the fit is linear in its target) leave residuals e_y, e_z, and the
de-lagged residual is m = e_y + tau e_z. z carries the misfit's fast part m / tau, so regressing e_y on e_z
(the forward regression; the tau that minimizes the de-lagged fit's held-out error is the same: 0.06 for
0.1 at 9 links) attenuates tau; the reverse regression, e_z on e_y, tau_hat = -<e_y, e_y> / <e_z, e_y>, is
consistent when the misfit m is uncorrelated with e_y: its bias is the part of the misfit slow enough to
pass through the lag into y. Measured with an oracle (the same noise path on the body without lag, whose
xi is the quasi-static velocity; tau = 0.1 cycle, 200 samples per cycle, 30 cycles, 9 links seed 0): with
the design first used (settings chosen on y) the regression's misfit on the oracle target was 0.50 of
|tau e_z|^2 and correlated with e_y (0.18): tau_hat 0.122 (3 links 0.103), 0.100 with that misfit
removed; the target's construction error (D of window averages, not of the pointwise xi) is 0.15 of
|tau e_z|^2 but uncorrelated with e_y (0.01; with the misfit it attenuates the forward regression).
Where the misfit came from, and what the estimate does about it:

- settings chosen on the lagged y: the lag smooths y, so held-out blocks and GCV chose a ridge of 0.1
  (the grid's top) and a Fourier order of 2 across phase at 9 links, which cannot carry the quasi-static
  velocity's third harmonic along the cycle (41 % of the misfit's covariance with e_y sits at 3 per
  cycle). tau_hat by smoothing order at ridge 1e-3..1e-2 (9 links, seeds 0-2): order 1 0.25-0.30, 2
  0.113-0.115, 3..6 0.102-0.104 (3 links: orders 4..47 all 0.1001-0.1010); by ridge it is flat from 0
  to 1e-3 and rises above (pair:1,6 at 9 links: 0.107 up to 1e-3, 0.112 at 1e-2, 0.151 at 0.1, which
  held-out blocks chose on y, and on y + tau z for one of three seeds). The estimate fits eq. 13 at its default
  bins and window with the richest order they allow ((bins - 2) // 2) and ridge LAG_RIDGE;
- one body-velocity component can carry most of the misfit: on pair:1,6 (9 links) the per-component
  estimates were x 0.100, y 0.124-0.152, theta 0.100, the y estimate's cycle-clustered standard error 3-6
  times the others'. The three per-component estimates are combined by generalized least squares with
  their cycle-clustered covariance (each cycle's linearized share), which weighs a component by its
  noise; the standard error is the combination's. (Equal weights: 0.107-0.112 on pair:1,6.) The offset's
  second-order terms delta (x) delta, which eq. 13 omits and the lag passes on, lowered the equal-weight
  serpenoid estimates (0.104 -> 0.099-0.102) but, combined, left a larger error over six 9-link cases
  (RMS 0.0032 against 0.0024 for eq. 13), so they are not used.

Measured (simulator, tau = 0.1 cycle, 200 samples per cycle; tau_hat +- se): 3 links serpenoid:0.9,-0.5
15 cycles 0.1004, 0.1013 +- 0.0008; 30 0.0998, 0.1003 +- 0.0005; 60 0.1003, 0.0999 +- 0.0003; 120 0.1005,
0.0999 +- 0.0002; 9 links serpenoid:0.6,-1 15 cycles 0.0983, 0.1013 +- 0.0011-0.0016; 30 (seeds 0-5)
0.1008-0.1029 +- 0.0006-0.0011; 60 0.1010, 0.1010 +- 0.0005; pair:1,6 30 cycles 0.0996, 0.1034 +-
0.0007-0.0010 (first written: 3 links 0.103-0.105, 9 links 0.121-0.125 and 0.146-0.198 on pair:1,6, not
shrinking with cycles). At 9 links about +1-2 % is left (the 95 % interval covers 0.1 in 2 of 6 seeds at
30 cycles): eq. 13's remaining misfit. ``body_lag="fit"`` (LocalModel) uses tau_hat when it exceeds LAG_Z
standard errors, else tau = 0: today's fit on the raw data exactly; a number names tau in cycles (0 = no
lag model). ``"auto"`` is "fit" that never refuses a recording (none where the estimate cannot run), yields
to a named shape_noise and, when it uses no lag, keeps the tracking-noise correction: the fit without a lag
model exactly. A loop pools its trials' estimates (``pooled_lag``; on the plateau's larger 9-link gaits a
trial's estimate reaches 0.12-0.30), and a fitted model's efficiency moves its quasi-static steps through
the lag (gaitlab.efficiency.ModelField.mix). The estimate's standard error is too small on lag-free bodies
(estimate / se spread 1.6 x a unit normal's over 36 lag-free 3-link recordings) and the estimate is biased at 100
samples per cycle (0.019, 0.029 +- 0.009 cycle on the ideal 3-link swimmer, 60 cycles), so the default
stays off (gaitlab.defaults).
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.signal import savgol_filter

from gaitlab.connection import ConnectionRegression
from gaitlab.constants import TWO_PI
from gaitlab.errors import InputError
from gaitlab.table import default_window

LAG_Z = 3.0  # a fitted lag is used when it exceeds this many standard errors
LAG_RIDGE = 1e-4  # the lag estimate's ridge (per sample, standardized columns): tau_hat is flat below 1e-3
LAG_POLYORDER = 3  # the smoother S: the table's default derivative filter (gaitlab.table.default_window)
LAG_WINDOW = default_window(LAG_POLYORDER)


LAG_RULES = ("auto", "fit", "off")  # body_lag's named settings (besides a time constant in cycles)


def check_lag(lag: Any) -> float | str | None:
    """A body_lag setting: "auto", "fit", a time constant in cycles in [0, 10], or None / "off" (no lag model,
    returned as None); else InputError."""
    if lag is None or (isinstance(lag, str) and lag == "off"):
        return None
    if isinstance(lag, str) and lag in LAG_RULES:
        return lag
    if isinstance(lag, bool) or not isinstance(lag, numbers.Real) or not 0.0 <= float(lag) <= 10.0:
        raise InputError(
            f"body_lag must be 'auto', 'fit', 'off' (or None) or a time constant in cycles in [0, 10]; got {lag!r}",
            field="body_lag",
        )
    return float(lag)


def smooth_per_trial(t: np.ndarray, labels: np.ndarray, values: np.ndarray, deriv: int = 0) -> np.ndarray:
    """S values (deriv 0) or its time derivative (deriv 1) per trial: Savitzky-Golay of LAG_WINDOW samples,
    order LAG_POLYORDER, on each trial's regular sampling (InputError on irregular sampling)."""
    out = np.empty_like(values, dtype=float)
    for k in np.unique(labels):
        rows = np.flatnonzero(labels == k)
        dt = np.diff(t[rows])
        if rows.size < LAG_WINDOW or np.ptp(dt) > 1e-6 * np.mean(dt):
            raise InputError(
                f"lag model: trial {int(k)} needs regular sampling and at least {LAG_WINDOW} samples "
                f"(its {rows.size} samples have intervals {dt.min():.3g}..{dt.max():.3g} s)"
            )
        out[rows] = savgol_filter(
            values[rows], LAG_WINDOW, LAG_POLYORDER, deriv=deriv, delta=float(np.mean(dt)), axis=0, mode="interp"
        )
    return out


@dataclass(frozen=True)
class LagEstimate:
    """The body lag a fit used: tau in cycles (0: none), the equation-error estimate, its standard error
    (clustered by cycle) and how it was chosen ("fitted", "not significant", "named")."""

    cycles: float
    estimate: float | None
    std_error: float | None
    rule: str

    @property
    def interval(self) -> tuple[float, float] | None:
        if self.estimate is None or self.std_error is None:
            return None
        return (self.estimate - 1.96 * self.std_error, self.estimate + 1.96 * self.std_error)

    def to_dict(self) -> dict:
        return {
            "cycles": self.cycles,
            "estimate": self.estimate,
            "std_error": self.std_error,
            "interval_95": None if self.interval is None else list(self.interval),
            "rule": self.rule,
        }


class LagRegression(ConnectionRegression):
    """Eq. 13's regression of the lag estimate, both targets y and z (n, 3) in one solve (`fit_pair`;
    `predict` then gives (n, 6): y's columns, then z's)."""

    def fit_pair(self, phase, r, r_dot, y, z, cycle, units) -> LagRegression:
        self._fit_bins(phase, r, r_dot, np.concatenate([y, z], axis=1), "y, z", 6, cycle, None, units)
        return self


def estimate_lag(phase, r_s, rdot_s, y, z, cycle, units) -> tuple[float, float]:
    """Reverse-regression estimate of tau (seconds) and its cycle-clustered standard error (module
    docstring): eq. 13 at its default bins and window, the richest smoothing order they allow
    ((bins - 2) // 2), ridge LAG_RIDGE; one estimate per body-velocity component, combined by their
    cycle-clustered covariance (generalized least squares)."""
    bins = LagRegression(ridge=LAG_RIDGE, smoothing_order=0, diagnostics=False).fit(
        phase, r_s, rdot_s, y, cycle, units=units
    )
    M = int(bins.phase_bins_.size)
    pair = LagRegression(M, float(bins.window_), (M - 2) // 2, LAG_RIDGE, False)
    pair.fit_pair(phase, r_s, rdot_s, y, z, cycle, units)
    e = np.concatenate([y, z], axis=1) - pair.predict(phase, r_s, rdot_s)
    e_y, e_z = e[:, :3], e[:, 3:]
    slope = np.sum(e_z * e_y, axis=0)
    ok = slope != 0.0  # a component whose e_z and e_y are uncorrelated identifies no lag
    if not ok.any():
        return 0.0, np.inf
    e_y, e_z, slope = e_y[:, ok], e_z[:, ok], slope[ok]
    taus = -np.sum(e_y * e_y, axis=0) / slope
    U = int(units.max()) + 1
    influence = np.stack(  # each cycle's share of each component's estimate (its linearization)
        [
            -np.bincount(units, e_y[:, k] * (e_y[:, k] + taus[k] * e_z[:, k]), minlength=U) / slope[k]
            for k in range(taus.size)
        ],
        axis=1,
    )
    precision = np.linalg.pinv(U / max(U - 1, 1) * influence.T @ influence)
    weight = float(np.sum(precision))
    if not weight > 0.0:
        return 0.0, np.inf
    return float(np.sum(precision @ taus)) / weight, 1.0 / np.sqrt(weight)


def integrate_per_trial(t: np.ndarray, labels: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Running integral of values dt per trial at the sample times (from the trial's first half-interval):
    values read as averages over their sampling intervals, summed, the current interval's first half."""
    out = np.empty_like(values, dtype=float)
    for k in np.unique(labels):
        rows = np.flatnonzero(labels == k)
        h = float(np.mean(np.diff(t[rows])))
        c = np.cumsum(values[rows], axis=0) * h
        out[rows] = c - 0.5 * h * values[rows]
    return out


def pooled_lag(estimates: Sequence[tuple[float, float | None]]) -> tuple[float, str]:
    """The lag of one body from the estimates (cycles, standard error) of several of its recordings: the median
    of the significant ones (beyond LAG_Z standard errors) when at least half are significant, else 0 (a
    lag-free body's rare false detection is outvoted); with the rule that chose it. Measured along a 9-link
    loop (lag 0.1 cycle, seed 0, main 61790ae): the per-trial estimates drift to 0.12-0.30 on the plateau's
    gaits (trials 19-29) while their median stays 0.10-0.11 (benchmarks/RESULTS.md, ## Beyond the ideal
    swimmer)."""
    significant = [e for e, s in estimates if s is not None and np.isfinite(s) and e > LAG_Z * s]
    if 2 * len(significant) < len(estimates):
        return 0.0, f"not significant in {len(estimates) - len(significant)} of {len(estimates)} recordings: no lag"
    return float(np.median(significant)), f"pooled: median of {len(significant)} significant estimates"


def delag(t, labels, phase, r, r_dot, xi, cycle, units, lag, pool=()) -> tuple[LagEstimate, tuple | None]:
    """The lag estimate and, when tau > 0, the de-lagged data for eq. 13: S r, D[integral r_dot dt] and the
    target D[integral xi dt] + tau D[xi] (module docstring). ``lag`` "auto" is "fit" that never refuses a
    recording: one the estimate cannot use (irregular sampling, too few samples
    for its regression) gets no lag model, with the reason as its rule. ``pool``: the (estimate, standard
    error) in cycles of earlier recordings of the same body; with it the lag used is ``pooled_lag`` of them
    and this recording's estimate (the estimate reported stays this recording's own)."""
    rate = float(cycle.phase_rate_)
    to_cycles = rate / TWO_PI
    if lag == "auto":
        try:
            return delag(t, labels, phase, r, r_dot, xi, cycle, units, "fit", pool)
        except InputError as exc:
            return LagEstimate(0.0, None, None, f"not estimated ({exc}): no lag"), None
    r_s = smooth_per_trial(t, labels, r)
    rdot_s = smooth_per_trial(t, labels, integrate_per_trial(t, labels, r_dot), deriv=1)
    y = smooth_per_trial(t, labels, integrate_per_trial(t, labels, xi), deriv=1)
    z = smooth_per_trial(t, labels, xi, deriv=1)
    if lag == "fit":  # "auto" was answered above, as "fit" that never refuses
        tau, se = estimate_lag(phase, r_s, rdot_s, y, z, cycle, units)
        used = tau > LAG_Z * se
        estimate = LagEstimate(
            cycles=tau * to_cycles if used else 0.0,
            estimate=tau * to_cycles,
            std_error=se * to_cycles if np.isfinite(se) else None,
            rule="fitted" if used else f"not significant (estimate below {LAG_Z:g} standard errors): no lag",
        )
        if len(pool):
            cycles, rule = pooled_lag([*pool, (tau * to_cycles, estimate.std_error)])
            estimate = LagEstimate(cycles, estimate.estimate, estimate.std_error, rule)
    else:
        estimate = LagEstimate(cycles=float(lag), estimate=None, std_error=None, rule="named")
    if estimate.cycles == 0.0:
        return estimate, None
    tau_s = estimate.cycles / to_cycles
    return estimate, (r_s, rdot_s, y + tau_s * z)
