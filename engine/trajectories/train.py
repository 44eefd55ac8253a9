"""Training and evaluation of trajectory models (SPEC §4 "Training"), one epoch per `step()`.

`Trainer` has the solver shape (`step()` -> metrics, `done`), so a training job runs in the same
loop as every solver and gets progress, cancellation and a wall-clock budget from it. It keeps the
best state on validation MSE (never on test) and stops early after `patience` epochs without one.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from engine.solvers.base import CanceledError
from engine.trajectories.batch import SceneBatch, chunks, training_batches
from engine.trajectories.data import TrajectoryDataset
from engine.trajectories.metrics import ErrorSums, counted_steps, masked_mse
from engine.trajectories.models import TrajectoryModel


@dataclass
class TrainConfig:
    """Hyperparameters of SPEC §4 as defaults."""

    learning_rate: float = 1e-3
    """Adam's learning rate at epoch 0"""
    lr_decay: float = 0.8
    """the learning rate is multiplied by this every `lr_decay_every` epochs"""
    lr_decay_every: int = 5
    batch_size: int = 32
    """scenes per batch"""
    min_epochs: int = 50
    """never stop early before this many epochs"""
    max_epochs: int = 100
    patience: int = 10
    """stop after this many epochs without a better validation MSE"""
    burn_in: bool = True
    """epoch e feeds ground truth for max(T_obs, T - e) steps, then the model's own predictions"""
    epoch_fraction: float = 1.0
    """each epoch visits this random fraction of the training scenes (overlapping stride-1 windows
    make a full pass redundant; < 1 buys more epochs per CPU-minute)"""
    rotate: bool = False
    """augment each training batch by a random rotation per scene (for translation-centred models)"""
    seed: int = 0


def rotated(batch: SceneBatch, generator: torch.Generator) -> SceneBatch:
    """The batch with each scene rotated by its own uniform angle (absent steps stay zero)."""
    angles = torch.rand(batch.scenes, generator=generator) * 2 * math.pi  # [S]
    index = batch.scene_index
    cos, sin = torch.cos(angles)[index][:, None], torch.sin(angles)[index][:, None]  # [A, 1]
    x, y = batch.positions[..., 0], batch.positions[..., 1]  # [A, W]
    return batch.with_positions(torch.stack((cos * x - sin * y, sin * x + cos * y), dim=-1))


@torch.inference_mode()
def evaluate(
    model: TrajectoryModel,
    dataset: TrajectoryDataset,
    pair_budget: int = 16_384,
    teacher_steps: int | None = None,
) -> dict[str, float]:
    """Thesis RMSE (all steps, future only), ADE/FDE and the validation MSE of `model` on `dataset`."""
    model.eval()
    teacher = teacher_steps or dataset.observed_steps
    sums = ErrorSums()
    for batch in chunks(dataset.scenes, pair_budget):
        sums.add(batch, model(batch, teacher), teacher, dataset.scale)
    metrics = sums.result()
    # the training loss's units: mean squared coordinate error in model units
    return {**metrics, "mse": metrics["rmse"] ** 2 / dataset.scale**2 / 2}


