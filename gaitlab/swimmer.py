"""N-link viscous swimmer under resistive force theory (paper sec. 3 eq. 1-2, sec. 6.2).

A chain of N equal links (total length `total_length`) with joint angles r_j = alpha_{j+1} - alpha_j,
links numbered tail (0) to head (N-1). A link of length L moving with body velocity (u, v, w) in its own
frame feels force and torque -(c_t L u, c_n L v, c_n L^3/12 w) about its centre, with c_t = 1 and
c_n = drag_ratio. With no inertia (Stokes flow) the net force and torque on the chain vanish, which fixes
the body velocity xi = A(r) r_dot (eq. 1, no minus sign), and the dissipated power is
P = r_dot^T M(r) r_dot, the metric of the cost s = integral sqrt(P) dt (eq. 2).

Computation (vectorized over leading axes of r): link poses are built in the frame of link 0; each
link's body velocity is a linear map J_i of q = (xi_tail, r_dot); the drag forms give
Q = sum_i J_i^T D_i J_i; force balance Q_gg xi + Q_gr r_dot = 0 gives A_tail = -Q_gg^-1 Q_gr and the
Schur complement M = Q_rr - Q_rg Q_gg^-1 Q_gr. A is then moved to the requested body frame with the
frame's pose h(r) relative to link 0: A = Ad_{h^-1} A_tail + h^-1 dh/dr. The shape derivatives dA, dM
are propagated analytically (forward mode) through the same steps. Every step is complex-analytic, so
complex-step differentiation of `connection` / `metric` also works (the tests use it as a check).
"""

from __future__ import annotations

from dataclasses import dataclass
from numbers import Integral, Real

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gaitlab import se2
from gaitlab.constants import DIRECTIONS as _DIRECTIONS
from gaitlab.errors import InputError

__all__ = ["Swimmer", "CycleEvaluation", "FRAMES"]

FRAMES = ("com", "middle", "tail", "head")
_BLOCK = 1024  # shapes per block (bounds the memory of the per-link Jacobians)
_BLOCK_DERIVATIVES = 128  # with derivatives the per-shape tensors are d times larger: smaller blocks stay in cache
# (measured, 6000 nine-link shapes: 0.17 s at 128, 0.25 s at 1024)


def _perp(x: NDArray) -> NDArray:
    """Rotate the trailing 2-vectors by +90 degrees: (x, y) -> (-y, x)."""
    return np.stack([-x[..., 1], x[..., 0]], axis=-1)


@dataclass(frozen=True)
class CycleEvaluation:
    """Result of one closed gait: net displacement g_net (..., 3) in the body frame at the cycle's
    start, cost s (...) (eq. 2) and efficiency gamma = g_net[direction] / s (...) (sec. 3.1)."""

    displacement: NDArray
    cost: NDArray
    efficiency: NDArray


