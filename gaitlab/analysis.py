"""One call that fits what a recording supports and says how well: phase, limit cycle and local model.

``fit_summary`` is what ``gaitlab fit`` prints and what the service's fit analyses return. A shape-only
recording (no pose) gets phase and cycle, and a plain statement of why the connection was not fitted.
"""

from __future__ import annotations

import os
import warnings as python_warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from gaitlab.cycle import LimitCycle
from gaitlab.defaults import DEFAULTS
from gaitlab.model import LocalModel, trial_phase_rate
from gaitlab.phase import Phaser
from gaitlab.table import TrajectoryTable, describe


def _phase_summary(phaser: Phaser) -> dict[str, Any]:
    """Cycles, period and the rhythm's quality figures of a fitted Phaser (Revzen & Guckenheimer 2008)."""
    q = phaser.quality_
    rate = float(q["mean_phase_rate"])
    return {
        "cycles": float(np.sum(q["cycles_per_trial"])),
        "cycles_per_trial": [float(c) for c in q["cycles_per_trial"]],
        "period": 2.0 * np.pi / rate if rate > 0 else None,
        "frequency": rate / (2.0 * np.pi),
        "rate_cv": float(q["phase_rate_cv"]),
        "reversal_fraction": float(q["reversal_fraction"]),
        "pause_fraction": float(q["pause_fraction"]),
    }


def _cycle_summary(cycle: LimitCycle) -> dict[str, Any]:
    return {
        "order": int(cycle.order_),
        "residual_rms": float(np.sqrt(np.mean(np.square(cycle.residual_std_)))),
        "residual_std": np.asarray(cycle.residual_std_).tolist(),
        "phase_rate": float(cycle.phase_rate_),
    }


def _cost_for(table: TrajectoryTable, cost: str) -> tuple[str, str | None]:
    """The cost the model is fitted with; a measured cost needs a power column."""
    if cost == "measured" and not table.has_power:
        return "identity", "no power column: the metric was not fitted (connection fitted with the identity cost)"
    return cost, None


@dataclass(frozen=True)
class FitSummary:
    """Result of ``fit_summary``: the table's ``describe``, the phase and cycle summaries, the local model's
    figures (None without pose), why it was not fitted (None with pose), and the fit's warnings."""

    table: dict[str, Any]
    phase: dict[str, Any]
    cycle: dict[str, Any]
    model: dict[str, Any] | None
    model_skipped: str | None
    warnings: list[str]

    def to_dict(self) -> dict[str, Any]:
        """The summary JSON (what ``gaitlab fit --json`` prints)."""
        return {
            "table": self.table,
            "model": self.model,
            "model_skipped": self.model_skipped,
            "phase": self.phase,
            "cycle": self.cycle,
            "warnings": self.warnings,
        }


def fit_summary(
    table: TrajectoryTable,
    cost: str = "measured",
    record: str | os.PathLike[str] | None = None,
    channels: list[int] | None = None,
    power_exponent: float | None = None,
    body_lag: float | str | None = DEFAULTS.body_lag,
) -> FitSummary:
    """Fit phase, cycle and (with pose) the local model of ``table``; summarize, and optionally record.

    ``model`` holds the held-out R^2 of the data-driven and template body velocities (eq. 12, 17), the
    metric's held-out R^2 with a power column, and the regression's conditioning. ``channels`` restricts the
    analysis to those shape channels (e.g. the first two eigenworms, the worm's undulation oscillator).
    ``power_exponent`` names the power's degree k in the shape velocity (None: estimated from the power
    column; reported under model.cost.power_exponent); ``body_lag`` the model's body lag (gaitlab.lag;
    reported under model.body_lag).
    """
    if channels is not None:
        table = table.select_shapes(channels)
    summary: dict[str, Any] = {"table": describe(table), "model": None, "model_skipped": None}
    with python_warnings.catch_warnings(record=True) as caught:
        python_warnings.simplefilter("always")
        model, phaser, cycle, phase, warnings = _fit(table, cost, summary, power_exponent, body_lag)
    warnings += [str(w.message) for w in caught]
    if record is not None:
        from gaitlab.recording import record_model, record_table

        if model is not None:
            record_model(model, table, record)
        else:
            record_table(table, record, phase=phase, cycle=cycle, phaser=phaser)
    return FitSummary(
        table=summary["table"],
        phase=_phase_summary(phaser),
        cycle=_cycle_summary(cycle),
        model=summary["model"],
        model_skipped=summary["model_skipped"],
        warnings=list(dict.fromkeys(warnings)),
    )


def _fit(
    table: TrajectoryTable,
    cost: str,
    summary: dict[str, Any],
    power_exponent: float | None = None,
    body_lag: float | str | None = DEFAULTS.body_lag,
):
    """The local model with pose; Phaser and LimitCycle alone without (fills summary's model fields)."""
    warnings: list[str] = []
    if table.has_pose:
        model_cost, note = _cost_for(table, cost)
        model = LocalModel(cost=model_cost, power_exponent=power_exponent, body_lag=body_lag).fit(table)
        phaser, cycle, phase = model.phaser_, model.cycle_, model.phase_
        quality = model.quality_
        summary["model"] = {
            key: quality[key]
            for key in (
                "r2_insample",
                "r2_heldout",
                "metric_r2_heldout",
                "connection",
                "metric",
                "cost",
                "body_lag",
                "cycles",
            )
        }
        warnings += quality["warnings"]
        if note:
            warnings.append(note)
    else:
        model = None
        phaser = Phaser().fit(table)
        phase = phaser.transform(table)
        rate = trial_phase_rate(table, phase)
        cycle = LimitCycle().fit(phase, table.shapes(), table.shape_velocities(), rate)
        warnings += list(phaser.warnings_)
        summary["model_skipped"] = (
            "the table has no pose columns (x, y, theta), so body velocity is unknown and a connection "
            "cannot be fitted; phase and limit cycle only"
        )
    return model, phaser, cycle, phase, warnings
