"""Beyond the ideal swimmer (issue 14, targets): gaitlab's loop on modified bodies beside the modified body's
own true optimum, a 25-point serpenoid grid and CMA-ES, all at 30 trials x 30 cycles from pair starts.

Cells (case x links x seed x method), each an independent run appended to ``benchmarks/beyond_ideal_runs.jsonl``
(finished cells are not rerun; ``--cases``, ``--links``, ``--seeds``, ``--methods`` choose a subset; ``--runs PATH``
appends new cells to PATH instead, a file outside the repository that a rebase cannot replace):

- ``gaitlab``: GaitOptimizer with its defaults (trust step, cost measured from the power column with the
  power exponent fitted per trial, best-so-far by lower confidence bound, hold at convergence) through
  ``run_simulated_optimization``. Reported: ``final`` = the best gait by the loop's rule, the last
  proposal, and the best gait the loop commanded (all noise-free true efficiencies of the modified body).
- ``grid``: serpenoid gaits, amplitude in GRID_AMPLITUDES x wave number in GRID_WAVES (25 trials, one each),
  then the 5 best measured are measured once more (the budget's other 5 trials); the gait with the best
  pooled measurement is the grid's answer.
- ``cma``: gaitlab.studies.baselines.cma_es in the loop's parameterization from the same start (its tuned
  sigma0), the distribution mean after the last generation.

Cases ``noise`` and ``noise-ls`` record the ideal body through a tracker (MEASUREMENT: 30 samples per cycle,
white noise on the shapes and poses); every method sees the same noisy trials and the ceiling is the ideal
body's optimum. They differ in the loop's connection fit only (MODEL_OPTIONS), so the grid and CMA-ES run
once, under ``noise``.

The grid and CMA-ES see the measured efficiency of each trial with the body's true exponent
(integral P^(1/k) dt, cycles cut on the commanded clock), so they are not handicapped by the exponent fit.

Run: ``python -m benchmarks.bench_beyond_ideal [--cases ideal,k3,lag,noise] [--links 3,9] [--seeds 0,1,2,3]
[--methods gaitlab,grid,cma] [--runs PATH] [--table-only] [--optima] [--diagnose] [--write]``
(``--optima`` computes the missing true optima,
minutes of CPU for a 9-link modified body; without it the table uses benchmarks/beyond_ideal_optima.json)
(one worker process: gaitlab.studies.experiments.make_executor).
"""

from __future__ import annotations

import datetime
import json
import os
import platform
import sys
import time
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from benchmarks.results import publish
from gaitlab.bodies import Body, Departures
from gaitlab.efficiency import cycle_phases, measured_cycles
from gaitlab.gaits import Gait, parse_gait_spec
from gaitlab.simulate import simulate
from gaitlab.studies.baselines import DEFAULTS, cma_es
from gaitlab.studies.simulated import cached_true_optimum, run_simulated_optimization, trial_seed
from gaitlab.swimmer import Swimmer
from gaitlab.table import from_frame

