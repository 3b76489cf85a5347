"""Idempotent POSTs: a request sent with an ``Idempotency-Key`` header runs at most once per tenant.

Follows the IETF draft "The Idempotency-Key HTTP Header Field" (draft-ietf-httpapi-idempotency-key-header).
The first POST with a key runs; its response (status, headers, body) is stored in SQLite beside the tenant,
the key and a fingerprint of the request (method, path, query, content type and the body's SHA-256, hashed
while the body streams through). A later POST with the same tenant and key
- with the same fingerprint gets the stored response again, with ``Idempotent-Replayed: true``, and nothing
  runs a second time (no second dataset, no second trial in a session);
- with a different fingerprint gets 422: the key was already used for another request;
- while the first is still running gets 409 with ``Retry-After``.
Responses that did not happen or whose outcome is unknown to the client are not kept, so the retry runs:
5xx, 429, a request whose body was not read to its end, a dropped connection. A key left in flight by a
server crash is free again at the next start (and any unfinished key after ``stale_after_s``). Keys and
their responses are kept for ``RETENTION_S``.
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from starlette.requests import Request

from .auth import LOCAL_TENANT
from .middleware import ASGIApp, Message, Scope
from .problems import Problem, problem_response

HEADER = "idempotency-key"
MAX_KEY_LENGTH = 255
RETENTION_S = 24 * 3600.0
SCHEMA = """
CREATE TABLE IF NOT EXISTS idempotency (
    tenant TEXT NOT NULL, key TEXT NOT NULL, created REAL NOT NULL, fingerprint TEXT,
    status INTEGER, headers TEXT, body BLOB, PRIMARY KEY (tenant, key));
CREATE INDEX IF NOT EXISTS idempotency_created ON idempotency (created);
"""
KEPT_HEADERS = {"content-type", "location", "retry-after", "etag"}


@dataclass(frozen=True)
class Stored:
    """A key's row: ``status`` is None while the first request runs."""

    created: float
    fingerprint: str | None
    status: int | None
    headers: list[list[str]]
    body: bytes


class IdempotencyStore:
    """The ``idempotency`` table in the service's SQLite database (its own connection, WAL)."""

    def __init__(self, db_path: Path) -> None:
        self._lock = threading.Lock()
        self._db = sqlite3.connect(db_path, check_same_thread=False, isolation_level=None, timeout=30)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.executescript(SCHEMA)
        # opened at server start, when no request is in flight: a key a crash left unfinished is free again
        self._db.execute("DELETE FROM idempotency WHERE status IS NULL")

    def claim(self, tenant: str, key: str, stale_after_s: float) -> Stored | None:
        """Take the key for a new request (None), or return the row that holds it. An unfinished row older
        than ``stale_after_s`` (its server died) and an expired row are taken over."""
        now = time.time()
        with self._lock:
            self._db.execute("DELETE FROM idempotency WHERE created < ?", (now - RETENTION_S,))
            inserted = self._db.execute(
                "INSERT OR IGNORE INTO idempotency (tenant, key, created) VALUES (?, ?, ?)", (tenant, key, now)
            ).rowcount
            if inserted:
                return None
            row = self._db.execute(
                "SELECT created, fingerprint, status, headers, body FROM idempotency WHERE tenant = ? AND key = ?",
                (tenant, key),
            ).fetchone()
            if row[2] is None and row[0] < now - stale_after_s:
                self._db.execute("UPDATE idempotency SET created = ? WHERE tenant = ? AND key = ?", (now, tenant, key))
                return None
        return Stored(row[0], row[1], row[2], json.loads(row[3] or "[]"), row[4] or b"")

    def complete(
        self, tenant: str, key: str, fingerprint: str, status: int, headers: list[list[str]], body: bytes
    ) -> None:
        with self._lock:
            self._db.execute(
                "UPDATE idempotency SET fingerprint = ?, status = ?, headers = ?, body = ? "
                "WHERE tenant = ? AND key = ?",
                (fingerprint, status, json.dumps(headers), body, tenant, key),
            )

    def release(self, tenant: str, key: str) -> None:
        """Forget an unfinished key, so a retry runs the request."""
        with self._lock:
            self._db.execute("DELETE FROM idempotency WHERE tenant = ? AND key = ? AND status IS NULL", (tenant, key))

    def close(self) -> None:
        with self._lock:
            self._db.close()


def _tenant(scope: Scope, headers: dict[str, str]) -> str | None:
    """The caller's tenant as the auth dependency sees it; None for a missing or unknown key (the app answers
    401 and nothing is stored)."""
    ring = scope["app"].state.keys
    if ring.open:
        return LOCAL_TENANT
    scheme, _, key = headers.get("authorization", "").partition(" ")
    return ring.tenant(key.strip()) if scheme.lower() == "bearer" and key.strip() else None


