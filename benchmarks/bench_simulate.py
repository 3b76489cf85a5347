"""Simulator speed and accuracy: 30 cycles of a 9-link swimmer at 200 samples per cycle (target < 0.5 s).

Run: ``python -m benchmarks.bench_simulate``; prints markdown tables. With ``--write`` it replaces the
``## Simulator`` section of benchmarks/RESULTS.md.
"""

from __future__ import annotations

import datetime
import platform
import sys
import time

import numpy as np

from benchmarks.results import publish
from gaitlab import se2
from gaitlab.gaits import Gait, serpenoid
from gaitlab.simulate import simulate
from gaitlab.swimmer import Swimmer

REPEATS = 5


def _timing_rows(swimmer: Swimmer, gait: Gait) -> list[str]:
    rows = []
    for substeps in (2, 4):
        times = []
        for repeat in range(REPEATS):
            start = time.perf_counter()
            simulate(swimmer, gait, 30, seed=repeat, samples_per_cycle=200, substeps=substeps)
            times.append(time.perf_counter() - start)
        rows.append(f"| 9 links, 30 cycles, 200 samples/cycle, substeps {substeps} | {np.median(times):.3f} s |")
    return rows


def _accuracy_rows(swimmer: Swimmer, gait: Gait) -> list[str]:
    fine = swimmer.evaluate_cycle(gait.shape(np.linspace(0, 2 * np.pi, 40001)))
    scale = np.abs(fine.displacement).max()
    rows = []
    for spc in (100, 200, 400):
        for substeps in (2, 4):
            df = simulate(swimmer, gait, 1, seed=0, eta=0.0, samples_per_cycle=spc, substeps=substeps)
            disp = df[["x", "y", "theta"]].to_numpy()[-1]
            cost = np.sqrt(df["power"].to_numpy()[:-1]).sum() * 2 * np.pi / spc
            rows.append(
                f"| {spc} | {substeps} | {np.abs(disp - fine.displacement).max() / scale:.1e} "
                f"| {cost / fine.cost - 1:+.1e} |"
            )
    return rows


def _noise_rows(swimmer: Swimmer, gait: Gait) -> list[str]:
    fine = swimmer.evaluate_cycle(gait.shape(np.linspace(0, 2 * np.pi, 40001)))
    rows = []
    for spc in (100, 200, 400):
        df = simulate(swimmer, gait, 30, seed=1, samples_per_cycle=spc, trials=4)
        disp, cost = [], []
        for _, trial in df.groupby("trial"):
            p = trial[["x", "y", "theta"]].to_numpy()[::spc]
            disp.append(se2.compose(se2.inverse(p[:-1]), p[1:])[:, 0].sum())
            cost.append(np.sqrt(trial["power"].to_numpy()[:-1]).sum() * 2 * np.pi / spc)
        d, c = np.mean(disp) / (30 * fine.displacement[0]), np.mean(cost) / (30 * fine.cost)
        rows.append(f"| {spc} | {d:.3f} | {c:.3f} | {d / c:.3f} |")
    return rows


def main(write: bool = False) -> str:
    swimmer = Swimmer(9)
    gait = Gait(*serpenoid(8, 1.0, -1.0))
    lines = [
        "## Simulator",
        "",
        f"Machine: {platform.machine()}, 2 cores shared, Python {platform.python_version()}; "
        f"{datetime.date.today().isoformat()}. `python -m benchmarks.bench_simulate`. "
        "Gait: serpenoid A = 1, waves = -1 (EllipseBumps(8, 30)), 9-link swimmer, frame com.",
        "",
        f"Speed (median of {REPEATS}; target < 0.5 s; default substeps = 2):",
        "",
        "| run | time |",
        "|---|---|",
        *_timing_rows(swimmer, gait),
        "",
        "Noise-free accuracy of one cycle against a 40000-step `Swimmer.evaluate_cycle` "
        "(displacement: max abs error / max abs component; cost: relative error):",
        "",
        "| samples/cycle | substeps | displacement error | cost error |",
        "|---|---|---|---|",
        *_accuracy_rows(swimmer, gait),
        "",
        "Default noise (alpha 0.05, eta 0.025), 4 trials x 30 cycles, ratio to noise-free per-cycle values. "
        "The cost is computed from window-averaged velocities, so its noise bias grows with the sampling "
        "rate (a Brownian path has unbounded length):",
        "",
        "| samples/cycle | displacement x | cost | efficiency |",
        "|---|---|---|---|",
        *_noise_rows(swimmer, gait),
        "",
    ]
    return publish("Simulator", lines, write)


if __name__ == "__main__":
    main(write="--write" in sys.argv)
