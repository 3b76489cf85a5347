"""Shared request dependencies for the routers."""

from __future__ import annotations

import re
from typing import Annotated, Any

from fastapi import Depends, Request

from .auth import require_tenant
from .jobs import JobRunner
from .problems import Problem
from .settings import Settings
from .storage import Storage

Tenant = Annotated[str, Depends(require_tenant)]


def get_storage(request: Request) -> Storage:
    return request.app.state.storage


def get_runner(request: Request) -> JobRunner:
    return request.app.state.runner


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


Store = Annotated[Storage, Depends(get_storage)]
Runner = Annotated[JobRunner, Depends(get_runner)]
Config = Annotated[Settings, Depends(get_settings)]

_WAIT = re.compile(r"(?:^|[,;\s])wait\s*=\s*(\d+(?:\.\d+)?)", re.IGNORECASE)


def prefer_wait(request: Request, settings: Settings) -> float:
    """Seconds asked for by ``Prefer: wait=N`` (RFC 7240), capped at ``max_wait_s`` and at 90 % of the request
    time limit (a wait answers with the job's state, never with the request's 504); 0 when absent."""
    found = _WAIT.search(request.headers.get("prefer", ""))
    cap = min(settings.max_wait_s, 0.9 * settings.request_timeout_s)
    return min(float(found.group(1)), cap) if found else 0.0


def job_problem(error: dict[str, Any], location: str) -> Problem:
    """The problem answer for a job that failed while the client waited (input errors keep their 4xx)."""
    extras = {k: v for k, v in error.items() if k not in ("status", "title", "detail", "trace")}
    return Problem(
        int(error.get("status", 500)),
        error.get("detail", "job failed"),
        title=error.get("title"),
        headers={"Location": location},
        **extras,
    )
