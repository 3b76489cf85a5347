"""Analyses: score a recorded gait under a hypothesized cost, as a job (202 + Location)."""

from __future__ import annotations

import math
from typing import Any

from fastapi import APIRouter, Request, Response

from ..deps import Config, Cursor, Limit, Runner, Store, Tenant, job_problem, page, prefer_wait
from ..problems import Problem, not_found
from ..schemas import AnalysisRequest, MatrixCostSpec
from .datasets import PROBLEMS

router = APIRouter(prefix="/analyses", tags=["analyses"])

COST_KINDS = ("measured", "identity", "diagonal", "matrix", "swimmer")


def check_cost(cost: str | MatrixCostSpec, dataset: dict[str, Any]) -> str | dict[str, Any]:
    """Reject a cost hypothesis that cannot apply to this dataset before any work is queued."""
    dim = dataset["dim"]
    if isinstance(cost, MatrixCostSpec):
        shape = (len(cost.matrix), {len(row) for row in cost.matrix})
        if shape != (dim, {dim}):
            raise Problem(422, f"cost matrix must be {dim} x {dim} for this dataset's {dim} shape columns")
        if not all(math.isfinite(v) for row in cost.matrix for v in row):
            raise Problem(422, "cost matrix entries must be finite")
        return cost.model_dump()
    kind, _, arg = cost.partition(":")
    if kind not in COST_KINDS or kind == "matrix":
        raise Problem(422, f"unknown cost kind {kind!r}: use measured, identity, diagonal:w1,..,wd, swimmer[:RATIO] "
                           "or {\"kind\": \"matrix\", \"matrix\": [[...]]}", title="Unknown cost kind")
    if kind == "measured" and not dataset["has_power"]:
        raise Problem(422, "cost 'measured' fits the metric from the power column, and this dataset has none; "
                           "name a hypothesis (identity, diagonal, matrix, swimmer)", columns=["power"])
    if kind in ("measured", "identity") and arg:
        raise Problem(422, f"cost {kind!r} takes no argument")
    if kind == "diagonal":
        try:
            weights = [float(w) for w in arg.split(",")]
        except ValueError:
            raise Problem(422, f"cost {cost!r}: weights must be numbers") from None
        if len(weights) != dim or not all(math.isfinite(w) and w > 0 for w in weights):
            raise Problem(422, f"cost {cost!r}: need {dim} positive finite weights, one per shape column")
    if kind == "swimmer" and arg:
        try:
            ratio = float(arg)
        except ValueError:
            ratio = float("nan")
        if not (math.isfinite(ratio) and ratio > 0):
            raise Problem(422, f"cost {cost!r}: the drag ratio must be a positive number")
    return cost


def resource(job: dict[str, Any]) -> dict[str, Any]:
    params = job["params"]
    out = {"id": job["id"], "status": job["status"], "dataset_id": params["dataset_id"], "cost": params["cost"],
           "direction": params["direction"], "options": params.get("options", {}), "created": job["created"], "started": job["started"],
           "finished": job["finished"], "attempts": job["attempts"], "notes": job["notes"],
           "links": {"self": f"/v1/analyses/{job['id']}"}}
    if job["status"] == "done":
        out["result"] = job["result"]
        out["links"]["recording"] = f"/v1/analyses/{job['id']}/recording"
    if job["status"] == "failed":
        out["error"] = {k: v for k, v in job["error"].items() if k != "trace"}
    return out


@router.post("", status_code=202, summary="Queue an analysis (send 'Prefer: wait=N' to wait up to N s)",
             responses={200: {"description": "finished within the requested wait"}, **PROBLEMS})
async def create_analysis(body: AnalysisRequest, request: Request, response: Response, tenant: Tenant,
                          storage: Store, runner: Runner, settings: Config) -> dict[str, Any]:
    dataset = storage.get_dataset(tenant, body.dataset_id)
    if dataset is None:
        raise not_found("dataset", body.dataset_id)
    if not dataset["has_pose"]:
        raise Problem(422, f"dataset {body.dataset_id} is shape-only (no x, y, theta pose columns): a connection "
                           "fit needs the body's motion; phase and cycle analysis alone do not need it",
                      title="Shape-only table", columns=["x", "y", "theta"])
    cost = check_cost(body.cost, dataset)
    params = {"dataset_id": body.dataset_id, "cost": cost, "direction": body.direction,
              "options": body.options.model_dump(exclude_none=True)}
    job_id = storage.add_job(tenant, "analysis", params, "an")
    runner.submit(job_id)
    location = f"/v1/analyses/{job_id}"
    response.headers["Location"] = location
    wait = prefer_wait(request, settings)
    if wait > 0:
        await runner.wait(job_id, wait)
    job = storage.get_job(job_id)
    if job["status"] == "failed" and 400 <= int(job["error"].get("status", 500)) < 500:
        raise job_problem(job["error"], location)
    if job["status"] in ("done", "failed"):
        response.status_code = 200
    return resource(job)


@router.get("", summary="List analyses (paged)", responses=PROBLEMS)
async def list_analyses(request: Request, tenant: Tenant, storage: Store, settings: Config,
                        limit: Limit = None, cursor: Cursor = 0) -> dict[str, Any]:
    items, nxt = storage.list_jobs(tenant, "analysis", cursor, limit or settings.page_size)
    return page([resource(j) for j in items], nxt, request)


@router.get("/{analysis_id}", summary="Status and, when done, the result", responses=PROBLEMS)
async def get_analysis(analysis_id: str, request: Request, response: Response, tenant: Tenant, storage: Store,
                       runner: Runner, settings: Config) -> dict[str, Any]:
    job = storage.get_job(analysis_id, tenant, "analysis")
    if job is None:
        raise not_found("analysis", analysis_id)
    wait = prefer_wait(request, settings)
    if wait > 0 and job["status"] in ("queued", "running"):
        await runner.wait(analysis_id, wait)
        job = storage.get_job(analysis_id, tenant, "analysis")
    if job["status"] in ("queued", "running"):
        response.headers["Retry-After"] = "1"
    return resource(job)
