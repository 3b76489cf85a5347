"""Phase estimation on the simulator: accuracy of Phaser, plain Hilbert and Kralemann against the true phase,
and Phaser speed (targets: error < 0.1 rad at default noise; 30 cycles x 200 samples x 8 channels < 0.2 s;
10^6 samples < 10 s).

Run: ``python -m benchmarks.bench_phase``; prints markdown tables. With ``--write`` it replaces the
``## Phase`` section of benchmarks/RESULTS.md.
"""

from __future__ import annotations

import datetime
import os
import platform
import sys
import time
import warnings

import numpy as np

from benchmarks.results import publish
from gaitlab.gaits import Fourier, Gait, circle, reciprocal_pair, serpenoid
from gaitlab.phase import Phaser, circular_rms_error, hilbert_phase, kralemann_phase
from gaitlab.simulate import simulate
from gaitlab.swimmer import Swimmer

SEEDS = 5
REPEATS = 7
CYCLES = 30


def _harmonic_gait() -> Gait:
    """A 3-link gait with 2nd and 3rd harmonics (Hilbert protophase advances non-uniformly)."""
    param = Fourier(2, 3)
    blocks = np.zeros((2, 7))  # per joint: constant, cos 1..3, sin 1..3
    blocks[0, [1, 2, 6]] = [1.0, 0.5, 0.25]
    blocks[1, [4, 5]] = [1.0, -0.4]
    return Gait(param, blocks.ravel())


def _cases() -> list[tuple[str, Swimmer, Gait]]:
    return [
        ("3-link circle A=1", Swimmer(3), Gait(*circle(1.0))),
        ("3-link harmonic-rich", Swimmer(3), _harmonic_gait()),
        ("9-link serpenoid A=1 waves=-1", Swimmer(9), Gait(*serpenoid(8, 1.0, -1.0))),
        ("9-link pair:1,6 (6 joints noise only)", Swimmer(9), Gait(*reciprocal_pair(8, 1, 6))),
    ]


def _accuracy_rows() -> list[str]:
    rows = []
    for name, swimmer, gait in _cases():
        cols = [f"r{i}" for i in range(swimmer.dim)]
        for noise in (0.5, 1.0, 2.0):
            errs = {"phaser": [], "hilbert": [], "kralemann": []}
            for seed in range(SEEDS):
                train = simulate(swimmer, gait, CYCLES, seed=seed, noise_scale=noise)
                test = simulate(swimmer, gait, CYCLES, seed=1000 + seed, noise_scale=noise)
                X, true = test[cols].to_numpy(), test["phase"].to_numpy()
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    phaser = Phaser().fit([train[cols].to_numpy()])
                errs["phaser"].append(circular_rms_error(phaser.transform(X), true))
                errs["hilbert"].append(circular_rms_error(hilbert_phase(X), true))
                errs["kralemann"].append(circular_rms_error(kralemann_phase(X), true))
            med = {k: float(np.median(v)) for k, v in errs.items()}
            wins = sum(
                p < min(h, k) for p, h, k in zip(errs["phaser"], errs["hilbert"], errs["kralemann"], strict=True)
            )
            rows.append(
                f"| {name} | {noise:g} | {med['phaser']:.4f} | {med['hilbert']:.4f} | {med['kralemann']:.4f} "
                f"| {wins}/{SEEDS} |"
            )
    return rows


def _uneven_rows() -> list[str]:
    """Dropped frames: a random share of the held-out trial's samples removed, Phaser given the remaining
    sample times against the same fit treating the samples as evenly spaced (the Hilbert step's assumption)."""
    swimmer, gait = Swimmer(9), Gait(*serpenoid(8, 1.0, -1.0))
    cols = [f"r{i}" for i in range(swimmer.dim)]
    rows = []
    for dropped in (0.0, 0.2, 0.5):
        errs: dict[str, list[float]] = {"times": [], "blind": []}
        for seed in range(SEEDS):
            train = simulate(swimmer, gait, CYCLES, seed=seed)
            test = simulate(swimmer, gait, CYCLES, seed=1000 + seed)
            keep = np.sort(np.random.default_rng(seed).permutation(len(test))[: int(round((1 - dropped) * len(test)))])
            X, t, true = test[cols].to_numpy()[keep], test["t"].to_numpy()[keep], test["phase"].to_numpy()[keep]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                phaser = Phaser().fit([train[cols].to_numpy()], [train["t"].to_numpy()])
                errs["times"].append(circular_rms_error(phaser.transform(X, t), true))
                errs["blind"].append(circular_rms_error(phaser.transform(X), true))
        med = {k: float(np.median(v)) for k, v in errs.items()}
        rows.append(f"| {dropped:.0%} | {med['times']:.4f} | {med['blind']:.4f} |")
    return rows


