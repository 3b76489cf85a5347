"""The paper's experiments (sec. 6.3, 8) as ensembles of independent, seeded runs over an Executor.

A study is a list of :class:`RunSpec`; each run is independent, so the list maps over any
``concurrent.futures.Executor``: local processes by default (``local[:N]``) or a dask.distributed cluster
(``dask://HOST:PORT``, through ``Client.get_executor()``). Finished runs are appended to ``runs.jsonl`` in the
output directory as they complete, so a crashed or killed study resumes by running only the missing ones.
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import sys
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gaitlab.constants import NOISE_FREE_SAMPLES, cost_of_transport
from gaitlab.efficiency import cycle_phases
from gaitlab.errors import InputError
from gaitlab.io import atomic_write_text
from gaitlab.workers import single_threaded_worker

#: Trials per run and cycles per trial used by the paper (sec. 8).
PAPER_CYCLES = 30
STUDIES = ("three-link", "initial-gaits", "noise", "baselines", "baselines-three-link")


@dataclass(frozen=True)
class RunSpec:
    """One independent optimization run: everything needed to reproduce it."""

    study: str
    run_id: str
    links: int
    start: str
    iterations: int
    cycles: int
    seed: int
    noise_scale: float = 1.0
    step: str = "trust"
    method: str = "gaitlab"
    cost: str = "swimmer"  # gaitlab's cost hypothesis: the swimmer's viscous power, or "measured" (power column)

    @property
    def label(self) -> str:
        """The group a run is summarized in: its method, marked when gaitlab fits the cost from the data."""
        return self.method if self.cost == "swimmer" else f"{self.method} (measured cost)"


def study_specs(name: str, runs: int | None = None, iterations: int | None = None, seed: int = 0) -> list[RunSpec]:
    """The run list of a study; ``runs`` truncates it (smoke runs), ``iterations`` overrides the trial count.

    - ``three-link``: 3 links (66 parameters), the start ``pair:0,1`` and circles, 30 trials x 30 cycles.
    - ``initial-gaits`` (fig. 7): 9 links, the 28 reciprocal two-joint starts x 3 runs, 30 trials x 30 cycles.
    - ``noise`` (fig. 9): start ``pair:1,6``, noise x 0.5, 1, 1.5, 2, 48 runs each, 60 trials.
    - ``baselines``: 9 links from ``pair:1,6``, gaitlab against CMA-ES and SPSA (on the same 264-parameter
      gait space and on a first-order Fourier one), 4 seeds each, 30 trials x 30 cycles; gaitlab also with
      ``cost="measured"`` (the metric fitted from the power column, no known cost model, as the baselines);
      ``baselines-three-link`` the same at 3 links from ``pair:0,1``.
    """
    if name == "three-link":
        starts = ["pair:0,1", "circle:0.5", "circle:1"]
        specs = [
            RunSpec(name, f"{start}#{rep}", 3, start, iterations or 30, PAPER_CYCLES, seed + 1000 * k + rep)
            for k, start in enumerate(starts)
            for rep in range(4)
        ]
    elif name == "initial-gaits":
        pairs = [(i, j) for i in range(8) for j in range(i + 1, 8)]
        specs = [
            RunSpec(
                name, f"pair:{i},{j}#{rep}", 9, f"pair:{i},{j}", iterations or 30, PAPER_CYCLES, seed + 100 * k + rep
            )
            for k, (i, j) in enumerate(pairs)
            for rep in range(3)
        ]
    elif name == "noise":
        specs = [
            RunSpec(name, f"noise{scale}#{rep}", 9, "pair:1,6", iterations or 60, PAPER_CYCLES, seed + rep, scale)
            for scale in (0.5, 1.0, 1.5, 2.0)
            for rep in range(48)
        ]
    elif name in ("baselines", "baselines-three-link"):
        from gaitlab.studies.baselines import METHODS

        links, start = (9, "pair:1,6") if name == "baselines" else (3, "pair:0,1")
        specs = [
            RunSpec(name, f"{method}#{rep}", links, start, iterations or 30, PAPER_CYCLES, seed + rep, method=method)
            for method in ("gaitlab", *METHODS)
            for rep in range(4)
        ] + [  # gaitlab without the known cost model: it fits the metric from the measured power, as the baselines
            RunSpec(
                name,
                f"gaitlab-measured#{rep}",
                links,
                start,
                iterations or 30,
                PAPER_CYCLES,
                seed + rep,
                cost="measured",
            )
            for rep in range(4)
        ]
    else:
        raise InputError(f"unknown study {name!r}; choose one of {', '.join(STUDIES)}")
    if runs is not None:
        if runs < 1:
            raise InputError("runs must be at least 1")
        specs = _spread(specs, runs)
    return specs


def _spread(specs: list[RunSpec], runs: int) -> list[RunSpec]:
    """Take ``runs`` specs evenly across the list, so a short study still covers every start / noise level."""
    if runs >= len(specs):
        return specs
    index = np.unique(np.linspace(0, len(specs) - 1, runs).round().astype(int))
    return [specs[i] for i in index]


def execute_run(spec: RunSpec) -> dict[str, Any]:
    """Run one optimization (or a baseline) and return its per-iteration record.

    A run the library refuses (an InputError, e.g. a trial whose data cannot identify the model) is recorded
    with its ``error`` instead of stopping the study; it is not run again on resume. Any other exception is a
    bug and stops the study.
    """
    stamps: list[float] = []
    started = time.perf_counter()
    try:
        result = _optimize(spec, lambda *_: stamps.append(time.perf_counter()))
    except InputError as exc:
        return {"spec": asdict(spec), "error": str(exc), "wall_seconds": time.perf_counter() - started}
    wall = time.perf_counter() - started
    trial_seconds = np.diff([started, *stamps]).tolist()
    return {
        "spec": asdict(spec),
        **_iteration_table(spec.links, result),
        "settings": result.get("settings"),
        "wall_seconds": wall,
        "trial_seconds": trial_seconds,
        "host": platform.node(),
        "pid": os.getpid(),
    }


def _optimize(spec: RunSpec, on_trial: Callable[..., None]) -> dict[str, Any]:
    """Run the spec; ``on_trial`` is called after every trial (for the per-trial wall time)."""
    if spec.method == "gaitlab":
        from gaitlab.studies.simulated import run_simulated_optimization

        return run_simulated_optimization(
            links=spec.links,
            start=spec.start,
            iterations=spec.iterations,
            cycles=spec.cycles,
            seed=spec.seed,
            noise_scale=spec.noise_scale,
            step=spec.step,
            cost=spec.cost,
            progress=on_trial,
            optimum=False,  # the ceiling depends only on (links, start): computed once per study
        ).to_dict()
    from gaitlab.studies.baselines import run_baseline

    return run_baseline(
        spec.method,
        spec.links,
        spec.start,
        spec.iterations,
        spec.cycles,
        spec.seed,
        spec.noise_scale,
        on_trial=on_trial,
    )


def _iteration_table(links: int, result: dict[str, Any]) -> dict[str, Any]:
    """Noise-free cost, displacement, COT and efficiency of every commanded gait of a run."""
    from gaitlab.gaits import parameterization_from_dict
    from gaitlab.swimmer import Swimmer

    swimmer = Swimmer(links)
    parameterization = parameterization_from_dict(result["parameterization"])
    params = np.array([entry["params"] for entry in result["history"]] + [result["final"]["params"]])
    phi = cycle_phases(NOISE_FREE_SAMPLES)
    evaluation = swimmer.evaluate_cycle(parameterization.shapes(params, phi))
    displacement = np.asarray(evaluation.displacement)[:, 0]
    cost = np.asarray(evaluation.cost)
    return {
        "parameterization": result["parameterization"],
        "cost": cost.tolist(),
        "displacement": displacement.tolist(),
        "efficiency": (displacement / cost).tolist(),
        "measured_efficiency": [entry.get("measured_efficiency") for entry in result["history"]],
        "final_params": list(result["final"]["params"]),
    }


@contextlib.contextmanager
def make_executor(spec: str = "local") -> Iterator[Executor]:
    """``local`` / ``local:N`` -> a process pool; ``dask://HOST:PORT`` -> the cluster's executor."""
    if spec == "local" or spec.startswith("local:"):
        workers = None
        if spec.startswith("local:"):
            try:
                workers = int(spec.split(":", 1)[1])
            except ValueError:
                raise InputError(f"executor {spec!r}: expected local:N with a whole number N") from None
            if workers < 1:
                raise InputError("executor local:N needs N >= 1")
        with ProcessPoolExecutor(max_workers=workers, initializer=single_threaded_worker) as pool:
            yield pool
    elif spec.startswith("dask://"):
        try:
            from distributed import Client
        except ImportError as exc:
            raise InputError(
                "a dask:// executor needs the 'distributed' extra: pip install 'gaitlab[distributed]'"
            ) from exc
        address = "tcp://" + spec[len("dask://") :]
        with Client(address, timeout="10s") as client:
            yield client.get_executor()
    else:
        raise InputError(f"unknown executor {spec!r}; use local, local:N or dask://HOST:PORT")


