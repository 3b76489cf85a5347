"""The ask/tell gait optimizer (paper sec. 7): one local model per trial, the efficiency gradient on it
(gaitlab.efficiency), and a step rule (gaitlab.steps)."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, get_args

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gaitlab.constants import TWO_PI, direction_index
from gaitlab.contracts import Parameterization
from gaitlab.defaults import DEFAULTS, OnConvergence
from gaitlab.efficiency import ModelField, align_phase, efficiency, efficiency_and_gradient, measured_cycles
from gaitlab.errors import InputError
from gaitlab.gaits import Gait
from gaitlab.loop import BestGait, ExploringGait, best_so_far, converged
from gaitlab.metric import ShapeMetricRegression
from gaitlab.model import LocalModel
from gaitlab.phase import Phaser
from gaitlab.power import describe_negative_work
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
    and the step: its length, alpha, Z (eq. 22). ``measured_cost`` says where the measured efficiency came
    from, ``power_exponent`` is the cost's k as ``PowerExponent.to_dict()`` (value, interval, fitted; None under
    a hypothesis without one), ``negative_work`` how the cost counts negative power
    (gaitlab.power.describe_negative_work). The loop's verdict: the rule's ``proposal``, the ``best`` gait
    so far (gaitlab.loop.BestGait.to_dict), whether the loop has ``converged``, the ``action`` ("step" to
    the proposal or "hold" the best gait) and the model's prediction at the gait commanded next
    (``predicted_next``)."""

    iteration: int
    params: list[float]
    phase_offset: float
    model_efficiency: float
    predicted_efficiency: float | None
    measured_efficiency: float
    measured_se: float
    gradient_norm: float
    field_norm: float
    measured_cost: str
    power_exponent: dict | None
    negative_work: str
    rule: dict
    step: float
    alpha: float
    Z: float
    proposal: list[float]
    best: dict
    converged: bool
    action: str
    predicted_next: float
    body_lag: dict | None = None  # the body lag the model used (gaitlab.lag.LagEstimate.to_dict)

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

    ``cost`` is the LocalModel's cost ("measured" or a hypothesis spec); ``power_exponent`` the power's
    degree k in the shape velocity (None: estimated from each trial's power column, gaitlab.exponent);
    ``body_lag`` the LocalModel's body lag (gaitlab.lag: "auto" estimated per trial, "fit", a time constant in
    cycles, or None / "off"; an estimated lag is pooled over the trials, one body: gaitlab.lag.pooled_lag);
    ``model_options`` go to LocalModel. The model's phase is estimated on the joints the commanded gait
    drives (``channel_fraction``). The measured efficiency is in the model's cost: from the power column as
    integral P^(1/k) dt under a measured cost, from the hypothesis applied to the recorded shape velocities
    under a hypothesis (so the trust rule compares predicted and measured gains in one unit).

    After every trial the report carries ``best`` (gaitlab.loop.best_so_far with ``best_z``: the gait with
    the largest lower bound m - best_z se, repeated trials pooled) and ``converged`` (gaitlab.loop.converged:
    ``convergence_patience`` trials at the trust radius's floor without a gain beyond ``convergence_z``
    standard errors). Once converged, ``on_convergence`` "hold" commands the best gait from then on (the
    loop stops moving for good and keeps measuring it, which tightens its pooled estimate; the rule's
    proposal is reported beside it), "explore" keeps stepping and re-tests convergence after every trial.
    ``final()`` is the best gait with the last proposal beside it. ``exploration``
    ({"amplitude": rad, "correlation_cycles": c}) makes ``ask()`` return the gait plus a designed
    perturbation of that spread and correlation time (gaitlab.loop.ExploringGait; slow exploration probes
    a lagging body where it is quasi-static). Defaults: gaitlab.defaults.DEFAULTS (trust region, measured
    cost, k fitted, hold at convergence).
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
        power_exponent: float | None = DEFAULTS.power_exponent,
        body_lag: float | str | None = DEFAULTS.body_lag,
        best_z: float = DEFAULTS.best_z,
        convergence_patience: int = DEFAULTS.convergence_patience,
        convergence_z: float = DEFAULTS.convergence_z,
        on_convergence: OnConvergence = DEFAULTS.on_convergence,
        exploration: dict | None = DEFAULTS.exploration,
    ):
        from gaitlab.exponent import check_exponent
        from gaitlab.lag import check_lag

        rule = step_rule(step)
        body_lag = check_lag(body_lag)
        if power_exponent is not None:
            power_exponent = check_exponent(power_exponent)
        if isinstance(best_z, bool) or not isinstance(best_z, (int, float)) or not 0 <= best_z < 10:
            raise InputError(f"best_z must be a number in [0, 10); got {best_z!r}", field="best_z")
        if (
            isinstance(convergence_patience, bool)
            or not isinstance(convergence_patience, int)
            or not 1 <= convergence_patience <= 100
        ):
            raise InputError(
                f"convergence_patience must be an integer in 1..100; got {convergence_patience!r}",
                field="convergence_patience",
            )
        if (
            isinstance(convergence_z, bool)
            or not isinstance(convergence_z, (int, float))
            or not 0 <= convergence_z < 10
        ):
            raise InputError(f"convergence_z must be a number in [0, 10); got {convergence_z!r}", field="convergence_z")
        if on_convergence not in get_args(OnConvergence):
            raise InputError(
                f"on_convergence must be 'hold' or 'explore'; got {on_convergence!r}", field="on_convergence"
            )
        if exploration is not None:
            ExploringGait.check(exploration)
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
        self.power_exponent = power_exponent
        self.body_lag = body_lag
        self.best_z = float(best_z)
        self.convergence_patience = int(convergence_patience)
        self.convergence_z = float(convergence_z)
        self.on_convergence = on_convergence
        self.exploration = None if exploration is None else dict(exploration)
        self.radius = float(rule.threshold)
        self.iteration = 0
        self.history: list[dict] = []

    # ------------------------------------------------------------------ ask / tell
    def ask(self) -> Gait | ExploringGait:
        """The gait to command next (phase 0 of the gait is the gait's own phase origin); with ``exploration``
        the gait plus its designed perturbation (an ExploringGait, seeded by the iteration)."""
        gait = Gait(self.parameterization, self.params.copy())
        if self.exploration is None:
            return gait
        return ExploringGait(gait, seed=self.iteration, **self.exploration)

    @property
    def radius_floor(self) -> float | None:
        """The step rule's smallest trust radius (None for a rule without one)."""
        bounds = getattr(self.step, "radius_bounds", None)
        return float(bounds[0]) if bounds is not None else None

    def best(self) -> BestGait | None:
        """The best gait measured so far (gaitlab.loop.best_so_far), None before the first trial."""
        return best_so_far(self.history, self.best_z)

    def final(self) -> dict:
        """``{"best": the best gait so far (params, pooled measured efficiency, se, lower bound, trials),
        "proposal": the step rule's last proposal (the params ask() gives unless holding), "converged"}``."""
        best = self.best()
        last = self.history[-1] if self.history else {}
        return {
            "best": best.to_dict() if best is not None else None,
            "proposal": last.get("proposal", self.params.tolist()),
            "converged": bool(last.get("converged", False)),
            "rule": f"largest m - {self.best_z:g} se over the measured gaits (repeats pooled)",
        }

    def driven_channels(self) -> list[int]:
        """Joints the commanded gait moves: standard deviation over phase >= ``channel_fraction`` of the
        largest joint's."""
        phi = np.linspace(0.0, TWO_PI, 128, endpoint=False)
        spread = self.parameterization.shapes(self.params, phi).std(axis=0)
        return np.flatnonzero(spread >= self.channel_fraction * spread.max()).tolist()

    def fit_model(self, table: TrajectoryTable) -> LocalModel:
        """LocalModel of one trial. Its phase is estimated from the joints the commanded gait drives only:
        at a reciprocal start of a 9-link swimmer six of eight joints carry nothing but noise, which the
        Phaser's channel combination does not reject (circular phase error 1.8 rad on pair:1,6). A measured
        cost's metric is gaitlab.metric.ShapeMetricRegression (M(r) in shape coordinates, one regression
        over the trial, degree and ridge by held-out error) unless ``model_options`` names one: at 9 links its
        efficiency gradient agrees with the true one as well as the true metric's does (cosine 0.96 against
        0.68 for the per-phase eq. 24 fit; benchmarks/RESULTS.md, ## Beyond the ideal swimmer).
        On a tracked (noisy) recording the connection is corrected for the noise as LocalModel's default
        (``shape_noise="auto"``; ``model_options`` may name None for least squares): with the corrected fit's
        reliability floor (gaitlab.connection) the 3-link loop under 0.03 rad at 30 samples per cycle reaches
        0.87 of the optimum against 0.77 by least squares (30 x 30, seeds 0-3; benchmarks/RESULTS.md, same
        section). A clean recording shows no noise: there the fits are the same.
        ``model_options={"metric": "finsler"}`` fits the measured cost as a Finsler metric instead (gaitlab.finsler:
        a power that is not a quadratic form in the shape velocity, e.g. a drag law of exponent k != 2)."""
        options = dict(self.model_options)
        if isinstance(self.cost, str) and self.cost.strip().lower() == "measured":
            options.setdefault("metric", ShapeMetricRegression())
        channels = self.driven_channels()
        if len(channels) < self.parameterization.dim and "phaser" not in options:
            options["phaser"] = ChannelPhaser(channels)
        options.setdefault("power_exponent", self.power_exponent)
        options.setdefault("body_lag", self.body_lag)
        if options["body_lag"] in ("auto", "fit"):  # one body: its lag pooled over the trials (gaitlab.lag)
            lags = [h.get("body_lag") or {} for h in self.history]
            pool = [(b["estimate"], b["std_error"]) for b in lags if b.get("estimate") is not None]
            options.setdefault("body_lag_pool", pool)
        return LocalModel(cost=self.cost, **options).fit(table)

    def tell(self, table: Any) -> TrialReport:
        """Fit the trial of the gait from ``ask()``, step, and report (its ``to_dict()`` joins ``history``)."""
        table = _as_table(table)
        par, p = self.parameterization, self.params
        model = self.fit_model(table)
        offset = align_phase(model, par, p)
        field = ModelField(model, offset)
        evaluation = efficiency_and_gradient(field, par, p, self.direction, self.samples)
        measured = measured_cycles(
            table,
            model.phase_,
            self.direction,
            model.cost_,
            model.negative_work,
            source="power" if model.metric_ is not None else "cost",
        )
        last = self.history[-1] if self.history else None
        proposal = self.step.propose(
            StepContext(
                par, p, field, model.covariance, evaluation, measured, self.direction, self.samples, last, self.radius
            )
        )
        # best so far and convergence over the history with this trial (gaitlab.loop); "hold" is final: a held
        # trial's gain over the last step (the rule may then widen its radius) does not restart the search,
        # "explore" re-tests convergence after every trial
        trials = [
            *self.history,
            {
                "params": p.tolist(),
                "measured_efficiency": measured.efficiency,
                "measured_se": measured.standard_error,
                **proposal.report,
            },
        ]
        best = best_so_far(trials, self.best_z)
        assert best is not None  # trials holds this one
        now = converged(trials, self.radius_floor, self.convergence_patience, self.convergence_z, self.best_z)
        was = last is not None and bool(last.get("converged"))
        is_converged = bool(now or (was and self.on_convergence == "hold"))
        hold = is_converged and self.on_convergence == "hold"
        p_next = np.asarray(best.params if hold else proposal.params, dtype=float)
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
            measured_cost=(
                "power column, integral P^(1/k) dt"
                if model.metric_ is not None
                else "cost hypothesis on the recorded shape velocities"
            ),
            power_exponent=model.cost_.to_dict().get("power_exponent"),
            body_lag=model.body_lag_.to_dict(),
            negative_work=describe_negative_work(model.negative_work),
            rule=dict(proposal.report),
            step=float(np.linalg.norm(proposal.params - p)),
            alpha=float(proposal.alpha),
            Z=float(proposal.z),
            proposal=np.asarray(proposal.params, dtype=float).tolist(),
            best=best.to_dict(),
            converged=is_converged,
            action="hold" if hold else "step",
            predicted_next=float(efficiency(field, par, p_next, self.direction, self.samples)),
        )
        self.radius = float(proposal.radius)
        self.history.append(report.to_dict())
        self.params = np.asarray(p_next, dtype=float)
        self.iteration += 1
        return report

    # ------------------------------------------------------------------ state
    SETTINGS = (  # the settings besides the step rule, saved with the state (and read by the REST service)
        "direction",
        "samples",
        "model_options",
        "channel_fraction",
        "power_exponent",
        "body_lag",
        "best_z",
        "convergence_patience",
        "convergence_z",
        "on_convergence",
        "exploration",
    )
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
            "settings": {"step": self.step.to_dict(), **{k: getattr(self, k) for k in self.SETTINGS}},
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
        missing = {"version", "parameterization", "params", "cost", "settings", "radius", "iteration", "history"} - set(
            state
        )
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
