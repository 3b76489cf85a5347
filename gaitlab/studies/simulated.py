"""The simulated optimization study (paper sec. 8): the ask/tell optimizer driven by the simulator of
eq. 18, scored against the swimmer's noise-free efficiency and its true-model optimum (the ceiling)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gaitlab.bodies import Body, Departures
from gaitlab.constants import NOISE_FREE_SAMPLES, cost_of_transport
from gaitlab.defaults import DEFAULTS
from gaitlab.efficiency import cycle_phases, true_optimum
from gaitlab.errors import InputError
from gaitlab.gaits import parse_gait_spec
from gaitlab.optimize import GaitOptimizer
from gaitlab.simulate import simulate
from gaitlab.steps import StepRule
from gaitlab.swimmer import Swimmer

_OPTIMA: dict = {}


def cached_true_optimum(
    links: int,
    start: str,
    direction: str = "x",
    samples: int = NOISE_FREE_SAMPLES,
    departures: Departures | None = None,
    negative_work: Any = "none",
) -> tuple[NDArray, float]:
    """true_optimum for a link count and start spec, computed once per process. With ``departures`` (a
    modified body, gaitlab.bodies) it is the modified body's optimum under its own cost (``negative_work``
    rule), the better of the searches from the ideal swimmer's optimum and from the start."""
    departures = Departures() if departures is None else departures
    key = (links, start, direction, samples, departures, str(negative_work) if not departures.body_is_ideal else None)
    if key not in _OPTIMA:
        parameterization, p0 = parse_gait_spec(start, links - 1)
        if departures.body_is_ideal:
            _OPTIMA[key] = true_optimum(Swimmer(links), parameterization, p0, direction, samples)
        else:
            ideal, _ = cached_true_optimum(links, start, direction, samples)
            body = Body(Swimmer(links), departures, negative_work=negative_work)
            found = [true_optimum(body, parameterization, p, direction, samples) for p in (ideal, p0)]
            _OPTIMA[key] = max(found, key=lambda f: f[1])
    params, value = _OPTIMA[key]
    return params.copy(), value


def trial_seed(seed: int, iteration: int) -> int:
    """Independent, reproducible simulator seed of trial ``iteration`` of a run seeded ``seed``."""
    return int(np.random.SeedSequence([int(seed), int(iteration)]).generate_state(1)[0])


@dataclass(frozen=True)
class SimulatedOptimization:
    """Result of ``run_simulated_optimization``: the gait family (``parameterization.to_dict()``), the run's
    ``settings``, one ``history`` entry per trial (the optimizer's report plus the commanded gait's noise-free
    ``true_efficiency``, ``cost``, ``displacement`` and ``cot``), the ``final`` gait (the best measured so far,
    gaitlab.loop; None without trials), the ``proposal`` the optimizer commands next, the true efficiency of
    the best commanded gait (``best_measured``), whether the loop ``converged`` and the true-model ``optimum``
    (None when not asked for)."""

    parameterization: dict
    settings: dict
    history: list[dict]
    final: dict | None
    proposal: dict
    best_measured: dict
    converged: bool
    optimum: dict | None

    def to_dict(self) -> dict:
        """The result JSON (the keys the CLI writes and the service returns)."""
        return {
            "parameterization": self.parameterization,
            "settings": self.settings,
            "history": [dict(h) for h in self.history],
            "final": self.final,
            "proposal": self.proposal,
            "best_measured": self.best_measured,
            "converged": self.converged,
            "optimum": self.optimum,
        }


