"""A measured cost that need not be a quadratic form: a Finsler metric fitted from a power column.

A body whose power is homogeneous of degree k in the shape velocity (gaitlab.exponent) has the cost rate
``F(r, r_dot) = P^(1/k)``, homogeneous of degree 1 and even in r_dot, and the time at unit power
``s = integral F dt``. Only at k = 2 (viscous drag, eq. 2) is ``F^2 = P^(2/k)`` a quadratic form
``r_dot^T M(r) r_dot``; under a drag law of exponent k != 2 (gaitlab.bodies) ``F^2`` is a 2-homogeneous
function of r_dot whose level sets are not ellipsoids, and a quadratic form fitted over the exploration
noise's spread of velocities (about 0.4 of the gait's own speed in the simulator) averages its curvature
over directions.

FinslerMetricRegression fits (one regression over every sample, as metric.ShapeMetricRegression)

    F^2(r, r_dot) = r_dot^T M(r) r_dot + Q(r, r_dot) / N(r_dot),

``M(r) = sum_b m_b(r - c) M_b`` as ShapeMetricRegression's, ``Q`` a quartic form in r_dot whose
coefficients are polynomials of degree ``quartic_degree`` in the shape offset, and ``N(r_dot) = r_dot^T N_0
r_dot`` a fixed positive definite form (the constant quadratic fit of the same data, its eigenvalues
floored): a rational, even, 2-homogeneous family that contains every quadratic form (Q = 0) and adds the
fourth harmonic of the direction dependence. It is linear in its coefficients, so it is fitted by ridge
least squares on ``P^(2/k)`` (the measured cost's target), and the held-out error of contiguous blocks
chooses the degree of M, whether Q enters (``quartic_degree`` None = chosen, like the ridge), and the
ridge; on a body whose power is a quadratic form the choice falls on Q = 0 or a negligible Q
(tests/test_finsler.py).

The cost along a gait uses the Finsler metric's fundamental tensor at the cycle's own velocity direction,

    g(r, u) = (1/2) d^2 F^2 / d r_dot^2 at r_dot = u = theta'(phi),

which is homogeneous of degree 0 in u, satisfies u^T g u = F^2(u) (Euler) and g u = (1/2) dF^2/dr_dot, and
whose derivative in u vanishes along u (the Cartan tensor C_ijk u^k = 0). So the quadratic cost
``sqrt(dr^T g dr)`` of gaitlab.efficiency, with g and its shape derivative dg/dr at the fitted cycle
(``coefficients``), has the value and the exact gradient of ``integral F dt`` at the cycle itself, and a
second-order error for gaits near it: the metric.PowerLawCost over this regression is the Finsler cost of
the local model, with no change to the efficiency's code.
"""

from __future__ import annotations

import copy
from functools import cache
from itertools import combinations_with_replacement, permutations

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import LinAlgError, cho_solve, cholesky
from threadpoolctl import threadpool_limits

from gaitlab.errors import InputError
from gaitlab.metric import (
    MetricCoefficients,
    ShapeMetricRegression,
    _upper,
    monomial_derivatives,
    monomial_values,
    shape_monomials,
)

__all__ = [
    "METRIC_FORMS",
    "FinslerMetricRegression",
    "measured_metric",
    "quartic_monomials",
    "quartic_tensor",
    "rational_hessian",
]


@cache
def quartic_monomials(d: int) -> tuple[tuple[int, int, int, int], ...]:
    """The degree-4 monomials of a d-vector as sorted index tuples (330 for d = 8)."""
    return tuple(combinations_with_replacement(range(d), 4))


@cache
def _quartic_spread(d: int) -> NDArray:
    """S (q, d^4): the symmetric tensor T = c @ S of the quartic form sum_a c_a u^a (T[u, u, u, u] = Q(u))."""
    monomials = quartic_monomials(d)
    S = np.zeros((len(monomials), d**4))
    for a, m in enumerate(monomials):
        perms = set(permutations(m))
        for p in perms:
            S[a, np.ravel_multi_index(p, (d,) * 4)] = 1.0 / len(perms)
    return S


def quartic_tensor(coefficients: NDArray, d: int) -> NDArray:
    """Symmetric tensors (..., d, d, d, d) of quartic forms with monomial coefficients (..., q)."""
    return (coefficients @ _quartic_spread(d)).reshape(coefficients.shape[:-1] + (d,) * 4)


