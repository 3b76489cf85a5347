"""Request checks at the door, by the library's own validators, before anything is stored or queued.

Every refusal is a 422 problem naming the field (``body.cost``, ``body.start``, ...) and the library's rule.
Gait specs and costs over HTTP are inline only: a string that the library would open as a file (a gait JSON
path, ``matrix:FILE``) is refused with the same words whether or not such a file exists, so no answer tells
which server files exist.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gaitlab.errors import InputError

from .problems import Problem

INLINE_GAITS = ("pair", "circle", "serpenoid")
STRING_COSTS = ("measured", "identity", "diagonal", "swimmer")
GAIT_SPECS = "pair:I,J, circle:A or serpenoid:A,WAVES, or an object {parameterization, params}"


def invalid(field: str, message: str, **extensions: Any) -> Problem:
    """422 naming ``field`` (a dotted location, as FastAPI's own request validation names it)."""
    return Problem(
        422,
        f"{field}: {message}",
        title="Invalid request",
        errors=[{"location": field, "message": message, "type": "value_error"}],
        **extensions,
    )


def is_inline_gait(spec: Any) -> bool:
    """A gait spec string the library parses itself (never one it would open as a file)."""
    return isinstance(spec, str) and spec.partition(":")[0].strip() in INLINE_GAITS and ":" in spec


def gait(spec: str | dict[str, Any], dim: int, field: str):
    """The `gaitlab.gaits.Gait` of an inline spec string or a ``{parameterization, params}`` object
    (`gaitlab.gaits.parse_gait` with ``files=False``)."""
    from gaitlab.gaits import parse_gait

    if isinstance(spec, str) and not is_inline_gait(spec):  # the library's words, the same for every path
        raise invalid(field, f"gait spec {spec!r}: expected {GAIT_SPECS}")
    try:
        return parse_gait(spec, dim, files=False)
    except InputError as exc:
        name = repr(spec) if isinstance(spec, str) else "object"
        raise invalid(field, f"gait {name}: {exc}") from None


def cost(spec: str | dict[str, Any], dim: int, field: str = "body.cost", has_power: bool | None = None):
    """Check a cost hypothesis for a ``dim``-joint shape space with `gaitlab.metric.check_cost` (``files=False``:
    a matrix is sent inline as ``{"kind": "matrix", "matrix": [[..]]}``, square, finite, symmetric positive
    definite). ``measured`` needs a power column unless ``has_power`` is None (the trials will carry one);
    returns the spec as given."""
    from gaitlab.metric import check_cost

    if isinstance(spec, str) and spec.strip().partition(":")[0].lower() not in STRING_COSTS:
        raise invalid(
            field,
            f"unknown cost kind {spec.strip().partition(':')[0]!r}: use measured, identity, "
            'diagonal:w1,..,wd, swimmer[:RATIO] or {"kind": "matrix", "matrix": [[...]]}',
        )
    try:
        check_cost(spec, dim, True if has_power is None else has_power, files=False)
    except InputError as exc:
        extra = {"columns": ["power"]} if "power" in str(exc) else {}
        raise invalid(field, str(exc), **extra) from None
    return spec


def bounded(field: str, value: int | None, limit: int) -> None:
    """Refuse per-request work over a server limit (one request may not hold a worker for long)."""
    if value is not None and value > limit:
        raise invalid(field, f"{value} is over this server's limit of {limit}", limits={field: limit})


def optimizer(config: dict[str, Any]):
    """A `GaitOptimizer` built from a request's configuration (start gait, parameterization, step rule,
    cost, direction), each checked by the library; the problem names the field."""
    from gaitlab.gaits import parameterization_from_dict
    from gaitlab.optimize import GaitOptimizer

    dim = config["links"] - 1
    start = gait(config["start"], dim, "body.start")
    parameterization = start.parameterization
    if config.get("parameterization"):
        try:
            parameterization = parameterization_from_dict(config["parameterization"])
        except ValueError as exc:  # InputError, or a constructor's ValueError: the request's values
            raise invalid("body.parameterization", str(exc)) from None
        if parameterization.to_dict() != start.parameterization.to_dict():
            raise invalid("body.parameterization", "the start gait's parameterization differs from this one")
    cost(config["cost"], dim)
    try:
        return GaitOptimizer(parameterization, np.asarray(start.params), cost=config["cost"], **config["settings"])
    except ValueError as exc:
        field = getattr(exc, "field", None)
        raise invalid(f"body.{field}" if field else "body.step" if "step" in str(exc) else "body", str(exc)) from None
