"""The API's side of the job store (async Redis client); layout and scripts in `core.jobstore`."""

from __future__ import annotations

import base64
import binascii
import builtins
import hashlib
import json
import re
import time
from dataclasses import dataclass
from typing import Any

import redis.asyncio as aioredis

from core import jobstore as js
from core import modelstore
from core.config import Settings
from core.logs import current_request_id
from schemas.jobs import Event, Job, JobSummary


class InvalidCursorError(ValueError):
    pass


@dataclass(frozen=True)
class SubmitLimits:
    """An owner's limits at submit, from the settings."""

    max_active: int
    rate_per_s: float
    burst: int
    retention_s: int
    max_stored_bytes: int = 512 * 1024**2

    @classmethod
    def from_settings(cls, settings: Settings) -> SubmitLimits:
        return cls(
            settings.max_active_jobs,
            settings.submit_rate,
            settings.submit_burst,
            settings.retention_s,
            settings.max_stored_bytes,
        )


class QuotaExceededError(Exception):
    """A submit past the owner's rate ('rate', with the seconds until it may retry), its cap on
    queued and running jobs ('active') or on the bytes its jobs and forests hold ('storage')."""

    def __init__(self, which: str, retry_after_s: float | None) -> None:
        super().__init__(which)
        self.which, self.retry_after_s = which, retry_after_s


def owner_of(api_key: str | None, name: str | None = None) -> str:
    """The owner id stored with a job: the owner's configured name (`owner:key` in
    INTERPLAY_API_KEYS), else a hash of its API key (never the key itself)."""
    if name is not None:
        return name
    if api_key is None:
        return "public"
    return hashlib.sha256(api_key.encode()).hexdigest()[:24]


CURSOR_PATTERN = r"^[A-Za-z0-9_-]{76}$"
"""a cursor: an index member (20-digit time, ':', job UUID: 57 bytes) in unpadded base64url"""


def encode_cursor(member: str) -> str:
    return base64.urlsafe_b64encode(member.encode()).decode().rstrip("=")


def decode_cursor(cursor: str) -> bytes:
    """The index position a cursor names. Any string of CURSOR_PATTERN names one (the listing goes
    on below those bytes in the index's order), so the pattern in the OpenAPI document is exactly
    what this accepts; a cursor this API issued names the last job of the page before."""
    if re.fullmatch(CURSOR_PATTERN, cursor) is None:
        raise InvalidCursorError("cursor is not one this API returned")
    try:
        return base64.urlsafe_b64decode(cursor)
    except (binascii.Error, ValueError) as error:  # unreachable for the pattern; kept as a guard
        raise InvalidCursorError("cursor is not one this API returned") from error


