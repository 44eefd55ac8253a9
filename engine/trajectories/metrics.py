"""Trajectory metrics: the thesis RMSE (all steps and future only), ADE and FDE.

- thesis RMSE (SPEC §4): sqrt of the mean squared Euclidean error over every predicted step whose
  input and target are both present, in the data's units; the reference code counts the one-step
  predictions during the observed part too (`rmse`), `rmse_future` counts only steps from T_obs on.
- ADE / FDE (Social-GAN protocol): mean L2 error over the predicted steps, and at the last one, over
  agents present in the whole window.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from engine.trajectories.batch import SceneBatch


def counted_steps(batch: SceneBatch, teacher_steps: int) -> torch.Tensor:
    """[A, W-1] bool: prediction t counts when its input (held mask after T_obs) and target exist."""
    mask = batch.mask  # [A, W]
    inputs = mask[:, :-1].clone()
    inputs[:, teacher_steps:] = mask[:, teacher_steps - 1 : teacher_steps]
    return inputs & mask[:, 1:]


@dataclass
class ErrorSums:
    """Running sums, so metrics over a whole split are exact however it was batched."""

    squared: float = 0.0
    count: int = 0
    squared_future: float = 0.0
    count_future: int = 0
    displacement: float = 0.0
    final_displacement: float = 0.0
    full_agents: int = 0
    horizon: int = 0

    def add(self, batch: SceneBatch, predicted: torch.Tensor, teacher_steps: int, scale: float) -> None:
        """`predicted` [A, W-1, 2]: row t predicts step t + 1 (model units; `scale` converts)."""
        target = batch.positions[:, 1:]  # [A, W-1, 2]
        squared = ((predicted - target) ** 2).sum(-1) * scale**2  # [A, W-1]
        counted = counted_steps(batch, teacher_steps)  # [A, W-1]
        self.squared += float(squared[counted].sum())
        self.count += int(counted.sum())
        future = counted[:, teacher_steps - 1 :]
        self.squared_future += float(squared[:, teacher_steps - 1 :][future].sum())
        self.count_future += int(future.sum())
        full = batch.mask.all(dim=1)  # [A] agents present in the whole window
        if full.any():
            distance = squared[full, teacher_steps - 1 :].sqrt()  # [A', H]
            self.displacement += float(distance.mean(dim=1).sum())
            self.final_displacement += float(distance[:, -1].sum())
            self.full_agents += int(full.sum())
            self.horizon = int(distance.shape[1])

    def result(self) -> dict[str, float]:
        def ratio(total: float, count: int) -> float:
            return total / count if count else float("nan")

        return {
            "rmse": ratio(self.squared, self.count) ** 0.5,
            "rmse_future": ratio(self.squared_future, self.count_future) ** 0.5,
            "ade": ratio(self.displacement, self.full_agents),
            "fde": ratio(self.final_displacement, self.full_agents),
            "agent_steps": float(self.count),
            "agents": float(self.full_agents),
        }


def masked_mse(
    batch: SceneBatch, predicted: torch.Tensor, teacher_steps: int, first_row: int = 0
) -> torch.Tensor:
    """The training loss: mean squared coordinate error over counted steps (model units), from
    prediction row `first_row` on."""
    counted = counted_steps(batch, teacher_steps)  # [A, W-1]
    counted[:, :first_row] = False
    squared = ((predicted - batch.positions[:, 1:]) ** 2).sum(-1)  # [A, W-1]
    return squared[counted].sum() / counted.sum().clamp_min(1) / 2


def masked_displacement(
    batch: SceneBatch, predicted: torch.Tensor, teacher_steps: int, first_row: int = 0
) -> torch.Tensor:
    """Mean Euclidean error over counted steps from row `first_row` on (model units): the loss
    whose minimiser is what ADE scores (the MSE's is pulled towards the rare large errors)."""
    counted = counted_steps(batch, teacher_steps)  # [A, W-1]
    counted[:, :first_row] = False
    squared = ((predicted - batch.positions[:, 1:]) ** 2).sum(-1)  # [A, W-1]
    # the epsilon keeps the gradient finite at a perfect prediction
    return (squared[counted] + 1e-12).sqrt().sum() / counted.sum().clamp_min(1)
