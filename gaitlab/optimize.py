"""The ask/tell gait optimizer (paper sec. 7): one local model per trial, the efficiency gradient on it
(gaitlab.efficiency), and a step rule (gaitlab.steps)."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gaitlab.constants import TWO_PI, direction_index
from gaitlab.contracts import Parameterization
from gaitlab.defaults import DEFAULTS
from gaitlab.efficiency import ModelField, align_phase, efficiency, efficiency_and_gradient, measured_cycles
from gaitlab.errors import InputError
from gaitlab.gaits import Gait
from gaitlab.model import LocalModel
from gaitlab.phase import Phaser
from gaitlab.steps import StepContext, StepRule, step_rule
from gaitlab.table import TrajectoryTable, validate


class ChannelPhaser(Phaser):
    """A gaitlab.phase.Phaser trained and evaluated on a subset ``channels`` of the shape channels."""

    def __init__(self, channels: list[int], **settings: Any):
        super().__init__(**settings)
        self.channels = list(channels)

    def fit(self, trials: Any, times: Any = None) -> ChannelPhaser:
        if isinstance(trials, TrajectoryTable):
            super().fit(trials.select_shapes(self.channels), times)
        else:
            super().fit([np.asarray(x)[:, self.channels] for x in trials], times)
        return self

    def transform(self, X: Any, times: Any = None) -> NDArray:
        if isinstance(X, TrajectoryTable):
            return super().transform(X.select_shapes(self.channels), times)
        return super().transform(np.asarray(X)[:, self.channels], times)


def _as_table(table: Any) -> TrajectoryTable:
    if isinstance(table, TrajectoryTable):
        return table
    if hasattr(table, "columns"):
        return validate(table, table.attrs.get("gaitlab") if hasattr(table, "attrs") else None)
    raise InputError(f"table must be a TrajectoryTable or a pandas DataFrame; got {type(table).__name__}")


@dataclass(frozen=True)
class TrialReport:
    """What ``GaitOptimizer.tell`` learned from one trial: the gait ``params`` it was commanded with, the
    model's phase offset, the model's efficiency at it and the one it had predicted (None at the first trial),
    the measured efficiency and its standard error, the gradient's norm (and its shape-space field's), the
    step rule's own entries ``rule`` ("radius"; the trust rule adds "trust", its verdict, and "direction"),
    and the step: its length, alpha, Z (eq. 22) and the model's prediction for the next gait."""

    iteration: int
    params: list[float]
    phase_offset: float
    model_efficiency: float
    predicted_efficiency: float | None
    measured_efficiency: float
    measured_se: float
    gradient_norm: float
    field_norm: float
    rule: dict
    step: float
    alpha: float
    Z: float
    predicted_next: float

    def to_dict(self) -> dict:
        """The report as one flat JSON object (the rule's entries after ``field_norm``), as saved in history."""
        out: dict[str, Any] = {}
        for f in fields(self):
            if f.name == "rule":
                out.update(self.rule)
            else:
                out[f.name] = getattr(self, f.name)
        return out


