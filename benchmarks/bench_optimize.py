"""Benchmark of gaitlab.efficiency, gaitlab.optimize, gaitlab.studies.simulated and gaitlab.score: exact
gradients (speed, agreement with finite differences and with the true model), the cost of one optimizer
iteration, full simulated optimizations (paper rule against the trust-region rule, 3 and 9 links, 30 trials
x 30 cycles) and the score's interval coverage and verdict rates. Prints markdown tables;
`python -m benchmarks.bench_optimize [--quick]`.
"""

from __future__ import annotations

import argparse
import platform
import time
import warnings
from statistics import median

import numpy as np

from gaitlab import efficiency as opt
from gaitlab import gaits
from gaitlab.constants import NOISE_FREE_SAMPLES
from gaitlab.model import LocalModel
from gaitlab.optimize import GaitOptimizer
from gaitlab.score import score_gait
from gaitlab.simulate import simulate
from gaitlab.steps import PaperStep, TrustRegionStep
from gaitlab.studies.simulated import cached_true_optimum, run_simulated_optimization
from gaitlab.swimmer import Swimmer
from gaitlab.table import from_frame


def _timed(fn, repeats: int = 5) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return median(times), out


def _cosine(a: np.ndarray, b: np.ndarray) -> float:
    return float(a @ b / np.linalg.norm(a) / np.linalg.norm(b))


def gradients() -> list[str]:
    rows = [
        "| case | params | time (median) | max rel. error vs central FD | cosine model vs true |",
        "|---|---|---|---|---|",
    ]
    rng = np.random.default_rng(0)
    for links, spec in ((3, "pair:0,1"), (9, "pair:1,6")):
        sw = Swimmer(links)
        par, p0 = gaits.parse_gait_spec(spec, links - 1)
        p = p0 + 0.1 * rng.standard_normal(p0.shape)
        t, ev = _timed(lambda sw=sw, par=par, p=p: opt.efficiency_and_gradient(sw, par, p))
        idx = rng.choice(par.n_params, 10, replace=False)
        phi = opt.cycle_phases(NOISE_FREE_SAMPLES)
        errs = []
        for i in idx:
            e = np.zeros_like(p)
            e[i] = 1e-6
            fd = (
                sw.evaluate_cycle(par.shapes(p + e, phi)).efficiency
                - sw.evaluate_cycle(par.shapes(p - e, phi)).efficiency
            ) / 2e-6
            errs.append(abs(fd - ev.gradient[i]) / max(abs(fd), 1e-12))
        rows.append(f"| true swimmer, {links} links | {par.n_params} | {t * 1e3:.0f} ms | {max(errs):.1e} | - |")
    for links, noise in ((3, 0.3), (3, 1.0), (9, 0.3), (9, 1.0)):
        sw = Swimmer(links)
        if links == 3:
            par = gaits.EllipseBumps(2, 30)
            p = np.zeros(par.n_params)
            p[[1, 34]] = 0.8
            p[2] = 1.0
        else:
            par, p = gaits.serpenoid(8, 0.6, 1.0)
        table = from_frame(simulate(sw, gaits.Gait(par, p), 30, seed=1, noise_scale=noise))
        t_fit, model = _timed(lambda table=table: LocalModel(cost="swimmer").fit(table), 1)
        offset = opt.align_phase(model, par, p)
        t, ev = _timed(lambda m=model, par=par, p=p, o=offset: opt.efficiency_and_gradient(m, par, p, phase_offset=o))
        truth = opt.efficiency_and_gradient(sw, par, p)
        cos_field = float(np.sum(ev.field * truth.field) / np.linalg.norm(ev.field) / np.linalg.norm(truth.field))
        rows.append(
            f"| local model, {links} links, noise x{noise} (fit {t_fit:.2f} s) | {par.n_params} | "
            f"{t * 1e3:.0f} ms | - | params {_cosine(ev.gradient, truth.gradient):.3f}, field {cos_field:.3f} |"
        )
    return rows


def iteration_time() -> list[str]:
    sw = Swimmer(9)
    par, p0 = gaits.parse_gait_spec("pair:1,6", 8)
    o = GaitOptimizer(par, p0, step="trust", cost="swimmer")
    fits, tells = [], []
    for i in range(4):
        table = from_frame(simulate(sw, o.ask(), 30, seed=i))
        t = time.perf_counter()
        o.fit_model(table)
        fits.append(time.perf_counter() - t)
        t = time.perf_counter()
        o.tell(table)
        tells.append(time.perf_counter() - t)
    return [
        "| 9-link iteration (30 cycles, 264 params) | median |",
        "|---|---|",
        f"| LocalModel fit alone | {median(fits):.2f} s |",
        f"| tell: fit + align + gradient + trust step | {median(tells):.2f} s |",
        f"| optimizer's own share (tell - fit) | {median(tells) - median(fits):.2f} s |",
    ]


