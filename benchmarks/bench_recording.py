"""Recording speed and size: a 30-cycle 9-link analysis (target: written in < 2 s, < 20 MB).

The model is fitted once outside the timing; each timed call builds the whole recording (a fresh
RecordingStream, every entity, the blueprint) and writes the .rrd atomically.

Run: ``python -m benchmarks.bench_recording``; prints a markdown table. With ``--write`` it replaces the
``## Recording`` section of benchmarks/RESULTS.md (re-read right before writing).
"""

from __future__ import annotations

import datetime
import os
import platform
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.results import publish
from gaitlab import recording
from gaitlab.gaits import Gait, parse_gait_spec
from gaitlab.model import LocalModel
from gaitlab.score import score_gait
from gaitlab.simulate import simulate
from gaitlab.swimmer import Swimmer
from gaitlab.table import from_frame

REPEATS = 5


def _measure(write: Callable[[Path], Any], directory: Path) -> tuple[float, int]:
    """Median wall time over REPEATS of write(path) and the file size."""
    times, target = [], directory / "bench.rrd"
    for _ in range(REPEATS):
        start = time.perf_counter()
        write(target)
        times.append(time.perf_counter() - start)
    return float(np.median(times)), target.stat().st_size


def _optimization_result(trials: int = 30) -> dict:
    """A 30-trial, 264-parameter result in the layout of run_simulated_optimization (random-walk gaits)."""
    param, p0 = parse_gait_spec("pair:1,6", 8)
    rng = np.random.default_rng(0)
    params = np.asarray(p0) + 0.02 * np.cumsum(rng.standard_normal((trials, param.n_params)), axis=0)
    history = [
        {
            "iteration": i,
            "params": params[i].tolist(),
            "true_efficiency": 0.01 * i,
            "measured_efficiency": 0.01 * i,
            "predicted_efficiency": 0.01 * i,
            "cot": 100.0 / (i + 1),
            "step": 0.1,
            "Z": 9.5,
        }
        for i in range(trials)
    ]
    return {
        "parameterization": param.to_dict(),
        "history": history,
        "final": {"params": params[-1].tolist()},
        "optimum": {"params": params[-1].tolist(), "efficiency": 0.14},
    }


def main(write: bool = False) -> str:
    swimmer = Swimmer(9)
    gait = Gait(*parse_gait_spec("serpenoid:0.6,1", 8))
    table = from_frame(simulate(swimmer, gait, 30, seed=0))
    start = time.perf_counter()
    model = LocalModel().fit(table)
    fit_seconds = time.perf_counter() - start
    score = score_gait(table, model=model, bootstrap=10, seed=0)
    result = _optimization_result()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp)
        cases = [
            (
                "record_model: 9 links, 30 cycles x 200 samples (data, links, cycle, connection, velocities)",
                lambda p: recording.record_model(model, table, p, swimmer=swimmer),
                "< 2 s, < 20 MB",
            ),
            (
                "record_table: the same table with phase and limit cycle",
                lambda p: recording.record_table(table, p, phase=model.phase_, swimmer=swimmer, cycle=model.cycle_),
                "",
            ),
            (
                "record_score: record_model plus the gradient field, next gait and verdict (score_gait, 10 bootstraps)",
                lambda p: recording.record_score(score, table, p, model=model, swimmer=swimmer),
                "",
            ),
            (
                "record_optimization: 30 trials, 264 parameters, with swimmer truth",
                lambda p: recording.record_optimization(result, p, swimmer=swimmer),
                "",
            ),
        ]
        for name, call, target in cases:
            seconds, size = _measure(call, directory)
            rows.append(f"| {name} | {seconds:.3f} s | {size / 1e6:.2f} MB | {target} |")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    lines = [
        "## Recording",
        "",
        f"Machine: {platform.machine()}, 2 cores shared, Python {platform.python_version()}, rerun-sdk "
        f"{recording.rr.__version__}; {datetime.date.today().isoformat()}; load average {load:.1f}. "
        "`python -m benchmarks.bench_recording`. Simulated serpenoid:0.6,1 gait, seed 0, 6001 samples; "
        f"LocalModel fitted once outside the timing ({fit_seconds:.2f} s). record_model's time is mostly the "
        "sec. 6.1 predictions (the swimmer's A and dA at every sample), not rerun.",
        "",
        f"Median of {REPEATS} (each builds a fresh recording stream and writes the .rrd atomically):",
        "",
        "| recording | time | size | target |",
        "|---|---|---|---|",
        *rows,
        "",
    ]
    return publish("Recording", lines, write)


if __name__ == "__main__":
    main(write="--write" in sys.argv)
