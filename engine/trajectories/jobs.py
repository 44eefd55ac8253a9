"""`trajectory.train` and `trajectory.evaluate`: from a job's input to datasets, a trainer and metrics.

`bench/ship_models.py` trains the shipped checkpoints through the very same handler.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from engine.jobs.context import JobCanceledError, JobContext, clamped_seconds, run_with_context
from engine.solvers.base import Budget
from engine.trajectories.checkpoints import checkpoint_bytes, load_checkpoint
from engine.trajectories.data import (
    TrajectoryDataset,
    load_dataset,
    parse_rows,
    rows_dataset,
    split_indices,
)
from engine.trajectories.device import current_device
from engine.trajectories.models import TrajectoryModel, build_model
from engine.trajectories.train import TrainConfig, Trainer
from engine.trajectories.train import evaluate as evaluate_predictions
from schemas.trajectories import (
    SplitMetrics,
    TrajectoryData,
    TrajectoryEvaluateInput,
    TrajectoryEvaluateOutput,
    TrajectoryTrainInput,
    TrajectoryTrainOutput,
)


def custom_splits(data: TrajectoryData, seed: int) -> dict[str, TrajectoryDataset]:
    """A user's rows windowed by their protocol and split 70/15/15 by window."""
    rows = parse_rows(data.rows) if isinstance(data.rows, str) else np.asarray(data.rows, dtype=np.float64)
    if rows.ndim != 2 or rows.shape[1] != 4 or not len(rows):
        raise ValueError("data.rows must be [frame, agent, x, y] rows")
    everything = rows_dataset(rows, "custom", data.protocol, data.scale)
    if len(everything) < 3:
        raise ValueError(
            f"your rows make {len(everything)} windows; training needs at least 3 "
            + (
                "(20 frames with 2+ agents present throughout)"
                if data.protocol == "social_gan"
                else "(21 frames)"
            )
        )
    parts = split_indices(len(everything), seed)
    return {split: everything.subset(indices) for split, indices in parts.items()}


def dataset_splits(
    dataset: str,
    fold: str | None,
    seed: int,
    splits: tuple[str, ...] = ("train", "val", "test"),
    synthetic_scenes: int | None = None,
) -> dict[str, TrajectoryDataset]:
    """The named dataset's splits. ETH-UCY without a fold (all scenes, for general use) has no test."""
    if dataset == "eth_ucy" and fold is None:
        splits = tuple(split for split in splits if split != "test")
    if dataset in ("charges", "collisions"):
        from engine.trajectories.simulate import synthetic_dataset

        return {
            split: synthetic_dataset(dataset, split, seed=seed, scenes=synthetic_scenes) for split in splits
        }
    return {split: load_dataset(dataset, split, fold, seed=seed) for split in splits}


def training_setup(
    params: TrajectoryTrainInput, start: TrajectoryModel | None = None
) -> tuple[TrajectoryModel, dict[str, TrajectoryDataset], TrainConfig]:
    """Model (`start`, a registered model to fine-tune, or a new one), splits and training config."""
    if params.dataset == "custom":
        assert params.data is not None  # the schema checks it
        splits = custom_splits(params.data, params.seed)
    else:
        splits = dataset_splits(
            params.dataset, params.fold, params.seed, synthetic_scenes=params.synthetic_scenes
        )
    for split in ("train", "val"):
        if not len(splits[split]):
            raise ValueError(f"the {split} split of {params.dataset} has no scenes")
    if start is not None:
        if start.kind != params.model:
            raise ValueError(f"init_model {params.init_model!r} is a {start.kind} model, not {params.model}")
        if params.model_options:
            raise ValueError("init_model brings its own config; leave model_options out")
        model = start
    else:
        options = dict(params.model_options)
        if params.dataset == "eth_ucy":  # scenes of different places: only relative positions carry over
            options.setdefault("center", True)
        # the initial weights from `seed` alone, not from whatever the worker process drew before
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(params.seed)
            model = build_model(params.model, options)
    training = params.training
    config = TrainConfig(
        learning_rate=training.learning_rate,
        lr_decay=training.lr_decay,
        lr_decay_every=training.lr_decay_every,
        batch_size=training.batch_size,
        min_epochs=training.min_epochs,
        max_epochs=training.max_epochs,
        patience=training.patience,
        burn_in=training.burn_in,
        epoch_fraction=training.epoch_fraction,
        rotate=_frame_free(model) if training.rotate is None else training.rotate,
        flip=training.flip,
        speed_scale=training.speed_scale,
        loss_steps=training.loss_steps,
        loss=training.loss,
        seed=params.seed,
    )
    return model, splits, config


def split_metrics(metrics: dict[str, float], dataset: TrajectoryDataset) -> SplitMetrics:
    def finite(value: float) -> float | None:
        return float(value) if np.isfinite(value) else None

    return SplitMetrics(
        rmse=finite(metrics["rmse"]),
        rmse_future=finite(metrics["rmse_future"]),
        ade=finite(metrics["ade"]),
        fde=finite(metrics["fde"]),
        scenes=len(dataset),
        agent_steps=int(metrics["agent_steps"]),
    )


def parameter_count(model: TrajectoryModel) -> int:
    return sum(parameter.numel() for parameter in model.parameters())


