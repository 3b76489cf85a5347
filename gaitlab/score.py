"""Scoring a recorded gait under a hypothesized cost (paper sec. 1, 7; the biologist's question): is the
observed cycle a stationary point of efficiency, and if not, which change improves it?

The recording is fitted once with a LocalModel. The observed cycle theta(phi) is written exactly in a
Fourier parameterization of its own order (its coefficients are the parameters), in the model's phase.
Efficiency and its gradient (eq. 9) come from gaitlab.efficiency on the local model. Sampling noise is
measured by a bootstrap over whole cycles: each replicate resamples the cycles with replacement and refits
the cycle, the connection (and a measured metric) with the original fit's settings (phase bins, window,
smoothing order, ridge), keeping the estimated phase. The replicates give the efficiency's percentile
interval and the gradient's sampling covariance; the gradient is significant when its Mahalanobis length
under that covariance is large against the bootstrap's own (centred) lengths.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from gaitlab import efficiency as opt
from gaitlab.constants import NOISE_FREE_SAMPLES, STEP_THRESHOLD, STEP_TOLERANCE, TWO_PI
from gaitlab.errors import InputError
from gaitlab.gaits import cycle_parameterization
from gaitlab.model import LocalModel, trial_phase_rate
from gaitlab.optimize import _as_table
from gaitlab.steps import paper_step


@dataclass(frozen=True)
class _Refit:
    """The parts of a LocalModel the efficiency evaluation reads, refitted on a bootstrap replicate."""

    cycle_: Any
    connection_: Any
    cost_: Any
    phase_rate_: float

    def coefficients(self, phi: NDArray) -> Any:
        return self.connection_.coefficients(phi)


def _cycle_labels(table: Any, phase: NDArray) -> NDArray:
    """One integer label per row: (trial, whole cycles of estimated phase)."""
    trial = table.trial_labels()
    count = np.floor(phase / TWO_PI).astype(np.int64)
    count -= count.min()
    return trial.astype(np.int64) * (count.max() + 1) + count


class _Bootstrap:
    """Refits of the cycle, connection and (measured) metric on cycles resampled with replacement."""

    def __init__(self, model: Any, table: Any):
        from gaitlab.connection import ConnectionRegression
        from gaitlab.cycle import LimitCycle
        from gaitlab.metric import MeasuredCost, MetricRegression

        self.model = model
        self.phase = np.asarray(model.phase_, dtype=float)
        self.r, self.r_dot = table.shapes(), table.shape_velocities()
        self.xi = table.body_velocities()
        self.power = table.power() if model.metric_ is not None else None
        self.rate = trial_phase_rate(table, self.phase)  # the pace LocalModel fits its cycle with
        labels = _cycle_labels(table, self.phase)
        order = np.argsort(labels, kind="stable")
        uniq, starts = np.unique(labels[order], return_index=True)
        self.rows = np.split(order, starts[1:])
        trial = table.trial_labels()
        self.trial_of_cycle = np.array([trial[rows[0]] for rows in self.rows])
        self.n_cycles = uniq.size
        self.block = block_length(self.n_cycles)
        con = model.connection_
        self._cycle = lambda: LimitCycle(order=int(model.cycle_.order_))
        self._connection = lambda: ConnectionRegression(
            phase_bins=int(con.phase_bins_.size), window=con.window_, smoothing_order=int(con.smoothing_order_),
            ridge=con.ridge_, diagnostics=False)
        if model.metric_ is not None:
            met = model.metric_
            self._metric = lambda cyc, rows: MeasuredCost(MetricRegression(
                phase_bins=int(met.phase_bins_.size), window=met.window_, smoothing_order=int(met.smoothing_order_),
                ridge=met.ridge_, diagnostics=False).fit(self.phase[rows], self.r[rows], self.r_dot[rows],
                                                         self.power[rows], cyc))
        else:
            self._metric = lambda cyc, rows: model.cost_

    def blocks(self, rng: np.random.Generator) -> NDArray:
        """Cycle indices of a moving-block bootstrap replicate (blocks of ``block`` consecutive cycles, so
        the noise's correlation from cycle to cycle is kept)."""
        return block_indices(rng, self.n_cycles, self.block)

    def replicate(self, rng: np.random.Generator) -> _Refit:
        pick = self.blocks(rng)
        rows = np.concatenate([self.rows[i] for i in pick])
        ph = self.phase[rows]
        cyc = self._cycle().fit(ph, self.r[rows], self.r_dot[rows], self.rate[rows])
        con = self._connection().fit(ph, self.r[rows], self.r_dot[rows], self.xi[rows], cyc)  # coefficients only
        return _Refit(cyc, con, self._metric(cyc, rows), float(cyc.phase_rate_))


def block_length(n_cycles: int) -> int:
    """Moving-block length n^(1/3) (rounded up), the usual rate for a block bootstrap of a mean."""
    return max(1, int(np.ceil(n_cycles ** (1.0 / 3.0))))


def block_indices(rng: np.random.Generator, n: int, block: int, size: Any = None) -> NDArray:
    """Moving-block bootstrap indices into 0..n-1: ceil(n / block) blocks of consecutive items with uniform
    random starts, cut to n; ``size`` adds leading replicate axes."""
    lead = () if size is None else tuple(np.atleast_1d(size))
    count = -(-n // block)
    starts = rng.integers(0, n - block + 1, lead + (count,))
    return (starts[..., :, None] + np.arange(block)).reshape(lead + (count * block,))[..., :n]


def cycle_correlation(boot: _Bootstrap, cycle: Any) -> tuple[float, float]:
    """Lag-one correlation rho of the per-cycle mean offsets from the fitted cycle (consecutive cycles of a
    trial) and the variance inflation (1 + rho) / (1 - rho) / f_block of an AR(1) series' mean that a
    moving-block bootstrap of block b (which keeps f_block = 1 + 2 sum_{k<b} (1 - k/b) rho^k) misses."""
    means = np.stack([(boot.r[rows] - cycle.shape(boot.phase[rows])).mean(0) for rows in boot.rows])
    means = means - means.mean(0)
    same = np.diff(boot.trial_of_cycle) == 0
    num = np.sum(means[:-1][same] * means[1:][same])
    den = np.sum(means**2)
    rho = float(np.clip(num / den, 0.0, 0.95)) if den > 0 else 0.0
    k = np.arange(1, boot.block)
    f_block = 1.0 + 2.0 * np.sum((1.0 - k / boot.block) * rho**k)
    return rho, float(max(1.0, (1.0 + rho) / (1.0 - rho) / f_block))


def _significance(gradient: NDArray, replicates: NDArray, inflation: float = 1.0,
                  shrink: float = 0.2) -> tuple[float, float]:
    """Bootstrap test of 'true gradient = 0': T^2 = g^T S^-1 g with S the replicates' covariance shrunk
    toward its diagonal and scaled by ``inflation``; p = share of centred replicate statistics
    (g_b - g)^T S^-1 (g_b - g) (under the same scaling) >= T^2."""
    centred = replicates - gradient
    S = centred.T @ centred / max(len(replicates) - 1, 1)
    S = (1.0 - shrink) * S + shrink * np.diag(np.diag(S))
    gradient = gradient / np.sqrt(inflation)
    vals, vecs = np.linalg.eigh(S)
    keep = vals > 1e-12 * max(vals.max(), 1e-300)
    W = vecs[:, keep] / np.sqrt(vals[keep])
    t2 = float(np.sum((gradient @ W) ** 2))
    t2_b = np.sum((centred @ W) ** 2, axis=1)
    return t2, float((1 + np.sum(t2_b >= t2)) / (1 + len(t2_b)))


def score_gait(
    table: Any,
    cost: Any = "measured",
    direction: str = "x",
    bootstrap: int = 200,
    seed: int = 0,
    record: Any = None,
    refits: int = 40,
    level: float = 0.95,
    threshold: float = STEP_THRESHOLD,
    samples: int = NOISE_FREE_SAMPLES,
    model: Any = None,
) -> dict:
    """Score a recorded gait under a cost hypothesis (spec string or CostModel; "measured" fits the metric
    from the power column).

    Efficiency: ``efficiency`` is the recording's own, total net displacement along ``direction`` over total
    cost of its whole cycles (cost from the power column, else from the hypothesis applied to the shape
    velocities), with a moving-block bootstrap percentile interval ``efficiency_ci`` over cycles
    (``bootstrap`` replicates), widened by t_{m-1} / z for the m blocks it rests on. ``model_efficiency`` is the local model's efficiency of the fitted cycle
    (noise-free cycle, eq. 9) with ``model_efficiency_ci`` from ``refits`` refitted replicates; without
    poses the model's values are the efficiency.

    Gradient: ``parameterization``/``params`` (Fourier of the observed cycle, model phase), ``gradient``,
    ``gradient_norm``, ``field`` (the parameterization-free gradient (K, d) at ``phi``); ``t2``/``p_value``
    its bootstrap significance against sampling noise (the refits); ``stationary`` and a plain ``verdict``;
    the eq. 22 ``step`` (norm of the parameter change), ``Z``, ``next_params`` and ``next_efficiency`` (the
    model's prediction). ``model`` is an already fitted LocalModel of ``table`` (skips the fit). With
    ``record`` a path, a Rerun recording of the score is written there.
    """
    table = _as_table(table)
    for name, value in (("bootstrap", bootstrap), ("refits", refits)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 10:
            raise InputError(f"{name} must be an integer >= 10; got {value!r}")
    if not 0.5 < level < 1:
        raise InputError(f"level must be in (0.5, 1); got {level!r}")
    model = LocalModel(cost=cost).fit(table) if model is None else model
    par, p = cycle_parameterization(model.cycle_.coefficients_)
    evaluation = opt.efficiency_and_gradient(model, par, p, direction, samples, phase_offset=0.0)
    rng = np.random.default_rng(seed)
    tail = 0.5 * (1.0 - level)

    boot = _Bootstrap(model, table)
    model_effs, grads = np.empty(refits), np.empty((refits, par.n_params))
    for b in range(refits):
        refit = boot.replicate(rng)
        p_b = cycle_parameterization(refit.cycle_.coefficients_)[1]
        ev_b = opt.efficiency_and_gradient(refit, par, p_b, direction, samples, phase_offset=0.0)
        model_effs[b], grads[b] = ev_b.efficiency, ev_b.gradient
    model_ci = np.quantile(model_effs, [tail, 1.0 - tail])
    rho, inflation = cycle_correlation(boot, model.cycle_)
    t2, p_value = _significance(evaluation.gradient, grads, inflation)
    stationary = p_value >= 1.0 - level

    measured = None
    if table.has_pose:
        measured = opt.measured_cycles(table, model.phase_, direction, model.cost_)
    if measured is not None and measured.cost.size >= 2:
        n = measured.cost.size
        block = block_length(n)
        effs = measured.resample(block_indices(rng, n, block, bootstrap))
        eff = measured.efficiency
        # the block bootstrap's spread rests on ceil(n / block) blocks: widen the percentile interval about
        # the estimate by the Student-t over normal quantile ratio for that many blocks
        widen = stats.t.ppf(1.0 - tail, max(-(-n // block) - 1, 1)) / stats.norm.ppf(1.0 - tail)
        eff_ci = eff + widen * (np.quantile(effs, [tail, 1.0 - tail]) - eff)
        source = "recording"
    else:
        eff, eff_ci, source = evaluation.efficiency, model_ci, "model"

    p_next, alpha, z = paper_step(par, p, evaluation.gradient, model.covariance, threshold, STEP_TOLERANCE, samples)
    next_eff = float(opt.efficiency(model, par, p_next, direction, samples, phase_offset=0.0))
    verdict = (
        f"consistent with optimal: the efficiency gradient is not distinguishable from sampling noise "
        f"(bootstrap p = {p_value:.2f}); the gait is consistent with a stationary point of efficiency under "
        f"this cost" if stationary else
        f"not optimal: the efficiency gradient is significant against sampling noise (bootstrap p = "
        f"{p_value:.3f}); changing the gait along it is predicted to raise efficiency from "
        f"{evaluation.efficiency:.4g} to {next_eff:.4g}"
    )
    report = {
        "direction": direction,
        "cost": model.cost_.to_dict() if hasattr(model.cost_, "to_dict") else str(cost),
        "cycles": int(boot.n_cycles),
        "block": int(boot.block),
        "efficiency": float(eff),
        "efficiency_ci": [float(eff_ci[0]), float(eff_ci[1])],
        "efficiency_source": source,
        "level": level,
        "bootstrap": int(bootstrap),
        "refits": int(refits),
        "model_efficiency": evaluation.efficiency,
        "model_efficiency_ci": [float(model_ci[0]), float(model_ci[1])],
        "parameterization": par.to_dict(),
        "params": p.tolist(),
        "gradient": evaluation.gradient.tolist(),
        "gradient_norm": float(np.linalg.norm(evaluation.gradient)),
        "gradient_bootstrap_std": np.std(grads, axis=0, ddof=1).tolist(),
        "phi": evaluation.phi.tolist(),
        "field": evaluation.field.tolist(),
        "cycle_correlation": rho,
        "variance_inflation": inflation,
        "t2": t2,
        "p_value": p_value,
        "stationary": bool(stationary),
        "verdict": verdict,
        "step": float(np.linalg.norm(p_next - p)),
        "alpha": float(alpha),
        "Z": float(z),
        "threshold": threshold,
        "next_params": p_next.tolist(),
        "next_efficiency": next_eff,
        "warnings": list(getattr(model, "quality_", {}).get("warnings", [])),
    }
    if record is not None:
        from gaitlab.recording import record_score

        record_score(report, table, path=record, model=model)
    return report