RUNS = Path(__file__).with_name("beyond_ideal_runs.jsonl")
DIAGNOSTIC = RUNS.with_name("beyond_ideal_diagnostic.json")
STARTS = {3: "pair:0,1", 9: "pair:1,6"}
TRIALS, CYCLES = 30, 30
CASES = {
    "ideal": ("ideal swimmer, metric fitted from power", Departures(), 0.9),
    "k3": ("power exponent 3 (quadratic drag), exponent fitted", Departures(drag_exponent=3.0), 0.9),
    "lag": ("inertia: body lag 0.1 cycle", Departures(lag_cycles=0.1), 0.9),
    # designed exploration for the simulator loop: the same body probed by slower exploration noise
    "lag-slow": (
        "body lag 0.1 cycle, exploration noise correlation 0.5 cycle",
        Departures(lag_cycles=0.1, noise_correlation_cycles=0.5),
        0.9,
    ),
    # the same body, the loop's model fitting the body lag (gaitlab.lag, LocalModel(body_lag="fit"))
    "lag-model": (
        'inertia: body lag 0.1 cycle, lag-aware model (`body_lag="fit"`, gaitlab.lag at branch `lag` e2395ee)',
        Departures(lag_cycles=0.1),
        0.9,
    ),
    # the same body as k3, the measured cost a Finsler metric (gaitlab.finsler, LocalModel(metric="finsler"))
    "k3-finsler": (
        'power exponent 3 (quadratic drag), exponent fitted, Finsler cost (`metric="finsler"`, branch `k3`)',
        Departures(drag_exponent=3.0),
        0.9,
    ),
    # the k3 body explored by band-limited noise (correlation 0.02 cycle, 4 samples): the white noise's
    # velocity is half below the recording's resolution, which a nonlinear body averages (RESULTS.md)
    "k3-band": (
        "power exponent 3 (quadratic drag), exponent fitted, exploration noise correlation 0.02 cycle",
        Departures(drag_exponent=3.0, noise_correlation_cycles=0.02),
        0.9,
    ),
    "ideal-finsler": (
        'ideal swimmer, metric fitted from power, Finsler cost (`metric="finsler"`, branch `k3`)',
        Departures(),
        0.9,
    ),
    # recorded cells of gaitlab.lag's first form (target S xi + tau D xi on S-smoothed regressors, 97959c8)
    "lag-model-v1": (
        "inertia: body lag 0.1 cycle, lag-aware model, first form (S xi + tau D xi; branch `lag` 97959c8)",
        Departures(lag_cycles=0.1),
        0.9,
    ),
    # the ideal body recorded by a tracker (the score's calibration noise, MEASUREMENT below)
    "noise": (
        "measurement noise 0.03 rad at 30 samples per cycle (pose 0.003, 0.003 body lengths, 0.03 rad), "
        "connection corrected for the noise (`shape_noise='auto'`, the loop's default)",
        Departures(),
        0.9,
    ),
    "noise-ls": (
        "measurement noise 0.03 rad at 30 samples per cycle, connection by least squares "
        "(`shape_noise=None`, the loop's default on branch beyondruns only)",
        Departures(),
        0.9,
    ),
    # the noise case with the power exponent corrected for the noise too (gaitlab.exponent, branch noiseloop)
    "noise-k": (
        "measurement noise 0.03 rad at 30 samples per cycle, connection and power exponent corrected for the "
        "noise (`shape_noise='auto'`, the exponent's errors-in-variables fit: branch noiseloop)",
        Departures(),
        0.9,
    ),
    # the same noisy trials with the true metric named (cost swimmer): the connection is the only fit
    "noise-truecost": (
        "measurement noise 0.03 rad at 30 samples per cycle, connection corrected, the true cost named "
        "(`cost='swimmer'`: no metric or exponent fitted; what the measured cost costs)",
        Departures(),
        0.9,
    ),
    # recorded cells of gaitlab.lag with tau on the de-lagged target's own design (branch `lagtau` 06766fd)
    "lag-model-tau": (
        'inertia: body lag 0.1 cycle, lag-aware model (`body_lag="fit"`, tau on the de-lagged design: '
        "branch `lagtau` 06766fd, 5a45b4f before the rebase)",
        Departures(lag_cycles=0.1),
        0.9,
    ),
    # gaitlab.lag: tau per body-velocity component at the richest phase order, combined (branch `lagtau`)
    "lag-model-gls": (
        'inertia: body lag 0.1 cycle, lag-aware model (`body_lag="fit"`, tau per component combined: '
        "gaitlab.lag as merged on main 8e7b736 from branch `lagtau` 928e6cd; cells of main 61790ae)",
        Departures(lag_cycles=0.1),
        0.9,
    ),
    # gaitlab.lag with the lag in the model's efficiency (ModelField.mix) and body_lag="auto" (branch `lagruns`)
    "lag-auto": (
        'inertia: body lag 0.1 cycle, lag-aware model (`body_lag="auto"`, the fitted lag also in the model\'s '
        "efficiency: branch `lagruns` 0a01a1a)",
        Departures(lag_cycles=0.1),
        0.9,
    ),
    # the same, the lag pooled over the loop's trials (gaitlab.lag.pooled_lag; branch `lagruns`)
    "lag-pooled": (
        'inertia: body lag 0.1 cycle, lag-aware model (`body_lag="auto"`: the lag pooled over the trials and '
        "in the model's efficiency; branch `lagruns`)",
        Departures(lag_cycles=0.1),
        0.9,
    ),
}
MEASUREMENT = {
    case: {"samples_per_cycle": 30, "shape_noise": 0.03, "pose_noise": (0.003, 0.003, 0.03)}
    for case in ("noise", "noise-ls", "noise-k", "noise-truecost")
}  # simulate's sampling and tracking-noise settings of a case (default: 200 samples per cycle, no noise)
MODEL_OPTIONS = {
    "k3-finsler": {"metric": "finsler"},
    "ideal-finsler": {"metric": "finsler"},
    "lag-model": {"body_lag": "fit"},
    "lag-model-v1": {"body_lag": "fit"},
    "noise": {"shape_noise": "auto"},
    "noise-ls": {"shape_noise": None},
    "noise-k": {"shape_noise": "auto"},
    "noise-truecost": {"shape_noise": "auto"},
    "lag-model-tau": {"body_lag": "fit"},
    "lag-model-gls": {"body_lag": "fit"},
    "lag-auto": {"body_lag": "auto"},
    "lag-pooled": {"body_lag": "auto"},
}  # LocalModel settings of a case's gaitlab cells
COST = {"noise-truecost": "swimmer"}  # the gaitlab cells' cost where it is not measured from the power column
TARGETS = {
    "ideal": {9: 0.95},
    "k3": {3: 0.9, 9: 0.9},
    "k3-finsler": {3: 0.9, 9: 0.9},
    "k3-band": {3: 0.9, 9: 0.9},
    "ideal-finsler": {9: 0.95},
    "lag": {3: 0.9, 9: 0.9},
    "lag-slow": {3: 0.9, 9: 0.9},
    "lag-model": {3: 0.9, 9: 0.9},
    "lag-model-v1": {3: 0.9, 9: 0.9},
    "noise": {3: 0.9, 9: 0.9},
    "noise-ls": {3: 0.9, 9: 0.9},
    "noise-k": {3: 0.9, 9: 0.9},
    "noise-truecost": {3: 0.9, 9: 0.9},
    "lag-model-tau": {3: 0.9, 9: 0.9},
    "lag-model-gls": {3: 0.9, 9: 0.9},
    "lag-auto": {3: 0.9, 9: 0.9},
    "lag-pooled": {3: 0.9, 9: 0.9},
}
TRIAL_FIELDS = (  # the per-trial record kept with a gaitlab cell (the optimizer's history entries)
    "params",
    "true_efficiency",
    "measured_efficiency",
    "measured_se",
    "predicted_efficiency",
    "model_efficiency",
    "gradient_norm",
    "radius",
    "trust",
    "step",
    "action",
    "converged",
    "body_lag",
)
GRID_AMPLITUDES = np.linspace(0.3, 1.5, 5)
GRID_WAVES = -np.linspace(0.3, 1.5, 5)  # negative: the wave runs head to tail and the swimmer moves +x
SAMPLES = 256
OPTIMUM_OF = {
    "k3-finsler": "k3",
    "k3-band": "k3",
    "ideal-finsler": "ideal",
    "lag-slow": "lag",
    "lag-model": "lag",
    "lag-model-v1": "lag",
    "noise": "ideal",
    "noise-ls": "ideal",
    "noise-k": "ideal",
    "noise-truecost": "ideal",
    "lag-model-tau": "lag",
    "lag-model-gls": "lag",
    "lag-auto": "lag",
    "lag-pooled": "lag",
}  # cases whose body (hence true optimum) is another case's
# cells of earlier code, kept in the runs file; never run again
RECORDED_ONLY = {"lag-model-v1", "lag-model", "lag-model-tau", "lag-model-gls", "lag-auto"}


