"""Shared request dependencies and helpers for the routers."""

from __future__ import annotations

import re
from typing import Annotated, Any

from fastapi import Depends, Query, Request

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
Limit = Annotated[int | None, Query(ge=1, le=1000, description="page size")]
Cursor = Annotated[int, Query(ge=0, le=2**62, description="opaque cursor from the previous page's 'next'")]

_WAIT = re.compile(r"(?:^|[,;\s])wait\s*=\s*(\d+(?:\.\d+)?)", re.IGNORECASE)


def prefer_wait(request: Request, settings: Settings) -> float:
    """Seconds asked for by ``Prefer: wait=N`` (RFC 7240), capped at ``max_wait_s``; 0 when absent."""
    found = _WAIT.search(request.headers.get("prefer", ""))
    return min(float(found.group(1)), settings.max_wait_s) if found else 0.0


def page(items: list[dict[str, Any]], next_seq: int | None, request: Request) -> dict[str, Any]:
    nxt = None
    if next_seq is not None:
        nxt = str(request.url.include_query_params(cursor=next_seq))
    return {"items": items, "next": nxt, "cursor": next_seq}


def job_problem(error: dict[str, Any], location: str) -> Problem:
    """The problem answer for a job that failed while the client waited (input errors keep their 4xx)."""
    extras = {k: v for k, v in error.items() if k not in ("status", "title", "detail")}
    return Problem(int(error.get("status", 500)), error.get("detail", "job failed"),
                   title=error.get("title"), headers={"Location": location}, **extras)
