"""Service benchmarks over HTTP against a real uvicorn server on loopback.

1. Load: C concurrent clients, each uploading a simulated recording and analysing it (under the measured
   cost or a cost hypothesis, waiting for the result) R times: errors, p50/p95 latency of the upload +
   analysis round trip, and the job workers' CPU time per round trip (C / workers times it bounds the p95
   from below once the clients outnumber the workers).
2. A 10^6-row table upload: wall time and peak memory of the server process tree.
3. Worker memory over 100 analyses (each with its recording) on one job worker: resident memory after each,
   the growth per analysis within one worker process's life, and across the recycling every
   ``worker_max_tasks`` calls.
4. Start-up: from starting ``python -m service.server`` to ``/readyz`` 200, to the job workers started, and
   to the first job (a small simulation sent the moment it is ready) done.

Run: ``python -m benchmarks.bench_service [--write]`` (``--write`` updates ``## Service`` in RESULTS.md);
``--part memory`` runs only part 3 and prints its paragraph; ``--part startup`` measures 4 alone and with
``--write`` replaces only its paragraph of the section; ``--part nine-link`` runs only the issue-6 target of
part 1 (8 clients, a 9-link 30-cycle recording each, 2 workers, p95 per cost) and with ``--write`` replaces
only those table rows, the verdict and where the round trip's CPU goes (with ``--baseline DIR``, a source tree
of the code before a change, measured first in the same run).
"""

from __future__ import annotations

import argparse
import asyncio
import os
import platform
import statistics
import sys
import tempfile
import threading
import time
from datetime import date
from pathlib import Path

import httpx
import numpy as np
import pandas as pd
import psutil

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.results import publish, write_section  # noqa: E402
from tests.service_fixtures import KEY_A, PARQUET, Server, parquet_bytes, simulated_frame  # noqa: E402


class PeakMemory:
    """Peak summed RSS of a process and its children, sampled every 20 ms."""

    def __init__(self, pid: int) -> None:
        self.root = psutil.Process(pid)
        self.peak = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)

    def rss(self) -> int:
        total = 0
        for proc in [self.root, *self.root.children(recursive=True)]:
            try:
                total += proc.memory_info().rss
            except psutil.Error:
                pass
        return total

    def _sample(self) -> None:
        while not self._stop.is_set():
            self.peak = max(self.peak, self.rss())
            time.sleep(0.02)

    def __enter__(self) -> PeakMemory:
        self.peak = self.rss()
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()


def tree_cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process's children (the job workers), in seconds."""
    total = 0.0
    for proc in psutil.Process(pid).children(recursive=True):
        try:
            times = proc.cpu_times()
            total += times.user + times.system
        except psutil.Error:
            pass
    return total


def cpu_by_process(pid: int) -> dict[str, np.ndarray]:
    """User and system CPU seconds of the server process (``server``) and of its children by pool (``job``:
    the job workers ``gaitlab-job-N``, ``live``: the interactive workers, ``other``)."""
    out = {kind: np.zeros(2) for kind in ("server", "job", "live", "other")}
    root = psutil.Process(pid)
    for proc in [root, *root.children(recursive=True)]:
        try:
            name, times = proc.name(), proc.cpu_times()
        except psutil.Error:
            continue
        kind = "server" if proc.pid == pid else next((k for k in ("job", "live") if f"-{k}-" in name), "other")
        out[kind] += (times.user, times.system)
    return out


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


async def load(server: Server, body: bytes, clients: int, rounds: int, options: dict, cost: str) -> dict:
    latencies: list[float] = []
    errors: list[str] = []
    headers = {"Authorization": f"Bearer {KEY_A}"}

    async def client() -> None:
        async with httpx.AsyncClient(base_url=server.url, headers=headers, timeout=300) as c:
            for _ in range(rounds):
                start = time.perf_counter()
                up = await c.post("/v1/datasets", content=body, headers=PARQUET)
                if up.status_code != 201:
                    errors.append(f"upload {up.status_code}: {up.text[:200]}")
                    continue
                an = await c.post(
                    "/v1/analyses",
                    json={"dataset_id": up.json()["id"], "cost": cost, "options": options},
                    headers={"Prefer": "wait=240"},
                )
                if an.status_code != 200 or an.json()["status"] != "done":
                    errors.append(f"analysis {an.status_code}: {an.text[:300]}")
                    continue
                latencies.append(time.perf_counter() - start)

    start, before = time.perf_counter(), cpu_by_process(server.proc.pid)
    await asyncio.gather(*(client() for _ in range(clients)))
    wall = time.perf_counter() - start
    after = cpu_by_process(server.proc.pid)
    split = {kind: (after[kind] - before[kind]) / max(len(latencies), 1) for kind in after}
    cpu = float(sum(split[kind].sum() for kind in ("job", "live", "other")))
    return {
        "cpu_split": split,
        "clients": clients,
        "cost": cost,
        "requests": 2 * clients * rounds,
        "errors": errors,
        "wall": wall,
        "cpu_per_analysis": cpu,
        "p50": percentile(latencies, 50) if latencies else float("nan"),
        "p95": percentile(latencies, 95) if latencies else float("nan"),
    }


