"""From recorded power to cost: the power's speed exponent and how negative work counts (eq. 2, generalized).

The ideal swimmer's power is ``P = r_dot^T M r_dot >= 0`` (homogeneous of degree 2 in r_dot) and its cost is
``s = integral sqrt(P) dt``. A body whose power is homogeneous of degree ``k`` in r_dot has the
rate-independent cost ``s = integral P^(1/k) dt`` (time at unit power; k = 2 is eq. 2).

A recorded power may be negative (an elastic joint returning energy, a regenerative drive). The cost
hypothesis names the fraction ``f`` of the negative work that is recovered:

- ``"none"`` (default, f = 0): negative power costs nothing and earns nothing;
- ``"full"`` (f = 1): all of it is recovered;
- a number f in [0, 1].

Recovered energy offsets the positive work evenly over the cycle: the drive draws
``P_draw = P_+ (1 - f E_- / E_+)`` with ``P_+ = max(P, 0)``, ``E_+ = integral P_+ dt`` and
``E_- = integral max(-P, 0) dt`` over the cycle, and the cost is ``s = integral P_draw^(1/k) dt =
(1 - f E_- / E_+)^(1/k) integral P_+^(1/k) dt``. With f = 1 the energy drawn is the net work E_+ - E_-;
the cost never goes below zero. (Crediting negative power sample by sample in the k-th root instead,
``-|P|^(1/k)``, is degenerate: its credit for a small negative power is unboundedly large relative to the
energy, and a spring's optimum then has zero cost.)
"""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gaitlab.errors import InputError

__all__ = ["NEGATIVE_WORK_RULES", "recovered_fraction", "describe_negative_work", "drawn_power", "cycle_cost"]

NEGATIVE_WORK_RULES = {"none": 0.0, "full": 1.0}


def recovered_fraction(negative_work: Any) -> float:
    """The fraction of negative work recovered: "none" -> 0, "full" -> 1, or a number in [0, 1]."""
    if isinstance(negative_work, str):
        key = negative_work.strip().lower()
        if key in NEGATIVE_WORK_RULES:
            return NEGATIVE_WORK_RULES[key]
        try:
            negative_work = float(key)
        except ValueError:
            raise InputError(
                f"negative_work must be 'none', 'full' or a fraction in [0, 1]; got {negative_work!r}"
            ) from None
    if (
        isinstance(negative_work, bool)
        or not isinstance(negative_work, numbers.Real)
        or not 0 <= (fraction := float(negative_work)) <= 1
    ):
        raise InputError(f"negative_work must be 'none', 'full' or a fraction in [0, 1]; got {negative_work!r}")
    return fraction


def describe_negative_work(negative_work: Any) -> str:
    """One sentence for reports: how the cost counts negative power."""
    f = recovered_fraction(negative_work)
    if f == 0.0:
        return "negative power costs nothing and none of it is recovered: the cost integrates max(P, 0)"
    share = "all" if f == 1.0 else f"a fraction {f:g}"
    return (
        f"{share} of the negative work is recovered, offsetting the positive work evenly over the cycle: "
        f"P_draw = max(P, 0) (1 - {f:g} E-/E+)"
    )


def _parts(power: NDArray, dt: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    positive = np.maximum(power, 0.0)
    return positive, np.sum(positive * dt, axis=-1), np.sum(np.maximum(-power, 0.0) * dt, axis=-1)


def drawn_power(power: ArrayLike, negative_work: Any = "none", dt: ArrayLike | None = None) -> NDArray:
    """``P_draw = P_+ (1 - f E_- / E_+)`` over the samples of the last axis (energies with weights ``dt``,
    equal weights by default): the positive power reduced evenly by the recovered negative work."""
    power = np.asarray(power, dtype=float)
    dt = np.ones(power.shape[-1]) if dt is None else np.asarray(dt, dtype=float)
    f = recovered_fraction(negative_work)
    positive, e_plus, e_minus = _parts(power, dt)
    if f == 0.0:
        return positive
    factor = 1.0 - f * np.divide(e_minus, e_plus, out=np.zeros_like(e_plus), where=e_plus > 0)
    return positive * np.maximum(factor, 0.0)[..., None]


def _check_exponent(exponent: float) -> float:
    if (
        isinstance(exponent, bool)
        or not isinstance(exponent, numbers.Real)
        or not np.isfinite(exponent)
        or exponent <= 1
    ):
        raise InputError(f"power exponent must be a finite number > 1; got {exponent!r}")
    return float(exponent)


def cycle_cost(
    power: ArrayLike, dt: ArrayLike, exponent: float = 2.0, negative_work: Any = "none", derivative: bool = False
) -> NDArray | tuple[NDArray, NDArray]:
    """Cost of cycles sampled on the last axis, ``(1 - f E_-/E_+)^(1/k) sum P_+^(1/k) dt`` (module
    docstring); with ``derivative`` also d cost / d P per sample (0 where P = 0, where it is not
    differentiable)."""
    k = _check_exponent(exponent)
    power = np.asarray(power, dtype=float)
    dt = np.broadcast_to(np.asarray(dt, dtype=float), power.shape)
    f = recovered_fraction(negative_work)
    positive, e_plus, e_minus = _parts(power, dt)
    root = positive ** (1.0 / k)
    rate_sum = np.sum(root * dt, axis=-1)
    ratio = np.divide(e_minus, e_plus, out=np.zeros_like(e_plus), where=e_plus > 0)
    g = np.maximum(1.0 - f * ratio, 0.0)
    scale = g ** (1.0 / k)
    cost = scale * rate_sum
    if not derivative:
        return cost
    d_root = np.divide(root, k * positive, out=np.zeros_like(positive), where=positive > 0) * dt
    grad = scale[..., None] * d_root
    if f > 0.0:
        # dg/dP = -f (dE_-/dP / E_+ - E_- dE_+/dP / E_+^2); dE_+/dP = dt (P > 0), dE_-/dP = -dt (P < 0)
        safe = np.where(e_plus > 0, e_plus, 1.0)[..., None]
        dg = -f * (np.where(power < 0, -dt, 0.0) / safe - (e_minus[..., None] / safe**2) * np.where(power > 0, dt, 0.0))
        d_scale = np.divide(scale, k * g, out=np.zeros_like(g), where=g > 0)[..., None] * dg
        grad = grad + rate_sum[..., None] * d_scale
    return cost, grad
