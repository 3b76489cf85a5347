"""What a loop left running keeps (gaitlab.optimize): the best gait measured so far and whether it has
converged, as rules on the optimizer's history (one report per trial with ``params``,
``measured_efficiency``, ``measured_se`` and the step rule's ``radius``).

Best so far: trials of the same gait (equal ``params``) are pooled by inverse-variance weighting; the best
gait is the one whose lower confidence bound ``m - z se`` is largest. A lucky noisy trial (large se) is
discounted by its own noise, and a gait measured again (a held gait) earns a tighter bound.

Convergence: the last ``patience`` trials were all taken at the trust radius's floor (the step rule cannot
shrink further; a rule without a radius floor skips this test) and none measured significantly above the
best gait before it: ``m_i - m_best < z_gain sqrt(se_i^2 + se_best^2)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gaitlab.errors import InputError


@dataclass(frozen=True)
class BestGait:
    """The best gait: its ``params``, pooled ``efficiency`` and ``standard_error``, the lower ``bound``, the
    ``trials`` (history indices) pooled into it."""

    params: list
    efficiency: float
    standard_error: float
    bound: float
    trials: list

    def to_dict(self) -> dict:
        return {
            "params": list(self.params),
            "measured_efficiency": self.efficiency,
            "measured_se": self.standard_error,
            "lower_bound": self.bound,
            "trials": list(self.trials),
        }


def pooled_gaits(history: list[dict]) -> list[tuple[tuple, float, float, list]]:
    """(params, pooled efficiency, pooled standard error, trial indices) per distinct gait, in order of first
    trial. A trial with zero or missing standard error counts with the smallest positive one seen."""
    groups: dict[tuple, list[int]] = {}
    for i, h in enumerate(history):
        groups.setdefault(tuple(float(v) for v in h["params"]), []).append(i)
    positive = [h["measured_se"] for h in history if h.get("measured_se") and h["measured_se"] > 0]
    floor = min(positive) if positive else 1.0
    out = []
    for params, idx in groups.items():
        m = np.array([history[i]["measured_efficiency"] for i in idx], dtype=float)
        se = np.array([history[i].get("measured_se") or floor for i in idx], dtype=float)
        w = 1.0 / se**2
        out.append((params, float(np.sum(w * m) / w.sum()), float(1.0 / np.sqrt(w.sum())), idx))
    return out


def best_so_far(history: list[dict], z: float = 1.0) -> BestGait | None:
    """The gait with the largest lower bound ``m - z se`` over the history (module docstring); None if empty."""
    if not history:
        return None
    if not np.isfinite(z) or z < 0:
        raise ValueError(f"z must be a finite number >= 0; got {z!r}")
    pooled = pooled_gaits(history)
    bounds = [m - z * se for _, m, se, _ in pooled]
    k = int(np.argmax(bounds))
    params, m, se, idx = pooled[k]
    return BestGait(list(params), m, se, float(bounds[k]), idx)


def converged(
    history: list[dict], radius_floor: float | None, patience: int = 3, z_gain: float = 2.0, z_best: float = 1.0
) -> bool:
    """Whether the loop has converged after the last trial of ``history`` (module docstring)."""
    if patience < 1:
        raise ValueError(f"patience must be >= 1; got {patience!r}")
    if len(history) < patience + 1:
        return False
    recent = history[-patience:]
    if radius_floor is not None and any(h.get("radius", np.inf) > radius_floor * (1 + 1e-9) for h in recent):
        return False
    for i in range(len(history) - patience, len(history)):
        before = best_so_far(history[:i], z_best)
        assert before is not None, "history[:i] holds at least one trial (i >= 1)"
        h = history[i]
        if h["measured_efficiency"] - before.efficiency >= z_gain * np.hypot(h["measured_se"], before.standard_error):
            return False
    return True


class ExploringGait:
    """A commanded gait plus a designed exploration perturbation: ``shape(phi) = gait.shape(phi) + e(phi)``
    with e an Ornstein-Uhlenbeck process in phase, per joint, of stationary spread ``amplitude`` (rad) and
    correlation time ``correlation_cycles`` (in cycles), sampled exactly on a grid of 64 points a cycle and
    interpolated linearly; the same ``seed`` gives the same perturbation. A slow perturbation (correlation
    time of a cycle or more) moves the shape slowly, so a body whose velocity lags its shape changes is
    probed where it is nearly quasi-static. ``nominal`` is the gait without the perturbation."""

    GRID = 64  # points a cycle

    def __init__(self, gait, amplitude: float, correlation_cycles: float, seed: int = 0, cycles: int = 1024):
        self.check({"amplitude": amplitude, "correlation_cycles": correlation_cycles})
        self.nominal = gait
        self.parameterization = getattr(gait, "parameterization", None)
        self.params = getattr(gait, "params", None)
        self.amplitude = float(amplitude)
        self.correlation_cycles = float(correlation_cycles)
        self.seed = int(seed)
        dim = int(np.shape(gait.shape(np.zeros(1)))[-1])
        n = int(cycles) * self.GRID
        a = np.exp(-1.0 / (self.GRID * self.correlation_cycles))
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 7541]))
        z = rng.standard_normal((n + 1, dim))
        e = np.empty_like(z)
        e[0] = z[0]
        innovation = np.sqrt(1.0 - a * a)
        for i in range(1, n + 1):  # exact AR(1) sampling of the OU process on the grid
            e[i] = a * e[i - 1] + innovation * z[i]
        self._path = self.amplitude * e
        self._span = float(cycles) * 2 * np.pi

    @staticmethod
    def check(exploration: dict) -> None:
        if not isinstance(exploration, dict) or set(exploration) != {"amplitude", "correlation_cycles"}:
            raise InputError(
                f"exploration must be {{'amplitude': rad, 'correlation_cycles': cycles}}; got {exploration!r}",
                field="exploration",
            )
        for key, (low, high) in {"amplitude": (0.0, 1.0), "correlation_cycles": (0.01, 100.0)}.items():
            v = exploration[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or not low <= v <= high:
                raise InputError(
                    f"exploration {key} must be a number in [{low:g}, {high:g}]; got {v!r}", field="exploration"
                )

    def to_dict(self) -> dict:
        """The nominal gait's dict with the exploration that perturbs it (its settings and seed)."""
        return {
            **self.nominal.to_dict(),
            "exploration": {
                "amplitude": self.amplitude,
                "correlation_cycles": self.correlation_cycles,
                "seed": self.seed,
            },
        }

    def perturbation(self, phi) -> np.ndarray:
        """e(phi) (..., d) at unwrapped phases phi (the path repeats after its ``cycles``)."""
        phi = np.mod(np.asarray(phi, dtype=float), self._span)
        x = phi / (2 * np.pi) * self.GRID
        i = np.floor(x).astype(int)
        f = (x - i)[..., None]
        return (1.0 - f) * self._path[i] + f * self._path[i + 1]

    def shape(self, phi) -> np.ndarray:
        return self.nominal.shape(phi) + self.perturbation(phi)
