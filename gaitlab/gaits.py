"""Gait parameterizations: ellipse + cosine bumps (paper sec. 7.1, eq. 19-21) and Fourier series.

A parameterization maps a parameter vector ``p`` (shape ``(..., n_params)``, leading batch axes allowed)
and phases ``phi`` (1-D, radians, one cycle = 2 pi) to shapes ``r(phi)`` of shape ``(..., len(phi), dim)``.
``velocities`` is ``d r / d phi`` and ``jacobian`` is ``d r / d p`` of shape ``(..., len(phi), dim, n_params)``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gaitlab.constants import TWO_PI
from gaitlab.contracts import Parameterization
from gaitlab.errors import InputError
from gaitlab.fourier import fourier_derivative_design, fourier_design
from gaitlab.io import atomic_write_text


def _phases(phi: Any) -> np.ndarray:
    """Phases as a float 1-D array (ValueError otherwise)."""
    phi = np.asarray(phi, dtype=float)
    if phi.ndim != 1:
        raise InputError(f"phi must be a 1-D array of phases, got shape {phi.shape}")
    return phi


def _check_int(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise InputError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


@dataclass(frozen=True)
class EllipseBumps:
    """Ellipse plus periodic cosine bumps per joint (eq. 19-21).

    ``r_i(phi) = c_i + a_i sin(phi + phi_i) + sum_{k=0}^{N_o-1} u_{i,k} w(phi - 2 pi k / N_o)`` with
    ``w(x) = 1 + cos(x N_o)`` for ``|x N_o| < pi`` and 0 otherwise (eq. 20), ``x`` wrapped to ``[-pi, pi)``
    so the bumps are periodic in phase. The paper's sum runs ``k = 0..N_o``, which on a periodic cycle
    counts the bump at phase 0 (= 2 pi) twice; here there are exactly ``N_o`` bumps.

    With eq. 20 as printed the bumps touch but do not overlap (each has support of width 2 pi / N_o), so
    at most one is non-zero at any phase and ``sum_k w(phi - 2 pi k/N_o) = 1 + cos(N_o phi)``.

    Parameter layout (joint-major, eq. 21): ``p.reshape(..., dim, 3 + order)``; row ``i`` is
    ``(c_i, a_i, phi_i, u_{i,0}, ..., u_{i,order-1})``. ``n_params = dim * (3 + order)``.
    """

    dim: int
    order: int = 30

    def __post_init__(self) -> None:
        _check_int("dim", self.dim, 1)
        _check_int("order", self.order, 1)

    @property
    def n_params(self) -> int:
        return self.dim * (3 + self.order)

    def _split(self, p: Any) -> tuple[np.ndarray, ...]:
        p = np.asarray(p, dtype=float)
        if p.ndim < 1 or p.shape[-1] != self.n_params:
            raise InputError(f"params must have last axis {self.n_params}, got shape {p.shape}")
        blocks = p.reshape(p.shape[:-1] + (self.dim, 3 + self.order))
        return blocks[..., 0], blocks[..., 1], blocks[..., 2], blocks[..., 3:]

    def bumps(self, phi: Any) -> np.ndarray:
        """Window values ``w(phi - 2 pi k / N_o)``, shape ``(len(phi), N_o)`` (eq. 20)."""
        x = self._offsets(_phases(phi)) * self.order
        return np.where(np.abs(x) < np.pi, 1.0 + np.cos(x), 0.0)

    def bump_derivatives(self, phi: Any) -> np.ndarray:
        """``d/dphi w(phi - 2 pi k / N_o)``, shape ``(len(phi), N_o)``."""
        x = self._offsets(_phases(phi)) * self.order
        return np.where(np.abs(x) < np.pi, -self.order * np.sin(x), 0.0)

    def _offsets(self, phi: np.ndarray) -> np.ndarray:
        centres = TWO_PI * np.arange(self.order) / self.order
        return np.mod(phi[:, None] - centres + np.pi, TWO_PI) - np.pi

    def shapes(self, p: Any, phi: Any) -> np.ndarray:
        c, a, ph, u = self._split(p)
        phi = _phases(phi)
        angle = phi[:, None] + ph[..., None, :]
        return c[..., None, :] + a[..., None, :] * np.sin(angle) + np.einsum("...ik,nk->...ni", u, self.bumps(phi))

    def velocities(self, p: Any, phi: Any) -> np.ndarray:
        _, a, ph, u = self._split(p)
        phi = _phases(phi)
        angle = phi[:, None] + ph[..., None, :]
        return a[..., None, :] * np.cos(angle) + np.einsum("...ik,nk->...ni", u, self.bump_derivatives(phi))

    def jacobian(self, p: Any, phi: Any) -> np.ndarray:
        """Exact ``d r_i(phi_n) / d p_j``, shape ``(..., len(phi), dim, n_params)``.

        Linear in ``c, a, u``; the phase ``phi_i`` enters through ``a_i cos(phi + phi_i)``.
        """
        _, a, ph, _ = self._split(p)
        phi = _phases(phi)
        angle = phi[:, None] + ph[..., None, :]  # (..., n, dim)
        n, d, m = len(phi), self.dim, 3 + self.order
        jac = np.zeros(angle.shape[:-2] + (n, d, d, m))
        idx = np.arange(d)
        jac[..., idx, idx, 0] = 1.0
        jac[..., idx, idx, 1] = np.sin(angle)
        jac[..., idx, idx, 2] = a[..., None, :] * np.cos(angle)
        jac[..., idx, idx, 3:] = self.bumps(phi)[:, None, :]
        return jac.reshape(angle.shape[:-2] + (n, d, d * m))

    def to_dict(self) -> dict:
        return {"kind": "ellipse_bumps", "dim": self.dim, "order": self.order}

    @classmethod
    def from_dict(cls, d: dict) -> EllipseBumps:
        out = parameterization_from_dict(d)
        if not isinstance(out, cls):
            raise InputError(f"parameterization {d!r} is not a {cls.__name__}")
        return out


@dataclass(frozen=True)
class Fourier:
    """Fourier series per joint: ``r_i = a_i0 + sum_{n=1}^{order} a_in cos(n phi) + b_in sin(n phi)``.

    Parameter layout (joint-major, each row in gaitlab.fourier's column order): ``p.reshape(..., dim, 1 + 2
    order)``; row ``i`` is ``(a_i0, a_i1, b_i1, ..., a_i,order, b_i,order)``. ``n_params = dim * (1 + 2 order)``.
    A fitted cycle's coefficients (2 order + 1, dim) are the parameters ``coefficients.T.ravel()``
    (``cycle_parameterization``).
    """

    dim: int
    order: int

    def __post_init__(self) -> None:
        _check_int("dim", self.dim, 1)
        _check_int("order", self.order, 0)

    @property
    def n_params(self) -> int:
        return self.dim * (1 + 2 * self.order)

    def _blocks(self, p: Any) -> np.ndarray:
        p = np.asarray(p, dtype=float)
        if p.ndim < 1 or p.shape[-1] != self.n_params:
            raise InputError(f"params must have last axis {self.n_params}, got shape {p.shape}")
        return p.reshape(p.shape[:-1] + (self.dim, 1 + 2 * self.order))

    def basis(self, phi: Any) -> np.ndarray:
        """``gaitlab.fourier.fourier_design``: ``[1, cos phi, sin phi, ..., cos(order phi), sin(order phi)]``,
        shape ``(len(phi), 1 + 2 order)``."""
        return fourier_design(_phases(phi), self.order)

    def basis_derivative(self, phi: Any) -> np.ndarray:
        """``d/dphi`` of :meth:`basis`."""
        return fourier_derivative_design(_phases(phi), self.order)

    def shapes(self, p: Any, phi: Any) -> np.ndarray:
        return np.einsum("...ik,nk->...ni", self._blocks(p), self.basis(phi))

    def velocities(self, p: Any, phi: Any) -> np.ndarray:
        return np.einsum("...ik,nk->...ni", self._blocks(p), self.basis_derivative(phi))

    def jacobian(self, p: Any, phi: Any) -> np.ndarray:
        """``d r_i(phi_n) / d p_j`` (independent of ``p``), shape ``(..., len(phi), dim, n_params)``."""
        batch = self._blocks(p).shape[:-2]
        basis = self.basis(phi)
        n, d, m = basis.shape[0], self.dim, basis.shape[1]
        jac = np.zeros((n, d, d, m))
        idx = np.arange(d)
        jac[:, idx, idx, :] = basis[:, None, :]
        return np.broadcast_to(jac.reshape(n, d, d * m), batch + (n, d, d * m)).copy()

    def to_dict(self) -> dict:
        return {"kind": "fourier", "dim": self.dim, "order": self.order}

    @classmethod
    def from_dict(cls, d: dict) -> Fourier:
        out = parameterization_from_dict(d)
        if not isinstance(out, cls):
            raise InputError(f"parameterization {d!r} is not a {cls.__name__}")
        return out


def cycle_parameterization(coefficients: Any) -> tuple[Fourier, np.ndarray]:
    """A fitted cycle's Fourier coefficients (2K+1, dim) (e.g. ``LimitCycle.coefficients_``) as the gait
    (Fourier(dim, K), params) that traces it: the same columns, joint-major."""
    coef = np.asarray(coefficients, dtype=float)
    if coef.ndim != 2 or coef.shape[0] % 2 != 1:
        raise InputError(f"coefficients must have shape (2K+1, dim); got {coef.shape}")
    return Fourier(coef.shape[1], (coef.shape[0] - 1) // 2), coef.T.ravel()


_KINDS = {"ellipse_bumps": EllipseBumps, "fourier": Fourier}


def parameterization_from_dict(d: Any) -> Parameterization:
    """Inverse of ``to_dict``: ``{"kind": "ellipse_bumps"|"fourier", "dim": int, "order": int}``."""
    if not isinstance(d, dict):
        raise InputError(f"parameterization must be a dict, got {type(d).__name__}")
    kind = d.get("kind")
    if kind not in _KINDS:
        raise InputError(f"parameterization kind must be one of {sorted(_KINDS)}, got {kind!r}")
    extra = set(d) - {"kind", "dim", "order"}
    if extra or "dim" not in d or "order" not in d:
        raise InputError(f"parameterization needs exactly keys kind, dim, order; got {sorted(d)}")
    return _KINDS[kind](dim=d["dim"], order=d["order"])


@dataclass(frozen=True, eq=False)
class Gait:
    """A parameterization with fixed parameters: ``shape(phi)`` and ``velocity(phi)`` (d/dphi)."""

    parameterization: Parameterization
    params: np.ndarray = field(repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.parameterization, Parameterization):
            raise InputError(
                f"parameterization must be a gaitlab.contracts.Parameterization (e.g. EllipseBumps or "
                f"Fourier), got {self.parameterization!r}"
            )
        params = np.array(self.params, dtype=float)
        if params.shape != (self.parameterization.n_params,):
            raise InputError(f"params must have shape ({self.parameterization.n_params},), got {params.shape}")
        if not np.all(np.isfinite(params)):
            raise InputError("params must be finite")
        params.flags.writeable = False
        object.__setattr__(self, "params", params)

    @property
    def dim(self) -> int:
        return self.parameterization.dim

    def shape(self, phi: Any) -> np.ndarray:
        """Shape at phases of any array shape ``s``: returns ``s + (dim,)``."""
        phi = np.asarray(phi, dtype=float)
        return self.parameterization.shapes(self.params, phi.ravel()).reshape(phi.shape + (self.dim,))

    def velocity(self, phi: Any) -> np.ndarray:
        """``d r / d phi`` at phases of any array shape ``s``: returns ``s + (dim,)``."""
        phi = np.asarray(phi, dtype=float)
        return self.parameterization.velocities(self.params, phi.ravel()).reshape(phi.shape + (self.dim,))

    def to_dict(self) -> dict:
        return {"parameterization": self.parameterization.to_dict(), "params": self.params.tolist()}

    @classmethod
    def from_dict(cls, d: Any) -> Gait:
        if not isinstance(d, dict) or set(d) != {"parameterization", "params"}:
            raise InputError('gait must be a dict with exactly keys "parameterization" and "params"')
        params = d["params"]
        numeric_array = isinstance(params, np.ndarray) and params.dtype.kind in "iuf"
        if not numeric_array and not (
            isinstance(params, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in params)
        ):
            raise InputError("gait params must be a list of numbers")
        return cls(parameterization_from_dict(d["parameterization"]), np.asarray(params, dtype=float))

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the gait as JSON (temporary file + rename)."""
        atomic_write_text(path, json.dumps(self.to_dict()))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Gait:
        """Read a gait JSON file written by :meth:`save`, or the final gait of an optimization result
        (``gaitlab optimize --json``: its "parameterization" and "final"."params"); ValueError if malformed."""
        try:
            d = json.loads(Path(path).read_text())
        except json.JSONDecodeError as exc:
            raise InputError(f"gait file {path} is not valid JSON: {exc}") from exc
        if isinstance(d, dict) and isinstance(d.get("final"), dict) and "params" in d["final"]:
            d = {"parameterization": d.get("parameterization"), "params": d["final"]["params"]}
        return cls.from_dict(d)


