"""The connection's second derivative in a few directions of gait space (the headroom's curvature, issue 13).

Eq. 12 is first order in the offset delta = r - theta(phi): along a gait theta + s w(phi) it misses
1/2 s^2 d2A[w, w] r_dot, the curvature of the efficiency that bounds how far a gait can gain (at the 9-link
optimum the first-order model's curvature along the headroom's ray was a third of the truth's:
benchmarks/RESULTS.md, ## Score calibration). Estimating every second derivative is d^2 (d + 1) / 2 more
unknowns per output and phase bin; the headroom needs them only in the span of the few directions that carry
it, W(phi) = [w_1 .. w_k] (d, k), which is k (k + 1) / 2 column families of d columns each.

After the first fit the per-phase regression of eq. 13 (gaitlab.connection, its bins, window, smoothing order
and ridge) is repeated with the families a_i a_j r_dot (i <= j), a = (W^T P W)^-1 W^T P delta the offset's
coordinates in W (P = S^-1, S the bin's second moment of delta: the radial companions' metric), whose
coefficients are K_ij = (1 / 2 if i = j else 1) d2A[w_i, w_j] (3, d) for a body whose motion is A(r) r_dot.
The radial companions take the rest of the offset, q_perp = delta^T P delta - a^T (W^T P W) a, so they vanish
on the directions' span, where the families alone carry the second order: for Gaussian offsets a and the
P-orthogonal rest are independent, so an omitted second derivative across them is orthogonal to the families.
``CurvedField`` adds sum_ij a_i a_j K_ij dr to a ModelField's segment motion (and its derivatives).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gaitlab.connection import (
    BinnedFit,
    bin_precision,
    connection_features,
    fit_binned_regression,
    interpolate_bins,
    min_cycles,
)
from gaitlab.errors import InputError


def _coordinates(delta: NDArray, W: NDArray, P: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """(a (..., k), q_perp (...), dual (..., k, d)) of offsets delta (..., d) in directions W (..., d, k)
    under the metric P (..., d, d): a = dual delta with dual = (W^T P W)^-1 W^T P, each direction first
    scaled to unit length in P (a in units of the noise's spread at that phase: where a gait direction
    barely moves the shape, a stays bounded and the Fourier-smoothed K carries no 1 / |w|^2)."""
    W = W / np.sqrt(np.einsum("...ik,...ij,...jk->...k", W, P, W))[..., None, :]
    PW = P @ W
    gram = np.swapaxes(W, -1, -2) @ PW
    dual = np.linalg.solve(gram, np.swapaxes(PW, -1, -2))
    a = np.einsum("...kd,...d->...k", dual, delta)
    q = np.einsum("...i,...ij,...j->...", delta, P, delta)
    return a, q - np.einsum("...i,...ij,...j->...", a, gram, a), dual


def _pairs(k: int) -> tuple[NDArray, NDArray]:
    return np.triu_indices(k)


@dataclass(frozen=True)
class DirectionalCurvature:
    """The fitted second-order families (``fit_directional_curvature``): K_ij(phi) (3, d) per pair i <= j of
    the directions ``direction(phi) -> W (..., d, k)`` (each scaled to unit length in the bin's P,
    ``_coordinates``), at phase phi from the regression's Fourier series."""

    fit: BinnedFit
    start: int  # first column of the families in the design
    dim: int
    k: int
    direction: Callable[[NDArray], NDArray]
    precision: NDArray  # (M, d, d) the bins' P = S^-1

    def coefficients(self, phi: NDArray) -> NDArray:
        """K (..., pairs, 3, d) at phase phi, pairs in np.triu_indices(k) order."""
        n = _pairs(self.k)[0].size
        block = self.fit.at(phi)[..., self.start : self.start + n * self.dim, :]  # (..., pairs * d, 3)
        return np.swapaxes(block.reshape(block.shape[:-2] + (n, self.dim, 3)), -1, -2)

    def second_order(self, phi: NDArray, delta: NDArray) -> NDArray:
        """sum_{i<=j} a_i a_j K_ij (..., 3, d) at phases phi (...,) and offsets delta (..., d): the second-order
        term's matrix on r_dot (1/2 d2A[delta, delta] for an offset in the directions' span)."""
        P = interpolate_bins(self.precision, phi)
        a, _, _ = _coordinates(delta, np.asarray(self.direction(phi), dtype=float), P)
        i, j = _pairs(self.k)
        return np.einsum("...n,...nai->...ai", a[..., i] * a[..., j], self.coefficients(phi))


