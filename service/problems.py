"""RFC 9457 problem details: one exception type and the handlers that turn every error into problem+json."""

from __future__ import annotations

import errno
import logging
import re
import sqlite3
from http import HTTPStatus
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field
from starlette.exceptions import HTTPException as StarletteHTTPException

PROBLEM_JSON = "application/problem+json"
log = logging.getLogger("gaitlab.service")


def problem_type(title: str, status: int) -> str:
    """``about:blank`` when the title is the status phrase (RFC 9457 sec. 4.2.1), else a ``tag:`` URI naming it."""
    if title == HTTPStatus(status).phrase:
        return "about:blank"
    return "tag:gaitlab,2026:problem:" + re.sub(r"[^a-z0-9]+", "-", title.lower()).strip("-")


class Problem(Exception):
    """An error answered as ``application/problem+json``; ``extensions`` become extra members."""

    def __init__(
        self,
        status: int,
        detail: str,
        title: str | None = None,
        type_: str = "about:blank",
        headers: dict[str, str] | None = None,
        **extensions: Any,
    ) -> None:
        super().__init__(detail)
        self.status = status
        self.title = title or HTTPStatus(status).phrase
        self.detail = detail
        self.type = problem_type(self.title, status) if type_ == "about:blank" else type_
        self.headers = headers or {}
        self.extensions = extensions

    def body(self, instance: str | None = None) -> dict[str, Any]:
        """The problem object (RFC 9457 section 3)."""
        out: dict[str, Any] = {"type": self.type, "title": self.title, "status": self.status, "detail": self.detail}
        if instance:
            out["instance"] = instance
        out.update(self.extensions)
        return out


class FieldError(BaseModel):
    """One rule a request broke: where (``body.cost``, ``query.cursor``) and why."""

    location: str
    message: str
    type: str | None = None


class ProblemDetails(BaseModel):
    """RFC 9457 problem details (``application/problem+json``), every 4xx and 5xx answer; a problem's own
    members (``errors``, ``columns``, ``limits``, ``dataset_id``, ...) beside the standard ones."""

    model_config = ConfigDict(extra="allow")
    type: str = Field(description="about:blank, or a tag: URI naming the problem")
    title: str
    status: int
    detail: str = Field(description="what is wrong, naming the field, column or limit")
    instance: str | None = Field(None, description="the request's path")
    request_id: str | None = Field(None, description="the X-Request-ID of the request, as logged")
    errors: list[FieldError] | None = Field(None, description="invalid request: each rule broken")


def problem_response_doc(description: str) -> dict[str, Any]:
    """One problem+json answer for a route's ``responses=``, its schema ProblemDetails."""
    return {"description": description, "model": ProblemDetails}


RESPONSES: dict[int | str, dict[str, Any]] = {
    code: problem_response_doc(text)
    for code, text in (
        (401, "missing or unknown API key"),
        (404, "unknown resource"),
        (413, "body or table too large"),
        (415, "not sent as Parquet"),
        (422, "invalid input, naming the field or column"),
        (500, "an internal error, logged with the request id"),
        (503, "a worker process died or is busy: retry after Retry-After seconds"),
        (504, "no answer within the request time limit; the request's work was stopped"),
        (507, "the server's disk is full: nothing was stored"),
    )
}
"""The problem+json answers every /v1 endpoint may give, for the OpenAPI description."""


def document(app: FastAPI) -> None:
    """Publish every 4xx and 5xx answer of the app's /openapi.json as ``application/problem+json`` (FastAPI
    files a ``responses=`` model under application/json)."""
    build = app.openapi

    def openapi() -> dict[str, Any]:
        schema = build()
        for operations in schema.get("paths", {}).values():
            for operation in operations.values():
                for code, answer in operation.get("responses", {}).items():
                    content = answer.get("content", {})
                    if code[0] in "45" and "application/json" in content:
                        content[PROBLEM_JSON] = content.pop("application/json")
        return schema

    app.openapi = openapi  # type: ignore[method-assign]


