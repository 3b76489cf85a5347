"""Response models (pydantic, one ``*Public`` model per endpoint): what every JSON endpoint answers, as
/openapi.json publishes it.

The models of the library's typed results (``gaitlab.score.ScoreReport``, ``gaitlab.optimize.TrialReport``,
``gaitlab.studies.simulated.SimulatedOptimization``) are built from their dataclasses by ``from_fields``: one
member per dataclass field, in its order, typed by the field's annotation unless a tighter JSON type is named,
so a field added to a result appears here without an edit, and a renamed or removed field that is named here
fails at import. Numbers are ``Number``: a JSON number, or null where the library's value was not finite (the
workers answer NaN and inf as null, service.tasks).

Answers are validated against these models (``response_model``), so the schema holds for every answer. A
result dataclass's fields are typed but not required: results are stored, and one stored before a field was
added lacks it, so it is answered as stored rather than refused with a 500 (a member added to a hand-written
model below needs a default for the same reason). Every model lets members it does not declare through (a
newer library's key is answered, not dropped); tests/test_service_openapi.py fails on any member a real
answer has and its schema does not declare, and on any result dataclass field a fresh answer lacks. Routes
answer with ``response_model_exclude_unset``: a member a resource does not have (a queued analysis's
``result``) stays absent rather than null.
"""

from __future__ import annotations

import dataclasses
import functools
import operator
import types
import typing
from collections.abc import Callable, Mapping
from typing import Annotated, Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, WithJsonSchema, create_model

from gaitlab.optimize import GaitOptimizer, TrialReport
from gaitlab.score import VERDICT_KINDS, DirectionalScore, ScoreReport
from gaitlab.studies.simulated import SimulatedOptimization

from .schemas import AnalysisOptions, Direction, MatrixCostSpec, OptimizationRequest, SimulationRequest

Number = Annotated[
    int | float | None,
    WithJsonSchema({"type": ["number", "null"]}),
]
"""A JSON number as the library computed it (an int stays an int), or null where it was not finite."""
Numbers = list[Number]
Timestamp = Annotated[float, Field(description="seconds since the Unix epoch (UTC)")]
JobStatus = Literal["queued", "running", "done", "failed"]
VerdictKind = Literal[VERDICT_KINDS]  # type: ignore[valid-type]


class Public(BaseModel):
    """A response object: members it does not declare are answered as they are (see the module docstring)."""

    model_config = ConfigDict(extra="allow")


M = TypeVar("M", bound=BaseModel)


def _wire(annotation: Any) -> Any:
    """The JSON type of a dataclass field's annotation: numbers may be null, bare containers hold any JSON."""
    if annotation is float:
        return Number
    if annotation is list:
        return list[Any]
    if annotation is dict:
        return dict[str, Any]
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        members = [_wire(a) for a in args if a is not type(None)]
        wired = functools.reduce(operator.or_, members)
        return wired | None if type(None) in args and wired is not Number else wired
    if origin is list and args:
        return types.GenericAlias(list, (_wire(args[0]),))
    return annotation


def _source_fields(source: type) -> dict[str, tuple[Any, Any]]:
    """(annotation, default) of each field of a result dataclass (not required: see the module docstring) or
    of a request model (its FieldInfo, so defaults, bounds and descriptions carry over)."""
    if dataclasses.is_dataclass(source):
        hints = typing.get_type_hints(source)
        return {f.name: (_wire(hints[f.name]), None) for f in dataclasses.fields(source)}
    assert issubclass(source, BaseModel)
    return {name: (info.annotation, info) for name, info in source.model_fields.items()}


