"""Forest requests for both twins: an upload's httpx arguments and a `forest.solve` job's input."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from schemas.forests import ForestInfo

IMAGE_TYPES = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg"}


def upload_request(
    path: str | Path | None,
    trees: list[list[float]] | None,
    preset: str | None,
    density: str,
    trees_total: float | None,
    name: str | None,
) -> dict[str, Any]:
    """httpx arguments of `POST /v1/forests`: an image as multipart, a tree list or preset as JSON."""
    if sum(value is not None for value in (path, trees, preset)) != 1:
        raise ValueError("pass exactly one of path, trees=, preset=")
    if path is not None:
        file = Path(path)
        content_type = IMAGE_TYPES.get(file.suffix.lower(), "application/octet-stream")
        fields: dict[str, Any] = {"density": density}
        if trees_total is not None:
            fields["trees_total"] = str(trees_total)
        return {"data": fields, "files": {"file": (file.name, file.read_bytes(), content_type)}}
    body: dict[str, Any] = {"trees": trees} if trees is not None else {"preset": preset}
    if name is not None:
        body["name"] = name
    return {"json": body}


def solve_input(
    forest: str | ForestInfo,
    guards: int,
    lumberjacks: int,
    algorithm: str,
    deepfp: dict[str, Any] | None,
    params: dict[str, Any],
    double_oracle: dict[str, Any] | None = None,
    policy_gradient: dict[str, Any] | None = None,
    model: str | None = None,
    refine: dict[str, Any] | None = None,
    symmetries: int | None = None,
) -> dict[str, Any]:
    """A `forest.solve` job's input; `forest` an id or the uploaded forest itself."""
    request: dict[str, Any] = {
        "forest": forest.id if isinstance(forest, ForestInfo) else forest,
        "guards": guards,
        "lumberjacks": lumberjacks,
        "algorithm": algorithm,
        "params": params,
    }
    if deepfp is not None:
        request["deepfp"] = deepfp
    if double_oracle is not None:
        request["double_oracle"] = double_oracle
    if policy_gradient is not None:
        request["policy_gradient"] = policy_gradient
    if model is not None:
        request["model"] = model
    if refine is not None:
        request["refine"] = refine
    if symmetries is not None:
        request["symmetries"] = symmetries
    return request
