"""The scene types every trajectory module shares: one window (`Scene`), a split of them, a seeded split.

Kept apart from the loaders (`data`) and the simulators (`simulate`) so both build datasets
without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Scene:
    """One window of a scene. Absent steps hold zeros and a False mask."""

    positions: np.ndarray
    """[N, T, 2] float32, model units"""
    mask: np.ndarray
    """[N, T] bool: agent present at that step"""
    agent_ids: list[str] = field(default_factory=list)

    @property
    def agents(self) -> int:
        return int(self.positions.shape[0])

    @property
    def steps(self) -> int:
        return int(self.positions.shape[1])


@dataclass
class TrajectoryDataset:
    """Scenes of one split, with what the models and metrics need to know about them."""

    name: str
    split: str
    scenes: list[Scene]
    observed_steps: int
    """T_obs: steps fed as ground truth at evaluation"""
    scale: float = 1.0
    """multiply model units by this to get the data's units (metres for pedestrians)"""
    unit: str = "m"

    @property
    def steps(self) -> int:
        return self.scenes[0].steps if self.scenes else 0

    @property
    def agents(self) -> int:
        return sum(scene.agents for scene in self.scenes)

    def __len__(self) -> int:
        return len(self.scenes)

    def rescaled(self, scale: float) -> TrajectoryDataset:
        """The same scenes in model units of `scale` data units each (what another model expects)."""
        if scale == self.scale:
            return self
        factor = np.float32(self.scale / scale)
        scenes = [Scene(scene.positions * factor, scene.mask, scene.agent_ids) for scene in self.scenes]
        return TrajectoryDataset(self.name, self.split, scenes, self.observed_steps, scale, self.unit)

    def max_step(self) -> float:
        """The longest step any agent takes between consecutive present steps, in the data's units:
        the physical speed range a model trained on this split has seen."""
        longest = 0.0
        for scene in self.scenes:
            both = scene.mask[:, 1:] & scene.mask[:, :-1]  # [N, T - 1]
            if both.any():
                steps = np.linalg.norm(np.diff(scene.positions, axis=1), axis=-1)[both]
                longest = max(longest, float(steps.max()))
        return longest * self.scale

    def subset(self, indices: list[int] | np.ndarray) -> TrajectoryDataset:
        return TrajectoryDataset(
            self.name,
            self.split,
            [self.scenes[i] for i in indices],
            self.observed_steps,
            self.scale,
            self.unit,
        )


def split_indices(
    count: int, seed: int = 0, fractions: tuple[float, float] = (0.7, 0.15)
) -> dict[str, np.ndarray]:
    """70/15/15 train/val/test for datasets without given splits (SPEC §4), by a seeded permutation."""
    order = np.random.default_rng(seed).permutation(count)
    train_end = round(fractions[0] * count)
    val_end = train_end + round(fractions[1] * count)
    return {"train": order[:train_end], "val": order[train_end:val_end], "test": order[val_end:]}
