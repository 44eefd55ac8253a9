"""The job store: Redis is the source of truth for every job (not Celery's result backend).

Layout (all keys under `ip:`):
- `ip:job:{id}`                hash: status, type, error, progress, metrics, attempt, owner, ... (small:
                               what polling and listing read)
- `ip:job:{id}:input`, `ip:job:{id}:output`   the job's input and output JSON (big; read by GET)
- `ip:job:{id}:events`         list of JSON events; an event's seq is its 1-based position
- `ip:job:{id}:artifacts`      hash name -> bytes; `ip:job:{id}:artifact_types` name -> content type
- `ip:jobs:{owner}`            sorted set (all scores 0) of "{created_ns:020d}:{id}", newest last,
                               listed by lexicographic range for stable cursor pagination
- `ip:active:{owner}`          set of the owner's queued and running job ids (the active-jobs quota)
- `ip:rate:{owner}`            hash tokens, at: the owner's submit token bucket
- `ip:usage:{owner}`           hash artifact_bytes: what the owner's artifacts hold
- `ip:expiry`                  sorted set of finished job ids scored by when they are deleted
- `ip:idem:{owner}:{key}`      {"job_id", "body_hash"} of an Idempotency-Key, 24 h
- `ip:workers`                 sorted set of worker names scored by their last heartbeat
- `ip:forest:{id}`             hash: kind, owner, trees_total, preset, name, created_at, and `data`:
                               a density grid (float32, row-major) or tree points (float64 [T, 2])

Every status change is one Lua script, so the API (cancel) and workers (start, finish) never race,
and the quotas are counted in the same scripts that change what they count. A job that ends is
scheduled for deletion `retention_s` later (`SWEEP_SCRIPT`, run by the API).
This module imports only redis and the wire schemas: the API (async client) and the workers
(sync client) share it.

Over 400 lines on purpose: one Redis layout and the Lua scripts that keep it consistent, which a
change must read together.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping
from datetime import UTC, datetime
from typing import Any

from schemas.jobs import Event, Job, JobSummary, Progress
from schemas.problems import Problem

PREFIX = "ip:"
WORKERS_KEY = PREFIX + "workers"
RUNNING_KEY = PREFIX + "running"
FINISHED_KEY = PREFIX + "stats:finished"
"""hash `type:status` -> jobs ended so (every path that ends a job counts it): `/metrics`' outcomes"""
"""set of the ids of running and canceling jobs: what the reaper looks through for a lost worker's"""
EXPIRY_KEY = PREFIX + "expiry"
QUEUE_TIERS = ((4, 3), (20, 6), (100, 9))
"""(active jobs of the owner at submit, from which its message goes to this Celery priority):
below 4 the default list (priority 0, taken first); kombu's Redis transport keeps priorities
3, 6 and 9 in lists named `<queue>\x06\x16<priority>` and its workers pop them in that order"""
KOMBU_PRIORITY_SEP = "\x06\x16"


def priority_queues(queue: str) -> list[str]:
    """The lists of `queue`'s lower priorities, in `QUEUE_TIERS` order."""
    return [f"{queue}{KOMBU_PRIORITY_SEP}{priority}" for _, priority in QUEUE_TIERS]


IDEMPOTENCY_TTL_S = 24 * 3600
JSON_FIELDS = ("input", "output", "error", "progress", "metrics", "metadata", "artifacts")


def job_key(job_id: str) -> str:
    return f"{PREFIX}job:{job_id}"


def input_key(job_id: str) -> str:
    return f"{PREFIX}job:{job_id}:input"


def output_key(job_id: str) -> str:
    return f"{PREFIX}job:{job_id}:output"


def active_key(owner: str) -> str:
    return f"{PREFIX}active:{owner}"


def rate_key(owner: str) -> str:
    return f"{PREFIX}rate:{owner}"


def upload_rate_key(owner: str) -> str:
    return f"{PREFIX}rate:{owner}:uploads"


