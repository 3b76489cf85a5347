"""The request guard in-process: wall-time limit (504 problem+json) and the loopback test."""

from __future__ import annotations

import asyncio

import httpx
import pytest

from service.middleware import Guard, is_loopback


async def slow_app(scope, receive, send):
    await asyncio.sleep(5)
    await send({"type": "http.response.start", "status": 200, "headers": []})
    await send({"type": "http.response.body", "body": b"late"})


@pytest.mark.anyio
async def test_request_over_the_time_limit_is_504_problem():
    guard = Guard(slow_app, timeout_s=0.2, max_json_bytes=1000, loopback_only=False)
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=guard), base_url="http://x") as c:
        r = await c.get("/v1/slow")
    assert r.status_code == 504 and r.headers["content-type"] == "application/problem+json"
    assert r.json()["instance"] == "/v1/slow" and "0.2 s" in r.json()["detail"]


@pytest.mark.anyio
async def test_declared_json_body_over_the_limit_is_413_before_the_app_runs():
    guard = Guard(slow_app, timeout_s=10, max_json_bytes=1000, loopback_only=False)
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=guard), base_url="http://x") as c:
        r = await c.post(
            "/v1/analyses", content=b"{" + b" " * 2000 + b"}", headers={"Content-Type": "application/json"}
        )
    assert r.status_code == 413 and "1000 bytes" in r.json()["detail"]


def test_loopback_hosts():
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.5") and not is_loopback("example.org")
