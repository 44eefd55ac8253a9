"""From a `trajectory.train` / `trajectory.evaluate` input to datasets, a trainer and model metadata.

The job handlers in `engine.jobs` are thin wrappers over these, and `bench/ship_models.py` trains
the shipped checkpoints through the very same handler.
"""

from __future__ import annotations

import numpy as np

from engine.trajectories.data import (
    TrajectoryDataset,
    load_dataset,
    parse_rows,
    rows_dataset,
    split_indices,
)
from engine.trajectories.models import TrajectoryModel, build_model
from engine.trajectories.train import TrainConfig
from schemas.trajectories import SplitMetrics, TrajectoryData, TrajectoryTrainInput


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
        rotate=bool(model.config.center) if training.rotate is None else training.rotate,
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