def usage_key(owner: str) -> str:
    return f"{PREFIX}usage:{owner}"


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


def _fields(raw: Mapping[Any, Any]) -> dict[str, Any]:
    fields = {
        (k.decode() if isinstance(k, bytes) else k): (v.decode() if isinstance(v, bytes) else v)
        for k, v in raw.items()
    }
    for name in JSON_FIELDS:
        if name in fields:
            fields[name] = json.loads(fields[name])
    return fields


def _links(job_id: str, artifacts: list[str], base_url: str) -> dict[str, str]:
    links = {
        "self": f"{base_url}/jobs/{job_id}",
        "cancel": f"{base_url}/jobs/{job_id}/cancel",
        "events": f"{base_url}/jobs/{job_id}/events",
    }
    for name in artifacts:
        links[f"artifact:{name}"] = f"{base_url}/jobs/{job_id}/artifacts/{name}"
    return links


def _summary_fields(fields: dict[str, Any], base_url: str) -> dict[str, Any]:
    job_id = fields["id"]
    return {
        "id": job_id,
        "type": fields["type"],
        "status": fields["status"],
        "error": Problem.model_validate(fields["error"]) if fields.get("error") else None,
        "progress": Progress.model_validate(fields.get("progress") or {}),
        "metrics": fields.get("metrics") or {},
        "metadata": fields.get("metadata"),
        "attempt": int(fields.get("attempt", 0)),
        "created_at": fields["created_at"],
        "started_at": fields.get("started_at") or None,
        "completed_at": fields.get("completed_at") or None,
        "artifacts": fields.get("artifacts") or [],
        "urls": _links(job_id, fields.get("artifacts") or [], base_url),
    }


def decode_summary(raw: Mapping[Any, Any], base_url: str = "/v1") -> JobSummary:
    """A listing's entry from the job's status hash alone (no input, no output)."""
    return JobSummary(**_summary_fields(_fields(raw), base_url))


def decode_job(
    raw: Mapping[Any, Any],
    input_json: bytes | str | None = None,
    output_json: bytes | str | None = None,
    base_url: str = "/v1",
) -> Job:
    """A job from its status hash and its input and output keys, as Redis returns them (bytes or
    str); a hash that still holds `input`/`output` (an older layout) is read as well."""
    fields = _fields(raw)
    return Job(
        **_summary_fields(fields, base_url),
        input=json.loads(input_json) if input_json else (fields.get("input") or {}),
        output=json.loads(output_json) if output_json else fields.get("output"),
    )


def splice_job_json(
    raw: Mapping[Any, Any], input_json: bytes | None, output_json: bytes | None, base_url: str = "/v1"
) -> bytes:
    """The job as the API serves it, from its status hash with its input and output spliced in as
    stored: a job of many MB is never parsed and re-serialised (what the stored JSON holds was
    validated at submit and at finish)."""
    head = decode_summary(raw, base_url).model_dump_json().encode()
    input_part = input_json or _raw_field(raw, "input") or b"{}"
    output_part = output_json or _raw_field(raw, "output") or b"null"
    return head[:-1] + b',"input":' + input_part + b',"output":' + output_part + b"}"


def _raw_field(raw: Mapping[Any, Any], name: str) -> bytes | None:
    """A field of a status hash as Redis returns it (bytes keys) or as written (str keys)."""
    value = raw.get(name.encode(), raw.get(name))
    return value.encode() if isinstance(value, str) else value


def decode_events(raw_events: list[bytes | str], first_seq: int) -> list[Event]:
    return [Event(seq=first_seq + offset, **json.loads(raw)) for offset, raw in enumerate(raw_events)]


