"""`client.forests.upload / get / image / delete`, and `ForestSolution`, the result of `solve_forest`."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from pydantic import PrivateAttr

from clients._wire.forests import upload_request
from schemas.forests import ForestInfo, ForestSolveOutput

if TYPE_CHECKING:
    from clients._async.client import AsyncClient


class AsyncForestSolution(ForestSolveOutput):
    """The output of a `forest.solve` job, with its job id and its picture one call away."""

    job_id: str
    _client: AsyncClient | None = PrivateAttr(default=None)

    async def save_plot(self, path: str | Path, name: str = "strategy.png") -> Path:
        """Write the job's `strategy.png` (trees, guard and lumberjack samples, best response) to `path`;
        `name="convergence.png"` writes DeepFP's exploitability and reward over games instead."""
        if self._client is None:
            raise RuntimeError("this solution is not attached to a client")
        picture = await self._client.jobs.artifact(self.job_id, name)
        target = Path(path)
        target.write_bytes(picture)
        return target


class AsyncForests:
    def __init__(self, client: AsyncClient) -> None:
        self._client = client

    async def upload(
        self,
        path: str | Path | None = None,
        *,
        trees: list[list[float]] | None = None,
        preset: str | None = None,
        density: str = "dark",
        trees_total: float | None = None,
        name: str | None = None,
    ) -> ForestInfo:
        """Upload a PNG/JPEG (`path`), a tree list (`trees=[[x, y], ...]`) or a preset ('F1'..'F5')."""
        request = upload_request(path, trees, preset, density, trees_total, name)
        response = await self._client.request("POST", "/v1/forests", **request)
        return ForestInfo.model_validate(response.json())

    async def get(self, forest_id: str) -> ForestInfo:
        response = await self._client.request("GET", f"/v1/forests/{forest_id}")
        return ForestInfo.model_validate(response.json())

    async def image(self, forest_id: str) -> bytes:
        response = await self._client.request("GET", f"/v1/forests/{forest_id}/image.png")
        return response.content

    async def delete(self, forest_id: str) -> None:
        """Delete one of your forests (each key keeps a limited number: this frees a place)."""
        await self._client.request("DELETE", f"/v1/forests/{forest_id}")
