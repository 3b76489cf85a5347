"""Work that runs in the executor's worker processes: each function takes and returns plain JSON-able data.

The service holds no science: every number here comes from a gaitlab library call. Input errors raised by
the library (``gaitlab.errors.InputError``, including ``gaitlab.table.TableError``) come back as problem dicts
with status 422 (a degenerate table's linear-algebra failure with a plain reason), a table over the
decoded-size limit or a call over the worker's memory cap as 413, a full disk as 507; anything else as status
500 with the exception type and a traceback for the server log, so the server can answer or record it.
"""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import resource
import signal
import threading
import traceback
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from gaitlab.errors import InputError

LIBRARY_MODULES = (
    "gaitlab.table",
    "gaitlab.gaits",
    "gaitlab.swimmer",
    "gaitlab.simulate",
    "gaitlab.model",
    "gaitlab.efficiency",
    "gaitlab.steps",
    "gaitlab.optimize",
    "gaitlab.score",
    "gaitlab.studies.simulated",
    "gaitlab.recording",
)
DEGENERATE = ("All-NaN slice encountered", "Singular matrix", "singular matrix", "not positive definite")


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


def input_error(exc: BaseException, title: str, path: str | None = None) -> dict[str, Any]:
    """A 422 problem dict for a library input error; ``path`` (a server file) is named "the table" in it."""
    problems = getattr(exc, "problems", None) or []
    detail = str(exc)
    if path:
        detail = detail.replace(path, "the table")
        problems = [
            {**q, "message": str(q.get("message", "")).replace(path, "the table")} if isinstance(q, dict) else q
            for q in problems
        ]
    out = {"status": 422, "title": title, "detail": detail}
    if problems:
        out["problems"] = _safe(problems)
        out["columns"] = sorted({str(p.get("column")) for p in problems if isinstance(p, dict) and p.get("column")})
    return out


def internal_error(exc: BaseException) -> dict[str, Any]:
    return {
        "status": 500,
        "title": "Internal error",
        "detail": f"{type(exc).__name__}: {exc}",
        "trace": traceback.format_exc(limit=4),
    }


def degenerate(exc: BaseException) -> dict[str, Any]:
    """A numerical failure on a table that validated: a plain reason, the library's words as ``cause``."""
    return {
        "status": 422,
        "title": "Degenerate table",
        "detail": "the table validated, but its motion is degenerate for this analysis: the fitted model is "
        "singular or undefined (e.g. joints that do not move, a cycle too small to resolve, or too "
        "few distinct shapes per phase)",
        "cause": f"{type(exc).__name__}: {exc}",
    }


def _guard(fn, *args: Any) -> dict[str, Any]:
    try:
        return {"result": _safe(fn(*args))}
    except MemoryError as exc:
        cap = resource.getrlimit(resource.RLIMIT_AS)[0]
        limit = f"{cap} bytes of address space" if cap != resource.RLIM_INFINITY else "all it could get"
        return {
            "error": {
                "status": 413,
                "title": "Over the memory limit",
                "detail": f"the request needs more memory than a worker may use ({limit}, "
                f"worker_address_space_bytes): {type(exc).__name__}",
                "limits": {"memory_bytes": cap},
            }
        }
    except OSError as exc:
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            return {
                "error": {
                    "status": 507,
                    "title": "Insufficient Storage",
                    "detail": "the server's disk is full; nothing was stored: retry later",
                }
            }
        return {"error": internal_error(exc)}
    except InputError as exc:
        from gaitlab.table import TableTooLarge

        if isinstance(exc, TableTooLarge):
            return {
                "error": {
                    "status": 413,
                    "title": "Table too large",
                    "detail": str(exc),
                    "limits": {"decoded_bytes": exc.limit_bytes},
                }
            }
        return {"error": input_error(exc, "Invalid input")}
    except ValueError as exc:  # numerics on a table that validated (LinAlgError is a ValueError)
        from numpy.linalg import LinAlgError

        if isinstance(exc, LinAlgError) or any(text in str(exc) for text in DEGENERATE):
            return {"error": degenerate(exc)}
        return {"error": internal_error(exc)}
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