def is_disk_full(exc: BaseException) -> bool:
    """An OSError for a full disk or quota, or SQLite's 'database or disk is full'."""
    if isinstance(exc, OSError):
        return exc.errno in (errno.ENOSPC, errno.EDQUOT)
    if isinstance(exc, sqlite3.OperationalError):
        return getattr(exc, "sqlite_errorcode", None) == sqlite3.SQLITE_FULL or "disk is full" in str(exc)
    return False


def disk_full() -> Problem:
    return Problem(
        507,
        "the server's disk is full; nothing was stored: retry later",
        title="Insufficient Storage",
        headers={"Retry-After": "60"},
    )


def worker_died(detail: str = "the worker process serving this request died (killed or out of memory)") -> Problem:
    return Problem(503, detail + "; a new one was started: retry", title="Worker died", headers={"Retry-After": "1"})


def from_worker(error: dict[str, Any], **extensions: Any) -> Problem:
    """The problem for a worker's error dict (see service.tasks); an internal error's traceback is logged once
    here and never sent."""
    if "trace" in error:
        log.error("worker error: %s\n%s", error["detail"], error["trace"])
    extras = {k: v for k, v in error.items() if k not in ("status", "title", "detail", "trace")}
    headers = {"Retry-After": "60"} if int(error["status"]) == 507 else None
    return Problem(
        int(error["status"]), error["detail"], title=error.get("title"), headers=headers, **{**extras, **extensions}
    )


def not_found(kind: str, ident: str) -> Problem:
    """The same answer for an id that does not exist and one that belongs to another tenant."""
    return Problem(404, f"no {kind} with id {ident!r}", title=f"Unknown {kind}")


def request_id(request: Request) -> str | None:
    """The id the Guard middleware gave this request (echoed in X-Request-ID and in every problem)."""
    return request.scope.get("state", {}).get("request_id")


def problem_response(problem: Problem, request: Request) -> JSONResponse:
    """The answer, logged as one line with the request id (4xx at INFO, 5xx at WARNING)."""
    body = problem.body(request.url.path)
    rid = request_id(request)
    if rid:
        body["request_id"] = rid
    level = logging.INFO if problem.status < 500 or problem.status == 503 else logging.WARNING  # 503: transient
    log.log(
        level,
        "request %s: %s %s -> %d %s: %s",
        rid,
        request.method,
        request.url.path,
        problem.status,
        problem.title,
        problem.detail,
    )
    return JSONResponse(body, status_code=problem.status, headers=problem.headers, media_type=PROBLEM_JSON)


def _location(loc: tuple | list) -> str:
    return ".".join(str(p) for p in loc)


def install_handlers(app: FastAPI) -> None:
    """Route problems, request validation, unknown routes and a full disk to problem+json (any other exception
    is an internal error, answered and logged once by the Guard middleware)."""

    @app.exception_handler(Problem)
    async def _problem(request: Request, exc: Problem) -> JSONResponse:
        return problem_response(exc, request)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [
            {"location": _location(e.get("loc", ())), "message": e.get("msg", ""), "type": e.get("type")}
            for e in exc.errors()
        ]
        detail = "; ".join(f"{e['location']}: {e['message']}" for e in errors) or "invalid request"
        return problem_response(Problem(422, detail, title="Invalid request", errors=errors), request)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
        if exc.status_code == 404 and detail == "Not Found":
            detail = f"no route {request.method} {request.url.path}"
        return problem_response(Problem(exc.status_code, detail, headers=dict(exc.headers or {})), request)

    @app.exception_handler(sqlite3.OperationalError)
    @app.exception_handler(OSError)
    async def _storage(request: Request, exc: Exception) -> JSONResponse:
        if not is_disk_full(exc):
            raise exc  # an internal error: the Guard middleware logs it once with its traceback
        return problem_response(disk_full(), request)
