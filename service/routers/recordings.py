"""Recordings: the .rrd files (Rerun) of datasets, finished analyses and simulated optimization runs."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from fastapi.responses import StreamingResponse
from starlette.concurrency import run_in_threadpool

from .. import tasks
from ..deps import Runner, Store, Tenant
from ..files import open_or_none, stream_file
from ..problems import RESPONSES, Problem, from_worker, not_found, problem_response_doc
from ..storage import Storage

router = APIRouter(tags=["recordings"])
RRD: dict[int | str, dict[str, Any]] = {
    200: {"content": {"application/octet-stream": {}}, "description": "an .rrd for the Rerun viewer"},
    409: problem_response_doc("not finished yet"),
    **RESPONSES,
}
RRD_TYPE = "application/octet-stream"


def _job_file(storage: Storage, job: dict[str, Any] | None, kind: str, ident: str) -> StreamingResponse:
    if job is None:
        raise not_found(kind, ident)
    if job["status"] != "done":
        raise Problem(409, f"{kind} {ident} is {job['status']}; its recording exists once it is done")
    handle = open_or_none(storage.recording_path(job["id"]))
    if handle is None:
        raise Problem(404, f"{kind} {ident} has no recording", title="No recording")
    return stream_file(handle, RRD_TYPE, f"{ident}.rrd")


@router.get(
    "/analyses/{analysis_id}/recording",
    summary="The analysis as an .rrd (made on first request)",
    response_class=StreamingResponse,
    responses=RRD,
)
async def analysis_recording(analysis_id: str, tenant: Tenant, storage: Store, runner: Runner) -> StreamingResponse:
    job = await run_in_threadpool(storage.get_job, analysis_id, tenant, "analysis")
    if job is not None and job["status"] == "done" and not storage.recording_path(analysis_id).is_file():
        dataset_id = job["params"]["dataset_id"]
        if await run_in_threadpool(storage.get_dataset, tenant, dataset_id) is None:
            raise Problem(
                404,
                f"analysis {analysis_id} has no recording: it is made from its dataset on first request, "
                f"and dataset {dataset_id} was deleted",
                title="No recording",
            )
        outcome = await runner.call(tasks.record_analysis, str(storage.root), analysis_id, job["params"])
        if "error" in outcome:
            raise from_worker(outcome["error"])
    return await run_in_threadpool(_job_file, storage, job, "analysis", analysis_id)


@router.get(
    "/optimizations/{session_id}/recording",
    summary="An optimization as an .rrd: a simulated run once done, an ask/tell session's trials so far",
    response_class=StreamingResponse,
    responses=RRD,
)
async def optimization_recording(session_id: str, tenant: Tenant, storage: Store, runner: Runner) -> StreamingResponse:
    session = await run_in_threadpool(storage.get_session, tenant, session_id)
    if session is None:
        raise not_found("optimization", session_id)
    if session["job_id"]:
        job = await run_in_threadpool(storage.get_job, session["job_id"])
        return await run_in_threadpool(_job_file, storage, job, "optimization", session_id)
    if not session["history"]:
        raise Problem(409, f"optimization {session_id} has no trials yet; post one to .../trials first")
    outcome = await runner.call(tasks.record_session, str(storage.root), session_id, session["state"])
    if "error" in outcome:
        raise from_worker(outcome["error"])
    handle = await run_in_threadpool(open_or_none, storage.recording_path(session_id))
    if handle is None:  # the session was deleted meanwhile
        raise not_found("optimization", session_id)
    return stream_file(handle, RRD_TYPE, f"{session_id}.rrd")


@router.get(
    "/datasets/{dataset_id}/recording",
    summary="A dataset as an .rrd (made on first request)",
    response_class=StreamingResponse,
    responses=RRD,
)
async def dataset_recording(dataset_id: str, tenant: Tenant, storage: Store, runner: Runner) -> StreamingResponse:
    if await run_in_threadpool(storage.get_dataset, tenant, dataset_id) is None:
        raise not_found("dataset", dataset_id)
    path = storage.recording_path(dataset_id)
    handle = await run_in_threadpool(open_or_none, path)
    if handle is None:
        outcome = await runner.call(tasks.record_dataset, str(storage.root), dataset_id)
        if "error" in outcome:
            raise from_worker(outcome["error"])
        handle = await run_in_threadpool(open_or_none, path)
    if handle is None or await run_in_threadpool(storage.get_dataset, tenant, dataset_id) is None:
        if handle is not None:  # deleted while the recording was made: remove what the worker wrote
            handle.close()
            path.unlink(missing_ok=True)
        raise not_found("dataset", dataset_id)
    return stream_file(handle, RRD_TYPE, f"{dataset_id}.rrd")