def _body(links: int, departures: Departures):
    swimmer = Swimmer(links)
    return swimmer if departures.body_is_ideal else Body(swimmer, departures)


def _truth(body, parameterization, params) -> float:
    return float(body.evaluate_cycle(parameterization.shapes(np.asarray(params), cycle_phases(SAMPLES))).efficiency)


class _Trials:
    """One noisy 30-cycle trial of a gait, measured as a model-free user measures it (true exponent k)."""

    def __init__(self, links: int, departures: Departures, parameterization, seed: int, measurement: dict):
        self.swimmer, self.departures, self.parameterization, self.seed, self.measurement = (
            Swimmer(links),
            departures,
            parameterization,
            seed,
            measurement,
        )
        self.cost = SimpleNamespace(exponent=departures.drag_exponent)
        self.count = 0

    def __call__(self, params) -> float:
        frame = simulate(
            self.swimmer,
            Gait(self.parameterization, np.asarray(params, dtype=float)),
            CYCLES,
            seed=trial_seed(self.seed, self.count),
            departures=self.departures,
            **self.measurement,
        )
        self.count += 1
        table = from_frame(frame)
        phase = table.times() * frame.attrs["gaitlab"]["phase_rate"]
        return measured_cycles(table, phase, "x", self.cost, source="power").efficiency


