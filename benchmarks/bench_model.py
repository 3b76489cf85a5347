"""Local model benchmarks: fit time, recovery of A and dA against cycles (d = 2, 8), ridge vs least
squares for d = 8, and the sec. 6.3 accuracy experiment. Prints markdown tables.

Run: .venv/bin/python -m benchmarks.bench_model [--quick]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from gaitlab.connection import ConnectionRegression
from gaitlab.model import LocalModel, section61_predictions
from gaitlab.simulate import simulate
from gaitlab.studies.accuracy import accuracy_experiment, accuracy_gait
from gaitlab.swimmer import Swimmer
from gaitlab.table import validate

PHI = np.linspace(0, 2 * np.pi, 64, endpoint=False)


def _trials(links: int, cycles: int, seed: int, trials: int = 1, noise: float = 1.0):
    df = simulate(Swimmer(links), accuracy_gait(links), cycles, seed=seed, trials=trials, noise_scale=noise)
    return validate(df, df.attrs["gaitlab"]).trials()


def bench_fit_time(repeats: int) -> str:
    """LocalModel.fit (measured metric) on 30 cycles x 200 samples of the 9-link swimmer."""
    (table,) = _trials(9, 30, seed=1)
    times, stage = [], {"connection": [], "metric": []}
    for _ in range(repeats):
        t0 = time.perf_counter()
        model = LocalModel().fit(table)
        times.append(time.perf_counter() - t0)
        args = (model.phase_, table.shapes(), table.shape_velocities())
        t0 = time.perf_counter()
        ConnectionRegression().fit(*args, table.body_velocities(), model.cycle_)
        stage["connection"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        type(model.metric_)().fit(*args, table.power(), model.cycle_)
        stage["metric"].append(time.perf_counter() - t0)
    q = model.quality_
    lines = [
        "| what | median s | min s |",
        "|---|---|---|",
        f"| LocalModel.fit (9 links, 6001 samples, measured metric) | {np.median(times):.3f} | {np.min(times):.3f} |",
    ]
    lines += [f"| of which {k}.fit | {np.median(v):.3f} | {np.min(v):.3f} |" for k, v in stage.items()]
    lines.append("")
    lines.append(
        f"connection: {q['connection']['phase_bins']} bins, window {q['connection']['window']:.2f} rad, "
        f"Fourier order {q['connection']['smoothing_order']}, ridge {q['connection']['ridge']:g}; "
        f"metric: {q['metric']['phase_bins']} bins, ridge {q['metric']['ridge']:g}, held-out R^2 "
        f"{q['metric_r2_heldout']:.4f}"
    )
    return "\n".join(lines)


def _recovery(links: int, cycles: int, seed: int, ridge=None) -> tuple[float, float]:
    """Relative RMS error of A and dA along the fitted cycle against the swimmer's at theta(phi)."""
    (table,) = _trials(links, cycles, seed)
    model = LocalModel(cost="swimmer", connection=ConnectionRegression(ridge=ridge)).fit(table)
    theta = model.cycle_.shape(PHI)
    sw = Swimmer(links)
    co = model.coefficients(PHI)
    A, dA = sw.connection(theta), sw.connection_derivative(theta)
    return (float(np.linalg.norm(co.A - A) / np.linalg.norm(A)), float(np.linalg.norm(co.dA - dA) / np.linalg.norm(dA)))


def bench_recovery(seeds: int) -> str:
    grid = {3: (4, 8, 15, 30, 60, 120), 9: (10, 15, 20, 30, 60, 120)}
    lines = ["| links (d) | cycles | rel. error A | rel. error dA |", "|---|---|---|---|"]
    for links, cycles_list in grid.items():
        for cycles in cycles_list:
            try:
                errs = np.array([_recovery(links, cycles, seed) for seed in range(seeds)])
            except ValueError as exc:
                lines.append(f"| {links} ({links - 1}) | {cycles} | refused: {exc} | |")
                continue
            lines.append(f"| {links} ({links - 1}) | {cycles} | {errs[:, 0].mean():.3f} | {errs[:, 1].mean():.3f} |")
    return "\n".join(lines)


