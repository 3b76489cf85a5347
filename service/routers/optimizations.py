"""Optimization sessions: ask/tell over gaitlab.optimize.GaitOptimizer, state persisted as JSON."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response

from gaitlab.defaults import DEFAULTS

from .. import tasks
from ..deps import Config, Cursor, Limit, Runner, Store, Tenant, page, prefer_wait
from ..problems import Problem, not_found
from ..schemas import OptimizationRequest
from .datasets import PARQUET_BODY, PROBLEMS, _problem_args, store_upload

STRING_COSTS = ("measured", "identity", "diagonal", "swimmer")  # never a server-side file ("matrix:PATH")
router = APIRouter(prefix="/optimizations", tags=["optimizations"])
Samples = Annotated[int, Query(ge=8, le=10_000, description="phases at which to sample the commanded cycle")]


def _resource(session: dict[str, Any], job: dict[str, Any] | None) -> dict[str, Any]:
    sid = session["id"]
    out = {"id": sid, "mode": "simulated" if session["job_id"] else "ask_tell", "config": session["config"],
           "created": session["created"], "updated": session["updated"], "iterations": len(session["history"]),
           "history": session["history"], "links": {"self": f"/v1/optimizations/{sid}"}}
    if job is None:
        out["status"] = "open"
        out["links"].update(next=f"/v1/optimizations/{sid}/next", trials=f"/v1/optimizations/{sid}/trials")
        return out
    out.update(status=job["status"], attempts=job["attempts"], notes=job["notes"])
    if job["status"] == "done":
        out["result"] = job["result"]
        out["history"] = job["result"].get("history", [])
        out["iterations"] = len(out["history"])
        out["links"]["recording"] = f"/v1/optimizations/{sid}/recording"
    if job["status"] == "failed":
        out["error"] = {k: v for k, v in job["error"].items() if k != "trace"}
    return out


def _session(storage, tenant: str, session_id: str) -> tuple[dict[str, Any], dict[str, Any] | None]:
    session = storage.get_session(tenant, session_id)
    if session is None:
        raise not_found("optimization", session_id)
    return session, storage.get_job(session["job_id"]) if session["job_id"] else None


def _unwrap(outcome: dict[str, Any]) -> Any:
    if "error" in outcome:
        raise Problem(**_problem_args(outcome["error"]))
    return outcome["result"]


@router.post("", status_code=201, summary="Open an ask/tell session, or (simulate: true) run the loop as a job",
             responses={202: {"description": "simulated run queued"}, **PROBLEMS})
async def create_optimization(body: OptimizationRequest, response: Response, tenant: Tenant, storage: Store,
                              runner: Runner) -> dict[str, Any]:
    config = body.model_dump()
    if config["cost"] is None:
        config["cost"] = DEFAULTS.simulated_cost if body.simulate else DEFAULTS.cost
    kind = config["cost"].partition(":")[0]
    if kind not in STRING_COSTS:
        raise Problem(422, f"unknown cost kind {kind!r} for an optimization: use one of {', '.join(STRING_COSTS)}",
                      title="Unknown cost kind")
    if body.simulate:
        if not isinstance(body.start, str) or body.parameterization is not None or body.direction != "x":
            raise Problem(422, "a simulated run starts from a gait spec string (pair:I,J, circle:A or "
                               "serpenoid:A,WAVES) with the default parameterization, direction x")
        params = {**{k: config[k] for k in ("links", "start", "iterations", "cycles", "seed", "noise_scale", "cost")},
                  "settings": body.optimizer_settings()}
        job_id = storage.add_job(tenant, "optimization", params, "oj")
        session_id = storage.add_session(tenant, config, None, job_id=job_id)
        runner.submit(job_id)
        response.status_code = 202
    else:
        created = _unwrap(await runner.call(tasks.optimizer_new, {**config, "settings": body.optimizer_settings()}))
        config["parameterization"] = created["parameterization"]
        session_id = storage.add_session(tenant, config, created["state"])
    response.headers["Location"] = f"/v1/optimizations/{session_id}"
    return _resource(*_session(storage, tenant, session_id))


@router.get("", summary="List optimization sessions (paged)", responses=PROBLEMS)
async def list_optimizations(request: Request, tenant: Tenant, storage: Store, settings: Config,
                             limit: Limit = None, cursor: Cursor = 0) -> dict[str, Any]:
    items, nxt = storage.list_sessions(tenant, cursor, limit or settings.page_size)
    return page([_resource(s, storage.get_job(s["job_id"]) if s["job_id"] else None) for s in items], nxt, request)


@router.get("/{session_id}", summary="The session: configuration, status and history ('Prefer: wait=N' waits "
            "for a simulated run)", responses=PROBLEMS)
async def get_optimization(session_id: str, request: Request, tenant: Tenant, storage: Store, runner: Runner,
                           settings: Config) -> dict[str, Any]:
    session, job = _session(storage, tenant, session_id)
    wait = prefer_wait(request, settings)
    if job is not None and wait > 0 and job["status"] in ("queued", "running"):
        await runner.wait(job["id"], wait)
        session, job = _session(storage, tenant, session_id)
    return _resource(session, job)


@router.get("/{session_id}/next", summary="The gait to command next: parameters and one sampled cycle",
            responses=PROBLEMS)
async def next_gait(session_id: str, tenant: Tenant, storage: Store, runner: Runner,
                    samples: Samples = 100) -> dict[str, Any]:
    session, job = _session(storage, tenant, session_id)
    if job is not None:
        raise Problem(409, "a simulated run has no next gait to command; see its history")
    return {"iteration": len(session["history"]),
            **_unwrap(await runner.call(tasks.optimizer_next, session["state"], samples))}


@router.post("/{session_id}/trials", summary="Report an executed trial (Parquet): fit, gradient, step, next gait",
             responses={409: {"description": "the session moved on meanwhile"}, **PROBLEMS},
             openapi_extra=PARQUET_BODY)
async def post_trial(session_id: str, request: Request, tenant: Tenant, storage: Store, runner: Runner,
                     settings: Config, samples: Samples = 100) -> dict[str, Any]:
    session, job = _session(storage, tenant, session_id)
    if job is not None:
        raise Problem(409, "a simulated run takes no trials")
    iteration = len(session["history"])
    dataset = await store_upload(request, tenant, f"{session_id} trial {iteration}", storage, runner, settings)
    outcome = await runner.call(tasks.optimizer_tell, session["state"], str(storage.dataset_path(dataset["id"])),
                                samples)
    if "error" in outcome:  # the trial stays stored as a dataset; the session does not move
        raise Problem(**{**_problem_args(outcome["error"]), "dataset_id": dataset["id"]})
    told = outcome["result"]
    entry = {"iteration": iteration, "dataset_id": dataset["id"], **told["report"]}
    if not storage.update_session(session_id, session["version"], told["state"], entry):
        raise Problem(409, "another trial was reported to this session meanwhile; GET next and retry",
                      dataset_id=dataset["id"])
    return {"iteration": iteration, "dataset_id": dataset["id"], "report": told["report"], "next": told["next"]}