class JobStore:
    def __init__(self, client: aioredis.Redis) -> None:
        self.redis = client
        self._create = client.register_script(js.CREATE_SCRIPT)
        self._cancel = client.register_script(js.CANCEL_SCRIPT)
        self._delete = client.register_script(js.DELETE_SCRIPT)
        self._sweep = client.register_script(js.SWEEP_SCRIPT)
        self._peek = client.register_script(js.SUBMIT_PEEK_SCRIPT)
        self._take_token = client.register_script(js.TAKE_TOKEN_SCRIPT)

    async def ping(self) -> bool:
        return bool(await self.redis.ping())

    async def create(
        self,
        job_id: str,
        job_type: str,
        input_: dict[str, Any] | str,
        metadata: dict[str, Any] | None,
        owner: str,
        queue: str,
        message: str,
        limits: SubmitLimits,
        idempotency: tuple[str, str] | None = None,
    ) -> tuple[dict[str, str], dict[str, str] | None]:
        """Write the job (`input_`: its input, or that input's JSON as it is stored) and enqueue its
        message atomically, within the owner's limits; the job's status hash as written.

        With `idempotency=(key, body_hash)`, a key seen before writes nothing and returns the
        earlier claim `{"job_id", "body_hash"}` instead. Past the owner's submit rate or its cap on
        active jobs nothing is written and `QuotaExceededError` says which.
        """
        member = js.index_member(job_id)
        fields = js.new_job_fields(
            job_id, job_type, metadata, owner, member, limits.retention_s, current_request_id.get()
        )
        claim_key = js.idempotency_key(owner, idempotency[0]) if idempotency else ""
        claim = js.dumps({"job_id": job_id, "body_hash": idempotency[1]}) if idempotency else ""
        input_json = input_ if isinstance(input_, str) else js.dumps(input_)
        flat = [item for pair in fields.items() for item in pair]
        outcome, detail = await self._create(
            keys=[
                js.job_key(job_id),
                js.events_key(job_id),
                js.index_key(owner),
                queue,
                claim_key,
                js.input_key(job_id),
                js.active_key(owner),
                js.rate_key(owner),
                *js.priority_queues(queue),
                js.usage_key(owner),
            ],
            args=[
                claim,
                js.make_event("created", f"job created ({job_type})"),
                member,
                message,
                js.IDEMPOTENCY_TTL_S,
                input_json,
                job_id,
                limits.max_active,
                repr(float(limits.rate_per_s)),
                limits.burst,
                *(active for active, _ in js.QUEUE_TIERS),
                limits.max_stored_bytes,
                *flat,
            ],
        )
        outcome = _text(outcome)
        if outcome == "exists":
            return fields, json.loads(detail)
        if outcome == "rate":
            raise QuotaExceededError("rate", float(_text(detail)))
        if outcome == "active":
            raise QuotaExceededError("active", None)
        if outcome == "storage":
            raise QuotaExceededError("storage", None)
        return fields, None

    async def check_submit(self, owner: str, limits: SubmitLimits) -> None:
        """Raise `QuotaExceededError` if the owner's next submit would be refused (nothing written;
        `create` decides for good)."""
        outcome, detail = await self._peek(
            keys=[js.active_key(owner), js.rate_key(owner)],
            args=[limits.max_active, repr(float(limits.rate_per_s)), limits.burst],
        )
        outcome = _text(outcome)
        if outcome == "rate":
            raise QuotaExceededError("rate", float(_text(detail)))
        if outcome == "active":
            raise QuotaExceededError("active", None)

    async def spend_token(self, owner: str, limits: SubmitLimits) -> bool:
        """Spend one of the owner's submit tokens for a refused submit (False: none was left)."""
        outcome, _ = await self._take_token(
            keys=[js.rate_key(owner)], args=[repr(float(limits.rate_per_s)), limits.burst]
        )
        return _text(outcome) == "ok"

    async def _read(
        self, job_id: str, owner: str
    ) -> tuple[dict[bytes, bytes], bytes | None, bytes | None] | None:
        """The job's status hash, input and output, if it is `owner`'s."""
        async with self.redis.pipeline(transaction=False) as pipe:
            pipe.hgetall(js.job_key(job_id))
            pipe.get(js.input_key(job_id))
            pipe.get(js.output_key(job_id))
            raw, input_json, output_json = await pipe.execute()
        if not raw or _text(raw.get(b"owner")) != owner:
            return None
        return raw, input_json, output_json

    async def get(self, job_id: str, owner: str) -> Job | None:
        read = await self._read(job_id, owner)
        return js.decode_job(*read) if read else None

    async def get_json(self, job_id: str, owner: str) -> bytes | None:
        """The job as the API serves it, its input and output spliced in as stored: a job of many
        MB is never parsed and re-serialised (what the stored JSON holds was validated at submit
        and at finish)."""
        read = await self._read(job_id, owner)
        if read is None:
            return None
        raw, input_json, output_json = read
        return js.splice_job_json(raw, input_json, output_json)

    async def status(self, job_id: str, owner: str) -> str | None:
        """The job's status alone (what a waiting request polls: a few bytes, not the job)."""
        status, job_owner = await self.redis.hmget(js.job_key(job_id), ["status", "owner"])
        return _text(status) if status and _text(job_owner) == owner else None

    async def summaries(self, job_ids: list[str]) -> list[dict[bytes, bytes]]:
        async with self.redis.pipeline(transaction=False) as pipe:
            for job_id in job_ids:
                pipe.hgetall(js.job_key(job_id))
            return await pipe.execute()

    async def list(
        self,
        owner: str,
        status: str | None,
        job_type: str | None,
        limit: int,
        cursor: str | None,
        scan_limit: int = 2000,
    ) -> tuple[builtins.list[JobSummary], str | None]:
        """Newest first. Filters scan at most `scan_limit` entries per call, then hand back a cursor."""
        upper: str | bytes = b"(" + decode_cursor(cursor) if cursor else "+"
        found: list[JobSummary] = []
        scanned = 0
        last_member: str | None = None
        while len(found) < limit and scanned < scan_limit:
            batch = min(max(limit * 2, 50), scan_limit - scanned)
            members = await self.redis.zrevrangebylex(js.index_key(owner), upper, "-", start=0, num=batch)
            if not members:
                return found, None
            decoded = [_text(m) for m in members]
            raws = await self.summaries([m.split(":", 1)[1] for m in decoded])
            for member, raw in zip(decoded, raws, strict=True):
                scanned += 1
                last_member = member
                if not raw:
                    continue
                job = js.decode_summary(raw)
                if (status is None or job.status == status) and (job_type is None or job.type == job_type):
                    found.append(job)
                    if len(found) == limit:
                        break
            upper = f"({last_member}"
            if len(members) < batch and len(found) < limit:
                return found, None
        if last_member is None:
            return found, None
        # A page that ends exactly at the last entry gets no cursor (no empty page to follow).
        more = await self.redis.zrevrangebylex(js.index_key(owner), upper, "-", start=0, num=1)
        return found, (encode_cursor(last_member) if more else None)

    async def cancel(self, job_id: str, worker_lost_s: float = 15.0) -> str:
        """Cancel: a queued job, or a running one whose worker is lost (no heartbeat for
        `worker_lost_s`), at once; a running one at its worker's next check."""
        return (
            await self._cancel(
                keys=[js.job_key(job_id), js.events_key(job_id)],
                args=[
                    js.now_iso(),
                    js.make_event("canceled", "canceled before it started"),
                    js.make_event("canceling", "cancellation requested; the worker stops at its next check"),
                    time.time() - worker_lost_s,
                    js.make_event("canceled", "canceled: its worker was lost"),
                ],
            )
        ).decode()

    async def delete(self, job_id: str, worker_lost_s: float = 15.0) -> str:
        """Delete a finished job, or a running one whose worker is lost."""
        return _text(
            await self._delete(keys=[js.job_key(job_id)], args=[job_id, time.time() - worker_lost_s])
        )

    async def sweep(self, limit: int = 500) -> int:
        """Delete finished jobs past their retention; how many were deleted."""
        return int(await self._sweep(args=[limit]))

    async def events(self, job_id: str, after: int, limit: int) -> builtins.list[Event]:
        raw = await self.redis.lrange(js.events_key(job_id), after, after + limit - 1)
        return js.decode_events(raw, first_seq=after + 1)

    async def artifact(self, job_id: str, name: str) -> tuple[bytes, str] | None:
        async with self.redis.pipeline(transaction=False) as pipe:
            pipe.hget(js.artifacts_key(job_id), name)
            pipe.hget(js.artifact_types_key(job_id), name)
            data, content_type = await pipe.execute()
        if data is None:
            return None
        return data, (content_type or b"application/octet-stream").decode()

    async def workers_alive(self, window_s: float) -> int:
        return int(await self.redis.zcount(js.WORKERS_KEY, time.time() - window_s, "+inf"))

    async def predictors_alive(self, window_s: float) -> int:
        return int(await self.redis.zcount(modelstore.PREDICTORS_KEY, time.time() - window_s, "+inf"))


