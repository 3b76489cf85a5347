"""Phase estimation for rhythmic multichannel recordings (paper sec. 4).

`Phaser` is our own implementation of the Phaser algorithm of Revzen & Guckenheimer (2008), "Estimating the
phase of synchronized oscillators", as follows (the phase layer of docs/ARCHITECTURE.md):

1. z-score every channel (training mean and standard deviation); remove each trial's own mean;
2. protophase per channel: angle of the analytic signal (Hilbert transform; uneven sample times are
   resampled onto an even grid for it), unwrapped;
3. per channel, a Fourier-series correction that makes phase advance uniformly: fit the protophase rate
   d theta/dt as a Fourier series f(theta) (least squares weighted by the squared analytic-signal amplitude;
   order by cross-validation over cycles, or `order`), invert to
   dt/dtheta = 1/f, normalize its mean to 1 and integrate term by term:
   phi = theta + sum_{n != 0} c_n / (i n) e^{i n theta}, with c_n the Fourier coefficients of dt/dtheta;
4. align the channels at a Poincare section: the upward zero crossings of the low-passed section channel
   (default: the first channel that oscillates at the gait's rhythm, see 5); each channel's phase is
   shifted to have circular mean 0 there;
5. combine the channels by the leading (complex) principal component of their phasors rho_c e^{i phi_c};
   its angle is a combined protophase. Channels whose protophase does not advance at the rhythm (half to
   twice the cycles of the largest-variance channel: noise-only or harmonic channels) get no weight;
6. apply one more Fourier correction (step 3) to it and shift it to be zero at the section.
The result is unwrapped phase; the learned z-score, corrections, offsets and weights apply to any new trial.

Edge effects of the Hilbert transform: the FFT treats a record as periodic, so the jump between its two
ends distorts the analytic signal near both ends.  `analytic_signal` pads each end with whole periods of
the record's own first and last cycles (the local period at each end is chosen by matching the record
against itself near the period of the dominant spectral peak), so the padded record continues smoothly and
the distortion is pushed into the discarded padding.  Records shorter than about 1.5 periods, or without a
spectral peak, are mirror-padded instead.

Simpler estimators for comparison: `hilbert_phase` (plain Hilbert angle of the first principal component)
and `kralemann_phase` (Kralemann et al. 2008 protophase-to-phase transform of that angle).
"""

from __future__ import annotations

import warnings
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt
import scipy.fft
import scipy.linalg
import scipy.signal

from gaitlab.constants import TWO_PI
from gaitlab.errors import InputError
from gaitlab.fourier import fourier_design, select_order
from gaitlab.table import is_regular

__all__ = [
    "Phaser",
    "PhaseDiagnostics",
    "analytic_signal",
    "hilbert_phase",
    "kralemann_phase",
    "circular_rms_error",
    "cycle_groups",
    "cycle_starts",
]

_GRID = 512  # grid on which dt/dtheta = 1/f(theta) is sampled for its Fourier coefficients
_MAX_CORRECTION_HARMONICS = 64
_TABLE = 8192  # grid on which a correction is tabulated for evaluation
_CV_SAMPLES = 50_000  # order selection uses at most this many (strided) samples
RHYTHM_RATIO = 2.0  # a channel whose protophase makes 1/2..2 x the main channel's cycles oscillates with it
MIN_PHASE_CYCLES = 2.0  # fewer cycles than this give no phase estimate (nor held-out cycles to choose its order)
MAX_GRID_FACTOR = 4  # the even grid of an unevenly sampled record has at most this many points per sample


# ----------------------------------------------------------------------------- cutting phase into cycles
def cycle_starts(phase: npt.ArrayLike) -> np.ndarray:
    """Indices of the samples at which an unwrapped phase record enters a new whole cycle: where
    floor(phase / 2 pi) increases (the first sample past each crossing of a multiple of 2 pi)."""
    count = np.floor(np.asarray(phase, dtype=float) / TWO_PI)
    return np.flatnonzero(np.diff(count) > 0) + 1


def cycle_groups(phase: npt.ArrayLike) -> np.ndarray:
    """Integer cycle label per sample: a new cycle starts where floor(phase / 2 pi) changes or the phase
    jumps by more than pi (a wrap of wrapped phase, or the start of another trial)."""
    phase = np.asarray(phase, dtype=float)
    turn = np.floor(phase / TWO_PI)
    new = (np.diff(turn) != 0) | (np.abs(np.diff(phase)) > np.pi)
    return np.concatenate([[0], np.cumsum(new)])


