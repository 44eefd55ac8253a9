"""The registry of models (trajectory predictors, forest policies): shipped checkpoints in
`models/`, trained ones in Redis.

Shipped models are files beside the code (`models/<name>.pt`, listed in `models/manifest.json` by
`bench/ship_models.py` through the `trajectory.train` handler, and forest policies in
`models/policies.json` by `bench/train_policies.py` through `policy.train`), so they work right after
`make run`. A `trajectory.train` job registers its best checkpoint in Redis: the metadata in the
hash `ip:models` (name -> ModelInfo JSON) and the bytes under `ip:model:<name>`, so every API
process and every predictor on every machine sees it at once. A trained model may not take a
shipped model's name, nor another key's: each trained model has the owner of the key whose job
trained it, and only that key sees it (`visible`). No torch here: the API lists models from this module.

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


REGISTER_SCRIPT = """
-- KEYS: models hash, checkpoint key; ARGV: name, record JSON, owner ('' for none), checkpoint bytes
local existing = redis.call('HGET', KEYS[1], ARGV[1])
if existing then
  local previous = cjson.decode(existing)['owner']
  if previous == nil or previous == cjson.null then previous = '' end
  if previous ~= ARGV[3] then return 0 end
end
redis.call('SET', KEYS[2], ARGV[4])
redis.call('HSET', KEYS[1], ARGV[1], ARGV[2])
return 1
"""
"""register a trained model unless its name is another owner's (one script: the check and the write
cannot interleave with another registration)"""


def checkpoint_key(name: str) -> str:
    return f"{PREFIX}model:{name}"


def reply_key(request_id: str) -> str:
    return f"{PREFIX}predict:reply:{request_id}"


MANIFESTS = ("manifest.json", "policies.json")
"""trajectory models (`bench/ship_models.py`), forest policies (`bench/train_policies.py`)"""


@lru_cache
def shipped_models(directory: Path = SHIPPED_DIR) -> dict[str, ModelInfo]:
    """name -> info of every checkpoint in the manifests whose file exists."""
    models: dict[str, ModelInfo] = {}
    for manifest in MANIFESTS:
        path = directory / manifest
        entries = json.loads(path.read_text()) if path.exists() else []
        for entry in entries:
            if (directory / f"{entry['name']}.pt").exists():
                models[entry["name"]] = ModelInfo.model_validate({**entry, "source": "shipped"})
    return models


def shipped_checkpoint(name: str, directory: Path = SHIPPED_DIR) -> Path | None:
    return directory / f"{name}.pt" if name in shipped_models(directory) else None


def decode_info(raw: bytes | str) -> ModelInfo:
    return ModelInfo.model_validate_json(raw)


def encode_info(info: dict[str, Any]) -> str:
    """The registry's record: the wire shape plus the owner it never serves."""
    model = ModelInfo.model_validate(info)
    return json.dumps({**model.model_dump(mode="json"), "owner": model.owner})


def visible(info: ModelInfo, owner: str) -> bool:
    """Whether a caller may list and use a model: shipped ones and its own trained ones (a model
    registered before models had owners stays visible to every key, and read-only: only its owner
    may replace or delete a model)."""
    return info.source == "shipped" or info.owner is None or info.owner == owner
