"""Swimmer speed and cycle-evaluation accuracy; `python -m benchmarks.bench_swimmer [--write]` prints a
markdown table and, with --write, replaces the ``## Swimmer`` section of benchmarks/RESULTS.md."""

from __future__ import annotations

import datetime
import os
import platform
import sys
import time

import numpy as np

from benchmarks.results import publish
from gaitlab.swimmer import Swimmer

REPEATS = 5


def _median_times(fn, repeats: int = REPEATS) -> tuple[float, float]:
    """Median wall-clock and median process CPU time (the CPU time is less sensitive to other jobs
    sharing the 2 cores)."""
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return float(np.median(wall)), float(np.median(cpu))


def _circle(K: int) -> np.ndarray:
    phi = np.linspace(0, 2 * np.pi, K + 1)
    shapes = np.stack([0.3 + np.cos(phi), -0.2 + np.sin(phi)], -1)
    shapes[-1] = shapes[0]
    return shapes


def _speed_rows() -> list[str]:
    rng = np.random.default_rng(0)
    sw = Swimmer(9)
    big = rng.uniform(-1.5, 1.5, (100_000, 8))
    small = big[:10_000]
    phi = np.linspace(0, 2 * np.pi, 201)
    gaits = 1.0 * np.sin(phi[None, :, None] + rng.uniform(0, 2 * np.pi, (100, 1, 8)))
    gaits[:, -1] = gaits[:, 0]
    cases = [
        ("connection + metric (one pass), 10^5 shapes", lambda: sw.connection_and_metric(big), "< 1 s"),
        ("connection, 10^5 shapes", lambda: sw.connection(big), ""),
        ("connection_derivative, 10^4 shapes", lambda: sw.connection_derivative(small), ""),
        ("metric_derivative, 10^4 shapes", lambda: sw.metric_derivative(small), ""),
        ("evaluate_cycle, 100 gaits x 200 segments", lambda: sw.evaluate_cycle(gaits), ""),
    ]
    rows = []
    for name, fn, target in cases:
        wall, cpu = _median_times(fn)
        rows.append(f"| {name} | {wall:.3f} s | {cpu:.3f} s | {target} |")
    return rows


def _convergence_rows() -> list[str]:
    sw = Swimmer(3)
    ref = sw.evaluate_cycle(_circle(40_000))
    rows, previous = [], None
    for K in (25, 50, 100, 200, 400):
        ev = sw.evaluate_cycle(_circle(K))
        err = (float(np.abs(ev.displacement - ref.displacement).max()), float(abs(ev.cost - ref.cost)))
        ratio = "" if previous is None else f"{previous[0] / err[0]:.2f} / {previous[1] / err[1]:.2f}"
        rows.append(f"| {K} | {err[0]:.2e} | {err[1]:.2e} | {ratio} |")
        previous = err
    return rows


def main(write: bool = False) -> str:
    lines = [
        "## Swimmer",
        "",
        f"Machine: {platform.machine()}, 2 cores shared, Python {platform.python_version()}; "
        f"{datetime.date.today().isoformat()}. `python -m benchmarks.bench_swimmer`. "
        "9-link swimmer, frame com, shapes uniform in [-1.5, 1.5]^8; derivatives analytic (forward mode).",
        "",
        f"Speed (median of {REPEATS}; load average while measuring: {os.getloadavg()[0]:.1f}):",
        "",
        "| call | wall | CPU | target |",
        "|---|---|---|---|",
        *_speed_rows(),
        "",
        "Convergence of `evaluate_cycle` (3 links, circle of radius 1 about (0.3, -0.2), K segments) against "
        "K = 40000; the error ratio when K doubles is 4, i.e. second order:",
        "",
        "| K | displacement error (max abs) | cost error | ratio (displacement / cost) |",
        "|---|---|---|---|",
        *_convergence_rows(),
        "",
    ]
    return publish("Swimmer", lines, write)


if __name__ == "__main__":
    main(write="--write" in sys.argv)
