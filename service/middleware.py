"""ASGI middleware: request ids, the request wall-time limit, the JSON body size limit, the open-server
loopback guard, and the one log line (with traceback) of an internal error."""

from __future__ import annotations

import asyncio
import ipaddress
import json
import logging
import re
import secrets
from collections.abc import Awaitable, Callable
from typing import Any

from .problems import PROBLEM_JSON, problem_type

Scope = dict[str, Any]
Message = dict[str, Any]
ASGIApp = Callable[[Scope, Callable[[], Awaitable[Message]], Callable[[Message], Awaitable[None]]], Awaitable[None]]

STREAMED_TYPES = ("application/vnd.apache.parquet", "application/octet-stream", "application/x-parquet")
REQUEST_ID = re.compile(r"^[A-Za-z0-9._-]{1,64}$")
log = logging.getLogger("gaitlab.service")


def is_loopback(host: str | None) -> bool:
    if host in ("localhost",):
        return True
    try:
        return ipaddress.ip_address(host or "").is_loopback
    except ValueError:
        return False


async def _answer(
    send, status: int, title: str, detail: str, path: str, request_id: str = "", logged: bool = False, **extensions: Any
) -> None:
    if not logged:
        log.log(
            logging.INFO if status < 500 else logging.WARNING,
            "request %s: %s -> %d %s: %s",
            request_id,
            path,
            status,
            title,
            detail,
        )
    body = json.dumps(
        {
            "type": problem_type(title, status),
            "title": title,
            "status": status,
            "detail": detail,
            "instance": path,
            **({"request_id": request_id} if request_id else {}),
            **extensions,
        }
    ).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", PROBLEM_JSON.encode()),
                (b"content-length", str(len(body)).encode()),
                (b"connection", b"close"),
                (b"x-request-id", request_id.encode()),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})


async def _read_limited(receive, limit: int) -> tuple[list[Message], bool]:
    """The request's body messages up to ``limit`` bytes; True when the body is longer."""
    messages, seen = [], 0
    while True:
        message = await receive()
        messages.append(message)
        if message["type"] != "http.request":
            return messages, False
        seen += len(message.get("body", b""))
        if seen > limit:
            return messages, True
        if not message.get("more_body", False):
            return messages, False


class Guard:
    """Every HTTP request gets an id (``X-Request-ID``: the client's if well-formed, else a new one, in the
    answer's header and in every problem body), a wall-time limit (504), a JSON body limit (413, also for a
    chunked body with no length: it is read up to the limit before the app sees it), and, on an open server,
    loopback-only peers (403). An exception no handler answered is logged here once, with its traceback and
    the request id, and answered 500 problem+json."""

    def __init__(self, app: ASGIApp, timeout_s: float, max_json_bytes: int, loopback_only: bool) -> None:
        self.app = app
        self.timeout_s = timeout_s
        self.max_json_bytes = max_json_bytes
        self.loopback_only = loopback_only

    async def __call__(self, scope: Scope, receive, send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        path = scope.get("path", "")
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        given = headers.get("x-request-id", "")
        rid = given if REQUEST_ID.match(given) else secrets.token_hex(8)
        scope.setdefault("state", {})["request_id"] = rid
        if self.loopback_only and not is_loopback((scope.get("client") or ("",))[0]):
            await _answer(
                send,
                403,
                "Forbidden",
                "this server has no API keys configured and answers only loopback clients; set GAITLAB_API_KEYS",
                path,
                rid,
            )
            return
        ctype = headers.get("content-type", "").split(";")[0].strip().lower()
        limit = None if ctype in STREAMED_TYPES else self.max_json_bytes
        declared = headers.get("content-length", "")
        if limit is not None and declared.isdigit() and int(declared) > limit:
            await _answer(
                send,
                413,
                "Content Too Large",
                f"request body of {declared} bytes exceeds the JSON limit of {limit} bytes (max_json_bytes)",
                path,
                rid,
                limits={"json_bytes": limit},
            )
            return
        if limit is not None and not declared.isdigit() and scope.get("method") not in ("GET", "HEAD"):
            buffered, over = await _read_limited(receive, limit)
            if over:
                await _answer(
                    send,
                    413,
                    "Content Too Large",
                    f"request body exceeds the JSON limit of {limit} bytes (max_json_bytes)",
                    path,
                    rid,
                    limits={"json_bytes": limit},
                )
                return
            upstream = receive

            async def replay() -> Message:
                return buffered.pop(0) if buffered else await upstream()

            receive = replay
        started = False

        async def tracked_send(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
                message = {**message, "headers": [*message.get("headers", []), (b"x-request-id", rid.encode())]}
            await send(message)

        try:
            async with asyncio.timeout(self.timeout_s):
                await self.app(scope, receive, tracked_send)
        except TimeoutError:
            if started:
                raise
            await _answer(
                send, 504, "Request timed out", f"no answer within {self.timeout_s} s; its work was stopped", path, rid
            )
        except Exception as exc:
            log.error(
                "request %s: %s %s -> 500: %s: %s",
                rid,
                scope.get("method"),
                path,
                type(exc).__name__,
                exc,
                exc_info=exc,
            )
            if not started:
                await _answer(
                    send,
                    500,
                    "Internal Server Error",
                    f"internal error ({type(exc).__name__}); quote request id {rid} to the operator",
                    path,
                    rid,
                    logged=True,
                )