def new_job_fields(
    job_id: str,
    job_type: str,
    metadata: dict[str, Any] | None,
    owner: str,
    index_member: str,
    retention_s: int,
    request_id: str | None = None,
) -> dict[str, str]:
    """The status hash of a new job (its input goes to `input_key`); `request_id`: the X-Request-ID
    of the request that created it, which its worker logs with every line."""
    fields = {
        "id": job_id,
        "type": job_type,
        "status": "queued",
        "metadata": dumps(metadata),
        "progress": dumps({"fraction": 0.0, "message": "queued"}),
        "metrics": dumps({}),
        "artifacts": dumps([]),
        "attempt": "0",
        "completions": "0",
        "created_at": now_iso(),
        "owner": owner,
        "index_member": index_member,
        "retention_s": str(retention_s),
    }
    if request_id:
        fields["request_id"] = request_id
    return fields


def index_member(job_id: str) -> str:
    return f"{time.time_ns():020d}:{job_id}"


# --- status transitions (Lua, atomic) -----------------------------------------------------------

ENTRY_BYTES = 64
"""what Redis spends per stored element besides its bytes (key or field name's entry, object header)"""
JOB_OVERHEAD_BYTES = 1024
"""what a job's keys cost beyond their contents: six keys, its index, active-set and expiry entries"""
FOREST_OVERHEAD_BYTES = 256
MODEL_OVERHEAD_BYTES = 256

# What an owner stores is charged in the script that stores it, at what Redis spends on it
# (docs/tenancy.md): a value costs its allocation (jemalloc's size class of its bytes and header:
# four classes per doubling, so up to 25% above its length) plus ENTRY_BYTES. A job keeps its
# running total in its `charged` field, refunded whole when the job is deleted.
CHARGE_LUA = """
local PREFIX = '@PREFIX@'
local function alloc(n)
  if n <= 16 then return 16 end
  local k = 16
  while k * 2 < n do k = k * 2 end
  local step = math.max(16, k / 4)
  return math.ceil(n / step) * step
end
local function cost(value) return alloc(string.len(value) + 16) + @ENTRY@ end
-- what hash fields cost: the field/value pairs of `t` from index `first` on
local function fields_cost(t, first)
  local total = 0
  for i = first, #t, 2 do total = total + cost(t[i]) + alloc(string.len(t[i + 1]) + 16) end
  return total
end
local function usage_of(owner) return PREFIX .. 'usage:' .. owner end
local function charge_owner(owner, bytes)
  if bytes ~= 0 then redis.call('HINCRBY', usage_of(owner), 'stored_bytes', bytes) end
end
local function stored_of(owner)
  return tonumber(redis.call('HGET', usage_of(owner), 'stored_bytes') or '0')
end
"""

