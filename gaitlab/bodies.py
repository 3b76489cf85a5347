"""Swimmers that are only nearly geometric: the simulator's departures from the ideal swimmer, each with its
own true cycle evaluation so the true optimum of the modified body stays computable (DESIGN, "Simulator").

``Departures`` groups the settings (all defaults = today's ideal viscous swimmer exactly):

- ``drag_exponent`` k: resistive force per unit length ``-c |v|^(k-2) v`` on each velocity component of a
  link in its own frame (``c = c_t`` along the link, ``c_n`` across it; k = 2 is resistive force theory,
  k = 3 quadratic (Morison) drag). The net force and torque vanish, which is the stationarity of the convex
  dissipation potential ``Phi = (1/k) sum c |v|^k`` in the three body-velocity unknowns: solved by Newton's
  method (linear solution as start, backtracking on Phi; vectorized over shapes). The lateral drag of each
  link is integrated by an n-point Gauss-Legendre rule (exact for k = 2). The body velocity
  ``xi(r, r_dot)`` is homogeneous of degree 1 in r_dot (the system stays geometric, not linear) and the
  power ``P = k Phi`` of degree k; the rate-independent cost is ``s = integral P^(1/k) dt``
  (gaitlab.power).
- ``lag_cycles`` tau (in cycles): body inertia as a first-order lag of the body velocity (in the body frame)
  toward the quasi-static ``xi_qs(r, r_dot)``, ``d xi / dt = (xi_qs - xi) / tau``. The recorded power is the
  quasi-static drive power (the lag changes the motion, not the power). On a closed cycle the true motion is
  the periodic steady state of this linear ODE, exact for the piecewise-constant xi_qs of each segment: a
  circulant filter of the segments' quasi-static steps (``lag_filter``).
- ``joint_stiffness`` k_s: an elastic spring at every joint; the motors also deliver the spring power
  ``k_s r . r_dot``, which is signed and integrates to zero over a closed cycle. The recorded power is then
  signed and the cost counts negative work by the hypothesis' rule (gaitlab.power: none recovered by
  default, or a recovered fraction offsetting the positive work). It is not homogeneous in r_dot, so the
  cost depends on the pace (``phase_rate``).
- ``noise_correlation_cycles``: the exploration noise's bandwidth (gaitlab.simulate); it does not change
  the body, so its true optimum is the ideal swimmer's.
"""

from __future__ import annotations

import numbers
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.signal import lfilter

from gaitlab import se2
from gaitlab.constants import TWO_PI, direction_index
from gaitlab.errors import InputError
from gaitlab.power import cycle_cost, describe_negative_work, recovered_fraction
from gaitlab.swimmer import CycleEvaluation, _perp

__all__ = ["Departures", "Body", "lag_filter", "lag_filter_adjoint", "lagged_steps"]

_FD_STEP = 1e-6  # central differences in r of the force residual at fixed velocities (error ~1e-12)


def _real(name: str, value: object, low: float, high: float = np.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not np.isfinite(number := float(value)):
        raise InputError(f"{name} must be a finite number; got {value!r}")
    if not low <= number <= high:
        raise InputError(f"{name} must be in [{low:g}, {high:g}]; got {value!r}")
    return number


@dataclass(frozen=True)
class Departures:
    """Departures of the simulated body and noise from the ideal swimmer (module docstring); defaults = none."""

    drag_exponent: float = 2.0
    lag_cycles: float = 0.0
    joint_stiffness: float = 0.0
    noise_correlation_cycles: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "drag_exponent", _real("drag_exponent", self.drag_exponent, 2.0, 4.0))
        object.__setattr__(self, "lag_cycles", _real("lag_cycles", self.lag_cycles, 0.0, 10.0))
        object.__setattr__(self, "joint_stiffness", _real("joint_stiffness", self.joint_stiffness, 0.0, 1e3))
        object.__setattr__(
            self,
            "noise_correlation_cycles",
            _real("noise_correlation_cycles", self.noise_correlation_cycles, 0.0, 10.0),
        )

    @property
    def body_is_ideal(self) -> bool:
        return self.drag_exponent == 2.0 and self.lag_cycles == 0.0 and self.joint_stiffness == 0.0

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Any) -> Departures:
        if d is None:
            return cls()
        if not isinstance(d, dict) or not set(d) <= set(cls.__dataclass_fields__):
            raise InputError(f"departures must be a dict with keys among {sorted(cls.__dataclass_fields__)}; got {d!r}")
        return cls(**d)