class Trainer:
    """Adam on the masked next-step MSE, burn-in schedule, step decay, early stopping on validation."""

    def __init__(
        self,
        model: TrajectoryModel,
        train_set: TrajectoryDataset,
        val_set: TrajectoryDataset,
        config: TrainConfig | None = None,
        should_stop: Callable[[], bool] | None = None,
        max_seconds: float | None = None,
        score_initial: bool = False,
    ) -> None:
        """`max_seconds` is checked every batch (an epoch cut short keeps the best state so far);
        `score_initial` makes the starting weights the first 'best' (fine-tuning never gets worse)."""
        if not len(train_set) or not len(val_set):
            raise ValueError("training needs at least one training and one validation scene")
        self.model = model
        self.train_set, self.val_set = train_set, val_set
        self.config = config = config or TrainConfig()
        self.should_stop = should_stop
        torch.manual_seed(config.seed)
        self.generator = np.random.default_rng(config.seed)
        self.torch_generator = torch.Generator().manual_seed(config.seed)
        parameters = list(model.parameters())
        self.optimizer = torch.optim.Adam(parameters, lr=config.learning_rate) if parameters else None
        self.epoch = 0
        self.best_val_mse = math.inf
        self.best_metrics: dict[str, float] = {}
        self.best_epoch = 0
        self.best_state = copy.deepcopy(model.state_dict())
        self.history: list[dict[str, float]] = []
        self.train_seconds = 0.0
        self.max_seconds = max_seconds
        self.out_of_time = False
        self.started = time.monotonic()
        if score_initial:
            self.best_metrics = evaluate(model, val_set)
            self.best_val_mse = self.best_metrics["mse"]

    @property
    def burn_in_epochs(self) -> int:
        """Epochs until the model is fed only T_obs ground-truth steps (0 without burn-in)."""
        return max(0, self.train_set.steps - 1 - self.train_set.observed_steps) if self.config.burn_in else 0

    @property
    def done(self) -> bool:
        config = self.config
        settled = self.epoch >= max(config.min_epochs, self.burn_in_epochs)  # never stop mid burn-in
        stalled = self.epoch - self.best_epoch >= config.patience and settled
        finished = self.epoch >= config.max_epochs or (self.optimizer is None and self.epoch >= 1)
        return finished or stalled or self.out_of_time

    def teacher_steps(self) -> int:
        """Ground-truth steps fed this epoch: all T at first, one fewer each epoch, never below T_obs."""
        observed = self.train_set.observed_steps
        steps = self.train_set.steps - 1
        return max(observed, steps - self.epoch) if self.config.burn_in else observed

    def learning_rate(self) -> float:
        config = self.config
        return config.learning_rate * config.lr_decay ** (self.epoch // config.lr_decay_every)

    def step(self) -> dict[str, float]:
        started = time.perf_counter()
        teacher = self.teacher_steps()
        train_loss, seen = 0.0, 0
        if self.optimizer is not None:
            for group in self.optimizer.param_groups:
                group["lr"] = self.learning_rate()
            self.model.train()
            epoch = training_batches(
                self.train_set.scenes, self.config.batch_size, self.generator, self.config.epoch_fraction
            )
            for parts in epoch:
                if self.should_stop is not None and self.should_stop():
                    raise CanceledError(f"canceled in epoch {self.epoch + 1}")
                if self.max_seconds is not None and time.monotonic() - self.started > self.max_seconds:
                    self.out_of_time = True  # this epoch is cut short; validation still runs
                    break
                train_loss += self._optimizer_step(parts, teacher)
                seen += 1
        self.train_seconds += time.perf_counter() - started
        self.epoch += 1
        validation = evaluate(self.model, self.val_set)
        if validation["mse"] < self.best_val_mse:
            self.best_val_mse = validation["mse"]
            self.best_epoch = self.epoch
            self.best_state = copy.deepcopy(self.model.state_dict())
            self.best_metrics = validation
        metrics = {
            "epoch": float(self.epoch),
            "train_loss": train_loss / max(seen, 1),
            "val_mse": validation["mse"],
            "val_rmse": validation["rmse"],
            "best_val_rmse": self.best_metrics.get("rmse", math.nan),
            "best_epoch": float(self.best_epoch),
            "teacher_steps": float(teacher),
            "learning_rate": self.learning_rate(),
        }
        self.history.append(metrics)
        return metrics

    def _optimizer_step(self, parts: list[SceneBatch], teacher: int) -> float:
        """One step on a batch given as chunks: each chunk's loss weighted by its share of the counted
        steps, so the accumulated gradient equals the whole batch's."""
        if self.config.rotate:
            parts = [rotated(part, self.torch_generator) for part in parts]
        counts = [int(counted_steps(part, teacher).sum()) for part in parts]
        total = max(sum(counts), 1)
        assert self.optimizer is not None  # step() trains only models with parameters
        self.optimizer.zero_grad(set_to_none=True)
        batch_loss = 0.0
        for part, count in zip(parts, counts, strict=True):
            if count == 0:
                continue
            loss = masked_mse(part, self.model(part, teacher), teacher) * (count / total)
            if loss.requires_grad:  # the inert ablation has parameters but nothing that reaches the loss
                loss.backward()
            batch_loss += float(loss.detach())
        self.optimizer.step()
        return batch_loss

    def best_model(self) -> TrajectoryModel:
        """The model with its best validation state loaded (the one to register and test)."""
        self.model.load_state_dict(self.best_state)
        self.model.eval()
        return self.model