def from_fields(
    source: type,
    types_: Mapping[str, Any] | None = None,
    spread: Mapping[str, Mapping[str, Any]] | None = None,
    exclude: tuple[str, ...] = (),
) -> Callable[[type[M]], type[M]]:
    """Decorate a ``Public`` class with one member per field of ``source`` (a result dataclass, or a request
    model whose fields a response echoes), in the source's order and before the class's own members.
    ``types_`` names a tighter JSON type for some fields; ``spread`` the members a field's ``to_dict`` spreads
    into its parent in its place (TrialReport's ``rule``), each a type (required) or a (type, default) pair;
    ``exclude`` the fields a response leaves out. Naming a field the source does not have raises (so a rename
    in the library fails at import)."""
    types_, spread = dict(types_ or {}), dict(spread or {})

    def decorate(cls: type[M]) -> type[M]:
        found = _source_fields(source)
        unknown = (set(types_) | set(spread) | set(exclude)) - set(found)
        if unknown:
            raise TypeError(f"{cls.__name__}: {source.__name__} has no field(s) {sorted(unknown)}")
        members: dict[str, Any] = {}
        for name, (annotation, default) in found.items():
            if name in exclude:
                continue
            if name in spread:
                members.update({k: v if isinstance(v, tuple) else (v, ...) for k, v in spread[name].items()})
                continue
            members[name] = (types_.get(name, annotation), default)
        own = {name: (info.annotation, info) for name, info in cls.model_fields.items()}
        return create_model(  # type: ignore[call-overload]
            cls.__name__, __base__=cls.__base__, __doc__=cls.__doc__, __module__=cls.__module__, **members, **own
        )

    return decorate


# ------------------------------------------------------------------------------------------ shared parts
class ParameterizationPublic(Public):
    """A gait family (``Parameterization.to_dict()``)."""

    kind: Literal["ellipse_bumps", "fourier"]
    dim: int
    order: int


class GaitPublic(Public):
    """A gait (``gaitlab.gaits.Gait.to_dict()``): its family and parameters."""

    parameterization: ParameterizationPublic
    params: Numbers


class ComponentsPublic(Public):
    """One figure per body-velocity component."""

    x: Number
    y: Number
    theta: Number


class PowerExponentPublic(Public):
    """The measured cost's power degree k (``gaitlab.exponent.PowerExponent.to_dict()``, or the given k)."""

    value: Number
    interval: Numbers | None = None
    level: Number = None
    fitted: bool
    method: str | None = None
    samples: int | None = None


class LagPublic(Public):
    """The body lag a fit used (``gaitlab.lag.LagEstimate.to_dict()``): tau in cycles, its estimate, standard
    error and 95 % interval, and how it was chosen."""

    cycles: Number
    estimate: Number
    std_error: Number
    interval_95: Numbers | None
    rule: str


class CostPublic(Public):
    """A cost model (``gaitlab.metric.CostModel.to_dict()``): its kind and dimension, plus the kind's own
    members (matrix, weights, links and drag_ratio, or the measured metric's fit)."""

    kind: str
    dim: int
    matrix: list[Numbers] | None = None
    weights: Numbers | None = None
    links: int | None = None
    drag_ratio: Number = None
    phase_bins: int | None = None
    smoothing_order: int | None = None
    regression: str | None = None
    degree: int | None = None
    curved_axes: int | None = None
    unknowns: int | None = None
    heldout_r2: Number = None
    ridge: Number = None
    min_eigenvalue: Number = None
    signal_to_noise: dict[str, Number] | None = None
    power_exponent: PowerExponentPublic | None = None
    projection: dict[str, Number] | None = Field(None, description="PSD projection of the fitted metric")
    cost: str | None = Field(None, description="what the measured cost integrates")


class JobErrorPublic(Public):
    """Why a job failed (a problem's members; an input error adds ``problems`` and ``columns``)."""

    status: int
    title: str | None = None
    detail: str
    problems: list[dict[str, Any]] | None = Field(None, description="the table validator's findings")
    columns: list[str] | None = None
    cause: str | None = Field(None, description="the library's words for a degenerate table")
    limits: dict[str, int] | None = None


class PagePublic(Public):
    """One page of a listing: ``next`` is the following page's URL (null on the last), ``cursor`` its token."""

    next: str | None
    cursor: str | None


# ------------------------------------------------------------------------------------------ datasets
class FooterPublic(Public):
    """What an upload's Parquet footer declared (checked against the limits before decoding)."""

    rows: int
    columns: int
    uncompressed_bytes: int
    decoded_bytes: int


@from_fields(SimulationRequest, types_={"gait": str | GaitPublic}, exclude=("name",))
class SimulationParamsPublic(Public):
    """The simulation a dataset came from (the request's settings)."""


