"""/v1/models: trained models (trajectory predictors, forest policies), shipped with the service or
registered by training jobs."""

from __future__ import annotations

import re
from typing import Annotated

import redis.asyncio as aioredis
from fastapi import APIRouter, Path, Response

from core import jobstore as js
from core import modelstore
from schemas.trajectories import MODEL_NAME_PATTERN, ModelInfo, ModelList
from service.deps import OwnerDep, StoreDep
from service.problems import ProblemError, problem_responses, store_unavailable

router = APIRouter(prefix="/v1/models", tags=["models"])
ModelNamePath = Annotated[str, Path(description="A model name (one that no model can have is 404).")]


async def registered_models(client: aioredis.Redis, owner: str) -> dict[str, ModelInfo]:
    """Shipped models, then the caller's trained ones (a trained model never shadows a shipped name)."""
    try:
        raw = await client.hgetall(modelstore.models_key(owner))
    except Exception as error:
        raise store_unavailable("the model registry", error) from error
    trained = {
        (name.decode() if isinstance(name, bytes) else name): modelstore.decode_info(record)
        for name, record in raw.items()
    }
    return {**trained, **modelstore.shipped_models()}


async def find_model(client: aioredis.Redis, name: str, owner: str) -> ModelInfo | None:
    """A model the caller may use, by name: a shipped one or its own; another key's is None, as a
    missing one (names are per owner, so another key's "mine" is simply not in this one's registry)."""
    shipped = modelstore.shipped_models().get(name)
    if shipped is not None:
        return shipped
    if re.fullmatch(MODEL_NAME_PATTERN, name) is None:
        return None
    try:
        record = await client.hget(modelstore.models_key(owner), name)
    except Exception as error:
        raise store_unavailable("the model registry", error) from error
    return modelstore.decode_info(record) if record else None


async def trained_count(client: aioredis.Redis, owner: str) -> int:
    try:
        return int(await client.hlen(modelstore.models_key(owner)))
    except Exception as error:
        raise store_unavailable("the model registry", error) from error


@router.get("", operation_id="models-list", response_model=ModelList, responses=problem_responses(401, 503))
async def list_models(store: StoreDep, owner: OwnerDep) -> ModelList:
    """The models you may use: shipped ones (`source: shipped`) and those your jobs trained
    (trajectory predictors and forest policies; `kind` tells them apart)."""
    models = await registered_models(store.redis, owner)
    return ModelList(data=sorted(models.values(), key=lambda info: (info.source != "shipped", info.name)))


@router.get(
    "/{name}",
    operation_id="models-get",
    response_model=ModelInfo,
    responses=problem_responses(401, 404, 422, 503),
)
async def get_model(name: ModelNamePath, store: StoreDep, owner: OwnerDep) -> ModelInfo:
    """One model: kind, training data, units or game, validation and test metrics."""
    info = await find_model(store.redis, name, owner)
    if info is None:
        raise ProblemError(404, f"no model {name!r}; GET /v1/models lists them", code="model_not_found")
    return info


@router.delete(
    "/{name}",
    operation_id="models-delete",
    status_code=204,
    responses=problem_responses(401, 404, 409, 422, 503),
)
async def delete_model(name: ModelNamePath, store: StoreDep, owner: OwnerDep) -> Response:
    """Delete one of your trained models (its checkpoint too); shipped models cannot be deleted."""
    if name in modelstore.shipped_models():
        raise ProblemError(
            409, f"{name!r} is shipped with the service; it cannot be deleted", code="model_shipped"
        )
    if re.fullmatch(MODEL_NAME_PATTERN, name) is None:
        raise ProblemError(404, f"no model {name!r}; GET /v1/models lists them", code="model_not_found")
    try:
        deleted = await store.redis.eval(
            modelstore.DELETE_SCRIPT,
            3,
            modelstore.models_key(owner),
            modelstore.checkpoint_key(owner, name),
            js.usage_key(owner),
            name,
        )
    except Exception as error:
        raise store_unavailable("the model registry", error) from error
    if not deleted:
        raise ProblemError(404, f"no model {name!r}; GET /v1/models lists them", code="model_not_found")
    return Response(status_code=204)