class ForestStore:
    """Uploaded forests: metadata and raw arrays in one hash, owned like jobs; each owner's ids in a
    set (`forests_key`), whose size is what the per-key quota counts."""

    # Write the forest unless its owner already keeps the cap's worth or its storage quota would be
    # passed: one script, so concurrent uploads of one key never pass the caps together. The forest
    # keeps what it was charged (its fields, data and entries) in `charged`, refunded on delete.
    # KEYS: forest, owner's forests, owner's usage. ARGV: cap, forest id, max stored bytes, then the
    # forest's field/value pairs. 0: past the count, -1: past the bytes.
    CREATE_SCRIPT = js.lua_with(
        js.CHARGE_LUA
        + """
if redis.call('SCARD', KEYS[2]) >= tonumber(ARGV[1]) then return 0 end
local charged = @FOREST_OVERHEAD@ + cost(ARGV[2]) + cost('charged') + alloc(32) + fields_cost(ARGV, 4)
local stored = tonumber(redis.call('HGET', KEYS[3], 'stored_bytes') or '0')
if stored + charged > tonumber(ARGV[3]) then return -1 end
redis.call('HSET', KEYS[1], 'charged', tostring(charged), unpack(ARGV, 4))
redis.call('SADD', KEYS[2], ARGV[2])
redis.call('HINCRBY', KEYS[3], 'stored_bytes', charged)
return 1
""".replace("@FOREST_OVERHEAD@", str(js.FOREST_OVERHEAD_BYTES))
    )
    # KEYS: forest, owner's forests, owner's usage. ARGV: owner, forest id. 0: missing or another
    # owner's. Allowed on a full store: it frees memory (the count goes down after the deletion).
    # A forest stored before everything was charged was charged its data alone.
    DELETE_SCRIPT = """#!lua flags=allow-oom
if redis.call('HGET', KEYS[1], 'owner') ~= ARGV[1] then return 0 end
local bytes = tonumber(redis.call('HGET', KEYS[1], 'charged') or '') or redis.call('HSTRLEN', KEYS[1], 'data')
redis.call('UNLINK', KEYS[1])
redis.call('SREM', KEYS[2], ARGV[2])
if bytes > 0 then redis.call('HINCRBY', KEYS[3], 'stored_bytes', -bytes) end
return 1
"""

    def __init__(self, client: aioredis.Redis) -> None:
        self.redis = client
        self._create = client.register_script(self.CREATE_SCRIPT)
        self._delete = client.register_script(self.DELETE_SCRIPT)
        self._take_token = client.register_script(js.TAKE_TOKEN_SCRIPT)

    async def spend_upload_token(self, owner: str, rate_per_s: float, burst: int) -> None:
        """Spend one of the owner's upload tokens, or raise QuotaExceededError('rate', seconds)."""
        outcome, detail = await self._take_token(
            keys=[js.upload_rate_key(owner)], args=[repr(float(rate_per_s)), burst]
        )
        if _text(outcome) == "rate":
            raise QuotaExceededError("rate", float(_text(detail)))

    async def create(
        self,
        forest_id: str,
        owner: str,
        kind: str,
        trees_total: float,
        data: bytes,
        *,
        max_forests: int,
        max_stored_bytes: int = 512 * 1024**2,
        preset: str | None = None,
        name: str | None = None,
        grid_size: int | None = None,
        tree_count: int | None = None,
    ) -> dict[str, str]:
        """The forest's fields as stored. Nothing is written when the owner already keeps
        `max_forests` (QuotaExceededError 'forests') or its jobs and forests would hold more than
        `max_stored_bytes` ('storage')."""
        fields = {
            "id": forest_id,
            "owner": owner,
            "kind": kind,
            "trees_total": repr(float(trees_total)),
            "created_at": js.now_iso(),
            "preset": preset or "",
            "name": name or "",
            "grid_size": str(grid_size or ""),
            "tree_count": str(tree_count or ""),
        }
        flat: list[str | bytes] = [item for pair in fields.items() for item in pair]
        created = await self._create(
            keys=[js.forest_key(forest_id), js.forests_key(owner), js.usage_key(owner)],
            args=[max_forests, forest_id, max_stored_bytes, *flat, "data", data],
        )
        if int(created) != 1:
            raise QuotaExceededError("forests" if int(created) == 0 else "storage", None)
        return fields

    async def get(self, forest_id: str, owner: str, with_data: bool = False) -> dict[str, object] | None:
        names = [
            "id",
            "owner",
            "kind",
            "trees_total",
            "created_at",
            "preset",
            "name",
            "grid_size",
            "tree_count",
        ]
        values = await self.redis.hmget(js.forest_key(forest_id), [*names, *(["data"] if with_data else [])])
        record = dict(zip(names, values, strict=False))
        if not record.get("id") or _text(record["owner"]) != owner:
            return None
        decoded: dict[str, object] = {k: v.decode() if isinstance(v, bytes) else v for k, v in record.items()}
        if with_data:
            decoded["data"] = values[-1] or b""
        return decoded

    async def exists(self, forest_id: str, owner: str) -> bool:
        return _text(await self.redis.hget(js.forest_key(forest_id), "owner")) == owner

    async def count(self, owner: str) -> int:
        """Forests the owner keeps (those uploaded since the quota was kept: older ones are uncounted)."""
        return int(await self.redis.scard(js.forests_key(owner)))

    async def delete(self, forest_id: str, owner: str) -> bool:
        """Delete the owner's forest, freeing its place in the quota; False: missing or another's."""
        keys = [js.forest_key(forest_id), js.forests_key(owner), js.usage_key(owner)]
        return bool(await self._delete(keys=keys, args=[owner, forest_id]))


def _text(value: bytes | str | None) -> str:
    """A Redis reply as text (the async client returns bytes; None for a missing field)."""
    if value is None:
        return ""
    return value.decode() if isinstance(value, bytes) else value