def inspect_table(path: str, max_decoded_bytes: int | None = None) -> dict[str, Any]:
    """Validate a stored Parquet file with gaitlab.table (refused before decoding past ``max_decoded_bytes``)
    and summarize it."""
    from gaitlab.table import TableError, TableTooLarge, read_table

    try:
        table = read_table(path, max_decoded_bytes=max_decoded_bytes)
    except TableTooLarge as exc:
        return {
            "error": {
                "status": 413,
                "title": "Table too large",
                "detail": f"{exc}; nothing was stored",
                "limits": {"decoded_bytes": exc.limit_bytes},
            }
        }
    except TableError as exc:
        return {"error": input_error(exc, "Invalid trajectory table", path)}
    except (MemoryError, OSError) as exc:
        return _guard(_raise, exc)
    except Exception as exc:  # pyarrow errors on damaged pages
        return {
            "error": {
                "status": 422,
                "title": "Unreadable Parquet file",
                "detail": f"{type(exc).__name__}: {exc}".replace(path, "the table"),
            }
        }
    return {"result": summarize(table)}


def _raise(exc: BaseException) -> None:
    raise exc


def _gait(spec: Any, dim: int):
    """A Gait from an inline spec string or a {parameterization, params} object, as checked at the door by
    service.validation (never a server-side file path)."""
    from gaitlab.gaits import parse_gait

    return parse_gait(spec, dim, files=False)


def simulate_table(params: dict[str, Any], out_path: str) -> dict[str, Any]:
    """Simulate the noisy swimmer (gaitlab.simulate) and write the validated table to ``out_path``."""

    def work() -> dict[str, Any]:
        from gaitlab.bodies import Departures
        from gaitlab.simulate import simulate
        from gaitlab.swimmer import Swimmer
        from gaitlab.table import validate, write_table

        swimmer = Swimmer(params["links"], drag_ratio=params["drag_ratio"])
        gait = _gait(params["gait"], swimmer.dim)
        frame = simulate(
            swimmer,
            gait,
            cycles=params["cycles"],
            seed=params["seed"],
            noise_scale=params["noise_scale"],
            samples_per_cycle=params["samples_per_cycle"],
            trials=params["trials"],
            departures=Departures.from_dict(params.get("departures")),
        )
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
    setitimer) it does nothing, and the server's own deadline marks the job failed (restarting the Dask
    worker that runs it, service.pools.ClusterSlot)."""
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


def run_job(
    kind: str, data_dir: str, job_id: str, params: dict[str, Any], timeout_s: float | None = None
) -> dict[str, Any]:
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


def _write_recording(root: Path, job_id: str, build: Callable[[str], object]) -> str:
    """Write recordings/<job_id>.rrd via ``build(path)`` (gaitlab.recording writes atomically: temp file,
    fsync, rename), then free the recording streams it dropped (release_recordings)."""
    target = root / "recordings" / f"{job_id}.rrd"
    try:
        build(str(target))
    finally:
        release_recordings()
    return target.name


def release_recordings() -> None:
    """Free the rerun recording streams this worker process has dropped.

    rerun-sdk's Python bindings keep every ``RecordingStream`` in a process-wide list: when its last Python
    reference goes, the stream is only disconnected and moved to a list of orphans, with its two batcher
    threads and their allocator heaps still alive (measured: 2 threads and about 5 MiB resident more per
    analysis, without end). ``flush_and_cleanup_orphaned_recordings`` (what ``rerun.init`` calls before
    a new global recording) drops the orphans; it also unsets the global data recording, which no worker
    uses (gaitlab.recording logs to explicit streams only), so it is called here in the worker, not in
    the library. A stream still referenced (e.g. by a traceback in flight) is kept and freed next time."""
    import rerun_bindings

    rerun_bindings.flush_and_cleanup_orphaned_recordings()


def record_dataset(data_dir: str, dataset_id: str) -> dict[str, Any]:
    """gaitlab.recording.record_table of a stored dataset, written once to recordings/<dataset id>.rrd."""

    def work() -> str:
        from gaitlab.recording import record_table
        from gaitlab.table import read_table

        root = Path(data_dir)
        path = root / "datasets" / f"{dataset_id}.parquet"
        if not path.is_file():
            raise InputError(f"dataset {dataset_id} was deleted")
        table = read_table(path)
        return _write_recording(root, dataset_id, lambda path: record_table(table, path=path))

    return _guard(work)


def record_session(data_dir: str, session_id: str, state: str) -> dict[str, Any]:
    """gaitlab.recording.record_optimization of an ask/tell session's trials so far, written to
    recordings/<session id>.rrd (rewritten on every request: the session grows)."""

    def work() -> str:
        from gaitlab.optimize import GaitOptimizer
        from gaitlab.recording import record_optimization

        optimizer = GaitOptimizer.from_json(state)
        result = {
            "parameterization": optimizer.parameterization.to_dict(),
            "history": [{k: v for k, v in h.items() if k != "c_inv"} for h in optimizer.history],
            "final": {"params": optimizer.params.tolist()},
        }
        return _write_recording(Path(data_dir), session_id, lambda path: record_optimization(result, path=path))

    return _guard(work)


def _cost(spec: Any):
    """A cost the library accepts: the spec string itself, or a MatrixCost for {"kind": "matrix", ...}."""
    if isinstance(spec, dict):
        from gaitlab.metric import MatrixCost

        return MatrixCost(np.asarray(spec["matrix"], dtype=float))
    return spec


def _score(root: Path, params: dict[str, Any], record: str | None = None):
    """The analysis's fitted LocalModel and gaitlab.score.score_gait report of its dataset (deterministic:
    the same params give the same model and report), with the score's Rerun recording at ``record``."""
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
        warnings.simplefilter("ignore")  # the same messages are in the quality dicts of the analysis
        model = LocalModel(cost=cost).fit(table)
        report = score_gait(
            table, cost=cost, direction=params["direction"], model=model, record=record, **params.get("options", {})
        )
    return model, report.to_dict()


