"""Model-free baselines at the same trial budget: CMA-ES (the ``cma`` package) and SPSA.

Both see only what a hardware-in-the-loop user sees: the measured efficiency of each simulated trial
(net displacement per cycle over cost per cycle, cycles cut on the commanded clock). Each trial runs one
candidate gait for the same number of cycles the gaitlab optimizer gets, so budgets compare one to one.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray

from gaitlab.gaits import Fourier, Gait, parse_gait_spec, reciprocal_pair
from gaitlab.optimize import measured_cycles, trial_seed
from gaitlab.simulate import simulate
from gaitlab.swimmer import Swimmer
from gaitlab.table import from_frame

METHODS = ("cma", "spsa", "cma-fourier", "spsa-fourier")


def _parameterization(method: str, dim: int, start: str) -> tuple[Any, NDArray]:
    """The start gait in the method's parameterization: the optimizer's own, or a first-order Fourier one."""
    parameterization, p0 = parse_gait_spec(start, dim)
    if not method.endswith("-fourier"):
        return parameterization, p0
    if not start.startswith("pair:"):
        raise ValueError(f"the Fourier baselines start from a pair:I,J gait, got {start!r}")
    i, j = (int(v) for v in start.split(":", 1)[1].split(","))
    return reciprocal_pair(dim, i, j, parameterization=Fourier(dim, 1))


class TrialEvaluator:
    """Measured efficiency of one commanded gait in one noisy simulated trial (the baselines' only signal)."""

    def __init__(self, links: int, parameterization: Any, cycles: int, seed: int, noise_scale: float):
        self.swimmer = Swimmer(links)
        self.parameterization = parameterization
        self.cycles = cycles
        self.seed = seed
        self.noise_scale = noise_scale
        self.trials = 0

    def __call__(self, params: NDArray) -> float:
        gait = Gait(self.parameterization, np.asarray(params, dtype=float))
        frame = simulate(self.swimmer, gait, self.cycles, seed=trial_seed(self.seed, self.trials), noise_scale=self.noise_scale)
        self.trials += 1
        table = from_frame(frame)
        return measured_cycles(table, table.times() * frame.attrs["gaitlab"]["phase_rate"]).efficiency


def cma_es(evaluate: Callable[[NDArray], float], p0: NDArray, budget: int, seed: int, sigma0: float = 0.2) -> list[NDArray]:
    """CMA-ES maximizing measured efficiency; returns its recommendation (the distribution mean) after each
    trial. Trials left over after the last whole generation are not run (they keep the last mean)."""
    import cma

    popsize = max(4, min(8, budget // 3))
    es = cma.CMAEvolutionStrategy(p0, sigma0, {"popsize": popsize, "seed": seed + 1, "verbose": -9})
    recommended: list[NDArray] = []
    while budget - len(recommended) >= popsize:
        candidates = es.ask()
        scores = [-evaluate(candidate) for candidate in candidates]
        es.tell(candidates, scores)
        recommended += [np.array(es.mean, dtype=float)] * popsize
    recommended += [np.array(es.mean, dtype=float)] * (budget - len(recommended))
    return recommended


def spsa(
    evaluate: Callable[[NDArray], float], p0: NDArray, budget: int, seed: int, a: float = 0.5, c: float = 0.1
) -> list[NDArray]:
    """Simultaneous-perturbation stochastic approximation ascent (Spall 1998 gains, A = budget / 20);
    two trials a step, the last odd trial (if any) repeats the final recommendation."""
    rng = np.random.default_rng(seed)
    p = np.asarray(p0, dtype=float).copy()
    stability = budget / 20
    recommended: list[NDArray] = []
    k = 0
    while len(recommended) + 2 <= budget:
        ak = a / (k + 1 + stability) ** 0.602
        ck = c / (k + 1) ** 0.101
        delta = rng.choice([-1.0, 1.0], size=p.size)
        gradient = (evaluate(p + ck * delta) - evaluate(p - ck * delta)) / (2 * ck) * delta
        p = p + ak * gradient
        recommended += [p.copy(), p.copy()]
        k += 1
    while len(recommended) < budget:
        recommended.append(p.copy())
    return recommended


def run_baseline(
    method: str, links: int, start: str, iterations: int, cycles: int, seed: int, noise_scale: float = 1.0
) -> dict[str, Any]:
    """One baseline run in the result layout of ``optimize.run_simulated_optimization``."""
    if method not in METHODS:
        raise ValueError(f"unknown baseline {method!r}; choose one of {', '.join(METHODS)}")
    parameterization, p0 = _parameterization(method, links - 1, start)
    evaluate = TrialEvaluator(links, parameterization, cycles, seed, noise_scale)
    search: Callable[..., list[NDArray]] = cma_es if method.startswith("cma") else spsa
    recommended = search(evaluate, p0, iterations, seed)
    return {
        "parameterization": parameterization.to_dict(),
        "history": [{"iteration": k, "params": p.tolist()} for k, p in enumerate(recommended)],
        "final": {"params": recommended[-1].tolist()},
    }

