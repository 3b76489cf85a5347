"""Liveness and readiness."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from starlette.concurrency import run_in_threadpool

from ..deps import Runner, Store
from ..problems import Problem, problem_response_doc
from ..responses import HealthPublic, ReadinessPublic

router = APIRouter(tags=["health"])


@router.get("/healthz", summary="The process answers", response_model=HealthPublic)
async def healthz() -> dict[str, str]:
    return {"status": "ok"}


@router.get(
    "/readyz",
    summary="Ready as soon as a job can be queued and run: storage answers and the job runner "
    "is up (its workers may still be starting: 'workers': 'starting')",
    response_model=ReadinessPublic,
    responses={503: problem_response_doc("not ready: 'waiting_for' says for what")},
)
async def readyz(storage: Store, runner: Runner) -> dict[str, Any]:
    waiting_for = []
    try:
        await run_in_threadpool(storage.active_jobs)
    except Exception as exc:
        waiting_for.append(f"storage unavailable: {exc}")
    waiting_for += runner.waiting_for()
    if waiting_for:
        raise Problem(
            503, "not ready: " + "; ".join(waiting_for), waiting_for=waiting_for, headers={"Retry-After": "1"}
        )
    return {"status": "ready", "workers": "starting" if runner.warming else "started"}