class DatasetPublic(Public):
    """A stored trajectory table: ``gaitlab.table.describe`` of it, its columns and gaitlab metadata, and how
    it came (``footer`` of an upload, ``simulation`` of a simulated one)."""

    id: str
    name: str
    created: Timestamp
    size: int = Field(description="bytes of the stored Parquet file")
    sha256: str
    rows: int
    trials: int
    dim: int = Field(description="shape dimension d")
    shape_columns: list[str]
    has_pose: bool
    has_power: bool
    has_shape_velocities: bool
    has_body_velocities: bool
    has_true_phase: bool
    duration: Number
    sample_rate: Number
    regular_sampling: bool
    warnings: list[str]
    columns: list[str]
    metadata: dict[str, Any] = Field(description="the table's own gaitlab metadata (source, units, ...), free-form")
    footer: FooterPublic | None = None
    simulation: SimulationParamsPublic | None = None


class DatasetsPublic(PagePublic):
    items: list[DatasetPublic]


# ------------------------------------------------------------------------------------------ analyses
class CostCheckPublic(Public):
    """Measured cost: the fitted metric's cost of the recorded cycles over the recorded one."""

    predicted_over_recorded: Number
    ci: Numbers
    tolerance: Number
    consistent: bool


class ComponentErrorPublic(Public):
    r2_heldout: Number
    rms_heldout: Number
    rms_insample: Number
    spread: Number
    unit: str


class ModelErrorPublic(Public):
    """The connection's error in physical units per cycle (``gaitlab.score.model_error``)."""

    period: Number
    notes: list[str]
    x: ComponentErrorPublic
    y: ComponentErrorPublic
    theta: ComponentErrorPublic


@from_fields(
    DirectionalScore,
    types_={
        "names": list[str],
        "vectors": list[Numbers],
        "represented": Numbers,
        "gradient": Numbers,
        "headroom_ci": Numbers,
        "verdict_kind": VerdictKind,
    },
)
class DirectionalScorePublic(Public):
    """``gaitlab.score.DirectionalScore.to_dict()``: the score along named directions of gait space."""


@from_fields(
    ScoreReport,
    types_={
        "direction": Direction,
        "cost": CostPublic | str,
        "efficiency_ci": Numbers,
        "efficiency_measured_power_ci": Numbers | None,
        "model_efficiency_ci": Numbers,
        "cost_check": CostCheckPublic | None,
        "model_error": ModelErrorPublic,
        "parameterization": ParameterizationPublic,
        "params": Numbers,
        "gradient": Numbers,
        "gradient_bootstrap_std": Numbers,
        "phi": Numbers,
        "field": list[Numbers],
        "headroom_ci": Numbers,
        "verdict_kind": VerdictKind,
        "next_params": Numbers | None,
        "directions": DirectionalScorePublic | None,
        "body_lag": LagPublic | None,
        "warnings": list[str],
    },
)
class ScoreReportPublic(Public):
    """``gaitlab.score.ScoreReport.to_dict()``: the score of a recorded gait under a cost."""


class PhaseQualityPublic(Public):
    """The phase estimate's quality (``gaitlab.phase.Phaser.quality_``) and the model's phase rate."""

    phase_rate: Number
    cycles_per_trial: Numbers
    mean_phase_rate: Number
    phase_rate_units: str
    phase_rate_cv: Number
    reversal_fraction: Number
    negative_rate_fraction: Number
    pause_fraction: Number
    correction_orders: list[int]
    channel_weights: Numbers
    rotation_r2: Number
    warnings: list[str]


class CyclePublic(Public):
    """The fitted limit cycle theta(phi) sampled at ``phi``."""

    order: int
    phi: Numbers
    shape: list[Numbers]


class ConnectionFitPublic(Public):
    phase_bins: int
    window: Number
    smoothing_order: int
    ridge: Number
    samples_per_bin_min: int
    max_conditioning: Number
    residual_rms: ComponentsPublic