def run_cell(cell: dict) -> dict:
    """One (case, links, seed, method) cell; returns its record (true efficiencies, CPU seconds), or the
    error that stopped it (recorded, so the table says which cells failed and why)."""
    t0 = time.process_time()
    code = _commit()  # at the start: the code the cell runs
    try:
        return {**_run_cell(cell), "code": code}
    except Exception as exc:  # a failed cell is a result to report, not a reason to stop the others
        return {**cell, "error": f"{type(exc).__name__}: {exc}", "cpu_s": time.process_time() - t0, "code": code}


def _run_cell(cell: dict) -> dict:
    warnings.simplefilter("ignore")
    case, links, seed, method = cell["case"], cell["links"], cell["seed"], cell["method"]
    departures, measurement = CASES[case][1], MEASUREMENT.get(case, {})
    body = _body(links, departures)
    start = STARTS[links]
    t0 = time.process_time()
    out = dict(cell)
    if method == "gaitlab":
        result = run_simulated_optimization(
            links,
            start,
            iterations=TRIALS,
            cycles=CYCLES,
            seed=seed,
            step="trust",
            cost=COST.get(case, "measured"),
            departures=departures,
            optimum=False,
            model_options=MODEL_OPTIONS.get(case),
            **measurement,
        ).to_dict()
        hist = result["history"]
        first = next((h["iteration"] for h in hist if h.get("converged")), None)
        out.update(
            final=result["final"]["true_efficiency"],
            proposal=result["proposal"]["true_efficiency"],
            best_measured=result["best_measured"]["true_efficiency"],
            converged_at=first,
            best_trials=result["final"]["trials"],
            exponents=[(h.get("power_exponent") or {}).get("value") for h in hist],
            true_by_trial=[h["true_efficiency"] for h in hist],
            lag_by_trial=[(h.get("body_lag") or {}).get("cycles") for h in hist],
            trials_record=[{k: h.get(k) for k in TRIAL_FIELDS} for h in hist],
        )
    elif method == "grid":
        parameterization, _ = parse_gait_spec(start, links - 1)
        measure = _Trials(links, departures, parameterization, seed, measurement)
        points = [(a, w) for a in GRID_AMPLITUDES for w in GRID_WAVES]
        gaits = [parse_gait_spec(f"serpenoid:{a},{w}", links - 1)[1] for a, w in points]
        first = np.array([measure(p) for p in gaits])
        top = np.argsort(first)[::-1][: TRIALS - len(gaits)]
        pooled = first.copy()
        for i in top:
            pooled[i] = 0.5 * (first[i] + measure(gaits[i]))
        pick = int(np.argmax(np.where(np.isin(np.arange(len(gaits)), top), pooled, -np.inf)))
        truths = [_truth(body, parameterization, p) for p in gaits]
        out.update(final=truths[pick], grid_point=list(points[pick]), grid_ceiling=max(truths), trials=measure.count)
    elif method == "cma":
        parameterization, p0 = parse_gait_spec(start, links - 1)
        measure = _Trials(links, departures, parameterization, seed, measurement)
        recommended = cma_es(measure, p0, TRIALS, seed, **DEFAULTS["cma"])
        out.update(final=_truth(body, parameterization, recommended[-1]), trials=measure.count)
    else:
        raise ValueError(f"unknown method {method!r}")
    out["cpu_s"] = time.process_time() - t0
    if method == "gaitlab":
        named = (MODEL_OPTIONS.get(case) or {}).get("metric")
        out["metric_regression"] = (
            f"none (cost hypothesis {COST[case]!r})"
            if case in COST
            else f"{named} (gaitlab.finsler.measured_metric)"
            if named
            else "ShapeMetricRegression (GaitOptimizer's measured-cost default)"
        )
    out["model_options"] = MODEL_OPTIONS.get(case)
    out["measurement"] = measurement or None
    return out


def _commit() -> str | None:
    """The checkout's commit (with "+" if the tree has changes), recorded with each cell."""
    import subprocess

    root = Path(__file__).resolve().parent.parent  # the checkout (the pathspec gaitlab is relative to it)
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True)
        dirty = subprocess.run(["git", "status", "--porcelain", "gaitlab"], cwd=root, capture_output=True, text=True)
    except OSError:
        return None
    return head.stdout.strip() + ("+" if dirty.stdout.strip() else "") if head.returncode == 0 else None


def _optimum(cell: dict) -> float:
    warnings.simplefilter("ignore")
    d = CASES[cell["case"]][1]  # the exploration noise does not change the body: its optimum is the body's
    body = Departures(drag_exponent=d.drag_exponent, lag_cycles=d.lag_cycles, joint_stiffness=d.joint_stiffness)
    return cached_true_optimum(cell["links"], STARTS[cell["links"]], "x", SAMPLES, body)[1]