def _quartic_values(u: NDArray, d: int) -> NDArray:
    """u^a (..., q) for the quartic monomials a."""
    idx = np.array(quartic_monomials(d))
    return u[..., idx[:, 0]] * u[..., idx[:, 1]] * u[..., idx[:, 2]] * u[..., idx[:, 3]]


def rational_hessian(T: NDArray, N0: NDArray, u: NDArray) -> NDArray:
    """Hessian (..., d, d) in u of Q(u) / N(u), Q = T[u, u, u, u] (T (..., d, d, d, d) symmetric), N = u^T N0 u:
    d^2 Q / N - (dQ dN^T + dN dQ^T) / N^2 - Q d^2 N / N^2 + 2 Q dN dN^T / N^3, with dQ = 4 T[u, u, u, .],
    d^2 Q = 12 T[u, u, ., .], dN = 2 N0 u, d^2 N = 2 N0."""
    T2 = np.einsum("...ijkl,...i,...j->...kl", T, u, u)
    T3 = np.einsum("...kl,...k->...l", T2, u)
    Q = np.einsum("...l,...l->...", T3, u)
    dQ, d2Q = 4.0 * T3, 12.0 * T2
    dN = 2.0 * u @ N0
    N = 0.5 * np.einsum("...i,...i->...", dN, u)[..., None, None]
    Q = Q[..., None, None]
    outer = dQ[..., :, None] * dN[..., None, :]
    return (
        d2Q / N
        - (outer + np.swapaxes(outer, -1, -2)) / N**2
        - Q * 2.0 * N0 / N**2
        + 2.0 * Q * (dN[..., :, None] * dN[..., None, :]) / N**3
    )


