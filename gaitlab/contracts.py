"""Written contracts of the pipeline's interchangeable parts (``typing.Protocol``; docs/ARCHITECTURE.md).

Each names what the code that consumes a part reads, and nothing else, so a stand-in (a bootstrap refit, a
user's own parameterization or robot model) that provides it works wherever the original does. The protocols
are runtime-checkable: ``isinstance`` tells the parts apart (it checks that the members exist, not their
signatures). Step rules have theirs next to the rules (gaitlab.steps.StepRule); cost hypotheses share a base
class (gaitlab.metric.CostModel).
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

from numpy.typing import ArrayLike, NDArray


@runtime_checkable
class GaitFamily(Protocol):
    """What an efficiency evaluation or ascent reads of a gait family: parameters p (..., n_params) and phases
    phi (K,) -> shapes (..., K, dim), and their ``jacobian`` d r / d p (..., K, dim, n_params). A family
    restricted to a subspace of another's parameters (gaitlab.score.Subspace) provides this much."""

    @property
    def dim(self) -> int: ...

    @property
    def n_params(self) -> int: ...

    def shapes(self, p: ArrayLike, phi: ArrayLike) -> NDArray: ...

    def jacobian(self, p: ArrayLike, phi: ArrayLike) -> NDArray: ...


@runtime_checkable
class Parameterization(GaitFamily, Protocol):
    """A gait family (gaitlab.gaits) that can also be differentiated along the cycle and saved:
    ``velocities`` is d r / d phi; ``to_dict`` describes the family (``{"kind", "dim", "order"}``) so a
    gait can be saved and resumed.
    """

    def velocities(self, p: ArrayLike, phi: ArrayLike) -> NDArray: ...

    def to_dict(self) -> dict: ...


@runtime_checkable
class TrueModel(Protocol):
    """A known model of the body (gaitlab.swimmer.Swimmer): local connection A(r) (..., 3, d) and metric M(r)
    (..., d, d) at shapes r (..., d), with their shape derivatives (last axis: d / d r_j)."""

    @property
    def dim(self) -> int: ...

    def connection(self, r: NDArray) -> NDArray: ...

    def connection_derivative(self, r: NDArray) -> NDArray: ...

    def metric(self, r: NDArray) -> NDArray: ...

    def metric_derivative(self, r: NDArray) -> NDArray: ...


@runtime_checkable
class FittedCycle(Protocol):
    """A fitted limit cycle theta(phi) (gaitlab.cycle.LimitCycle after fit): shapes and d theta / d phi."""

    def shape(self, phi: ArrayLike) -> NDArray: ...

    def derivative(self, phi: ArrayLike) -> NDArray: ...


@runtime_checkable
class CostMetric(Protocol):
    """A cost hypothesis' metric M(r, phi) (..., d, d) and, in one pass, its shape derivative
    (gaitlab.metric.CostModel)."""

    def metric(self, r: NDArray, phi: NDArray | None = None) -> NDArray: ...

    def metric_and_derivative(self, r: NDArray, phi: NDArray | None = None) -> tuple[NDArray, NDArray]: ...


@runtime_checkable
class FittedLocalModel(Protocol):
    """What the efficiency reads of a fitted local model (gaitlab.model.LocalModel after fit, or a bootstrap
    refit of it): the cycle, the cost, the mean phase rate and the connection's Taylor coefficients
    ``coefficients(phi)`` -> (C, B, A, dA) at model phases (eq. 12)."""

    @property
    def cycle_(self) -> FittedCycle: ...

    @property
    def cost_(self) -> CostMetric: ...

    @property
    def phase_rate_(self) -> float: ...

    def coefficients(self, phi: NDArray) -> Any: ...


class SegmentMotion(Protocol):
    """What every motion field gives along a sampled cycle: ``steps`` gives the segments' body motion xi_k
    (K, 3) and, with ``derivatives``, d xi / d r_mid (K, 3, d) and d xi / d dr (K, 3, d); ``offset`` is the
    model phase minus the gait phase (0 for a true model)."""

    @property
    def dim(self) -> int: ...

    @property
    def offset(self) -> float: ...

    def steps(
        self, r_mid: NDArray, dr: NDArray, phi_mid: NDArray, dphi: NDArray, derivatives: bool = True
    ) -> tuple[NDArray, NDArray | None, NDArray | None]: ...


@runtime_checkable
class MetricField(SegmentMotion, Protocol):
    """A motion field whose cost is a metric (gaitlab.efficiency.SwimmerField, ModelField): ``metric`` gives M
    (K, d, d) and dM (K, d, d, d) at the segments' midpoints. Its segments are independent unless it also has
    CycleCostField's ``mix`` and ``mix_adjoint`` (a fitted model of a lagging body, gaitlab.lag)."""

    def metric(self, r_mid: NDArray, phi_mid: NDArray, derivatives: bool = True) -> tuple[NDArray, NDArray | None]: ...


@runtime_checkable
class CycleCostField(SegmentMotion, Protocol):
    """A motion field whose segments depend on each other (gaitlab.efficiency.BodyField: a body whose velocity
    lags its shape, or whose cost is not a metric), or whose cost comes whole from an expansion about a fitted
    cycle (ModelField, ReplicateFields: ``mix`` the identity): the steps are mixed along the cycle by the linear ``mix``
    (K, 3) -> (K, 3) (``mix_adjoint`` its adjoint, for the gradient), and ``cycle_cost`` gives the whole
    cycle's cost (...) and, with ``derivatives``, d cost / d r_mid and d cost / d dr (..., K, d)."""

    def mix(self, xi: NDArray) -> NDArray: ...

    def mix_adjoint(self, weights: NDArray) -> NDArray: ...

    def cycle_cost(
        self, r_mid: NDArray, dr: NDArray, phi_mid: NDArray, dphi: NDArray, derivatives: bool = True
    ) -> tuple[NDArray, NDArray | None, NDArray | None]: ...


MotionField = MetricField | CycleCostField  # what the efficiency and its gradient are evaluated on