# ------------------------------------------------------------------------------------------- lag filter
def _state_kernel(segments: int, lag_cycles: float) -> NDArray:
    """Circulant kernel g of the lag's periodic steady state for ``segments`` equal segments of a cycle with
    piecewise-constant quasi-static velocity u_k (s_k = u_k dt): the body velocity at the start of segment k
    is z_k / dt with z = g * s (circular convolution), g_(m mod K) = (1 - a) a^(m-1) / (1 - a^K), m = 1..K,
    a = exp(-dt / tau)."""
    x = 1.0 / (segments * lag_cycles)  # dt / tau
    m = np.arange(1, segments + 1)
    g = np.zeros(segments)
    g[m % segments] = -np.expm1(-x) * np.exp(-x * (m - 1)) / -np.expm1(-x * segments)
    return g


def _lag_kernel(segments: int, lag_cycles: float) -> NDArray:
    """Kernel f of y = f * s, y_k the body motion (integral of xi) over segment k in the periodic steady
    state: y_k = (1 - b) s_k + b z_k with b = tau (1 - a) / dt (exact within the segment)."""
    f = np.zeros(segments)
    if lag_cycles == 0.0:
        f[0] = 1.0
        return f
    x = 1.0 / (segments * lag_cycles)
    b = -np.expm1(-x) / x
    f = b * _state_kernel(segments, lag_cycles)
    f[0] += 1.0 - b
    return f


def lag_filter(steps: ArrayLike, lag_cycles: float) -> NDArray:
    """Per-segment body motion (..., K, 3) of the lagged body in periodic steady state, from the quasi-static
    steps (..., K, 3) of K equal segments of one closed cycle (exact for piecewise-constant quasi-static
    velocity; the identity at lag 0)."""
    steps = np.asarray(steps, dtype=float)
    if lag_cycles == 0.0:
        return steps
    f = np.fft.rfft(_lag_kernel(steps.shape[-2], lag_cycles))
    return np.fft.irfft(f[:, None] * np.fft.rfft(steps, axis=-2), n=steps.shape[-2], axis=-2)


def lag_filter_adjoint(weights: ArrayLike, lag_cycles: float) -> NDArray:
    """F^T w for lag_filter's circulant F (the chain rule of a cycle's efficiency through the lag)."""
    weights = np.asarray(weights, dtype=float)
    if lag_cycles == 0.0:
        return weights
    f = np.conj(np.fft.rfft(_lag_kernel(weights.shape[-2], lag_cycles)))
    return np.fft.irfft(f[:, None] * np.fft.rfft(weights, axis=-2), n=weights.shape[-2], axis=-2)


