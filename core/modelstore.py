"""The registry of models (trajectory predictors, forest policies): shipped checkpoints in
`models/`, trained ones in Redis.

Shipped models are files beside the code (`models/<name>.pt`, listed in `models/manifest.json` by
`bench/ship_models.py` through the `trajectory.train` handler, and forest policies in
`models/policies.json` by `bench/train_policies.py` through `policy.train`), so they work right after
`make run`. A training job registers its model in Redis under the owner of the key that submitted
it: the metadata in the hash `ip:models:<owner>` (name -> ModelInfo JSON) and the bytes under
`ip:model:<owner>:<name>`, so every API process and every predictor on every machine sees it at
once, and only that owner does. Names are per owner (two keys may each have a "mine"); a trained
model may not take a shipped model's name, and an owner keeps at most `max_models` of them, counted
in the script that registers one. No torch here: the API lists models from this module.

Predictions travel on two Redis lists: the API pushes a request on `ip:predict` and waits on its
own reply list; any predictor process (`workers.predictor`) pops it, runs the model, and pushes
the answer. Predictors announce themselves in the sorted set `ip:predictors` (score: last beat).
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path
from typing import Any

from core.config import get_settings
from core.jobstore import CHARGE_LUA, MODEL_OVERHEAD_BYTES, PREFIX, lua_with
from schemas.trajectories import ModelInfo

CHECKOUT_MODELS_DIR = Path(__file__).resolve().parents[1] / "models"


def shipped_dir() -> Path:
    """INTERPLAY_MODELS_DIR (the Docker image, installed non-editable), else the checkout's `models/`."""
    return get_settings().models_dir or CHECKOUT_MODELS_DIR


PREDICT_QUEUE = PREFIX + "predict"
PREDICTORS_KEY = PREFIX + "predictors"
REPLY_TTL_S = 60
PREDICTOR_STALE_S = 10.0
"""a predictor whose heartbeat is older than this is gone: the API counts none such as running, and
the others hand its request in flight to a live one"""


REGISTER_SCRIPT = lua_with(
    CHARGE_LUA
    + """
-- KEYS: the owner's models hash, the checkpoint key, the owner's usage hash;
-- ARGV: name, record JSON, checkpoint, max models. Charges the owner what the model stores (and
-- refunds the one it replaces), past its storage quota too: the training it records was admitted.
if redis.call('HEXISTS', KEYS[1], ARGV[1]) == 0 and redis.call('HLEN', KEYS[1]) >= tonumber(ARGV[4]) then
  return 0
end
local charged = @MODEL_OVERHEAD@ + cost(ARGV[3]) + cost(ARGV[1]) + cost(ARGV[2]) + cost(KEYS[2])
local earlier = tonumber(redis.call('HGET', KEYS[3], 'model:' .. ARGV[1]) or '0')
redis.call('SET', KEYS[2], ARGV[3])
redis.call('HSET', KEYS[1], ARGV[1], ARGV[2])
redis.call('HSET', KEYS[3], 'model:' .. ARGV[1], tostring(charged))
redis.call('HINCRBY', KEYS[3], 'stored_bytes', charged - earlier)
return 1
"""
).replace("@MODEL_OVERHEAD@", str(MODEL_OVERHEAD_BYTES))
"""register (or replace) an owner's trained model unless that would take it past its quota (one
script: the count and the write cannot interleave with another registration)"""

DELETE_SCRIPT = lua_with(
    """
-- KEYS: the owner's models hash, the checkpoint key, the owner's usage hash; ARGV: name.
-- Deletes the model and refunds what it was charged (allowed on a full store: it makes room).
if redis.call('HDEL', KEYS[1], ARGV[1]) == 0 then return 0 end
redis.call('UNLINK', KEYS[2])
local charged = tonumber(redis.call('HGET', KEYS[3], 'model:' .. ARGV[1]) or '0')
redis.call('HDEL', KEYS[3], 'model:' .. ARGV[1])
if charged > 0 then redis.call('HINCRBY', KEYS[3], 'stored_bytes', -charged) end
return 1
""",
    "#!lua flags=allow-oom\n",
)


def models_key(owner: str) -> str:
    return f"{PREFIX}models:{owner}"


def checkpoint_key(owner: str, name: str) -> str:
    return f"{PREFIX}model:{owner}:{name}"


def reply_key(request_id: str) -> str:
    return f"{PREFIX}predict:reply:{request_id}"


def processing_key(predictor: str) -> str:
    """The request a predictor is answering (BLMOVEd there from the queue, removed once answered)."""
    return f"{PREFIX}predict:processing:{predictor}"


def retried_key(request_id: str) -> str:
    """Set when a lost predictor's request was handed to another: a request is retried once."""
    return f"{PREFIX}predict:retried:{request_id}"


MANIFESTS = ("manifest.json", "policies.json")
"""trajectory models (`bench/ship_models.py`), forest policies (`bench/train_policies.py`)"""


def shipped_models(directory: Path | None = None) -> dict[str, ModelInfo]:
    """name -> info of every checkpoint in the manifests whose file exists (of `shipped_dir()` unless
    another directory is given)."""
    return _shipped_models(directory or shipped_dir())


@lru_cache
def _shipped_models(directory: Path) -> dict[str, ModelInfo]:
    models: dict[str, ModelInfo] = {}
    for manifest in MANIFESTS:
        path = directory / manifest
        entries = json.loads(path.read_text()) if path.exists() else []
        for entry in entries:
            if (directory / f"{entry['name']}.pt").exists():
                models[entry["name"]] = ModelInfo.model_validate({**entry, "source": "shipped"})
    return models


def shipped_checkpoint(name: str, directory: Path | None = None) -> Path | None:
    directory = directory or shipped_dir()
    return directory / f"{name}.pt" if name in shipped_models(directory) else None


def decode_info(raw: bytes | str) -> ModelInfo:
    return ModelInfo.model_validate_json(raw)


def encode_info(info: dict[str, Any]) -> str:
    """The registry's record: the wire shape plus the owner it never serves."""
    model = ModelInfo.model_validate(info)
    return json.dumps({**model.model_dump(mode="json"), "owner": model.owner})
