"""Noisy oscillator around a reference gait driving a swimmer (paper sec. 6.2, eq. 18).

    d phi   = omega dt + eta dW_phi
    d delta = -alpha delta dt + eta dW_delta
    r(t)    = theta_REF(phi(t)) + delta(t)

The noise is additive, so the Ito and Stratonovich readings of eq. 18 coincide and both processes are
sampled exactly (no discretization error): phi is Brownian motion with drift, and delta is an
Ornstein-Uhlenbeck process, ``delta_{j+1} = e^{-alpha dt} delta_j + sqrt((1 - e^{-2 alpha dt}) / (2 alpha)) eta xi_j``.
The body velocity ``xi = A(r) o dr`` is a Stratonovich integral along the rough shape path; it is
integrated on SE(2) with the midpoint rule, which converges to the Stratonovich integral:
``g_{j+1} = g_j exp(A((r_j + r_{j+1}) / 2) (r_{j+1} - r_j))``.

Sampling. Output rows are ``h = 2 pi / (omega samples_per_cycle)`` apart; internally each row interval is
split into ``substeps`` (even) steps. A Stratonovich shape path has no pointwise velocity, so each row
records averages over the window ``[t - h/2, t + h/2]`` centred on it:
``rdot = (r(t + h/2) - r(t - h/2)) / h`` and ``xi = log(g(t - h/2)^-1 g(t + h/2)) / h``; then
``xi = A(r) rdot + O(h^2)`` along the smooth part, with ``r = r(t)`` the row's shape. ``power`` is
``rdot^T M(r) rdot`` with that ``rdot`` and ``r``; it therefore depends on the output resolution
(a Brownian path has unbounded length), exactly as power computed from sampled data would.

Initial state of every trial: pose 0 and true phase 0 at t = 0; delta drawn from its stationary law
``N(0, eta^2 / (2 alpha))`` per joint, so the noise is stationary from the first sample.

Measurement (tracking) noise, distinct from the process noise of eq. 18 (``shape_noise``, ``pose_noise``,
see `add_tracking_noise`): white Gaussian errors at the sampling rate on the recorded shapes and
separately on x, y, theta, as a camera tracker makes them. The recorded velocities are then not known: the
rdot and xi columns are dropped, so a TrajectoryTable estimates them from the noisy positions as it does
for a real recording. Power is a separate sensor and stays the noise-free viscous power.
"""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np
import pandas as pd
from scipy.signal import lfilter

from gaitlab import se2
from gaitlab.constants import TWO_PI
from gaitlab.errors import InputError



