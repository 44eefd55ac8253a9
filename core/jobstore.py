"""The job store: Redis is the source of truth for every job (not Celery's result backend).

Layout (all keys under `ip:`):
- `ip:job:{id}`                hash: status, type, input, output, error, progress, metrics, attempt, ...
- `ip:job:{id}:events`         list of JSON events; an event's seq is its 1-based position
- `ip:job:{id}:artifacts`      hash name -> bytes; `ip:job:{id}:artifact_types` name -> content type
- `ip:jobs:{owner}`            sorted set (all scores 0) of "{created_ns:020d}:{id}", newest last,
                               listed by lexicographic range for stable cursor pagination
- `ip:idem:{owner}:{key}`      {"job_id", "body_hash"} of an Idempotency-Key, 24 h
- `ip:workers`                 sorted set of worker names scored by their last heartbeat
- `ip:forest:{id}`             hash: kind, owner, trees_total, preset, name, created_at, and `data`:
                               a density grid (float32, row-major) or tree points (float64 [T, 2])

Every status change is one Lua script, so the API (cancel) and workers (start, finish) never race.
This module imports only redis and the wire schemas: the API (async client) and the workers
(sync client) share it.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping
from datetime import UTC, datetime
from typing import Any

from schemas.jobs import Event, Job, Progress
from schemas.problems import Problem

PREFIX = "ip:"
WORKERS_KEY = PREFIX + "workers"
IDEMPOTENCY_TTL_S = 24 * 3600
JSON_FIELDS = ("input", "output", "error", "progress", "metrics", "metadata", "artifacts")


def job_key(job_id: str) -> str:
    return f"{PREFIX}job:{job_id}"


def events_key(job_id: str) -> str:
    return f"{PREFIX}job:{job_id}:events"


def artifacts_key(job_id: str) -> str:
    return f"{PREFIX}job:{job_id}:artifacts"


def artifact_types_key(job_id: str) -> str:
    return f"{PREFIX}job:{job_id}:artifact_types"


def forest_key(forest_id: str) -> str:
    return f"{PREFIX}forest:{forest_id}"


def forests_key(owner: str) -> str:
    """Set of the forest ids an owner uploaded: its size is the owner's count against `max_forests`."""
    return f"{PREFIX}forests:{owner}"


def index_key(owner: str) -> str:
    return f"{PREFIX}jobs:{owner}"


def idempotency_key(owner: str, key: str) -> str:
    return f"{PREFIX}idem:{owner}:{key}"


def now_iso() -> str:
    return datetime.now(UTC).isoformat()


def dumps(value: Any) -> str:
    # allow_nan=False: a NaN that slipped through must fail loudly here, not corrupt the store
    return json.dumps(value, separators=(",", ":"), allow_nan=False)


def make_event(type_: str, message: str, level: str = "info", data: dict[str, Any] | None = None) -> str:
    return dumps(
        {"created_at": now_iso(), "level": level, "type": type_, "message": message, "data": data or {}}
    )


def decode_job(raw: Mapping[Any, Any], base_url: str = "/v1") -> Job:
    """A job from its hash as Redis returns it (bytes or str keys and values)."""
    fields = {
        (k.decode() if isinstance(k, bytes) else k): (v.decode() if isinstance(v, bytes) else v)
        for k, v in raw.items()
    }
    for name in JSON_FIELDS:
        if name in fields:
            fields[name] = json.loads(fields[name])
    job_id = fields["id"]
    links = {
        "self": f"{base_url}/jobs/{job_id}",
        "cancel": f"{base_url}/jobs/{job_id}/cancel",
        "events": f"{base_url}/jobs/{job_id}/events",
    }
    for name in fields.get("artifacts") or []:
        links[f"artifact:{name}"] = f"{base_url}/jobs/{job_id}/artifacts/{name}"
    return Job(
        id=job_id,
        type=fields["type"],
        status=fields["status"],
        input=fields.get("input") or {},
        output=fields.get("output"),
        error=Problem.model_validate(fields["error"]) if fields.get("error") else None,
        progress=Progress.model_validate(fields.get("progress") or {}),
        metrics=fields.get("metrics") or {},
        metadata=fields.get("metadata"),
        attempt=int(fields.get("attempt", 0)),
        created_at=fields["created_at"],
        started_at=fields.get("started_at") or None,
        completed_at=fields.get("completed_at") or None,
        artifacts=fields.get("artifacts") or [],
        urls=links,
    )