def _sinusoid_params(parameterization: Parameterization, amplitudes: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Parameters giving joint ``i`` the shape ``amplitudes[i] * sin(phi + offsets[i])``."""
    if isinstance(parameterization, EllipseBumps):
        blocks = np.zeros((parameterization.dim, 3 + parameterization.order))
        blocks[:, 1] = amplitudes
        blocks[:, 2] = offsets
    elif isinstance(parameterization, Fourier):
        if parameterization.order < 1:
            raise InputError("a Fourier parameterization needs order >= 1 for a sinusoidal gait")
        blocks = np.zeros((parameterization.dim, 1 + 2 * parameterization.order))
        blocks[:, 1] = amplitudes * np.sin(offsets)  # cos(phi) coefficient
        blocks[:, 2] = amplitudes * np.cos(offsets)  # sin(phi) coefficient
    else:
        raise InputError(f"sinusoidal gaits are defined for EllipseBumps and Fourier, not {parameterization!r}")
    return blocks.ravel()


def _resolve(dim: int, parameterization: Parameterization | None) -> Parameterization:
    _check_int("dim", dim, 1)
    if parameterization is None:
        return EllipseBumps(dim, 30)
    if parameterization.dim != dim:
        raise InputError(f"parameterization has dim {parameterization.dim}, expected {dim}")
    return parameterization


def reciprocal_pair(
    dim: int, i: int, j: int, amplitude: float = 1.0, parameterization: Parameterization | None = None
) -> tuple[Parameterization, np.ndarray]:
    """Joints ``i`` and ``j`` (0-based) follow ``amplitude sin(phi)``, the others stay 0 (fig. 7 starts)."""
    param = _resolve(dim, parameterization)
    for name, joint in (("i", i), ("j", j)):
        if isinstance(joint, bool) or not isinstance(joint, (int, np.integer)) or not 0 <= joint < dim:
            raise InputError(f"joint {name}={joint!r} out of range 0..{dim - 1}")
    if i == j:
        raise InputError(f"reciprocal_pair needs two different joints, got i = j = {i}")
    amplitudes = np.zeros(dim)
    amplitudes[[i, j]] = amplitude
    return param, _sinusoid_params(param, amplitudes, np.zeros(dim))


def circle(amplitude: float, parameterization: Parameterization | None = None) -> tuple[Parameterization, np.ndarray]:
    """Two-joint circle ``r = A (cos phi, sin phi)``: starts at ``(A, 0)``, counter-clockwise in (r0, r1)."""
    param = _resolve(2, parameterization)
    return param, _sinusoid_params(param, np.full(2, float(amplitude)), np.array([np.pi / 2, 0.0]))


def serpenoid(
    dim: int, amplitude: float, waves: float, parameterization: Parameterization | None = None
) -> tuple[Parameterization, np.ndarray]:
    """Travelling wave: joint ``j`` follows ``A sin(phi - 2 pi waves j / dim)``.

    For ``waves > 0`` the wave runs from tail (joint 0) to head and the swimmer moves tail-first (-x);
    ``waves < 0`` moves it head-first (measured: 9 links, A = 1, waves = -1: g_net[x] = +0.151 per cycle, frame com).
    """
    param = _resolve(dim, parameterization)
    offsets = -TWO_PI * float(waves) * np.arange(dim) / dim
    return param, _sinusoid_params(param, np.full(dim, float(amplitude)), offsets)


def _numbers(spec: str, body: str, count: int) -> list[float]:
    parts = body.split(",")
    if len(parts) != count:
        raise InputError(f"gait spec {spec!r}: expected {count} comma-separated numbers")
    try:
        values = [float(v) for v in parts]
    except ValueError as exc:
        raise InputError(f"gait spec {spec!r}: {exc}") from exc
    if not all(np.isfinite(values)):
        raise InputError(f"gait spec {spec!r}: numbers must be finite")
    return values


def parse_gait_spec(spec: str, dim: int) -> tuple[Parameterization, np.ndarray]:
    """Parse ``"pair:I,J"`` (0-based joints), ``"circle:A"`` (dim 2), ``"serpenoid:A,WAVES"`` or a gait JSON path."""
    _check_int("dim", dim, 1)
    kind, sep, body = spec.partition(":")
    if sep and kind == "pair":
        parts = body.split(",")
        if len(parts) != 2 or not all(p.strip().lstrip("-").isdigit() for p in parts):
            raise InputError(f"gait spec {spec!r}: expected pair:I,J with integer joints")
        return reciprocal_pair(dim, int(parts[0]), int(parts[1]))
    if sep and kind == "circle":
        if dim != 2:
            raise InputError(f"gait spec {spec!r}: circle needs a 2-joint shape space, got dim {dim}")
        (amplitude,) = _numbers(spec, body, 1)
        return circle(amplitude)
    if sep and kind == "serpenoid":
        amplitude, waves = _numbers(spec, body, 2)
        return serpenoid(dim, amplitude, waves)
    path = Path(spec)
    if not path.is_file():
        raise InputError(
            f"unknown gait spec {spec!r}: expected pair:I,J, circle:A, serpenoid:A,WAVES or a gait JSON file"
        )
    gait = Gait.load(path)
    if gait.dim != dim:
        raise InputError(f"gait file {spec} has dim {gait.dim}, expected {dim}")
    return gait.parameterization, np.array(gait.params)


def parse_gait(spec: str | Mapping, dim: int, *, files: bool = True) -> Gait:
    """The one reader of gait inputs: a spec string (``parse_gait_spec``) or a ``Gait.to_dict()`` mapping
    ``{"parameterization", "params"}``, for a ``dim``-joint shape space. ``files=False`` refuses a file path
    (a server never reads a file named by a request). Raises InputError with ``field="gait"``."""
    try:
        if isinstance(spec, str):
            if not files and spec.partition(":")[0] not in ("pair", "circle", "serpenoid"):
                raise InputError(
                    f"gait spec {spec!r}: expected pair:I,J, circle:A or serpenoid:A,WAVES (or an "
                    "object with parameterization and params)"
                )
            gait = Gait(*parse_gait_spec(spec, dim))
        elif isinstance(spec, Mapping):
            gait = Gait.from_dict(dict(spec))
        else:
            raise InputError(
                f"gait must be a spec string or a {{parameterization, params}} object; got {type(spec).__name__}"
            )
        if gait.dim != dim:
            raise InputError(f"gait has dim {gait.dim}, the shape space has dim {dim}")
    except InputError as exc:
        raise InputError(str(exc), field="gait") from None
    return gait