def _analysis(root: Path, job_id: str, params: dict[str, Any]) -> dict[str, Any]:
    """gaitlab.score.score_gait on the dataset, plus the fitted model's own diagnostics. Its recording is
    made on first request (record_analysis), not here: writing it was a fifth of the job's CPU (RESULTS.md
    ``## Service``)."""
    model, report = _score(root, params)
    phi = np.asarray(report["phi"])
    return {
        **report,
        "phase": {"phase_rate": model.phase_rate_, **model.phaser_.quality_},
        "cycle": {"order": int(model.cycle_.order_), "phi": phi, "shape": model.cycle_.shape(phi)},
        "model_fit": model.quality_,
    }


def record_analysis(data_dir: str, job_id: str, params: dict[str, Any]) -> dict[str, Any]:
    """The recording of a done analysis (gaitlab.score.score_gait's, with its model and table), written
    once to recordings/<job id>.rrd on first request: the analysis is recomputed from its params, which
    gives the same model and report as the job's."""
    root = Path(data_dir)
    return _guard(lambda: _write_recording(root, job_id, lambda path: _score(root, params, record=path)))


def _optimization_run(root: Path, job_id: str, params: dict[str, Any]) -> dict[str, Any]:
    from gaitlab import recording
    from gaitlab.studies.simulated import run_simulated_optimization

    from .validation import is_inline_gait

    if not is_inline_gait(params["start"]):
        raise InputError(f"start {params['start']!r}: expected pair:I,J, circle:A or serpenoid:A,WAVES")
    settings = params.get("settings") or {"step": params["step"]}  # jobs queued before settings were accepted
    result = run_simulated_optimization(
        links=params["links"],
        start=params["start"],
        iterations=params["iterations"],
        cycles=params["cycles"],
        seed=params["seed"],
        noise_scale=params["noise_scale"],
        cost=params["cost"],
        **settings,
    ).to_dict()
    _write_recording(root, job_id, lambda path: recording.record_optimization(result, path=path))
    return result


# -- ask/tell sessions -----------------------------------------------------------------------------------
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
