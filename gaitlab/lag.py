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

tau is estimated with the connection (equation error): the regressions of y = D[integral xi dt] and
z = D[xi] on eq. 13's design (same bins, window, ridge and smoothing order) leave residuals e_y, e_z, and
the de-lagged residual is m = e_y + tau e_z. z carries the model's misfit m / tau, so regressing e_y on
e_z attenuates tau (measured: 0.035-0.040 for 0.1); the reverse regression, e_z on e_y, is consistent
when the misfit is uncorrelated with e_y: tau_hat = -<e_y, e_y> / <e_z, e_y> (components weighted by
1 / var e_y), with a sandwich standard error clustered by whole cycles. Its bias is +|m|^2 / (tau |e_z|^2):
the misfit's share. Measured on the simulator (tau = 0.1 cycle, 200 samples per cycle, 30 cycles):
tau_hat 0.103 at 3 links, 0.121-0.122 at 9 links (and 0.13-0.22 along a 9-link optimization's path); the
bias does not shrink with cycles, so the 95 % interval (+-0.002 at 30 cycles) does not cover the simulated
value, and the fitted tau leaves A about 3 % off at 3 links. An over-estimate costs the 9-link gradient
less than an under-estimate (cosine 0.88-0.89 at the fitted 0.122, 0.73-0.86 at the true 0.1, 0.03-0.40
at 0.08), so the reverse regression's upward bias is the safer side. ``body_lag="fit"`` (LocalModel)
uses tau_hat when it exceeds LAG_Z standard errors, else tau = 0: today's fit on the raw data exactly; a
number names tau in cycles (0 = no lag model).
"""

from __future__ import annotations

import copy
import numbers
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.signal import savgol_filter

from gaitlab.constants import TWO_PI
from gaitlab.errors import InputError
from gaitlab.table import default_window

LAG_Z = 3.0  # a fitted lag is used when it exceeds this many standard errors
LAG_POLYORDER = 3  # the smoother S: the table's default derivative filter (gaitlab.table.default_window)
LAG_WINDOW = default_window(LAG_POLYORDER)


def check_lag(lag: Any) -> float | str | None:
    """A body_lag setting as given (None, "fit" or a time constant in cycles in [0, 10]), else InputError."""
    if lag is None or (isinstance(lag, str) and lag == "fit"):
        return lag
    if isinstance(lag, bool) or not isinstance(lag, numbers.Real) or not 0.0 <= float(lag) <= 10.0:
        raise InputError(
            f"body_lag must be None, 'fit' or a time constant in cycles in [0, 10]; got {lag!r}", field="body_lag"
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


def estimate_lag(connection: Any, phase, r_s, rdot_s, y, z, cycle, units) -> tuple[float, float]:
    """Reverse-regression estimate of tau (seconds) and its cycle-clustered standard error (module
    docstring). ``connection`` is an unfitted ConnectionRegression (copied, not modified)."""
    fit_y = copy.deepcopy(connection).fit(phase, r_s, rdot_s, y, cycle, units=units)
    fit_z = copy.deepcopy(connection)
    fit_z.phase_bins, fit_z.window = int(fit_y.phase_bins_.size), float(fit_y.window_)
    fit_z.smoothing_order, fit_z.ridge, fit_z.diagnostics = int(fit_y.smoothing_order_), float(fit_y.ridge_), False
    fit_z.fit(phase, r_s, rdot_s, z, cycle, units=units)
    e_y = y - fit_y.predict(phase, r_s, rdot_s)
    e_z = z - fit_z.predict(phase, r_s, rdot_s)
    w = 1.0 / np.maximum(np.mean(e_y**2, axis=0), 1e-300)
    slope = float(np.sum(w * e_z * e_y))
    if slope == 0.0:  # e_z and e_y uncorrelated: no lag is identified
        return 0.0, np.inf
    tau = -float(np.sum(w * e_y * e_y)) / slope
    U = int(units.max()) + 1
    per_unit = np.bincount(units, np.sum(w * e_y * (e_y + tau * e_z), axis=1), minlength=U)
    return tau, float(np.sqrt(U / max(U - 1, 1) * np.sum(per_unit**2)) / abs(slope))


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


def delag(t, labels, phase, r, r_dot, xi, cycle, units, connection, lag) -> tuple[LagEstimate, tuple | None]:
    """The lag estimate and, when tau > 0, the de-lagged data for eq. 13: S r, D[integral r_dot dt] and the
    target D[integral xi dt] + tau D[xi] (module docstring)."""
    rate = float(cycle.phase_rate_)
    to_cycles = rate / TWO_PI
    r_s = smooth_per_trial(t, labels, r)
    rdot_s = smooth_per_trial(t, labels, integrate_per_trial(t, labels, r_dot), deriv=1)
    y = smooth_per_trial(t, labels, integrate_per_trial(t, labels, xi), deriv=1)
    z = smooth_per_trial(t, labels, xi, deriv=1)
    if lag == "fit":
        tau, se = estimate_lag(connection, phase, r_s, rdot_s, y, z, cycle, units)
        used = tau > LAG_Z * se
        estimate = LagEstimate(
            cycles=tau * to_cycles if used else 0.0,
            estimate=tau * to_cycles,
            std_error=se * to_cycles if np.isfinite(se) else None,
            rule="fitted" if used else f"not significant (estimate below {LAG_Z:g} standard errors): no lag",
        )
    else:
        estimate = LagEstimate(cycles=float(lag), estimate=None, std_error=None, rule="named")
    if estimate.cycles == 0.0:
        return estimate, None
    tau_s = estimate.cycles / to_cycles
    return estimate, (r_s, rdot_s, y + tau_s * z)
