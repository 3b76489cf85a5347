"""Trajectory-table benchmark: read + validate + estimate shape velocities for 10^6 rows x 8 shape columns.

Regular and irregular sampling; median of 3 runs. Each case runs in a fresh subprocess so that its peak
resident memory (``resource.getrusage`` ru_maxrss, minus the RSS after imports) is its own. Writes the
``## Table`` section of benchmarks/RESULTS.md with ``--write``.

    python -m benchmarks.bench_table [--write]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from benchmarks.results import publish
from gaitlab.table import describe, inspect_parquet, read_table, write_table

ROWS = 1_000_000
DIM = 8
REPEATS = 3


def _make_frame(regular: bool, seed: int = 0) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    dt = 0.01
    steps = np.full(ROWS, dt) if regular else rng.uniform(0.5 * dt, 1.5 * dt, ROWS)
    t = np.concatenate([[0.0], np.cumsum(steps[1:])]) if not regular else np.arange(ROWS) * dt
    phase = 2 * np.pi * 0.5 * t
    cols = {"t": t}
    for j in range(DIM):
        cols[f"r{j}"] = np.sin(phase + j) + 0.01 * rng.standard_normal(ROWS)
    return pd.DataFrame(cols)


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def _run_case(path: str) -> dict:
    """One case in this process: REPEATS x (read_table + shape_velocities)."""
    import gc

    base = _rss_mb()
    t0 = time.perf_counter()
    summary = inspect_parquet(path)
    footer = time.perf_counter() - t0
    reads, derivs = [], []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        table = read_table(path)
        t1 = time.perf_counter()
        rdot = table.shape_velocities()
        t2 = time.perf_counter()
        reads.append(t1 - t0)
        derivs.append(t2 - t1)
        regular = describe(table)["regular_sampling"]
        assert rdot.shape == (summary.rows, DIM)
        del table, rdot
        gc.collect()
    totals = [a + b for a, b in zip(reads, derivs, strict=True)]
    return {
        "read": statistics.median(reads),
        "deriv": statistics.median(derivs),
        "total": statistics.median(totals),
        "footer": footer,
        "peak_mb": _rss_mb() - base,
        "regular": regular,
    }


def main(write: bool = False) -> str:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for regular in (True, False):
            path = Path(tmp) / f"{'regular' if regular else 'irregular'}.parquet"
            write_table(_make_frame(regular), path)
            size_mb = path.stat().st_size / 2**20
            out = subprocess.run(
                [sys.executable, "-m", "benchmarks.bench_table", "--case", str(path)],
                check=True,
                capture_output=True,
                text=True,
                cwd=Path(__file__).resolve().parents[1],
            )
            r = json.loads(out.stdout.strip().splitlines()[-1])
            assert r["regular"] == regular
            rows.append(
                f"| {'regular' if regular else 'irregular (dt jittered 0.5-1.5x)'} | {size_mb:.0f} MB "
                f"| {r['read']:.2f} s | {r['deriv']:.2f} s | {r['total']:.2f} s | {r['peak_mb']:.0f} MB "
                f"| {1e3 * r['footer']:.1f} ms |"
            )
    raw_mb = ROWS * (DIM + 1) * 8 / 2**20
    lines = [
        "## Table",
        "",
        f"Machine: {platform.machine()}, 2 cores shared with other jobs, Python {platform.python_version()}; "
        f"{datetime.date.today().isoformat()}; load average {os.getloadavg()[0]:.1f} at the end (times scale "
        "with it). `python -m benchmarks.bench_table`.",
        "",
        f"{ROWS:,} rows, t + {DIM} float64 shape columns (raw data {raw_mb:.0f} MB), one trial. "
        f"`read_table` (footer check, decode, validate) then `shape_velocities()` (Savitzky-Golay on regular "
        f"sampling, tricube-weighted local cubic over 9 neighbours on irregular sampling). Median of {REPEATS}; "
        "peak = max RSS of a fresh process minus its RSS after imports. Footer = `inspect_parquet` alone.",
        "",
        "| sampling | file | read + validate | shape velocities | total | peak memory | footer |",
        "|---|---|---|---|---|---|---|",
        *rows,
    ]
    return publish("Table", lines, write)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--write", action="store_true", help="update the ## Table section of RESULTS.md")
    parser.add_argument("--case", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.case:
        print(json.dumps(_run_case(args.case)))
    else:
        main(write=args.write)
