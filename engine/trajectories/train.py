"""Training and evaluation of trajectory models (SPEC §4 "Training"), one epoch per `step()`.

`Trainer` has the solver shape (`step()` -> metrics, `done`), so a training job runs in the same
loop as every solver and gets progress, cancellation and a wall-clock budget from it. It keeps the
best state on validation (never on test: the MSE, or the loss's own measure, `Trainer.selected_on`)
and stops early after `patience` epochs without a better one.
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
from engine.trajectories.device import model_device
from engine.trajectories.metrics import ErrorSums, counted_steps, masked_displacement, masked_mse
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
    """stop after this many epochs without a better validation score (`Trainer.score`)"""
    burn_in: bool = True
    """epoch e feeds ground truth for max(T_obs, T - e) steps, then the model's own predictions"""
    epoch_fraction: float = 1.0
    """each epoch visits this random fraction of the training scenes (overlapping stride-1 windows
    make a full pass redundant; < 1 buys more epochs per CPU-minute)"""
    rotate: bool = False
    """augment each training batch by a random rotation per scene (for translation-centred models)"""
    flip: bool = False
    """augment by mirroring half of the scenes (y -> -y, before any rotation: a random reflection)"""
    speed_scale: tuple[float, float] | None = None
    """augment by scaling each scene's coordinates (so its speeds and distances) by a factor drawn
    uniformly from this range"""
    loss_steps: str = "all"
    """'all': every next-step prediction counts (SPEC §4); 'future': only the predictions of the
    steps after T_obs, which ADE/FDE score, and validation selects the best epoch on them too"""
    loss: str = "mse"
    """'mse': the masked squared error (SPEC §4); 'displacement': the mean Euclidean error, the
    quantity ADE averages, and validation selects the best epoch on ADE"""
    seed: int = 0

    def __post_init__(self) -> None:
        if self.loss_steps not in ("all", "future"):
            raise ValueError(f"loss_steps must be 'all' or 'future', got {self.loss_steps!r}")
        if self.loss not in ("mse", "displacement"):
            raise ValueError(f"loss must be 'mse' or 'displacement', got {self.loss!r}")
        if self.speed_scale is not None and not 0 < self.speed_scale[0] <= self.speed_scale[1]:
            raise ValueError(f"speed_scale must be a range 0 < low <= high, got {self.speed_scale}")


def augmented(
    batch: SceneBatch,
    generator: torch.Generator,
    rotate: bool = True,
    flip: bool = False,
    speed_scale: tuple[float, float] | None = None,
) -> SceneBatch:
    """The batch with each scene mirrored (half of them, with `flip`), rotated by its own uniform
    angle and scaled by its own factor, about the origin (absent steps stay zero). The draws are
    on the CPU generator (the same numbers on every device), the matrices then go to the batch's."""
    scenes = batch.scenes
    angles = torch.rand(scenes, generator=generator) * 2 * math.pi if rotate else torch.zeros(scenes)  # [S]
    cos, sin = torch.cos(angles), torch.sin(angles)
    matrices = torch.stack([torch.stack([cos, -sin], -1), torch.stack([sin, cos], -1)], -2)  # [S, 2, 2]
    if flip:
        mirror = torch.where(torch.rand(scenes, generator=generator) < 0.5, -1.0, 1.0)  # [S]
        matrices = matrices * torch.stack([torch.ones(scenes), mirror], -1)[:, None, :]  # scales column y
    if speed_scale is not None:
        low, high = speed_scale
        matrices = matrices * (low + (high - low) * torch.rand(scenes, generator=generator))[:, None, None]
    per_agent = matrices.to(batch.positions)[batch.scene_index]  # [A, 2, 2]: its dtype and device
    return batch.with_positions(batch.positions @ per_agent.mT)  # [A, W, 2]


@torch.inference_mode()
def evaluate(
    model: TrajectoryModel,
    dataset: TrajectoryDataset,
    pair_budget: int = 16_384,
    teacher_steps: int | None = None,
) -> dict[str, float]:
    """Thesis RMSE (all steps, future only), ADE/FDE and the validation MSE of `model` on `dataset`,
    on the model's device."""
    model.eval()
    device = model_device(model)
    teacher = teacher_steps or dataset.observed_steps
    sums = ErrorSums()
    for batch in chunks(dataset.scenes, pair_budget):
        batch = batch.to(device)
        sums.add(batch, model(batch, teacher), teacher, dataset.scale)
    metrics = sums.result()
    # the training loss's units: mean squared coordinate error in model units
    return {
        **metrics,
        "mse": metrics["rmse"] ** 2 / dataset.scale**2 / 2,
        "mse_future": metrics["rmse_future"] ** 2 / dataset.scale**2 / 2,
    }