# ---------------------------------------------------------------------------------------------- helpers
def _wrap(angle: np.ndarray) -> np.ndarray:
    return np.angle(np.exp(1j * angle))


def _unwrap(angle: np.ndarray) -> np.ndarray:
    """np.unwrap along axis 0 (steps taken modulo 2 pi into [-pi, pi)), with fewer temporaries."""
    step = np.diff(angle, axis=0)
    step -= TWO_PI * np.round(step / TWO_PI)
    out = np.empty_like(angle)
    out[0] = angle[0]
    np.cumsum(step, axis=0, out=out[1:])
    out[1:] += angle[0]
    return out


def circular_rms_error(estimated: npt.ArrayLike, true: npt.ArrayLike) -> float:
    """RMS of the wrapped difference estimated - true after removing its circular-mean offset (radians)."""
    estimated = np.asarray(estimated, dtype=float)
    true = np.asarray(true, dtype=float)
    if estimated.shape != true.shape:
        raise InputError(f"estimated {estimated.shape} and true {true.shape} phases must have the same shape")
    diff = estimated - true
    offset = np.angle(np.mean(np.exp(1j * diff)))
    return float(np.sqrt(np.mean(_wrap(diff - offset) ** 2)))


def _dominant_period(Z: np.ndarray) -> float | None:
    """Period (samples) of the largest peak of the summed power spectrum of (at most the first 2^16 samples
    of) Z; None below two cycles.  Only used to choose the padding."""
    Z = Z[: 1 << 16]
    n = len(Z)
    power = np.sum(np.abs(scipy.fft.rfft(Z - Z.mean(axis=0), axis=0)) ** 2, axis=1)
    power[0] = 0.0
    k = int(np.argmax(power))
    if k < 2 or k >= len(power) - 1:
        return None
    a, b, c = np.log(power[k - 1 : k + 2] + 1e-300)
    denom = a - 2 * b + c
    shift = 0.5 * (a - c) / denom if denom < 0 else 0.0
    return n / (k + float(np.clip(shift, -0.5, 0.5)))


def _local_period(Z: np.ndarray, period: float, at_end: bool) -> int:
    """Lag q near `period` at which the record best repeats itself at its start (or end)."""
    n = len(Z)
    w = max(2, int(round(period / 4)))
    lags = np.arange(max(2, int(0.8 * period)), min(int(np.ceil(1.2 * period)), n - w) + 1)
    if at_end:
        ref = Z[n - w :]
        idx = n - w - lags[:, None] + np.arange(w)
    else:
        ref = Z[:w]
        idx = lags[:, None] + np.arange(w)
    mismatch = np.sum((Z[idx] - ref) ** 2, axis=(1, 2))
    return int(lags[np.argmin(mismatch)])


def analytic_signal(Z: npt.ArrayLike, times: npt.ArrayLike | None = None) -> np.ndarray:
    """Analytic signal (n, c) of each column of Z (n, c) via scipy.signal.hilbert, with periodic padding
    (whole local periods at each end; mirror padding for records under ~1.5 periods) against edge effects.

    The Hilbert transform assumes even sampling: with ``times`` that are uneven (dropped frames, jitter),
    Z is interpolated linearly onto an even grid at the median step (at most MAX_GRID_FACTOR x n points),
    transformed there, and the analytic signal interpolated back to ``times``."""
    Z = np.asarray(Z, dtype=float)
    squeeze = Z.ndim == 1
    Z = Z[:, None] if squeeze else Z
    if times is not None and not is_regular(times):
        out = _analytic_signal_uneven(Z, np.asarray(times, dtype=float))
        return out[:, 0] if squeeze else out
    n = len(Z)
    period = _dominant_period(Z) if n >= 8 else None
    pad = int(round(2 * period)) if period is not None else n // 2
    total = scipy.fft.next_fast_len(n + 2 * pad, real=True)
    front = pad + (total - n - 2 * pad) // 2
    back = total - n - front
    if period is not None and n >= 1.5 * period + period / 4 + 2:
        q1 = _local_period(Z, period, at_end=False)
        q2 = _local_period(Z, period, at_end=True)
        index = np.concatenate([np.arange(-front, 0) % q1, np.arange(n), n - q2 + np.arange(back) % q2])
    else:
        # mirror padding (reflect about the end samples), repeated if the pad exceeds the record
        base = np.concatenate([np.arange(n), np.arange(n - 2, 0, -1)]) if n > 1 else np.zeros(1, dtype=int)
        index = base[np.arange(-front, n + back) % len(base)]
    out = scipy.signal.hilbert(Z[index], axis=0)[front : front + n]
    return out[:, 0] if squeeze else out