def runs(quick: bool) -> list[str]:
    rows = [
        "| links | start | rule | seed | trial 1 COT | final true eff. | final COT | ceiling eff. | final / ceiling "
        "| wall |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    plans = [
        (3, "pair:0,1", "paper", PaperStep()),
        (3, "pair:0,1", "trust-line", TrustRegionStep(inner_iterations=0)),
        (3, "pair:0,1", "trust", TrustRegionStep()),
        (9, "pair:1,6", "paper", PaperStep()),
        (9, "pair:1,6", "trust", TrustRegionStep()),
    ]
    seeds = (0,) if quick else (0, 1)
    iterations = 10 if quick else 30
    for links, start, rule, step in plans:
        for seed in seeds if links == 3 else seeds[:1]:
            t = time.perf_counter()
            res = run_simulated_optimization(links, start, iterations, 30, seed, step=step, cost="swimmer").to_dict()
            wall = time.perf_counter() - t
            ceiling = res["optimum"]["efficiency"]
            final = res["final"]["true_efficiency"]
            rows.append(
                f"| {links} | {start} | {rule} | {seed} | {res['history'][1]['cot']:.1f} | {final:.4f} | "
                f"{res['final']['cot']:.2f} | {ceiling:.4f} | {final / ceiling:.0%} | {wall:.0f} s |"
            )
    return rows


def scoring(quick: bool) -> list[str]:
    sw = Swimmer(3)
    cpar, cp = gaits.circle(0.8)
    longs = [from_frame(simulate(sw, gaits.Gait(cpar, cp), 600, seed=s)) for s in (99, 100, 101, 102)]
    truth = float(np.mean([opt.measured_cycles(t, t.true_phase()).efficiency for t in longs]))
    n = 10 if quick else 40
    covered, times = 0, []
    for seed in range(n):
        t = time.perf_counter()
        r = score_gait(from_frame(simulate(sw, gaits.Gait(cpar, cp), 30, seed=seed)), "swimmer", seed=seed)
        times.append(time.perf_counter() - t)
        covered += r["efficiency_ci"][0] <= truth <= r["efficiency_ci"][1]
    par, _ = gaits.parse_gait_spec("pair:0,1", 2)
    p_opt, _ = cached_true_optimum(3, "pair:0,1")
    m = 4 if quick else 10
    at_opt = [
        score_gait(from_frame(simulate(sw, gaits.Gait(par, p_opt), 30, seed=s)), "swimmer", seed=s) for s in range(m)
    ]
    at_circle = [
        score_gait(from_frame(simulate(sw, gaits.Gait(cpar, cp), 30, seed=s)), "swimmer", seed=s) for s in range(m)
    ]
    return [
        "| score (3 links, 30 cycles, 200 bootstrap, 40 refits) | result |",
        "|---|---|",
        f"| 95 % efficiency interval covers the long-run efficiency (4 x 600 cycles) | {covered}/{n} seeds |",
        f"| verdict 'consistent with optimal' on the true-model optimum | {sum(r['stationary'] for r in at_opt)}/{m} |",
        f"| verdict 'not optimal' on a circle (A = 0.8) | {sum(not r['stationary'] for r in at_circle)}/{m} |",
        f"| median p-value: optimum / circle | {median(r['p_value'] for r in at_opt):.2f} / "
        f"{median(r['p_value'] for r in at_circle):.3f} |",
        f"| time per score (median) | {median(times):.1f} s |",
    ]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="fewer runs and seeds")
    parser.add_argument("--part", choices=["gradients", "iteration", "runs", "scoring"], action="append")
    args = parser.parse_args(argv)
    warnings.simplefilter("ignore")
    parts = args.part or ["gradients", "iteration", "runs", "scoring"]
    print(f"machine: {platform.machine()}, python {platform.python_version()}, {time.strftime('%Y-%m-%d')}\n")
    for name in parts:
        table = {
            "gradients": gradients,
            "iteration": iteration_time,
            "runs": lambda: runs(args.quick),
            "scoring": lambda: scoring(args.quick),
        }[name]()
        print("\n".join(table) + "\n", flush=True)


if __name__ == "__main__":
    main()
