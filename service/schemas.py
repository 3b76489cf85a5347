"""Request bodies (pydantic); responses are the stored JSON resources."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from gaitlab.defaults import DEFAULTS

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
    noise_correlation_cycles: float = Field(0.0, ge=0, le=10, description="correlation time of the "
                                                                          "exploration noise's drive, cycles")


class SimulationRequest(Strict):
    links: int = Field(3, ge=2, le=33, description="number of swimmer links (shape dimension links-1)")
    gait: GaitSpec = Field("serpenoid:1,1", description="pair:I,J | circle:A | serpenoid:A,WAVES, or "
                                                         "{parameterization, params}")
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
    refits: int | None = Field(None, ge=10, le=1000, description="model refits for the gradient's significance "
                                                                "(the dominant cost of an analysis)")
    margin: float | None = Field(None, gt=0, lt=1, description="relative efficiency gain worth a change: "
                                                               "near-optimal below it, not-optimal above (0.02)")


class AnalysisRequest(Strict):
    dataset_id: str = Field(max_length=64)
    cost: str | MatrixCostSpec = Field("measured", description="measured | identity | diagonal:w1,..,wd | "
                                                             "swimmer[:RATIO] | {kind: matrix, matrix: [[..]]}")
    direction: Direction = "x"
    options: AnalysisOptions = Field(default_factory=lambda: AnalysisOptions())


class OptimizationRequest(Strict):
    links: int = Field(3, ge=2, le=33)
    start: GaitSpec = Field("pair:0,1", description="initial gait: pair:I,J | circle:A | serpenoid:A,WAVES | "
                                                    "{parameterization, params}")
    parameterization: ParameterizationSpec | None = None
    step: str = Field(DEFAULTS.step, max_length=40, description="step rule of gaitlab.steps: paper | trust")
    cost: str | None = Field(None, max_length=200, description="cost hypothesis: measured | identity | "
                             "diagonal:w1,..,wd | swimmer[:RATIO]; default (gaitlab.defaults) "
                             f"{DEFAULTS.cost!r} for an ask/tell session, {DEFAULTS.simulated_cost!r} with simulate")
    direction: Direction = "x"
    simulate: bool = Field(False, description="run the whole loop on the built-in simulator as a job")
    iterations: int = Field(10, ge=1, le=500, description="simulate: trials to run")
    cycles: int = Field(30, ge=1, le=1000, description="simulate: cycles per trial")
    noise_scale: float = Field(1.0, ge=0, le=100)
    seed: int = Field(0, ge=0, le=2**63 - 1)
