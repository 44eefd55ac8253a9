"""Inference: observed scenes (metres, NaN where an agent is absent) -> future positions.

Scenes with the same number of observed steps share one batch whatever their agent counts (agents
are concatenated, edges stay within scenes), and everything runs under `torch.inference_mode()`.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from engine.trajectories.batch import collate
from engine.trajectories.data import Scene
from engine.trajectories.models import TrajectoryModel


@torch.inference_mode()
def predict_scenes(
    model: TrajectoryModel,
    meta: dict[str, Any],
    scenes: Sequence[np.ndarray],
    horizon: int,
) -> list[np.ndarray]:
    """Each scene `[N, S, 2]` (data units, NaN rows for absent steps) -> `[N, horizon, 2]` predictions.

    An agent needs at least one observed position (callers require two for a velocity); agents absent
    at the last observed step are extrapolated from where they were last seen.
    """
    if horizon < 1:
        raise ValueError("horizon must be at least 1")
    scale = float(meta.get("scale", 1.0))
    groups: dict[int, list[int]] = defaultdict(list)
    for index, scene in enumerate(scenes):
        groups[scene.shape[1]].append(index)
    results: list[np.ndarray] = [np.empty(0)] * len(scenes)
    for observed, members in groups.items():
        prepared = []
        for index in members:
            positions = np.asarray(scenes[index], dtype=np.float64)  # [N, S, 2]
            mask = ~np.isnan(positions).any(axis=-1)  # [N, S]
            prepared.append(Scene((np.nan_to_num(positions) / scale).astype(np.float32), mask))
        batch = collate(prepared)
        predicted = model(
            batch, teacher_steps=observed, total_steps=observed - 1 + horizon
        )  # [S*n, S-1+H, 2]
        future = (predicted[:, observed - 1 :].double() * scale).numpy()  # [S * n, H, 2]
        future = future.reshape(batch.scenes, batch.slots, horizon, 2)
        for slot, (index, scene) in enumerate(zip(members, prepared, strict=True)):
            results[index] = future[slot, : scene.agents]
    return results