class FinslerMetricRegression(ShapeMetricRegression):
    """F^2 = P^(2/k) as r_dot^T M(r) r_dot + Q(r, r_dot) / N(r_dot), one ridge regression over every sample
    (module docstring), and its fundamental tensor along the cycle as the metric of the cost.

    Settings as ShapeMetricRegression's, plus ``quartic_degree``: the degree in the shape offset of Q's
    coefficients, or None to choose among ``quartic_degrees`` (-1 = no Q: today's quadratic form) by the
    held-out error; a candidate whose unknowns exceed a third of the samples or MAX_UNKNOWNS is skipped. The
    ridges are tried from the strongest down and the scan of a degree stops once every candidate's held-out
    error has risen twice (taken to be unimodal in the ridge); one Cholesky factor per fold and ridge serves
    the nested candidates of a degree (about the CPU of ShapeMetricRegression's fit at 9 links: 4-5 s
    against 3-4 s for a 30-cycle trial).
    Learned as ShapeMetricRegression's (``coef_`` are M's), plus ``quartic_degree_`` (-1: Q = 0),
    ``quartic_coef_`` (q, nb_Q), ``norm_matrix_`` N_0 (d, d), ``heldout_quadratic_r2_`` (the best held-out
    R^2 with Q = 0, for comparison); ``heldout_errors_`` is keyed by (degree, quartic_degree, ridge).
    """

    def __init__(
        self,
        degree: int | None = None,
        ridge: float | None = None,
        degrees: tuple = (1, 2, 3, 4),
        blocks: int = 3,
        quartic_degree: int | None = None,
        quartic_degrees: tuple = (-1, 0, 1),
    ) -> None:
        super().__init__(degree, ridge, degrees, blocks)
        self.quartic_degree = quartic_degree
        self.quartic_degrees = quartic_degrees

    # ------------------------------------------------------------------------------------- design
    def _quartic_design(self, r: NDArray, r_dot: NDArray, monomials: list) -> NDArray:
        d = r.shape[-1]
        N = np.einsum("...i,ij,...j->...", r_dot, self.norm_matrix_, r_dot)
        ratio = _quartic_values(r_dot, d) / np.where(N > 0, N, 1.0)[..., None]  # 0 at rest (Q and N vanish)
        basis = monomial_values(r - self.center_, monomials)
        return (basis[..., :, None] * ratio[..., None, :]).reshape(r.shape[:-1] + (-1,))  # (b, a), b outer

    def _allowed(self, unknowns: int, n: int) -> bool:
        return unknowns * self.PER_UNKNOWN <= n and unknowns <= self.MAX_UNKNOWNS

    def _full_design(self, r: NDArray, r_dot: NDArray, monomials: list, quartic: list | None) -> NDArray:
        X = self._design(r, r_dot, monomials)
        return X if quartic is None else np.concatenate([X, self._quartic_design(r, r_dot, quartic)], axis=-1)

    def _norm_matrix(self, r_dot: NDArray, y: NDArray) -> NDArray:
        """N_0: the constant quadratic form fitted to y, eigenvalues floored at 1e-3 of the largest (or the
        identity scaled to the data when the fit has no positive eigenvalue)."""
        d = r_dot.shape[-1]
        i, j, mult = _upper(d)
        X = r_dot[:, i] * r_dot[:, j] * mult
        upper = np.linalg.lstsq(X, y, rcond=None)[0]
        N0 = np.zeros((d, d))
        N0[i, j] = upper
        N0[j, i] = upper
        w, V = np.linalg.eigh(N0)
        if w.max() <= 0:
            return np.eye(d) * max(float(np.mean(y) / max(np.mean(np.sum(r_dot**2, axis=1)), 1e-300)), 1e-300)
        return (V * np.maximum(w, 1e-3 * w.max())) @ V.T

    # ---------------------------------------------------------------------------------------- fit
    def fit(self, phase, r, r_dot, power, cycle, groups=None, units=None) -> FinslerMetricRegression:
        """As ShapeMetricRegression.fit (power: the cost's target P^(2/k)); BLAS single-threaded, as in
        LocalModel.fit (the many mid-sized factorizations are several times slower multi-threaded on a
        shared machine)."""
        with threadpool_limits(limits=1, user_api="blas"):
            return self._fit(r, r_dot, power, cycle, units)

    def _fit(self, r, r_dot, power, cycle, units) -> FinslerMetricRegression:
        r = np.asarray(r, dtype=float)
        r_dot = np.asarray(r_dot, dtype=float)
        y = np.asarray(power, dtype=float).ravel()
        if r.ndim != 2 or r_dot.shape != r.shape or y.size != r.shape[0]:
            raise InputError(f"FinslerMetricRegression: r {r.shape}, r_dot {r_dot.shape}, power {y.shape} disagree")
        n, d = r.shape
        degrees = (self.degree,) if self.degree is not None else tuple(self.degrees)
        quartics = (self.quartic_degree,) if self.quartic_degree is not None else tuple(self.quartic_degrees)
        for name, values, low in (("degrees", degrees, 0), ("quartic degrees", quartics, -1)):
            if not values or any(isinstance(k, bool) or int(k) != k or k < low for k in values):
                raise InputError(f"FinslerMetricRegression: {name} must be integers >= {low}; got {values!r}")
        ridges = (self.ridge,) if self.ridge is not None else self.RIDGE_GRID
        if any(not np.isfinite(lam) or lam < 0 for lam in ridges):
            raise InputError(f"FinslerMetricRegression: ridge must be >= 0; got {self.ridge!r}")
        t, q = d * (d + 1) // 2, len(quartic_monomials(d))

        def unknowns(degree: int, qd: int) -> int:
            return t * len(shape_monomials(degree, d)) + (q * len(shape_monomials(qd, d)) if qd >= 0 else 0)

        candidates = {
            int(deg): sorted(int(qd) for qd in quartics if self._allowed(unknowns(int(deg), int(qd)), n))
            for deg in degrees
        }
        candidates = {deg: qds for deg, qds in candidates.items() if qds}
        if not candidates:
            raise InputError(
                f"FinslerMetricRegression: {n} samples are too few for degree {min(degrees)} at d = {d} (or its "
                f"unknowns exceed {self.MAX_UNKNOWNS})"
            )
        self._set_axes(r)  # the identity: Q and M in the shape's own coordinates
        self.dim_, self.cycle_ = d, cycle
        self.norm_matrix_ = self._norm_matrix(r_dot, y)
        folds = [slice(int(f[0]), int(f[-1]) + 1) for f in np.array_split(np.arange(n), max(int(self.blocks), 2))]
        sst = float(np.sum((y - y.mean()) ** 2)) or 1.0
        errors: dict = {}
        best, best_system = None, None
        for degree, qds in candidates.items():
            # the candidates of one degree are nested designs (Q's columns after M's, by shape monomial), so
            # one Cholesky factor per fold and ridge serves them all: a leading block of the factor is the
            # factor of the leading block
            monomials = shape_monomials(degree, d)
            top = shape_monomials(qds[-1], d) if qds[-1] >= 0 else None
            X, scale, G, b, G_all, b_all = self._fold_systems(self._full_design(r, r_dot, monomials, top), y, folds)
            lowest, rises = dict.fromkeys(qds, np.inf), dict.fromkeys(qds, 0)
            for lam in sorted(ridges, reverse=True):  # from the strongest ridge down, while some error falls
                sse = dict.fromkeys(qds, 0.0)
                for k, f in enumerate(folds):
                    solve = _nested_ridge_solver(G_all - G[k], b_all - b[k], lam * (n - (f.stop - f.start)))
                    for qd in qds:
                        p = unknowns(degree, qd)
                        sse[qd] += float(np.sum((X[f, :p] @ solve(p) - y[f]) ** 2))
                for qd in qds:
                    p = unknowns(degree, qd)
                    errors[(degree, qd, float(lam))] = sse[qd] / sst
                    rises[qd] = rises[qd] + 1 if sse[qd] / sst >= lowest[qd] else 0
                    lowest[qd] = min(lowest[qd], sse[qd] / sst)
                    if best is None or sse[qd] / sst < best[0]:
                        quartic = shape_monomials(qd, d) if qd >= 0 else None
                        best = (sse[qd] / sst, degree, qd, float(lam), monomials, quartic, X[:, :p], scale[:p])
                        best_system = (G_all[:p, :p], b_all[:p])
                if all(count >= 2 for count in rises.values()):
                    break  # the held-out error is taken to be unimodal in the ridge: two rises end the scan
        assert best is not None and best_system is not None  # some candidate is allowed
        err, self.degree_, self.quartic_degree_, self.ridge_, self.monomials_, quartic, X, scale = best
        G_all, b_all = best_system
        self.quartic_monomials_ = quartic or []
        H = G_all + max(self.ridge_, 1e-14) * n * np.eye(G_all.shape[0])
        beta_s = np.linalg.solve(H, b_all)
        self._set_coefficients(beta_s / scale)
        self.heldout_errors_, self.heldout_r2_ = errors, 1.0 - err
        quadratic = [e for (_, qd, _), e in errors.items() if qd < 0]
        self.heldout_quadratic_r2_ = 1.0 - min(quadratic) if quadratic else None
        self._set_residuals_and_influence(X, y, beta_s, H, scale, units)
        se = np.sqrt(np.sum(self.influence_[:, : self.coef_.size] ** 2, axis=0)).reshape(t, -1)
        self._diagnose(se, "the fitted fundamental tensor")
        return self

    def _set_coefficients(self, beta: NDArray) -> None:
        t = self.dim_ * (self.dim_ + 1) // 2
        m = t * len(self.monomials_)
        self.coef_ = beta[:m].reshape(t, len(self.monomials_))
        q = len(quartic_monomials(self.dim_))
        self.quartic_coef_ = beta[m:].reshape(-1, q).T if self.quartic_monomials_ else None  # (q, nb_Q)

    # ------------------------------------------------------------------------------- evaluation
    def finsler_square(self, r: NDArray, r_dot: NDArray) -> NDArray:
        """F^2(r, r_dot) (...,): the fitted P^(2/k)."""
        r, r_dot = np.asarray(r, dtype=float), np.asarray(r_dot, dtype=float)
        value = np.einsum("...i,...ij,...j->...", r_dot, self.metric(r), r_dot)
        if self.quartic_coef_ is None:
            return value
        d = self.dim_
        N = np.einsum("...i,ij,...j->...", r_dot, self.norm_matrix_, r_dot)
        c = monomial_values(r - self.center_, self.quartic_monomials_) @ self.quartic_coef_.T  # (..., q)
        Q = np.einsum("...a,...a->...", c, _quartic_values(r_dot, d))
        return value + np.divide(Q, N, out=np.zeros_like(Q), where=N > 0)

    def predict(self, phase, r, r_dot) -> NDArray:
        """F^2 (...,) at each sample (phase is not used)."""
        return self.finsler_square(r, r_dot)

    def fundamental_tensor(self, r: NDArray, u: NDArray) -> tuple[NDArray, NDArray]:
        """g = (1/2) d^2 F^2 / d r_dot^2 at (r, u) (..., d, d) and its shape derivative (..., d, d, d)
        (last axis d / d r_k): M(r) plus the Hessian of Q / N."""
        r, u = np.asarray(r, dtype=float), np.asarray(u, dtype=float)
        g, dg = self.metric(r), self.metric_derivative(r)
        if self.quartic_coef_ is None:
            return g, dg
        d = self.dim_
        x = r - self.center_
        T = quartic_tensor(monomial_values(x, self.quartic_monomials_) @ self.quartic_coef_.T, d)
        g = g + 0.5 * rational_hessian(T, self.norm_matrix_, u)
        dc = np.einsum("...bk,ab->...ka", monomial_derivatives(x, self.quartic_monomials_), self.quartic_coef_)
        if np.any(dc):
            dT = quartic_tensor(dc, d)  # (..., k, d, d, d, d)
            dg = dg + np.moveaxis(0.5 * rational_hessian(dT, self.norm_matrix_, u[..., None, :]), -3, -1)
        return g, dg

    def coefficients(self, phi: NDArray) -> MetricCoefficients:
        """The fundamental tensor and its shape derivative at the cycle, g(theta(phi), theta'(phi))."""
        phi = np.asarray(phi, dtype=float)
        g, dg = self.fundamental_tensor(self.cycle_.shape(phi), self.cycle_.derivative(phi))
        return MetricCoefficients(M=g, dM=dg)

    def at(self, r: NDArray, phi: NDArray | None = None) -> MetricCoefficients:
        """The fundamental tensor and its shape derivative at the shape r in the cycle's direction at phi."""
        if phi is None:
            raise InputError("FinslerMetricRegression.at needs the phase phi (the cycle's direction)")
        g, dg = self.fundamental_tensor(r, self.cycle_.derivative(np.asarray(phi, dtype=float)))
        return MetricCoefficients(M=g, dM=dg)

    def metric_at(self, r: NDArray, phi: NDArray | None = None) -> NDArray:
        """g(r, theta'(phi)): the fundamental tensor at the shape r in the cycle's direction at phi."""
        if phi is None:
            raise InputError("FinslerMetricRegression.metric_at needs the phase phi (the cycle's direction)")
        return self.fundamental_tensor(r, self.cycle_.derivative(np.asarray(phi, dtype=float)))[0]

    def replicates(self, weights: NDArray, exact: bool = False) -> list:
        """As ShapeMetricRegression.replicates, M's and Q's coefficients moved together."""
        self._check()
        if exact:
            raise InputError("FinslerMetricRegression: exact replicates (a re-solve per replicate) are not implemented")
        weights = np.asarray(weights, dtype=float)
        if weights.ndim != 2 or weights.shape[1] != self.n_units_:
            raise InputError(f"replicate weights must have shape (B, {self.n_units_}); got {weights.shape}")
        beta = np.concatenate([self.coef_.ravel(), [] if self.quartic_coef_ is None else self.quartic_coef_.T.ravel()])
        out = []
        for shift in (weights - 1.0) @ self.influence_:
            rep = copy.copy(self)
            rep._set_coefficients(beta + shift)
            out.append(rep)
        return out

    def summary(self) -> dict:
        out = super().summary()
        out.update(
            regression="Finsler (one regression of P^(2/k) on r_dot r_dot m(r - c) and quartic(r_dot) m(r - c) / N)",
            unknowns=int(self.coef_.size + (0 if self.quartic_coef_ is None else self.quartic_coef_.size)),
            quartic_degree=int(self.quartic_degree_),
            heldout_quadratic_r2=self.heldout_quadratic_r2_,
        )
        return out