def bench_ridge(seeds: int) -> str:
    """Held-out x-velocity RMS error (vs eq. 15) of ridge chosen by held-out blocks vs least squares, d = 8."""
    lines = ["| cycles | ridge chosen | RMS x, held-out ridge | RMS x, least squares |", "|---|---|---|---|"]
    sw = Swimmer(9)
    for cycles in (12, 20, 30):
        rows = []
        for seed in range(seeds):
            train, test = _trials(9, cycles, seed=100 + seed, trials=2)
            out = []
            for ridge in (None, 0.0):
                model = LocalModel(cost="swimmer", connection=ConnectionRegression(ridge=ridge)).fit(train)
                pred = section61_predictions(model, test, sw)
                out.append(np.sqrt(np.mean((pred["data_driven"][:, 0] - pred["ground_truth"][:, 0]) ** 2)))
                if ridge is None:
                    chosen = model.connection_.ridge_
            rows.append((chosen, *out))
        rows = np.array(rows)
        lines.append(
            f"| {cycles} | {', '.join(f'{c:g}' for c in rows[:, 0])} | {rows[:, 1].mean():.3e} | "
            f"{rows[:, 2].mean():.3e} |"
        )
    return "\n".join(lines)


def bench_metric() -> str:
    """Measured metric (eq. 24) against the swimmer's M, dM at the fitted cycle, 30 cycles, one seed."""
    lines = [
        "| links | rel. error M | rel. error dM | cycle cost from M / true | S/N M | S/N dM | held-out R^2 power |",
        "|---|---|---|---|---|---|---|",
    ]
    for links in (3, 9):
        (table,) = _trials(links, 30, seed=2)
        model = LocalModel().fit(table)
        sw = Swimmer(links)
        theta, tangent = model.cycle_.shape(PHI), model.cycle_.derivative(PHI)
        co = model.metric_.coefficients(PHI)
        M, dM = sw.metric(theta), sw.metric_derivative(theta)
        cost = [np.sqrt(np.clip(np.einsum("pi,pij,pj->p", tangent, m, tangent), 0, None)).sum() for m in (co.M, M)]
        snr = model.metric_.signal_to_noise_
        lines.append(
            f"| {links} | {np.linalg.norm(co.M - M) / np.linalg.norm(M):.3f} | "
            f"{np.linalg.norm(co.dM - dM) / np.linalg.norm(dM):.3f} | {cost[0] / cost[1]:.4f} | "
            f"{snr['M']:.1f} | {snr['dM']:.1f} | {model.quality_['metric_r2_heldout']:.4f} |"
        )
    return "\n".join(lines)


def bench_accuracy(trials: int) -> str:
    res = accuracy_experiment(links=(3, 9), noise_levels=(0.5, 1.0, 2.0, 4.0), trials=trials, cycles=30, seed=0)
    lines = [
        "| links | noise x eta | data-driven | analytic | template | data-driven / template | failed runs |",
        "|---|---|---|---|---|---|---|",
    ]
    for links, e in res["links"].items():
        for i, noise in enumerate(e["noise"]):
            dd, an, tp = (e["rms"][k][i] for k in ("data_driven", "analytic", "template"))
            lines.append(
                f"| {links} | {noise:g} | {dd:.3e} | {an:.3e} | {tp:.3e} | {dd / tp:.3f} | {len(e['failures'][i])} |"
            )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer repeats and seeds")
    quick = ap.parse_args().quick
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, OPENBLAS_NUM_THREADS="
        f"{os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}, python {platform.python_version()}, "
        f"{time.strftime('%Y-%m-%d', time.gmtime())}\n",
        flush=True,
    )
    print("### Fit time\n\n" + bench_fit_time(3 if quick else 7) + "\n", flush=True)
    print(
        "### Recovery of A and dA along the cycle (default noise, mean over seeds)\n\n"
        + bench_recovery(1 if quick else 3)
        + "\n",
        flush=True,
    )
    print(
        "### Ridge chosen from held-out blocks vs least squares (9 links)\n\n" + bench_ridge(1 if quick else 3) + "\n",
        flush=True,
    )
    print("### Measured metric against the swimmer's (30 cycles)\n\n" + bench_metric() + "\n", flush=True)
    print(
        "### Accuracy experiment: held-out RMS error of x body velocity vs eq. 15\n\n"
        + bench_accuracy(2 if quick else 5)
        + "\n",
        flush=True,
    )


if __name__ == "__main__":
    main()
