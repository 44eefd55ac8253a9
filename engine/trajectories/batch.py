"""Scenes with different agent counts batched together: padded to the batch's largest scene, masked.

Every model sees a `SceneBatch`: `S` scenes of up to `n` agents as `[S * n, W, 2]` positions with a
presence mask; padding agents are never present, so they send no messages, count in no loss or
metric and their predictions are dropped. The interaction models view the agents as `[S, n, ...]`
and compute all ordered pairs by broadcasting (no gathers or scatters, whose backward passes
dominated an edge-list version). Batches are cut into cache-sized `chunks` of similar agent counts,
so little is padded; an optimizer step accumulates the gradients of its batch's chunks exactly.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from engine.trajectories.data import Scene


@dataclass
class SceneBatch:
    positions: torch.Tensor
    """[S * n, W, 2] every agent slot of every scene, zeros where absent or padding"""
    mask: torch.Tensor
    """[S * n, W] bool, agent present at that step (padding: never)"""
    scenes: int
    """S"""
    slots: int
    """n: agent slots per scene (the largest scene's agent count)"""
    counts: list[int]
    """real agents of each scene (they occupy the first slots)"""

    @property
    def agents(self) -> int:
        return int(self.positions.shape[0])

    @property
    def steps(self) -> int:
        return int(self.positions.shape[1])

    @property
    def scene_index(self) -> torch.Tensor:
        """[S * n] long, the scene of each slot"""
        return torch.arange(self.scenes, device=self.positions.device).repeat_interleave(self.slots)

    def with_positions(self, positions: torch.Tensor) -> SceneBatch:
        return SceneBatch(positions, self.mask, self.scenes, self.slots, self.counts)

    def to(self, device: torch.device) -> SceneBatch:
        """The batch on `device` (itself when it is there already)."""
        if self.positions.device == device:
            return self
        return SceneBatch(
            self.positions.to(device), self.mask.to(device), self.scenes, self.slots, self.counts
        )


def collate(scenes: Sequence[Scene]) -> SceneBatch:
    """Scenes of one window length -> one batch padded to the largest agent count."""
    if not scenes:
        raise ValueError("no scenes to batch")
    steps = {scene.steps for scene in scenes}
    if len(steps) != 1:
        raise ValueError(f"scenes of one batch must have the same number of steps, got {sorted(steps)}")
    window = steps.pop()
    counts = [scene.agents for scene in scenes]
    slots = max(counts)
    positions = np.zeros((len(scenes), slots, window, 2), dtype=np.float32)
    mask = np.zeros((len(scenes), slots, window), dtype=bool)
    for index, scene in enumerate(scenes):
        positions[index, : scene.agents] = scene.positions
        mask[index, : scene.agents] = scene.mask
    return SceneBatch(
        torch.from_numpy(positions.reshape(-1, window, 2)),
        torch.from_numpy(mask.reshape(-1, window)),
        len(scenes),
        slots,
        counts,
    )


PAIR_BUDGET = 8192
"""agent pairs (slots²) per forward chunk: pair tensors of this size stay in cache (faster per pair
than whole 32-scene batches of 50-agent scenes: BENCHMARKS.md)"""


def chunk_indices(counts: Sequence[int], pair_budget: int = PAIR_BUDGET) -> list[list[int]]:
    """Indices of scenes with these agent counts, sorted by count and grouped so each group holds at
    most `pair_budget` pairs (padding included; a scene larger than the budget is a group alone)."""
    groups: list[list[int]] = []
    for index in sorted(range(len(counts)), key=counts.__getitem__):
        if groups and (len(groups[-1]) + 1) * counts[index] ** 2 <= pair_budget:
            groups[-1].append(index)
        else:
            groups.append([index])
    return groups


def chunks(scenes: Sequence[Scene], pair_budget: int = PAIR_BUDGET) -> list[SceneBatch]:
    """`scenes` as cache-sized batches of similar agent counts (`chunk_indices`)."""
    groups = chunk_indices([scene.agents for scene in scenes], pair_budget)
    return [collate([scenes[i] for i in group]) for group in groups]


def training_batches(
    scenes: Sequence[Scene],
    batch_size: int,
    generator: np.random.Generator,
    fraction: float = 1.0,
    pair_budget: int = PAIR_BUDGET,
) -> list[list[SceneBatch]]:
    """One epoch: random batches of `batch_size` scenes (a random `fraction` of all scenes), each
    as the chunks one optimizer step accumulates gradients over."""
    order = generator.permutation(len(scenes))[: max(1, round(fraction * len(scenes)))]
    return [
        chunks([scenes[i] for i in order[start : start + batch_size]], pair_budget)
        for start in range(0, len(order), batch_size)
    ]
