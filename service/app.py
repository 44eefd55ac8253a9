"""The FastAPI application: `create_app()` builds it; `uvicorn service.app:app` serves it."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

import redis.asyncio as aioredis
from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles
from redis.exceptions import RedisError

from core.config import Settings, get_settings
from core.exposure import open_refusal
from core.logs import configure_logging
from service import __version__
from service.metrics import MetricsMiddleware
from service.middleware import (
    AccessGuardMiddleware,
    AccessLogMiddleware,
    BodySizeLimitMiddleware,
    BrowserGuards,
    FairShareMiddleware,
    SecurityHeadersMiddleware,
    SubmitGateMiddleware,
)
from service.openapi import build_openapi, operation_id
from service.problems import install_handlers
from service.queue import TaskMessages
from service.routes import docs, forests, jobs, metrics, models, page, predictions, system
from service.store import ForestStore, JobStore, SubmitLimits
from service.submit import SubmitParser

log = logging.getLogger(__name__)


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if not settings.redis_url:
            raise RuntimeError(
                "INTERPLAY_REDIS_URL is not set: run `interplay serve` for the embedded default"
            )
        refusal = open_refusal(settings)  # INTERPLAY_HOST: where this process was told it listens
        if refusal is not None:
            raise RuntimeError(refusal)
        client = aioredis.Redis.from_url(
            settings.redis_url,
            socket_timeout=settings.redis_timeout_s,
            socket_connect_timeout=settings.redis_timeout_s,
            max_connections=256,
        )
        # Predictions block on a reply list for up to `prediction_timeout_s`: their own pool, with a
        # socket timeout beyond that wait (the store's short timeout would cut every BLPOP off).
        app.state.prediction_redis = aioredis.Redis.from_url(
            settings.redis_url,
            socket_timeout=settings.prediction_timeout_s + 5,
            socket_connect_timeout=settings.redis_timeout_s,
            max_connections=256,
        )
        app.state.store = JobStore(client)
        app.state.forests = ForestStore(client)
        app.state.messages = TaskMessages(settings, settings.redis_url)
        app.state.submit_parser = SubmitParser(settings.debug_jobs)
        sweeper = asyncio.create_task(_sweep_forever(app.state.store, settings))
        log.info("api started", extra={"version": __version__})
        try:
            yield
        finally:
            sweeper.cancel()
            app.state.submit_parser.close()
            await client.aclose()
            await app.state.prediction_redis.aclose()

    app = FastAPI(
        title="Interplay",
        version=__version__,
        description="Game solving and trajectory prediction for interacting multi-agent systems. "
        "Every long computation is a job: POST /v1/jobs, then poll, wait or stream its events.",
        lifespan=lifespan,
        generate_unique_id_function=operation_id,
        docs_url=None,  # routes/docs.py: the same pages with pinned, integrity-checked scripts
        redoc_url=None,
    )
    app.state.settings = settings

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            app.openapi_schema = build_openapi(app, settings)
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]  # FastAPI's documented way to finish the document
    install_handlers(app)
    app.include_router(jobs.router)
    app.include_router(forests.router)
    app.include_router(models.router)
    app.include_router(predictions.router)
    app.include_router(system.router)
    app.include_router(metrics.router)
    app.include_router(page.router)
    app.include_router(docs.router)
    app.mount("/static", StaticFiles(directory=page.STATIC_DIR), name="static")

    # Innermost first: the fair share and the submit gate need the owner the guard decides.
    app.add_middleware(
        FairShareMiddleware,
        per_owner=settings.max_requests_in_flight,
        waits_per_owner=settings.max_waits_in_flight,
    )
    app.add_middleware(SubmitGateMiddleware, limits=SubmitLimits.from_settings(settings), settings=settings)
    guards = BrowserGuards.from_settings(settings)
    app.add_middleware(AccessGuardMiddleware, keys=settings.api_key_owners, guards=guards)
    app.add_middleware(AccessLogMiddleware)
    # Outermost, so an oversized body is refused before any other work.
    app.add_middleware(BodySizeLimitMiddleware, max_bytes=settings.max_body_bytes)
    # Around everything, so the refusals of the middleware above carry the headers too.
    app.add_middleware(SecurityHeadersMiddleware)
    # Outside all of it, so every refusal (401, 413, 429) is counted and timed as the client saw it.
    app.add_middleware(MetricsMiddleware, routes=app.router.routes)
    return app


async def _sweep_forever(store: JobStore, settings: Settings) -> None:
    """Delete finished jobs past their retention, now and then (every API process does; the sweep
    is one atomic script, so several of them never delete twice)."""
    interval_s = min(60.0, max(0.5, settings.retention_s / 4))
    while True:
        try:
            while await store.sweep() > 0:  # a backlog: keep going in bounded steps
                await asyncio.sleep(0)
        except RedisError as error:
            log.warning("retention sweep failed: %s", error)
        await asyncio.sleep(interval_s)


def _app_from_env() -> FastAPI:
    settings = get_settings()
    configure_logging("api", settings.log_format, settings.log_level)
    return create_app(settings)


app = _app_from_env()
