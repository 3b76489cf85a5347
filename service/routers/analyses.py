"""Analyses: score a recorded gait under a hypothesized cost, as a job (202 + Location)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request, Response
from starlette.concurrency import run_in_threadpool

from .. import validation
from ..deps import Config, Runner, Store, Tenant, job_problem, prefer_wait
from ..paging import Cursor, Limit, page
from ..problems import RESPONSES, Problem, not_found
from ..responses import AnalysesPublic, AnalysisPublic
from ..schemas import AnalysisRequest, MatrixCostSpec

router = APIRouter(prefix="/analyses", tags=["analyses"])


def resource(job: dict[str, Any]) -> dict[str, Any]:
    params = job["params"]
    out = {
        "id": job["id"],
        "status": job["status"],
        "dataset_id": params["dataset_id"],
        "cost": params["cost"],
        "direction": params["direction"],
        "options": params.get("options", {}),
        "created": job["created"],
        "started": job["started"],
        "finished": job["finished"],
        "attempts": job["attempts"],
        "notes": job["notes"],
        "links": {"self": f"/v1/analyses/{job['id']}"},
    }
    if job["status"] == "done":
        out["result"] = job["result"]
        out["links"]["recording"] = f"/v1/analyses/{job['id']}/recording"
    if job["status"] == "failed":
        out["error"] = {k: v for k, v in job["error"].items() if k != "trace"}
    return out


@router.post(
    "",
    status_code=202,
    summary="Queue an analysis (send 'Prefer: wait=N' to wait up to N s)",
    response_model=AnalysisPublic,
    response_model_exclude_unset=True,
    responses={200: {"description": "finished within the requested wait", "model": AnalysisPublic}, **RESPONSES},
)
async def create_analysis(
    body: AnalysisRequest,
    request: Request,
    response: Response,
    tenant: Tenant,
    storage: Store,
    runner: Runner,
    settings: Config,
) -> dict[str, Any]:
    dataset = await run_in_threadpool(storage.get_dataset, tenant, body.dataset_id)
    if dataset is None:
        raise not_found("dataset", body.dataset_id)
    if not dataset["has_pose"]:
        raise Problem(
            422,
            f"dataset {body.dataset_id} is shape-only (no x, y, theta pose columns): a connection "
            "fit needs the body's motion; phase and cycle analysis alone do not need it",
            title="Shape-only table",
            columns=["x", "y", "theta"],
        )
    cost = body.cost.model_dump() if isinstance(body.cost, MatrixCostSpec) else body.cost
    validation.cost(cost, dataset["dim"], has_power=dataset["has_power"])
    validation.bounded("body.options.refits", body.options.refits, settings.max_refits)
    validation.bounded("body.options.bootstrap", body.options.bootstrap, settings.max_bootstrap)
    params = {
        "dataset_id": body.dataset_id,
        "cost": cost,
        "direction": body.direction,
        "options": body.options.model_dump(exclude_none=True),
    }
    job_id = await run_in_threadpool(storage.add_job, tenant, "analysis", params, "an")
    runner.submit(job_id)
    location = f"/v1/analyses/{job_id}"
    response.headers["Location"] = location
    wait = prefer_wait(request, settings)
    if wait > 0:
        await runner.wait(job_id, wait)
    job = await run_in_threadpool(storage.get_job, job_id)
    assert job is not None, "jobs are never deleted"
    if job["status"] == "failed" and 400 <= int(job["error"].get("status", 500)) < 500:
        raise job_problem(job["error"], location)
    if job["status"] in ("done", "failed"):
        response.status_code = 200
    return resource(job)


@router.get(
    "",
    summary="List analyses (paged)",
    response_model=AnalysesPublic,
    response_model_exclude_unset=True,
    responses=RESPONSES,
)
def list_analyses(
    request: Request, tenant: Tenant, storage: Store, settings: Config, limit: Limit = None, cursor: Cursor = None
) -> dict[str, Any]:
    return page(
        request,
        lambda after, n: storage.list_jobs(tenant, "analysis", after, n),
        cursor,
        limit or settings.page_size,
        resource,
    )


@router.get(
    "/{analysis_id}",
    summary="Status and, when done, the result",
    response_model=AnalysisPublic,
    response_model_exclude_unset=True,
    responses=RESPONSES,
)
async def get_analysis(
    analysis_id: str,
    request: Request,
    response: Response,
    tenant: Tenant,
    storage: Store,
    runner: Runner,
    settings: Config,
) -> dict[str, Any]:
    job = await run_in_threadpool(storage.get_job, analysis_id, tenant, "analysis")
    if job is None:
        raise not_found("analysis", analysis_id)
    wait = prefer_wait(request, settings)
    if wait > 0 and job["status"] in ("queued", "running"):
        await runner.wait(analysis_id, wait)
        job = await run_in_threadpool(storage.get_job, analysis_id, tenant, "analysis")
        assert job is not None, "jobs are never deleted"
    if job["status"] in ("queued", "running"):
        response.headers["Retry-After"] = "1"
    return resource(job)