# Shared by the scripts below; keys built here from the job's own hash (its id and owner), so every
# transition to a finished status releases the active-jobs slot and schedules the deletion in the
# same step, wherever it happens (a worker's finish, a cancel, an exhausted retry); and every write
# for a job charges its owner (`charge`, `set_fields`, `push_event`).
_LUA_HELPERS = (
    CHARGE_LUA
    + """
local function charge(job_key, bytes)
  if bytes == 0 then return end
  if redis.call('HEXISTS', job_key, 'charged') == 0 then
    -- a job stored before every byte was charged: its owner was charged its input and output
    redis.call('HSET', job_key, 'charged', tostring(
      redis.call('STRLEN', job_key .. ':input') + redis.call('STRLEN', job_key .. ':output')))
  end
  redis.call('HINCRBY', job_key, 'charged', bytes)
  charge_owner(redis.call('HGET', job_key, 'owner') or '', bytes)
end
-- HSET field/value pairs (a table) on the job's hash, charging what they add or replace
local function set_fields(job_key, pairs_)
  local delta = 0
  for i = 1, #pairs_, 2 do
    local old = redis.call('HSTRLEN', job_key, pairs_[i])
    if redis.call('HEXISTS', job_key, pairs_[i]) == 1 then delta = delta - alloc(old + 16)
    else delta = delta + cost(pairs_[i]) end
    delta = delta + alloc(string.len(pairs_[i + 1]) + 16)
  end
  redis.call('HSET', job_key, unpack(pairs_))
  charge(job_key, delta)
end
-- an event is a list element, packed with its neighbours (a listpack): its bytes and a header,
-- rounded to an allocation class, but no entry of its own
local function push_event(job_key, event)
  redis.call('RPUSH', job_key .. ':events', event)
  charge(job_key, alloc(string.len(event) + 8))
end
-- Whether the worker running this job has not beaten since `lost_before`. One not in the registry
-- is not taken for lost: it may not have beaten yet, and the reaper removes a lost worker only
-- after requeuing its jobs.
local function worker_lost(job_key, lost_before)
  if not lost_before or lost_before == '' then return false end
  local worker = redis.call('HGET', job_key, 'worker')
  if not worker then return false end
  local beat = redis.call('ZSCORE', PREFIX .. 'workers', worker)
  return beat ~= false and beat ~= nil and tonumber(beat) < tonumber(lost_before)
end
local function ended(job_key)
  local fields = redis.call('HMGET', job_key, 'id', 'owner', 'retention_s', 'type', 'status')
  if not fields[1] then return end
  redis.call('HINCRBY', PREFIX .. 'stats:finished', (fields[4] or '') .. ':' .. (fields[5] or ''), 1)
  redis.call('SREM', PREFIX .. 'active:' .. (fields[2] or ''), fields[1])
  redis.call('SREM', PREFIX .. 'running', fields[1])
  local now = tonumber(redis.call('TIME')[1])
  redis.call('ZADD', PREFIX .. 'expiry', now + tonumber(fields[3] or '604800'), fields[1])
end
-- The owner's submit limits: its token bucket (refilled at `rate` a second up to `burst`, on
-- Redis's clock) and its active jobs. Returns the refusal and its detail, or nil with the tokens
-- left and the time (for the caller that then spends one).
local function submit_limits(bucket_key, active_key, max_active, rate, burst)
  local clock = redis.call('TIME')
  local now = tonumber(clock[1]) + tonumber(clock[2]) / 1000000
  local bucket = redis.call('HMGET', bucket_key, 'tokens', 'at')
  local elapsed = math.max(0, now - (tonumber(bucket[2]) or now))
  local tokens = math.min(burst, (tonumber(bucket[1]) or burst) + elapsed * rate)
  if tokens < 1 then return 'rate', tostring((1 - tokens) / rate) end
  local active = redis.call('SCARD', active_key)
  if active >= max_active then return 'active', tostring(active) end
  return nil, tokens, now, active
end
local function spend_token(bucket_key, tokens, now, rate, burst)
  redis.call('HSET', bucket_key, 'tokens', tostring(tokens - 1), 'at', tostring(now))
  redis.call('EXPIRE', bucket_key, math.ceil(burst / rate) + 60)
end
local function delete_job(job_id)
  local job_key = PREFIX .. 'job:' .. job_id
  local fields = redis.call('HMGET', job_key, 'owner', 'index_member', 'charged', 'idempotency_key')
  local owner = fields[1] or ''
  local artifacts = job_key .. ':artifacts'
  local artifact_bytes = 0
  for _, name in ipairs(redis.call('HKEYS', artifacts)) do
    artifact_bytes = artifact_bytes + redis.call('HSTRLEN', artifacts, name)
  end
  -- a job stored before every byte was charged was charged its input and output only
  local refund = tonumber(fields[3] or '') or
    (redis.call('STRLEN', job_key .. ':input') + redis.call('STRLEN', job_key .. ':output'))
  -- deletions first: they are allowed on a full store, and they make the room
  redis.call('UNLINK', job_key, job_key .. ':events', artifacts, job_key .. ':artifact_types',
             job_key .. ':input', job_key .. ':output')
  if fields[4] and fields[4] ~= '' then
    -- the claim goes with its job; once expired, the key may name a newer job's claim: kept
    local claim = redis.call('GET', fields[4])
    if claim and cjson.decode(claim)['job_id'] == job_id then redis.call('UNLINK', fields[4]) end
  end
  if fields[2] then redis.call('ZREM', PREFIX .. 'jobs:' .. owner, fields[2]) end
  redis.call('SREM', PREFIX .. 'active:' .. owner, job_id)
  redis.call('SREM', PREFIX .. 'running', job_id)
  redis.call('ZREM', PREFIX .. 'expiry', job_id)
  if artifact_bytes > 0 then redis.call('HINCRBY', usage_of(owner), 'artifact_bytes', -artifact_bytes) end
  charge_owner(owner, -refund)
end
"""
)


