"""Request bodies (pydantic); responses are the stored JSON resources."""

from __future__ import annotations

import dataclasses
import inspect
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag, field_validator

from gaitlab.defaults import DEFAULTS, OnConvergence
from gaitlab.optimize import GaitOptimizer
from gaitlab.steps import STEP_RULES, PaperStep, TrustRegionStep
from gaitlab.studies.simulated import run_simulated_optimization

GaitSpec = str | dict[str, Any]
Direction = Literal["x", "y", "theta"]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ParameterizationSpec(Strict):
    kind: Literal["ellipse_bumps", "fourier"]
    dim: int = Field(ge=1, le=64)
    order: int = Field(ge=0, le=200)


class SimulationDepartures(Strict):
    """Departures from the ideal swimmer (gaitlab.bodies.Departures); defaults = the ideal swimmer."""

    drag_exponent: float = Field(2.0, ge=2, le=4, description="k: drag ~ |v|^(k-2) v, power ~ speed^k")
    lag_cycles: float = Field(0.0, ge=0, le=10, description="body velocity lag toward A(r) rdot, in cycles")
    joint_stiffness: float = Field(0.0, ge=0, le=1000, description="joint springs: signed power k_s r . rdot")
    noise_correlation_cycles: float = Field(
        0.0, ge=0, le=10, description="correlation time of the exploration noise's drive, cycles"
    )


class SimulationRequest(Strict):
    links: int = Field(3, ge=2, le=33, description="number of swimmer links (shape dimension links-1)")
    gait: GaitSpec = Field(
        "serpenoid:1,1", description="pair:I,J | circle:A | serpenoid:A,WAVES, or {parameterization, params}"
    )
    cycles: int = Field(30, ge=1, le=10_000)
    trials: int = Field(1, ge=1, le=1000)
    samples_per_cycle: int = Field(200, ge=8, le=10_000)
    noise_scale: float = Field(1.0, ge=0, le=100)
    drag_ratio: float = Field(2.0, gt=0, le=1000)
    seed: int = Field(0, ge=0, le=2**63 - 1)
    departures: SimulationDepartures = Field(default_factory=lambda: SimulationDepartures())
    name: str = Field("simulation", max_length=200)


class MatrixCostSpec(Strict):
    kind: Literal["matrix"]
    matrix: list[list[float]] = Field(description="symmetric positive definite d x d metric")


class AnalysisOptions(Strict):
    """Options passed to the library's scorer (only these: a client never names server files)."""

    bootstrap: int | None = Field(None, ge=10, le=5000, description="bootstrap resamples over cycles")
    seed: int | None = Field(None, ge=0, le=2**32 - 1, description="bootstrap seed")
    refits: int | None = Field(
        None,
        ge=10,
        le=1000,
        description="model refits for the gradient's significance (the dominant cost of an analysis)",
    )
    margin: float | None = Field(
        None,
        gt=0,
        lt=1,
        description="relative efficiency gain worth a change: near-optimal below it, not-optimal above (0.02)",
    )


class AnalysisRequest(Strict):
    dataset_id: str = Field(max_length=64)
    cost: str | MatrixCostSpec = Field(
        "measured",
        description="measured | identity | diagonal:w1,..,wd | swimmer[:RATIO] | {kind: matrix, matrix: [[..]]}",
    )
    direction: Direction = "x"
    options: AnalysisOptions = Field(default_factory=lambda: AnalysisOptions())


def _library_default(function: Any, name: str) -> Any:
    """The library's own default for a setting (read from the signature or dataclass, so REST cannot drift)."""
    if dataclasses.is_dataclass(function):
        return {f.name: f.default for f in dataclasses.fields(function)}[name]
    return inspect.signature(function).parameters[name].default


_OPT, _RUN = GaitOptimizer, run_simulated_optimization
THRESHOLD_DOC = "Z (eq. 22) of a step; the trust region's initial radius"
TOLERANCE_DOC = "relative tolerance on Z = threshold"


class PaperStepSpec(Strict):
    """``gaitlab.steps.PaperStep`` (sec. 7.2): along the gradient to Z(alpha) = threshold (eq. 22)."""

    rule: Literal["paper"]
    threshold: float = Field(_library_default(PaperStep, "threshold"), gt=0, le=1e6, description=THRESHOLD_DOC)
    tolerance: float = Field(_library_default(PaperStep, "tolerance"), gt=0, lt=1, description=TOLERANCE_DOC)


class TrustStepSpec(Strict):
    """``gaitlab.steps.TrustRegionStep``: a trust region in the metric of eq. 22, its radius following the
    measured gain of each step."""

    rule: Literal["trust"]
    threshold: float = Field(_library_default(TrustRegionStep, "threshold"), gt=0, le=1e6, description=THRESHOLD_DOC)
    tolerance: float = Field(_library_default(TrustRegionStep, "tolerance"), gt=0, lt=1, description=TOLERANCE_DOC)
    radius_bounds: tuple[float, float] = Field(
        _library_default(TrustRegionStep, "radius_bounds"), description="[smallest, largest] radius, in Z"
    )
    line_search_points: int = Field(
        _library_default(TrustRegionStep, "line_search_points"),
        ge=1,
        le=64,
        description="candidate step lengths along the gradient (halvings of the radius)",
    )
    inner_iterations: int = Field(
        _library_default(TrustRegionStep, "inner_iterations"),
        ge=0,
        le=1000,
        description="L-BFGS-B iterations refining the best candidate inside the region",
    )

    @field_validator("radius_bounds")
    @classmethod
    def _ordered_bounds(cls, bounds: tuple[float, float]) -> tuple[float, float]:
        if not 0 < bounds[0] <= bounds[1] < float("inf"):
            raise ValueError("need 0 < smallest <= largest radius, both finite")
        return bounds


