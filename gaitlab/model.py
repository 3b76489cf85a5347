"""LocalModel: phase, limit cycle, connection and cost metric of a recording (paper sec. 4-5), and the
section 6.1 reference predictions (the model-accuracy experiment of sec. 6.3 is gaitlab.studies.accuracy).

The model lives in the *estimated* phase: the Phaser's phase zero is its Poincare section, which has an
arbitrary offset from a commanded gait's phase (gaitlab.efficiency.align_phase finds it).
"""

from __future__ import annotations

import copy
import numbers
import warnings as python_warnings
from collections import namedtuple
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from gaitlab import se2
from gaitlab.connection import ConnectionRegression
from gaitlab.constants import DIRECTIONS, TWO_PI
from gaitlab.cycle import LimitCycle
from gaitlab.defaults import DEFAULTS
from gaitlab.errors import InputError
from gaitlab.exponent import PowerExponent, check_exponent
from gaitlab.finsler import measured_metric
from gaitlab.fourier import fourier_design
from gaitlab.lag import LagEstimate, check_lag, delag
from gaitlab.metric import (
    CostModel,
    MetricRegression,
    PowerLawCost,
    ShapeMetricRegression,
    parse_cost,
)
from gaitlab.phase import Phaser
from gaitlab.power import describe_negative_work, drawn_power, recovered_fraction
from gaitlab.table import TrajectoryTable
from gaitlab.tracking_noise import derivative_noise_gain, estimate_tracking_noise, smoothed_phase

COMPONENTS = ("x", "y", "theta")
CONDITIONING_WARNING = 1e3
SNR_WARNING = 3.0
ANALYTIC_GRID = 512  # cycle phases at which the analytic Taylor model (eq. 16) is evaluated exactly

ModelEvaluation = namedtuple("ModelEvaluation", "displacement cost efficiency")


def _power(table: TrajectoryTable) -> np.ndarray:
    """The table's power column; an InputError if it has none (a measured cost needs one)."""
    if (power := table.power()) is None:
        raise InputError("LocalModel.fit: cost 'measured' needs a power column in every table")
    return power


def _tables(table: Any) -> list[TrajectoryTable]:
    tables = list(table) if isinstance(table, (list, tuple)) else [table]
    if not tables or not all(isinstance(t, TrajectoryTable) for t in tables):
        raise InputError("LocalModel.fit: expected a TrajectoryTable or a non-empty list of them")
    dims = sorted({t.dim for t in tables})
    if len(dims) > 1:
        raise InputError(f"LocalModel.fit: tables have different shape dimensions {dims}")
    for k, t in enumerate(tables):
        if not (t.has_pose or t.has_body_velocities):
            raise InputError(
                f"LocalModel.fit: table {k} has no pose (x, y, theta) and no xi_x, xi_y, xi_theta columns: a "
                "shape-only recording supports phase and cycle analysis, but the connection (eq. 12) needs body "
                "velocities"
            )
    return tables


def trial_phase_rate(table: TrajectoryTable, phase: np.ndarray) -> np.ndarray:
    """Mean d phase / dt of each trial, per row. The instantaneous rate carries the phase noise (and can turn
    negative at high noise), so the cycle's d theta / d phi uses the trial's mean pace (sec. 4: phase
    advances uniformly on average)."""
    t, labels, rate = table.times(), table.trial_labels(), np.empty_like(phase)
    for k in np.unique(labels):
        rows = np.flatnonzero(labels == k)
        rate[rows] = (phase[rows[-1]] - phase[rows[0]]) / (t[rows[-1]] - t[rows[0]])
    return rate


def _r2(pred: np.ndarray, truth: np.ndarray) -> dict:
    r2 = 1.0 - np.sum((pred - truth) ** 2, axis=0) / np.sum((truth - truth.mean(0)) ** 2, axis=0)
    return dict(zip(COMPONENTS, np.atleast_1d(r2).tolist(), strict=True))


def spectral_derivative(shapes: np.ndarray) -> np.ndarray:
    """d/dphi of shapes (..., K, d) sampled at phi_k = 2 pi k / K (exact for trigonometric polynomials)."""
    K = shapes.shape[-2]
    k = np.fft.rfftfreq(K, 1.0 / K)
    if K % 2 == 0:
        k[-1] = 0.0
    return np.fft.irfft(np.fft.rfft(shapes, axis=-2) * (1j * k)[:, None], n=K, axis=-2)


