"""Step rules of the gait optimizer (paper sec. 7.2, eq. 22): how far to move along the efficiency gradient.

Both rules measure a step by the Mahalanobis distance Z of eq. 22 between the current and the proposed
cycle under the fitted model's per-phase noise covariance C(phi). A rule is an object with its own
settings (``PaperStep``, ``TrustRegionStep``, both satisfying ``StepRule``); ``step_rule`` resolves the
shorthands "paper" and "trust" (and a rule's ``to_dict``) to one.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import ClassVar, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import optimize as sp_optimize

from gaitlab.constants import NOISE_FREE_SAMPLES, STEP_THRESHOLD, STEP_TOLERANCE, TWO_PI
from gaitlab.contracts import GaitFamily, MotionField, Parameterization
from gaitlab.defaults import DEFAULTS
from gaitlab.efficiency import (
    GaitEvaluation,
    MeasuredCycles,
    cycle_efficiency,
    cycle_gradient,
    cycle_phases,
    efficiency,
)
from gaitlab.errors import InputError, NoMotionError

#: C(phi) of eq. 22: a callable phi (K,) -> (K, d, d) in model phase, or the matrices (K, d, d) themselves.
Covariance = Callable[[NDArray], NDArray] | ArrayLike


def _covariance_inverse(covariance: Covariance, phi: NDArray, offset: float = 0.0) -> NDArray:
    C = np.asarray(covariance(phi + offset) if callable(covariance) else covariance, dtype=float)
    if C.ndim != 3 or C.shape[0] != phi.size or C.shape[1] != C.shape[2]:
        raise InputError(f"covariance must give (K, d, d) = ({phi.size}, d, d) matrices; got shape {C.shape}")
    return np.linalg.inv(C)


def mahalanobis_distance(
    parameterization: Parameterization,
    p0: ArrayLike,
    p: ArrayLike,
    covariance: Covariance,
    samples: int = NOISE_FREE_SAMPLES,
    phase_offset: float = 0.0,
) -> NDArray:
    """Z = (1 / 2 pi) integral (theta_p - theta_p0)^T C^-1 (theta_p - theta_p0) dphi (eq. 22).

    ``covariance`` is a callable phi -> C(phi) (K, d, d) in model phase (e.g. ``LocalModel.covariance``,
    evaluated at gait phase + ``phase_offset``) or an array (K, d, d) at phi_k = 2 pi k / K.
    ``p`` may have leading batch axes; returns Z of shape ``p.shape[:-1]``.
    """
    phi = np.linspace(0.0, TWO_PI, samples, endpoint=False)
    c_inv = _covariance_inverse(covariance, phi, phase_offset)
    return _mahalanobis(parameterization, np.asarray(p0, float), np.asarray(p, float), c_inv, phi)


def _mahalanobis(parameterization: Parameterization, p0: NDArray, p: NDArray, c_inv: NDArray, phi: NDArray) -> NDArray:
    diff = parameterization.shapes(p, phi) - parameterization.shapes(p0, phi)
    return np.einsum("...ki,kij,...kj->...", diff, c_inv, diff) / phi.size


def _step_to_threshold(
    z_of: Callable[[float], float], threshold: float, tolerance: float, max_iter: int = 100
) -> tuple[float, float]:
    """Bisection for alpha with |Z(alpha) / threshold - 1| <= tolerance (Z presumed increasing, sec. 7.2)."""
    z1 = z_of(1.0)
    if not np.isfinite(z1) or z1 <= 0:
        raise InputError("the step direction does not change the gait (Z = 0): no step size can be chosen")
    hi = float(np.sqrt(threshold / z1))  # exact when the gait is linear in the parameters
    z_hi = z_of(hi)
    lo = 0.0
    while z_hi < threshold:
        lo, hi = hi, 2.0 * hi
        z_hi = z_of(hi)
    if abs(z_hi / threshold - 1.0) <= tolerance:
        return hi, z_hi
    for _ in range(max_iter):
        mid = 0.5 * (lo + hi)
        z_mid = z_of(mid)
        if abs(z_mid / threshold - 1.0) <= tolerance:
            return mid, z_mid
        if z_mid < threshold:
            lo = mid
        else:
            hi = mid
    return mid, z_mid


def paper_step(
    parameterization: Parameterization,
    p0: ArrayLike,
    gradient: ArrayLike,
    covariance: Covariance,
    threshold: float = STEP_THRESHOLD,
    tolerance: float = STEP_TOLERANCE,
    samples: int = NOISE_FREE_SAMPLES,
    phase_offset: float = 0.0,
) -> tuple[NDArray, float, float]:
    """The paper's step (sec. 7.2): p_alpha = p0 + alpha grad with Z(alpha) = threshold within tolerance
    (bisection). Returns (p_alpha, alpha, Z(alpha))."""
    p0 = np.asarray(p0, dtype=float)
    gradient = np.asarray(gradient, dtype=float)
    phi = np.linspace(0.0, TWO_PI, samples, endpoint=False)
    c_inv = _covariance_inverse(covariance, phi, phase_offset)
    alpha, z = _step_to_threshold(
        lambda a: float(_mahalanobis(parameterization, p0, p0 + a * gradient, c_inv, phi)), threshold, tolerance
    )
    return p0 + alpha * gradient, alpha, z


def trust_region_ascent(
    field: MotionField,
    parameterization: GaitFamily,
    p0: NDArray,
    c_inv: NDArray,
    phi_z: NDArray,
    radius: float,
    start: NDArray,
    direction: str = "x",
    samples: int = NOISE_FREE_SAMPLES,
    maxiter: int = 20,
) -> NDArray:
    """Maximize a field's efficiency over p inside Z(p0, p) <= radius (eq. 22): L-BFGS-B on the exact
    gradient with a quadratic penalty on Z beyond the radius, then pulled back onto the boundary along
    the segment from p0 if it still lies outside."""
    phi = cycle_phases(samples)
    if phi_z.size != samples or not np.allclose(phi_z, phi[:-1]):
        raise InputError("trust_region_ascent: c_inv must be given at the efficiency's phases 2 pi k / samples")
    base = parameterization.shapes(p0, phi_z)
    scale = max(abs(float(cycle_efficiency(field, parameterization.shapes(start, phi), phi, direction)[0])), 1e-3)

    def z_and_grad(shapes: NDArray, jac: NDArray) -> tuple[float, NDArray]:
        diff = shapes[:-1] - base
        w = np.einsum("kij,kj->ki", c_inv, diff)
        return float(np.sum(diff * w) / phi_z.size), 2.0 * np.einsum("kdn,kd->n", jac[:-1], w) / phi_z.size

    def z_only(p: NDArray) -> float:
        diff = parameterization.shapes(p, phi_z) - base
        return float(np.einsum("ki,kij,kj->", diff, c_inv, diff) / phi_z.size)

    def objective(p: NDArray) -> tuple[float, NDArray]:
        shapes = parameterization.shapes(p, phi)
        jac = parameterization.jacobian(p, phi)
        try:
            gamma, _, _, grad = cycle_gradient(field, shapes, phi, direction)
        except NoMotionError:
            return 1e3, np.zeros_like(p)
        g = np.einsum("kd,kdn->n", grad, jac)
        z, dz = z_and_grad(shapes, jac)
        excess = max(0.0, z / radius - 1.0)
        return -gamma / scale + 1e3 * excess**2, -g / scale + 2e3 * excess * dz / radius

    res = sp_optimize.minimize(objective, start, jac=True, method="L-BFGS-B", options={"maxiter": maxiter})
    p = res.x
    if z_only(p) > radius:
        t, _ = _step_to_threshold(lambda a: z_only(p0 + a * (p - p0)), radius, 0.01)
        p = p0 + min(t, 1.0) * (p - p0)
    return p


# ------------------------------------------------------------------------------------------ step rules
@dataclass(frozen=True)
class StepContext:
    """What a step rule sees after one trial: the gait ``params`` of ``parameterization``, the fitted model's
    motion ``field`` (phase-aligned, so its ``offset`` maps gait phase to model phase) and ``covariance``
    (callable of model phase), the model's ``evaluation`` at ``params``, the trial's ``measured`` cycles, the
    previous trial's report ``last`` (None at the first) and the current trust ``radius``."""

    parameterization: Parameterization
    params: NDArray
    field: MotionField
    covariance: Callable[[NDArray], NDArray]
    evaluation: GaitEvaluation
    measured: MeasuredCycles
    direction: str
    samples: int
    last: dict | None
    radius: float