def big_table(rows: int) -> pd.DataFrame:
    """A valid 10^6-row shape + pose table (a synthetic 2-joint oscillation; the upload is what is timed)."""
    t = np.arange(rows) * 0.01
    return pd.DataFrame(
        {"t": t, "r0": np.sin(t), "r1": np.cos(t), "x": 0.01 * t, "y": np.zeros(rows), "theta": 0.1 * np.sin(t)}
    )


def upload_big(server: Server, rows: int, repeats: int) -> dict:
    body = parquet_bytes(big_table(rows))
    times, peaks = [], []
    with httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {KEY_A}"}, timeout=300) as c:
        for _ in range(repeats):
            with PeakMemory(server.proc.pid) as mem:
                base = mem.peak
                start = time.perf_counter()
                r = c.post("/v1/datasets", content=body, headers=PARQUET)
                times.append(time.perf_counter() - start)
            assert r.status_code == 201, r.text
            peaks.append((mem.peak, mem.peak - base))
    return {
        "rows": rows,
        "bytes": len(body),
        "median": statistics.median(times),
        "max": max(times),
        "peak_rss": max(p for p, _ in peaks),
        "peak_growth": max(g for _, g in peaks),
    }


def worker_memory(analyses: int, max_tasks: int) -> dict:
    """Resident memory and thread count of the one job worker after each of ``analyses`` sequential analyses
    of one recording (each writing its .rrd)."""
    body = parquet_bytes(simulated_frame(links=3, cycles=20, seed=2, gait="serpenoid:1,-0.5", samples_per_cycle=200))
    rss, threads, pids = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        env = {"GAITLAB_API_KEYS": KEY_A, "GAITLAB_WORKER_MAX_TASKS": str(max_tasks)}
        server = Server(Path(tmp) / "data", env=env, workers=1).start()
        try:
            with server.client(timeout=300) as c:
                ds = c.post("/v1/datasets", content=body, headers=PARQUET).json()["id"]
                for _ in range(analyses):
                    r = c.post(
                        "/v1/analyses",
                        json={"dataset_id": ds, "cost": "measured", "options": {"refits": 10, "bootstrap": 100}},
                        headers={"Prefer": "wait=60"},
                    )
                    assert r.status_code == 200 and r.json()["status"] == "done", r.text
                    (worker,) = server.worker_processes("job")
                    rss.append(worker.memory_info().rss)
                    threads.append(worker.num_threads())
                    pids.append(worker.pid)
        finally:
            server.stop()
    lives = [[r for r, q in zip(rss, pids, strict=True) if q == pid] for pid in dict.fromkeys(pids)]
    slopes = [float(np.polyfit(np.arange(len(life)), life, 1)[0]) for life in lives if len(life) >= 10]
    return {
        "analyses": analyses,
        "max_tasks": max_tasks,
        "processes": len(lives),
        "rss": rss,
        "threads": threads,
        "slope": statistics.median(slopes) if slopes else float("nan"),
        "first10": float(np.median(rss[:10])),
        "last10": float(np.median(rss[-10:])),
        "max": max(rss),
    }


