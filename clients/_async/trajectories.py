"""`client.models`: the models the service offers: trajectory predictors and forest policies, shipped
and your own trained ones."""

from __future__ import annotations

import builtins
from typing import TYPE_CHECKING

from schemas.trajectories import ModelInfo, ModelList

if TYPE_CHECKING:
    from clients._async.client import AsyncClient


class AsyncModels:
    def __init__(self, client: AsyncClient) -> None:
        self._client = client

    async def list(self) -> builtins.list[ModelInfo]:
        response = await self._client.request("GET", "/v1/models")
        return ModelList.model_validate(response.json()).data

    async def get(self, name: str) -> ModelInfo:
        response = await self._client.request("GET", f"/v1/models/{name}")
        return ModelInfo.model_validate(response.json())

    async def delete(self, name: str) -> None:
        """Delete one of your trained models (shipped ones cannot be)."""
        await self._client.request("DELETE", f"/v1/models/{name}")
