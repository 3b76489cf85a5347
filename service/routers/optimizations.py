"""Optimization sessions: ask/tell over gaitlab.optimize.GaitOptimizer, state persisted as JSON."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response
from starlette.concurrency import run_in_threadpool

from gaitlab.defaults import DEFAULTS

from .. import tasks, validation
from ..deps import Config, Runner, Store, Tenant, prefer_wait
from ..paging import Cursor, Limit, page
from ..problems import RESPONSES, Problem, from_worker, not_found, problem_response_doc
from ..responses import NextGaitPublic, OptimizationPublic, OptimizationsPublic, TrialPublic
from ..schemas import OptimizationRequest
from ..storage import Storage
from ..uploads import PARQUET_BODY, store_upload

router = APIRouter(prefix="/optimizations", tags=["optimizations"])
Samples = Annotated[int, Query(ge=8, le=10_000, description="phases at which to sample the commanded cycle")]


def _resource(session: dict[str, Any], job: dict[str, Any] | None) -> dict[str, Any]:
    sid = session["id"]
    out = {
        "id": sid,
        "mode": "simulated" if session["job_id"] else "ask_tell",
        "config": session["config"],
        "created": session["created"],
        "updated": session["updated"],
        "iterations": len(session["history"]),
        "history": session["history"],
        "links": {"self": f"/v1/optimizations/{sid}"},
    }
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


def _session(storage: Storage, tenant: str, session_id: str) -> tuple[dict[str, Any], dict[str, Any] | None]:
    session = storage.get_session(tenant, session_id)
    if session is None:
        raise not_found("optimization", session_id)
    return session, storage.get_job(session["job_id"]) if session["job_id"] else None


def _unwrap(outcome: dict[str, Any]) -> Any:
    if "error" in outcome:
        raise from_worker(outcome["error"])
    return outcome["result"]


def _open_session(storage: Storage, tenant: str, config: dict[str, Any]) -> str:
    """An ask/tell session: the optimizer is built and checked here (cheap), its state stored."""
    optimizer = validation.optimizer(config)
    config = {**config, "parameterization": optimizer.parameterization.to_dict()}
    return storage.add_session(tenant, config, optimizer.to_json())


def _queue_run(storage: Storage, tenant: str, config: dict[str, Any]) -> tuple[str, str]:
    """A simulated run: the same checks as a session, then the job and its session."""
    validation.optimizer(config)
    params = {
        k: config[k] for k in ("links", "start", "iterations", "cycles", "seed", "noise_scale", "cost", "settings")
    }
    job_id = storage.add_job(tenant, "optimization", params, "oj")
    return storage.add_session(tenant, config, None, job_id=job_id), job_id


@router.post(
    "",
    status_code=201,
    summary="Open an ask/tell session, or (simulate: true) run the loop as a job",
    response_model=OptimizationPublic,
    response_model_exclude_unset=True,
    responses={202: {"description": "simulated run queued", "model": OptimizationPublic}, **RESPONSES},
)
async def create_optimization(
    body: OptimizationRequest, response: Response, tenant: Tenant, storage: Store, runner: Runner, settings: Config
) -> dict[str, Any]:
    config = {**body.model_dump(), "settings": body.optimizer_settings()}
    if config["cost"] is None:
        config["cost"] = DEFAULTS.simulated_cost if body.simulate else DEFAULTS.cost
    if body.simulate:
        if not isinstance(body.start, str) or body.parameterization is not None or body.direction != "x":
            raise validation.invalid(
                "body.start",
                "a simulated run starts from a gait spec string (pair:I,J, "
                "circle:A or serpenoid:A,WAVES) with the default parameterization, direction x",
            )
        validation.bounded(
            "body.iterations x body.cycles", body.iterations * body.cycles, settings.max_optimization_cycles
        )
        session_id, job_id = await run_in_threadpool(_queue_run, storage, tenant, config)
        runner.submit(job_id)
        response.status_code = 202
    else:
        session_id = await run_in_threadpool(_open_session, storage, tenant, config)
    response.headers["Location"] = f"/v1/optimizations/{session_id}"
    return _resource(*await run_in_threadpool(_session, storage, tenant, session_id))


@router.get(
    "",
    summary="List optimization sessions (paged)",
    response_model=OptimizationsPublic,
    response_model_exclude_unset=True,
    responses=RESPONSES,
)
def list_optimizations(
    request: Request, tenant: Tenant, storage: Store, settings: Config, limit: Limit = None, cursor: Cursor = None
) -> dict[str, Any]:
    return page(
        request,
        lambda after, n: storage.list_sessions(tenant, after, n),
        cursor,
        limit or settings.page_size,
        lambda s: _resource(s, storage.get_job(s["job_id"]) if s["job_id"] else None),
    )


@router.get(
    "/{session_id}",
    summary="The session: configuration, status and history ('Prefer: wait=N' waits for a simulated run)",
    response_model=OptimizationPublic,
    response_model_exclude_unset=True,
    responses=RESPONSES,
)
async def get_optimization(
    session_id: str, request: Request, tenant: Tenant, storage: Store, runner: Runner, settings: Config
) -> dict[str, Any]:
    session, job = await run_in_threadpool(_session, storage, tenant, session_id)
    wait = prefer_wait(request, settings)
    if job is not None and wait > 0 and job["status"] in ("queued", "running"):
        await runner.wait(job["id"], wait)
        session, job = await run_in_threadpool(_session, storage, tenant, session_id)
    return _resource(session, job)


@router.get(
    "/{session_id}/next",
    summary="The gait to command next: parameters and one sampled cycle",
    response_model=NextGaitPublic,
    response_model_exclude_unset=True,
    responses={409: problem_response_doc("a simulated run has no next gait"), **RESPONSES},
)
async def next_gait(
    session_id: str, tenant: Tenant, storage: Store, runner: Runner, samples: Samples = 100
) -> dict[str, Any]:
    session, job = await run_in_threadpool(_session, storage, tenant, session_id)
    if job is not None:
        raise Problem(409, "a simulated run has no next gait to command; see its history")
    return {
        "iteration": len(session["history"]),
        **_unwrap(await runner.call(tasks.optimizer_next, session["state"], samples)),
    }


@router.post(
    "/{session_id}/trials",
    summary="Report an executed trial (Parquet): fit, gradient, step, next gait",
    response_model=TrialPublic,
    response_model_exclude_unset=True,
    responses={
        409: problem_response_doc("the session moved on meanwhile, or it is a simulated run"),
        **RESPONSES,
    },
    openapi_extra=PARQUET_BODY,
)
async def post_trial(
    session_id: str,
    request: Request,
    tenant: Tenant,
    storage: Store,
    runner: Runner,
    settings: Config,
    samples: Samples = 100,
) -> dict[str, Any]:
    session, job = await run_in_threadpool(_session, storage, tenant, session_id)
    if job is not None:
        raise Problem(409, "a simulated run takes no trials")
    iteration = len(session["history"])
    dataset = await store_upload(request, tenant, f"{session_id} trial {iteration}", storage, runner, settings)
    outcome = await runner.call(
        tasks.optimizer_tell, session["state"], str(storage.dataset_path(dataset["id"])), samples
    )
    if "error" in outcome:  # the trial stays stored as a dataset; the session does not move
        raise from_worker(outcome["error"], dataset_id=dataset["id"])
    told = outcome["result"]
    entry = {"iteration": iteration, "dataset_id": dataset["id"], **told["report"]}
    if not await run_in_threadpool(storage.update_session, session_id, session["version"], told["state"], entry):
        raise Problem(
            409, "another trial was reported to this session meanwhile; GET next and retry", dataset_id=dataset["id"]
        )
    return {"iteration": iteration, "dataset_id": dataset["id"], "report": told["report"], "next": told["next"]}
