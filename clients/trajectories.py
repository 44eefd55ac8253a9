"""Trajectory helpers of the client: `client.predict(...)`, `client.train(...)`, `client.models`.

`Models` / `AsyncModels` are generated twins (clients/_async/trajectories.py ->
clients/_sync/trajectories.py); the scene and JSON bodies both send are clients/_wire/trajectories.py.
"""

from clients._async.trajectories import AsyncModels
from clients._sync.trajectories import Models
from clients._wire.trajectories import (
    Prediction,
    SceneLike,
    TrainedModel,
    json_request,
    scene_body,
    train_input,
)

__all__ = [
    "AsyncModels",
    "Models",
    "Prediction",
    "SceneLike",
    "TrainedModel",
    "json_request",
    "scene_body",
    "train_input",
]
