"""Graph attention as FQA's interaction sub-module: Veličković, Cucurull, Casanova, Romero, Liò,
Bengio, "Graph Attention Networks", ICLR 2018, as the dissertation adapts it (§4.3.1.5): GraphSAGE's
sender embedding weighed by 8 attention heads (as many as FQA's decisions), each head max-pooled,
then the heads averaged."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional

from engine.trajectories.models.pooled import PooledConfig, PooledInteraction


@dataclass
class GATConfig(PooledConfig):
    heads: int = 8
    """attention heads (8, to match FQA's decisions)"""


class GAT(PooledInteraction):
    """α^k_sr = softmax over r's senders s of LeakyReLU(a_kᵀ [e_s, e_r]) (slope 0.2, as the paper),
    a_r = mean over heads k of the feature-wise max over s of α^k_sr e_s, with e the embedding."""

    kind = "gat"
    config: GATConfig

    def __init__(self, config: GATConfig | None = None) -> None:
        config = config or GATConfig()
        super().__init__(config)
        self.score_sender = nn.Linear(config.attention, config.heads, bias=False)  # a_k's sender half
        self.score_receiver = nn.Linear(config.attention, config.heads, bias=False)  # and receiver half

    def pool(self, embedded: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
        scores = functional.leaky_relu(
            self.score_sender(embedded)[:, :, None] + self.score_receiver(embedded)[:, None, :], 0.2
        )  # [S, n_s, n_r, K]
        edges = weight[..., None] > 0
        # finite, not -inf: a receiver with no sender gets a uniform column (zeroed by `edges`), not NaN
        scores = scores.masked_fill(~edges, -1e9)
        coefficients = torch.softmax(scores, dim=1) * edges  # [S, n_s, n_r, K]
        weighted = coefficients[..., None] * embedded[:, :, None, None, :]  # [S, n_s, n_r, K, E]
        return weighted.amax(dim=1).mean(dim=-2)  # [S, n_r, E]
