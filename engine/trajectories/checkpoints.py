"""Checkpoints that carry their config: `{"kind", "config", "state_dict", "meta"}`, loaded with
`weights_only=True` (plain containers and tensors only, nothing pickled that could run code).
Weights are written and loaded as CPU tensors, so a checkpoint trained on a GPU loads anywhere."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import torch

from engine.trajectories.models import TrajectoryModel, build_model

FORMAT_VERSION = 1


def checkpoint_bytes(model: TrajectoryModel, meta: dict[str, Any]) -> bytes:
    """Serialise `model` (kind, config, weights) with JSON-like `meta` (units, scale, metrics...)."""
    buffer = io.BytesIO()
    weights = model.state_dict()
    for key in weights:  # in the fresh dict state_dict() returns, which keeps the modules' _metadata
        weights[key] = weights[key].cpu()
    payload = {**model.describe(), "state_dict": weights, "meta": meta, "format": FORMAT_VERSION}
    torch.save(payload, buffer)
    return buffer.getvalue()


def load_checkpoint(source: bytes | Path | str) -> tuple[TrajectoryModel, dict[str, Any]]:
    """(model in eval mode, meta) from checkpoint bytes or a file path."""
    data = source if isinstance(source, bytes) else Path(source).read_bytes()
    payload = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    if payload.get("format") != FORMAT_VERSION:
        raise ValueError(f"unsupported checkpoint format {payload.get('format')!r}")
    config = dict(payload["config"])
    if payload["kind"] == "vlstm":
        config.setdefault("inertia", True)  # written before the option: those were all inertial
    model = build_model(payload["kind"], config)
    model.load_state_dict(payload["state_dict"])
    model.eval()
    return model, payload["meta"]
