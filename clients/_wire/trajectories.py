"""Trajectory requests and results for both twins: scene bodies, JSON bodies, training inputs, models."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import pydantic_core

from schemas.trajectories import PredictionResponse, TrajectoryTrainOutput

SceneLike = Mapping[str, Any] | Sequence[Any]
"""{"agents": [{"id", "positions"}]}, {agent_id: positions}, or a [N, S, 2] array (NaN = unseen)"""


def _point(value: Any) -> list[float] | None:
    if value is None:
        return None
    x, y = float(value[0]), float(value[1])
    return None if math.isnan(x) or math.isnan(y) else [x, y]


def scene_body(scene: SceneLike) -> dict[str, Any]:
    """Any of the accepted scene shapes -> the wire's {"agents": [...]}."""
    if isinstance(scene, Mapping) and "agents" in scene:
        return {"agents": list(scene["agents"])}
    if isinstance(scene, Mapping):
        items = list(scene.items())
    else:
        items = [
            (str(index), path)
            for index, path in enumerate(scene.tolist() if hasattr(scene, "tolist") else scene)
        ]
    return {"agents": [{"id": str(key), "positions": [_point(p) for p in path]} for key, path in items]}


def json_request(body: Any) -> dict[str, Any]:
    """httpx arguments sending `body` as JSON written by pydantic-core (Rust): several times faster
    than the stdlib's for a 1000-scene batch, and it keeps NaN as NaN (the server refuses it)."""
    return {
        "content": pydantic_core.to_json(body, fallback=_plain),
        "headers": {"content-type": "application/json"},
    }


def _plain(value: Any) -> Any:
    """numpy scalars and arrays inside a scene as plain numbers and lists."""
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


class Prediction(PredictionResponse):
    """A prediction, with `positions` as {agent id: [[x, y], ...]} (single-scene requests)."""

    @property
    def positions(self) -> dict[str, list[tuple[float, float]]]:
        return {agent.id: agent.predicted for agent in self.agents or []}


def train_input(dataset: str, model: str, name: str | None, **options: Any) -> dict[str, Any]:
    """`trajectory.train` input: known top-level fields pass through, the rest are training settings."""
    top = {"fold", "data", "model_options", "init_model", "seed", "synthetic_scenes", "training"}
    body: dict[str, Any] = {"dataset": dataset, "model": model}
    if name is not None:
        body["name"] = name
    training = dict(options.pop("training", {}) or {})
    for key, value in options.items():
        if key in top:
            body[key] = value
        else:
            training[key] = value
    if training:
        body["training"] = training
    return body


class TrainedModel(TrajectoryTrainOutput):
    """The output of a `trajectory.train` job, with its job id; its `name` is usable in `predict`."""

    job_id: str
