"""The Fourier basis used throughout gaitlab, and Fourier-order selection by cross-validation over cycles.

Column order (one for every series in the package: the limit cycle, the phase corrections, the connection's
and the metric's smoothing across phase, and the ``gaits.Fourier`` parameterization): column 0 is the
constant, columns 2n-1 and 2n the cosine and sine of harmonic n,

    f(phi) = c_0 + sum_{n=1}^{K} (c_{2n-1} cos n phi + c_{2n} sin n phi),   2K + 1 columns.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt


def fourier_design(phi: npt.ArrayLike, order: int) -> np.ndarray:
    """Fourier design matrix (..., 2*order+1): [1, cos phi, sin phi, ..., cos K phi, sin K phi]."""
    phi = np.asarray(phi, dtype=float)
    n = np.arange(1, order + 1)
    angles = phi[..., None] * n
    out = np.empty(phi.shape + (2 * order + 1,))
    out[..., 0] = 1.0
    out[..., 1::2] = np.cos(angles)
    out[..., 2::2] = np.sin(angles)
    return out


def fourier_derivative_design(phi: npt.ArrayLike, order: int) -> np.ndarray:
    """d/dphi of `fourier_design`: [0, -sin phi, cos phi, ..., -K sin K phi, K cos K phi]."""
    phi = np.asarray(phi, dtype=float)
    n = np.arange(1, order + 1)
    angles = phi[..., None] * n
    out = np.empty(phi.shape + (2 * order + 1,))
    out[..., 0] = 0.0
    out[..., 1::2] = -n * np.sin(angles)
    out[..., 2::2] = n * np.cos(angles)
    return out


def fourier_design_by_recurrence(phi: npt.ArrayLike, order: int) -> np.ndarray:
    """`fourier_design` of phi with cos n phi + i sin n phi by repeated multiplication with e^{i phi} (one
    complex exponential per sample instead of 2 * order cosines and sines). Agrees with the direct design to
    about order x 1e-16 (rounding accumulated over the products), so it serves cross-validation, whose
    outcome is an order, not evaluation."""
    phi = np.asarray(phi, dtype=float)
    z = np.exp(1j * phi)
    powers = np.empty((order,) + phi.shape, dtype=complex)  # harmonic first: each product is contiguous
    if order:
        powers[0] = z
        for k in range(1, order):
            np.multiply(powers[k - 1], z, out=powers[k])
    X = np.empty(phi.shape + (2 * order + 1,))
    X[..., 0] = 1.0
    X[..., 1::2] = np.moveaxis(powers.real, 0, -1)
    X[..., 2::2] = np.moveaxis(powers.imag, 0, -1)
    return X


def fold_labels(groups: np.ndarray, n_folds: int) -> np.ndarray:
    """Contiguous blocks of whole cycles as folds (limits leakage from slowly correlated noise)."""
    _, inverse = np.unique(groups, return_inverse=True)
    n_groups = inverse.max() + 1
    return (inverse * n_folds) // n_groups


def leading_blocks(G: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """(len(sizes), ..., P, P): for each size p, the leading p x p blocks of the Gram matrices G (..., P, P)
    plus a relative ridge of 1e-10 trace / p (rank-deficient Gram matrices of high orders / few samples),
    padded with the identity beyond p. Solving with (or inverting) the
    padded matrix solves with (inverts) the block alone, so the nested designs of every Fourier order
    (the leading 2k+1 columns of the largest) are solved in one batched call."""
    P = G.shape[-1]
    inside = np.arange(P) < np.asarray(sizes)[:, None]  # (sizes, P)
    lead = (slice(None),) + (None,) * (G.ndim - 2)
    A = np.where((inside[:, :, None] & inside[:, None, :])[lead], G[None], 0.0)
    trace = np.moveaxis(  # each block's trace
        np.cumsum(np.diagonal(G, axis1=-2, axis2=-1), axis=-1)[..., np.asarray(sizes) - 1], -1, 0
    )
    shift = (1e-10 * trace / np.asarray(sizes).reshape((-1,) + (1,) * (G.ndim - 2)))[..., None]
    idx = np.arange(P)
    A[..., idx, idx] += np.where(inside[lead], shift, 1.0)
    return A


def fold_grams(X: np.ndarray, Y: np.ndarray, folds: np.ndarray, n_folds: int, weights: np.ndarray | None):
    """Per-fold X^T W X (F,p,p), X^T W Y (F,p,m), sum W Y^2 (F,m), sum W (F,)."""
    w = np.ones(len(X)) if weights is None else weights
    p, m = X.shape[1], Y.shape[1]
    G = np.zeros((n_folds, p, p))
    B = np.zeros((n_folds, p, m))
    YY = np.zeros((n_folds, m))
    W = np.zeros(n_folds)
    for f in range(n_folds):  # loop over folds only; each fold product is vectorized over samples
        sel = folds == f
        Xf, Yf, wf = X[sel], Y[sel], w[sel]
        Xw = Xf * wf[:, None]
        G[f] = Xw.T @ Xf
        B[f] = Xw.T @ Yf
        YY[f] = wf @ (Yf**2)
        W[f] = wf.sum()
    return G, B, YY, W


def smallest_adequate(fold_errors: np.ndarray) -> int:
    """One-standard-error rule: the smallest order whose mean held-out error is within one standard error
    (over folds) of the best order's."""
    mean = fold_errors.mean(axis=1)
    best = int(np.nanargmin(mean))
    n_folds = fold_errors.shape[1]
    se = fold_errors[best].std(ddof=1) / np.sqrt(n_folds) if n_folds > 1 else 0.0
    return int(np.flatnonzero(mean <= mean[best] + se)[0])


def select_order(
    phi: np.ndarray,
    Y: np.ndarray,
    groups: np.ndarray,
    max_order: int,
    n_folds: int = 5,
    weights: np.ndarray | None = None,
    min_order: int = 0,
) -> tuple[int, np.ndarray]:
    """Fourier order in [min_order, max_order] for Y ~ series(phi) by cross-validation, folds being contiguous
    blocks of whole cycles (`groups`), with the one-standard-error rule.  Returns (order, mean cv error per
    order, NaN below min_order)."""
    Y = Y.reshape(len(Y), -1)
    folds = fold_labels(groups, n_folds)
    n_folds = int(folds.max()) + 1
    errors = np.full((max_order + 1, n_folds), np.nan)
    if n_folds < 2:  # one cycle: nothing to hold out
        return min_order, errors.mean(axis=1)
    X = fourier_design_by_recurrence(phi, max_order)
    G, B, YY, W = fold_grams(X, Y, folds, n_folds, weights)
    scale = np.maximum(Y.var(axis=0), 1e-300)
    # every order at once: order k's training system is the leading 2k+1 block, padded with the identity
    sizes = 2 * np.arange(min_order, max_order + 1) + 1
    inside = np.arange(2 * max_order + 1) < sizes[:, None]  # (orders, P)
    rhs = np.where(inside[:, None, :, None], (B.sum(0) - B)[None], 0.0)
    beta = np.linalg.solve(leading_blocks(G.sum(0) - G, sizes), rhs)  # (orders, F, P, m), zero beyond each order
    sse = YY - 2 * np.einsum("kfpm,fpm->kfm", beta, B) + np.einsum("kfpm,kfpm->kfm", beta, G @ beta)
    with np.errstate(divide="ignore", invalid="ignore"):
        errors[min_order:] = np.sum(sse / scale, axis=-1) / W
    errors[~np.isfinite(errors).all(axis=1)] = np.nan  # an order some fold cannot be held out for (few cycles)
    if np.isnan(errors).all():
        return min_order, errors.mean(axis=1)
    return smallest_adequate(errors), errors.mean(axis=1)