def gradient_diagnostic(links: int = 9, seeds: int = 4) -> list[str]:
    """What limits the measured-cost loop at 9 links: the cosine between the fitted model's efficiency
    gradient and the true one at one gait (serpenoid A = 0.6, 1 wave head to tail), one 30-cycle trial per
    seed, for the measured metric (joint ridge, MetricRegression; dM under its own ridge,
    SeparateRidgeMetricRegression; M(r) in shape coordinates, ShapeMetricRegression, the optimizer's
    default), for that gradient shrunk per parameter by its own bootstrap signal/noise (g_j max(0, 1 -
    var_j / g_j^2), var_j over 100 moving-block replicates, LocalModel.replicates: the signal-to-noise step
    direction) and for the true cost named as a hypothesis (cost swimmer: connection fitted, metric exact)."""
    from gaitlab.efficiency import ModelField, align_phase, efficiency_and_gradient
    from gaitlab.metric import MetricRegression, SeparateRidgeMetricRegression, ShapeMetricRegression
    from gaitlab.model import LocalModel
    from gaitlab.score import block_indices, block_length

    warnings.simplefilter("ignore")
    swimmer = Swimmer(links)
    par, p0 = parse_gait_spec("serpenoid:0.6,-1", links - 1)
    truth = efficiency_and_gradient(swimmer, par, p0, "x", SAMPLES).gradient
    shape = dict(cost="measured", metric=ShapeMetricRegression(), power_exponent=2.0)
    variants = {  # name: (LocalModel settings, shrink the gradient by its bootstrap signal/noise)
        "measured, joint ridge": (dict(cost="measured", metric=MetricRegression(), power_exponent=2.0), False),
        "measured, dM own ridge": (
            dict(cost="measured", metric=SeparateRidgeMetricRegression(), power_exponent=2.0),
            False,
        ),
        "measured, M(r) in shape coordinates": (shape, False),
        "measured, M(r) in shape coordinates, gradient shrunk by its signal/noise": (shape, True),
        "true cost (swimmer)": (dict(cost="swimmer"), False),
    }
    known = json.loads(DIAGNOSTIC.read_text()) if DIAGNOSTIC.is_file() else {}
    cosines: dict = {name: [] for name in variants}
    todo = {name: v for name, v in variants.items() if len(known.get(name, [])) != seeds}  # stored rows are kept
    for seed in range(seeds if todo else 0):
        table = from_frame(simulate(swimmer, Gait(par, p0), CYCLES, seed=seed))
        for name, (options, shrink) in todo.items():
            model = LocalModel(**options).fit(table)
            offset = align_phase(model, par, p0)
            g = efficiency_and_gradient(ModelField(model, offset), par, p0, "x", SAMPLES).gradient
            if shrink:
                rng = np.random.default_rng(seed)
                picks = block_indices(rng, model.n_units_, block_length(model.n_units_), 100)
                weights = np.stack([np.bincount(pick, minlength=model.n_units_) for pick in picks]).astype(float)
                reps = [
                    efficiency_and_gradient(ModelField(rep, offset), par, p0, "x", SAMPLES).gradient
                    for rep in model.replicates(weights)
                ]
                var = np.var(reps, axis=0, ddof=1)
                g = g * np.maximum(0.0, 1.0 - var / np.maximum(g**2, 1e-300))
            cosines[name].append(float(g @ truth / np.linalg.norm(g) / np.linalg.norm(truth)))
    cosines = {name: cosines[name] if name in todo else known[name] for name in variants}
    DIAGNOSTIC.write_text(json.dumps(cosines, indent=1))
    return _diagnosis_rows()