def _analytic_signal_uneven(Z: np.ndarray, t: np.ndarray) -> np.ndarray:
    """analytic_signal of samples Z (n, c) at uneven times t, through an even grid (see analytic_signal)."""
    n, span = len(t), t[-1] - t[0]
    step = max(float(np.median(np.diff(t))), span / (MAX_GRID_FACTOR * n))
    grid = t[0] + step * np.arange(int(np.floor(span / step)) + 1)
    even = np.column_stack([np.interp(grid, t, z) for z in Z.T])
    a = analytic_signal(even)
    return np.column_stack(
        [np.interp(t, grid, a[:, j].real) + 1j * np.interp(t, grid, a[:, j].imag) for j in range(a.shape[1])]
    )


def _first_pc(X: npt.ArrayLike) -> np.ndarray:
    """Scores on the first principal component of the z-scored columns of X (sign: largest loading > 0)."""
    Z = np.asarray(X, dtype=float)
    Z = Z[:, None] if Z.ndim == 1 else Z
    std = Z.std(axis=0)
    if np.any(std == 0) or not np.all(np.isfinite(Z)):
        raise InputError("every channel must be finite and non-constant")
    Z = (Z - Z.mean(axis=0)) / std
    _, _, vt = np.linalg.svd(Z, full_matrices=False)
    v = vt[0] * np.sign(vt[0][np.argmax(np.abs(vt[0]))])
    return Z @ v


def hilbert_phase(X: npt.ArrayLike) -> np.ndarray:
    """Plain estimator: unwrapped angle of the analytic signal of the first principal component of X."""
    return _unwrap(np.angle(analytic_signal(_first_pc(X))))


def kralemann_phase(X: npt.ArrayLike, order: int = 10) -> np.ndarray:
    """Kralemann et al. (2008) protophase-to-phase transform of the Hilbert protophase theta of the first PC:
    phi = theta + sum_{0<|n|<=order} S_n / (i n) (e^{i n theta} - 1), S_n = <e^{-i n theta}> over samples."""
    theta = hilbert_phase(X)
    n = np.arange(1, order + 1)
    S = np.mean(np.exp(-1j * n[:, None] * theta[None, :]), axis=1)
    terms = (S / (1j * n))[:, None] * (np.exp(1j * n[:, None] * theta[None, :]) - 1.0)
    return theta + 2.0 * np.real(terms.sum(axis=0))


# ---------------------------------------------------------------------------------- Fourier correction
class _Correction(NamedTuple):
    """phi = theta + sum_n 2 Re(c_n / (i n) (e^{i n theta} - 1)), c_n Fourier coefficients of dt/dtheta.

    For evaluation the periodic part is tabulated on 8192 points per cycle and interpolated linearly (cost
    independent of the number of harmonics; error below 1e-7 max|d^2 phi/d theta^2| rad)."""

    harmonics: np.ndarray  # c_1..c_K (complex)
    order: int  # order of the fitted rate series f(theta)
    floored: bool  # f(theta) had to be floored (rate near zero or negative somewhere)

    def periodic(self, theta: np.ndarray) -> np.ndarray:
        n = np.arange(1, len(self.harmonics) + 1)
        terms = (self.harmonics / (1j * n)) * (np.exp(1j * np.multiply.outer(theta, n)) - 1.0)
        return 2.0 * terms.real.sum(axis=-1)

    def apply(self, theta: np.ndarray) -> np.ndarray:
        if len(self.harmonics) == 0:
            return theta.copy()
        grid = np.linspace(0.0, TWO_PI, _TABLE + 1)
        return theta + np.interp(np.mod(theta, TWO_PI), grid, self.periodic(grid))


