"""FQA's predictor with another interaction sub-module (dissertation §4.3.1.5): the shell GraphSAGE
(`gsage`) and GAT (`gat`) share, so they differ from FQA only in how a receiver pools its senders.

Per step, as FQA (SPEC §4): h̃ = LSTMCell(p_t, h_{t-1}) (32), a_r = pool over the senders' h̃_s (32),
h_r = h̃_r + FC2(ReLU(FC1([p_r, h̃_r, a_r]))) (48 then 32), Δv_r = FC4(ReLU(FC3(h_r))) (16 then 2), in
FQA's inertial rollout. Edges: every ordered pair, or those within `edge_distance` (the dce variants).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from engine.trajectories.batch import SceneBatch
from engine.trajectories.models.base import TrajectoryModel, _mlp, sender_weights


@dataclass
class PooledConfig:
    """The shared shell's sizes (§4.3.1.5: LSTM hidden 32, a_r of 32, FC1-FC4 48, 32, 16, 2)."""

    hidden: int = 32
    """LSTMCell hidden size, shared by all agents"""
    attention: int = 32
    """size of the pooled vector a_r, and of the sender embeddings it pools"""
    edge_distance: float | None = None
    """the dce variant: only edges between agents closer than this (model units; 0.5 in the thesis)"""
    center: bool = False
    """as FQAConfig.center"""


class PooledInteraction(TrajectoryModel):
    """FQA's predictor around `pool`, which subclasses define: ([A, H] h̃, [S, n_s, n_r] edge
    weights) -> [S, n, attention] pooled over each receiver's senders (zero where it has none)."""

    def __init__(self, config: PooledConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or PooledConfig()
        self.cell = nn.LSTMCell(2, config.hidden)
        # two FC + ReLU layers on each sender's h̃ (§4.3.1.5): non-negative, so a max over no sender is 0
        self.embed = _mlp([config.hidden, config.attention, config.attention], final_relu=True)
        self.update = _mlp([2 + config.hidden + config.attention, 48, config.hidden])
        self.delta_v = _mlp([config.hidden, 16, 2])

    def pool(self, embedded: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
        """[S, n, E] sender embeddings, [S, n_s, n_r] weights -> [S, n_r, E]."""
        raise NotImplementedError

    def step(
        self,
        state: Any,
        position: torch.Tensor,
        present: torch.Tensor,
        velocity: torch.Tensor,
        batch: SceneBatch,
        prepared: Any,
    ) -> tuple[Any, torch.Tensor]:
        config = self.config
        hidden_tilde, cell = self.cell(position, state)  # [A, H]
        if batch.slots > 1:
            weight, _ = sender_weights(position, present, batch, config.edge_distance)  # [S, n, n]
            embedded = self.embed(hidden_tilde).view(batch.scenes, batch.slots, -1)  # [S, n, E]
            receivers = present.view(batch.scenes, batch.slots, 1).to(position.dtype)
            attention = (self.pool(embedded, weight) * receivers).reshape(batch.agents, -1)  # [A, E]
        else:  # lone agents: nobody to pool over
            attention = hidden_tilde.new_zeros(batch.agents, config.attention)
        hidden = hidden_tilde + self.update(torch.cat([position, hidden_tilde, attention], dim=-1))
        return (hidden, cell), self.delta_v(hidden)