def connection_bias(gait: np.ndarray, seed: int = 0, links: int = 9, exponent: float = 3.0) -> list[str]:
    """What biases the fitted connection on a drag-law body (k != 2), one 30-cycle trial of ``gait`` (pair
    parameterization) per row: the relative error along the fitted cycle (64 phases) of the connection's
    C, B, A, dA against the body's own (gaitlab.bodies: xi, its r and r_dot derivatives, dA by central
    differences of d xi / d r_dot), and the cosine and norm ratio of the efficiency gradient with the fitted
    connection and the body's true cost (so only the connection is fitted), for white exploration noise at
    the simulator's 2 internal steps per sample and at 8, for band-limited noise (correlation 0.02 cycle) and
    for white noise scaled by 0.5 and 0.25;
    then the relative difference between A at the cycle's velocity and A averaged over Gaussian velocity
    clouds of spread sigma per joint (200 draws, 8 phases): the regression's slope is that average (Stein's
    lemma), and the white noise's velocity per internal step is eta / sqrt(h / 2) = 0.2 rad/s a joint."""
    from gaitlab.connection import ConnectionCoefficients
    from gaitlab.efficiency import ModelField, align_phase, efficiency_and_gradient
    from gaitlab.optimize import GaitOptimizer

    warnings.simplefilter("ignore")
    body = Body(Swimmer(links), Departures(drag_exponent=exponent))
    par, _ = parse_gait_spec(STARTS[links], links - 1)
    truth = efficiency_and_gradient(body, par, gait, "x", SAMPLES).gradient

    def true_coefficients(cycle, rate, phi):
        theta, theta_dot = cycle.shape(phi), cycle.derivative(phi) * rate
        q = body._quasi_static(theta, theta_dot, derivatives=True)
        step, d = 1e-5, theta.shape[-1]
        dA = np.stack(
            [
                body._quasi_static(theta + e, theta_dot, derivatives=True)["dxi_drdot"]
                - body._quasi_static(theta - e, theta_dot, derivatives=True)["dxi_drdot"]
                for e in step * np.eye(d)
            ],
            axis=-1,
        ) / (2 * step)
        return ConnectionCoefficients(C=q["xi"], B=q["dxi_dr"], A=q["dxi_drdot"], dA=dA)

    class TrueCost(ModelField):  # the fitted connection's steps, the body's own cost of the cycle
        def mix(self, xi):
            return xi

        def mix_adjoint(self, weights):
            return weights

        def cycle_cost(self, r_mid, dr, phi_mid, dphi, derivatives=True):
            return body.cycle_cost(r_mid, dr, dphi, derivatives)

    rows = []
    phi = np.linspace(0.0, 2 * np.pi, 64, endpoint=False)
    configurations = (  # label, noise correlation (cycles), internal steps per sample, noise scale
        ("white", 0.0, 2, 1.0),
        ("white, 8 internal steps", 0.0, 8, 1.0),
        ("band 0.02", 0.02, 2, 1.0),
        ("white, noise x 0.5", 0.0, 2, 0.5),
        ("white, noise x 0.25", 0.0, 2, 0.25),
    )
    for label, correlation, substeps, scale in configurations:
        departures = Departures(drag_exponent=exponent, noise_correlation_cycles=correlation)
        frame = simulate(Swimmer(links), Gait(par, gait), CYCLES, seed, scale, departures=departures, substeps=substeps)
        table = from_frame(frame)
        model = GaitOptimizer(par, gait, cost="identity").fit_model(table)
        cycle, rate = model.cycle_, model.phase_rate_
        fitted, exact = model.connection_.coefficients(phi), true_coefficients(cycle, rate, phi)
        errors = [
            np.linalg.norm(getattr(fitted, n) - getattr(exact, n)) / np.linalg.norm(getattr(exact, n)) for n in "CBA"
        ] + [np.linalg.norm(fitted.dA - exact.dA) / np.linalg.norm(exact.dA)]
        g = efficiency_and_gradient(TrueCost(model, align_phase(model, par, gait)), par, gait, "x", SAMPLES).gradient
        theta_dot = cycle.derivative(model.phase_) * rate
        spread = np.sqrt(
            np.mean(np.sum((table.shape_velocities() - theta_dot) ** 2, 1)) / np.mean(np.sum(theta_dot**2, 1))
        )
        cosine, ratio = g @ truth / np.linalg.norm(g) / np.linalg.norm(truth), np.linalg.norm(g) / np.linalg.norm(truth)
        rows.append(
            f"| {label} | {spread:.2f} | {' / '.join(f'{e:.3f}' for e in errors)} | {cosine:.3f} ({ratio:.2f}) |"
        )
    phases = np.linspace(0.0, 2 * np.pi, 9)[:-1]
    theta = par.shapes(gait, phases)
    theta_dot = (par.shapes(gait, phases + 1e-4) - par.shapes(gait, phases - 1e-4)) / 2e-4
    A0 = body._quasi_static(theta, theta_dot, derivatives=True)["dxi_drdot"]
    rng = np.random.default_rng(seed)
    for sigma in (0.05, 0.1, 0.14, 0.2):
        cloud = np.mean(
            [
                body._quasi_static(theta, theta_dot + sigma * rng.standard_normal(theta_dot.shape), derivatives=True)[
                    "dxi_drdot"
                ]
                for _ in range(200)
            ],
            axis=0,
        )
        error = np.linalg.norm(cloud - A0) / np.linalg.norm(A0)
        rows.append(f"| A averaged over a velocity cloud of {sigma} rad/s a joint | - | A: {error:.3f} | - |")
    return rows