def _fit_correction(
    thetas: list[np.ndarray], times: list[np.ndarray], amplitudes: list[np.ndarray], order: int | None, max_order: int
) -> _Correction:
    """Fit d theta/dt ~ f(theta mod 2 pi) (Fourier series, least squares weighted by the squared amplitude
    rho^2: a protophase is unreliable where its analytic signal is small), invert to dt/dtheta and take its
    Fourier coefficients."""
    theta = np.concatenate(thetas)
    rate = np.concatenate([np.gradient(th, t) for th, t in zip(thetas, times, strict=True)])
    groups = np.concatenate([cycle_groups(th) + 1_000_000 * k for k, th in enumerate(thetas)])
    phi = np.mod(theta, TWO_PI)
    w = np.concatenate(amplitudes) ** 2
    w = w / w.mean()
    if order is None:
        stride = max(1, len(theta) // _CV_SAMPLES)
        order, _ = select_order(
            phi[::stride], rate[::stride], groups[::stride], max_order, min_order=0, weights=w[::stride]
        )
    sw = np.sqrt(w)
    beta = scipy.linalg.lstsq(fourier_design(phi, order) * sw[:, None], rate * sw)[0]
    grid = np.arange(_GRID) * TWO_PI / _GRID
    f = fourier_design(grid, order) @ beta
    mean_rate = beta[0]
    if mean_rate <= 0:
        return _Correction(np.zeros(0, dtype=complex), order, True)
    floor = 0.05 * mean_rate
    floored = bool(np.any(f < floor))
    h = 1.0 / np.maximum(f, floor)
    c = np.fft.rfft(h / h.mean())[1:] / _GRID
    keep = np.flatnonzero(2 * np.abs(c) / np.arange(1, len(c) + 1) > 1e-7)
    K = min(int(keep[-1]) + 1 if len(keep) else 0, _MAX_CORRECTION_HARMONICS)
    return _Correction(c[:K], order, floored)


# ------------------------------------------------------------------------------------------- Phaser
class PhaseDiagnostics(NamedTuple):
    """Per-sample phase diagnostics (see Phaser.diagnose)."""

    phase: np.ndarray  # unwrapped phase (n,)
    rate: np.ndarray  # locally smoothed d phase/dt (n,), rad per time unit (per sample without times)
    amplitude: np.ndarray  # combined phasor amplitude rho / its training median (n,)
    reversal: np.ndarray  # bool (n,): rotation in channel space (or the phase) running backwards
    pause: np.ndarray  # bool (n,): amplitude below pause_threshold (the oscillation stalls)


class Phaser:
    """Phaser phase estimator (Revzen & Guckenheimer 2008) trained on a list of trials.

    Parameters
    ----------
    order : Fourier order of every phase correction; None chooses each by cross-validation over cycles.
    section : index of the channel whose low-passed upward zero crossing defines phase zero (default 0).
    max_order : largest correction order considered when `order` is None.
    min_cycles : fewer cycles than this in a trial triggers a warning.
    pause_threshold : combined amplitude below this fraction of its median counts as a pause.

    Learned: `n_channels_`, `mean_`, `scale_`, `channel_corrections_`, `channel_offsets_`, `weights_`
    (complex principal-component weights), `correction_`, `offset_`, `period_` (samples per cycle),
    `rotation_weights_` / `rotation_r2_` (linear map channels -> e^{i phase} used to flag reversals),
    `quality_` (dict), `warnings_` (list of str).
    """

    def __init__(
        self,
        order: int | None = None,
        section: int | None = None,
        max_order: int = 12,
        min_cycles: float = 7.0,
        pause_threshold: float = 0.25,
    ) -> None:
        self.order = order
        self.section = section
        self.max_order = max_order
        self.min_cycles = min_cycles
        self.pause_threshold = pause_threshold

    # ---------------------------------------------------------------- input handling
    @staticmethod
    def _split(X: Any, times: Any = None) -> tuple[list[np.ndarray], list[np.ndarray | None], list[np.ndarray] | None]:
        """(arrays, times, row indices) per trial from a TrajectoryTable, a list of arrays or one array."""
        if hasattr(X, "shapes") and hasattr(X, "data"):  # TrajectoryTable (duck-typed: no import cycle)
            shapes = np.asarray(X.shapes(), dtype=float)
            t = np.asarray(X.times(), dtype=float)
            if "trial" in X.data.columns:
                labels = X.data["trial"].to_numpy()
                rows = [np.flatnonzero(labels == k) for k in np.unique(labels)]
            else:
                rows = [np.arange(len(shapes))]
            return [shapes[i] for i in rows], [t[i] for i in rows], rows
        if isinstance(X, np.ndarray) or not isinstance(X, (list, tuple)):
            arrays = [np.asarray(X, dtype=float)]
            times = None if times is None else [times]
        else:
            arrays = [np.asarray(x, dtype=float) for x in X]
        if times is None:
            times = [None] * len(arrays)
        if len(times) != len(arrays):
            raise InputError(f"times has {len(times)} entries for {len(arrays)} trials")
        return arrays, list(times), None

    def _prepare(self, arrays: list[np.ndarray], times: list[np.ndarray | None], fitting: bool):
        if not arrays:
            raise InputError("no trials given")
        out_x, out_t = [], []
        for k, (x, t) in enumerate(zip(arrays, times, strict=True)):
            x = x[:, None] if x.ndim == 1 else x
            if x.ndim != 2:
                raise InputError(f"trial {k} must be a (n, channels) array, got shape {x.shape}")
            if len(x) < 16:
                raise InputError(f"trial {k} has {len(x)} samples; at least 16 are needed")
            if not fitting and x.shape[1] != self.n_channels_:
                raise InputError(f"trial {k} has {x.shape[1]} channels; the Phaser was fitted on {self.n_channels_}")
            bad = ~np.isfinite(x).all(axis=1)
            if bad.any():
                rows = np.flatnonzero(bad)
                raise InputError(f"trial {k} has non-finite values in rows {rows[0]}..{rows[-1]}")
            if t is None:
                t = np.arange(len(x), dtype=float)
            t = np.asarray(t, dtype=float)
            if t.shape != (len(x),) or np.any(np.diff(t) <= 0):
                raise InputError(f"times of trial {k} must be strictly increasing with one entry per sample")
            out_x.append(x)
            out_t.append(t)
        if len({x.shape[1] for x in out_x}) != 1:
            raise InputError("all trials must have the same number of channels")
        return out_x, out_t

    # ---------------------------------------------------------------- the algorithm
    def _protophases(self, x: np.ndarray, t: np.ndarray):
        """Per-channel unwrapped protophase theta (n, c), amplitude rho (n, c), z-scored centred channels,
        of a trial sampled at times t."""
        z = (x - self.mean_) / self.scale_
        z = z - z.mean(axis=0)
        a = analytic_signal(z, t)
        return _unwrap(np.angle(a)), np.abs(a), z

    def _section_crossings(self, z: np.ndarray, period: float) -> np.ndarray:
        """Fractional sample positions of upward zero crossings of the low-passed section channel."""
        s = z[:, self._section]
        wn = 3.0 / period  # cutoff 1.5 x the fundamental, relative to Nyquist
        if wn < 1.0 and len(s) > 15:
            s = scipy.signal.sosfiltfilt(scipy.signal.butter(2, wn, output="sos"), s)
        i = np.flatnonzero((s[:-1] < 0) & (s[1:] >= 0))
        return i + (-s[i] / (s[i + 1] - s[i]))

    @staticmethod
    def _at(values: np.ndarray, positions: np.ndarray) -> np.ndarray:
        """Linear interpolation of values (n, ...) at fractional sample positions."""
        i = np.minimum(np.floor(positions).astype(int), len(values) - 2)
        a = (positions - i).reshape((-1,) + (1,) * (values.ndim - 1))
        return values[i] * (1 - a) + values[i + 1] * a

    def _channel_phases(self, theta: np.ndarray) -> np.ndarray:
        return (
            np.stack([c.apply(theta[:, j]) for j, c in enumerate(self.channel_corrections_)], axis=1)
            - self.channel_offsets_
        )

    def _combine(self, phi: np.ndarray, rho: np.ndarray) -> np.ndarray:
        """sum_c w_c rho_c e^{i phi_c} (real arithmetic: faster than a complex exponential)."""
        re, im = rho * np.cos(phi), rho * np.sin(phi)
        wr, wi = self.weights_.real, self.weights_.imag
        return (re @ wr - im @ wi) + 1j * (re @ wi + im @ wr)

    def fit(self, trials: Any, times: list[npt.ArrayLike] | None = None) -> Phaser:
        """Learn z-score, corrections, section offsets and channel weights from trials (list of (n_k, c)
        arrays, one array, or a TrajectoryTable using its shape columns per trial); `times` optional."""
        self._fit(trials, times)
        return self

    def fit_transform(self, trials: Any, times: list[npt.ArrayLike] | None = None) -> np.ndarray:
        """fit(trials) and the phase of every training sample (trials concatenated, or per table row); the
        same as fit(trials).transform(trials) without computing the analytic signals twice."""
        phases, rows = self._fit(trials, times)
        if rows is None:
            return np.concatenate(phases)
        out = np.empty(sum(len(r) for r in rows))
        for ph, r in zip(phases, rows, strict=True):
            out[r] = ph
        return out

    def _fit(self, trials: Any, times: list[npt.ArrayLike] | None) -> tuple[list[np.ndarray], list[np.ndarray] | None]:
        """The whole fit (steps 1-6 of the module docstring); returns the training phases per trial and rows."""
        arrays, ts, rows = self._split(trials, times)
        xs, ts = self._prepare(arrays, ts, fitting=True)
        allx = np.concatenate(xs)
        self.n_channels_ = allx.shape[1]
        if self.section is not None and not 0 <= int(self.section) < self.n_channels_:
            raise InputError(f"section must be a channel index in 0..{self.n_channels_ - 1}, got {self.section}")
        self.mean_ = allx.mean(axis=0)
        self.scale_ = allx.std(axis=0)
        flat = np.flatnonzero(~(self.scale_ > 0))
        if len(flat):
            raise InputError(f"channel(s) {flat.tolist()} are constant; drop them before phase estimation")
        proto = [self._protophases(x, t) for x, t in zip(xs, ts, strict=True)]
        thetas = [p[0] for p in proto]
        self.rhythmic_ = self._rhythmic_channels(thetas)
        section = int(np.flatnonzero(self.rhythmic_)[0]) if self.section is None else int(self.section)
        self.rhythmic_[section] = True
        self._section = section
        cycles = sum(th[-1, section] - th[0, section] for th in thetas) / TWO_PI
        if cycles < MIN_PHASE_CYCLES:
            raise InputError(
                f"recording too short for a phase estimate: {len(allx)} samples, the main channel makes "
                f"{cycles:.1f} cycles; at least {MIN_PHASE_CYCLES:g} are needed"
            )
        # 3. per-channel corrections
        self.channel_corrections_ = [
            _fit_correction([th[:, j] for th in thetas], ts, [p[1][:, j] for p in proto], self.order, self.max_order)
            for j in range(self.n_channels_)
        ]
        self.channel_offsets_ = np.zeros(self.n_channels_)
        phis = [self._channel_phases(th) for th in thetas]
        # 4. align at the Poincare section
        rate = np.mean([np.mean(np.diff(th[:, section])) for th in thetas])
        self.period_ = float(TWO_PI / rate) if rate > 0 else float(len(allx))
        crossings = [self._section_crossings(p[2], self.period_) for p in proto]
        at_section = [self._at(ph, c) for ph, c in zip(phis, crossings, strict=True) if len(c)]
        if not at_section:
            raise InputError(f"section channel {section} never crosses zero upward; the data are not rhythmic")
        at = np.concatenate(at_section)
        self.channel_offsets_ = np.angle(np.mean(np.exp(1j * at), axis=0))
        phis = [ph - self.channel_offsets_ for ph in phis]
        # 5. leading complex principal component of the phasors
        re = np.concatenate([p[1] * np.cos(ph) for p, ph in zip(proto, phis, strict=True)])
        im = np.concatenate([p[1] * np.sin(ph) for p, ph in zip(proto, phis, strict=True)])
        gram = re.T @ re + im.T @ im + 1j * (re.T @ im - im.T @ re)  # Z^H Z, Z = re + i im
        keep = np.flatnonzero(self.rhythmic_)
        v = np.zeros(self.n_channels_, dtype=complex)  # channels off the rhythm get no weight
        v[keep] = np.linalg.eigh(gram[np.ix_(keep, keep)])[1][:, -1]
        self.weights_ = v * np.exp(-1j * np.angle(v.sum()))
        combined = [self._combine(ph, p[1]) for ph, p in zip(phis, proto, strict=True)]
        psis = [_unwrap(np.angle(u)) for u in combined]
        # 6. final correction, phase zero at the section
        self.correction_ = _fit_correction(psis, ts, [np.abs(u) for u in combined], self.order, self.max_order)
        self.offset_ = 0.0
        final = [self.correction_.apply(psi) for psi in psis]
        at = np.concatenate([self._at(ph, c) for ph, c in zip(final, crossings, strict=True) if len(c)])
        self.offset_ = float(np.angle(np.mean(np.exp(1j * at))))
        final = [ph - self.offset_ for ph in final]
        self._amplitude_median = float(np.median(np.abs(np.concatenate(combined))))
        # linear map z -> e^{i phi}: its angle turns backwards when the rotation in channel space reverses,
        # which per-channel Hilbert protophases (positive frequencies only) cannot show
        zs = np.concatenate([p[2] for p in proto])
        angle = np.concatenate(final)
        target = np.column_stack([np.cos(angle), np.sin(angle)])
        ridge = 1e-9 * len(zs) * np.eye(zs.shape[1])  # z-scored channels: guards exactly collinear ones
        m = scipy.linalg.solve(zs.T @ zs + ridge, zs.T @ target, assume_a="pos")
        self.rotation_weights_ = m[:, 0] + 1j * m[:, 1]
        self.rotation_r2_ = float(1.0 - np.sum((target - zs @ m) ** 2) / len(zs))
        reversals = [self._reversal(ph, z, t) for ph, (_, _, z), t in zip(final, proto, ts, strict=True)]
        self._quality(
            final, [np.abs(u) for u in combined], reversals, ts, times is None and not hasattr(trials, "data")
        )
        return final, rows

    def _rhythmic_channels(self, thetas: list[np.ndarray]) -> np.ndarray:
        """Channels whose protophase advances at the gait's rhythm: within a factor RHYTHM_RATIO of the cycles
        made by the channel of largest variance. A channel carrying only noise (a joint held still) or a
        harmonic drifts at another rate; left in the principal component it can outweigh the oscillating
        channels (a 9-link reciprocal start: 6 of 8 joints, phase error 1.7 rad)."""
        cycles = sum((th[-1] - th[0]) for th in thetas) / TWO_PI
        reference = cycles[int(np.argmax(self.scale_))]
        ratio = cycles / reference if reference > 0 else np.ones_like(cycles)
        self.channel_cycles_ = cycles
        return (ratio >= 1.0 / RHYTHM_RATIO) & (ratio <= RHYTHM_RATIO)

    def _reversal(self, phase: np.ndarray, z: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Per-sample reversal flag: over a quarter cycle centred on the sample, the channel-space rotation
        angle (if the linear map explains the phase, R^2 > 0.5; never for one channel), or else the phase
        itself, goes backwards.  (The quarter-cycle span keeps non-convex cycles from looking reversed.)"""
        if self.rotation_r2_ > 0.5:
            m = self.rotation_weights_
            return self._local_rate(_unwrap(np.arctan2(z @ m.imag, z @ m.real)), t, 1 / 8) < 0
        return self._local_rate(phase, t, 1 / 8) < 0

    def _transform_one(self, x: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(phase, combined amplitude, z-scored centred channels) of one trial sampled at times t."""
        theta, rho, z = self._protophases(x, t)
        u = self._combine(self._channel_phases(theta), rho)
        return self.correction_.apply(_unwrap(np.angle(u))) - self.offset_, np.abs(u), z

    def _check(self) -> None:
        if not hasattr(self, "correction_"):
            raise InputError("Phaser is not fitted; call fit(trials) first")

    def transform(self, X: Any, times: npt.ArrayLike | None = None) -> np.ndarray:
        """Unwrapped phase (n,) of one trial (n, c), or of every row of a TrajectoryTable (per trial)."""
        self._check()
        arrays, ts, rows = self._split(X, times)
        xs, ts = self._prepare(arrays, ts, fitting=False)
        if rows is None:
            return np.concatenate([self._transform_one(x, t)[0] for x, t in zip(xs, ts, strict=True)])
        out = np.empty(sum(len(r) for r in rows))
        for x, t, r in zip(xs, ts, rows, strict=True):
            out[r] = self._transform_one(x, t)[0]
        return out

    # ---------------------------------------------------------------- quality
    def _local_rate(self, phase: np.ndarray, t: np.ndarray, span: float = 1 / 16) -> np.ndarray:
        """d phase/dt by a centred difference over +-`span` cycles (edges one-sided)."""
        n = len(phase)
        w = max(1, int(round(self.period_ * span)))
        hi = np.minimum(np.arange(n) + w, n - 1)
        lo = np.maximum(np.arange(n) - w, 0)
        return (phase[hi] - phase[lo]) / (t[hi] - t[lo])

    def diagnose(self, X: Any, times: npt.ArrayLike | None = None) -> PhaseDiagnostics:
        """Per-sample phase, local phase rate, normalized amplitude, and reversal / pause flags for one trial
        (or every row of a TrajectoryTable)."""
        self._check()
        arrays, ts, rows = self._split(X, times)
        xs, ts = self._prepare(arrays, ts, fitting=False)
        parts = []
        for x, t in zip(xs, ts, strict=True):
            phase, rho, z = self._transform_one(x, t)
            parts.append((phase, self._local_rate(phase, t), rho / self._amplitude_median, self._reversal(phase, z, t)))
        order = np.argsort(np.concatenate(rows)) if rows is not None else slice(None)
        phase, rate, amp, rev = (np.concatenate([p[i] for p in parts])[order] for i in range(4))
        return PhaseDiagnostics(phase, rate, amp, rev, amp < self.pause_threshold)

    def _quality(self, phases, amplitudes, reversals, ts, per_sample: bool) -> None:
        cycles = [float((ph[-1] - ph[0]) / TWO_PI) for ph in phases]
        rates = np.concatenate([self._local_rate(ph, t) for ph, t in zip(phases, ts, strict=True)])
        amp = np.concatenate(amplitudes) / self._amplitude_median
        mean_rate = float(np.mean(rates))
        q = {
            "cycles_per_trial": cycles,
            "mean_phase_rate": mean_rate,
            "phase_rate_units": "rad/sample" if per_sample else "rad/s",
            "phase_rate_cv": float(np.std(rates) / abs(mean_rate)) if mean_rate != 0 else float("inf"),
            "reversal_fraction": float(np.mean(np.concatenate(reversals))),
            "negative_rate_fraction": float(np.mean(rates < 0)),
            "pause_fraction": float(np.mean(amp < self.pause_threshold)),
            "correction_orders": [c.order for c in self.channel_corrections_] + [self.correction_.order],
            "channel_weights": np.abs(self.weights_).tolist(),
            "rotation_r2": self.rotation_r2_,
        }
        msgs = []
        off = np.flatnonzero(~self.rhythmic_)
        if off.size:
            msgs.append(
                f"channel(s) {off.tolist()} do not oscillate at the gait's rhythm (their protophases make "
                f"{np.round(self.channel_cycles_[off], 1).tolist()} cycles against "
                f"{self.channel_cycles_[int(np.argmax(self.scale_))]:.1f}) and are left out of the phase"
            )
        short = [k for k, c in enumerate(cycles) if c < self.min_cycles]
        if short:
            msgs.append(
                f"trial(s) {short} have fewer than {self.min_cycles:g} cycles "
                f"(min {min(cycles):.1f}); the phase estimate and its corrections are unreliable"
            )
        if q["phase_rate_cv"] > 0.5 or mean_rate <= 0:
            msgs.append(
                "the signal is not rhythmic enough: phase-rate coefficient of variation "
                f"{q['phase_rate_cv']:.2f} (> 0.5)"
            )
        if q["reversal_fraction"] > 0.01:
            msgs.append(f"phase runs backwards in {100 * q['reversal_fraction']:.1f}% of samples (reversals)")
        if q["pause_fraction"] > 0.01:
            msgs.append(
                f"oscillation amplitude is below {self.pause_threshold:g} x median in "
                f"{100 * q['pause_fraction']:.1f}% of samples (pauses)"
            )
        if any(c.floored for c in self.channel_corrections_ + [self.correction_]):
            msgs.append("the protophase rate came near zero or negative at some phase; its correction was floored")
        q["warnings"] = msgs
        self.quality_ = q
        self.warnings_ = msgs
        for m in msgs:
            warnings.warn(m, stacklevel=3)