class GaitOptimizer:
    """Ask/tell gradient ascent on gait efficiency with a local model per trial (sec. 7).

    ``ask()`` returns the gait to command (a ``gaitlab.gaits.Gait``); ``tell(table)`` fits a LocalModel on
    the trial, aligns the model's phase with the commanded gait's, computes the efficiency gradient and the
    step, and returns a report (predicted and measured efficiency, step size, Z, gradient norm).

    ``step`` is a step rule of gaitlab.steps (``PaperStep``, ``TrustRegionStep``) or its shorthand "paper" /
    "trust" (default settings). The trust radius starts at the rule's ``threshold`` and is carried from
    trial to trial in ``radius``.

    ``cost`` is the LocalModel's cost ("measured" or a hypothesis spec); ``model_options`` go to LocalModel.
    Defaults: gaitlab.defaults.DEFAULTS (trust region, measured cost).
    The model's phase is estimated on the joints the commanded gait drives (``channel_fraction``).
    """

    def __init__(
        self,
        parameterization: Parameterization,
        p0: ArrayLike,
        step: str | StepRule = DEFAULTS.step,
        cost: Any = DEFAULTS.cost,
        direction: str = DEFAULTS.direction,
        samples: int = DEFAULTS.samples,
        model_options: dict | None = None,
        channel_fraction: float = DEFAULTS.channel_fraction,
    ):
        rule = step_rule(step)
        direction_index(direction)
        p0 = np.array(p0, dtype=float)
        if p0.shape != (parameterization.n_params,):
            raise InputError(f"p0 must have shape ({parameterization.n_params},); got {p0.shape}")
        self.parameterization = parameterization
        self.params = p0
        self.step = rule
        self.cost = cost
        self.direction = direction
        self.samples = int(samples)
        self.model_options = dict(model_options or {})
        self.channel_fraction = float(channel_fraction)
        self.radius = float(rule.threshold)
        self.iteration = 0
        self.history: list[dict] = []

    # ------------------------------------------------------------------ ask / tell
    def ask(self) -> Gait:
        """The gait to command next (phase 0 of the gait is the gait's own phase origin)."""
        return Gait(self.parameterization, self.params.copy())

    def driven_channels(self) -> list[int]:
        """Joints the commanded gait moves: standard deviation over phase >= ``channel_fraction`` of the
        largest joint's."""
        phi = np.linspace(0.0, TWO_PI, 128, endpoint=False)
        spread = self.parameterization.shapes(self.params, phi).std(axis=0)
        return np.flatnonzero(spread >= self.channel_fraction * spread.max()).tolist()

    def fit_model(self, table: TrajectoryTable) -> LocalModel:
        """LocalModel of one trial. Its phase is estimated from the joints the commanded gait drives only:
        at a reciprocal start of a 9-link swimmer six of eight joints carry nothing but noise, which the
        Phaser's channel combination does not reject (circular phase error 1.8 rad on pair:1,6)."""
        options = dict(self.model_options)
        channels = self.driven_channels()
        if len(channels) < self.parameterization.dim and "phaser" not in options:
            options["phaser"] = ChannelPhaser(channels)
        return LocalModel(cost=self.cost, **options).fit(table)

    def tell(self, table: Any) -> TrialReport:
        """Fit the trial of the gait from ``ask()``, step, and report (its ``to_dict()`` joins ``history``)."""
        table = _as_table(table)
        par, p = self.parameterization, self.params
        model = self.fit_model(table)
        offset = align_phase(model, par, p)
        field = ModelField(model, offset)
        evaluation = efficiency_and_gradient(field, par, p, self.direction, self.samples)
        measured = measured_cycles(table, model.phase_, self.direction, model.cost_, model.negative_work)
        last = self.history[-1] if self.history else None
        proposal = self.step.propose(StepContext(par, p, field, model.covariance, evaluation, measured, self.direction,
                                                 self.samples, last, self.radius))
        report = TrialReport(
            iteration=self.iteration,
            params=p.tolist(),
            phase_offset=offset,
            model_efficiency=evaluation.efficiency,
            predicted_efficiency=None if last is None else last["predicted_next"],
            measured_efficiency=measured.efficiency,
            measured_se=measured.standard_error,
            gradient_norm=float(np.linalg.norm(evaluation.gradient)),
            field_norm=float(np.sqrt(np.mean(np.sum(evaluation.field**2, -1)) * TWO_PI)),
            rule=dict(proposal.report),
            step=float(np.linalg.norm(proposal.params - p)),
            alpha=float(proposal.alpha),
            Z=float(proposal.z),
            predicted_next=float(efficiency(field, par, proposal.params, self.direction, self.samples)),
        )
        self.radius = float(proposal.radius)
        self.history.append(report.to_dict())
        self.params = np.asarray(proposal.params, dtype=float)
        self.iteration += 1
        return report

    # ------------------------------------------------------------------ state
    _SETTINGS = ("direction", "samples", "model_options", "channel_fraction")
    _RULE_SETTINGS = ("threshold", "tolerance", "radius_bounds", "line_search_points", "inner_iterations")

    def to_json(self) -> str:
        """The whole state as JSON (floats round-trip exactly, so a resumed run continues identically)."""
        import json

        if not isinstance(self.cost, str):
            raise InputError("only a cost given by its spec string (e.g. 'measured', 'swimmer') can be saved")
        state = {
            "version": 2,
            "parameterization": self.parameterization.to_dict(),
            "params": self.params.tolist(),
            "cost": self.cost,
            "settings": {"step": self.step.to_dict(), **{k: getattr(self, k) for k in self._SETTINGS}},
            "radius": self.radius,
            "iteration": self.iteration,
            "history": self.history,
        }
        return json.dumps(state)

    @classmethod
    def from_json(cls, text: str) -> GaitOptimizer:
        import json

        from gaitlab.gaits import parameterization_from_dict

        try:
            state = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(f"optimizer state is not valid JSON: {exc}") from exc
        missing = {"version", "parameterization", "params", "cost", "settings", "radius", "iteration",
                   "history"} - set(state)
        if missing:
            raise InputError(f"optimizer state lacks {sorted(missing)}")
        settings = dict(state["settings"])
        if state["version"] == 1:  # flat settings of both rules: keep the named rule's
            name = settings.pop("step")
            rule = {k: settings.pop(k) for k in cls._RULE_SETTINGS if k in settings}
            keep = ("threshold", "tolerance") if name == "paper" else cls._RULE_SETTINGS
            settings["step"] = {"rule": name, **{k: v for k, v in rule.items() if k in keep}}
        parameterization = parameterization_from_dict(state["parameterization"])
        opt = cls(parameterization, state["params"], cost=state["cost"], **settings)
        opt.radius = float(state["radius"])
        opt.iteration = int(state["iteration"])
        opt.history = list(state["history"])
        return opt

    def save(self, path: Any) -> None:
        """Write the state JSON atomically (temporary file, fsync, rename)."""
        from gaitlab.io import atomic_write_text

        atomic_write_text(path, self.to_json())

    @classmethod
    def load(cls, path: Any) -> GaitOptimizer:
        from pathlib import Path

        return cls.from_json(Path(path).read_text())