class MetricFitPublic(Public):
    """The measured metric's fit: a per-phase regression's bins, window and smoothing, or a regression in shape
    coordinates' (``gaitlab.metric.ShapeMetricRegression.summary()``, the default) degree and unknowns."""

    regression: str | None = None
    degree: int | None = None
    curved_axes: int | None = None
    unknowns: int | None = None
    heldout_r2: Number = None
    phase_bins: int | None = None
    window: Number = None
    smoothing_order: int | None = None
    ridge: Number
    min_eigenvalue: Number
    max_conditioning: Number = None
    signal_to_noise: dict[str, Number] = Field(description="estimate over standard error of M and dM")


class R2Public(Public):
    data_driven: ComponentsPublic
    template: ComponentsPublic


class NoiseLevelPublic(Public):
    """Tracking noise per shape coordinate (``gaitlab.tracking_noise.NoiseLevel.to_dict()``): sigma, its 95 %
    interval [low, high], the z of its mean variance over the floor, whether the data show it."""

    sigma: Numbers
    interval_95: list[Numbers]
    z: Number
    detected: bool


class TrackingNoisePublic(Public):
    """The tracking noise estimated from the recording, and the one the fit corrected for (null: none)."""

    estimate: NoiseLevelPublic | None
    corrected_for: Numbers | None


class ModelQualityPublic(Public):
    """The local model's fit figures (``gaitlab.model.LocalModel.quality_``)."""

    cycles: Number
    cycle_order: int
    connection: ConnectionFitPublic
    r2_insample: R2Public
    r2_heldout: R2Public
    heldout_scheme: str
    tracking_noise: TrackingNoisePublic | None = None  # added after the first results were stored
    metric_r2_insample: Number
    metric_r2_heldout: Number
    metric: MetricFitPublic | None
    cost: CostPublic
    body_lag: LagPublic | None = None  # added after the first results were stored
    negative_work: str
    warnings: list[str]


class AnalysisResultPublic(ScoreReportPublic):
    """A finished analysis: the score report plus the fitted model's phase, cycle and fit figures."""

    phase: PhaseQualityPublic
    cycle: CyclePublic
    model_fit: ModelQualityPublic


class AnalysisLinksPublic(Public):
    self: str
    recording: str | None = Field(None, description="the analysis as an .rrd, once done")


class AnalysisPublic(Public):
    """An analysis job: its request, state and, when done, its result (failed: its error)."""

    id: str
    status: JobStatus
    dataset_id: str
    cost: str | MatrixCostSpec
    direction: Direction
    options: AnalysisOptions
    created: Timestamp
    started: Timestamp | None
    finished: Timestamp | None
    attempts: int
    notes: list[str] = Field(description="what happened to the job (requeued after a worker died, ...)")
    links: AnalysisLinksPublic
    result: AnalysisResultPublic | None = None
    error: JobErrorPublic | None = None


class AnalysesPublic(PagePublic):
    items: list[AnalysisPublic]


# ------------------------------------------------------------------------------------------ optimizations
class BestGaitPublic(Public):
    """The best gait measured so far (``gaitlab.loop.BestGait.to_dict()``)."""

    params: Numbers
    measured_efficiency: Number
    measured_se: Number
    lower_bound: Number
    trials: list[int]


STEP_REPORT = {
    "trust": (str | None, Field(None, description="trust rule: first, worse, short, confirmed or kept")),
    "radius": Number,
    "direction": (str | None, Field(None, description="trust rule: the step taken: none, gradient or ascent")),
}
"""The members a step rule's report spreads into a TrialReport (gaitlab.steps: ``radius``; the trust rule adds
its verdict ``trust`` and the ``direction`` it took)."""


TRIAL_REPORT_TYPES = {
    "params": Numbers,
    "power_exponent": PowerExponentPublic | None,
    "proposal": Numbers,
    "best": BestGaitPublic,
    "body_lag": LagPublic | None,
}


@from_fields(TrialReport, types_=TRIAL_REPORT_TYPES, spread={"rule": STEP_REPORT})
class TrialReportPublic(Public):
    """``gaitlab.optimize.TrialReport.to_dict()``: what one trial taught the optimizer, and its step."""


