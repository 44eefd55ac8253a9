"""The shared rollout of every trajectory model (`TrajectoryModel`) and the layers they build from.

FQA and CVM predict the next position as an offset from the current one, p̂_{t+1} = p_t + ṽ_t + Δv_t
with ṽ_t = p_t - p_{t-1}, and differ only in how they compute Δv_t; the thesis's VLSTM baseline
predicts the whole offset. The rollout feeds ground truth for the first `teacher_steps` steps and the
model's own predictions after that, holding each agent's mask from the last observed step.
"""

from __future__ import annotations

import itertools
from dataclasses import asdict
from typing import Any

import torch
from torch import nn

from engine.trajectories.batch import SceneBatch


def _mlp(sizes: list[int], final_relu: bool = False) -> nn.Sequential:
    layers: list[nn.Module] = []
    for index, (inputs, outputs) in enumerate(itertools.pairwise(sizes)):
        layers.append(nn.Linear(inputs, outputs))
        if index < len(sizes) - 2 or final_relu:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def _linear(mlp: nn.Sequential, index: int) -> nn.Linear:
    """The `index`-th layer of an `_mlp`, which is a Linear (Sequential's indexing types it Module)."""
    layer = mlp[index]
    assert isinstance(layer, nn.Linear)
    return layer


def _unit(vectors: torch.Tensor) -> torch.Tensor:
    return vectors / vectors.norm(dim=-1, keepdim=True).clamp_min(1e-8)