def run_simulated_optimization(
    links: int,
    start: str,
    iterations: int = 30,
    cycles: int = 30,
    seed: int = 0,
    noise_scale: float = 1.0,
    step: str | StepRule = DEFAULTS.step,
    progress: Callable[[dict], None] | None = None,
    state_path: Any = None,
    cost: str = DEFAULTS.simulated_cost,
    optimum: bool = True,
    samples: int = DEFAULTS.samples,
    departures: Departures | None = None,
    negative_work: Any = "none",
    samples_per_cycle: int = 200,
    shape_noise: float = 0.0,
    pose_noise: tuple[float, float, float] = (0.0, 0.0, 0.0),
    **settings: Any,
) -> SimulatedOptimization:
    """Optimize a gait of a ``links``-link swimmer in the simulator loop (sec. 8); ``to_dict()`` of the result
    is its JSON ``{"parameterization", "settings", "history": [{"iteration", "params", "true_efficiency",
    "measured_efficiency", "predicted_efficiency", "cot", "step", "Z", ...}], "final": {"params",
    "true_efficiency", "cot", ...}, "proposal": {"params", "true_efficiency", "cot"}, "best_measured",
    "converged", "optimum": {"params", "efficiency", "cot"} or null}``. ``true_efficiency`` is
    ``Swimmer.evaluate_cycle`` of the commanded gait without noise. ``cost`` is the optimizer's cost
    hypothesis: by default the swimmer's viscous power (the simulator's true cost, a named hypothesis);
    "measured" fits the metric from the power column instead (the optimizer's M(r) in shape
    coordinates, metric.ShapeMetricRegression: about 4x the CPU of a trial's fit at 9 links). ``final`` is
    the best gait measured so far by the optimizer's rule (gaitlab.loop: largest m - best_z se, repeats
    pooled; its measured and true efficiency, the trials pooled), ``proposal`` the gait
    the optimizer commands next after the last trial (what ask() would give), ``best_measured`` the true
    efficiency of the best gait the loop commanded, ``converged`` the loop's convergence verdict after the
    last trial. With ``state_path`` the optimizer state is saved after every trial and a run finds and
    resumes it (same seeds, so it ends where an uninterrupted run ends).
    ``progress(entry)`` is called after every trial. ``departures`` (gaitlab.bodies.Departures) simulates a
    modified body; its truth and optimum are then the modified body's, under its cost with the
    ``negative_work`` rule. ``shape_noise`` and ``pose_noise`` add the tracker's measurement noise to every
    trial (gaitlab.simulate.add_tracking_noise); they do not change the body, so its truth and optimum stay.
    """
    departures = Departures() if departures is None else departures
    swimmer = Swimmer(links)
    body = swimmer if departures.body_is_ideal else Body(swimmer, departures, negative_work=negative_work)
    parameterization, p0 = parse_gait_spec(start, links - 1)
    if state_path is not None and Path(state_path).is_file():
        opt = GaitOptimizer.load(state_path)
        if opt.parameterization.to_dict() != parameterization.to_dict():
            raise InputError(f"state file {state_path} holds a different parameterization")
    else:
        options = dict(settings.pop("model_options", None) or {})
        if negative_work != "none":  # the measured cost counts negative power as the truth does
            options.setdefault("negative_work", negative_work)
        opt = GaitOptimizer(
            parameterization, p0, step=step, cost=cost, samples=samples, model_options=options, **settings
        )
    phi = cycle_phases(samples)

    def truth(p: NDArray) -> tuple[float, float, list]:
        ev = body.evaluate_cycle(parameterization.shapes(p, phi), opt.direction)
        return float(ev.efficiency), float(ev.cost), np.asarray(ev.displacement).tolist()

    for i in range(opt.iteration, iterations):
        gait = opt.ask()
        frame = simulate(
            swimmer,
            gait,
            cycles,
            seed=trial_seed(seed, i),
            noise_scale=noise_scale,
            samples_per_cycle=samples_per_cycle,
            shape_noise=shape_noise,
            pose_noise=pose_noise,
            departures=departures,
        )
        report = opt.tell(frame).to_dict()
        gamma, s, disp = truth(np.asarray(report["params"]))
        report.update(true_efficiency=gamma, cost=s, displacement=disp, cot=cost_of_transport(gamma))
        opt.history[-1].update(true_efficiency=gamma, cost=s, displacement=disp, cot=report["cot"])
        if state_path is not None:
            opt.save(state_path)
        if progress is not None:
            progress(dict(report))
    gamma, s, _ = truth(opt.params)
    best = opt.best()
    final = None
    if best is not None:
        best_gamma = truth(np.asarray(best.params))[0]
        final = {
            **best.to_dict(),
            "true_efficiency": best_gamma,
            "cot": cost_of_transport(best_gamma),
            "rule": opt.final()["rule"],
        }
    commanded = [h["true_efficiency"] for h in opt.history[:iterations]]
    ceiling = None
    if optimum:
        params, value = cached_true_optimum(links, start, opt.direction, samples, departures, negative_work)
        ceiling = {"params": params.tolist(), "efficiency": value, "cot": cost_of_transport(value)}
    return SimulatedOptimization(
        parameterization=parameterization.to_dict(),
        settings={
            "links": links,
            "start": start,
            "iterations": iterations,
            "cycles": cycles,
            "seed": seed,
            "noise_scale": noise_scale,
            "step": opt.step.name,
            "cost": opt.cost,
            "samples": samples,
            "departures": departures.to_dict(),
            "negative_work": negative_work,
        },
        history=[dict(h) for h in opt.history[:iterations]],
        final=final,
        proposal={"params": opt.params.tolist(), "true_efficiency": gamma, "cot": cost_of_transport(gamma)},
        best_measured={"true_efficiency": max(commanded) if commanded else None},
        converged=bool(opt.history[-1].get("converged", False)) if opt.history else False,
        optimum=ceiling,
    )