# ------------------------------------------------------------------------------------------------ body
class Body:
    """The true model of a modified swimmer: quasi-static body velocity, recorded power and cycle evaluation.

    Parameters: ``swimmer`` (gaitlab.swimmer.Swimmer: links, drag ratio, body frame), ``departures``
    (Departures; its noise setting is ignored here), ``negative_work`` (how the cost counts negative power,
    gaitlab.power), ``phase_rate`` (rad/s; sets the pace, which matters only with a joint spring),
    ``nodes`` (Gauss-Legendre nodes per link for the lateral drag when k != 2).
    """

    def __init__(
        self,
        swimmer: Any,
        departures: Departures | None = None,
        negative_work: Any = "none",
        phase_rate: float = 1.0,
        nodes: int = 8,
    ):
        self.swimmer = swimmer
        self.departures = departures if departures is not None else Departures()
        if not isinstance(self.departures, Departures):
            raise InputError(f"departures must be a Departures; got {type(self.departures).__name__}")
        recovered_fraction(negative_work)
        self.negative_work = negative_work
        self.phase_rate = _real("phase_rate", phase_rate, 1e-9)
        if isinstance(nodes, bool) or not isinstance(nodes, numbers.Integral) or nodes < 2:
            raise InputError(f"nodes must be an integer >= 2; got {nodes!r}")
        self.nodes: int = int(nodes)

    def __repr__(self) -> str:
        return f"Body({self.swimmer!r}, {self.departures!r}, negative_work={self.negative_work!r})"

    @property
    def dim(self) -> int:
        return int(self.swimmer.dim)

    @property
    def exponent(self) -> float:
        """Degree of homogeneity of the dissipated power in r_dot (the cost is integral P^(1/k) dt)."""
        return self.departures.drag_exponent

    def to_dict(self) -> dict:
        return {
            "links": self.swimmer.links,
            "drag_ratio": self.swimmer.drag_ratio,
            "frame": self.swimmer.frame,
            "departures": self.departures.to_dict(),
            "negative_work": self.negative_work,
            "negative_work_rule": describe_negative_work(self.negative_work),
            "phase_rate": self.phase_rate,
            "nodes": self.nodes,
        }

    # -------------------------------------------------------------- drag law (nonlinear force balance)
    def _rows(self, r: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """Velocity rows K (n, R, 3 + d) of the drag elements in the tail link's frame, linear in
        q = (xi_tail, r_dot), their drag weights w (R,) (coefficient times length), and the body-frame map
        T (n, 3, 3 + d) with xi = T q. Elements: each link's longitudinal velocity (uniform along it) and
        its lateral velocity at the Gauss-Legendre nodes."""
        sw = self.swimmer
        n_links, d, L = sw.links, self.dim, sw.total_length / sw.links
        geo = sw._chain(r)
        e, centres, joints, mask = geo["e"], geo["centres"], geo["joints"], geo["mask"]
        n = r.shape[0]
        normal = _perp(e)
        rel = centres[:, :, None, :] - joints[:, None, :, :]  # (n, N, d, 2): c_i - q_j

        def rows_along(direction: NDArray) -> NDArray:  # (n, N, 3 + d): direction . (centre velocity)
            out = np.empty((n, n_links, 3 + d))
            out[..., :2] = direction
            out[..., 2] = np.einsum("nia,nia->ni", direction, _perp(centres))
            out[..., 3:] = mask * np.einsum("nia,nija->nij", direction, _perp(rel))
            return out

        u, v = rows_along(e), rows_along(normal)
        w = np.concatenate([np.zeros((n_links, 2)), np.ones((n_links, 1)), mask], axis=1)  # (N, 3 + d)
        x, wq = np.polynomial.legendre.leggauss(self.nodes)
        s = 0.5 * L * x
        lateral = v[:, :, None, :] + s[None, None, :, None] * w[None, :, None, :]  # (n, N, nodes, 3 + d)
        K = np.concatenate([u, lateral.reshape(n, -1, 3 + d)], axis=1)
        weights = np.concatenate([np.full(n_links, L), np.tile(sw.drag_ratio * 0.5 * L * wq, n_links)])
        h, dp, dbeta, _ = sw._frame(geo)
        c, sn = np.cos(h[:, 2]), np.sin(h[:, 2])
        Rinv = np.stack([np.stack([c, sn], -1), np.stack([-sn, c], -1)], -2)  # R(-beta): (n, 2, 2)
        T = np.zeros((n, 3, 3 + d))
        T[:, :2, :2] = Rinv
        T[:, :2, 2] = np.einsum("nab,nb->na", Rinv, _perp(h[:, :2]))
        T[:, :2, 3:] = Rinv @ dp
        T[:, 2, 2] = 1.0
        T[:, 2, 3:] = dbeta
        return K, weights, T

    def _residual(self, r: NDArray, xi_tail: NDArray, rdot: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """At fixed (xi_tail, r_dot): force residual dPhi/dxi_tail (n, 3), power P = k Phi (n,), dP/dr_dot
        (n, d) at fixed xi, and the body-frame velocity T q (n, 3)."""
        k = self.exponent
        K, wts, T = self._rows(r)
        q = np.concatenate([xi_tail, rdot], axis=-1)
        V = np.einsum("nrq,nq->nr", K, q)
        mag = np.abs(V) ** (k - 2.0)
        force = wts * mag * V  # dPhi/dV
        grad = np.einsum("nrq,nr->nq", K, force)
        return grad[:, :3], np.sum(wts * mag * V * V, axis=-1), k * grad[:, 3:], np.einsum("naq,nq->na", T, q)

    def _solve(self, r: NDArray, rdot: NDArray, max_iter: int = 60) -> tuple[NDArray, ...]:
        """Newton's method on the force balance for r, r_dot (n, d), |r_dot| = 1 per row, with backtracking
        on the convex potential Phi. A row has converged when its Newton decrement -grad . step is below
        1e-26 Phi (xi then accurate to ~1e-13 relative) or its step below 1e-14; after ``max_iter`` a
        decrement above 1e-16 Phi is an error. Returns xi_tail, the element
        velocities V, rows K, weights and T at the solution."""
        k = self.exponent
        K, wts, T = self._rows(r)
        Kg, Kr = K[..., :3], K[..., 3:]
        b = np.einsum("nrj,nj->nr", Kr, rdot)
        H0 = np.einsum("nra,nr,nrb->nab", Kg, np.broadcast_to(wts, b.shape), Kg)
        xi = -np.linalg.solve(H0, np.einsum("nra,nr->na", Kg, wts * b)[..., None])[..., 0]

        def potential(x: NDArray) -> NDArray:
            return np.sum(wts * np.abs(np.einsum("nra,na->nr", Kg, x) + b) ** k, axis=-1) / k

        if k != 2.0:
            phi = potential(xi)
            for _ in range(max_iter):
                V = np.einsum("nra,na->nr", Kg, xi) + b
                mag = wts * np.abs(V) ** (k - 2.0)
                grad = np.einsum("nra,nr->na", Kg, mag * V)
                H = (k - 1.0) * np.einsum("nra,nr,nrb->nab", Kg, mag, Kg) + 1e-12 * H0
                step = -np.linalg.solve(H, grad[..., None])[..., 0]
                slope = np.einsum("na,na->n", grad, step)
                done = (-slope <= 1e-26 * phi) | (np.max(np.abs(step), axis=-1) < 1e-14)
                if done.all():
                    xi = xi + step
                    break
                t = np.ones(len(xi))
                trial = xi + step
                new = potential(trial)
                near = -slope <= 1e-12 * phi  # quadratic region: full steps (Phi's rounding hides the decrease)
                for _ in range(40):  # backtracking (Armijo) where a full step does not lower Phi
                    bad = (new > phi + 1e-4 * t * slope) & ~near
                    if not bad.any():
                        break
                    t = np.where(bad, 0.5 * t, t)
                    trial = xi + t[:, None] * step
                    new = np.where(bad, potential(trial), new)
                xi, phi = trial, new
            else:
                worst = float(np.max(-slope / np.maximum(phi, 1e-300)))
                if worst > 1e-16:
                    raise RuntimeError(
                        f"drag-law force balance: Newton did not converge in {max_iter} iterations "
                        f"(largest relative Newton decrement {worst:.3g})"
                    )
        V = np.einsum("nra,na->nr", Kg, xi) + b
        return xi, V, K, wts, T

    def _nonlinear(self, r: NDArray, rdot: NDArray, derivatives: bool) -> dict[str, NDArray]:
        """Body velocity and power of the drag law for r, r_dot (n, d), with derivatives in r and r_dot:
        implicit differentiation of the force balance (exact in r_dot, central differences in r of the
        residual at fixed velocity), envelope theorem for the power (dPhi/dxi = 0)."""
        n, d, k = r.shape[0], self.dim, self.exponent
        rho = np.linalg.norm(rdot, axis=-1)
        moving = rho > 0
        unit = np.where(moving[:, None], rdot / np.where(moving, rho, 1.0)[:, None], 0.0)
        unit[~moving, 0] = 1.0  # any direction: scaled by rho = 0 below
        xi_tail, V, K, wts, T = self._solve(r, unit)
        q = np.concatenate([xi_tail, unit], axis=-1)
        xi = np.einsum("naq,nq->na", T, q)
        mag = wts * np.abs(V) ** (k - 2.0)
        P = np.sum(mag * V * V, axis=-1)
        out = {"xi": xi * rho[:, None], "power": P * rho**k}
        if not derivatives:
            return out
        Kg, Kr = K[..., :3], K[..., 3:]
        H = (k - 1.0) * np.einsum("nra,nr,nrb->nab", Kg, mag, Kg)
        dG_drdot = (k - 1.0) * np.einsum("nra,nr,nrj->naj", Kg, mag, Kr)
        dP_drdot = k * np.einsum("nrj,nr->nj", Kr, mag * V)
        dG_dr = np.empty((n, 3, d))
        dP_dr = np.empty((n, d))
        dT_q = np.empty((n, 3, d))
        for j in range(d):
            step = np.zeros(d)
            step[j] = _FD_STEP
            gp, pp, _, vp = self._residual(r + step, xi_tail, unit)
            gm, pm, _, vm = self._residual(r - step, xi_tail, unit)
            dG_dr[:, :, j] = (gp - gm) / (2 * _FD_STEP)
            dP_dr[:, j] = (pp - pm) / (2 * _FD_STEP)
            dT_q[:, :, j] = (vp - vm) / (2 * _FD_STEP)
        Hinv = np.linalg.inv(H)
        dxt_dr, dxt_drdot = -Hinv @ dG_dr, -Hinv @ dG_drdot
        Tg, Tr = T[..., :3], T[..., 3:]
        out["dxi_dr"] = (dT_q + Tg @ dxt_dr) * rho[:, None, None]  # degree 1 in r_dot
        out["dxi_drdot"] = Tg @ dxt_drdot + Tr  # degree 0
        out["dpower_dr"] = dP_dr * (rho**k)[:, None]
        out["dpower_drdot"] = dP_drdot * (rho ** (k - 1.0))[:, None]
        return out

    def _quasi_static(self, r: ArrayLike, rdot: ArrayLike, derivatives: bool = False) -> dict[str, NDArray]:
        """xi_qs, dissipated power and (with derivatives) their r and r_dot derivatives, leading axes kept.
        k = 2 uses the swimmer's own connection and metric (exactly today's)."""
        r, rdot = np.asarray(r, dtype=float), np.asarray(rdot, dtype=float)
        lead, d = r.shape[:-1], self.dim
        r2, v2 = r.reshape(-1, d), np.broadcast_to(rdot, r.shape).reshape(-1, d)
        if self.exponent == 2.0:
            if derivatives:
                A, M, dA, dM = self.swimmer.derivatives(r2)
            else:
                A, M = self.swimmer.connection_and_metric(r2)
            Mv = np.einsum("nij,nj->ni", M, v2)
            out = {"xi": np.einsum("naj,nj->na", A, v2), "power": np.einsum("ni,ni->n", v2, Mv)}
            if derivatives:
                out["dxi_dr"] = np.einsum("naij,ni->naj", dA, v2)
                out["dxi_drdot"] = A
                out["dpower_dr"] = np.einsum("ni,nijk,nj->nk", v2, dM, v2)
                out["dpower_drdot"] = 2.0 * Mv
        else:
            out = {}
            for start in range(0, r2.shape[0], 512):  # blocks bound the memory of the element rows
                part = self._nonlinear(r2[start : start + 512], v2[start : start + 512], derivatives)
                for key, value in part.items():
                    out.setdefault(key, []).append(value)
            out = {key: np.concatenate(value) if value else np.zeros((0,)) for key, value in out.items()}
        return {key: value.reshape(lead + value.shape[1:]) for key, value in out.items()}

    def body_velocity(self, r: ArrayLike, rdot: ArrayLike) -> NDArray:
        """Quasi-static body velocity xi_qs(r, r_dot) (..., 3): zero net drag force and torque."""
        return self._quasi_static(r, rdot)["xi"]

    def dissipation(self, r: ArrayLike, rdot: ArrayLike) -> NDArray:
        """Power dissipated by the drag at the quasi-static motion (...,), >= 0, degree k in r_dot."""
        return self._quasi_static(r, rdot)["power"]

    def power(self, r: ArrayLike, rdot: ArrayLike) -> NDArray:
        """Recorded drive power (...,): dissipation plus the joint springs' k_s r . r_dot (signed)."""
        r, rdot = np.asarray(r, dtype=float), np.asarray(rdot, dtype=float)
        return self.dissipation(r, rdot) + self.departures.joint_stiffness * np.sum(r * rdot, axis=-1)

    # -------------------------------------------------------------------------------- closed cycles
    def cycle_cost(self, r_mid: NDArray, dr: NDArray, dphi: NDArray, derivatives: bool = True):
        """Cost (...) of closed cycles of K segments (..., K, d): the recorded power P at r_mid and
        r_dot = dr / dt, dt = dphi / phase_rate, through gaitlab.power.cycle_cost (exponent k, the
        negative-work rule); with derivatives also d cost / d r_mid and d cost / d dr (..., K, d)."""
        dt = np.broadcast_to(np.asarray(dphi, dtype=float) / self.phase_rate, r_mid.shape[:-1])
        rdot = dr / dt[..., None]
        qs = self._quasi_static(r_mid, rdot, derivatives)
        ks = self.departures.joint_stiffness
        P = qs["power"] + ks * np.sum(r_mid * rdot, axis=-1)
        if not derivatives:
            return cycle_cost(P, dt, self.exponent, self.negative_work), None, None
        cost, dcost_dP = cycle_cost(P, dt, self.exponent, self.negative_work, derivative=True)
        ds_dr = dcost_dP[..., None] * (qs["dpower_dr"] + ks * rdot)
        ds_ddr = dcost_dP[..., None] * (qs["dpower_drdot"] + ks * r_mid) / dt[..., None]
        return cost, ds_dr, ds_ddr

    def cycle_steps(self, r_mid: NDArray, dr: NDArray, derivatives: bool = True):
        """Quasi-static steps xi_qs(r_mid, dr) (..., K, 3) (degree 1 in r_dot: the step of the segment) and
        with derivatives d/dr_mid and d/d dr (..., K, 3, d)."""
        qs = self._quasi_static(r_mid, dr, derivatives)
        return qs["xi"], qs.get("dxi_dr"), qs.get("dxi_drdot")

    def evaluate_cycle(self, shapes: ArrayLike, direction: str = "x") -> CycleEvaluation:
        """Net displacement, cost and efficiency of closed gaits sampled at K + 1 equally spaced phases
        (..., K+1, d), as Swimmer.evaluate_cycle (midpoint shapes, SE(2) product), with this body's
        quasi-static steps passed through the lag's periodic steady state and its own cost."""
        index = direction_index(direction)
        samples = self.swimmer._shapes(shapes, "shapes")
        if samples.ndim < 2 or samples.shape[-2] < 2:
            raise InputError(f"shapes must have shape (..., K+1, d) with K >= 1; got shape {samples.shape}")
        gap = np.max(np.abs(samples[..., -1, :] - samples[..., 0, :]), initial=0.0)
        if gap > 1e-8 * max(1.0, float(np.max(np.abs(samples), initial=0.0))):
            raise InputError(f"shapes must be a closed cycle (first sample == last); largest gap is {gap:.3g}")
        K = samples.shape[-2] - 1
        mid = 0.5 * (samples[..., 1:, :] + samples[..., :-1, :])
        dr = np.diff(samples, axis=-2)
        xi = lag_filter(self.cycle_steps(mid, dr, derivatives=False)[0], self.departures.lag_cycles)
        g_net = se2.path_product(xi)
        cost = self.cycle_cost(mid, dr, np.full(K, TWO_PI / K), derivatives=False)[0]
        forward = g_net[..., index]
        efficiency = np.divide(forward, cost, out=np.zeros_like(cost), where=cost > 0)
        return CycleEvaluation(displacement=g_net, cost=cost, efficiency=efficiency)

    def periodic_velocities(self, gait: Any, segments: int) -> NDArray:
        """Body velocity per unit phase (segments, 3) of the noise-free gait's periodic steady state at the
        segment starts phi_k = 2 pi k / segments: the lag's state (the quasi-static velocity without lag)."""
        phi = np.linspace(0.0, TWO_PI, segments + 1)
        shapes = gait.shape(phi)
        steps = self.cycle_steps(0.5 * (shapes[1:] + shapes[:-1]), np.diff(shapes, axis=0), derivatives=False)[0]
        lag = self.departures.lag_cycles
        if lag == 0.0:
            return steps * segments / TWO_PI
        kernel = _state_kernel(segments, lag)
        z = np.fft.irfft(np.fft.rfft(kernel)[:, None] * np.fft.rfft(steps, axis=0), n=segments, axis=0)
        return z * segments / TWO_PI


def lagged_steps(steps: ArrayLike, lag_cycles: float, step_cycles: float, initial: ArrayLike) -> NDArray:
    """Body motion of each step (..., J, 3) of an open path of equal steps (``step_cycles`` of a cycle
    each) from the quasi-static steps (..., J, 3) and the body velocity at the start times the step's
    duration, ``initial`` (..., 3): the recursion behind lag_filter, z_(j+1) = a z_j + (1 - a) s_j,
    y_j = (1 - b) s_j + b z_j."""
    steps = np.asarray(steps, dtype=float)
    if lag_cycles == 0.0:
        return steps
    x = step_cycles / lag_cycles
    a, b = np.exp(-x), -np.expm1(-x) / x
    z0 = np.asarray(initial, dtype=float)[..., None, :]
    later = lfilter([1.0 - a], [1.0, -a], steps, axis=-2, zi=a * z0)[0]  # z_1 .. z_J
    z = np.concatenate([z0, later[..., :-1, :]], axis=-2)
    return (1.0 - b) * steps + b * z