def _lua(body: str, allow_oom: bool = False) -> str:
    """A script with the shared helpers; `allow_oom` for those that must work on a full store
    (cancel, delete, sweep: they write a few bytes or free memory)."""
    shebang = "#!lua flags=allow-oom\n" if allow_oom else ""
    return lua_with(_LUA_HELPERS + body, shebang)


def lua_with(source: str, shebang: str = "") -> str:
    """`source` (which may start with CHARGE_LUA) with the layout's constants filled in."""
    return (shebang + source).replace("@PREFIX@", PREFIX).replace("@ENTRY@", str(ENTRY_BYTES))


# Create a job and enqueue its Celery message in one step, honouring an Idempotency-Key, the
# owner's submit rate (a token bucket on Redis's clock), its cap on active jobs and its storage
# quota, which the job is charged against for everything it writes now (input, status hash,
# message, event, index entries, the idempotency claim). The message goes to the queue's priority
# list for how many jobs its owner has active (`QUEUE_TIERS`): an owner's first few jobs run ahead of
# another owner's backlog, so one key's flood of jobs does not delay everyone else's (workers take
# the lists in priority order). A submit refused for storage still spends its token.
# KEYS: job, events, index, queue, idempotency ('' = none), input, active set, rate bucket, then the
#       queue's three lower-priority lists, then the owner's usage hash.
# ARGV: claim_json, created_event, index_member, message, idempotency_ttl_s, input_json, job_id,
#       max_active, rate_per_s, burst, the three tiers' active counts, max_stored_bytes, then the
#       job's field/value pairs.
# Returns {'exists', earlier claim} | {'rate', seconds until a token} | {'active', count} |
#         {'storage', bytes stored} | {'created', ''}.
CREATE_SCRIPT = _lua("""
if KEYS[5] ~= '' then
  local existing = redis.call('GET', KEYS[5])
  if existing then return {'exists', existing} end
end
local rate, burst = tonumber(ARGV[9]), tonumber(ARGV[10])
local refused, tokens, now, active = submit_limits(KEYS[8], KEYS[7], tonumber(ARGV[8]), rate, burst)
if refused then return {refused, tokens} end
local fields = {unpack(ARGV, 15)}
if KEYS[5] ~= '' then
  table.insert(fields, 'idempotency_key'); table.insert(fields, KEYS[5])
end
-- overhead, input, message, created event, index member (twice: a sorted set), active-set entry
local charged = @JOB_OVERHEAD@ + cost(ARGV[6]) + cost(ARGV[4]) + alloc(string.len(ARGV[2]) + 8)
  + 2 * cost(ARGV[3]) + cost(ARGV[7])
if KEYS[5] ~= '' then charged = charged + cost(KEYS[5]) + cost(ARGV[1]) end
charged = charged + fields_cost(fields, 1)
charged = charged + cost('charged') + alloc(32)
local stored = tonumber(redis.call('HGET', KEYS[12], 'stored_bytes') or '0')
spend_token(KEYS[8], tokens, now, rate, burst)
if stored + charged > tonumber(ARGV[14]) then return {'storage', tostring(stored)} end
redis.call('HINCRBY', KEYS[12], 'stored_bytes', charged)
if KEYS[5] ~= '' then redis.call('SET', KEYS[5], ARGV[1], 'EX', ARGV[5]) end
redis.call('HSET', KEYS[1], 'charged', tostring(charged), unpack(fields))
redis.call('SET', KEYS[6], ARGV[6])
redis.call('RPUSH', KEYS[2], ARGV[2])
redis.call('ZADD', KEYS[3], 0, ARGV[3])
redis.call('SADD', KEYS[7], ARGV[7])
local queue = KEYS[4]
for tier = 3, 1, -1 do
  if active >= tonumber(ARGV[10 + tier]) then queue = KEYS[8 + tier]; break end
end
redis.call('LPUSH', queue, ARGV[4])
return {'created', ''}
""").replace("@JOB_OVERHEAD@", str(JOB_OVERHEAD_BYTES))