def decode_events(raw_events: list[bytes | str], first_seq: int) -> list[Event]:
    return [Event(seq=first_seq + offset, **json.loads(raw)) for offset, raw in enumerate(raw_events)]


def new_job_fields(
    job_id: str,
    job_type: str,
    input_: dict[str, Any],
    metadata: dict[str, Any] | None,
    owner: str,
    index_member: str,
) -> dict[str, str]:
    return {
        "id": job_id,
        "type": job_type,
        "status": "queued",
        "input": dumps(input_),
        "metadata": dumps(metadata),
        "progress": dumps({"fraction": 0.0, "message": "queued"}),
        "metrics": dumps({}),
        "artifacts": dumps([]),
        "attempt": "0",
        "completions": "0",
        "created_at": now_iso(),
        "owner": owner,
        "index_member": index_member,
    }


def index_member(job_id: str) -> str:
    return f"{time.time_ns():020d}:{job_id}"


# --- status transitions (Lua, atomic) -----------------------------------------------------------

# Create a job and enqueue its Celery message in one step, honouring an Idempotency-Key.
# KEYS: job, events, index, queue, idempotency ('' = none).
# ARGV: claim_json, created_event, index_member, message, ttl_s, then the job's field/value pairs.
# Returns the earlier claim when the key was used before (nothing is written then), else false.
CREATE_SCRIPT = """
if KEYS[5] ~= '' then
  local existing = redis.call('GET', KEYS[5])
  if existing then return existing end
  redis.call('SET', KEYS[5], ARGV[1], 'EX', ARGV[5])
end
redis.call('HSET', KEYS[1], unpack(ARGV, 6))
redis.call('RPUSH', KEYS[2], ARGV[2])
redis.call('ZADD', KEYS[3], 0, ARGV[3])
redis.call('LPUSH', KEYS[4], ARGV[4])
return false
"""

# KEYS: job, events.
# ARGV: now, worker, pid, max_attempts, exhausted_error_json, started_event, failed_event, canceled_event
START_SCRIPT = """
local status = redis.call('HGET', KEYS[1], 'status')
if not status then return {'missing', '0'} end
if status == 'succeeded' or status == 'failed' or status == 'canceled' then return {'finished', status} end
if status == 'canceling' then
  -- cancel was requested while a dead worker held it: it is redelivered only to end here
  redis.call('HSET', KEYS[1], 'status', 'canceled', 'completed_at', ARGV[1])
  redis.call('RPUSH', KEYS[2], ARGV[8])
  return {'canceled', '0'}
end
local attempt = tonumber(redis.call('HGET', KEYS[1], 'attempt') or '0')
if attempt >= tonumber(ARGV[4]) then
  redis.call('HSET', KEYS[1], 'status', 'failed', 'error', ARGV[5], 'completed_at', ARGV[1])
  redis.call('RPUSH', KEYS[2], ARGV[7])
  return {'exhausted', tostring(attempt)}
end
attempt = attempt + 1
redis.call('HSET', KEYS[1], 'status', 'running', 'attempt', tostring(attempt), 'started_at', ARGV[1],
           'worker', ARGV[2], 'worker_pid', ARGV[3])
redis.call('RPUSH', KEYS[2], ARGV[6])
return {'run', tostring(attempt)}
"""

