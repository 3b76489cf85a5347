"""The planar rigid-motion group SE(2) (paper sec. 3, eq. 1 and 5).

Poses and Lie-algebra elements are arrays whose last axis has length 3 and holds (x, y, theta); every
function broadcasts over the leading axes. A pose g = (x, y, theta) acts as the homogeneous matrix
[[R(theta), (x, y)], [0, 1]]; a body velocity xi = g^-1 g_dot = (R(-theta) (x_dot, y_dot), theta_dot).

Angles are never wrapped, except by `log` (principal branch). Products keep theta additive, so a product
along a path gives the unwrapped net rotation. The near-zero-rotation cases use Taylor series, and every
function also works on complex input (for complex-step differentiation by callers).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gaitlab.errors import InputError

__all__ = [
    "exp",
    "log",
    "compose",
    "inverse",
    "adjoint",
    "ad",
    "right_jacobian",
    "body_velocity",
    "path_product",
    "cumulative_product",
]

_SMALL = 1e-4  # below this |w| the Taylor series are exact to double precision


def _as_triples(a: ArrayLike, name: str) -> NDArray:
    arr = np.asarray(a)
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.complexfloating)):
        arr = arr.astype(float)
    if arr.ndim < 1 or arr.shape[-1] != 3:
        raise InputError(f"{name} must have a trailing axis of length 3 (x, y, theta); got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} contains NaN or infinite values")
    return arr


def _sinc_terms(w: NDArray) -> tuple[NDArray, NDArray]:
    """(sin w / w, (1 - cos w) / w), with series near w = 0."""
    small = np.abs(w) < _SMALL
    ws = np.where(small, 1.0, w)
    w2 = w * w
    s = np.where(small, 1.0 - w2 / 6.0 + w2 * w2 / 120.0, np.sin(ws) / ws)
    c = np.where(small, w / 2.0 - w * w2 / 24.0 + w * w2 * w2 / 720.0, 2.0 * np.sin(0.5 * ws) ** 2 / ws)
    return s, c


def _rotate(c: NDArray, s: NDArray, x: NDArray, y: NDArray) -> tuple[NDArray, NDArray]:
    return c * x - s * y, s * x + c * y


def exp(xi: ArrayLike) -> NDArray:
    """Exponential map se(2) -> SE(2): the pose reached after unit time at constant body velocity xi."""
    xi = _as_triples(xi, "xi")
    vx, vy, w = xi[..., 0], xi[..., 1], xi[..., 2]
    s, c = _sinc_terms(w)
    return np.stack([s * vx - c * vy, c * vx + s * vy, w], axis=-1)


def log(g: ArrayLike) -> NDArray:
    """Logarithm SE(2) -> se(2), principal branch: theta is first wrapped to [-pi, pi)."""
    g = _as_triples(g, "g")
    x, y = g[..., 0], g[..., 1]
    w = (g[..., 2] + np.pi) % (2.0 * np.pi) - np.pi if not np.iscomplexobj(g) else g[..., 2]
    small = np.abs(w) < _SMALL
    ws = np.where(small, 1.0, w)
    w2 = w * w
    a = np.where(small, 1.0 - w2 / 12.0 - w2 * w2 / 720.0, 0.5 * ws / np.tan(0.5 * ws))  # (w/2) cot(w/2)
    half = 0.5 * w
    return np.stack([a * x + half * y, -half * x + a * y, w], axis=-1)


def compose(g1: ArrayLike, g2: ArrayLike) -> NDArray:
    """Group product g1 g2 (g2 expressed in the frame of g1)."""
    g1 = _as_triples(g1, "g1")
    g2 = _as_triples(g2, "g2")
    c, s = np.cos(g1[..., 2]), np.sin(g1[..., 2])
    x, y = _rotate(c, s, g2[..., 0], g2[..., 1])
    return np.stack(np.broadcast_arrays(g1[..., 0] + x, g1[..., 1] + y, g1[..., 2] + g2[..., 2]), axis=-1)


def inverse(g: ArrayLike) -> NDArray:
    """Group inverse g^-1 = (-R(-theta) (x, y), -theta)."""
    g = _as_triples(g, "g")
    c, s = np.cos(g[..., 2]), np.sin(g[..., 2])
    x, y = _rotate(c, -s, g[..., 0], g[..., 1])
    return np.stack([-x, -y, -g[..., 2]], axis=-1)


def adjoint(g: ArrayLike) -> NDArray:
    """Adjoint matrix Ad_g (..., 3, 3) with g exp(xi) g^-1 = exp(Ad_g xi)."""
    g = _as_triples(g, "g")
    x, y, th = g[..., 0], g[..., 1], g[..., 2]
    c, s = np.cos(th), np.sin(th)
    zero, one = np.zeros_like(c), np.ones_like(c)
    rows = [np.stack([c, -s, y], -1), np.stack([s, c, -x], -1), np.stack([zero, zero, one], -1)]
    return np.stack(rows, axis=-2)


def ad(xi: ArrayLike) -> NDArray:
    """ad_xi (..., 3, 3) with [xi, eta] = ad_xi eta, se(2) in (x, y, theta) coordinates."""
    xi = np.asarray(xi)
    vx, vy, w = xi[..., 0], xi[..., 1], xi[..., 2]
    z = np.zeros_like(w)
    return np.stack([np.stack([z, -w, vy], -1), np.stack([w, z, -vx], -1), np.stack([z, z, z], -1)], axis=-2)


def right_jacobian(xi: ArrayLike, terms: int = 16) -> NDArray:
    """Right Jacobian of the SE(2) exponential, exp(xi + eta) = exp(xi) exp(J_r(xi) eta) + O(|eta|^2).

    ``J_r = sum_n (-ad_xi)^n / (n + 1)!`` summed by Horner's rule; exact to rounding for |xi| < 1 (the
    per-segment motions of a sampled cycle are far smaller).
    """
    xi = np.asarray(xi, dtype=float)
    minus_ad = -ad(xi)
    eye = np.broadcast_to(np.eye(3), minus_ad.shape)
    out = np.array(eye)
    for n in range(terms, 0, -1):
        out = eye + minus_ad @ out / (n + 1)
    return out


def body_velocity(poses: ArrayLike, t: ArrayLike) -> NDArray:
    """Body velocity xi = g^-1 g_dot from poses sampled at times t (along axis 0).

    poses: (n, ..., 3) world poses; t: (n,) strictly increasing (irregular sampling allowed).
    theta is unwrapped along axis 0, then x, y, theta are differentiated by second-order central
    differences (np.gradient, one-sided second order at the ends) and the translation is rotated
    into the body frame. Returns (n, ..., 3).
    """
    poses = _as_triples(poses, "poses")
    t = np.asarray(t, dtype=float)
    if poses.ndim < 2:
        raise InputError(f"poses must have shape (n, ..., 3) with n samples; got shape {poses.shape}")
    n = poses.shape[0]
    if t.shape != (n,):
        raise InputError(f"t must have shape ({n},) to match poses; got shape {t.shape}")
    if n < 2:
        raise InputError("body_velocity needs at least 2 samples")
    if not np.all(np.isfinite(t)):
        raise InputError("t contains NaN or infinite values")
    if np.any(np.diff(t) <= 0):
        bad = int(np.flatnonzero(np.diff(t) <= 0)[0])
        raise InputError(f"t must be strictly increasing; rows {bad}..{bad + 1} are not")
    theta = np.unwrap(poses[..., 2], axis=0)
    edge: Literal[1, 2] = 2 if n >= 3 else 1
    dx, dy, dth = (np.gradient(q, t, axis=0, edge_order=edge) for q in (poses[..., 0], poses[..., 1], theta))
    c, s = np.cos(theta), np.sin(theta)
    u, v = _rotate(c, -s, dx, dy)
    return np.stack([u, v, dth], axis=-1)


def _exp_translations(xi_dt: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """Translation of each exp(xi_k), rotated by the rotation accumulated before step k, and the
    accumulated rotation after each step: (tx, ty, theta_after)."""
    e = exp(xi_dt)
    w = xi_dt[..., 2]
    after = np.cumsum(w, axis=-1)
    before = after - w
    tx, ty = _rotate(np.cos(before), np.sin(before), e[..., 0], e[..., 1])
    return tx, ty, after


def _check_path(xi_dt: ArrayLike) -> NDArray:
    xi_dt = _as_triples(xi_dt, "xi_dt")
    if xi_dt.ndim < 2 or xi_dt.shape[-2] < 1:
        raise InputError(f"xi_dt must have shape (..., K, 3) with K >= 1; got shape {xi_dt.shape}")
    return xi_dt


def path_product(xi_dt: ArrayLike) -> NDArray:
    """exp(xi_0) exp(xi_1) ... exp(xi_{K-1}) for xi_dt of shape (..., K, 3); returns (..., 3).

    Exact: the rotation of the product is the sum of the rotations, and the translation is the sum of
    each step's translation rotated by the rotation accumulated before it (vectorized, no loop over K).
    """
    xi_dt = _check_path(xi_dt)
    tx, ty, after = _exp_translations(xi_dt)
    return np.stack([tx.sum(-1), ty.sum(-1), after[..., -1]], axis=-1)


def cumulative_product(xi_dt: ArrayLike) -> NDArray:
    """Partial products: element k is exp(xi_0) ... exp(xi_k); input (..., K, 3), output (..., K, 3)."""
    xi_dt = _check_path(xi_dt)
    tx, ty, after = _exp_translations(xi_dt)
    return np.stack([np.cumsum(tx, -1), np.cumsum(ty, -1), after], axis=-1)