@from_fields(
    TrialReport,
    types_=TRIAL_REPORT_TYPES,
    spread={
        "iteration": {"iteration": int, "dataset_id": (str | None, Field(None, description="ask/tell: the trial"))},
        "rule": STEP_REPORT,
    },
)
class HistoryEntryPublic(Public):
    """One trial of a session: the dataset it was posted as (ask/tell), its report, and the simulator's truth
    for the commanded gait (simulated runs)."""

    true_efficiency: Number = None
    cost: Number = Field(None, description="simulated: the noise-free cost of the commanded cycle")
    displacement: Numbers | None = None
    cot: Number = Field(None, description="simulated: cost of transport")


class FinalGaitPublic(BestGaitPublic):
    true_efficiency: Number
    cot: Number
    rule: str


class TrueGaitPublic(Public):
    params: Numbers
    true_efficiency: Number
    cot: Number


class OptimumPublic(Public):
    params: Numbers
    efficiency: Number
    cot: Number


class SimulatedSettingsPublic(Public):
    """The settings a simulated run was made with."""

    links: int
    start: str
    iterations: int
    cycles: int
    seed: int
    noise_scale: Number
    step: str
    cost: str
    samples: int
    departures: dict[str, Number]
    negative_work: str | Number


@from_fields(
    SimulatedOptimization,
    types_={
        "parameterization": ParameterizationPublic,
        "settings": SimulatedSettingsPublic,
        "history": list[HistoryEntryPublic],
        "final": FinalGaitPublic | None,
        "proposal": TrueGaitPublic,
        "best_measured": dict[str, Number],
        "optimum": OptimumPublic | None,
    },
)
class SimulatedOptimizationPublic(Public):
    """``gaitlab.studies.simulated.SimulatedOptimization.to_dict()``: a finished simulated run."""


_OPTIMIZER_SETTINGS = {"step", *GaitOptimizer.SETTINGS} - {"model_options"}
"""The members of ``OptimizationRequest.optimizer_settings()``: the step rule and GaitOptimizer's settings but
model_options."""


@from_fields(OptimizationRequest, exclude=tuple(set(OptimizationRequest.model_fields) - _OPTIMIZER_SETTINGS))
class OptimizerSettingsPublic(Public):
    """The GaitOptimizer settings of a session (the request's, with the library's defaults filled in)."""


@from_fields(
    OptimizationRequest,
    types_={
        "start": str | GaitPublic,
        "cost": str,
    },
)
class OptimizationConfigPublic(Public):
    """A session's request with its defaults, the cost it runs under and its optimizer settings."""

    settings: OptimizerSettingsPublic


class OptimizationLinksPublic(Public):
    self: str
    next: str | None = Field(None, description="ask/tell: the gait to command next")
    trials: str | None = Field(None, description="ask/tell: where to post a trial")
    recording: str | None = None


class OptimizationPublic(Public):
    """An optimization session: ask/tell (status open) or a simulated run (a job's status and, done, its
    result)."""

    id: str
    mode: Literal["ask_tell", "simulated"]
    config: OptimizationConfigPublic
    created: Timestamp
    updated: Timestamp
    iterations: int
    history: list[HistoryEntryPublic]
    links: OptimizationLinksPublic
    status: Literal["open", "queued", "running", "done", "failed"]
    attempts: int | None = None
    notes: list[str] | None = None
    result: SimulatedOptimizationPublic | None = None
    error: JobErrorPublic | None = None


class OptimizationsPublic(PagePublic):
    items: list[OptimizationPublic]


class GaitExplorationPublic(Public):
    amplitude: Number
    correlation_cycles: Number
    seed: int


class CommandPublic(GaitPublic):
    """The gait to command: its parameters (``Gait.to_dict()``, with the designed exploration if any) and one
    cycle sampled at ``phase``."""

    exploration: GaitExplorationPublic | None = None
    phase: Numbers
    shapes: list[Numbers]


class NextGaitPublic(CommandPublic):
    """The gait to command at trial ``iteration``."""

    iteration: int


class TrialPublic(Public):
    """A reported trial: the dataset it was stored as, the optimizer's report and the next gait."""

    iteration: int
    dataset_id: str
    report: TrialReportPublic
    next: CommandPublic


# ------------------------------------------------------------------------------------------ health
class HealthPublic(Public):
    status: Literal["ok"]


class ReadinessPublic(Public):
    status: Literal["ready"]
    workers: Literal["starting", "started"]