# KEYS: job, events.
# ARGV: status, output_json, error_json, now, event_json, attempt, final_fraction ('' = keep it)
FINISH_SCRIPT = """
local status = redis.call('HGET', KEYS[1], 'status')
if status ~= 'running' and status ~= 'canceling' then return 0 end
if redis.call('HGET', KEYS[1], 'attempt') ~= ARGV[6] then return 0 end
local progress = cjson.decode(redis.call('HGET', KEYS[1], 'progress') or '{}')
progress['message'] = ARGV[1]
if ARGV[7] ~= '' then progress['fraction'] = tonumber(ARGV[7]) end
redis.call('HSET', KEYS[1], 'status', ARGV[1], 'completed_at', ARGV[4], 'progress', cjson.encode(progress))
if ARGV[2] ~= '' then redis.call('HSET', KEYS[1], 'output', ARGV[2]) end
if ARGV[3] ~= '' then redis.call('HSET', KEYS[1], 'error', ARGV[3]) end
redis.call('HINCRBY', KEYS[1], 'completions', 1)
redis.call('RPUSH', KEYS[2], ARGV[5])
return 1
"""

# KEYS: job, events. ARGV: progress_json, metrics_json, event_json ('' = none), attempt
PROGRESS_SCRIPT = """
local status = redis.call('HGET', KEYS[1], 'status')
if status ~= 'running' and status ~= 'canceling' then return status or 'missing' end
if redis.call('HGET', KEYS[1], 'attempt') ~= ARGV[4] then return 'stale' end
redis.call('HSET', KEYS[1], 'progress', ARGV[1], 'metrics', ARGV[2])
if ARGV[3] ~= '' then redis.call('RPUSH', KEYS[2], ARGV[3]) end
return status
"""

# KEYS: job, events. ARGV: event_json, attempt. Only the current attempt of a live job may log.
LOG_SCRIPT = """
local status = redis.call('HGET', KEYS[1], 'status')
if status ~= 'running' and status ~= 'canceling' then return 0 end
if redis.call('HGET', KEYS[1], 'attempt') ~= ARGV[2] then return 0 end
redis.call('RPUSH', KEYS[2], ARGV[1])
return 1
"""

# KEYS: job, events. ARGV: now, canceled_event, canceling_event
CANCEL_SCRIPT = """
local status = redis.call('HGET', KEYS[1], 'status')
if not status then return 'missing' end
if status == 'queued' then
  redis.call('HSET', KEYS[1], 'status', 'canceled', 'completed_at', ARGV[1])
  redis.call('RPUSH', KEYS[2], ARGV[2])
  return 'canceled'
end
if status == 'running' then
  redis.call('HSET', KEYS[1], 'status', 'canceling')
  redis.call('RPUSH', KEYS[2], ARGV[3])
  return 'canceling'
end
return status
"""

# KEYS: job, events, artifacts, artifact_types, index. ARGV: index_member
DELETE_SCRIPT = """
local status = redis.call('HGET', KEYS[1], 'status')
if not status then return 'missing' end
if status ~= 'succeeded' and status ~= 'failed' and status ~= 'canceled' then return status end
redis.call('DEL', KEYS[1], KEYS[2], KEYS[3], KEYS[4])
redis.call('ZREM', KEYS[5], ARGV[1])
return 'deleted'
"""

# KEYS: job, artifacts, artifact_types. ARGV: name, content_type, data
ARTIFACT_SCRIPT = """
if redis.call('EXISTS', KEYS[1]) == 0 then return 0 end
redis.call('HSET', KEYS[2], ARGV[1], ARGV[3])
redis.call('HSET', KEYS[3], ARGV[1], ARGV[2])
local names = cjson.decode(redis.call('HGET', KEYS[1], 'artifacts') or '[]')
local seen = false
for _, existing in ipairs(names) do if existing == ARGV[1] then seen = true end end
if not seen then
  table.insert(names, ARGV[1])
  redis.call('HSET', KEYS[1], 'artifacts', cjson.encode(names))
end
return 1
"""
