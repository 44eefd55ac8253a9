"""Social LSTM: Alahi, Goel, Ramanathan, Robicquet, Fei-Fei, Savarese, "Social LSTM: Human Trajectory
Prediction in Crowded Spaces", CVPR 2016, with the dissertation's sizes (§4.3.1.2: embedding 20,
hidden 40, a 4 × 4 grid over a neighbourhood 0.5 wide).

Each agent's LSTM reads its embedded position and the social tensor of its neighbours' previous
hidden states summed per grid cell. It predicts the offset to the next position (the shared rollout
and loss of every model here) where the paper fits a bivariate Gaussian.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from engine.trajectories.batch import SceneBatch
from engine.trajectories.models.base import TrajectoryModel, sender_weights


@dataclass
class SLSTMConfig:
    embedding: int = 20
    """size of the position embedding and of the social tensor's embedding"""
    hidden: int = 40
    grid: int = 4
    """cells per side of the social grid"""
    neighbourhood: float = 0.5
    """the grid's side (model units), centred on the receiver"""
    center: bool = False
    """as FQAConfig.center"""
    inertia: bool = False
    """False: the offset to the next position (the thesis's baseline); True: Δv in FQA's rollout"""


class SLSTM(TrajectoryModel):
    """h_r = LSTM([ReLU(W_e p_r), ReLU(W_a H_r)], h_r) with H_r[cell] = Σ_s 1[p_s - p_r in cell] h_s."""

    kind = "slstm"

    def __init__(self, config: SLSTMConfig | None = None) -> None:
        super().__init__()
        self.config = c = config or SLSTMConfig()
        self.embed = nn.Sequential(nn.Linear(2, c.embedding), nn.ReLU())
        self.social = nn.Sequential(nn.Linear(c.grid * c.grid * c.hidden, c.embedding), nn.ReLU())
        self.cell = nn.LSTMCell(2 * c.embedding, c.hidden)
        self.out = nn.Linear(c.hidden, 2)

    def social_tensor(
        self, hidden: torch.Tensor, position: torch.Tensor, present: torch.Tensor, batch: SceneBatch
    ) -> torch.Tensor:
        """[A, grid² × hidden]: each receiver's neighbours' hidden states summed per grid cell."""
        c = self.config
        scenes, slots = batch.scenes, batch.slots
        weight, p_sr = sender_weights(position, present, batch)  # [S, n, n], [S, n, n, 2]
        cell_size = c.neighbourhood / c.grid
        cells = torch.floor((p_sr + c.neighbourhood / 2) / cell_size)  # [S, n, n, 2]
        inside = ((cells >= 0) & (cells < c.grid)).all(dim=-1)  # [S, n, n]
        index = (cells[..., 0] * c.grid + cells[..., 1]).clamp(0, c.grid * c.grid - 1).long()
        occupancy = nn.functional.one_hot(index, c.grid * c.grid).to(hidden.dtype)  # [S, n_s, n_r, G²]
        occupancy = occupancy * (weight * inside.to(hidden.dtype))[..., None]
        senders = hidden.view(scenes, slots, -1)  # [S, n_s, H]
        pooled = torch.einsum("bsrg,bsh->brgh", occupancy, senders)  # [S, n_r, G², H]
        return pooled.reshape(batch.agents, -1)

    def step(
        self,
        state: Any,
        position: torch.Tensor,
        present: torch.Tensor,
        velocity: torch.Tensor,
        batch: SceneBatch,
        prepared: Any,
    ) -> tuple[Any, torch.Tensor]:
        hidden, cell = state
        if batch.slots > 1:
            social = self.social_tensor(hidden, position, present, batch)
        else:
            social = hidden.new_zeros(batch.agents, self.config.grid**2 * self.config.hidden)
        inputs = torch.cat([self.embed(position), self.social(social)], dim=-1)  # [A, 40]
        hidden, cell = self.cell(inputs, (hidden, cell))
        return (hidden, cell), self.out(hidden)
