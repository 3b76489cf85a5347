"""Work that runs in the executor's worker processes: each function takes and returns plain JSON-able data.

The service holds no science: every number here comes from a gaitlab library call. Input errors raised by
the library (``gaitlab.errors.InputError``, including ``gaitlab.table.TableError``) come back as problem dicts
with status 422; anything else as status 500 with the exception type, so the server can answer or record it.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import signal
import threading
import traceback
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from gaitlab.errors import InputError

LIBRARY_MODULES = ("gaitlab.table", "gaitlab.gaits", "gaitlab.swimmer", "gaitlab.simulate", "gaitlab.model",
                   "gaitlab.efficiency", "gaitlab.steps", "gaitlab.optimize", "gaitlab.studies.simulated",
                   "gaitlab.recording")
GAIT_SPEC = re.compile(r"^(pair|circle|serpenoid):[-+0-9.,eE ]+$")


def _default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (set, tuple, range)):
        return list(value)
    return str(value)


def _clean(value: Any) -> Any:
    """Replace NaN/inf by None recursively (JSON has no such numbers)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_clean(v) for v in value]
    return value


def _safe(value: Any) -> Any:
    """Numpy scalars/arrays to plain JSON, NaN/inf to null."""
    return _clean(json.loads(json.dumps(value, default=_default)))


def input_error(exc: BaseException, title: str) -> dict[str, Any]:
    problems = getattr(exc, "problems", None) or []
    out = {"status": 422, "title": title, "detail": str(exc)}
    if problems:
        out["problems"] = _safe(problems)
        out["columns"] = sorted({str(p.get("column")) for p in problems if isinstance(p, dict) and p.get("column")})
    return out


def internal_error(exc: BaseException) -> dict[str, Any]:
    return {"status": 500, "title": "Internal error", "detail": f"{type(exc).__name__}: {exc}",
            "trace": traceback.format_exc(limit=4)}


def _guard(fn, *args: Any) -> dict[str, Any]:
    try:
        return {"result": _safe(fn(*args))}
    except InputError as exc:
        return {"error": input_error(exc, "Invalid input")}
    except Exception as exc:
        return {"error": internal_error(exc)}


def warm() -> int:
    """Import the library in a worker process (so the first request does not pay for it)."""
    import importlib

    for name in LIBRARY_MODULES:
        importlib.import_module(name)
    return os.getpid()


# -- tables ----------------------------------------------------------------------------------------------
def summarize(table) -> dict[str, Any]:
    """gaitlab.table.describe plus the table's own metadata (source, units, ...)."""
    from gaitlab.table import describe

    meta = {k: v for k, v in (table.metadata or {}).items() if k != "warnings"}
    return {**describe(table), "columns": [str(c) for c in table.data.columns], "metadata": _safe(meta)}


def inspect_table(path: str) -> dict[str, Any]:
    """Validate a stored Parquet file with gaitlab.table and summarize it."""
    from gaitlab.table import TableError, read_table

    try:
        table = read_table(path)
    except TableError as exc:
        return {"error": input_error(exc, "Invalid trajectory table")}
    except Exception as exc:  # pyarrow errors on damaged pages
        return {"error": {"status": 422, "title": "Unreadable Parquet file", "detail": f"{type(exc).__name__}: {exc}"}}
    return {"result": summarize(table)}


def _gait(spec: Any, dim: int):
    """A Gait from a spec string or a {parameterization, params} object (never a server-side file path)."""
    from gaitlab.gaits import Gait, parse_gait_spec

    if isinstance(spec, str) and not GAIT_SPEC.match(spec):
        raise InputError(f"gait spec {spec!r}: expected pair:I,J, circle:A or serpenoid:A,WAVES "
                         "(or an object with parameterization and params)")
    try:
        gait = Gait(*parse_gait_spec(spec, dim)) if isinstance(spec, str) else Gait.from_dict(spec)
    except InputError as exc:
        raise InputError(f"gait {spec if isinstance(spec, str) else 'object'!r}: {exc}") from None
    if gait.dim != dim:
        raise InputError(f"gait has dim {gait.dim}, the swimmer's shape space has dim {dim}")
    return gait


