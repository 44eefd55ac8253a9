"""Forest helpers of the client: `client.forests.upload(...)` and `client.solve_forest(...)`."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from pydantic import PrivateAttr

from schemas.forests import ForestInfo, ForestSolveOutput

if TYPE_CHECKING:
    from clients.client import Client

IMAGE_TYPES = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg"}


class ForestSolution(ForestSolveOutput):
    """The output of a `forest.solve` job, with its job id and its picture one call away."""

    job_id: str
    _client: Client | None = PrivateAttr(default=None)

    def save_plot(self, path: str | Path, name: str = "strategy.png") -> Path:
        """Write the job's `strategy.png` (trees, guard and lumberjack samples, best response) to `path`;
        `name="convergence.png"` writes DeepFP's exploitability and reward over games instead."""
        if self._client is None:
            raise RuntimeError("this solution is not attached to a client")
        target = Path(path)
        target.write_bytes(self._client.jobs.artifact(self.job_id, name))
        return target


class Forests:
    def __init__(self, client: Client) -> None:
        self._client = client

    def upload(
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
        if sum(value is not None for value in (path, trees, preset)) != 1:
            raise ValueError("pass exactly one of path, trees=, preset=")
        if path is not None:
            file = Path(path)
            content_type = IMAGE_TYPES.get(file.suffix.lower(), "application/octet-stream")
            fields: dict[str, Any] = {"density": density}
            if trees_total is not None:
                fields["trees_total"] = str(trees_total)
            response = self._client.request(
                "POST",
                "/v1/forests",
                data=fields,
                files={"file": (file.name, file.read_bytes(), content_type)},
            )
        else:
            body: dict[str, Any] = {"trees": trees} if trees is not None else {"preset": preset}
            if name is not None:
                body["name"] = name
            response = self._client.request("POST", "/v1/forests", json=body)
        return ForestInfo.model_validate(response.json())

    def get(self, forest_id: str) -> ForestInfo:
        return ForestInfo.model_validate(self._client.request("GET", f"/v1/forests/{forest_id}").json())

    def image(self, forest_id: str) -> bytes:
        return self._client.request("GET", f"/v1/forests/{forest_id}/image.png").content
