"""The FastAPI application: `create_app()` builds it; `uvicorn service.app:app` serves it."""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

import redis.asyncio as aioredis
from fastapi import FastAPI

from core.config import Settings, get_settings
from core.logs import configure_logging
from service import __version__
from service.middleware import AccessLogMiddleware, BodySizeLimitMiddleware
from service.openapi import build_openapi, operation_id
from service.problems import install_handlers
from service.queue import TaskMessages
from service.routes import forests, jobs, models, predictions, system
from service.store import ForestStore, JobStore

log = logging.getLogger(__name__)


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if not settings.redis_url:
            raise RuntimeError(
                "INTERPLAY_REDIS_URL is not set: run `interplay serve` for the embedded default"
            )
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
        log.info("api started", extra={"version": __version__})
        try:
            yield
        finally:
            await client.aclose()
            await app.state.prediction_redis.aclose()

    app = FastAPI(
        title="Interplay",
        version=__version__,
        description="Game solving and trajectory prediction for interacting multi-agent systems. "
        "Every long computation is a job: POST /v1/jobs, then poll, wait or stream its events.",
        lifespan=lifespan,
        generate_unique_id_function=operation_id,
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

    app.add_middleware(AccessLogMiddleware)
    # Outermost, so an oversized body is refused before any other work.
    app.add_middleware(BodySizeLimitMiddleware, max_bytes=settings.max_body_bytes)
    return app


def _app_from_env() -> FastAPI:
    settings = get_settings()
    configure_logging("api", settings.log_format, settings.log_level)
    return create_app(settings)


app = _app_from_env()
