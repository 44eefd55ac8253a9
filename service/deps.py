"""Request dependencies as `Annotated` aliases: the store, the task messages, the caller's identity."""

from __future__ import annotations

from typing import Annotated

import redis.asyncio as aioredis
from fastapi import Depends, Header, Request

from core.config import Settings
from service.problems import ProblemError
from service.queue import TaskMessages
from service.store import ForestStore, JobStore


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_store(request: Request) -> JobStore:
    return request.app.state.store


async def get_forests(request: Request) -> ForestStore:
    return request.app.state.forests


async def get_messages(request: Request) -> TaskMessages:
    return request.app.state.messages


async def get_prediction_redis(request: Request) -> aioredis.Redis:
    return request.app.state.prediction_redis


async def get_owner(request: Request) -> str:
    """The caller's owner id, as `AccessGuardMiddleware` decided it before the body was read."""
    owner = request.scope.get("state", {}).get("owner")
    if owner is None:  # a public path (health) asked for an owner: only a valid key gives one
        raise ProblemError(
            401,
            "a valid API key is required: send 'Authorization: Bearer <key>'",
            code="invalid_api_key",
            headers={"WWW-Authenticate": "Bearer"},
        )
    return str(owner)


async def require_json(content_type: Annotated[str | None, Header(include_in_schema=False)] = None) -> None:
    if content_type is None:
        return
    media = content_type.split(";", 1)[0].strip().lower()
    if media != "application/json" and not media.endswith("+json"):
        raise ProblemError(415, f"send the body as application/json, not {media or 'nothing'}")


SettingsDep = Annotated[Settings, Depends(get_settings)]
StoreDep = Annotated[JobStore, Depends(get_store)]
ForestStoreDep = Annotated[ForestStore, Depends(get_forests)]
MessagesDep = Annotated[TaskMessages, Depends(get_messages)]
OwnerDep = Annotated[str, Depends(get_owner)]
PredictionRedisDep = Annotated[aioredis.Redis, Depends(get_prediction_redis)]
JsonBody = Depends(require_json)