def _trajectory_model(name: str, context: JobContext) -> tuple[TrajectoryModel, dict[str, Any]]:
    """A registered model (trained or shipped) by name, on this process's device; 'cvm' is the
    parameter-free baseline."""
    if name == "cvm":
        return build_model("cvm"), {"scale": 1.0}
    checkpoint = context.model_checkpoint(name)
    if checkpoint is None:
        raise ValueError(f"unknown model {name!r}; GET /v1/models lists them")
    model, meta = load_checkpoint(checkpoint)
    return model.to(current_device()), meta


def train_trajectory(params: TrajectoryTrainInput, context: JobContext) -> TrajectoryTrainOutput:
    """Fit a trajectory model (SPEC §4 training), register its best validation checkpoint."""
    start = _trajectory_model(params.init_model, context)[0] if params.init_model is not None else None
    model, splits, config = training_setup(params, start)
    # a model served as the mean of K rotations trains on one rollout (rotation augmentation does
    # that job) and gets its K back for the final scores and the registered checkpoint
    served_turns = int(getattr(model.config, "rotations", 1))
    if served_turns > 1:
        model.config.rotations = 1
    context.log(
        f"training {params.model} on {params.dataset}: {len(splits['train'])} train, "
        f"{len(splits['val'])} validation scenes"
    )
    trainer = Trainer(
        model,
        splits["train"],
        splits["val"],
        config,
        should_stop=context.should_stop,
        # checked every batch, so an epoch that would run past the job's deadline is cut short too
        max_seconds=clamped_seconds(params.training.max_seconds, context, "training"),
        score_initial=params.init_model is not None,
        device=current_device(),
    )
    result = run_with_context(trainer, Budget(max_iterations=config.max_epochs), context, "epoch")
    best = trainer.best_model()
    best_metrics: dict[str, float] | None = trainer.best_metrics
    if served_turns > 1:
        best.config.rotations = served_turns
        best_metrics = None  # rescored as served
    metrics = {"val": split_metrics(best_metrics or evaluate_predictions(best, splits["val"]), splits["val"])}
    if "test" in splits and len(splits["test"]):
        metrics["test"] = split_metrics(evaluate_predictions(best, splits["test"]), splits["test"])
    name = params.name or f"{params.model}-{params.dataset.replace('_', '-')}-{context.job_id[:8]}"
    reference = splits["train"]
    max_step = reference.max_step()
    info = {
        "name": name,
        "kind": best.kind,
        "dataset": params.dataset,
        "fold": params.fold,
        "unit": reference.unit,
        "scale": reference.scale,
        "observed_steps": reference.observed_steps,
        "max_step": max_step,
        "parameters": parameter_count(best),
        "config": best.describe()["config"],
        "metrics": {split: value.model_dump(exclude_none=True) for split, value in metrics.items()},
        "epochs": trainer.epoch,
        "train_seconds": trainer.train_seconds,
        "job_id": context.job_id,
    }
    meta = {
        "scale": reference.scale,
        "observed_steps": reference.observed_steps,
        "unit": reference.unit,
        "max_step": max_step,
    }
    context.register_model(name, checkpoint_bytes(best, meta), info)
    return TrajectoryTrainOutput(
        model=name,
        kind=best.kind,
        dataset=params.dataset,
        epochs=trainer.epoch,
        best_epoch=trainer.best_epoch,
        stop_reason="time" if trainer.out_of_time else result.stop_reason,
        train_seconds=trainer.train_seconds,
        parameters=parameter_count(best),
        metrics=metrics,
        history=trainer.history,
    )


def evaluate_trajectory(params: TrajectoryEvaluateInput, context: JobContext) -> TrajectoryEvaluateOutput:
    """Thesis RMSE, future-only RMSE and ADE/FDE of a model on the named dataset's splits."""
    model, meta = _trajectory_model(params.model, context)
    splits = dataset_splits(
        params.dataset,
        params.fold,
        params.seed,
        tuple(params.splits),
        synthetic_scenes=params.synthetic_scenes,
    )
    if not splits:
        raise ValueError("ETH-UCY without a fold has no test split; name a fold or ask for train/val")
    unit, scale = meta.get("unit", ""), float(meta.get("scale", 1.0))
    for split, dataset in splits.items():
        if unit and dataset.unit and unit != dataset.unit:
            raise ValueError(f"{params.model} predicts in {unit}, {params.dataset} is in {dataset.unit}")
        splits[split] = dataset.rescaled(scale)  # the normalisation the model was trained with
    metrics = {}
    for index, (split, dataset) in enumerate(splits.items()):
        if context.should_stop():
            raise JobCanceledError("canceled")
        context.progress(index / len(splits), f"evaluating on {split}", {})
        metrics[split] = split_metrics(evaluate_predictions(model, dataset), dataset)
    return TrajectoryEvaluateOutput(
        model=params.model, dataset=params.dataset, fold=params.fold, metrics=metrics
    )


HANDLERS = {"trajectory.train": train_trajectory, "trajectory.evaluate": evaluate_trajectory}


def _frame_free(model: TrajectoryModel) -> bool:
    """Whether the model reads no absolute position (centred scenes, or each agent in its own frame),
    so rotating a scene is a sample of the same data: the default for rotation augmentation."""
    return bool(getattr(model.config, "center", False) or getattr(model.config, "frame", "scene") != "scene")