@dataclass(frozen=True)
class Step:
    """A rule's proposal: the next ``params``, the step ``alpha`` along the gradient (length ratio), its
    ``z`` (eq. 22), the ``radius`` to carry to the next trial and the rule's own ``report`` entries."""

    params: NDArray
    alpha: float
    z: float
    radius: float
    report: dict = field(default_factory=dict)


@runtime_checkable
class StepRule(Protocol):
    """A step rule: ``name`` (its shorthand), ``threshold`` (the Z of a first step, and the initial radius),
    ``propose(context) -> Step`` and ``to_dict()`` (its settings, with "rule": name)."""

    name: ClassVar[str]
    threshold: float

    def propose(self, context: StepContext) -> Step: ...

    def to_dict(self) -> dict: ...


def _check_threshold(threshold: float, tolerance: float) -> None:
    if not threshold > 0 or not 0 < tolerance < 1:
        raise InputError(f"threshold must be > 0 and tolerance in (0, 1); got {threshold}, {tolerance}")


@dataclass(frozen=True)
class PaperStep:
    """The paper's rule (sec. 7.2): along the gradient to Z(alpha) = ``threshold`` (eq. 22) within the
    relative ``tolerance``."""

    name: ClassVar[str] = "paper"
    threshold: float = DEFAULTS.threshold
    tolerance: float = DEFAULTS.tolerance

    def __post_init__(self) -> None:
        _check_threshold(self.threshold, self.tolerance)

    def propose(self, context: StepContext) -> Step:
        p_next, alpha, z = paper_step(
            context.parameterization,
            context.params,
            context.evaluation.gradient,
            context.covariance,
            self.threshold,
            self.tolerance,
            context.samples,
            context.field.offset,
        )
        return Step(p_next, float(alpha), float(z), self.threshold, {"radius": self.threshold})

    def to_dict(self) -> dict:
        return {"rule": self.name, **asdict(self)}


