"""Recordings: the .rrd files (Rerun) of datasets, finished analyses and simulated optimization runs."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import FileResponse

from .. import tasks
from ..deps import Runner, Store, Tenant
from ..problems import Problem, not_found
from .datasets import PROBLEMS, _problem_args

router = APIRouter(tags=["recordings"])
RRD = {200: {"content": {"application/octet-stream": {}}, "description": "an .rrd for the Rerun viewer"},
       409: {"description": "not finished yet"}, **PROBLEMS}


def _file(storage, job: dict | None, kind: str, ident: str) -> FileResponse:
    if job is None:
        raise not_found(kind, ident)
    if job["status"] != "done":
        raise Problem(409, f"{kind} {ident} is {job['status']}; its recording exists once it is done")
    path = storage.recording_path(job["id"])
    if not path.is_file():
        raise Problem(404, f"{kind} {ident} has no recording", title="No recording")
    return FileResponse(path, media_type="application/octet-stream", filename=f"{ident}.rrd")


@router.get("/analyses/{analysis_id}/recording", summary="The analysis as an .rrd", response_class=FileResponse,
            responses=RRD)
async def analysis_recording(analysis_id: str, tenant: Tenant, storage: Store) -> FileResponse:
    return _file(storage, storage.get_job(analysis_id, tenant, "analysis"), "analysis", analysis_id)


@router.get("/optimizations/{session_id}/recording",
            summary="An optimization as an .rrd: a simulated run once done, an ask/tell session's trials so far",
            response_class=FileResponse, responses=RRD)
async def optimization_recording(session_id: str, tenant: Tenant, storage: Store, runner: Runner) -> FileResponse:
    session = storage.get_session(tenant, session_id)
    if session is None:
        raise not_found("optimization", session_id)
    if session["job_id"]:
        return _file(storage, storage.get_job(session["job_id"]), "optimization", session_id)
    if not session["history"]:
        raise Problem(409, f"optimization {session_id} has no trials yet; post one to .../trials first")
    outcome = await runner.call(tasks.record_session, str(storage.root), session_id, session["state"])
    if "error" in outcome:
        raise Problem(**_problem_args(outcome["error"]))
    return FileResponse(storage.recording_path(session_id), media_type="application/octet-stream",
                        filename=f"{session_id}.rrd")


@router.get("/datasets/{dataset_id}/recording", summary="A dataset as an .rrd (made on first request)",
            response_class=FileResponse, responses=RRD)
async def dataset_recording(dataset_id: str, tenant: Tenant, storage: Store, runner: Runner) -> FileResponse:
    if storage.get_dataset(tenant, dataset_id) is None:
        raise not_found("dataset", dataset_id)
    path = storage.recording_path(dataset_id)
    if not path.is_file():
        outcome = await runner.call(tasks.record_dataset, str(storage.root), dataset_id)
        if "error" in outcome:
            raise Problem(**_problem_args(outcome["error"]))
    return FileResponse(path, media_type="application/octet-stream", filename=f"{dataset_id}.rrd")
