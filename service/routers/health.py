"""Liveness and readiness."""

from __future__ import annotations

from fastapi import APIRouter

from ..deps import Runner, Store
from ..problems import Problem

router = APIRouter(tags=["health"])


@router.get("/healthz", summary="The process answers")
async def healthz() -> dict[str, str]:
    return {"status": "ok"}


@router.get("/readyz", summary="Storage and the job runner work",
            responses={503: {"description": "not ready", "content": {"application/problem+json": {}}}})
async def readyz(storage: Store, runner: Runner) -> dict[str, str]:
    try:
        storage.active_jobs()
    except Exception as exc:
        raise Problem(503, f"storage unavailable: {exc}") from None
    if not runner.ready:
        raise Problem(503, "job runner not running")
    return {"status": "ready"}