@dataclass(frozen=True)
class TrustRegionStep:
    """A trust region in the metric of eq. 22. Candidates p + alpha grad with Z up to the radius
    (``line_search_points`` halvings) are ranked by the model's predicted efficiency, then the best is refined
    by ``inner_iterations`` of L-BFGS-B on the model's exact gradient inside Z <= radius. The radius starts at
    ``threshold`` and follows the next trial's measured efficiency: x 1/4 when it fell (beyond twice its
    standard error), x 1/2 when it gained less than a quarter of the predicted gain, x 2 when it gained at
    least three quarters and the step used at least half the radius (within ``radius_bounds``)."""

    name: ClassVar[str] = "trust"
    threshold: float = DEFAULTS.threshold
    tolerance: float = DEFAULTS.tolerance
    radius_bounds: tuple[float, float] = DEFAULTS.radius_bounds
    line_search_points: int = DEFAULTS.line_search_points
    inner_iterations: int = DEFAULTS.inner_iterations

    def __post_init__(self) -> None:
        _check_threshold(self.threshold, self.tolerance)
        object.__setattr__(self, "radius_bounds", (float(self.radius_bounds[0]), float(self.radius_bounds[1])))

    def update_radius(self, radius: float, last: dict | None, measured: float, measured_se: float) -> tuple[str, float]:
        """(verdict, radius) for this trial from how the last step's promised gain (``last``: the previous
        report's predicted_next - model_efficiency) showed up in this trial's ``measured`` efficiency against
        the last's, within twice the two measurements' combined standard error: "first" (no last step),
        "worse" (x 1/4), "short" (x 1/2), "confirmed" (x 2, if the step used half the radius) or "kept"."""
        lo, hi = self.radius_bounds
        if last is None or last.get("predicted_next") is None:
            return "first", radius
        gain = measured - last["measured_efficiency"]
        promised = last["predicted_next"] - last["model_efficiency"]
        noise = 2.0 * np.hypot(measured_se, last["measured_se"])
        used = last["Z"] >= 0.5 * last["radius"]
        if gain < -noise:
            return "worse", max(lo, 0.25 * radius)
        if gain < 0.25 * promised - noise:
            return "short", max(lo, 0.5 * radius)
        if gain >= 0.75 * promised - noise and used:
            return "confirmed", min(hi, 2.0 * radius)
        return "kept", radius

    def propose(self, context: StepContext) -> Step:
        """Line search on the model's prediction inside Z <= radius along the gradient, refined by L-BFGS-B
        ascent on the model inside the region."""
        par, p, fld = context.parameterization, context.params, context.field
        direction, samples = context.direction, context.samples
        verdict, radius = self.update_radius(
            context.radius, context.last, context.measured.efficiency, context.measured.standard_error
        )
        phi = np.linspace(0.0, TWO_PI, samples, endpoint=False)
        c_inv = _covariance_inverse(context.covariance, phi, fld.offset)
        d = context.evaluation.gradient
        alpha_max, _ = _step_to_threshold(
            lambda a: float(_mahalanobis(par, p, p + a * d, c_inv, phi)), radius, self.tolerance
        )
        fractions = 2.0 ** -np.arange(self.line_search_points)[::-1]
        candidates = np.concatenate([p[None, :], p + (alpha_max * fractions)[:, None] * d])
        predicted = efficiency(fld, par, candidates, direction, samples)
        best = int(np.argmax(predicted))
        p_next, label = candidates[best], ("none" if best == 0 else "gradient")
        if self.inner_iterations > 0:
            ascent = trust_region_ascent(
                fld, par, p, c_inv, phi, radius, p_next, direction, samples, self.inner_iterations
            )
            if float(efficiency(fld, par, ascent, direction, samples)) > predicted[best]:
                p_next, label = ascent, "ascent"
        z = float(_mahalanobis(par, p, p_next, c_inv, phi))
        alpha = float(np.linalg.norm(p_next - p) / np.linalg.norm(d))
        return Step(p_next, alpha, z, radius, {"trust": verdict, "radius": radius, "direction": label})

    def to_dict(self) -> dict:
        return {"rule": self.name, **asdict(self)}


STEP_RULES: dict[str, type] = {"paper": PaperStep, "trust": TrustRegionStep}


def step_rule(rule: str | dict | StepRule) -> StepRule:
    """The step rule an optimizer uses: a rule object as it is, a shorthand ("paper", "trust") with its
    default settings, or a rule's ``to_dict()``."""
    if isinstance(rule, str):
        if rule not in STEP_RULES:
            raise InputError(f"step must be one of {tuple(STEP_RULES)}; got {rule!r}")
        return STEP_RULES[rule]()
    if isinstance(rule, dict):
        settings = dict(rule)
        name = settings.pop("rule", None)
        if name not in STEP_RULES:
            raise InputError(f"step rule must be one of {tuple(STEP_RULES)}; got {name!r}")
        if "radius_bounds" in settings:
            settings["radius_bounds"] = tuple(settings["radius_bounds"])
        try:
            return STEP_RULES[name](**settings)
        except TypeError as exc:
            raise InputError(f"step rule {name!r}: {exc}") from exc
    if isinstance(rule, StepRule):
        return rule
    raise InputError(f"step must be 'paper', 'trust' or a step rule; got {type(rule).__name__}")
