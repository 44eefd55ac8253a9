"""The registry of trajectory models: shipped checkpoints in `models/`, trained ones in Redis.

Shipped models are files beside the code (`models/<name>.pt` with `models/manifest.json`, written
by `bench/ship_models.py` through the `trajectory.train` handler), so they work right after
`make run`. A `trajectory.train` job registers its best checkpoint in Redis: the metadata in the
hash `ip:models` (name -> ModelInfo JSON) and the bytes under `ip:model:<name>`, so every API
process and every predictor on every machine sees it at once. A trained model may not take a
shipped model's name. No torch here: the API lists models from this module.

Predictions travel on two Redis lists: the API pushes a request on `ip:predict` and waits on its
own reply list; any predictor process (`workers.predictor`) pops it, runs the model, and pushes
the answer. Predictors announce themselves in the sorted set `ip:predictors` (score: last beat).
"""

from __future__ import annotations

import json
import os
from functools import lru_cache
from pathlib import Path
from typing import Any

from core.jobstore import PREFIX
from schemas.trajectories import ModelInfo

SHIPPED_DIR = Path(os.environ.get("INTERPLAY_MODELS_DIR") or Path(__file__).resolve().parents[1] / "models")
"""the checkout's `models/`, or INTERPLAY_MODELS_DIR (the Docker image, installed non-editable)"""
MODELS_KEY = PREFIX + "models"
PREDICT_QUEUE = PREFIX + "predict"
PREDICTORS_KEY = PREFIX + "predictors"
REPLY_TTL_S = 60


def checkpoint_key(name: str) -> str:
    return f"{PREFIX}model:{name}"


def reply_key(request_id: str) -> str:
    return f"{PREFIX}predict:reply:{request_id}"


@lru_cache
def shipped_models(directory: Path = SHIPPED_DIR) -> dict[str, ModelInfo]:
    """name -> info of every checkpoint in `models/manifest.json` whose file exists."""
    manifest = directory / "manifest.json"
    if not manifest.exists():
        return {}
    entries = json.loads(manifest.read_text())
    return {
        entry["name"]: ModelInfo.model_validate({**entry, "source": "shipped"})
        for entry in entries
        if (directory / f"{entry['name']}.pt").exists()
    }


def shipped_checkpoint(name: str, directory: Path = SHIPPED_DIR) -> Path | None:
    return directory / f"{name}.pt" if name in shipped_models(directory) else None


def decode_info(raw: bytes | str) -> ModelInfo:
    return ModelInfo.model_validate_json(raw)


def encode_info(info: dict[str, Any]) -> str:
    return ModelInfo.model_validate(info).model_dump_json()
