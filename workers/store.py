"""The workers' side of the job store (sync Redis client); layout and scripts in `core.jobstore`."""

from __future__ import annotations

import json
import time
from typing import Any, cast

import redis

from core import jobstore as js
from core import modelstore
from schemas.problems import Problem

UNACKED_KEY, UNACKED_INDEX_KEY = "unacked", "unacked_index"
"""kombu's Redis transport: delivered, unacknowledged messages by delivery tag, and their index"""


class WorkerStore:
    def __init__(
        self,
        client: redis.Redis,
        max_artifact_bytes: int = 1024**3,
        max_models: int = 50,
        max_stored_bytes: int = 512 * 1024**2,
    ) -> None:
        self.redis = client
        self.max_artifact_bytes, self.max_models = max_artifact_bytes, max_models
        self.max_stored_bytes = max_stored_bytes
        self._start = client.register_script(js.START_SCRIPT)
        self._finish = client.register_script(js.FINISH_SCRIPT)
        self._progress = client.register_script(js.PROGRESS_SCRIPT)
        self._artifact = client.register_script(js.ARTIFACT_SCRIPT)
        self._log = client.register_script(js.LOG_SCRIPT)
        self._register = client.register_script(modelstore.REGISTER_SCRIPT)
        self._requeue_lost = client.register_script(js.REQUEUE_LOST_SCRIPT)

    def start(self, job_id: str, worker: str, pid: int, max_attempts: int) -> tuple[str, int]:
        """Claim the job for a new attempt: ('run', attempt) or why not ('finished', 'canceled', ...)."""
        exhausted = Problem.make(
            500,
            "worker_lost",
            "Worker lost",
            f"the worker running this job died {max_attempts} times; it is not retried again",
        )
        outcome, detail = self._start(
            keys=[js.job_key(job_id), js.events_key(job_id)],
            args=[
                js.now_iso(),
                worker,
                pid,
                max_attempts,
                js.dumps(exhausted.model_dump(exclude_none=True)),
                js.make_event("started", f"attempt started on {worker}", data={"worker": worker}),
                js.make_event("failed", exhausted.detail, level="error"),
                js.make_event("canceled", "canceled while its worker was lost"),
            ],
        )
        outcome, detail = outcome.decode(), detail.decode()
        return outcome, int(detail) if detail.isdigit() else 0

    def input(self, job_id: str) -> dict[str, Any]:
        raw = self.redis.get(js.input_key(job_id)) or self.redis.hget(js.job_key(job_id), "input")
        return json.loads(cast(bytes, raw)) if raw else {}

    def attempt(self, job_id: str) -> int:
        return int(self.redis.hget(js.job_key(job_id), "attempt") or 0)

    def status_and_attempt(self, job_id: str) -> tuple[str | None, int]:
        fields = self.redis.hmget(js.job_key(job_id), ["status", "attempt"])
        status, attempt = cast(list[bytes | None], fields)
        return (status.decode() if status else None), int(attempt or 0)

    def progress(
        self, job_id: str, attempt: int, fraction: float, message: str, metrics: dict[str, float], event: bool
    ) -> str:
        progress = js.dumps({"fraction": round(min(max(fraction, 0.0), 1.0), 6), "message": message})
        clean = {
            k: float(v) for k, v in metrics.items() if isinstance(v, int | float) and abs(v) < float("inf")
        }
        event_json = js.make_event("progress", message, data={"fraction": fraction, **clean}) if event else ""
        result = self._progress(
            keys=[js.job_key(job_id), js.events_key(job_id)],
            args=[progress, js.dumps(clean), event_json, attempt],
        )
        return result.decode()

    def log(self, job_id: str, attempt: int, message: str, level: str, data: dict[str, Any] | None) -> None:
        self._log(
            keys=[js.job_key(job_id), js.events_key(job_id)],
            args=[js.make_event("log", message, level=level, data=data), attempt],
        )

    def finish(
        self,
        job_id: str,
        attempt: int,
        status: str,
        output: dict[str, Any] | None = None,
        error: Problem | None = None,
        message: str = "",
    ) -> bool:
        event = js.make_event(status, message or status, level="error" if status == "failed" else "info")
        final_fraction = "1" if status == "succeeded" else ""  # a failed or canceled job keeps how far it got
        output_json = js.dumps(output) if output is not None else ""
        error_json = js.dumps(error.model_dump(exclude_none=True)) if error else ""
        return bool(
            self._finish(
                keys=[js.job_key(job_id), js.events_key(job_id), js.output_key(job_id)],
                args=[status, output_json, error_json, js.now_iso(), event, attempt, final_fraction],
            )
        )

    def forest(self, forest_id: str) -> dict[str, bytes]:
        record = cast(dict[bytes, bytes], self.redis.hgetall(js.forest_key(forest_id)))
        if not record:
            raise ValueError(f"forest {forest_id!r} no longer exists")
        return {key.decode(): value for key, value in record.items()}

    def save_artifact(self, job_id: str, name: str, data: bytes, content_type: str) -> bool:
        """Store an artifact; False when the owner's artifact quota refused it (the job's events
        say so) or the job is gone."""
        refused = js.make_event(
            "log",
            f"artifact {name!r} ({len(data)} bytes) dropped: this key's artifacts would exceed "
            f"{self.max_artifact_bytes} bytes or all it stores {self.max_stored_bytes} bytes; "
            "delete finished jobs to make room",
            level="warning",
        )
        stored = self._artifact(
            keys=[js.job_key(job_id), js.artifacts_key(job_id), js.artifact_types_key(job_id)],
            args=[name, content_type, data, self.max_artifact_bytes, refused, self.max_stored_bytes],
        )
        return int(stored) == 1

    def register_model(self, name: str, checkpoint: bytes, info: dict[str, Any], owner: str | None) -> None:
        """Store a trained model's checkpoint and metadata for `owner` (replacing its own earlier one
        of that name), unless that takes the owner past its `max_models` (atomically)."""
        if name in modelstore.shipped_models():
            raise ValueError(f"{name!r} is a shipped model's name; pick another 'name'")
        owner = owner or "public"
        record = modelstore.encode_info(
            {**info, "source": "trained", "created_at": js.now_iso(), "owner": owner}
        )
        stored = self._register(
            keys=[
                modelstore.models_key(owner),
                modelstore.checkpoint_key(owner, name),
                js.usage_key(owner),
            ],
            args=[name, record, checkpoint, self.max_models],
        )
        if not stored:
            raise ValueError(
                f"this key already has {self.max_models} trained models, its limit: "
                "DELETE /v1/models/{name} one to register another"
            )

    def job_owner(self, job_id: str) -> str | None:
        owner = self.redis.hget(js.job_key(job_id), "owner")
        return owner.decode() if isinstance(owner, bytes) else owner

    def model_checkpoint(self, name: str, owner: str | None) -> bytes | None:
        """A model's checkpoint bytes: the shipped file, else `owner`'s trained one (None when it
        has none of that name, e.g. deleted since the job was submitted)."""
        path = modelstore.shipped_checkpoint(name)
        if path is not None:
            return path.read_bytes()
        return cast(bytes | None, self.redis.get(modelstore.checkpoint_key(owner or "public", name)))

    def heartbeat(self, worker: str) -> None:
        now = time.time()
        with self.redis.pipeline(transaction=False) as pipe:
            pipe.zadd(js.WORKERS_KEY, {worker: now})
            pipe.zremrangebyscore(js.WORKERS_KEY, "-inf", now - 3600)  # workers gone for an hour
            pipe.execute()

    def request_id(self, job_id: str) -> str | None:
        """The X-Request-ID of the request that created the job (None for one created before)."""
        value = cast(bytes | None, self.redis.hget(js.job_key(job_id), "request_id"))
        return value.decode() if value is not None else None

    def leave(self, worker: str) -> None:
        self.redis.zrem(js.WORKERS_KEY, worker)

    def requeue_lost(self, lost_after_s: float, own: str) -> dict[str, str]:
        """The reaper: each running job of a worker silent for `lost_after_s` goes back to its queue
        (kombu's unacked message, restored at once rather than after the visibility timeout; its
        next start is attempt + 1, or failed past the attempts) or ends canceled if it was being
        canceled; the lost workers leave the registry. Returns job id -> what happened."""
        now = time.time()
        lost = {
            worker.decode()
            for worker in cast(
                list[bytes], self.redis.zrangebyscore(js.WORKERS_KEY, "-inf", now - lost_after_s)
            )
        } - {own}
        if not lost:
            return {}
        outcomes: dict[str, str] = {}
        gone = Problem.make(
            500, "worker_lost", "Worker lost", "the worker running this job was lost and its message with it"
        )
        for raw_id in cast(set[bytes], self.redis.smembers(js.RUNNING_KEY)):
            job_id = raw_id.decode()
            worker = cast(bytes | None, self.redis.hget(js.job_key(job_id), "worker"))
            if worker is None or worker.decode() not in lost:
                continue
            unacked = cast(bytes | None, self.redis.hget(UNACKED_KEY, job_id))  # delivery tag = job id
            message, queue = "", ""
            if unacked is not None:
                payload, _exchange, queue = json.loads(unacked)
                payload["headers"]["redelivered"] = True  # as kombu's own restore marks it
                payload["properties"]["delivery_info"]["redelivered"] = True
                message = json.dumps(payload)
            outcome = self._requeue_lost(
                keys=[
                    js.job_key(job_id),
                    js.events_key(job_id),
                    UNACKED_KEY,
                    UNACKED_INDEX_KEY,
                    queue or "none",
                ],
                args=[
                    job_id,
                    worker.decode(),
                    message,
                    js.make_event(
                        "requeued",
                        f"its worker {worker.decode()} was lost; queued for its next attempt",
                        level="warning",
                    ),
                    js.now_iso(),
                    js.make_event("canceled", "canceled while its worker was lost"),
                    js.dumps(gone.model_dump(exclude_none=True)),
                    js.make_event("failed", gone.detail, level="error"),
                ],
            )
            outcomes[job_id] = outcome.decode() if isinstance(outcome, bytes) else str(outcome)
        self.redis.zrem(js.WORKERS_KEY, *lost)
        return outcomes