class Idempotency:
    """ASGI middleware applying ``Idempotency-Key`` to POST requests (see the module docstring)."""

    def __init__(self, app: ASGIApp, stale_after_s: float) -> None:
        self.app = app
        self.stale_after_s = stale_after_s

    async def __call__(self, scope: Scope, receive, send) -> None:
        if scope["type"] != "http" or scope["method"] != "POST":
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        key = headers.get(HEADER)
        if key is None:
            await self.app(scope, receive, send)
            return
        path = scope.get("path", "")
        if not key or len(key) > MAX_KEY_LENGTH or not key.isprintable() or not key.isascii():
            problem = Problem(
                400,
                f"header Idempotency-Key must be 1 to {MAX_KEY_LENGTH} printable ASCII characters",
                title="Bad Idempotency-Key",
            )
            await problem_response(problem, Request(scope))(scope, receive, send)
            return
        tenant = _tenant(scope, headers)
        if tenant is None:
            await self.app(scope, receive, send)
            return
        digest = hashlib.sha256()
        for part in (
            scope["method"],
            path,
            scope.get("query_string", b"").decode("latin-1"),
            headers.get("content-type", ""),
        ):
            digest.update(part.encode("latin-1", "replace") + b"\0")
        store: IdempotencyStore = scope["app"].state.idempotency
        held = store.claim(tenant, key, self.stale_after_s)
        if held is None:
            await self._first(scope, receive, send, store, tenant, key, digest)
        elif held.status is None:
            problem = Problem(
                409,
                "a request with this Idempotency-Key is still being processed; retry after it finishes",
                title="Request in progress",
                headers={"Retry-After": "1"},
            )
            await problem_response(problem, Request(scope))(scope, receive, send)
        else:
            while True:  # the fingerprint needs the whole body; it is hashed, not kept
                message = await receive()
                digest.update(message.get("body", b""))
                if message["type"] != "http.request" or not message.get("more_body", False):
                    break
            if digest.hexdigest() != held.fingerprint:
                problem = Problem(
                    422,
                    "this Idempotency-Key was already used for a different request (method, "
                    "path, query or body); send a new key",
                    title="Idempotency-Key reused",
                )
                await problem_response(problem, Request(scope))(scope, receive, send)
                return
            out = [(k.encode("latin-1"), v.encode("latin-1")) for k, v in held.headers]
            await send(
                {
                    "type": "http.response.start",
                    "status": held.status,
                    "headers": [
                        *out,
                        (b"content-length", str(len(held.body)).encode()),
                        (b"idempotent-replayed", b"true"),
                    ],
                }
            )
            await send({"type": "http.response.body", "body": held.body})

    async def _first(
        self, scope: Scope, receive, send, store: IdempotencyStore, tenant: str, key: str, digest: Any
    ) -> None:
        """Run the request, hashing the body as the app reads it and keeping the response it sends."""
        body_done = False
        status: int | None = None
        kept: list[list[str]] = []
        chunks: list[bytes] = []

        async def hashing_receive() -> Message:
            nonlocal body_done
            message = await receive()
            if message["type"] == "http.request":
                digest.update(message.get("body", b""))
                body_done = body_done or not message.get("more_body", False)
            return message

        async def keeping_send(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
                kept.extend(
                    [k.decode("latin-1"), v.decode("latin-1")]
                    for k, v in message.get("headers", [])
                    if k.decode("latin-1").lower() in KEPT_HEADERS
                )
            elif message["type"] == "http.response.body":
                chunks.append(message.get("body", b""))
            await send(message)

        finished = False
        try:
            await self.app(scope, hashing_receive, keeping_send)
            if status is not None and status < 500 and status != 429 and body_done:
                store.complete(tenant, key, digest.hexdigest(), status, kept, b"".join(chunks))
                finished = True
        finally:
            if not finished:
                store.release(tenant, key)


def document(app: Any) -> None:
    """List the ``Idempotency-Key`` header on every POST operation of the app's /openapi.json."""
    parameter = {
        "name": "Idempotency-Key",
        "in": "header",
        "required": False,
        "schema": {"type": "string", "minLength": 1, "maxLength": MAX_KEY_LENGTH},
        "description": "a unique string per logical request (e.g. a UUID), kept over its retries: the "
        "request runs once per API key; a repeat gets the stored response "
        "(Idempotent-Replayed: true), a repeat with another body 422, a repeat while the "
        "first runs 409 with Retry-After",
    }
    build = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = build()
            for operations in schema.get("paths", {}).values():
                if "post" in operations:
                    operations["post"].setdefault("parameters", []).append(parameter)
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi
