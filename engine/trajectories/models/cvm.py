"""The constant-velocity model (CVM): p̂_{t+1} = p_t + ṽ_t, no parameters (SPEC §4's trivial baseline)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from engine.trajectories.batch import SceneBatch
from engine.trajectories.models.base import TrajectoryModel


@dataclass
class ConstantVelocityConfig:
    """The constant-velocity (inertia) model: no parameters."""

    center: bool = False


class ConstantVelocity(TrajectoryModel):
    """Inertia: p̂_{t+1} = p_t + (p_t - p_{t-1}); velocity reset when an agent appears."""

    kind = "cvm"

    def __init__(self, config: ConstantVelocityConfig | None = None) -> None:
        super().__init__()
        self.config = config or ConstantVelocityConfig()

    def step(
        self,
        state: Any,
        position: torch.Tensor,
        present: torch.Tensor,
        velocity: torch.Tensor,
        batch: SceneBatch,
        prepared: Any,
    ) -> tuple[Any, torch.Tensor]:
        return state, torch.zeros_like(position)
