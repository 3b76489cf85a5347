"""Model-free baselines at the same trial budget: CMA-ES (the ``cma`` package) and SPSA.

Both see only what a hardware-in-the-loop user sees: the measured efficiency of each simulated trial
(net displacement per cycle over cost per cycle, cycles cut on the commanded clock). Each trial runs one
candidate gait for the same number of cycles the gaitlab optimizer gets, so budgets compare one to one.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gaitlab.efficiency import measured_cycles
from gaitlab.errors import InputError
from gaitlab.gaits import Fourier, Gait, parse_gait_spec, reciprocal_pair
from gaitlab.simulate import simulate
from gaitlab.studies.simulated import trial_seed
from gaitlab.swimmer import Swimmer
from gaitlab.table import from_frame

METHODS = ("cma", "spsa", "cma-fourier", "spsa-fourier")

#: Gains of each baseline used by the studies: the best mean final true efficiency of a grid
#: (benchmarks/bench_experiments.py GRID) at 9 links from pair:1,6, 30 trials x 30 cycles, on seeds 100 and 101
#: that no study uses. Tuned for the 9-link problem; the 3-link study uses them unchanged. (The functions'
#: own defaults are generic gains for an objective of order one, as in the tests.)
DEFAULTS: dict[str, dict[str, float]] = {
    "cma": {"sigma0": 0.05},
    "cma-fourier": {"sigma0": 0.2},
    "spsa": {"a": 5.0, "c": 0.2},
    "spsa-fourier": {"a": 5.0, "c": 0.2},
}


def search_space(method: str, dim: int, start: str) -> tuple[Any, NDArray]:
    """The start gait in the method's parameterization: the optimizer's own, or a first-order Fourier one."""
    parameterization, p0 = parse_gait_spec(start, dim)
    if not method.endswith("-fourier"):
        return parameterization, p0
    if not start.startswith("pair:"):
        raise InputError(f"the Fourier baselines start from a pair:I,J gait, got {start!r}")
    i, j = (int(v) for v in start.split(":", 1)[1].split(","))
    return reciprocal_pair(dim, i, j, parameterization=Fourier(dim, 1))


class TrialEvaluator:
    """Measured efficiency of one commanded gait in one noisy simulated trial (the baselines' only signal)."""

    def __init__(
        self,
        links: int,
        parameterization: Any,
        cycles: int,
        seed: int,
        noise_scale: float,
        on_trial: Callable[[], None] | None = None,
    ):
        self.swimmer = Swimmer(links)
        self.parameterization = parameterization
        self.cycles = cycles
        self.seed = seed
        self.noise_scale = noise_scale
        self.trials = 0
        self.on_trial = on_trial

    def __call__(self, params: NDArray) -> float:
        gait = Gait(self.parameterization, np.asarray(params, dtype=float))
        seed = trial_seed(self.seed, self.trials)
        frame = simulate(self.swimmer, gait, self.cycles, seed=seed, noise_scale=self.noise_scale)
        self.trials += 1
        table = from_frame(frame)
        efficiency = measured_cycles(table, table.times() * frame.attrs["gaitlab"]["phase_rate"]).efficiency
        if self.on_trial is not None:
            self.on_trial()
        return efficiency


def cma_es(
    evaluate: Callable[[NDArray], float], p0: NDArray, budget: int, seed: int, sigma0: float = 0.2
) -> list[NDArray]:
    """CMA-ES maximizing measured efficiency; returns its recommendation (the distribution mean) after each
    trial. The population is small (4-8, chosen to use the whole budget: 30 trials -> 6 x 5 generations;
    the package's default for 264 parameters, 20, would allow only one and a half generations). Trials left
    over after the last whole generation are not run (they keep the last mean)."""
    import cma

    # the population (4..8) that wastes the fewest trials of the budget (30 -> 6: five generations)
    popsize = min(range(8, 3, -1), key=lambda size: budget % size if budget >= size else budget)
    es = cma.CMAEvolutionStrategy(p0, sigma0, {"popsize": popsize, "seed": seed + 1, "verbose": -9})
    recommended: list[NDArray] = []
    while budget - len(recommended) >= popsize:
        candidates = es.ask()
        scores = [-evaluate(candidate) for candidate in candidates]
        before = np.array(es.mean, dtype=float)
        es.tell(candidates, scores)
        # the mean moves only once the whole generation is measured
        recommended += [before] * (popsize - 1) + [np.array(es.mean, dtype=float)]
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
        recommended.append(p.copy())  # after the first trial of the pair the estimate has not moved yet
        p = p + ak * gradient
        recommended.append(p.copy())
        k += 1
    while len(recommended) < budget:
        recommended.append(p.copy())
    return recommended


def run_baseline(
    method: str,
    links: int,
    start: str,
    iterations: int,
    cycles: int,
    seed: int,
    noise_scale: float = 1.0,
    on_trial: Callable[[], None] | None = None,
    **settings: float,
) -> dict[str, Any]:
    """One baseline run in the result layout of ``optimize.run_simulated_optimization``; ``on_trial()`` is
    called after every simulated trial. ``settings`` override the method's gains (CMA-ES: ``sigma0``;
    SPSA: ``a``, ``c``); the defaults are :data:`DEFAULTS`."""
    if method not in METHODS:
        raise InputError(f"unknown baseline {method!r}; choose one of {', '.join(METHODS)}")
    parameterization, p0 = search_space(method, links - 1, start)
    evaluate = TrialEvaluator(links, parameterization, cycles, seed, noise_scale, on_trial)
    search: Callable[..., list[NDArray]] = cma_es if method.startswith("cma") else spsa
    gains = {**DEFAULTS[method], **settings}
    unknown = set(gains) - set(DEFAULTS[method])
    if unknown:
        raise InputError(f"baseline {method!r} has no setting {', '.join(sorted(unknown))}")
    recommended = search(evaluate, p0, iterations, seed, **gains)
    # aligned with the gaitlab optimizer's history: entry k is the gait recommended after k trials (entry 0 is
    # the start), "final" the one after the last trial
    after = [np.asarray(p0, dtype=float), *recommended]
    return {
        "settings": {"method": method, **gains},
        "parameterization": parameterization.to_dict(),
        "history": [{"iteration": k, "params": p.tolist()} for k, p in enumerate(after[:-1])],
        "final": {"params": after[-1].tolist()},
        "trials": evaluate.trials,
    }