def _diagnosis_rows() -> list[str]:
    if not DIAGNOSTIC.is_file():
        return []
    cosines = json.loads(DIAGNOSTIC.read_text())
    return [f"| {name} | {', '.join(f'{c:.2f}' for c in cs)} | {np.mean(cs):.2f} |" for name, cs in cosines.items()]


def _out() -> Path:
    """Where new cells are appended: ``--runs PATH`` (a file outside the repository, appended to RUNS later), else
    RUNS."""
    return Path(_arg("runs", [str(RUNS)])[0])


def _done() -> dict:
    done = {}
    for path in dict.fromkeys([RUNS, _out()]):
        if path.is_file():
            for line in path.read_text().splitlines():
                if line.strip():
                    rec = json.loads(line)
                    done[(rec["case"], rec["links"], rec["seed"], rec["method"])] = rec
    return done


def run(cells: list[dict]) -> None:
    from gaitlab.studies.experiments import make_executor

    done = _done()
    todo = [c for c in cells if (c["case"], c["links"], c["seed"], c["method"]) not in done]
    with make_executor("local:1") as pool, open(_out(), "a", encoding="utf-8") as log:
        for rec in pool.map(run_cell, todo):
            log.write(json.dumps(rec) + "\n")
            log.flush()
            keys = ("case", "links", "seed", "method", "error" if "error" in rec else "final", "cpu_s")
            print(json.dumps({k: rec[k] for k in keys}), flush=True)


def _known_optima() -> dict:
    path = RUNS.with_name("beyond_ideal_optima.json")
    return json.loads(path.read_text()) if path.is_file() else {}


def optima(keys: set) -> dict:
    path = RUNS.with_name("beyond_ideal_optima.json")
    known = json.loads(path.read_text()) if path.is_file() else {}
    from gaitlab.studies.experiments import make_executor

    missing = [k for k in sorted(keys) if f"{k[0]}/{k[1]}" not in known]
    with make_executor("local:1") as pool:
        for k, value in zip(missing, pool.map(_optimum, [{"case": k[0], "links": k[1]} for k in missing]), strict=True):
            known = {**(json.loads(path.read_text()) if path.is_file() else {}), **known, f"{k[0]}/{k[1]}": value}
            path.write_text(json.dumps(known, indent=1))
    return known