@torch.inference_mode()
def causal_rmse(model: TrajectoryModel, dataset: TrajectoryDataset, pair_budget: int = 16_384) -> float:
    """The thesis RMSE (all steps) with each observed step's one-step prediction made as if the
    observation ended there: from the steps up to it only.

    `evaluate`'s RMSE feeds the whole observed window first, which is causal for the scene frame but
    not for models that read the last observed step before predicting (the agent and heading frames'
    anchor and heading, a centred scene's mean): their observed-step predictions see where the agent
    will be. This one compares every frame fairly; the future steps are the same rollout as there."""
    model.eval()
    device = model_device(model)
    teacher = dataset.observed_steps
    sums = ErrorSums()
    for batch in chunks(dataset.scenes, pair_budget):
        batch = batch.to(device)
        predicted = model(batch, teacher)  # [A, W-1, 2]
        for row in range(teacher - 1):  # row t predicts the observed step t + 1 from steps 0..t
            predicted[:, row] = model(batch, row + 1, total_steps=row + 1)[:, row]
        sums.add(batch, predicted, teacher, dataset.scale)
    return sums.result()["rmse"]


class Trainer:
    """Adam on the masked next-step MSE (or displacement), burn-in schedule, step decay, early stopping on
    validation."""

    def __init__(
        self,
        model: TrajectoryModel,
        train_set: TrajectoryDataset,
        val_set: TrajectoryDataset,
        config: TrainConfig | None = None,
        should_stop: Callable[[], bool] | None = None,
        max_seconds: float | None = None,
        score_initial: bool = False,
        device: torch.device | None = None,
    ) -> None:
        """`max_seconds` is checked every batch (an epoch cut short keeps the best state so far);
        `score_initial` makes the starting weights the first 'best' (fine-tuning never gets worse);
        `device`: where to train (the model is moved there; default: where it is)."""
        if not len(train_set) or not len(val_set):
            raise ValueError("training needs at least one training and one validation scene")
        self.device = device or model_device(model)
        self.model = model.to(self.device)  # before the optimizer, which holds the parameters
        self.train_set, self.val_set = train_set, val_set
        self.config = config = config or TrainConfig()
        self.should_stop = should_stop
        torch.manual_seed(config.seed)
        self.generator = np.random.default_rng(config.seed)
        self.torch_generator = torch.Generator().manual_seed(config.seed)
        parameters = list(model.parameters())
        self.optimizer = torch.optim.Adam(parameters, lr=config.learning_rate) if parameters else None
        self.epoch = 0
        self.best_score = math.inf
        self.best_metrics: dict[str, float] = {}
        self.best_epoch = 0
        self.best_state = copy.deepcopy(model.state_dict())
        self.history: list[dict[str, float]] = []
        self.train_seconds = 0.0
        self.max_seconds = max_seconds
        self.out_of_time = False
        self.started = time.monotonic()
        self.selected_on = (
            "ade"
            if config.loss == "displacement"
            else "mse_future"
            if config.loss_steps == "future"
            else "mse"
        )
        """the validation metric that picks the best epoch: the loss's own (ADE, or the MSE on the
        loss's steps)"""
        self.first_loss_row = train_set.observed_steps - 1 if config.loss_steps == "future" else 0
        """predictions before this row are left out of the loss (row t predicts step t + 1)"""
        if score_initial:
            self.best_metrics = evaluate(model, val_set)
            self.best_score = self.score(self.best_metrics)

    def score(self, validation: dict[str, float]) -> float:
        """The validation number the best epoch minimises: `selected_on`; where a split has no agent
        present throughout (so no ADE), the MSE on the loss's steps; inf for a NaN (a diverged
        model, or fine-tuning weights that predict NaN, must not block every later epoch)."""
        fallback = "mse_future" if self.config.loss_steps == "future" else "mse"
        for key in (self.selected_on, fallback):
            if not math.isnan(validation[key]):
                return validation[key]
        return math.inf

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
        if self.score(validation) < self.best_score:
            self.best_score = self.score(validation)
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
        config = self.config
        parts = [part.to(self.device) for part in parts]
        if config.rotate or config.flip or config.speed_scale is not None:
            parts = [
                augmented(part, self.torch_generator, config.rotate, config.flip, config.speed_scale)
                for part in parts
            ]
        first = self.first_loss_row
        counts = [int(counted_steps(part, teacher)[:, first:].sum()) for part in parts]
        total = max(sum(counts), 1)
        assert self.optimizer is not None  # step() trains only models with parameters
        self.optimizer.zero_grad(set_to_none=True)
        batch_loss = 0.0
        for part, count in zip(parts, counts, strict=True):
            if count == 0:
                continue
            loss_of = masked_displacement if config.loss == "displacement" else masked_mse
            loss = loss_of(part, self.model(part, teacher), teacher, first)
            penalty = self.model.penalty()  # NRI's KL on the edges it sampled in this forward
            if penalty is not None:
                loss = loss + penalty
            loss = loss * (count / total)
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