def simulate_table(params: dict[str, Any], out_path: str) -> dict[str, Any]:
    """Simulate the noisy swimmer (gaitlab.simulate) and write the validated table to ``out_path``."""
    def work() -> dict[str, Any]:
        from gaitlab.simulate import simulate
        from gaitlab.swimmer import Swimmer
        from gaitlab.table import validate, write_table

        swimmer = Swimmer(params["links"], drag_ratio=params["drag_ratio"])
        gait = _gait(params["gait"], swimmer.dim)
        frame = simulate(swimmer, gait, cycles=params["cycles"], seed=params["seed"],
                         noise_scale=params["noise_scale"], samples_per_cycle=params["samples_per_cycle"],
                         trials=params["trials"])
        table = validate(frame, frame.attrs.get("gaitlab"))
        write_table(table, out_path)
        return summarize(table)
    return _guard(work)


# -- jobs ------------------------------------------------------------------------------------------------
class JobTimeout(BaseException):
    """Raised in a worker when its job's wall time is up (a BaseException: no ``except Exception`` in the
    library may swallow it)."""


@contextlib.contextmanager
def time_limit(seconds: float | None) -> Iterator[None]:
    """Raise JobTimeout after ``seconds`` of wall time, by SIGALRM in a process pool worker's main thread,
    so the worker stops and takes the next job. Elsewhere (a Dask worker's thread, a platform without
    setitimer) it does nothing, and the server's own deadline marks the job failed."""
    if not seconds or not hasattr(signal, "setitimer") or threading.current_thread() is not threading.main_thread():
        yield
        return

    def expire(signum: int, frame: Any) -> None:
        raise JobTimeout(f"no result within {seconds:g} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def run_job(kind: str, data_dir: str, job_id: str, params: dict[str, Any],
            timeout_s: float | None = None) -> dict[str, Any]:
    """Entry point of a persisted job (re-runnable: outputs are keyed by job id and written atomically),
    stopped after ``timeout_s`` seconds (see time_limit)."""
    root = Path(data_dir)
    work = {"analysis": _analysis, "optimization": _optimization_run}.get(kind)
    if work is None:
        return {"error": {"status": 500, "title": "Unknown job kind", "detail": kind}}
    try:
        with time_limit(timeout_s):
            return _guard(work, root, job_id, params)
    except JobTimeout as exc:
        return {"error": {"status": 504, "title": "Job timed out", "detail": str(exc)}}


def _write_recording(root: Path, job_id: str, build) -> str | None:
    """Write recordings/<job_id>.rrd via ``build(path)`` (gaitlab.recording writes atomically: temp file,
    fsync, rename)."""
    target = root / "recordings" / f"{job_id}.rrd"
    build(str(target))
    return target.name


def record_dataset(data_dir: str, dataset_id: str) -> dict[str, Any]:
    """gaitlab.recording.record_table of a stored dataset, written once to recordings/<dataset id>.rrd."""
    def work() -> str:
        from gaitlab.recording import record_table
        from gaitlab.table import read_table

        root = Path(data_dir)
        table = read_table(root / "datasets" / f"{dataset_id}.parquet")
        return _write_recording(root, dataset_id, lambda path: record_table(table, path=path))
    return _guard(work)


def record_session(data_dir: str, session_id: str, state: str) -> dict[str, Any]:
    """gaitlab.recording.record_optimization of an ask/tell session's trials so far, written to
    recordings/<session id>.rrd (rewritten on every request: the session grows)."""
    def work() -> str:
        from gaitlab.optimize import GaitOptimizer
        from gaitlab.recording import record_optimization

        optimizer = GaitOptimizer.from_json(state)
        result = {"parameterization": optimizer.parameterization.to_dict(),
                  "history": [{k: v for k, v in h.items() if k != "c_inv"} for h in optimizer.history],
                  "final": {"params": optimizer.params.tolist()}}
        return _write_recording(Path(data_dir), session_id, lambda path: record_optimization(result, path=path))
    return _guard(work)


