"""/metrics: Prometheus' text format (service/metrics.py), for a scraper inside the deployment's
network (the TLS proxy does not pass it on)."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import PlainTextResponse

from service.deps import StoreDep
from service.metrics import render
from service.problems import store_unavailable

router = APIRouter(tags=["system"])


@router.get("/metrics", include_in_schema=False)
async def metrics(store: StoreDep) -> PlainTextResponse:
    try:
        text = await render(store.redis)
    except Exception as error:
        raise store_unavailable("the job store", error) from error
    return PlainTextResponse(text, media_type="text/plain; version=0.0.4; charset=utf-8")