def fit_directional_curvature(
    model: Any, phase: NDArray, r: NDArray, r_dot: NDArray, xi: NDArray, direction: Callable[[NDArray], NDArray]
) -> DirectionalCurvature:
    """Repeat the fitted model's connection regression (its bins, window, smoothing order and ridge) with the
    second-order families of ``direction`` (phi (M,) -> W (M, d, k)) added (module docstring). The families are
    held by the ridge alone (not by the radial companions' prior)."""
    con, cycle = model.connection_, model.cycle_
    d = r.shape[1]
    rate = float(cycle.phase_rate_)
    probe = np.asarray(direction(np.zeros(1)), dtype=float)
    if probe.ndim != 3 or probe.shape[1] != d:
        raise InputError(f"direction must map phases (M,) to (M, {d}, k) shape-space directions; got {probe.shape}")
    k = probe.shape[2]
    i, j = _pairs(k)
    base = 1 + 2 * d + d * d
    store: dict = {}

    def design(centres: NDArray, m_idx: NDArray, n_idx: NDArray) -> NDArray:
        theta = cycle.shape(centres)[m_idx]
        delta = r[n_idx] - theta
        delta_dot = r_dot[n_idx] - cycle.derivative(centres)[m_idx] * rate
        P = bin_precision(delta, m_idx, centres.size)
        store["precision"] = P
        W = np.asarray(direction(centres), dtype=float)
        a, q_perp, _ = _coordinates(delta, W[m_idx], P[m_idx])
        X = connection_features(delta, delta_dot)
        families = ((a[:, i] * a[:, j])[:, :, None] * r_dot[n_idx][:, None, :]).reshape(len(n_idx), -1)
        return np.concatenate([X, families, X[:, : 1 + 2 * d] * q_perp[:, None]], axis=1)

    fit = fit_binned_regression(
        phase,
        np.asarray(xi, dtype=float),
        design,
        base + 1,  # the connection's own count: its bins passed this check
        phase_bins=int(con.phase_bins_.size),
        window=float(con.window_),
        smoothing_order=int(con.smoothing_order_),
        ridge=float(con.ridge_),
        groups=None,
        target_per_unknown=con.TARGET_PER_UNKNOWN,
        min_per_unknown=con.MIN_PER_UNKNOWN,
        min_cycles=min_cycles(d),
        label=f"directional curvature (d={d}, k={k})",
        diagnostics=False,
        radial=1 + 2 * d,
    )
    return DirectionalCurvature(fit, base, d, k, direction, store["precision"])


class CurvedField:
    """A ModelField (offset 0) plus the directional second-order term: segment motion
    xi_k + sum_{i<=j} a_i a_j K_ij dr_k, a the segment offset's coordinates in W(phi) (module docstring);
    the cost is the field's."""

    def __init__(self, field: Any, curvature: DirectionalCurvature):
        if getattr(field, "offset", 0.0) != 0.0:
            raise InputError("CurvedField: the field's phase offset must be 0 (model phase)")
        self.field = field
        self.curvature = curvature
        self.dim = field.dim
        self.offset = 0.0
        self._grid: dict = {}

    def metric(self, r_mid: NDArray, phi_mid: NDArray, derivatives: bool = True):
        return self.field.metric(r_mid, phi_mid, derivatives)

    def mix(self, xi: NDArray) -> NDArray:
        return self.field.mix(xi)

    def mix_adjoint(self, weights: NDArray) -> NDArray:
        return self.field.mix_adjoint(weights)

    def cycle_cost(self, r_mid: NDArray, dr: NDArray, phi_mid: NDArray, dphi: NDArray, derivatives: bool = True):
        return self.field.cycle_cost(r_mid, dr, phi_mid, dphi, derivatives)

    def _at(self, phi_mid: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        key = phi_mid.tobytes()
        if key not in self._grid:
            cur = self.curvature
            W = np.asarray(cur.direction(phi_mid), dtype=float)
            P = interpolate_bins(cur.precision, phi_mid)
            _, _, dual = _coordinates(np.zeros(W.shape[:-1]), W, P)
            theta = np.asarray(self.field.model.cycle_.shape(phi_mid), dtype=float)
            self._grid = {key: (theta, dual, cur.coefficients(phi_mid))}
        return self._grid[key]

    def steps(self, r_mid: NDArray, dr: NDArray, phi_mid: NDArray, dphi: NDArray, derivatives: bool = True):
        xi, dxi_dr, dxi_ddr = self.field.steps(r_mid, dr, phi_mid, dphi, derivatives)
        theta, dual, K = self._at(phi_mid)  # (K, d), (K, k, d), (K, pairs, 3, d)
        i, j = _pairs(self.curvature.k)
        a = np.einsum("kpd,...kd->...kp", dual, r_mid - theta)
        Kdr = np.einsum("knai,...ki->...kna", K, dr)  # (..., K, pairs, 3)
        xi = xi + np.einsum("...kn,...kna->...ka", a[..., i] * a[..., j], Kdr)
        if not derivatives:
            return xi, None, None
        # d(a_i a_j) / d r_mid = a_j dual_i + a_i dual_j
        da = a[..., j, None] * dual[:, i] + a[..., i, None] * dual[:, j]  # (..., K, pairs, d)
        dxi_dr = dxi_dr + np.einsum("...kna,...knd->...kad", Kdr, da)
        dxi_ddr = dxi_ddr + np.einsum("...kn,knai->...kai", a[..., i] * a[..., j], K)
        return xi, dxi_dr, dxi_ddr