def _step_kind(value: Any) -> str | None:
    if isinstance(value, str):
        return "shorthand"
    rule = value.get("rule") if isinstance(value, dict) else getattr(value, "rule", None)
    return rule if rule in STEP_RULES else None


StepShorthand = Literal["paper", "trust"]  # gaitlab.steps.STEP_RULES' names (tests/test_defaults.py checks)
StepSpec = Annotated[
    Annotated[StepShorthand, Tag("shorthand")]
    | Annotated[PaperStepSpec, Tag("paper")]
    | Annotated[TrustStepSpec, Tag("trust")],
    Discriminator(
        _step_kind,
        custom_error_type="step_rule",
        custom_error_message="step must be 'paper', 'trust' or an object with rule 'paper' or 'trust'",
    ),
]


class ExplorationSpec(Strict):
    """Designed exploration of the commanded gait (gaitlab.loop.ExploringGait): an Ornstein-Uhlenbeck
    perturbation per joint added to every trial's gait."""

    amplitude: float = Field(ge=0, le=1, description="stationary spread of the perturbation, rad")
    correlation_cycles: float = Field(ge=0.01, le=100, description="its correlation time, in cycles")


class OptimizationRequest(Strict):
    """An optimization session. Every setting of ``gaitlab.optimize.GaitOptimizer`` and of its step rules
    (``gaitlab.steps``) can be given, with the library's defaults, except ``model_options`` (estimator
    objects, not JSON); ``simulate: true`` runs the whole loop on the built-in simulator as a job
    (``gaitlab.studies.simulated.run_simulated_optimization``)."""

    links: int = Field(3, ge=2, le=33, description="number of swimmer links (shape dimension links-1)")
    start: GaitSpec = Field(
        "pair:0,1", description="initial gait: pair:I,J | circle:A | serpenoid:A,WAVES | {parameterization, params}"
    )
    parameterization: ParameterizationSpec | None = None
    step: StepSpec = Field(
        _library_default(_OPT, "step"),
        description="step rule: paper (sec. 7.2) or trust, with its default "
        "settings, or an object {rule, ...settings} (PaperStepSpec, TrustStepSpec)",
    )
    cost: str | None = Field(
        None,
        max_length=200,
        description="cost hypothesis: measured (the metric fitted from "
        "each trial's power column) | identity | diagonal:w1,..,wd | swimmer[:RATIO]; default "
        f"(gaitlab.defaults) {DEFAULTS.cost!r} for an ask/tell session, "
        f"{DEFAULTS.simulated_cost!r} with simulate",
    )
    direction: Direction = Field(_library_default(_OPT, "direction"), description="direction of motion optimized")
    samples: int = Field(
        _library_default(_OPT, "samples"),
        ge=16,
        le=8192,
        description="phases at which the efficiency and its gradient are integrated",
    )
    channel_fraction: float = Field(
        _library_default(_OPT, "channel_fraction"),
        gt=0,
        le=1,
        description="joints whose spread over phase is at least this fraction of "
        "the largest joint's carry the phase estimate",
    )
    power_exponent: float | None = Field(
        DEFAULTS.power_exponent,
        ge=1.25,
        le=6,
        description="measured cost: the power's degree k in the shape velocity "
        "(2 viscous, 3 quadratic drag); null: fitted per trial",
    )
    body_lag: Literal["auto", "fit", "off"] | Annotated[float, Field(ge=0, le=10)] | None = Field(
        DEFAULTS.body_lag,
        description="a body whose velocity lags its shape changes (gaitlab.lag): auto (its time constant "
        "estimated per trial, pooled over the trials, used when significant, else no lag model) | fit (the "
        "same, refusing a trial the estimate cannot use) | a time constant in cycles | off or null (default): "
        "no lag model",
    )
    best_z: float = Field(
        DEFAULTS.best_z,
        ge=0,
        lt=10,
        description="best gait so far: largest lower bound m - best_z se of its measured efficiency",
    )
    convergence_patience: int = Field(
        DEFAULTS.convergence_patience,
        ge=1,
        le=100,
        description="trials at the trust radius's floor without a significant gain before the loop has converged",
    )
    convergence_z: float = Field(
        DEFAULTS.convergence_z,
        ge=0,
        lt=10,
        description="a gain is significant beyond this many combined standard errors",
    )
    on_convergence: OnConvergence = Field(
        DEFAULTS.on_convergence,
        description="once converged: hold (command the best gait from then on) or explore (keep stepping)",
    )
    exploration: ExplorationSpec | None = Field(
        None if DEFAULTS.exploration is None else ExplorationSpec(**DEFAULTS.exploration),
        description="designed exploration added to every commanded gait; null: none",
    )
    simulate: bool = Field(False, description="run the whole loop on the built-in simulator as a job")
    iterations: int = Field(_library_default(_RUN, "iterations"), ge=1, le=500, description="simulate: trials")
    cycles: int = Field(_library_default(_RUN, "cycles"), ge=1, le=1000, description="simulate: cycles per trial")
    noise_scale: float = Field(
        _library_default(_RUN, "noise_scale"), ge=0, le=100, description="simulate: multiplier of the simulator's noise"
    )
    seed: int = Field(_library_default(_RUN, "seed"), ge=0, le=2**63 - 1, description="simulate: random seed")

    def optimizer_settings(self) -> dict[str, Any]:
        """GaitOptimizer's keyword arguments besides parameterization, p0 and cost (``GaitOptimizer.SETTINGS``
        but model_options); the step as a rule dict (``gaitlab.steps.step_rule`` reads it)."""
        step = self.step if isinstance(self.step, str) else self.step.model_dump()
        return {"step": step, **self.model_dump(include=set(GaitOptimizer.SETTINGS) - {"model_options"})}