def memory_lines(mem: dict) -> list[str]:
    mib = 2**20
    points = ", ".join(
        f"{k}: {mem['rss'][k - 1] / mib:.0f}" for k in (1, 10, 25, 49, 50, 75, 100) if k <= len(mem["rss"])
    )
    recycling = (
        f"one job worker recycled every {mem['max_tasks']} calls (`worker_max_tasks`, the warm-up counts as one)"
        if mem["max_tasks"] <= mem["analyses"]
        else f"one job worker, not recycled (`worker_max_tasks` {mem['max_tasks']})"
    )
    return [
        f"Job worker memory ({date.today()}, load average {os.getloadavg()[0]:.0f}, `python -m "
        f"benchmarks.bench_service --part memory --max-tasks {mem['max_tasks']}`): over {mem['analyses']} "
        "sequential analyses of a 3-link 20-cycle recording (cost measured, refits 10, bootstrap 100, each "
        f"writing its .rrd), {recycling}: resident MiB after analysis {points}; median of the first 10 "
        f"{mem['first10'] / mib:.0f} MiB, of the last 10 {mem['last10'] / mib:.0f} MiB, max "
        f"{mem['max'] / mib:.0f} MiB over {mem['processes']} worker process(es); growth within one process's "
        f"life {mem['slope'] / mib:.2f} MiB per analysis (median of the lives' linear fits); worker threads "
        f"{min(mem['threads'])}-{max(mem['threads'])} (each rerun recording stream left alive would keep two).",
        "",
    ]


def startup(repeats: int, workers: int) -> dict:
    """Seconds from spawning the server to: /readyz 200, /readyz reporting its workers started, and the first
    job (a 4-cycle simulation posted at ready) done; the server process's own CPU seconds at ready, and each
    job worker's CPU seconds to start, import the library and run that job."""
    ready, warm, first_job, cpu, worker_cpu = [], [], [], [], []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            server = Server(Path(tmp) / "data", env={"GAITLAB_API_KEYS": KEY_A}, workers=workers)
            start = time.perf_counter()
            server.start(poll_s=0.01, warm=False)
            ready.append(time.perf_counter() - start)
            try:
                times = psutil.Process(server.proc.pid).cpu_times()
                cpu.append(times.user + times.system)
                with server.client() as c:
                    r = c.post("/v1/simulations", json={"links": 3, "cycles": 4, "seed": 1})
                    assert r.status_code == 201, r.text
                    first_job.append(time.perf_counter() - start)
                    while c.get("/readyz").json()["workers"] != "started":
                        time.sleep(0.01)
                    warm.append(time.perf_counter() - start)
                worker_cpu.append(tree_cpu_seconds(server.proc.pid) / workers)
            finally:
                server.stop()
    return {
        "repeats": repeats,
        "workers": workers,
        "ready": statistics.median(ready),
        "warm": statistics.median(warm),
        "first_job": statistics.median(first_job),
        "cpu": statistics.median(cpu),
        "worker_cpu": statistics.median(worker_cpu),
    }


def startup_line(s: dict) -> str:
    return (
        f"Start-up to ready (`python -m service.server`, {s['workers']} job workers, median of {s['repeats']}): "
        f"`/readyz` 200 after {s['ready']:.2f} s (the server process's CPU by then {s['cpu']:.2f} s: "
        f"importing FastAPI, pandas, pyarrow and the schemas); a small simulation posted at that moment done "
        f"after {s['first_job']:.2f} s (each worker's CPU to start, import the library and run it: "
        f"{s['worker_cpu']:.2f} s); the workers all started (what readiness waited for before) after "
        f"{s['warm']:.2f} s. Wall times are of a shared machine (load {os.getloadavg()[0]:.0f} on "
        f"{psutil.cpu_count()} cores here); the CPU times are what it costs. {platform.machine()}, {date.today()}."
    )


def write_startup(line: str) -> None:
    """Replace (or add before its closing targets line) the start-up paragraph of ``## Service``."""
    from benchmarks.results import RESULTS

    text = RESULTS.read_text()
    head = text.index("## Service\n")
    end = text.find("\n## ", head + 1)
    end = len(text) if end < 0 else end + 1
    section = text[head:end]
    paragraphs = [p for p in section.rstrip("\n").split("\n\n") if not p.startswith("Start-up to ready")]
    at = next((k for k, p in enumerate(paragraphs) if p.startswith("Targets")), len(paragraphs))
    paragraphs.insert(at, line)
    write_section("Service", "\n\n".join(paragraphs))