def _time(fn, repeats: int) -> str:
    """Median wall-clock and median process CPU time (the machine is shared: CPU time is less load-dependent)."""
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return f"{np.median(wall):.3f} s | {np.median(cpu):.3f} s"


def _speed_rows() -> list[str]:
    swimmer, gait = Swimmer(9), Gait(*serpenoid(8, 1.0, -1.0))
    cols = [f"r{i}" for i in range(8)]
    small = simulate(swimmer, gait, CYCLES, seed=0)[cols].to_numpy()
    big = simulate(swimmer, gait, 5000, seed=1)[cols].to_numpy()[:1_000_000]

    def run(X):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            Phaser().fit([X]).transform(X)

    def run_once(X):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            Phaser().fit_transform([X])

    return [
        f"| fit + transform, {len(small)} samples x 8 channels (30 cycles) "
        f"| {_time(lambda: run(small), REPEATS)} | < 0.2 s |",
        f"| fit_transform, {len(small)} samples x 8 channels | {_time(lambda: run_once(small), REPEATS)} | < 0.2 s |",
        f"| fit + transform, {len(big)} samples x 8 channels (5000 cycles) | {_time(lambda: run(big), 3)} | < 10 s |",
        f"| fit_transform, {len(big)} samples x 8 channels | {_time(lambda: run_once(big), 3)} | < 10 s |",
    ]


def main(write: bool = False) -> str:
    lines = [
        "## Phase",
        "",
        f"Machine: {platform.machine()}, 2 cores shared, Python {platform.python_version()}; "
        f"{datetime.date.today().isoformat()}. `python -m benchmarks.bench_phase`.",
        "",
        f"Circular RMS error (rad, one constant offset removed) against the simulator's true `phase`, median over "
        f"{SEEDS} seeds; {CYCLES} cycles x 200 samples; Phaser fitted on one simulated trial and applied to another "
        "(held out); the baselines need no training and run on the held-out trial. Noise = multiple of "
        "eta = 0.025 (alpha = 0.05). Last column: seeds where Phaser beat both baselines.",
        "",
        "| swimmer, gait | noise x eta | Phaser | Hilbert (1st PC) | Kralemann (1st PC) | Phaser best |",
        "|---|---|---|---|---|---|",
        *_accuracy_rows(),
        "",
        "The per-sample error is set mostly by the off-cycle shape noise delta (stationary std "
        "eta/sqrt(2 alpha) = 0.079 rad per joint at default noise) relative to the cycle's size and speed, "
        "which no instantaneous estimator removes; it grows about linearly with eta. Phaser's gain over the "
        "baselines comes from using every channel (circle, serpenoid) and, for the harmonic-rich gait, from "
        "the per-channel corrections (the plain Hilbert angle of one projection turns non-uniformly). "
        "Kralemann uses a fixed order 10. The pair:1,6 rows are the optimizer's 9-link reciprocal start, where 6 "
        "of 8 joints carry only noise: Phaser gives channels off the gait's rhythm no weight (before it did, "
        "its error there was 1.68 rad, like the baselines', whose first principal component is mostly noise).",
        "",
        f"Uneven sampling (9-link serpenoid A=1 waves=-1, default noise, median over {SEEDS} seeds): a random "
        "share of the held-out trial's 6001 samples dropped (lost frames); Phaser, fitted on a complete trial, "
        "given the remaining samples' times (the Hilbert step then works on an even grid) or not (samples "
        "taken as evenly spaced):",
        "",
        "| samples dropped | Phaser with times | Phaser, samples taken as even |",
        "|---|---|---|",
        *_uneven_rows(),
        "",
        f"Speed (9-link serpenoid, default noise; median of {REPEATS} runs, 3 for 10^6 samples; load average "
        f"{os.getloadavg()[0]:.1f} on 2 cores at the start, so wall times are inflated by other jobs):",
        "",
        "| run | wall | CPU (process) | target |",
        "|---|---|---|---|",
        *_speed_rows(),
        "",
    ]
    return publish("Phase", lines, write)


if __name__ == "__main__":
    main(write="--write" in sys.argv)