class LocalModel:
    """Data-driven local model of a gait (sec. 4-5): Phaser phase, LimitCycle theta(phi), the connection
    regression (eq. 12-13) and a cost metric (eq. 14 from a power column, or a named hypothesis).

    Settings: `cost` ("measured" or a `parse_cost` spec or a CostModel); unfitted `phaser`, `cycle`,
    `connection`, `metric` estimators to use instead of the defaults (copied, not modified);
    `shape_noise`, white measurement (tracking) noise on the recorded shapes (gaitlab.tracking_noise):
    "auto" (default) estimates its level with an interval and corrects the connection when the data show
    it (`NoiseLevel.detected`), "estimate" always corrects with the estimated level, a number >= 0 is the
    known standard deviation in rad, None (or "off") never corrects. The correction: the phase smoothed
    over half a cycle (`smoothed_phase`), the connection fitted by adjusted least squares
    (ConnectionRegression.noise_correction) for that noise on r and, through the table's derivative filter
    (`derivative_noise_gain`), on r_dot; the metric is not corrected. Measured (RESULTS.md, ## Estimator
    consistency): at 30 samples per cycle with 0.03 rad it removes the gradient's bias at 120 and 480 cycles.
    Learned: `tracking_noise_` (NoiseLevel, or None when not estimated) and `shape_noise_` ((d,) standard
    deviations corrected for, None when uncorrected).
    `negative_work`, how the measured cost counts negative power (gaitlab.power: "none" (default), "full"
    or a recovered fraction): a measured metric is fitted to the drawn power P_draw of that rule (the
    positive power, reduced evenly by the recovered share of the recording's negative work).
    `power_exponent`, the degree k of the power in the shape velocity (gaitlab.exponent): None (default)
    estimates it from the power column, a number names it; a measured metric is fitted to P_draw^(2/k) and
    the cost is integral P_draw^(1/k) dt (metric.PowerLawCost, M projected positive definite).
    The default metric regression is metric.ShapeMetricRegression (M(r) in shape coordinates, one regression
    over every sample, so its dM is the derivative of M: at the 9-link optimum within 25 % of the truth where
    the per-phase eq. 24 fit's dM, metric.SeparateRidgeMetricRegression, is noise; RESULTS.md, ## Score
    calibration); `metric` may also name a measured cost's form (gaitlab.finsler.measured_metric): "quadratic"
    (metric.ShapeMetricRegression) or "finsler" (gaitlab.finsler.FinslerMetricRegression, a power that is not
    a quadratic form in the shape velocity), or be a per-phase regression (metric.MetricRegression,
    metric.SeparateRidgeMetricRegression).
    `body_lag`, a body that lags its shape changes (gaitlab.lag): None (default, gaitlab.defaults) or "off"
    fits eq. 13 to the recorded body velocity; "auto" estimates the lag's time constant and, when it is
    significant, fits the connection to the de-lagged (quasi-static) velocity, so A is the body's own;
    otherwise (no significant lag, or a recording the estimate cannot use) the fit is exactly the fit without
    a lag model, the tracking-noise correction included; a named shape_noise turns it off. "fit" is the same
    estimate asked for: it refuses what the estimate cannot use and is not combined with the noise
    correction; a number names the time constant in cycles. A model with a lag moves its quasi-static steps
    through that lag in its efficiency (gaitlab.efficiency.ModelField.mix). `body_lag_pool`: the (estimate,
    standard error) in cycles of earlier recordings of the same body (GaitOptimizer passes its trials'); with
    "auto" or "fit" the lag used is then gaitlab.lag.pooled_lag of them and this recording's estimate.
    Learned with it: `body_lag_` (gaitlab.lag.LagEstimate; also `quality_["body_lag"]`).
    Learned: `phaser_`, `phase_` (per row, tables concatenated), `cycle_`, `connection_`, `metric_` (or None),
    `cost_`, `phase_rate_`, `dim_`, `quality_`, `cycle_units_` (per row: its whole cycle, numbered 0..U-1 by
    (table, trial, floor(phase / 2 pi)) in sorted order) and `n_units_` U, the resampling units of
    `replicates`.
    """

    def __init__(
        self,
        cost: str | CostModel = "measured",
        phaser: Phaser | None = None,
        cycle: LimitCycle | None = None,
        connection: ConnectionRegression | None = None,
        metric: MetricRegression | ShapeMetricRegression | str | None = None,
        shape_noise: float | str | None = "auto",
        negative_work: Any = "none",
        power_exponent: float | None = None,
        body_lag: float | str | None = DEFAULTS.body_lag,
        body_lag_pool: Sequence[tuple[float, float | None]] = (),
    ) -> None:
        self.cost = cost
        self.body_lag = body_lag
        self.body_lag_pool = body_lag_pool
        self.power_exponent = power_exponent
        self.negative_work = negative_work
        self.phaser = phaser
        self.cycle = cycle
        self.connection = connection
        self.metric = metric
        self.shape_noise = shape_noise

    def fit(self, table: TrajectoryTable | Sequence[TrajectoryTable]) -> LocalModel:
        """Phase (Phaser on the shapes), cycle, connection and metric from one or more tables.

        BLAS runs single-threaded here, as in the regressions (gaitlab.connection): the cycle's and the
        regressions' many small solves are about ten times slower on a multi-threaded OpenBLAS.
        """
        with threadpool_limits(limits=1, user_api="blas"):
            return self._fit(table)

    def _fit(self, table: TrajectoryTable | Sequence[TrajectoryTable]) -> LocalModel:
        tables = _tables(table)
        d = tables[0].dim
        measured = isinstance(self.cost, str) and self.cost.strip().lower() == "measured"
        recovered_fraction(self.negative_work)
        if self.power_exponent is not None:
            check_exponent(self.power_exponent)
        metric = measured_metric(self.metric) if isinstance(self.metric, str) else self.metric
        lag = check_lag(self.body_lag)
        named_noise = self.shape_noise not in (None, "off", "auto")
        if lag is not None and lag != "auto" and named_noise:
            raise InputError("LocalModel: lag and shape_noise cannot be combined (the lag model smooths the data)")
        if lag == "auto" and named_noise:  # a named noise correction excludes the lag model; "auto" yields
            lag = None
        if measured and not all(t.has_power for t in tables):
            raise InputError(
                "LocalModel.fit: cost 'measured' needs a power column in every table; name a cost "
                "hypothesis instead (identity, diagonal:..., matrix:..., swimmer)"
            )
        if not measured:
            cost = self.cost if not isinstance(self.cost, str) else parse_cost(self.cost, d)
            if not (hasattr(cost, "metric") and hasattr(cost, "metric_derivative")) or getattr(cost, "dim", d) != d:
                raise InputError(f"LocalModel: cost must be a spec string or a CostModel of dimension {d}")

        self.phaser_ = copy.deepcopy(self.phaser) if self.phaser is not None else Phaser()
        trials = [tr for t in tables for tr in t.trials()]
        # the training phases from the fit itself (Phaser.fit_transform: each trial's analytic signal once)
        trial_phases = iter(
            np.split(
                self.phaser_.fit_transform([tr.shapes() for tr in trials], [tr.times() for tr in trials]),
                np.cumsum([tr.n_rows for tr in trials])[:-1],
            )
        )
        known = _known_shape_noise(self.shape_noise)
        phases = [_rows_of_trials(t, trial_phases) for t in tables]
        r = np.concatenate([t.shapes() for t in tables])
        r_dot = np.concatenate([t.shape_velocities() for t in tables])
        xi = np.concatenate([t.body_velocities() for t in tables])
        phase, self.cycle_ = self._fit_cycle(tables, phases, r, r_dot)
        self.body_lag_, delagged = LagEstimate(0.0, None, None, "off"), None
        if lag is not None:
            t = np.concatenate([tb.times() for tb in tables])
            labels = np.concatenate([tb.trial_labels() + 1_000_000 * k for k, tb in enumerate(tables)])
            units = cycle_units_of(tables, phases)
            pool = [(float(e), None if s is None else float(s)) for e, s in self.body_lag_pool]
            self.body_lag_, delagged = delag(t, labels, phase, r, r_dot, xi, self.cycle_, units, lag, pool)
        self.tracking_noise_ = None
        if self.shape_noise in ("auto", "estimate"):
            self.tracking_noise_ = estimate_tracking_noise(tables, phases, self.cycle_)
            # "fit" or a named lag excludes the correction; "auto" without a significant lag keeps it
            no_lag = lag is None or (lag == "auto" and delagged is None)
            if self.shape_noise == "estimate" or (self.tracking_noise_.detected and no_lag):
                known = self.tracking_noise_.sigma
        noise, self.shape_noise_ = None, None
        if known is not None and np.any(known > 0):  # the phase and cycle again, on the smoothed phase
            phases = [smoothed_phase(t, ph) for t, ph in zip(tables, phases, strict=True)]
            phase, self.cycle_ = self._fit_cycle(tables, phases, r, r_dot)
            var = np.broadcast_to(known, (d,)) ** 2
            self.shape_noise_ = np.sqrt(var)
            noise = (var, var * np.mean([derivative_noise_gain(t) for t in tables]))
        self.cycle_units_ = cycle_units_of(tables, phases)
        self.n_units_ = int(self.cycle_units_.max()) + 1
        connection = self.connection if self.connection is not None else ConnectionRegression()
        r_c, rdot_c, xi_c = delagged if delagged is not None else (r, r_dot, xi)
        self.connection_ = copy.deepcopy(connection)
        self.connection_.fit(phase, r_c, rdot_c, xi_c, self.cycle_, units=self.cycle_units_, noise=noise)
        self.metric_ = None
        if measured:
            power = np.concatenate([drawn_power(_power(t), self.negative_work, t.sample_durations()) for t in tables])
            exponent_fit = None
            if self.power_exponent is None:
                exponent_fit = PowerExponent().fit(phase, r, r_dot, power, self.cycle_, noise=noise)
                k = exponent_fit.exponent_
            else:
                k = float(self.power_exponent)
            power = np.sign(power) * np.abs(power) ** (2.0 / k)  # the metric's target: a quadratic form
            self.metric_ = copy.deepcopy(metric) if metric is not None else ShapeMetricRegression()
            self.metric_.fit(phase, r, r_dot, power, self.cycle_, units=self.cycle_units_)
            self.cost_: CostModel = PowerLawCost(self.metric_, k, exponent_fit)
        else:
            self.cost_ = cost
        self.phase_ = phase
        self.phase_rate_ = float(self.cycle_.phase_rate_)
        self.dim_ = d
        self.quality_ = self._quality(phase, r_c, rdot_c, xi_c, power if measured else None, (r, r_dot))
        return self

    def _fit_cycle(self, tables, phases, r, r_dot) -> tuple[np.ndarray, LimitCycle]:
        """The concatenated phase and the limit cycle fitted on it (at each trial's mean pace)."""
        phase = np.concatenate(phases)
        rate = np.concatenate([trial_phase_rate(t, ph) for t, ph in zip(tables, phases, strict=True)])
        cycle = copy.deepcopy(self.cycle) if self.cycle is not None else LimitCycle()
        return phase, cycle.fit(phase, r, r_dot, rate)

    def _quality(self, phase, r, r_dot, xi, power, power_rows) -> dict:
        """Fit diagnostics; the connection's on its (possibly de-lagged, `body_lag_`) data, the metric's on the
        recorded shapes and velocities ``power_rows``."""
        con = self.connection_
        if con.conditioning_ is None:  # fitted without diagnostics: no held-out R^2 or conditioning to report
            raise InputError("LocalModel: the connection regression must be fitted with diagnostics=True")
        pred = con.predict(phase, r, r_dot)
        template = fourier_design(phase, con.smoothing_order_) @ con.fit_.fourier[:, 0, :]  # C(phi) alone (eq. 17)
        warnings = list(getattr(self.phaser_, "warnings_", []))
        if self.tracking_noise_ is not None and self.tracking_noise_.detected and self.shape_noise_ is None:
            warnings.append(
                f"tracking noise of about {float(np.mean(self.tracking_noise_.sigma)):.3g} rad on the shapes is not "
                "corrected (the lag model smooths the data): the connection is attenuated toward zero"
            )
        bad = np.flatnonzero(con.conditioning_ > CONDITIONING_WARNING)
        if bad.size:
            warnings.append(
                f"connection: {bad.size} of {con.conditioning_.size} phase bins are poorly conditioned (condition "
                f"number up to {con.conditioning_.max():.3g} > {CONDITIONING_WARNING:g}, near phases "
                f"{np.round(con.phase_bins_[bad[:5]], 2).tolist()}): the noise does not excite every shape "
                "direction there and dA is unreliable; record more cycles"
            )
        q = {
            "cycles": con.n_cycles_,
            "cycle_order": int(self.cycle_.order_),
            "connection": {
                "phase_bins": int(con.phase_bins_.size),
                "window": con.window_,
                "smoothing_order": int(con.smoothing_order_),
                "ridge": con.ridge_,
                "samples_per_bin_min": int(con.samples_per_bin_.min()),
                "max_conditioning": float(con.conditioning_.max()),
                "residual_rms": dict(
                    zip(COMPONENTS, np.sqrt(np.mean(con.residuals_**2, axis=0)).tolist(), strict=True)
                ),
            },
            "r2_insample": {"data_driven": _r2(pred, xi), "template": _r2(template, xi)},
            "r2_heldout": {
                "data_driven": dict(zip(COMPONENTS, con.fit_.heldout_r2.tolist(), strict=True)),
                "template": dict(zip(COMPONENTS, con.fit_.heldout_r2_mean.tolist(), strict=True)),
            },
            "heldout_scheme": "3 contiguous blocks of samples; each phase bin refitted without the block",
            "tracking_noise": {
                "estimate": None if self.tracking_noise_ is None else self.tracking_noise_.to_dict(),
                "corrected_for": None if self.shape_noise_ is None else self.shape_noise_.tolist(),
            },
            "metric_r2_insample": None,
            "metric_r2_heldout": None,
            "metric": None,
            "cost": self.cost_.to_dict(),
            "body_lag": self.body_lag_.to_dict(),
            "negative_work": describe_negative_work(self.negative_work),
            "warnings": warnings,
        }
        if self.metric_ is not None:
            met = self.metric_
            if (snr := met.signal_to_noise_) is None:  # no held-out R^2, conditioning or signal/noise either
                raise InputError("LocalModel: the metric regression must be fitted with diagnostics=True")
            p_pred = met.predict(phase, *power_rows)
            q["metric_r2_insample"] = float(1 - np.sum((p_pred - power) ** 2) / np.sum((power - power.mean()) ** 2))
            if isinstance(met, ShapeMetricRegression):  # one regression in shape coordinates, not per phase bin
                q["metric_r2_heldout"] = float(met.heldout_r2_)
                q["metric"] = met.summary()
            else:
                q["metric_r2_heldout"] = float(met.fit_.heldout_r2[0])
                q["metric"] = {
                    "phase_bins": int(met.phase_bins_.size),
                    "window": met.window_,
                    "smoothing_order": int(met.smoothing_order_),
                    "ridge": met.ridge_,
                    "min_eigenvalue": met.min_eigenvalue_,
                    "max_conditioning": float(met.conditioning_.max()),
                    "signal_to_noise": met.signal_to_noise_,
                }
            if snr["dM"] < SNR_WARNING:
                warnings.append(
                    f"metric: dM is poorly identified by the power data (estimate / standard error "
                    f"{snr['dM']:.2g} < {SNR_WARNING:g}); M along the cycle is better determined "
                    f"(signal/noise {snr['M']:.2g}), but shape gradients of the measured cost "
                    "are unreliable: record more cycles or name a cost hypothesis"
                )
            warnings += met.warnings_
            if isinstance(self.cost_, PowerLawCost):  # a measured metric's cost (LocalModel._fit)
                warnings += self.cost_.warnings_
        return q

    # ---------------------------------------------------------------------------------- predictions
    def _check(self) -> None:
        if not hasattr(self, "connection_"):
            raise InputError("LocalModel is not fitted; call fit(table) first")

    def predict(self, phase: np.ndarray, r: np.ndarray, r_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Body velocity (..., 3) from eq. 12 and power (...,): eq. 24 for a measured metric, else
        r_dot^T M(r, phi) r_dot of the cost hypothesis."""
        self._check()
        xi = self.connection_.predict(phase, r, r_dot)
        if self.metric_ is not None:
            return xi, self.metric_.predict(phase, r, r_dot)
        r_dot = np.asarray(r_dot, dtype=float)
        M = self.cost_.metric(np.asarray(r, dtype=float), np.asarray(phase, dtype=float))
        return xi, np.einsum("...i,...ij,...j->...", r_dot, M, r_dot)

    def coefficients(self, phi: np.ndarray):
        """Connection coefficients C, B, A, dA at phase phi (C, B per second at the data's pace)."""
        self._check()
        return self.connection_.coefficients(phi)

    def replicates(self, weights: np.ndarray, exact: bool = False) -> list[ReplicateModel]:
        """B bootstrap replicates of the fitted model, without refitting: resampling unit u (a whole cycle,
        `cycle_units_`) weighted weights[b, u] >= 0 in replicate b ((B, n_units_), e.g. moving-block
        bootstrap counts). The connection and a measured metric come from their regressions'
        `bootstrap_coefficients` (per-cycle sufficient statistics: one step along each cycle's
        leave-one-out influence, with the jackknife's covariance, or with exact=True and regressions
        fitted with exact_replicates=True the exact re-solve);
        the phase, the cycle, a cost hypothesis and every setting are the fitted model's, so the replicates
        measure the sampling noise of the model of the same gait."""
        self._check()
        connections = self.connection_.replicates(weights, exact)
        metrics = self.metric_.replicates(weights, exact) if self.metric_ is not None else [None] * len(connections)
        with python_warnings.catch_warnings():
            python_warnings.simplefilter("ignore")  # a replicate's projection warning repeats the fitted model's
            return [
                ReplicateModel(
                    cycle_=self.cycle_,
                    connection_=con,
                    metric_=met,
                    cost_=(
                        PowerLawCost(met, self.cost_.exponent, self.cost_.exponent_fit)
                        if met is not None and isinstance(self.cost_, PowerLawCost)
                        else self.cost_
                    ),
                    phase_rate_=self.phase_rate_,
                    dim_=self.dim_,
                    body_lag_=self.body_lag_,
                )
                for con, met in zip(connections, metrics, strict=True)
            ]

    def covariance(self, phi: np.ndarray) -> np.ndarray:
        """Noise covariance C(phi) (..., d, d) of the off-cycle offset (validity region, eq. 22)."""
        self._check()
        return self.cycle_.covariance(phi)

    def body_velocity_per_phase(self, shapes: np.ndarray, shape_derivatives: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """xi dt/dphi (..., K, 3) of a candidate gait r(phi) (..., K, d) with dr/dphi, paced at the fitted
        phase rate: eq. 12 with r_dot = dr/dphi * rate, divided by the rate."""
        self._check()
        w = self.phase_rate_
        return self.connection_.predict(phi, shapes, np.asarray(shape_derivatives, dtype=float) * w) / w

    def evaluate(self, shapes: np.ndarray, direction: str = "x") -> ModelEvaluation:
        """Net displacement (..., 3) (SE(2) product of the model's body motion along the cycle), cost
        (...,) = integral of sqrt(r'^T M r') dphi, and efficiency in `direction`, for shapes (..., K, d)
        sampled at model phases phi_k = 2 pi k / K."""
        self._check()
        if direction not in DIRECTIONS:
            raise InputError(f"direction must be one of {list(DIRECTIONS)}, got {direction!r}")
        shapes = np.asarray(shapes, dtype=float)
        if shapes.ndim < 2 or shapes.shape[-1] != self.dim_ or shapes.shape[-2] < 4:
            raise InputError(f"shapes must have shape (..., K >= 4, {self.dim_}), got {shapes.shape}")
        K = shapes.shape[-2]
        phi = np.broadcast_to(TWO_PI * np.arange(K) / K, shapes.shape[:-1])
        deriv = spectral_derivative(shapes)
        g = se2.path_product(self.body_velocity_per_phase(shapes, deriv, phi) * (TWO_PI / K))
        M = self.cost_.metric(shapes, phi)
        cost = np.sqrt(np.maximum(np.einsum("...i,...ij,...j->...", deriv, M, deriv), 0.0)).sum(-1) * (TWO_PI / K)
        with np.errstate(divide="ignore", invalid="ignore"):
            efficiency = g[..., DIRECTIONS[direction]] / cost
        return ModelEvaluation(displacement=g, cost=cost, efficiency=efficiency)


@dataclass(frozen=True)
class ReplicateModel:
    """A bootstrap replicate of a LocalModel (`LocalModel.replicates`): what the efficiency and gradient
    code reads (`coefficients`, `cycle_`, `cost_`, `phase_rate_`; `covariance` is the cycle's)."""

    cycle_: Any
    connection_: Any
    metric_: Any
    cost_: Any
    phase_rate_: float
    dim_: int
    body_lag_: LagEstimate = LagEstimate(0.0, None, None, "off")  # the fitted model's (its efficiency's mix)

    def coefficients(self, phi: np.ndarray):
        return self.connection_.coefficients(phi)

    def covariance(self, phi: np.ndarray) -> np.ndarray:
        return self.cycle_.covariance(phi)


def _rows_of_trials(table: TrajectoryTable, per_trial: Any) -> np.ndarray:
    """Per row of ``table``, the values of its trials taken in trial-id order from the iterator ``per_trial``
    (one array per trial, rows in table order: how ``table.trials()`` splits it)."""
    labels = table.trial_labels()
    out = np.empty(table.n_rows)
    for k in np.unique(labels):
        out[labels == k] = next(per_trial)
    return out


def _known_shape_noise(setting: Any) -> np.ndarray | None:
    """The shape_noise setting as a known standard deviation (None: not known; estimated or off)."""
    if setting is None or (isinstance(setting, str) and setting in ("auto", "estimate", "off")):
        return None
    if not isinstance(setting, numbers.Real) or not np.isfinite(float(setting)) or float(setting) < 0:
        raise InputError(
            f"shape_noise: 'auto', 'estimate', 'off', None or a standard deviation >= 0 in rad, got {setting!r}"
        )
    return np.asarray(float(setting))


def cycle_units_of(tables: Sequence[TrajectoryTable], phases: Sequence[np.ndarray]) -> np.ndarray:
    """Per row of the concatenated tables, its whole cycle as a resampling unit: (table, trial,
    floor(phase / 2 pi)) numbered 0..U-1 in sorted order (so consecutive units are consecutive cycles)."""
    keys = []
    for k, (t, ph) in enumerate(zip(tables, phases, strict=True)):
        count = np.floor(np.asarray(ph, dtype=float) / TWO_PI).astype(np.int64)
        keys.append(np.column_stack([np.full(count.size, k), t.trial_labels().astype(np.int64), count]))
    key = np.concatenate(keys)
    order = np.lexsort(key.T[::-1])  # rows sorted by (table, trial, cycle): np.unique(key, axis=0)'s order
    new = np.concatenate([[0], np.any(np.diff(key[order], axis=0) != 0, axis=1)])
    units = np.empty(len(key), dtype=np.int64)
    units[order] = np.cumsum(new)
    return units


def connection_along_cycle(
    swimmer: Any, cycle: Any, phase: np.ndarray, grid: int = ANALYTIC_GRID
) -> tuple[np.ndarray, np.ndarray]:
    """The swimmer's A and dA at the cycle points theta(phase), (n, 3, d) and (n, 3, d, d): evaluated exactly
    on ``grid`` phases and interpolated by a periodic cubic spline in phase (exact at the grid phases;
    relative error 3e-8 at 512 on a 9-link serpenoid, falling as grid^-4), so the cost does not grow with the
    number of samples."""
    from scipy.interpolate import CubicSpline

    nodes = np.linspace(0.0, TWO_PI, grid + 1)
    A, _, dA, _ = (np.concatenate([v, v[:1]]) for v in swimmer.derivatives(cycle.shape(nodes[:-1])))
    where = np.mod(np.asarray(phase, dtype=float), TWO_PI)
    return tuple(CubicSpline(nodes, v, axis=0, bc_type="periodic")(where) for v in (A, dA))


def section61_predictions(model: LocalModel, table: TrajectoryTable, swimmer: Any) -> dict:
    """The four body-velocity predictions of sec. 6.1 on the rows of `table` (e.g. a held-out trial), at the
    model's estimated phase: ground truth A(r) r_dot (eq. 15), data-driven (eq. 12), analytic Taylor
    expansion of the swimmer's connection at the phase-matched cycle point (eq. 16, see
    connection_along_cycle), template (eq. 17)."""
    model._check()
    phase = model.phaser_.transform(table)
    r, r_dot = table.shapes(), table.shape_velocities()
    theta = model.cycle_.shape(phase)
    theta_dot = model.cycle_.derivative(phase) * model.phase_rate_
    A, dA = connection_along_cycle(swimmer, model.cycle_, phase)
    return {
        "phase": phase,
        "ground_truth": np.einsum("nki,ni->nk", swimmer.connection(r), r_dot),
        "data_driven": model.connection_.predict(phase, r, r_dot),
        "analytic": np.einsum("nki,ni->nk", A, r_dot) + np.einsum("nkij,nj,ni->nk", dA, r - theta, r_dot),
        "template": np.einsum("nki,ni->nk", A, theta_dot),
    }