def schemathesis(examples: int) -> dict:
    """Fuzz every operation from /openapi.json (schemathesis, if installed) and count server errors."""
    import re
    import subprocess

    exe = Path(sys.executable).with_name("schemathesis")
    if not exe.is_file():
        return {"ran": False}
    with tempfile.TemporaryDirectory() as tmp:
        env = {"GAITLAB_API_KEYS": KEY_A, "GAITLAB_MAX_SIMULATED_SAMPLES": "20000"}
        server = Server(Path(tmp) / "data", env=env, workers=2).start()
        try:
            start = time.perf_counter()
            run = subprocess.run(
                [
                    str(exe),
                    "run",
                    server.url + "/openapi.json",
                    "--checks",
                    "not_a_server_error",
                    "--max-examples",
                    str(examples),
                    "--request-timeout",
                    "60",
                    "--no-color",
                    "--header",
                    f"Authorization: Bearer {KEY_A}",
                ],
                capture_output=True,
                text=True,
                timeout=1800,
            )
            wall = time.perf_counter() - start
        finally:
            server.stop()
    out = run.stdout + run.stderr
    cases = re.search(r"(\d+) generated", out)
    errors = re.search(r"Server error: (\d+)", out)
    return {
        "ran": True,
        "examples": examples,
        "cases": int(cases.group(1)) if cases else None,
        "server_errors": int(errors.group(1)) if errors else 0,
        "exit": run.returncode,
        "wall": wall,
        "tail": out.strip().splitlines()[-12:],
    }


def _nine_link_verdict(runs: list[dict], workers: int) -> str:
    """The 9-link latency target (p95 < 2 s with 8 clients) against what was measured, per cost."""
    nine = [r for r in runs if r["recording"].startswith("9 links") and r["clients"] == 8]
    if not nine:
        return "not measured in this run."
    parts = []
    for r in nine:
        bound = r["clients"] / workers * r["cpu_per_analysis"]
        parts.append(
            f"{r['cost']} cost: p95 {r['p95']:.2f} s, "
            + ("met" if r["p95"] < 2.0 else "not met")
            + f" ({r['cpu_per_analysis']:.2f} s of worker CPU per round trip, so 8 clients on {workers} "
            f"workers wait at least {bound:.1f} s)"
        )
    return "; ".join(parts) + "."


def load_scenarios(server: Server, scenarios: list[tuple[int, int, int, str]], rounds: int, options: dict) -> list:
    """Run each (links, cycles, clients, cost) load scenario on ``server``, one after the other."""
    bodies = {
        (links, cycles): parquet_bytes(
            simulated_frame(links=links, cycles=cycles, seed=2, gait="serpenoid:1,-0.5", samples_per_cycle=200)
        )
        for links, cycles, _, _ in scenarios
    }
    runs = []
    for links, cycles, clients, cost in scenarios:
        body = bodies[(links, cycles)]
        with PeakMemory(server.proc.pid) as mem:
            result = asyncio.run(load(server, body, clients, rounds, options, cost))
        runs.append(
            {
                **result,
                "peak_rss": mem.peak,
                "recording": f"{links} links, {cycles} cycles ({len(body) / 2**20:.2f} MiB)",
            }
        )
    return runs


def load_row(r: dict) -> str:
    mib = 2**20
    return (
        f"| {r['recording']} | {r['cost']} | {r['clients']} | {r['requests']} | {len(r['errors'])} "
        f"| {r['wall']:.1f} s | {r['p50']:.2f} s | {r['p95']:.2f} s | {r['cpu_per_analysis']:.2f} s "
        f"| {r['peak_rss'] / mib:.0f} MiB |"
    )


def analysis_process(keep_freed: bool) -> None:
    """Initializer of the process that times the library alone: one BLAS thread as in a job worker and, with
    ``keep_freed``, the job workers' allocator setting (service.pools.keep_freed_memory)."""
    from gaitlab.workers import single_threaded_worker

    single_threaded_worker()
    if keep_freed:
        from service.pools import keep_freed_memory

        keep_freed_memory()


