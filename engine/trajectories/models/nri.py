"""Neural Relational Inference: Kipf, Fetaya, Wang, Welling, Zemel, "Neural Relational Inference for
Interacting Systems", ICML 2018 (github.com/ethanfetaya/NRI), with the dissertation's settings
(§4.3.1.3): positions in (2), 3 edge types, the MLP encoder of width 32, the GRU decoder of 32, no
dropout, output variance 5e-5.

The encoder reads each agent's last `encoder_steps` observed positions (with their masks: agents
enter and leave here) and infers a distribution over edge types for every ordered pair; training
samples the edges by Gumbel-softmax (soft, temperature 0.5) and adds the KL to a uniform prior,
scaled to the MSE's units (NRI's loss is the Gaussian NLL + KL; divided by T / variance it is the
MSE + KL × variance / T). Evaluation uses each pair's most likely type, so predictions are
deterministic. The decoder is NRI's RNN decoder on FQA's rollout, predicting the offset.

As in NRI, the encoder sees the steps the teacher-forced rows predict (there, the whole trajectory
it reconstructs): the thesis's all-steps RMSE, which counts the observed steps' one-step
predictions, is optimistic for this model; the future-only RMSE and ADE/FDE are not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn
from torch.nn import functional

from engine.trajectories.batch import SceneBatch
from engine.trajectories.models.base import TrajectoryModel, _mlp, masked_mean, sender_weights


@dataclass
class NRIConfig:
    hidden: int = 32
    """the encoder MLPs' width and the decoder GRU's state"""
    edge_types: int = 3
    encoder_steps: int = 8
    """observed steps the encoder reads (the last ones before the rollout feeds predictions)"""
    temperature: float = 0.5
    """Gumbel-softmax temperature (NRI's default)"""
    variance: float = 5e-5
    """the output distribution's variance: how much the KL weighs against the MSE"""
    center: bool = False
    """as FQAConfig.center"""

    def __post_init__(self) -> None:
        if self.edge_types < 1 or self.encoder_steps < 1 or not self.temperature > 0 or not self.variance > 0:
            raise ValueError("edge_types and encoder_steps must be >= 1, temperature and variance > 0")


class NRI(TrajectoryModel):
    """Encoder: node MLP -> edge MLP on [h_s, h_r] -> node MLP on the mean of incoming edges -> edge
    MLP on [h_s, h_r, first edge] -> logits over edge types [S, n, n, K]. Decoder per step: messages
    Σ_k z_sr,k tanh MLP_k([h_s, h_r]) averaged over senders, NRI's GRU update, MLP to the offset."""

    kind = "nri"

    def __init__(self, config: NRIConfig | None = None) -> None:
        super().__init__()
        self.config = c = config or NRIConfig()
        width = c.hidden
        self.node_in = _mlp([3 * c.encoder_steps, width, width], final_relu=True)  # [p, mask] per step
        self.edge_first = _mlp([2 * width, width, width], final_relu=True)
        self.node_second = _mlp([width, width, width], final_relu=True)
        self.edge_second = _mlp([3 * width, width, width], final_relu=True)
        self.edge_logits = nn.Linear(width, c.edge_types)
        self.message_first = nn.ModuleList(nn.Linear(2 * width, width) for _ in range(c.edge_types))
        self.message_second = nn.ModuleList(nn.Linear(width, width) for _ in range(c.edge_types))
        self.hidden_r, self.hidden_i, self.hidden_h = (nn.Linear(width, width, bias=False) for _ in range(3))
        self.input_r, self.input_i, self.input_n = (nn.Linear(2, width) for _ in range(3))
        self.out = _mlp([width, width, width, 2])
        self._penalty: torch.Tensor | None = None

    @property
    def inertial(self) -> bool:
        return False

    def penalty(self) -> torch.Tensor | None:
        return self._penalty

    def initial_state(self, agents: int, like: torch.Tensor) -> torch.Tensor:
        return like.new_zeros(agents, self.config.hidden)

    def edge_distribution(self, batch: SceneBatch, teacher_steps: int) -> tuple[torch.Tensor, torch.Tensor]:
        """([S, n, n, K] the encoder's logits over edge types of every ordered pair, [S, n, n] the
        pairs of two agents it saw)."""
        c = self.config
        scenes, slots = batch.scenes, batch.slots
        first = max(0, teacher_steps - c.encoder_steps)
        seen = batch.mask[:, first:teacher_steps].to(batch.positions.dtype)  # [A, E']
        window = torch.cat([batch.positions[:, first:teacher_steps] * seen[..., None], seen[..., None]], -1)
        window = functional.pad(window, (0, 0, c.encoder_steps - window.shape[1], 0))  # [A, E, 3], early 0
        nodes = self.node_in(window.flatten(1)).view(scenes, slots, -1)  # [S, n, W]
        pairs = torch.cat(
            [nodes[:, :, None].expand(-1, -1, slots, -1), nodes[:, None].expand(-1, slots, -1, -1)], dim=-1
        )
        edges = self.edge_first(pairs)  # [S, n_s, n_r, W]
        observed = batch.mask[:, :teacher_steps].any(dim=1)  # [A] agents the encoder saw
        weight, _ = sender_weights(batch.positions[:, 0], observed, batch)
        nodes = self.node_second(masked_mean(edges, weight, dim=1))  # [S, n_r, W]
        pairs = torch.cat(
            [nodes[:, :, None].expand(-1, -1, slots, -1), nodes[:, None].expand(-1, slots, -1, -1), edges],
            dim=-1,
        )
        receivers = observed.view(scenes, 1, slots).to(weight.dtype)
        return self.edge_logits(self.edge_second(pairs)), weight * receivers  # [S, n, n, K], [S, n, n]

    def prepare(self, batch: SceneBatch, teacher_steps: int) -> dict[str, torch.Tensor]:
        c = self.config
        logits, seen_pairs = self.edge_distribution(batch, teacher_steps)
        if self.training:
            uniform = torch.rand_like(logits).clamp(1e-10, 1 - 1e-10)
            edges = torch.softmax((logits - torch.log(-torch.log(uniform))) / c.temperature, dim=-1)
            # NRI's kl_categorical_uniform: Σ p log(p K) over the edges, per agent
            probabilities = torch.softmax(logits, dim=-1)
            kl = (probabilities * (torch.log(probabilities + 1e-16) + math.log(c.edge_types))).sum(-1)
            agents = batch.mask[:, :teacher_steps].any(dim=1).sum().clamp_min(1)
            self._penalty = (kl * seen_pairs).sum() / agents * c.variance / max(batch.steps - 1, 1)
        else:
            edges = functional.one_hot(logits.argmax(dim=-1), c.edge_types).to(logits.dtype)
            self._penalty = None
        return {"edges": edges}  # [S, n, n, K]

    def step(
        self,
        state: Any,
        position: torch.Tensor,
        present: torch.Tensor,
        velocity: torch.Tensor,
        batch: SceneBatch,
        prepared: Any,
    ) -> tuple[Any, torch.Tensor]:
        hidden = state  # [A, W]
        scenes, slots = batch.scenes, batch.slots
        if slots > 1:
            weight, _ = sender_weights(position, present, batch)  # [S, n, n]
            in_scene = hidden.view(scenes, slots, -1)
            pairs = torch.cat(
                [in_scene[:, :, None].expand(-1, -1, slots, -1), in_scene[:, None].expand(-1, slots, -1, -1)],
                dim=-1,
            )  # [S, n, n, 2W]
            edges = prepared["edges"]
            messages = torch.zeros_like(pairs[..., : hidden.shape[-1]])  # [S, n, n, W]
            for k, (first, second) in enumerate(zip(self.message_first, self.message_second, strict=True)):
                messages = messages + torch.tanh(second(torch.tanh(first(pairs)))) * edges[..., k : k + 1]
            incoming = masked_mean(messages, weight, dim=1).reshape(batch.agents, -1)  # [A, W]
        else:
            incoming = torch.zeros_like(hidden)
        # NRI's RNNDecoder: the aggregated messages play the GRU's hidden input
        reset = torch.sigmoid(self.input_r(position) + self.hidden_r(incoming))
        update = torch.sigmoid(self.input_i(position) + self.hidden_i(incoming))
        candidate = torch.tanh(self.input_n(position) + reset * self.hidden_h(incoming))
        hidden = (1 - update) * candidate + update * hidden
        return hidden, self.out(hidden)