# What CREATE_SCRIPT would say of the owner's next submit, without writing: the API asks before it
# reads a request's body, so a flood past the limits costs one round trip per request, not a parse.
# KEYS: active set, rate bucket. ARGV: max_active, rate_per_s, burst.
# Returns {'rate', seconds until a token} | {'active', count} | {'ok', ''}.
SUBMIT_PEEK_SCRIPT = _lua("""
local max_active, rate, burst = tonumber(ARGV[1]), tonumber(ARGV[2]), tonumber(ARGV[3])
local refused, detail = submit_limits(KEYS[2], KEYS[1], max_active, rate, burst)
if refused then return {refused, detail} end
return {'ok', ''}
""")

# One token of a bucket, outside a create: a submit refused after its body was read (too large,
# invalid) spends one as a created one does, so a flood of bad bodies is held to the key's rate;
# an upload spends one of the owner's upload bucket before its body is read.
# KEYS: the bucket. ARGV: rate_per_s, burst.
# Returns {'ok', ''} having spent one, or {'rate', seconds until one} when none was left.
TAKE_TOKEN_SCRIPT = _lua("""
local rate, burst = tonumber(ARGV[1]), tonumber(ARGV[2])
local refused, tokens, now = submit_limits(KEYS[1], KEYS[1] .. ':none', math.huge, rate, burst)
if refused then return {refused, tokens} end
spend_token(KEYS[1], tokens, now, rate, burst)
return {'ok', ''}
""")

# KEYS: job, events.
# ARGV: now, worker, pid, max_attempts, exhausted_error_json, started_event, failed_event, canceled_event
START_SCRIPT = _lua("""
local status = redis.call('HGET', KEYS[1], 'status')
if not status then return {'missing', '0'} end
if status == 'succeeded' or status == 'failed' or status == 'canceled' then return {'finished', status} end
if status == 'canceling' then
  -- cancel was requested while a dead worker held it: it is redelivered only to end here
  set_fields(KEYS[1], {'status', 'canceled', 'completed_at', ARGV[1]})
  push_event(KEYS[1], ARGV[8])
  ended(KEYS[1])
  return {'canceled', '0'}
end
local attempt = tonumber(redis.call('HGET', KEYS[1], 'attempt') or '0')
if attempt >= tonumber(ARGV[4]) then
  set_fields(KEYS[1], {'status', 'failed', 'error', ARGV[5], 'completed_at', ARGV[1]})
  push_event(KEYS[1], ARGV[7])
  ended(KEYS[1])
  return {'exhausted', tostring(attempt)}
end
attempt = attempt + 1
set_fields(KEYS[1], {'status', 'running', 'attempt', tostring(attempt), 'started_at', ARGV[1],
                     'worker', ARGV[2], 'worker_pid', ARGV[3]})
redis.call('SADD', PREFIX .. 'running', redis.call('HGET', KEYS[1], 'id'))
push_event(KEYS[1], ARGV[6])
return {'run', tostring(attempt)}
""")