class Swimmer:
    """N-link viscous (resistive-force-theory) swimmer.

    Parameters
    ----------
    links : number of links N >= 2 (shape dimension d = N - 1).
    total_length : total chain length (> 0); each link has length total_length / N.
    drag_ratio : c_n / c_t, lateral over longitudinal drag per unit length (> 0), c_t = 1.
    frame : body frame whose velocity the connection gives:
        "com"    - centre of mass of the links (length-weighted mean of link centres), oriented along the
                   length-weighted mean of the link orientations alpha (default);
        "middle" - centre and orientation of the middle link (N odd only);
        "tail"   - centre and orientation of link 0;
        "head"   - centre and orientation of link N-1.
    """

    def __init__(self, links: int, total_length: float = 1.0, drag_ratio: float = 2.0, frame: str = "com") -> None:
        if isinstance(links, bool) or not isinstance(links, Integral) or links < 2:
            raise InputError(f"links must be an integer >= 2; got {links!r}")
        for name, value in (("total_length", total_length), ("drag_ratio", drag_ratio)):
            if isinstance(value, bool) or not isinstance(value, Real) or not np.isfinite(value) or value <= 0:
                raise InputError(f"{name} must be a positive finite number; got {value!r}")
        if frame not in FRAMES:
            raise InputError(f"frame must be one of {FRAMES}; got {frame!r}")
        if frame == "middle" and links % 2 == 0:
            raise InputError(f"frame 'middle' needs an odd number of links; got links={links}")
        self.links: int = int(links)
        self.total_length: float = float(total_length)
        self.drag_ratio: float = float(drag_ratio)
        self.frame: str = frame

    def __repr__(self) -> str:
        return (
            f"Swimmer(links={self.links}, total_length={self.total_length}, "
            f"drag_ratio={self.drag_ratio}, frame={self.frame!r})"
        )

    @property
    def dim(self) -> int:
        """Shape-space dimension d = links - 1."""
        return self.links - 1

    # ------------------------------------------------------------------ input checks
    def _shapes(self, r: ArrayLike, name: str = "r") -> NDArray:
        arr = np.asarray(r)
        if not np.iscomplexobj(arr):
            arr = arr.astype(float)
        if arr.ndim < 1 or arr.shape[-1] != self.dim:
            raise InputError(
                f"{name} must have a trailing axis of length d = {self.dim} (links - 1); got shape {arr.shape}"
            )
        if not np.all(np.isfinite(arr)):
            raise InputError(f"{name} contains NaN or infinite values")
        return arr

    # ------------------------------------------------------------------ geometry
    def _chain(self, r: NDArray) -> dict[str, NDArray]:
        """Geometry in the frame of link 0, for r of shape (n, d)."""
        n_links, L = self.links, self.total_length / self.links
        zero = np.zeros(r.shape[:-1] + (1,), dtype=r.dtype)
        phi = np.concatenate([zero, np.cumsum(r, axis=-1)], axis=-1)  # (n, N) link orientations
        e = np.stack([np.cos(phi), np.sin(phi)], axis=-1)  # (n, N, 2) link directions
        steps = 0.5 * L * (e[:, :-1] + e[:, 1:])
        centres = np.concatenate([np.zeros_like(e[:, :1]), np.cumsum(steps, axis=1)], axis=1)  # (n, N, 2)
        joints = centres[:, :-1] + 0.5 * L * e[:, :-1]  # (n, d, 2): joint j between links j and j+1
        mask = np.tril(np.ones((n_links, self.dim)), -1)  # mask[i, j] = 1 if link i is beyond joint j
        return {"phi": phi, "e": e, "centres": centres, "joints": joints, "mask": mask}

    def _frame(self, geo: dict[str, NDArray]) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """Pose h (n, 3) of the body frame relative to link 0, its derivatives dp/dr (n, 2, d) and
        dbeta/dr (d,), and the frame's weights w over the links."""
        phi, centres, joints, mask = geo["phi"], geo["centres"], geo["joints"], geo["mask"]
        # the frame's weights over links: p = sum_i w_i centre_i, beta = sum_i w_i phi_i
        if self.frame == "com":
            w = np.full(self.links, 1.0 / self.links)
        else:
            w = np.zeros(self.links)
            w[{"tail": 0, "head": self.links - 1, "middle": (self.links - 1) // 2}[self.frame]] = 1.0
        p, beta = np.einsum("i,nia->na", w, centres), phi @ w
        # dbeta/dr_j = sum_i w_i mask_ij; dp/dr_j = sum_i w_i mask_ij perp(centre_i - joint_j)
        weights = w[:, None] * mask
        dbeta = weights.sum(axis=0)
        dp = np.einsum("ij,nia->naj", weights, centres) - dbeta[None, None, :] * np.swapaxes(joints, 1, 2)
        dp = np.stack([-dp[:, 1], dp[:, 0]], axis=1)
        return np.concatenate([p, beta[:, None]], axis=-1), dp, dbeta, w

    # ------------------------------------------------------------------ physics
    @staticmethod
    def _rotation_drag(mask: NDArray, ww: float) -> NDArray:
        """Shape-independent part of Q from the links' rotational drag: ww^2 sum_i h_i h_i^T."""
        h = np.concatenate([np.zeros((mask.shape[0], 2)), np.ones((mask.shape[0], 1)), mask], axis=1)
        return ww**2 * h.T @ h

    def _block(self, r: NDArray, derivatives: bool, metric_only: bool = False) -> tuple[NDArray, ...]:
        """A (n, 3, d) in the swimmer's frame and M (n, d, d) for r of shape (n, d); with derivatives
        also dA (n, d_k, 3, d) and dM (n, d_k, d, d), the derivatives along each shape direction k. With
        ``metric_only`` (and derivatives) just (M, dM), by the same arithmetic."""
        d, L = self.dim, self.total_length / self.links
        geo = self._chain(r)
        e, centres, joints, mask = geo["e"], geo["centres"], geo["joints"], geo["mask"]
        n, N = r.shape[0], self.links
        # Link i's body velocity (u, v, w) is J_i q, q = (xi_tail, r_dot). With the centre velocity
        # v_x, v_y + w perp(c_i) + sum_j mask_ij perp(c_i - joint_j) r_dot_j, its u and v components are
        # P.(...) with P = (e_y, -e_x) for u and (e_x, e_y) for v, since e.perp(x) = x.(e_y, -e_x) and
        # n.perp(x) = e.x. The w row is (0, 0, 1, mask_i) for every shape: its part of Q is constant.
        wu, wv, ww = np.sqrt([L, self.drag_ratio * L, self.drag_ratio * L**3 / 12.0])  # c_t = 1
        P = np.concatenate([-wu * _perp(e), wv * e], axis=1)  # (n, 2N, 2): rows u then v
        mask2 = np.concatenate([mask, mask])  # (2N, d)
        Pc = np.einsum("nka,nka->nk", P, np.concatenate([centres, centres], axis=1))
        J = np.empty((n, 2 * N, 3 + d), dtype=r.dtype)
        J[:, :, :2] = _perp(P)
        J[:, :, 2] = Pc
        J[:, :, 3:] = mask2 * (Pc[..., None] - P @ np.swapaxes(joints, 1, 2))
        Q = np.swapaxes(J, -1, -2) @ J + self._rotation_drag(mask, ww)  # no conjugation: complex-safe
        A_tail = -np.linalg.solve(Q[:, :3, :3], Q[:, :3, 3:])
        M = Q[:, 3:, 3:] + np.swapaxes(Q[:, :3, 3:], -1, -2) @ A_tail
        M = 0.5 * (M + np.swapaxes(M, -1, -2))
        if metric_only:
            return M, self._forward_mode(J, mask, mask2, joints, A_tail, P, d)[3]
        h, dp, dbeta, w = self._frame(geo)
        c, s = np.cos(h[:, 2]), np.sin(h[:, 2])
        Rinv = np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2)[:, None]  # R(-beta)
        # A = Ad_{h^-1} A_tail + h^-1 dh/dr: translation rows R(-beta) U, theta row A_tail_theta + dbeta
        U = A_tail[:, :2] + _perp(h[:, :2])[:, :, None] * A_tail[:, 2:] + dp  # (n, 2, d)
        A = np.concatenate([(Rinv[:, 0] @ U), A_tail[:, 2:] + dbeta], axis=1)
        if not derivatives:
            return A, M
        # Forward mode along each shape direction k (axis 1). Rotating joint k turns every link beyond it:
        # d e_i = m_ik perp(e_i), d c_i = m_ik perp(c_i - q_k), d q_j = m_jk perp(q_j - q_k), hence
        # dP = m perp(P), d(perp P) = -m P, d(P.c) = -m P.perp(q_k), and the joint columns change by
        # m_ij (m_ik - m_jk) P.perp(q_j - q_k).
        dJ, V, W, dM = self._forward_mode(J, mask, mask2, joints, A_tail, P, d)
        # dA_tail = -Q_gg^-1 dQ_g: T
        dQgT = np.swapaxes(dJ[..., :3], -1, -2) @ V + np.swapaxes(J[:, None, :, :3], -1, -2) @ W
        dA_tail = -np.linalg.solve(Q[:, None, :3, :3], dQgT)  # (n, k, 3, d)
        # second derivatives of the frame position:
        # d(dp_j)/dr_k = -sum_i w_i m_ij [m_ik (c_i - q_k) - m_jk (q_j - q_k)], stored as (n, k, a, j)
        wmm = w[:, None, None] * mask[:, :, None] * mask[:, None, :]  # (i, j, k)
        q_jk = np.swapaxes(joints, 1, 2)[:, None, :, :] - joints[:, :, :, None]  # q_j - q_k: (n, k, a, j)
        ddp = (
            np.einsum("nka,jk->nkaj", joints, wmm.sum(axis=0))
            + (mask[:d] * dbeta[:, None]).T[None, :, None, :] * q_jk
            - np.einsum("ijk,nia->nkaj", wmm, centres)
        )
        dU = (
            dA_tail[:, :, :2]
            + _perp(np.swapaxes(dp, 1, 2))[..., None] * A_tail[:, None, 2:]
            + _perp(h[:, :2])[:, None, :, None] * dA_tail[:, :, 2:]
            + ddp
        )
        perpU = np.stack([-U[:, 1], U[:, 0]], axis=1)  # perp of each column of U: (n, 2, d)
        dA = np.concatenate([Rinv @ (dU - dbeta[None, :, None, None] * perpU[:, None]), dA_tail[:, :, 2:]], axis=2)
        return A, M, dA, dM

    @staticmethod
    def _forward_mode(
        J: NDArray, mask: NDArray, mask2: NDArray, joints: NDArray, A_tail: NDArray, P: NDArray, d: int
    ) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """(dJ (n, k, 2N, 3 + d), V (n, 1, 2N, d), W (n, k, 2N, d), dM (n, k, d, d)) of _block's forward mode:
        dJ the per-link Jacobians' derivative along shape direction k, V = J T and W = dJ T the link
        velocities per unit r_dot and their derivative (T = [A_tail; I]), dM = T^T dQ T = V^T W + W^T V (the
        Schur complement is stationary in A)."""
        n, rows = J.shape[0], J.shape[1]
        mk = mask2.T[None, :, :]  # (1, k, 2N)
        S = P @ np.swapaxes(_perp(joints), 1, 2)  # (n, 2N, d): S[row, j] = P.perp(q_j)
        dJ = np.empty((n, d, rows, 3 + d), dtype=J.dtype)
        dJ[..., :2] = -mk[..., None] * P[:, None]
        dJ[..., 2] = -mk * np.swapaxes(S, 1, 2)
        factor = mask2[None, :, :] * (mask2.T[:, :, None] - mask[:d].T[:, None, :])  # (k, 2N, j)
        dJ[..., 3:] = factor * (S[:, None, :, :] - np.swapaxes(S, 1, 2)[..., None])
        T = np.concatenate([A_tail, np.broadcast_to(np.eye(d, dtype=J.dtype), (n, d, d))], axis=1)
        V = (J @ T)[:, None]  # (n, 1, 2N, d): link velocities per unit r_dot
        W = dJ @ T[:, None]  # (n, k, 2N, d)
        VtW = np.swapaxes(V, -1, -2) @ W
        return dJ, V, W, VtW + np.swapaxes(VtW, -1, -2)

    def _blockwise(self, r: NDArray, derivatives: bool = False) -> tuple[NDArray, ...]:
        """Apply _block to blocks of the flattened shapes; outputs keep r's leading axes. Derivatives
        come out as dA[..., a, i, j] = d A^a_i / d r_j and dM[..., i, j, k] = d M_ij / d r_k."""
        return self._in_blocks(r, derivatives, metric_only=False)

    def _in_blocks(self, r: NDArray, derivatives: bool, metric_only: bool) -> tuple[NDArray, ...]:
        """_blockwise, or with ``metric_only`` (M, dM) alone."""
        lead, d = r.shape[:-1], self.dim
        flat = r.reshape(-1, d)
        n = flat.shape[0]
        shapes = [(3, d), (d, d)] + ([(d, 3, d), (d, d, d)] if derivatives else [])
        if metric_only:
            shapes = [(d, d), (d, d, d)]
        out = [np.empty((n,) + s, dtype=r.dtype) for s in shapes]
        size = _BLOCK_DERIVATIVES if derivatives else _BLOCK
        for start in range(0, n, size):
            block = slice(start, start + size)
            for target, value in zip(out, self._block(flat[block], derivatives, metric_only), strict=True):
                target[block] = value
        out = [o.reshape(lead + o.shape[1:]) for o in out]
        if derivatives:
            out[-1:] = [np.moveaxis(o, -3, -1) for o in out[-1:]]
            if not metric_only:
                out[2] = np.moveaxis(out[2], -3, -1)
        return tuple(out)

    def connection_and_metric(self, r: ArrayLike) -> tuple[NDArray, NDArray]:
        """(A (..., 3, d), M (..., d, d)) in one pass."""
        A, M = self._blockwise(self._shapes(r))
        return A, M

    def connection(self, r: ArrayLike) -> NDArray:
        """Local connection A(r) (..., 3, d): body velocity xi = A r_dot, rows (x, y, theta) (eq. 1)."""
        return self.connection_and_metric(r)[0]

    def metric(self, r: ArrayLike) -> NDArray:
        """Power metric M(r) (..., d, d), symmetric positive definite: P = r_dot^T M r_dot (eq. 2)."""
        return self.connection_and_metric(r)[1]

    def derivatives(self, r: ArrayLike) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """(A, M, dA, dM) in one pass: dA (..., 3, d, d) and dM (..., d, d, d) as in
        connection_derivative and metric_derivative (analytic forward mode)."""
        A, M, dA, dM = self._blockwise(self._shapes(r), derivatives=True)
        return A, M, dA, dM

    def metric_and_derivative(self, r: ArrayLike) -> tuple[NDArray, NDArray]:
        """(M, dM) of ``derivatives`` without the connection's part of the forward mode (the same arithmetic
        for M and dM: equal to it bitwise)."""
        M, dM = self._in_blocks(self._shapes(r), derivatives=True, metric_only=True)
        return M, dM

    def connection_derivative(self, r: ArrayLike) -> NDArray:
        """dA[..., a, i, j] = d A^a_i / d r_j, shape (..., 3, d, d) (analytic)."""
        return self.derivatives(r)[2]

    def metric_derivative(self, r: ArrayLike) -> NDArray:
        """dM[..., i, j, k] = d M_ij / d r_k, shape (..., d, d, d) (analytic), symmetric in i, j."""
        return self.metric_and_derivative(r)[1]

    # ------------------------------------------------------------------ gaits
    def evaluate_cycle(self, shapes: ArrayLike, direction: str = "x") -> CycleEvaluation:
        """Net displacement, cost and efficiency of one closed gait sampled as shapes (..., K+1, d).

        First and last samples must coincide. Per segment k: midpoint shape r_mid, xi_k = A(r_mid) dr_k,
        cost increment sqrt(dr_k^T M(r_mid) dr_k); g_net is the exact SE(2) product of exp(xi_k) (eq. 5),
        in the body frame at the start. Second-order accurate in the segment length. Efficiency
        g_net[direction] / s (sec. 3.1); 0 where the cost is 0 (no motion).
        """
        if direction not in _DIRECTIONS:
            raise InputError(f"direction must be one of {tuple(_DIRECTIONS)}; got {direction!r}")
        shapes = self._shapes(shapes, "shapes")
        if shapes.ndim < 2 or shapes.shape[-2] < 2:
            raise InputError(f"shapes must have shape (..., K+1, d) with K >= 1; got shape {shapes.shape}")
        gap = np.max(np.abs(shapes[..., -1, :] - shapes[..., 0, :]), initial=0.0)
        scale = max(1.0, float(np.max(np.abs(shapes), initial=0.0)))
        if gap > 1e-8 * scale:
            raise InputError(f"shapes must be a closed cycle (first sample == last); largest gap is {gap:.3g}")
        mid = 0.5 * (shapes[..., 1:, :] + shapes[..., :-1, :])
        dr = np.diff(shapes, axis=-2)
        A, M = self._blockwise(mid)
        xi = np.einsum("...kij,...kj->...ki", A, dr)
        g_net = se2.path_product(xi)
        power = np.einsum("...ki,...kij,...kj->...k", dr, M, dr)
        cost = np.sqrt(np.maximum(power, 0.0)).sum(axis=-1)
        forward = g_net[..., _DIRECTIONS[direction]]
        efficiency = np.divide(forward, cost, out=np.zeros_like(cost), where=cost > 0)
        return CycleEvaluation(displacement=g_net, cost=cost, efficiency=efficiency)

    # ------------------------------------------------------------------ drawing
    def link_poses(self, r: ArrayLike) -> NDArray:
        """Pose (x, y, orientation) of every link centre in the body frame: (..., links, 3)."""
        r = self._shapes(r)
        lead = r.shape[:-1]
        geo = self._chain(r.reshape(-1, self.dim))
        h = self._frame(geo)[0]
        poses = np.concatenate([geo["centres"], geo["phi"][..., None]], axis=-1)
        rel = se2.compose(se2.inverse(h)[:, None, :], poses)
        return rel.reshape(lead + (self.links, 3))

    def chain_points(self, r: ArrayLike, pose: ArrayLike | None = None) -> NDArray:
        """World positions (..., links+1, 2) of the tail end, the joints and the head end, for a body
        frame at world pose `pose` (..., 3) (default: the origin); r and pose broadcast."""
        r = self._shapes(r)
        pose = np.zeros(3) if pose is None else pose
        pose = np.asarray(pose, dtype=float)
        if pose.ndim < 1 or pose.shape[-1] != 3 or not np.all(np.isfinite(pose)):
            raise InputError(f"pose must be finite with a trailing axis of length 3; got shape {pose.shape}")
        lead = r.shape[:-1]
        geo = self._chain(r.reshape(-1, self.dim))
        L = self.total_length / self.links
        e, centres = geo["e"], geo["centres"]
        ends = np.concatenate(
            [centres[:, :1] - 0.5 * L * e[:, :1], geo["joints"], centres[:, -1:] + 0.5 * L * e[:, -1:]], axis=1
        )
        h = self._frame(geo)[0]
        body = se2.compose(se2.inverse(h)[:, None, :], np.concatenate([ends, np.zeros_like(ends[..., :1])], -1))
        body = body.reshape(lead + (self.links + 1, 3))
        world = se2.compose(pose[..., None, :], body)
        return world[..., :2]
