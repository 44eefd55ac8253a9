"""Inference: observed scenes (metres, NaN where an agent is absent) -> future positions.

Scenes with the same number of observed steps share one batch whatever their agent counts (agents
are concatenated, edges stay within scenes), and everything runs under `torch.inference_mode()`,
on the model's device (batches go there, predictions come back as numpy on the CPU).
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from engine.trajectories.batch import chunk_indices, collate
from engine.trajectories.data import Scene
from engine.trajectories.device import model_device
from engine.trajectories.models import FQA, TrajectoryModel


def predict_scenes(
    model: TrajectoryModel,
    meta: dict[str, Any],
    scenes: Sequence[np.ndarray],
    horizon: int,
    pair_budget: int = 16_384,
    deadline: float | None = None,
) -> list[np.ndarray]:
    """Each scene `[N, S, 2]` (data units, NaN rows for absent steps) -> `[N, horizon, 2]` predictions.

    An agent needs at least one observed position (callers require two for a velocity). An agent not
    seen at the last observed step has no state to roll forward, so it is extrapolated at the constant
    velocity of its last two sightings. `deadline` (time.monotonic()) raises TimeoutError between chunks.
    """
    return _predict(model, meta, scenes, horizon, pair_budget, deadline, decisions=False)[0]


def predict_with_decisions(
    model: FQA,
    meta: dict[str, Any],
    scenes: Sequence[np.ndarray],
    horizon: int,
    pair_budget: int = 16_384,
    deadline: float | None = None,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """`predict_scenes`' predictions, and each scene's fuzzy decisions `[N, N, S - 1 + horizon, K]`
    (sender, receiver, rollout step t making the prediction of step t + 1): NaN where the pair's
    message did not count (either agent absent, or beyond `edge_distance`). ValueError for a model
    that makes none (`FQA.rollout_decisions`)."""
    predicted, decisions = _predict(model, meta, scenes, horizon, pair_budget, deadline, decisions=True)
    assert decisions is not None
    return predicted, decisions


@torch.inference_mode()
def _predict(
    model: TrajectoryModel,
    meta: dict[str, Any],
    scenes: Sequence[np.ndarray],
    horizon: int,
    pair_budget: int,
    deadline: float | None,
    decisions: bool,
) -> tuple[list[np.ndarray], list[np.ndarray] | None]:
    if decisions and not isinstance(model, FQA):
        raise ValueError(f"a {model.kind} model makes no fuzzy decisions")
    if horizon < 1:
        raise ValueError("horizon must be at least 1")
    # the caller places the model: moved under inference_mode, its parameters would become inference
    # tensors, which autograd refuses if the model is trained afterwards
    device = model_device(model)
    scale = float(meta.get("scale", 1.0))
    # a model that averages K rotations rolls out K copies of each chunk: keep a chunk's pairs in budget
    pair_budget = max(1, pair_budget // int(getattr(model.config, "rotations", 1)))
    groups: dict[int, list[int]] = defaultdict(list)
    for index, scene in enumerate(scenes):
        groups[scene.shape[1]].append(index)
    results: list[np.ndarray] = [np.empty(0)] * len(scenes)
    decided: list[np.ndarray] = [np.empty(0)] * len(scenes)
    departed: list[int] = []  # scenes with an agent unseen at the last observed step
    for observed, members in groups.items():
        # the group's scenes stacked, so each numpy pass runs once per group, not once per scene
        # (per-scene calls were half of a 1000-scene CVM request's model time)
        stacked = np.concatenate([np.asarray(scenes[index], dtype=np.float64) for index in members])
        mask = ~np.isnan(stacked).any(axis=-1)  # [Σ N, S]
        normalised = (np.nan_to_num(stacked) / scale).astype(np.float32)
        sizes = [len(scenes[index]) for index in members]
        ends = np.cumsum(sizes).tolist()
        prepared = [
            Scene(normalised[end - size : end], mask[end - size : end])
            for size, end in zip(sizes, ends, strict=True)
        ]
        gone = np.repeat(np.arange(len(members)), sizes)[~mask[:, -1]]  # the scene of each such agent
        departed.extend(members[local] for local in np.unique(gone).tolist())
        for chunk in chunk_indices([scene.agents for scene in prepared], pair_budget):
            if deadline is not None and time.monotonic() > deadline:
                raise TimeoutError("the prediction ran past its deadline")
            batch = collate([prepared[i] for i in chunk]).to(device)
            total = observed - 1 + horizon
            if decisions:
                assert isinstance(model, FQA)
                predicted, made, valid = model.rollout_decisions(batch, observed, total)  # [S, T, n, n, K]
                made = made.masked_fill(~valid[..., None].to(made.device), float("nan"))
                per_pair = made.permute(0, 2, 3, 1, 4).cpu().double().numpy()  # [S, n, n, T, K]
            else:
                predicted = model(batch, teacher_steps=observed, total_steps=total)  # [S*n, ., 2]
            future = (predicted[:, observed - 1 :].cpu().double() * scale).numpy()  # [S * n, H, 2]
            future = future.reshape(len(chunk), batch.slots, horizon, 2)
            for row, local in enumerate(chunk):
                agents = prepared[local].agents
                results[members[local]] = future[row, :agents]
                if decisions:
                    decided[members[local]] = per_pair[row, :agents, :agents]
    for index in departed:
        _extrapolate_departed(np.asarray(scenes[index], dtype=np.float64), results[index])
    return results, decided if decisions else None


def _extrapolate_departed(observed: np.ndarray, future: np.ndarray) -> None:
    """In place: agents absent at the last observed step continue at their last seen velocity."""
    seen = ~np.isnan(observed).any(axis=-1)  # [N, S]
    last_step = observed.shape[1] - 1
    for agent in np.flatnonzero(~seen[:, -1]):
        steps = np.flatnonzero(seen[agent])
        if len(steps) == 0:
            continue
        last = observed[agent, steps[-1]]
        velocity = (last - observed[agent, steps[-2]]) / (steps[-1] - steps[-2]) if len(steps) > 1 else 0.0
        ahead = np.arange(1, future.shape[1] + 1) + (last_step - steps[-1])  # steps since last seen
        future[agent] = last + ahead[:, None] * velocity