def library_cpu(body: bytes, cost: str, options: dict) -> tuple[float, float]:
    """User and system CPU seconds of gaitlab's own analysis of the Parquet ``body`` (read_table,
    LocalModel.fit, score_gait under ``cost`` with ``options``: what a job worker calls) in this process."""
    import resource
    import warnings

    from gaitlab.model import LocalModel
    from gaitlab.score import score_gait
    from gaitlab.table import read_table

    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        path = Path(tmp) / "table.parquet"
        path.write_bytes(body)
        start = resource.getrusage(resource.RUSAGE_SELF)
        table = read_table(path)
        model = LocalModel(cost=cost).fit(table)
        score_gait(table, cost=cost, direction="x", model=model, **options)
        end = resource.getrusage(resource.RUSAGE_SELF)
    return end.ru_utime - start.ru_utime, end.ru_stime - start.ru_stime


def library_alone(body: bytes, cost: str, options: dict, repeats: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Median (user, system) CPU seconds of `library_cpu` in a fresh process with glibc's default allocator
    and in one with the job workers' (`analysis_process`), alternately ``repeats`` times after one unmeasured
    run each."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    spawn = multiprocessing.get_context("spawn")
    with (
        ProcessPoolExecutor(1, spawn, initializer=analysis_process, initargs=(False,)) as plain,
        ProcessPoolExecutor(1, spawn, initializer=analysis_process, initargs=(True,)) as kept,
    ):
        runs: dict[str, list] = {"plain": [], "kept": []}
        for _ in range(repeats + 1):
            for name, pool in (("plain", plain), ("kept", kept)):
                runs[name].append(pool.submit(library_cpu, body, cost, options).result())
    return np.median(np.asarray(runs["plain"][1:]), axis=0), np.median(np.asarray(runs["kept"][1:]), axis=0)


def tree_commit(root: Path) -> str:
    """The source tree's commit (short), with "+changes" when it has uncommitted changes to tracked files."""
    import subprocess

    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True).stdout.strip()

    return git("rev-parse", "--short", "HEAD") + ("+changes" if git("status", "--porcelain", "-uno") else "")


def nine_link_breakdown(runs: list[dict], library: dict, options: dict) -> str:
    """The paragraph and table of where a 9-link round trip's CPU goes, per code tree and cost."""
    rows = []
    for r in runs:
        split, (plain, kept) = r["cpu_split"], library[r["cost"]]
        service = sum(split[k].sum() for k in ("job", "live", "other", "server"))
        rows.append(
            f"| {r['tree']} | {r['cost']} | {r['p50']:.2f} s | {r['p95']:.2f} s | {split['job'][0]:.2f} + "
            f"{split['job'][1]:.2f} s | {split['live'].sum():.3f} s | {split['server'].sum():.3f} s | "
            f"{service:.2f} s | {plain.sum():.2f} s ({plain[1]:.2f} system) / {kept.sum():.2f} s | "
            f"{service - plain.sum():+.2f} s |"
        )
    return "\n".join(
        [
            f"9-link round trip, where the CPU goes ({date.today()}, {platform.machine()}, {psutil.cpu_count()} "
            f"cores shared, load average {os.getloadavg()[0]:.0f}; `python -m benchmarks.bench_service --part "
            "nine-link --baseline DIR`: 8 clients at once, each uploading the 9-link 30-cycle recording and "
            f"analysing it with options {options}, on a fresh server of each code tree in turn, 2 job workers, "
            "1 round). CPU per round trip from each process's user and system time over the scenario: the job "
            "workers (user + system), the interactive worker (the upload's validation), the server process "
            '(HTTP, SQLite, JSON); "library alone" is the same read_table + LocalModel.fit + score_gait in a '
            "fresh process, one BLAS thread, median of 5 after one unmeasured run (user + system; glibc's "
            "default allocator / the job workers' `keep_freed_memory`, the two processes alternately), while "
            "each worker's first analysis (2 of the 8) is in the round trips; the service's extra is the round "
            "trip's total minus the library's with the default allocator:",
            "",
            "| code | cost | p50 | p95 | job workers (user + system) | interactive worker | server | total "
            "| library alone (plain / workers' allocator) | service's extra |",
            "|---|---|---|---|---|---|---|---|---|---|",
            *rows,
        ]
    )