def _integer(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise InputError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _real(name: str, value: Any, *, positive: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not np.isfinite(value):
        raise InputError(f"{name} must be a finite number, got {value!r}")
    if value < 0 or (positive and value == 0):
        raise InputError(f"{name} must be {'> 0' if positive else '>= 0'}, got {value!r}")
    return float(value)


def _noise_paths(
    rngs: list[np.random.Generator], steps: int, dim: int, dt: float, phase_rate: float, alpha: float, eta: float
) -> tuple[np.ndarray, np.ndarray]:
    """Exact samples of phi (trials, steps+1) and delta (trials, steps+1, dim) on a grid of spacing dt."""
    z_phi = np.stack([rng.standard_normal(steps) for rng in rngs])
    z_delta = np.stack([rng.standard_normal((steps + 1, dim)) for rng in rngs])
    phi = np.concatenate(
        [np.zeros((len(rngs), 1)), np.cumsum(phase_rate * dt + eta * np.sqrt(dt) * z_phi, axis=1)], axis=1
    )
    decay = np.exp(-alpha * dt)
    drive = eta * np.sqrt(-np.expm1(-2.0 * alpha * dt) / (2.0 * alpha)) * z_delta
    drive[:, 0] = eta / np.sqrt(2.0 * alpha) * z_delta[:, 0]  # stationary start
    delta = lfilter([1.0], [1.0, -decay], drive, axis=1)
    return phi, delta


def simulate(
    swimmer: Any,
    gait: Any,
    cycles: int,
    seed: int,
    noise_scale: float = 1.0,
    samples_per_cycle: int = 200,
    trials: int = 1,
    alpha: float = 0.05,
    eta: float = 0.025,
    phase_rate: float = 1.0,
    substeps: int = 2,
    shape_noise: float = 0.0,
    pose_noise: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> pd.DataFrame:
    """Simulate ``trials`` runs of ``cycles`` gait cycles of eq. 18 driving ``swimmer``; one row per sample.

    ``gait`` is anything with ``shape(phi)`` (a :class:`gaitlab.gaits.Gait`); ``eta`` is multiplied by
    ``noise_scale``. Each trial has ``cycles * samples_per_cycle + 1`` rows (both ends of the run, so whole
    cycles compose) and its own child seed from ``numpy.random.SeedSequence(seed).spawn(trials)``.
    Columns: t, r0.., x, y, theta (unwrapped), power, phase (true, unwrapped), trial, rdot0.., xi_x, xi_y,
    xi_theta (window averages, see the module docstring). Metadata in ``df.attrs["gaitlab"]``.
    ``shape_noise`` (rad) and ``pose_noise`` (x, y in body lengths, theta in rad) are the standard deviations
    of the measurement noise (`add_tracking_noise`; default none), drawn from their own seed stream, so the
    process noise and the true path are the same with or without them.
    """
    cycles = _integer("cycles", cycles, 1)
    seed = _integer("seed", seed, 0)
    samples_per_cycle = _integer("samples_per_cycle", samples_per_cycle, 4)
    trials = _integer("trials", trials, 1)
    substeps = _integer("substeps", substeps, 2)
    if substeps % 2:
        raise InputError(f"substeps must be even (rows sit at window centres), got {substeps}")
    noise_scale = _real("noise_scale", noise_scale, positive=False)
    alpha = _real("alpha", alpha, positive=True)
    eta = _real("eta", eta, positive=False)
    phase_rate = _real("phase_rate", phase_rate, positive=True)
    for attr in ("dim", "connection", "metric"):
        if not hasattr(swimmer, attr):
            raise InputError(f"swimmer must provide {attr!r}, got {type(swimmer).__name__}")
    if not callable(getattr(gait, "shape", None)):
        raise InputError(f"gait must provide shape(phi), got {type(gait).__name__}")
    dim = int(swimmer.dim)
    gait_dim = np.shape(gait.shape(np.zeros(1)))
    if gait_dim != (1, dim):
        raise InputError(f"gait.shape gives shape {gait_dim} for one phase; the swimmer's dimension needs (1, {dim})")

    n = cycles * samples_per_cycle + 1
    h = TWO_PI / (phase_rate * samples_per_cycle)
    m = substeps
    steps = n * m  # internal grid from t = -h/2 to t_end + h/2
    rngs = [np.random.default_rng(child) for child in np.random.SeedSequence(seed).spawn(trials)]
    noise = eta * noise_scale
    phi, delta = _noise_paths(rngs, steps, dim, h / m, phase_rate, alpha, noise)
    phi -= phi[:, m // 2 : m // 2 + 1]  # true phase 0 at t = 0
    r = gait.shape(phi) + delta  # (trials, steps+1, d)

    dr = np.diff(r, axis=1)
    xi_steps = np.einsum("tjkd,tjd->tjk", swimmer.connection(0.5 * (r[:, 1:] + r[:, :-1])), dr)

    rows = np.arange(n) * m + m // 2
    rows_r = r[:, rows]
    rdot = (r[:, rows + m // 2] - r[:, rows - m // 2]) / h
    xi = se2.log(se2.path_product(xi_steps.reshape(trials, n, m, 3))) / h
    poses = np.concatenate(
        [np.zeros((trials, 1, 3)), se2.cumulative_product(xi_steps[:, m // 2 : m // 2 + (n - 1) * m])[:, m - 1 :: m]],
        axis=1,
    )
    power = np.einsum("tni,tnij,tnj->tn", rdot, swimmer.metric(rows_r), rdot)

    columns: dict[str, np.ndarray] = {"t": np.tile(np.arange(n) * h, trials)}
    columns.update({f"r{i}": rows_r[..., i].ravel() for i in range(dim)})
    columns.update({name: poses[..., k].ravel() for k, name in enumerate(("x", "y", "theta"))})
    columns["power"] = power.ravel()
    columns["phase"] = phi[:, rows].ravel()
    columns["trial"] = np.repeat(np.arange(trials, dtype=np.int64), n)
    columns.update({f"rdot{i}": rdot[..., i].ravel() for i in range(dim)})
    columns.update({name: xi[..., k].ravel() for k, name in enumerate(("xi_x", "xi_y", "xi_theta"))})
    frame = pd.DataFrame(columns)
    frame = add_tracking_noise(frame, shape_noise, pose_noise, seed)
    frame.attrs["gaitlab"] = {
        "source": "simulator",
        "links": int(getattr(swimmer, "links", dim + 1)),
        "total_length": float(getattr(swimmer, "total_length", 1.0)),
        "drag_ratio": float(getattr(swimmer, "drag_ratio", np.nan)),
        "frame": str(getattr(swimmer, "frame", "unknown")),
        "gait": gait.to_dict() if callable(getattr(gait, "to_dict", None)) else None,
        "alpha": alpha,
        "eta": eta,
        "noise_scale": noise_scale,
        "phase_rate": phase_rate,
        "seed": seed,
        "trials": trials,
        "samples_per_cycle": samples_per_cycle,
        "substeps": substeps,
        "cycles": cycles,
        "initial_state": "pose 0, phase 0 at t = 0; delta from its stationary law N(0, eta^2/(2 alpha))",
        "velocities": ("window averages over [t - h/2, t + h/2], h = sample interval" if "xi_x" in frame else
                       "not recorded (measurement noise): estimated from the noisy positions by the table"),
        "shape_noise": float(shape_noise),
        "pose_noise": [float(v) for v in pose_noise],
        "units": {
            "t": "s",
            "r": "rad",
            "x": "body lengths",
            "y": "body lengths",
            "theta": "rad",
            "phase": "rad",
            "rdot": "rad/s",
            "xi": "body lengths/s (xi_x, xi_y), rad/s (xi_theta)",
            "power": "viscous power (drag coefficient per unit length 1, total length 1)",
        },
    }
    return frame


def add_tracking_noise(frame: pd.DataFrame, shape_noise: float, pose_noise: Any, seed: int) -> pd.DataFrame:
    """The frame as a tracker records it: white N(0, shape_noise^2) on every shape column r0.., white
    N(0, pose_noise[k]^2) on x, y, theta, one draw per row, from the seed stream SeedSequence([seed, 1]);
    the velocity columns (rdot.., xi_..) are dropped (they are estimated from the noisy positions). With no
    noise the frame is returned unchanged."""
    shape_noise = _real("shape_noise", shape_noise, positive=False)
    pose = np.asarray(pose_noise, dtype=float)
    if pose.shape != (3,) or not np.isfinite(pose).all() or (pose < 0).any():
        raise InputError(f"pose_noise must be three finite standard deviations >= 0 (x, y, theta), got {pose_noise!r}")
    if shape_noise == 0 and not pose.any():
        return frame
    rng = np.random.default_rng(np.random.SeedSequence([seed, 1]))
    out = frame.drop(columns=[c for c in frame.columns if c.startswith(("rdot", "xi_"))])
    shapes = [c for c in frame.columns if c.startswith("r") and c[1:].isdigit()]
    out[shapes] = out[shapes].to_numpy() + shape_noise * rng.standard_normal((len(out), len(shapes)))
    out[["x", "y", "theta"]] = out[["x", "y", "theta"]].to_numpy() + pose * rng.standard_normal((len(out), 3))
    return out
