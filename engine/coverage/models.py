"""Learned reward models for areal surveillance, the thesis's nn and gnn baselines (§7.3, Table B.1).

One model per forest and per number of drones m learns r_D,1p from uniformly random placements
labelled by the exact framework reward, minimising the MSE with Adam (Appendix B.1.1: 100,000
iterations, learning rate 0.01, batch 64). Gradient ascent then climbs the model instead of the
framework. The placements are drawn and labelled once (`samples` of them) and the minibatches
are drawn from that set: the thesis does not say whether it drew fresh placements per batch, and
6.4 million exact labels are hours of CPU.

- `SurveillanceMLP` (nn): the m×3 action flattened, FC 128 → 512 → 128 → 1 with ReLU between.
- `SurveillanceGraphNet` (gnn): a graph network of GN blocks (Battaglia et al., 2018) on the
  complete directed graph of the drones (no self-edges), two rounds; Table B.1's widths fix the
  wiring: a node encoder 3 → 32; round 1 has no global yet, so its edge net sees (sender,
  receiver) = 64 → 16, its node net (node, summed incoming edges) = 48 → 32, its global net
  (summed nodes, summed edges) = 48 → 16; round 2 adds the global to each: edge 16 + 32 + 32 + 16
  = 96 → 16, node 32 + 16 + 16 = 64 → 32 and global 32 + 16 + 16 = 64 → 1, the reward.

Both predict reward / (the forest's total mass), so targets lie in [0, 1]; the last layer is
linear (Table B.1 marks every layer "fc, relu", but a ReLU output is zero, with zero gradient,
wherever it underestimates).

`RewardModelTrainer` labels and fits a chunk per `step()`, so the solvers that need a model train
it inside their own stepping, where `run()`'s time budget and cancellation reach it.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from torch import Tensor, nn

from engine.coverage.game import SurveillanceGame, sample_drones
from engine.solvers.deepfp_nets import mlp

RewardModelKind = Literal["nn", "gnn"]


class SurveillanceMLP(nn.Module):
    """nn: [B, m, 3] drones -> [B] reward / scale (Table B.1, areal surveillance)."""

    def __init__(self, drones: int) -> None:
        super().__init__()
        self.body = mlp([3 * drones, 128, 512, 128, 1], final_activation=False)

    def forward(self, drones: Tensor) -> Tensor:
        return self.body(drones.flatten(1))[:, 0]  # [B, m·3] -> [B]


def _dense(width_in: int, width_out: int) -> nn.Sequential:
    return mlp([width_in, width_out], final_activation=True)


class SurveillanceGraphNet(nn.Module):
    """gnn: [B, m, 3] drones -> [B] reward / scale, two GN blocks on the complete drone graph."""

    def __init__(self) -> None:
        super().__init__()
        self.node_encoder = _dense(3, 32)
        self.edge_1, self.node_1, self.global_1 = _dense(64, 16), _dense(48, 32), _dense(48, 16)
        self.edge_2, self.node_2 = _dense(96, 16), _dense(64, 32)
        self.global_2 = mlp([64, 1], final_activation=False)

    def forward(self, drones: Tensor) -> Tensor:
        batch, count, _ = drones.shape
        # edge (r, s) runs from sender s to receiver r; self-edges are masked out
        off_diagonal = (~torch.eye(count, dtype=torch.bool))[None, :, :, None]  # [1, m, m, 1]

        def endpoints(nodes: Tensor) -> Tensor:  # [B, m, F] -> [B, m(r), m(s), 2F] (sender, receiver)
            width = nodes.shape[-1]
            senders = nodes[:, None, :, :].expand(batch, count, count, width)
            receivers = nodes[:, :, None, :].expand(batch, count, count, width)
            return torch.cat([senders, receivers], dim=-1)

        nodes = self.node_encoder(drones)  # [B, m, 32]
        edges = self.edge_1(endpoints(nodes)) * off_diagonal  # [B, m, m, 16]
        nodes = self.node_1(torch.cat([nodes, edges.sum(2)], dim=-1))  # [B, m, 32]
        globals_ = self.global_1(torch.cat([nodes.sum(1), edges.sum((1, 2))], dim=-1))  # [B, 16]

        edge_globals = globals_[:, None, None, :].expand(batch, count, count, globals_.shape[-1])
        edges = self.edge_2(torch.cat([edges, endpoints(nodes), edge_globals], dim=-1)) * off_diagonal
        node_globals = globals_[:, None, :].expand(batch, count, globals_.shape[-1])
        nodes = self.node_2(torch.cat([nodes, edges.sum(2), node_globals], dim=-1))  # [B, m, 32]
        readout = torch.cat([nodes.sum(1), edges.sum((1, 2)), globals_], dim=-1)  # [B, 64]
        return self.global_2(readout)[:, 0]  # [B]


def reward_model(kind: RewardModelKind, drones: int) -> nn.Module:
    if kind == "nn":
        return SurveillanceMLP(drones)
    if kind == "gnn":
        return SurveillanceGraphNet()
    raise ValueError(f"unknown reward model {kind!r}")


class RewardModelTrainer:
    """Labels `samples` random placements with the framework reward, then fits `model` to them.

    Each `step()` labels `label_batch` placements or takes `steps_per_chunk` Adam steps; `done` once
    all are labelled and `iterations` steps are taken.
    """

    def __init__(
        self,
        game: SurveillanceGame,
        model: nn.Module,
        iterations: int,
        samples: int,
        batch: int,
        learning_rate: float,
        generator: torch.Generator,
        dtype: torch.dtype = torch.float32,
        label_batch: int = 256,
        steps_per_chunk: int = 250,
    ) -> None:
        if iterations < 0 or samples < 1 or batch < 1:
            raise ValueError("a reward model needs samples >= 1, batch >= 1 and iterations >= 0")
        self.game, self.model, self.iterations, self.batch = game, model, iterations, batch
        self.generator, self.dtype = generator, dtype
        self.label_batch, self.steps_per_chunk = label_batch, steps_per_chunk
        self.scale = max(game.forest.total, 1e-12)
        """targets are reward / scale (the forest's total mass, the most any placement can earn)"""
        self.inputs = sample_drones(samples, game.drones, generator).to(dtype)  # [N, m, 3]
        self.targets = torch.zeros(samples, dtype=dtype)  # [N]
        self.labelled, self.trained = 0, 0
        self.loss = math.nan
        """mean MSE (on reward / scale) over the latest chunk of training"""
        self.optimizer = torch.optim.Adam(model.parameters(), lr=learning_rate)

    @property
    def done(self) -> bool:
        return self.labelled == len(self.inputs) and self.trained >= self.iterations

    @property
    def total_steps(self) -> int:
        return math.ceil(len(self.inputs) / self.label_batch) + math.ceil(
            self.iterations / self.steps_per_chunk
        )

    def step(self) -> dict[str, float]:
        if self.labelled < len(self.inputs):
            end = min(self.labelled + self.label_batch, len(self.inputs))
            with torch.no_grad():
                rewards = self.game.coverage(self.inputs[self.labelled : end])  # [b]
            self.targets[self.labelled : end] = rewards / self.scale
            self.labelled = end
            return {"labelled": float(self.labelled), "model_iterations": 0.0}
        chunk = min(self.steps_per_chunk, self.iterations - self.trained)
        total = 0.0
        for _ in range(chunk):
            index = torch.randint(len(self.inputs), (self.batch,), generator=self.generator)  # [batch]
            loss = (self.model(self.inputs[index]) - self.targets[index]).square().mean()
            self.optimizer.zero_grad()
            loss.backward()
            self.optimizer.step()
            total += float(loss.detach())
        self.trained += chunk
        self.loss = total / max(chunk, 1)
        return {
            "labelled": float(self.labelled),
            "model_iterations": float(self.trained),
            "model_loss": self.loss,
        }


class LearnedReward:
    """A trained (or training) reward model as a differentiable reward: [B, m, 3] -> [B] trees."""

    exact = False
    """its values are predictions, not the framework reward"""

    def __init__(self, trainer: RewardModelTrainer) -> None:
        self.trainer = trainer

    def __call__(self, drones: Tensor) -> Tensor:
        return self.trainer.model(drones.to(self.trainer.dtype)) * self.trainer.scale
