"""The vanilla LSTM baseline (dissertation §4.3.1.1): agents independent, no interaction."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from engine.trajectories.batch import SceneBatch
from engine.trajectories.models.base import TrajectoryModel


@dataclass
class VLSTMConfig:
    """The vanilla LSTM baseline: FC 32 + ReLU -> LSTM 64 -> FC 2, agents independent."""

    embedding: int = 32
    hidden: int = 64
    center: bool = False
    """as FQAConfig.center"""
    inertia: bool = False
    """False: the thesis's baseline, as in the reference code — [p_t, mask] in, the offset out,
    p̂_{t+1} = p_t + FC(...) (§4.3.1.1). True: our variant inside the inertial rollout of FQA,
    p̂_{t+1} = p_t + ṽ_t + Δv_t from p_t alone (a much stronger baseline on pedestrians)"""


class VLSTM(TrajectoryModel):
    """Vanilla LSTM: each agent alone, FC 32 + ReLU -> LSTM 64 -> FC 2.

    As the reference code (`VanillaLSTM.py`, `cfg_vlstm.py`: input [p, mask] of size 4, `rel_out`):
    an absent agent's position reads 0 with its mask 0, and the output is the offset to the next
    position. With `inertia` it reads p_t only and outputs Δv inside the inertial rollout.
    """

    kind = "vlstm"

    def __init__(self, config: VLSTMConfig | None = None) -> None:
        super().__init__()
        self.config = config or VLSTMConfig()
        inputs = 2 if self.config.inertia else 4
        self.embed = nn.Sequential(nn.Linear(inputs, self.config.embedding), nn.ReLU())
        self.cell = nn.LSTMCell(self.config.embedding, self.config.hidden)
        self.out = nn.Linear(self.config.hidden, 2)

    def step(
        self,
        state: Any,
        position: torch.Tensor,
        present: torch.Tensor,
        velocity: torch.Tensor,
        batch: SceneBatch,
        prepared: Any,
    ) -> tuple[Any, torch.Tensor]:
        if self.config.inertia:
            inputs = position
        else:
            seen = present[:, None].to(position.dtype)  # [A, 1]
            inputs = torch.cat([position * seen, seen, seen], dim=-1)  # [A, 4]: as the reference's
        hidden, cell = self.cell(self.embed(inputs), state)  # [A, 64]
        return (hidden, cell), self.out(hidden)