def sender_weights(
    position: torch.Tensor, present: torch.Tensor, batch: SceneBatch, edge_distance: float | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """(weight [S, n_s, n_r], p_sr [S, n_s, n_r, 2]): 1 for an edge s -> r whose message counts (a
    present sender other than the receiver, within `edge_distance` if set: the thesis's dce), else
    0, and each pair's offset p_s - p_r. Every interaction model pools over exactly these edges."""
    scenes, slots = batch.scenes, batch.slots
    in_scene = position.view(scenes, slots, 2)
    p_sr = in_scene[:, :, None] - in_scene[:, None, :]  # [S, n, n, 2]
    senders = present.view(scenes, slots).to(position.dtype)  # [S, n]
    no_self = 1 - torch.eye(slots, dtype=position.dtype, device=position.device)
    weight = senders[:, :, None] * no_self  # [S, n, n]
    if edge_distance is not None:
        weight = weight * (p_sr.norm(dim=-1) <= edge_distance).to(position.dtype)
    return weight, p_sr


def masked_mean(values: torch.Tensor, weight: torch.Tensor, dim: int) -> torch.Tensor:
    """The mean of `values` [..., F] over `dim` where `weight` [...] is 1 (0 where none is)."""
    total = (values * weight[..., None]).sum(dim)
    return total / weight.sum(dim)[..., None].clamp_min(1)


class TrajectoryModel(nn.Module):
    """Base of every model: the inertial rollout; subclasses supply `initial_state` and `step`."""

    kind: str = ""
    config: Any

    @property
    def inertial(self) -> bool:
        """Whether `step` returns Δv on top of constant velocity (else the whole offset): the
        config's `inertia` where it has one (the thesis's offset baselines), else True."""
        return bool(getattr(self.config, "inertia", True))

    def initial_state(self, agents: int, like: torch.Tensor) -> Any:
        """Zero (h, c) for a model whose `cell` is an LSTMCell (FQA and the LSTM baselines), else None."""
        cell = getattr(self, "cell", None)
        if isinstance(cell, nn.LSTMCell):
            zeros = like.new_zeros(agents, cell.hidden_size)
            return zeros, zeros
        return None

    def step(
        self,
        state: Any,
        position: torch.Tensor,
        present: torch.Tensor,
        velocity: torch.Tensor,
        batch: SceneBatch,
        prepared: Any,
    ) -> tuple[Any, torch.Tensor]:
        """One step for every agent: ([A, 2] position, [A] present, [A, 2] velocity) -> (state, Δv).
        `prepared` is what `prepare(batch, teacher_steps)` computed once for the whole rollout."""
        raise NotImplementedError

    def prepare(self, batch: SceneBatch, teacher_steps: int) -> Any:
        """Per-rollout constants (e.g. rearranged weights), so steps do not recompute them."""
        return None

    def initial_held(self, positions: torch.Tensor, prepared: Any) -> torch.Tensor:
        """[A, 2] the position an agent reads before it is first seen (then its last one is held)."""
        return torch.zeros_like(positions[:, 0])

    def forward(self, batch: SceneBatch, teacher_steps: int, total_steps: int | None = None) -> torch.Tensor:
        """Next-step predictions [A, total_steps, 2]: row t predicts the position at step t + 1.

        Steps before `teacher_steps` read the ground truth in `batch`; later ones read the model's
        own predictions, with each agent's mask held at step `teacher_steps - 1`. With
        `config.rotations` = K > 1, the mean of the rollouts of the scene turned by 2πk/K about its
        centre, each turned back.
        """
        turns = int(getattr(self.config, "rotations", 1))
        if turns == 1:
            return self._rollout(batch, teacher_steps, total_steps)
        centre = self._scene_offset(batch, teacher_steps)  # [A, 1, 2]
        present = batch.mask[..., None].to(batch.positions.dtype)  # [A, W, 1]: absent steps stay zero
        angles = torch.arange(turns, dtype=batch.positions.dtype, device=batch.positions.device) * (
            2 * torch.pi / turns
        )
        cos, sin = torch.cos(angles), torch.sin(angles)
        rotations = torch.stack([torch.stack([cos, -sin], -1), torch.stack([sin, cos], -1)], -2)  # [K, 2, 2]
        turned = ((batch.positions - centre)[None] @ rotations.mT[:, None] + centre) * present  # [K, A, W, 2]
        # the K turned copies as K × S scenes of one rollout: edges stay within each copy
        copies = SceneBatch(
            turned.flatten(0, 1),
            batch.mask.repeat(turns, 1),
            batch.scenes * turns,
            batch.slots,
            batch.counts * turns,
        )
        predicted = self._rollout(copies, teacher_steps, total_steps).unflatten(
            0, (turns, -1)
        )  # [K, A, T, 2]
        return (((predicted - centre) @ rotations[:, None]) + centre).mean(0)

    def _rollout(self, batch: SceneBatch, teacher_steps: int, total_steps: int | None) -> torch.Tensor:
        positions, mask = batch.positions, batch.mask  # [A, W, 2], [A, W]
        total = batch.steps - 1 if total_steps is None else total_steps
        if not 1 <= teacher_steps <= batch.steps:
            raise ValueError(f"teacher_steps must be in [1, {batch.steps}], got {teacher_steps}")
        offset = self._scene_offset(batch, teacher_steps) if self.config.center else None
        if offset is not None:
            positions = positions - offset
        agents = batch.agents
        state = self.initial_state(agents, positions)
        prepared = self.prepare(batch.with_positions(positions), teacher_steps)
        held = self.initial_held(positions, prepared)  # [A, 2] last position seen (or predicted)
        velocity = torch.zeros_like(held)  # [A, 2]
        previous_present = torch.zeros_like(mask[:, 0])  # [A]
        held_mask = mask[:, teacher_steps - 1]
        prediction = held
        outputs = []
        for t in range(total):
            if t < teacher_steps:
                present = mask[:, t]
                position = torch.where(present[:, None], positions[:, t], held)
            else:
                present = held_mask
                position = torch.where(present[:, None], prediction, held)
            both = present & previous_present
            # velocity: updated when present at t-1 and t, reset to 0 when an agent appears, else held
            velocity = torch.where(
                both[:, None],
                position - held,
                torch.where(present[:, None], torch.zeros_like(held), velocity),
            )
            state, delta_v = self.step(state, position, present, velocity, batch, prepared)
            if self.inertial:
                prediction = position + velocity + delta_v * both[:, None]
            else:  # delta_v is the whole offset
                prediction = position + delta_v
            outputs.append(prediction)
            held = position
            previous_present = present
        predicted = torch.stack(outputs, dim=1)  # [A, total, 2]
        return predicted + offset if offset is not None else predicted

    @staticmethod
    def _scene_offset(batch: SceneBatch, teacher_steps: int) -> torch.Tensor:
        """[A, 1, 2]: the mean position of each agent's scene at its last observed step."""
        last = batch.mask[:, teacher_steps - 1].to(batch.positions.dtype).view(batch.scenes, batch.slots, 1)
        at_last = batch.positions[:, teacher_steps - 1].view(batch.scenes, batch.slots, 2) * last
        means = at_last.sum(1) / last.sum(1).clamp_min(1)  # [S, 2]
        return means.repeat_interleave(batch.slots, dim=0)[:, None]  # [A, 1, 2]

    def penalty(self) -> torch.Tensor | None:
        """A term the last training forward adds to the loss (NRI's KL), in the loss's units."""
        return None

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "config": asdict(self.config)}