def table(write: bool, diagnosis: list[str] | None = None) -> str:
    everything = _done()
    failed = [r for r in everything.values() if "error" in r]
    done = {k: r for k, r in everything.items() if "error" not in r}
    keys = {(c, l) for c, l, _, _ in done}
    ceiling = optima(keys) if "--optima" in sys.argv else _known_optima()
    rows = []
    for case, links in sorted(keys, key=lambda k: (list(CASES).index(k[0]), k[1])):
        # the exploration noise changes the data, not the body: lag-slow's ceiling is lag's
        opt = ceiling.get(f"{OPTIMUM_OF.get(case, case)}/{links}")
        if opt is None:  # not computed: absolute efficiencies (the row says so)
            opt = 1.0
        recs = {
            m: sorted(
                [r for (c, l, _, mm), r in done.items() if (c, l, mm) == (case, links, m)], key=lambda r: r["seed"]
            )
            for m in ("gaitlab", "grid", "cma")
        }
        g = recs["gaitlab"]

        def frac(rs, key="final", opt=opt):
            return [r[key] / opt for r in rs]

        def cell(values):
            return "-" if not values else (f"{np.mean(values):.3f} [{min(values):.3f}, {max(values):.3f}]")

        keep = [r["final"] / r["best_measured"] for r in g]
        target = TARGETS[case].get(links)
        seeds = ",".join(str(r["seed"]) for r in g)
        conv = [r["converged_at"] for r in g]
        ks = [np.median([k for k in r["exponents"] if k is not None]) for r in g if any(r["exponents"])]
        rows.append(
            f"| {links} | {CASES[case][0]} | {'not computed (absolute values)' if opt == 1.0 else f'{opt:.4f}'} "
            f"| {len(g)} ({seeds}) | {cell(frac(g))} | "
            f"{cell(frac(g, 'proposal'))} | {cell(frac(g, 'best_measured'))} | {cell(keep)} | "
            f"{cell(frac(recs['grid']))} | {cell(frac(recs['cma']))} | "
            f"{'-' if target is None else f'>= {target:g}'} | {conv} | "
            f"{'-' if not ks else ', '.join(f'{k:.3f}' for k in ks)} | "
            f"{np.mean([r['cpu_s'] for r in g]) if g else float('nan'):.0f} |"
        )
    lines = [
        "## Beyond the ideal swimmer",
        "",
        f"Measured {datetime.date.today().isoformat()} on {platform.machine()} ({os.cpu_count()} cores, shared by "
        f"several sessions; Python {platform.python_version()}) by `python -m benchmarks.bench_beyond_ideal "
        "--write` (cells in benchmarks/beyond_ideal_runs.jsonl, one worker). Issue 14's targets: "
        f"{TRIALS} trials x {CYCLES} cycles from pair starts "
        f"({', '.join(f'{k} links {v}' for k, v in STARTS.items())}), "
        "every efficiency the modified body's noise-free true efficiency in its own cost (integral P^(1/k) dt) "
        "as a fraction of the modified body's true optimum (cached_true_optimum, ellipse + bumps). gaitlab = "
        "GaitOptimizer's defaults (trust step, measured cost with the exponent fitted per trial, `final` = "
        "largest m - 1 se over the measured gaits, hold at convergence); `final` / best commanded = the "
        "loop's final over the best gait it commanded (target >= 0.95). grid = 25 serpenoid gaits (amplitude "
        f"{GRID_AMPLITUDES.min():g}..{GRID_AMPLITUDES.max():g} x waves {GRID_WAVES.max():g}..{GRID_WAVES.min():g}) "
        "+ 5 re-measures of the best five; cma = CMA-ES (sigma0 0.05) in the loop's parameterization. Cells "
        "give mean [min, max] over the seeds listed. converged at = first trial the loop declared "
        "convergence (None: never). k = median fitted exponent over the trials of each seed. CPU = mean "
        "process seconds of a gaitlab run.",
        "",
        "| links | case | true optimum | gaitlab runs (seeds) | gaitlab final | last proposal | best commanded | "
        "final / best commanded | grid | CMA-ES | target | converged at | k fitted | CPU s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        *[
            f"Failed cell: {r['case']}, {r['links']} links, seed {r['seed']}, {r['method']}: {r['error']}"
            + (f" (after {r['cpu_s']:.0f} s CPU)." if r.get("cpu_s") is not None else ".")
            for r in failed
        ],
        "",
        *(
            [
                "What limits the measured cost at 9 links (`--diagnose`): cosine between the fitted model's "
                "efficiency gradient and the true gradient at one gait (serpenoid A = 0.6, one wave head to tail), "
                "one 30-cycle trial per seed (seeds 0-3):",
                "",
                "| model cost | cosine per seed | mean |",
                "|---|---|---|",
                *diagnosis,
                "",
            ]
            if diagnosis
            else []
        ),
        "Measurement noise (case `noise`): the ideal body at 30 samples per cycle, simulate(shape_noise=0.03, "
        "pose_noise=(0.003, 0.003, 0.03)) on every trial of every method (the score calibration's noise; "
        "velocities then estimated from the noisy positions), the model's default shape_noise='auto'; the "
        "ceiling is the ideal body's optimum (the noise does not change the body).",
        "",
    ]
    return publish("Beyond the ideal swimmer", lines, write)


def _arg(name: str, default: list) -> list:
    if f"--{name}" in sys.argv:
        return sys.argv[sys.argv.index(f"--{name}") + 1].split(",")
    return default


if __name__ == "__main__":
    cases = _arg("cases", ["ideal", "k3", "lag", "noise", "noise-ls"])
    links = [int(x) for x in _arg("links", ["3", "9"])]
    seeds = [int(x) for x in _arg("seeds", ["0", "1", "2", "3"])]
    methods = _arg("methods", ["gaitlab", "grid", "cma"])
    if "--connection-bias" in sys.argv:  # a gait file (np.save of pair-parameterization params), seed, exponent
        at = sys.argv.index("--connection-bias")
        gait_file, bias_seed, exponent = (sys.argv[at + 1 : at + 4] + ["3"])[:3]
        print("\n".join(connection_bias(np.load(gait_file), int(bias_seed), exponent=float(exponent))))
        sys.exit(0)
    if "--table-only" not in sys.argv:
        # seed-major order: an interrupted run still has every case at its first seeds
        run(
            [
                {"case": c, "links": n, "seed": s, "method": m}
                for n in links
                for s in seeds
                for c in cases
                for m in methods
                if c not in RECORDED_ONLY
            ]
        )
    table("--write" in sys.argv, gradient_diagnostic() if "--diagnose" in sys.argv else _diagnosis_rows())
