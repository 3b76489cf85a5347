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

Departures from the ideal swimmer (``departures``, a gaitlab.bodies.Departures; default none, today's
simulator exactly), recorded in the metadata:

- the body (drag exponent, lag, joint spring; gaitlab.bodies): each step moves the body by the body's
  quasi-static step ``xi_qs((r_j + r_{j+1}) / 2, r_{j+1} - r_j)`` passed through the lag's exact
  recursion, started at the noise-free gait's periodic steady state at the trial's first phase; ``power``
  is the body's recorded power at the row's ``r`` and ``rdot`` (signed with a joint spring);
- the exploration noise's bandwidth, ``noise_correlation_cycles`` = tau_n (in cycles): delta is driven by
  low-pass filtered noise, ``d delta = -alpha delta dt + eta' nu dt``, ``d nu = (dW - nu dt) / tau_n``
  (nu tends to white noise as tau_n -> 0), with ``eta' = eta sqrt(1 + alpha tau_n)`` so the stationary
  spread of delta stays ``eta^2 / (2 alpha)``; delta's spectrum is today's times ``1 / (1 + (w tau_n)^2)``.
  The pair (delta, nu) is sampled exactly (matrix exponential and Van Loan's covariance); the phase noise
  is unchanged.
"""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np
import pandas as pd  # type: ignore[import-untyped]  # pandas has no inline types; pandas-stubs is not a dev dependency
from scipy.linalg import cholesky, expm, solve_continuous_lyapunov
from scipy.signal import lfilter

from gaitlab import se2
from gaitlab.bodies import Body, Departures, lagged_steps
from gaitlab.constants import TWO_PI
from gaitlab.errors import InputError


def _integer(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise InputError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _real(name: str, value: object, *, positive: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not np.isfinite(number := float(value)):
        raise InputError(f"{name} must be a finite number, got {value!r}")
    if number < 0 or (positive and number == 0):
        raise InputError(f"{name} must be {'> 0' if positive else '>= 0'}, got {value!r}")
    return number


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


def _colored_noise_paths(
    rngs: list[np.random.Generator],
    steps: int,
    dim: int,
    dt: float,
    phase_rate: float,
    alpha: float,
    eta: float,
    correlation_time: float,
) -> tuple[np.ndarray, np.ndarray]:
    """As _noise_paths with delta driven by low-pass filtered noise of correlation time ``correlation_time``
    (module docstring): the linear SDE of (delta, nu) per joint sampled exactly on the grid."""
    z_phi = np.stack([rng.standard_normal(steps) for rng in rngs])
    z = np.stack([rng.standard_normal((steps + 1, dim, 2)) for rng in rngs])
    phi = np.concatenate(
        [np.zeros((len(rngs), 1)), np.cumsum(phase_rate * dt + eta * np.sqrt(dt) * z_phi, axis=1)], axis=1
    )
    beta = 1.0 / correlation_time
    drift = np.array([[-alpha, np.sqrt(1.0 + alpha / beta)], [0.0, -beta]])  # unit eta; delta scaled below
    diffusion = np.array([[0.0, 0.0], [0.0, beta**2]])
    van_loan = expm(np.block([[-drift, diffusion], [np.zeros((2, 2)), drift.T]]) * dt)
    transition = van_loan[2:, 2:].T
    step_cov = transition @ van_loan[:2, 2:]
    stationary = solve_continuous_lyapunov(drift, -diffusion)
    draws = np.concatenate(
        [
            np.einsum("ab,tnjb->tnja", cholesky(stationary, lower=True), z[:, :1]),
            np.einsum("ab,tnjb->tnja", cholesky(0.5 * (step_cov + step_cov.T), lower=True), z[:, 1:]),
        ],
        axis=1,
    )
    nu = lfilter([1.0], [1.0, -transition[1, 1]], draws[..., 1], axis=1)
    drive = draws[..., 0].copy()
    drive[:, 1:] += transition[0, 1] * nu[:, :-1]
    delta = lfilter([1.0], [1.0, -transition[0, 0]], drive, axis=1)
    return phi, eta * delta


def _body_steps(body: Body, gait: Any, r: np.ndarray, phi0: np.ndarray, step_cycles: float) -> np.ndarray:
    """Body motion of every internal step (trials, steps, 3): the body's quasi-static steps through the lag,
    started at the noise-free gait's periodic steady state at each trial's first phase ``phi0``."""
    quasi_static = body.cycle_steps(0.5 * (r[:, 1:] + r[:, :-1]), np.diff(r, axis=1), derivatives=False)[0]
    if body.departures.lag_cycles == 0.0:
        return quasi_static
    segments = int(round(1.0 / step_cycles))
    grid = body.periodic_velocities(gait, segments)  # per unit phase at 2 pi k / segments
    where = np.mod(phi0, TWO_PI) / TWO_PI * segments
    low = np.floor(where).astype(int) % segments
    frac = (where - np.floor(where))[:, None]
    initial = ((1.0 - frac) * grid[low] + frac * grid[(low + 1) % segments]) * TWO_PI * step_cycles
    return lagged_steps(quasi_static, body.departures.lag_cycles, step_cycles, initial)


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
    departures: Departures | None = None,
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
    ``departures`` (gaitlab.bodies.Departures, default none) modifies the body and the noise's bandwidth;
    a modified body needs a gaitlab.swimmer.Swimmer.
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
    departures = Departures() if departures is None else departures
    if not isinstance(departures, Departures):
        raise InputError(f"departures must be a gaitlab.bodies.Departures; got {type(departures).__name__}")
    if not departures.body_is_ideal and not callable(getattr(swimmer, "_chain", None)):
        raise InputError(
            f"a modified body (drag exponent, lag, joint spring) needs a gaitlab.swimmer.Swimmer; "
            f"got {type(swimmer).__name__}"
        )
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
    if departures.noise_correlation_cycles > 0:
        correlation_time = departures.noise_correlation_cycles * TWO_PI / phase_rate
        phi, delta = _colored_noise_paths(rngs, steps, dim, h / m, phase_rate, alpha, noise, correlation_time)
    else:
        phi, delta = _noise_paths(rngs, steps, dim, h / m, phase_rate, alpha, noise)
    phi -= phi[:, m // 2 : m // 2 + 1]  # true phase 0 at t = 0
    r = gait.shape(phi) + delta  # (trials, steps+1, d)

    body = None if departures.body_is_ideal else Body(swimmer, departures, phase_rate=phase_rate)
    if body is None:
        dr = np.diff(r, axis=1)
        xi_steps = np.einsum("tjkd,tjd->tjk", swimmer.connection(0.5 * (r[:, 1:] + r[:, :-1])), dr)
    else:
        xi_steps = _body_steps(body, gait, r, phi[:, 0], 1.0 / (samples_per_cycle * m))

    rows = np.arange(n) * m + m // 2
    rows_r = r[:, rows]
    rdot = (r[:, rows + m // 2] - r[:, rows - m // 2]) / h
    xi = se2.log(se2.path_product(xi_steps.reshape(trials, n, m, 3))) / h
    poses = np.concatenate(
        [np.zeros((trials, 1, 3)), se2.cumulative_product(xi_steps[:, m // 2 : m // 2 + (n - 1) * m])[:, m - 1 :: m]],
        axis=1,
    )
    if body is None:
        power = np.einsum("tni,tnij,tnj->tn", rdot, swimmer.metric(rows_r), rdot)
    else:
        power = body.power(rows_r, rdot)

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
        "departures": departures.to_dict(),
        "initial_state": "pose 0, phase 0 at t = 0; delta from its stationary law N(0, eta^2/(2 alpha))",
        "velocities": (
            "window averages over [t - h/2, t + h/2], h = sample interval"
            if "xi_x" in frame
            else "not recorded (measurement noise): estimated from the noisy positions by the table"
        ),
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
    if body is not None or departures.noise_correlation_cycles > 0:
        frame.attrs["gaitlab"]["departures_description"] = describe_departures(departures)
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


def describe_departures(departures: Departures) -> dict[str, str]:
    """What each active departure does, for the table metadata (module docstring, gaitlab.bodies)."""
    out = {}
    if departures.drag_exponent != 2.0:
        out["drag_exponent"] = (
            f"drag per unit length -c |v|^(k-2) v per link-frame component, k = "
            f"{departures.drag_exponent:g}: power homogeneous of degree k in rdot, "
            f"rate-independent cost integral P^(1/k) dt"
        )
    if departures.lag_cycles > 0:
        out["lag_cycles"] = (
            f"body velocity lags the quasi-static xi_qs(r, rdot) with time constant "
            f"{departures.lag_cycles:g} cycle (body frame, first order); power unchanged"
        )
    if departures.joint_stiffness > 0:
        out["joint_stiffness"] = (
            f"joint springs k_s = {departures.joint_stiffness:g}: power includes "
            f"k_s r . rdot (signed, zero over a closed cycle)"
        )
    if departures.noise_correlation_cycles > 0:
        out["noise_correlation_cycles"] = (
            f"delta driven by low-pass noise of correlation time "
            f"{departures.noise_correlation_cycles:g} cycle; eta rescaled to "
            f"keep delta's stationary spread eta^2 / (2 alpha)"
        )
    return out