def _cost(spec: Any):
    """A cost the library accepts: the spec string itself, or a MatrixCost for {"kind": "matrix", ...}."""
    if isinstance(spec, dict):
        from gaitlab.metric import MatrixCost

        return MatrixCost(np.asarray(spec["matrix"], dtype=float))
    return spec


def _analysis(root: Path, job_id: str, params: dict[str, Any]) -> dict[str, Any]:
    """gaitlab.score.score_gait on the dataset (with its recording), plus the fitted model's own diagnostics."""
    import warnings

    from gaitlab.model import LocalModel
    from gaitlab.score import score_gait
    from gaitlab.table import read_table

    path = root / "datasets" / f"{params['dataset_id']}.parquet"
    if not path.is_file():
        raise InputError(f"dataset {params['dataset_id']} was deleted before the analysis ran")
    table = read_table(path)
    cost = _cost(params["cost"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the same messages are in the quality dicts returned below
        model = LocalModel(cost=cost).fit(table)
        report: dict[str, Any] = {}

        def build(out: str) -> None:
            report.update(score_gait(table, cost=cost, direction=params["direction"], model=model, record=out,
                                     **params.get("options", {})).to_dict())
        _write_recording(root, job_id, build)
    phi = np.asarray(report["phi"])
    return {**report,
            "phase": {"phase_rate": model.phase_rate_, **model.phaser_.quality_},
            "cycle": {"order": int(model.cycle_.order_), "phi": phi, "shape": model.cycle_.shape(phi)},
            "model_fit": model.quality_}


def _optimization_run(root: Path, job_id: str, params: dict[str, Any]) -> dict[str, Any]:
    from gaitlab import recording
    from gaitlab.studies.simulated import run_simulated_optimization

    settings = params.get("settings") or {"step": params["step"]}  # jobs queued before settings were accepted
    result = run_simulated_optimization(
        links=params["links"], start=params["start"], iterations=params["iterations"], cycles=params["cycles"],
        seed=params["seed"], noise_scale=params["noise_scale"], cost=params["cost"], **settings).to_dict()
    _write_recording(root, job_id, lambda path: recording.record_optimization(result, path=path))
    return result


# -- ask/tell sessions -----------------------------------------------------------------------------------
def optimizer_new(config: dict[str, Any]) -> dict[str, Any]:
    def work() -> dict[str, Any]:
        from gaitlab.gaits import parameterization_from_dict
        from gaitlab.optimize import GaitOptimizer

        dim = config["links"] - 1
        gait = _gait(config["start"], dim)
        parameterization = (parameterization_from_dict(config["parameterization"])
                            if config.get("parameterization") else gait.parameterization)
        if parameterization.to_dict() != gait.parameterization.to_dict():
            raise InputError("the start gait's parameterization differs from the session's parameterization")
        optimizer = GaitOptimizer(parameterization, np.asarray(gait.params), cost=config["cost"], **config["settings"])
        return {"state": optimizer.to_json(), "parameterization": parameterization.to_dict()}
    return _guard(work)


def _command(optimizer, samples: int) -> dict[str, Any]:
    """The gait ``ask()`` proposes: its parameters and one cycle sampled at ``samples`` phases."""
    gait = optimizer.ask()
    phi = 2 * np.pi * np.arange(samples) / samples
    return {**gait.to_dict(), "phase": phi, "shapes": gait.shape(phi)}


def optimizer_next(state: str, samples: int) -> dict[str, Any]:
    def work() -> dict[str, Any]:
        from gaitlab.optimize import GaitOptimizer

        return _command(GaitOptimizer.from_json(state), samples)
    return _guard(work)


def optimizer_tell(state: str, table_path: str, samples: int) -> dict[str, Any]:
    def work() -> dict[str, Any]:
        from gaitlab.optimize import GaitOptimizer
        from gaitlab.table import read_table

        optimizer = GaitOptimizer.from_json(state)
        report = optimizer.tell(read_table(table_path)).to_dict()
        return {"state": optimizer.to_json(), "report": report, "next": _command(optimizer, samples)}
    return _guard(work)
