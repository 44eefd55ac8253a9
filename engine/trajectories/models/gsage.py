"""GraphSAGE as FQA's interaction sub-module: Hamilton, Ying, Leskovec, "Inductive Representation
Learning on Large Graphs", NeurIPS 2017, with the max-pool aggregator (dissertation §4.3.1.5)."""

from __future__ import annotations

import torch

from engine.trajectories.models.pooled import PooledConfig, PooledInteraction


class GSAGE(PooledInteraction):
    """a_r = feature-wise max over r's senders s of the embedding FC(ReLU(FC(h̃_s))), ReLU'd."""

    kind = "gsage"

    def __init__(self, config: PooledConfig | None = None) -> None:
        super().__init__(config)

    def pool(self, embedded: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
        # [S, n_s, 1, E] × [S, n_s, n_r, 1]: embeddings are >= 0, so a zeroed sender never wins the max
        return (embedded[:, :, None] * weight[..., None]).amax(dim=1)  # [S, n_r, E]
