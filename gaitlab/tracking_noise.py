"""Measurement (tracking) noise: its level from the data, with an interval, and what the connection fit
needs to correct for it (issue 13; gaitlab.model.LocalModel's ``shape_noise``).

A tracker adds white noise (standard deviation sigma, independent from sample to sample) to the recorded
shapes and poses. Regressing body velocity on noisy shapes and their estimated velocities attenuates the
connection toward zero (errors in variables). The fit is corrected by adjusted least squares
(gaitlab.connection.ConnectionRegression.noise_correction), which needs the noise variance of r (sigma^2)
and of the velocity estimate (sigma^2 times the derivative filter's noise gain, `derivative_noise_gain`).

Why this route (measured on the 3-link swimmer at 30 samples per cycle, RESULTS.md ## Estimator
consistency): the alternative that needs no noise level, fitting the integrated form (displacement over
a step against the window-averaged features) with two interleaved copies of the recording (even and odd
samples: independent noise) instrumenting each other, is unbiased for noise but, with the window a third
of a cycle that the noise needs, the window's Taylor remainder biases the clean fit (A 0.94-0.97, dA
0.76-0.83 of the swimmer's against 0.99 and 0.94 for the per-sample design), and a shorter window leaves
the copies too weak as instruments. The per-sample design with the Savitzky-Golay velocity keeps the
clean fit's accuracy; its correction needs sigma, which the second differences give to a few per cent.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.signal import savgol_filter

from gaitlab.constants import TWO_PI
from gaitlab.errors import InputError
from gaitlab.table import TrajectoryTable, estimate_derivative

NOISE_BLOCKS = 10  # contiguous blocks of the recording for the noise level's interval
NOISE_FLOOR = 1e-3  # rad: a tracking noise below this is treated as absent (rounding, a careful tracker)
NOISE_Z = 3.0  # the noise variance must exceed NOISE_FLOOR^2 by this many standard errors to count as shown
LAGS = np.arange(1, 5)  # lags of the second differences


@dataclass(frozen=True)
class NoiseLevel:
    """Tracking-noise standard deviation of each shape coordinate (d,) with its 95 % interval (from the
    spread over NOISE_BLOCKS contiguous blocks), and whether the data show it: `detected` when the mean
    variance over the coordinates exceeds NOISE_FLOOR^2 by NOISE_Z standard errors."""

    sigma: np.ndarray
    low: np.ndarray
    high: np.ndarray
    z: float  # (mean variance - NOISE_FLOOR^2) / its standard error
    detected: bool

    def to_dict(self) -> dict[str, Any]:
        return {
            "sigma": self.sigma.tolist(),
            "interval_95": [self.low.tolist(), self.high.tolist()],
            "z": self.z,
            "detected": self.detected,
        }


def second_difference_variance(e: np.ndarray) -> np.ndarray:
    """Per column of e (n, d), the white-noise variance s^2 from the variances V_L of the second differences
    e_{i+L} - 2 e_i + e_{i-L}, L = 1..4: V_L = 6 s^2 + c L + k L^4 (white noise; a Brownian-like process
    noise as in eq. 18; residual smooth motion), fitted by least squares (not floored)."""
    V = np.array([np.mean((e[2 * L :] - 2 * e[L:-L] + e[: -2 * L]) ** 2, axis=0) for L in LAGS])
    design = np.column_stack([np.full(LAGS.size, 6.0), LAGS, LAGS**4.0])
    return np.linalg.lstsq(design, V, rcond=None)[0][0]


def estimate_tracking_noise(
    tables: Sequence[TrajectoryTable], phases: Sequence[np.ndarray], cycle: Any, blocks: int = NOISE_BLOCKS
) -> NoiseLevel:
    """Tracking-noise level of the shapes from the high-frequency residual of the off-cycle offset
    e = r - theta(smoothed phase) (`smoothed_phase`: the Phaser's own phase absorbs the noise's tangential
    part, 20 % of the variance on the 3-link swimmer at 30 samples per cycle): `second_difference_variance`
    per contiguous block of every trial (about `blocks` blocks in all, each of >= 20 samples); the estimate
    is the blocks' mean weighted by their samples, its interval mean +- 1.96 standard errors over blocks."""
    parts = []
    for table, phase in zip(tables, phases, strict=True):
        e = np.asarray(table.shapes(), float) - cycle.shape(smoothed_phase(table, phase))
        labels = table.trial_labels()
        parts += [e[labels == k] for k in np.unique(labels)]
    total = sum(len(x) for x in parts)
    per_block = max(total // blocks, 20)
    chunks = [x[i : i + per_block] for x in parts for i in range(0, len(x), per_block)]
    chunks = [c for c in chunks if len(c) >= 20]
    if len(chunks) < 2:
        raise InputError(f"tracking noise: need at least 40 samples in a trial to estimate its level, got {total}")
    est = np.array([second_difference_variance(c) for c in chunks])
    w = np.array([len(c) for c in chunks], float)
    w /= w.sum()
    var = w @ est
    dof = len(w) - 1
    se = np.sqrt((w @ (est - var) ** 2) / dof)
    mean_se = float(np.sqrt((w @ (est.mean(1) - var.mean()) ** 2) / dof))
    z = float((var.mean() - NOISE_FLOOR**2) / max(mean_se, 1e-300))
    return NoiseLevel(
        sigma=np.sqrt(np.maximum(var, 0.0)),
        low=np.sqrt(np.maximum(var - 1.96 * se, 0.0)),
        high=np.sqrt(np.maximum(var + 1.96 * se, 0.0)),
        z=z,
        detected=z > NOISE_Z,
    )


def derivative_noise_gain(table: TrajectoryTable) -> float:
    """Variance of the table's velocity estimate (`estimate_derivative`) per unit variance of white noise on
    the positions: sum_k w_k^2 of its weights, from its response to a unit impulse at a trial's middle row."""
    rows = np.flatnonzero(table.trial_labels() == table.trial_labels()[0])
    t = table.times()[rows]
    impulse = np.zeros(t.size)
    impulse[t.size // 2] = 1.0
    return float(np.sum(estimate_derivative(t, impulse) ** 2))


def smoothed_phase(table: TrajectoryTable, phase: np.ndarray) -> np.ndarray:
    """The estimated phase smoothed over about half a cycle (Savitzky-Golay, cubic, per trial).

    Under tracking noise the Phaser's phase carries each sample's own shape noise (its Hilbert angle reads
    the sample), so binning samples by it selects on their noise (the tangential part of the noise is
    absorbed into the phase) and the regressors' noise is no longer what the correction assumes; a phase
    smoothed over many samples depends on any one of them by O(1 / window) only."""
    out = np.array(phase, dtype=float)
    labels = table.trial_labels()
    for k in np.unique(labels):
        rows = np.flatnonzero(labels == k)
        per_cycle = rows.size * TWO_PI / max(out[rows[-1]] - out[rows[0]], 1e-12)
        window = int(max(5, per_cycle // 2)) | 1
        if rows.size > window:
            out[rows] = savgol_filter(out[rows], window, 3)
    return out