def run_specs(
    specs: list[RunSpec],
    out_dir: str | os.PathLike[str],
    executor: str = "local",
    progress: Callable[[int, int], None] | None = None,
) -> list[dict[str, Any]]:
    """Map ``specs`` over the executor, appending each finished run to ``out_dir/runs.jsonl``.

    Runs already in ``runs.jsonl`` (same spec) are not run again; the others are submitted round-robin over
    the study's groups (:func:`_interleaved`). Returns all runs in ``specs`` order.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    log = out / "runs.jsonl"
    done = _finished_runs(log)
    todo = _interleaved([spec for spec in specs if _key(spec) not in done])
    if progress:
        progress(len(specs) - len(todo), len(specs))
    if todo:
        with make_executor(executor) as pool, open(log, "a", encoding="utf-8") as handle:
            futures = [pool.submit(execute_run, spec) for spec in todo]
            for finished, future in enumerate(as_completed(futures), start=len(specs) - len(todo) + 1):
                record = future.result()
                handle.write(json.dumps(record) + "\n")
                handle.flush()
                os.fsync(handle.fileno())
                done[_key(RunSpec(**record["spec"]))] = record
                if progress:
                    progress(finished, len(specs))
    return [done[_key(spec)] for spec in specs]


def _interleaved(specs: list[RunSpec]) -> list[RunSpec]:
    """Round-robin over the study's groups (start, noise level, method), so a study stopped early has runs
    from every group instead of only the first ones."""
    groups: dict[tuple[Any, ...], list[RunSpec]] = {}
    for spec in specs:
        groups.setdefault((spec.start, spec.noise_scale, spec.label), []).append(spec)
    queues = list(groups.values())
    return [queue[k] for k in range(max(map(len, queues), default=0)) for queue in queues if k < len(queue)]


def _key(spec: RunSpec) -> str:
    return json.dumps(asdict(spec), sort_keys=True)


def _finished_runs(log: Path) -> dict[str, dict[str, Any]]:
    """Runs recorded in the log. A torn last line (a crash mid-write) is cut off, so appends stay whole."""
    finished: dict[str, dict[str, Any]] = {}
    if not log.exists():
        return finished
    text = log.read_bytes()
    whole = text[: text.rfind(b"\n") + 1]
    if len(whole) < len(text):
        with open(log, "r+b") as handle:
            handle.truncate(len(whole))
    for line in whole.decode("utf-8").splitlines():
        record = json.loads(line)
        finished[_key(RunSpec(**record["spec"]))] = record
    return finished


def summarize(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Per group (noise level for ``noise``, start for ``three-link``, else method) and iteration, over the
    runs that finished: mean and covariance of (cost, displacement), mean efficiency and COT."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for run in runs:
        spec = run["spec"]
        if "error" in run:
            continue
        if spec["study"] == "noise":
            group = f"noise {spec['noise_scale']:g}"
        elif spec["study"] == "three-link":
            group = f"start {spec['start']}"
        else:
            group = RunSpec(**spec).label
        groups.setdefault(group, []).append(run)
    summary = {}
    for group, members in groups.items():
        length = min(len(m["cost"]) for m in members)
        cost = np.array([m["cost"][:length] for m in members])
        displacement = np.array([m["displacement"][:length] for m in members])
        points = np.stack([cost, displacement], axis=-1)  # (runs, iterations, 2)
        mean = points.mean(axis=0)
        centred = points - mean
        covariance = np.einsum("rki,rkj->kij", centred, centred) / max(len(members) - 1, 1)
        efficiency = displacement / cost
        summary[group] = {
            "runs": len(members),
            "mean_cost": mean[:, 0].tolist(),
            "mean_displacement": mean[:, 1].tolist(),
            "covariance": covariance.tolist(),
            "mean_efficiency": efficiency.mean(axis=0).tolist(),
            "mean_cot": (mean[:, 0] / mean[:, 1]).tolist(),
            "final_cot": {"mean": float(np.mean(1 / efficiency[:, -1])), "std": float(np.std(1 / efficiency[:, -1]))},
        }
    return summary


def _ceiling(links: int, start: str) -> dict[str, Any]:
    from gaitlab.studies.simulated import cached_true_optimum

    params, efficiency = cached_true_optimum(links, start)
    return {
        "links": links,
        "start": start,
        "efficiency": efficiency,
        "cot": cost_of_transport(efficiency),
        "params": params.tolist(),
    }


def true_optima(specs: list[RunSpec], out_dir: str | os.PathLike[str], executor: str = "local") -> dict[str, Any]:
    """The true-model optimum (the ceiling) of every (links, start) of a study, keyed "links/start".

    Computed once per study over the executor and kept in ``out_dir/optima.json`` for resumed studies.
    """
    path = Path(out_dir) / "optima.json"
    optima = json.loads(path.read_text()) if path.exists() else {}
    missing = sorted({(s.links, s.start) for s in specs} - {(o["links"], o["start"]) for o in optima.values()})
    if missing:
        with make_executor(executor) as pool:
            for optimum in pool.map(_ceiling, *zip(*missing, strict=True)):
                optima[f"{optimum['links']}/{optimum['start']}"] = optimum
        atomic_write_text(path, json.dumps(optima))
    return optima


def run_study(
    name: str,
    out_dir: str | os.PathLike[str],
    runs: int | None = None,
    executor: str = "local",
    iterations: int | None = None,
    seed: int = 0,
) -> dict[str, Any]:
    """Run (or resume) a study and write ``out_dir/results.json``; returns what it wrote."""
    from tqdm import tqdm

    specs = study_specs(name, runs=runs, iterations=iterations, seed=seed)
    with tqdm(total=len(specs), desc=name, disable=not sys.stderr.isatty()) as bar:

        def progress(finished: int, total: int) -> None:
            bar.n = finished
            bar.refresh()

        records = run_specs(specs, out_dir, executor=executor, progress=progress)
    results = {
        "study": name,
        "executor": executor,
        "runs": records,
        "summary": summarize(records),
        "failed": {r["spec"]["run_id"]: r["error"] for r in records if "error" in r},
        "optima": true_optima(specs, out_dir, executor),
    }
    atomic_write_text(Path(out_dir) / "results.json", json.dumps(results))
    return results
