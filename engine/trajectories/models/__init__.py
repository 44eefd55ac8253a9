"""Trajectory models, one module each: Fuzzy Query Attention (`fqa`), the thesis's baselines (the vanilla
LSTM `vlstm`, Social LSTM `slstm`, NRI `nri`, Graph Networks `gn`, and GraphSAGE `gsage` and GAT `gat`
in FQA's predictor, `pooled`) and the constant-velocity model (`cvm`), on one shared rollout (`base`),
and `build_model` by kind.

These modules hold only the models and their configs; training, data and checkpoints live elsewhere.
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any

from engine.trajectories.models.base import TrajectoryModel
from engine.trajectories.models.cvm import ConstantVelocity, ConstantVelocityConfig
from engine.trajectories.models.fqa import FQA, FRAMES, MAX_ROTATIONS, FQAConfig
from engine.trajectories.models.gat import GAT, GATConfig
from engine.trajectories.models.gn import GN, GNConfig
from engine.trajectories.models.gsage import GSAGE
from engine.trajectories.models.nri import NRI, NRIConfig
from engine.trajectories.models.pooled import PooledConfig
from engine.trajectories.models.slstm import SLSTM, SLSTMConfig
from engine.trajectories.models.vlstm import VLSTM, VLSTMConfig

MODELS: dict[str, tuple[type[TrajectoryModel], type]] = {
    "fqa": (FQA, FQAConfig),
    "vlstm": (VLSTM, VLSTMConfig),
    "slstm": (SLSTM, SLSTMConfig),
    "nri": (NRI, NRIConfig),
    "gn": (GN, GNConfig),
    "gsage": (GSAGE, PooledConfig),
    "gat": (GAT, GATConfig),
    "cvm": (ConstantVelocity, ConstantVelocityConfig),
}
"""model kind -> (module, config dataclass)"""


def build_model(kind: str, config: dict[str, Any] | None = None) -> TrajectoryModel:
    """A fresh model of `kind` from a config dict (unknown keys are an error, not ignored)."""
    if kind not in MODELS:
        raise ValueError(f"unknown model {kind!r}; one of {sorted(MODELS)}")
    module, config_type = MODELS[kind]
    names = {field.name for field in fields(config_type)}
    unknown = set(config or {}) - names
    if unknown:
        raise ValueError(f"unknown {kind} options {sorted(unknown)}; known: {sorted(names)}")
    return module(config_type(**(config or {})))


__all__ = [
    "FQA",
    "FRAMES",
    "GAT",
    "GN",
    "GSAGE",
    "MAX_ROTATIONS",
    "MODELS",
    "NRI",
    "SLSTM",
    "VLSTM",
    "ConstantVelocity",
    "ConstantVelocityConfig",
    "FQAConfig",
    "GATConfig",
    "GNConfig",
    "NRIConfig",
    "PooledConfig",
    "SLSTMConfig",
    "TrajectoryModel",
    "VLSTMConfig",
    "build_model",
]