def nine_link(args: argparse.Namespace) -> None:
    """The issue-6 target measurement alone: 8 clients at once, each uploading a 9-link 30-cycle recording
    and analysing it, on ``--workers`` job workers, once per cost of ``--nine-link-costs`` (and, with
    ``--baseline DIR``, first on a server of the source tree DIR, e.g. a worktree of the commit before a
    change, in the same run), and the library's own CPU for the same analysis in a fresh process. Prints the
    table rows, the verdict and the CPU breakdown; ``--write`` replaces those rows (of this tree), the
    verdict and the breakdown in ``## Service``."""
    from benchmarks.results import RESULTS
    from tests.service_fixtures import ROOT

    options = {"refits": args.refits, "bootstrap": 100}
    costs = args.nine_link_costs.split(",")
    body = parquet_bytes(simulated_frame(links=9, cycles=30, seed=2, gait="serpenoid:1,-0.5", samples_per_cycle=200))
    trees = [*([Path(args.baseline).resolve()] if args.baseline else []), ROOT]
    runs, current = [], []
    for cost in costs:
        for root in trees:
            with tempfile.TemporaryDirectory() as tmp:
                server = Server(Path(tmp) / "data", env={"GAITLAB_API_KEYS": KEY_A}, workers=args.workers, root=root)
                server.start()
                try:
                    (run,) = load_scenarios(server, [(9, 30, 8, cost)], args.rounds, options)
                finally:
                    server.stop()
            run["tree"] = ("before: " if root != ROOT else "") + tree_commit(root)
            runs.append(run)
            if root == ROOT:
                current.append(run)
    library = {cost: library_alone(body, cost, options) for cost in costs}
    rows = [load_row(r) for r in current]
    verdict = _nine_link_verdict(current, args.workers)
    breakdown = nine_link_breakdown(runs, library, options)
    errors = [f"- error ({r['tree']}, {r['cost']}): {e}" for r in runs for e in r["errors"][:3]]
    print("\n".join([*rows, *errors, "9-link target: " + verdict, "", breakdown]))
    if not args.write:
        return
    text = RESULTS.read_text()
    head = text.index("## Service\n")
    end = text.find("\n## ", head + 1)
    section = text[head : len(text) if end < 0 else end + 1].rstrip("\n")
    lines = section.split("\n")
    for row, r in zip(rows, current, strict=True):
        key = f"| {r['recording'].split(' (')[0]} "
        at = [k for k, line in enumerate(lines) if line.startswith(key) and f"| {r['cost']} | 8 |" in line]
        if at:
            lines[at[0]] = row
        else:  # after the table's last row
            last = max(k for k, line in enumerate(lines) if line.startswith("| ") and " MiB |" in line)
            lines.insert(last + 1, row)
    marker = "recording under 2 s p95 with 8 clients: "
    dated = (
        f"{verdict[:-1]} (the 8-client 9-link rows measured {date.today()} at load average "
        f"{os.getloadavg()[0]:.0f}, `--part nine-link`)."
    )
    lines = [line.split(marker)[0] + marker + dated if marker in line else line for line in lines]
    paragraphs = "\n".join(lines).split("\n\n")
    old = [k for k, p in enumerate(paragraphs) if p.startswith("9-link round trip, where the CPU")]
    old += [k + 1 for k in old if k + 1 < len(paragraphs) and paragraphs[k + 1].startswith("| code |")]
    paragraphs = [p for k, p in enumerate(paragraphs) if k not in old]
    at = next((k for k, p in enumerate(paragraphs) if p.startswith("Targets")), len(paragraphs))
    paragraphs.insert(at, breakdown)
    write_section("Service", "\n\n".join(paragraphs))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--write", action="store_true", help="update ## Service in benchmarks/RESULTS.md")
    parser.add_argument("--rounds", type=int, default=1, help="upload+analysis rounds per load client")
    parser.add_argument("--links", type=int, default=3, help="swimmer links of the load recording")
    parser.add_argument("--cycles", type=int, default=20, help="cycles of the load recording")
    parser.add_argument("--refits", type=int, default=10, help="score_gait refits per analysis")
    parser.add_argument("--clients", default="1,8,32", help="comma-separated client counts (the small recording)")
    parser.add_argument("--nine-link-clients", default="1,8", help="client counts of the 30-cycle 9-link recording")
    parser.add_argument("--nine-link-costs", default="measured,swimmer", help="costs analysed on the 9-link recording")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--baseline", help="--part nine-link: also measure a server of this source tree first")
    parser.add_argument("--schemathesis-examples", type=int, default=10, help="0 skips the fuzzing run")
    parser.add_argument("--part", choices=("all", "memory", "startup", "nine-link"), default="all")
    parser.add_argument("--analyses", type=int, default=100, help="analyses of the worker-memory part")
    parser.add_argument("--max-tasks", type=int, default=50, help="worker_max_tasks of the worker-memory part")
    parser.add_argument("--startup-repeats", type=int, default=5, help="server starts timed")
    args = parser.parse_args(argv)
    if args.part == "memory":
        print("\n".join(memory_lines(worker_memory(args.analyses, args.max_tasks))))
        return
    if args.part == "nine-link":
        nine_link(args)
        return
    start_up = startup(args.startup_repeats, args.workers)
    if args.part == "startup":
        print(startup_line(start_up))
        if args.write:
            write_startup(startup_line(start_up))
        return
    options = {"refits": args.refits, "bootstrap": 100}
    scenarios = [(args.links, args.cycles, int(n), "measured") for n in args.clients.split(",")] + [
        (9, 30, int(n), cost) for cost in args.nine_link_costs.split(",") for n in args.nine_link_clients.split(",")
    ]
    with tempfile.TemporaryDirectory() as tmp:
        server = Server(Path(tmp) / "data", env={"GAITLAB_API_KEYS": KEY_A}, workers=args.workers).start()
        try:
            runs = load_scenarios(server, scenarios, args.rounds, options)
            big = upload_big(server, 1_000_000, 3)
        finally:
            server.stop()
    fuzz = schemathesis(args.schemathesis_examples) if args.schemathesis_examples else {"ran": False}
    memory = worker_memory(args.analyses, args.max_tasks)
    mib = 2**20
    lines = [
        "## Service",
        "",
        f"Machine: {platform.machine()}, {psutil.cpu_count()} cores shared, Python {platform.python_version()}; "
        f"{date.today()}. `python -m benchmarks.bench_service {' '.join(sys.argv[1:] if argv is None else argv)}`. "
        "Real uvicorn server on loopback, "
        f"{args.workers} job worker processes, SQLite + files in a temp dir.",
        "",
        f"Upload + analysis round trip (POST /v1/datasets with a simulated recording at 200 samples per cycle; "
        f"POST /v1/analyses under the cost named, options {options}, with `Prefer: wait`), {args.rounds} round(s) "
        'per client, all clients at once. "measured" fits the metric from the power column (405 unknowns per '
        'phase bin at 9 links, refitted in every bootstrap replicate); "swimmer" is a cost hypothesis (the '
        "swimmer's viscous power metric), which needs no metric regression. Worker CPU is the job worker "
        "processes' CPU time over the scenario divided by its round trips. Peak RSS sums the server and its "
        "child processes (shared library pages are counted in every process, so it overstates the memory in use):",
        "",
        "| recording | cost | clients | HTTP requests | errors | wall | p50 | p95 | worker CPU per round trip "
        "| peak RSS |",
        "|---|---|---|---|---|---|---|---|---|---|",
        *(load_row(r) for r in runs),
        "",
        f"Upload of a {big['rows']:,}-row table ({big['bytes'] / mib:.1f} MiB Parquet, streamed to disk, footer "
        f"check, validation in a worker): median {big['median']:.2f} s, max {big['max']:.2f} s over 3; peak RSS "
        f"of server + workers {big['peak_rss'] / mib:.0f} MiB, growth during the upload "
        f"{big['peak_growth'] / mib:.0f} MiB.",
        "",
    ]
    if fuzz["ran"]:
        lines += [
            f"schemathesis (`--checks not_a_server_error --max-examples {fuzz['examples']}`, every operation "
            f"of /openapi.json with a valid key): {fuzz['cases']} generated cases, {fuzz['server_errors']} "
            f"server errors (5xx), {fuzz['wall']:.0f} s.",
            "",
        ]
    lines += memory_lines(memory)
    for r in runs:
        for e in r["errors"][:3]:
            lines.append(f"- error ({r['clients']} clients): {e}")
    lines += [startup_line(start_up), ""]
    lines += [
        "Targets (issue 6): 10^6-row upload under 3 s: "
        + ("met" if big["median"] < 3 else "not met")
        + f" ({big['median']:.2f} s median). Upload + analysis of a 30-cycle 9-link recording under 2 s p95 "
        "with 8 clients: " + _nine_link_verdict(runs, args.workers),
        "",
    ]
    publish("Service", lines, args.write)


if __name__ == "__main__":
    main()