# The result of an admitted job is always recorded, past its owner's quota too (never lost work):
# it is charged, and the owner's next submit is refused until it makes room.
# KEYS: job, events, output.
# ARGV: status, output_json, error_json, now, event_json, attempt, final_fraction ('' = keep it)
FINISH_SCRIPT = _lua("""
local status = redis.call('HGET', KEYS[1], 'status')
if status ~= 'running' and status ~= 'canceling' then return 0 end
if redis.call('HGET', KEYS[1], 'attempt') ~= ARGV[6] then return 0 end
local progress = cjson.decode(redis.call('HGET', KEYS[1], 'progress') or '{}')
progress['message'] = ARGV[1]
if ARGV[7] ~= '' then progress['fraction'] = tonumber(ARGV[7]) end
set_fields(KEYS[1], {'status', ARGV[1], 'completed_at', ARGV[4], 'progress', cjson.encode(progress)})
if ARGV[2] ~= '' then
  redis.call('SET', KEYS[3], ARGV[2])
  charge(KEYS[1], cost(ARGV[2]))
end
if ARGV[3] ~= '' then set_fields(KEYS[1], {'error', ARGV[3]}) end
redis.call('HINCRBY', KEYS[1], 'completions', 1)
push_event(KEYS[1], ARGV[5])
ended(KEYS[1])
return 1
""")

# KEYS: job, events. ARGV: progress_json, metrics_json, event_json ('' = none), attempt
PROGRESS_SCRIPT = _lua("""
local status = redis.call('HGET', KEYS[1], 'status')
if status ~= 'running' and status ~= 'canceling' then return status or 'missing' end
if redis.call('HGET', KEYS[1], 'attempt') ~= ARGV[4] then return 'stale' end
set_fields(KEYS[1], {'progress', ARGV[1], 'metrics', ARGV[2]})
if ARGV[3] ~= '' then push_event(KEYS[1], ARGV[3]) end
return status
""")

# A lost worker's job back to its queue (`WorkerStore.requeue_lost`), or ended if it was being canceled.
# KEYS: job, events, kombu's unacked hash, its index, the job's queue.
# ARGV: job_id, lost worker, message ('' = none left), requeued_event, now, canceled_event,
#       lost_error_json, failed_event (for a job whose message is gone: it could not run again).
REQUEUE_LOST_SCRIPT = _lua(
    allow_oom=True,
    body="""
local fields = redis.call('HMGET', KEYS[1], 'status', 'worker')
if (fields[1] ~= 'running' and fields[1] ~= 'canceling') or fields[2] ~= ARGV[2] then return 'skipped' end
local restored = 0
if ARGV[3] ~= '' and redis.call('HDEL', KEYS[3], ARGV[1]) == 1 then
  redis.call('ZREM', KEYS[4], ARGV[1])
  restored = 1
end
if fields[1] == 'canceling' then
  set_fields(KEYS[1], {'status', 'canceled', 'completed_at', ARGV[5]})
  push_event(KEYS[1], ARGV[6])
  ended(KEYS[1])
  return 'canceled'
end
if restored == 0 then
  set_fields(KEYS[1], {'status', 'failed', 'error', ARGV[7], 'completed_at', ARGV[5]})
  push_event(KEYS[1], ARGV[8])
  ended(KEYS[1])
  return 'failed'
end
-- next in line (kombu pops the right end): the job waited already
redis.call('RPUSH', KEYS[5], ARGV[3])
set_fields(KEYS[1], {'status', 'queued'})
redis.call('SREM', PREFIX .. 'running', ARGV[1])
push_event(KEYS[1], ARGV[4])
return 'requeued'
""",
)

# KEYS: job, events. ARGV: event_json, attempt. Only the current attempt of a live job may log.
LOG_SCRIPT = _lua("""
local status = redis.call('HGET', KEYS[1], 'status')
if status ~= 'running' and status ~= 'canceling' then return 0 end
if redis.call('HGET', KEYS[1], 'attempt') ~= ARGV[2] then return 0 end
push_event(KEYS[1], ARGV[1])
return 1
""")

