"""RFC 9457 problem details: one exception type and the handlers that turn every error into problem+json."""

from __future__ import annotations

import logging
import re
import uuid
from http import HTTPStatus
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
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

    def __init__(self, status: int, detail: str, title: str | None = None, type_: str = "about:blank",
                 headers: dict[str, str] | None = None, **extensions: Any) -> None:
        super().__init__(detail)
        self.status = status
        self.title = title or HTTPStatus(status).phrase
        self.detail = detail
        self.type = problem_type(self.title, status) if type_ == "about:blank" else type_
        self.headers = headers or {}
        self.extensions = extensions

    def body(self, instance: str | None = None) -> dict[str, Any]:
        """The problem object (RFC 9457 section 3)."""
        out: dict[str, Any] = {"type": self.type, "title": self.title, "status": self.status,
                               "detail": self.detail}
        if instance:
            out["instance"] = instance
        out.update(self.extensions)
        return out


def not_found(kind: str, ident: str) -> Problem:
    """The same answer for an id that does not exist and one that belongs to another tenant."""
    return Problem(404, f"no {kind} with id {ident!r}", title=f"Unknown {kind}")


def problem_response(problem: Problem, instance: str | None = None) -> JSONResponse:
    return JSONResponse(problem.body(instance), status_code=problem.status, headers=problem.headers,
                        media_type=PROBLEM_JSON)


def _location(loc: tuple | list) -> str:
    return ".".join(str(p) for p in loc)


def install_handlers(app: FastAPI) -> None:
    """Route every exception, including request validation and unknown routes, to problem+json."""

    @app.exception_handler(Problem)
    async def _problem(request: Request, exc: Problem) -> JSONResponse:
        return problem_response(exc, request.url.path)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [{"location": _location(e.get("loc", ())), "message": e.get("msg", ""), "type": e.get("type")}
                  for e in exc.errors()]
        detail = "; ".join(f"{e['location']}: {e['message']}" for e in errors) or "invalid request"
        return problem_response(Problem(422, detail, title="Invalid request", errors=errors), request.url.path)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
        if exc.status_code == 404 and detail == "Not Found":
            detail = f"no route {request.method} {request.url.path}"
        return problem_response(Problem(exc.status_code, detail, headers=dict(exc.headers or {})),
                                request.url.path)

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        error_id = uuid.uuid4().hex
        log.exception("unhandled error %s on %s %s", error_id, request.method, request.url.path)
        return problem_response(Problem(500, f"internal error ({type(exc).__name__}); see the server log, error id "
                                             f"{error_id}", error_id=error_id), request.url.path)