def _nested_ridge_solver(G: NDArray, b: NDArray, penalty: float):
    """p -> the ridge solution (G_pp + penalty I)^-1 b_p of the leading p unknowns, from one Cholesky factor of
    G + penalty I (an eigendecomposition per p when it is not numerically positive definite)."""
    H = G + max(penalty, 1e-14) * np.eye(G.shape[0])
    try:
        L = cholesky(H, lower=True, check_finite=False)
    except LinAlgError:

        def by_eigen(p: int) -> NDArray:
            w, V = np.linalg.eigh(H[:p, :p])
            return V @ ((V.T @ b[:p]) / np.maximum(w, 1e-300))

        return by_eigen
    return lambda p: cho_solve((L[:p, :p], True), b[:p], check_finite=False)


METRIC_FORMS = ("quadratic", "finsler")  # the measured cost's forms, by name (LocalModel(metric=...))


def measured_metric(form: str) -> ShapeMetricRegression:
    """An unfitted regression of the measured cost by name: "quadratic" (metric.ShapeMetricRegression,
    r_dot^T M(r) r_dot) or "finsler" (FinslerMetricRegression); InputError naming the forms otherwise."""
    name = form.strip().lower() if isinstance(form, str) else form
    if name == "quadratic":
        return ShapeMetricRegression()
    if name == "finsler":
        return FinslerMetricRegression()
    raise InputError(f"metric must be one of {', '.join(METRIC_FORMS)} (or a metric regression); got {form!r}")
