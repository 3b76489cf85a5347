"""The FastAPI application factory: ``create_app(settings)``."""

from __future__ import annotations

import logging
from contextlib import asynccontextmanager

from fastapi import FastAPI

from . import auth
from .idempotency import Idempotency, IdempotencyStore, document
from .jobs import TIMEOUT_GRACE_S, JobRunner
from .middleware import Guard
from .problems import document as document_problems
from .problems import install_handlers
from .routers import analyses, datasets, health, optimizations, recordings, simulations
from .settings import Settings
from .storage import Storage

log = logging.getLogger("gaitlab.service")

DESCRIPTION = """Data-driven geometric gait analysis over HTTP (Bittner, Hatton & Revzen 2018).

Upload trajectory tables (Parquet), simulate the noisy N-link swimmer, analyse a recorded gait under a
hypothesized cost, and drive an ask/tell gait optimization. Send `Authorization: Bearer <key>`; each key is
a tenant and sees only its own resources. Errors are `application/problem+json` (RFC 9457). A POST sent
with an `Idempotency-Key` header runs once: a retry with the same key and body gets the stored response
(`Idempotent-Replayed: true`), the same key with another body 422, while the first still runs 409."""


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the app; storage, keys and the job runner start in the lifespan (one per server process)."""
    settings = settings or Settings()
    keys = auth.load_keys(settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        storage = Storage(settings.data_dir, min_free_bytes=settings.min_free_bytes)
        storage.register_tenants(keys.digests, auth.tenant_of)
        swept = storage.sweep()
        runner = JobRunner(storage, settings)
        recovered = await runner.start()
        app.state.storage, app.state.runner = storage, runner
        app.state.idempotency = IdempotencyStore(storage.db_path)
        log.info(
            "data dir %s; swept %s; jobs %s; %s",
            storage.root,
            swept,
            recovered,
            "open server (no API keys): loopback clients only" if keys.open else f"{len(keys.digests)} API key(s)",
        )
        try:
            yield
        finally:
            await runner.stop()
            app.state.idempotency.close()
            storage.close()

    app = FastAPI(
        title="gaitlab",
        version="1",
        description=DESCRIPTION,
        lifespan=lifespan,
        openapi_url="/openapi.json",
        docs_url="/docs",
        redoc_url=None,
    )
    app.state.settings, app.state.keys = settings, keys
    install_handlers(app)
    app.include_router(health.router)
    for module in (datasets, simulations, analyses, optimizations, recordings):
        app.include_router(module.router, prefix="/v1")
    app.add_middleware(Idempotency, stale_after_s=settings.request_timeout_s + TIMEOUT_GRACE_S)
    document(app)
    document_problems(app)
    app.add_middleware(
        Guard, timeout_s=settings.request_timeout_s, max_json_bytes=settings.max_json_bytes, loopback_only=keys.open
    )
    return app