# KEYS: job, events. ARGV: now, canceled_event, canceling_event, lost_before (a heartbeat older than
# this, on the workers' clock, is a lost worker's), lost_event.
CANCEL_SCRIPT = _lua(
    allow_oom=True,
    body="""
local status = redis.call('HGET', KEYS[1], 'status')
if not status then return 'missing' end
if (status == 'running' or status == 'canceling') and worker_lost(KEYS[1], ARGV[4]) then
  -- nobody would see the request: ended here (a redelivered message finds it canceled)
  set_fields(KEYS[1], {'status', 'canceled', 'completed_at', ARGV[1]})
  push_event(KEYS[1], ARGV[5])
  ended(KEYS[1])
  return 'canceled'
end
if status == 'queued' then
  set_fields(KEYS[1], {'status', 'canceled', 'completed_at', ARGV[1]})
  push_event(KEYS[1], ARGV[2])
  ended(KEYS[1])
  return 'canceled'
end
if status == 'running' then
  set_fields(KEYS[1], {'status', 'canceling'})
  push_event(KEYS[1], ARGV[3])
  return 'canceling'
end
return status
""",
)

# KEYS: job. ARGV: job_id, lost_before. Deletes a finished job, or one whose worker is lost, with
# everything it holds.
DELETE_SCRIPT = _lua(
    allow_oom=True,
    body="""
local status = redis.call('HGET', KEYS[1], 'status')
if not status then return 'missing' end
local lost = (status == 'running' or status == 'canceling') and worker_lost(KEYS[1], ARGV[2])
if status ~= 'succeeded' and status ~= 'failed' and status ~= 'canceled' and not lost then return status end
delete_job(ARGV[1])
return 'deleted'
""",
)

# ARGV: job_id. Deletes a job whatever its status, with everything it holds (`core.purge`).
PURGE_JOB_SCRIPT = _lua(
    allow_oom=True,
    body="""
delete_job(ARGV[1])
return 1
""",
)

# ARGV: at most this many. Deletes the finished jobs whose retention has passed; returns how many.
SWEEP_SCRIPT = _lua(
    allow_oom=True,
    body="""
local now = tonumber(redis.call('TIME')[1])
local due = redis.call('ZRANGEBYSCORE', PREFIX .. 'expiry', '-inf', now, 'LIMIT', 0, tonumber(ARGV[1]))
for _, job_id in ipairs(due) do delete_job(job_id) end
return #due
""",
)

# KEYS: job, artifacts, artifact_types. ARGV: name, content_type, data, max_owner_artifact_bytes,
# refused_event, max_owner_stored_bytes.
# Counts the bytes against the owner's artifact quota and its storage quota; past either the
# artifact is dropped with a warning event (-1), and the job goes on.
ARTIFACT_SCRIPT = _lua("""
if redis.call('EXISTS', KEYS[1]) == 0 then return 0 end
local owner = redis.call('HGET', KEYS[1], 'owner') or ''
local old = redis.call('HSTRLEN', KEYS[2], ARGV[1])
local delta = string.len(ARGV[3]) - old
local charged = alloc(string.len(ARGV[3]) + 16) + alloc(string.len(ARGV[2]) + 16)
if redis.call('HEXISTS', KEYS[2], ARGV[1]) == 1 then
  charged = charged - alloc(old + 16) - alloc(redis.call('HSTRLEN', KEYS[3], ARGV[1]) + 16)
else
  charged = charged + 2 * cost(ARGV[1])
end
local used = tonumber(redis.call('HGET', usage_of(owner), 'artifact_bytes') or '0')
if (delta > 0 and used + delta > tonumber(ARGV[4])) or
   (charged > 0 and stored_of(owner) + charged > tonumber(ARGV[6])) then
  push_event(KEYS[1], ARGV[5])
  return -1
end
redis.call('HINCRBY', usage_of(owner), 'artifact_bytes', delta)
redis.call('HSET', KEYS[2], ARGV[1], ARGV[3])
redis.call('HSET', KEYS[3], ARGV[1], ARGV[2])
charge(KEYS[1], charged)
local names = cjson.decode(redis.call('HGET', KEYS[1], 'artifacts') or '[]')
local seen = false
for _, existing in ipairs(names) do if existing == ARGV[1] then seen = true end end
if not seen then
  table.insert(names, ARGV[1])
  set_fields(KEYS[1], {'artifacts', cjson.encode(names)})
end
return 1
""")
