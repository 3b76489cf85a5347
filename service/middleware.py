"""ASGI middleware: request wall-time limit, JSON body size limit, and the open-server loopback guard."""

from __future__ import annotations

import asyncio
import ipaddress
import json
from typing import Any, Awaitable, Callable

from .problems import PROBLEM_JSON, Problem, problem_type

Scope = dict[str, Any]
Message = dict[str, Any]
ASGIApp = Callable[[Scope, Callable[[], Awaitable[Message]], Callable[[Message], Awaitable[None]]], Awaitable[None]]

STREAMED_TYPES = ("application/vnd.apache.parquet", "application/octet-stream", "application/x-parquet")


def is_loopback(host: str | None) -> bool:
    if host in ("localhost",):
        return True
    try:
        return ipaddress.ip_address(host or "").is_loopback
    except ValueError:
        return False


async def _answer(send, status: int, title: str, detail: str, path: str) -> None:
    body = json.dumps({"type": problem_type(title, status), "title": title, "status": status, "detail": detail,
                       "instance": path}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", PROBLEM_JSON.encode()), (b"content-length", str(len(body)).encode()),
                            (b"connection", b"close")]})
    await send({"type": "http.response.body", "body": body})


class Guard:
    """Limits every HTTP request: wall time, JSON body bytes, and (open server) loopback-only peers."""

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
        if self.loopback_only and not is_loopback((scope.get("client") or ("",))[0]):
            await _answer(send, 403, "Forbidden", "this server has no API keys configured and answers only "
                                                   "loopback clients; set GAITLAB_API_KEYS", path)
            return
        headers = {k.decode().lower(): v.decode() for k, v in scope.get("headers", [])}
        ctype = headers.get("content-type", "").split(";")[0].strip().lower()
        limit = None if ctype in STREAMED_TYPES else self.max_json_bytes
        declared = headers.get("content-length", "")
        if limit is not None and declared.isdigit() and int(declared) > limit:
            await _answer(send, 413, "Content Too Large",
                          f"request body of {declared} bytes exceeds the limit of {limit} bytes", path)
            return
        started = False
        seen = 0

        async def counted_receive() -> Message:
            nonlocal seen
            message = await receive()
            if limit is not None and message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    raise Problem(413, f"request body exceeds the limit of {limit} bytes")
            return message

        async def tracked_send(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            async with asyncio.timeout(self.timeout_s):
                await self.app(scope, counted_receive, tracked_send)
        except TimeoutError:
            if started:
                raise
            await _answer(send, 504, "Request timed out", f"no answer within {self.timeout_s} s", path)
