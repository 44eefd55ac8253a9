# Generated from clients/_async/trajectories.py by scripts/unasync.py: do not edit.
"""`client.models`: the models the service offers: trajectory predictors and forest policies, shipped
and your own trained ones."""

from __future__ import annotations

import builtins
from typing import TYPE_CHECKING

from schemas.trajectories import ModelInfo, ModelList

if TYPE_CHECKING:
    from clients._sync.client import Client


class Models:
    def __init__(self, client: Client) -> None:
        self._client = client

    def list(self) -> builtins.list[ModelInfo]:
        response = self._client.request("GET", "/v1/models")
        return ModelList.model_validate(response.json()).data

    def get(self, name: str) -> ModelInfo:
        response = self._client.request("GET", f"/v1/models/{name}")
        return ModelInfo.model_validate(response.json())

    def delete(self, name: str) -> None:
        """Delete one of your trained models (shipped ones cannot be)."""
        self._client.request("DELETE", f"/v1/models/{name}")
