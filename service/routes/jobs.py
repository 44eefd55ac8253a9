"""/v1/jobs: create, read, list, cancel, events, artifacts, delete.

Over 400 lines on purpose: a router per resource, and the job is one resource; its submit-time
checks read from the job type's spec (`schemas/job_types.py`), never from input types.
"""

from __future__ import annotations

import asyncio
import json
import logging
import re
import time
import uuid
from collections.abc import AsyncIterator
from typing import Annotated, Any

from fastapi import APIRouter, Header, Path, Query, Request, Response
from fastapi.responses import StreamingResponse
from redis.exceptions import RedisError

from core import jobstore as js
from core import modelstore
from core.config import Settings
from core.logs import job_context
from schemas.job_types import JobTypeSpec, ModelRef, offered_job_types
from schemas.jobs import FINISHED_STATUSES, Event, Job, JobList, JobStatus
from schemas.problems import FieldError
from schemas.trajectories import ModelInfo
from service.deps import ForestStoreDep, JsonBody, MessagesDep, OwnerDep, SettingsDep, StoreDep
from service.fastjson import FastJSONRoute
from service.middleware import PREFER_WAIT_PATTERN
from service.problems import ProblemError, problem_responses, quota_problem
from service.routes.models import find_model, trained_count
from service.store import (
    CURSOR_PATTERN,
    ForestStore,
    InvalidCursorError,
    JobStore,
    QuotaExceededError,
    SubmitLimits,
)
from service.submit import ParsedSubmit

log = logging.getLogger(__name__)
router = APIRouter(prefix="/v1/jobs", tags=["jobs"], route_class=FastJSONRoute)

MAX_WAIT_S = 60.0
UUID_PATTERN = r"^[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}$"
JobId = Annotated[str, Path(description="The job id returned at creation (opaque: any other string is 404).")]
BINARY = {"schema": {"type": "string", "format": "binary"}}
PREFER_WAIT = re.compile(PREFER_WAIT_PATTERN, re.IGNORECASE)


def _job_type(name: str, settings: Settings) -> JobTypeSpec:
    offered = {spec.name: spec for spec in offered_job_types(settings.debug_jobs)}
    spec = offered.get(name)
    if spec is None:
        known = ", ".join(offered)
        raise ProblemError(
            422,
            f"unknown job type {name!r}; known types: {known}",
            code="unknown_job_type",
            errors=[FieldError(pointer="/type", message=f"must be one of: {known}")],
        )
    return spec


def _wait_seconds(prefer: str | None) -> float:
    match = PREFER_WAIT.search(prefer or "")
    return min(float(match.group(1)), MAX_WAIT_S) if match else 0.0


async def _wait_until_finished(store: JobStore, job_id: str, owner: str, status: str, seconds: float) -> str:
    """Polls the status alone (a few bytes) until the job finished or `seconds` passed; its status
    then (the caller reads the whole job once)."""
    deadline = time.monotonic() + seconds
    delay = 0.02
    try:
        while status not in FINISHED_STATUSES and time.monotonic() < deadline:
            await asyncio.sleep(min(delay, max(deadline - time.monotonic(), 0)))
            delay = min(delay * 1.5, 0.25)
            status = await store.status(job_id, owner) or status
    except RedisError:  # the job is queued already: answer with what we know, never 503
        pass
    return status


async def _job_response(store: JobStore, job_id: str, owner: str, **extra: Any) -> Response:
    """The job's JSON as stored (`JobStore.get_json`): 404 if it is gone or another key's."""
    content = await store.get_json(job_id, owner)
    if content is None:
        raise ProblemError(404, f"no job {job_id!r}", code="job_not_found")
    return Response(content, media_type="application/json", **extra)


SUBMIT_BODY = {
    "requestBody": {
        "required": True,
        "content": {"application/json": {"schema": {"$ref": "#/components/schemas/JobCreate"}}},
    }
}
"""the body `service.submit` reads itself (once, in a process of its own when it is big)"""


@router.post(
    "",
    operation_id="jobs-create",
    status_code=202,
    response_model=Job,
    dependencies=[JsonBody],
    openapi_extra=SUBMIT_BODY,
    responses={
        200: {"model": Job, "description": "The job finished within the `Prefer: wait` time."},
        **problem_responses(400, 401, 409, 413, 415, 422, 429, 503),
    },
)
async def create_job(
    request: Request,
    store: StoreDep,
    messages: MessagesDep,
    forests: ForestStoreDep,
    owner: OwnerDep,
    settings: SettingsDep,
    prefer: Annotated[
        str | None, Header(max_length=200, description="`wait=N`: hold up to N <= 60 s.")
    ] = None,
    idempotency_key: Annotated[
        str | None, Header(min_length=1, max_length=200, description="Makes retries of this POST safe.")
    ] = None,
) -> Response:
    """Create a job; it is queued at once and run by the next free worker."""
    submit = await request.app.state.submit_parser.parse(await request.body(), owner)
    spec = _job_type(submit.job_type, settings)
    await _check_forests(submit, forests, owner)
    await _check_model_names(submit, spec, store, owner, settings.max_models)
    job_id = str(uuid.uuid4())
    idempotency = (idempotency_key, submit.body_hash) if idempotency_key is not None else None
    with job_context(job_id):
        message = messages.build(spec, job_id)
        try:
            fields, earlier = await store.create(
                job_id,
                spec.name,
                submit.input_json,
                submit.metadata,
                owner,
                messages.queue(spec),
                message,
                SubmitLimits.from_settings(settings),
                idempotency,
            )
        except QuotaExceededError as error:
            raise quota_problem(error, settings) from error
        if earlier is None:
            log.info("job created", extra={"job_type": spec.name})
    if earlier is not None:
        if idempotency is None or earlier["body_hash"] != idempotency[1]:
            raise ProblemError(
                422,
                "this Idempotency-Key was used with a different body",
                code="idempotency_key_reused",
                errors=[FieldError(pointer="", message="body differs from the first use")],
            )
        existing = await store.get_json(earlier["job_id"], owner)
        if existing is None:
            raise ProblemError(
                409, "this Idempotency-Key belongs to a job that was deleted", code="idempotency_job_deleted"
            )
        return await _respond(store, earlier["job_id"], owner, existing, _wait_seconds(prefer))
    created = js.splice_job_json(fields, submit.input_json.encode(), None)
    return await _respond(store, job_id, owner, created, _wait_seconds(prefer))


async def _check_forests(submit: ParsedSubmit, forests: ForestStore, owner: str) -> None:
    """The forest ids the input names must exist and be the caller's (else the job would fail on a
    worker); coverage jobs may carry their forest inline instead, which is not an id."""
    for where, forest_id in submit.forest_ids:
        if not await forests.exists(forest_id, owner):
            message = f"no forest {forest_id!r}: upload one with POST /v1/forests"
            raise ProblemError(
                422, message, code="forest_not_found", errors=[FieldError(pointer=where, message=message)]
            )


def _model_problem(field: str, message: str, code: str) -> ProblemError:
    pointer = "/input/" + field.replace(".", "/")
    return ProblemError(422, message, code=code, errors=[FieldError(pointer=pointer, message=message)])


async def _check_model_names(
    submit: ParsedSubmit, spec: JobTypeSpec, store: JobStore, owner: str, max_models: int
) -> None:
    """The model names of an input (`spec.registers_model`, `spec.model_refs`), checked at submit:
    a training job may not take a shipped model's name, nor register a model past the key's quota
    (retraining one of its own replaces it); a model a job starts from, evaluates or answers with
    must be one the caller may use, of the right kind, and a forest policy must fit the request."""
    field = spec.registers_model
    name = submit.value(field) if field is not None else None
    if field is not None and name is not None:
        if name in modelstore.shipped_models() or name == "cvm":
            message = f"{name!r} is a shipped model's name; pick another"
            raise _model_problem(field, message, "model_name_reserved")
        if await find_model(store.redis, name, owner) is None and (
            await trained_count(store.redis, owner) >= max_models
        ):
            raise ProblemError(
                429,
                f"this key has {max_models} trained models, its limit: DELETE /v1/models/{{name}} "
                "one, or train under the name of one to replace it",
                code="model_quota_exceeded",
                errors=[FieldError(pointer=f"/input/{field}", message="a new model past the quota")],
            )
    for ref in spec.model_refs:
        model_name = submit.value(ref.field)
        if model_name is None or model_name in ref.builtin:
            continue
        info = await find_model(store.redis, model_name, owner)
        if info is None:
            raise _model_problem(
                ref.field, f"no model {model_name!r}; GET /v1/models lists them", "model_not_found"
            )
        policy = ref.kind == "forest_policy"
        if (info.kind == "forest_policy") != policy:
            wanted = "a forest policy (kind 'forest_policy')" if policy else "a trajectory model"
            message = f"{model_name!r} is a {info.kind} model, not {wanted}"
            raise _model_problem(ref.field, message, "model_kind")
        if policy:
            _check_policy_fits(submit, info, ref)


def _check_policy_fits(submit: ParsedSubmit, info: ModelInfo, ref: ModelRef) -> None:
    """A forest policy answers, and goes on training for, only the game it was trained for."""
    for field in ("guards", "lumberjacks"):
        trained = getattr(info, field)
        if trained != submit.value(field):
            message = (
                f"{info.name!r} was trained for {field} = {trained}; set {field} to {trained} or pick another"
            )
            raise _model_problem(field, message, "policy_mismatch")
    for constant, trained_value in (info.game or {}).items():
        asked = submit.value(f"params.{constant}")
        if asked is not None and abs(asked - trained_value) > 1e-9 * max(1.0, abs(trained_value)):
            message = f"{info.name!r} was trained for params.{constant} = {trained_value:g}, not {asked:g}"
            raise _model_problem(f"params.{constant}", message, "policy_mismatch")
    if ref.pool_field is not None and ref.pool_field in submit.given:
        # init_model's net brings its pooling; a pool asked for that it lacks would be ignored
        trained_pool, asked_pool = info.config.get("pool"), submit.value(ref.pool_field)
        if trained_pool is not None and asked_pool != trained_pool:
            message = (
                f"{info.name!r}'s net pools by {trained_pool}, and training goes on with its net: "
                f"leave {ref.pool_field} out or set it to {trained_pool}"
            )
            raise _model_problem(ref.pool_field, message, "policy_mismatch")


async def _respond(store: JobStore, job_id: str, owner: str, job_json: bytes, wait_s: float) -> Response:
    """A submit's answer: the job as it is now (`job_json`, stored JSON spliced, never re-parsed),
    or after waiting up to `wait_s` for it to finish."""
    headers = {"Location": f"/v1/jobs/{job_id}"}
    status = _status_of(job_json)
    if wait_s > 0:
        waited = await _wait_until_finished(store, job_id, owner, status, wait_s)
        headers["Preference-Applied"] = f"wait={wait_s:g}"
        if waited != status:
            try:
                return await _job_response(
                    store,
                    job_id,
                    owner,
                    status_code=200 if waited in FINISHED_STATUSES else 202,
                    headers=headers,
                )
            except RedisError:
                pass  # queued already: answer 202 with what we know, never 503
    return Response(
        job_json,
        status_code=200 if status in FINISHED_STATUSES else 202,
        media_type="application/json",
        headers=headers,
    )


def _status_of(job_json: bytes) -> str:
    """The status of a job's JSON as `JobStore` serves it (its head comes first, so the search never
    reaches the input)."""
    match = re.search(rb'"status":"([a-z]+)"', job_json[:4096])
    return match.group(1).decode() if match else "queued"


@router.get("", operation_id="jobs-list", response_model=JobList, responses=problem_responses(401, 422, 503))
async def list_jobs(
    store: StoreDep,
    owner: OwnerDep,
    status: Annotated[JobStatus | None, Query(description="Only jobs in this status.")] = None,
    type: Annotated[str | None, Query(max_length=100, description="Only jobs of this type.")] = None,
    limit: Annotated[int, Query(ge=1, le=100)] = 20,
    cursor: Annotated[
        str | None, Query(pattern=CURSOR_PATTERN, description="`next_cursor` of the previous page.")
    ] = None,
) -> JobList:
    """List your jobs, newest first."""
    try:
        jobs, next_cursor = await store.list(owner, status, type, limit, cursor)
    except InvalidCursorError as error:
        raise ProblemError(
            422, str(error), errors=[FieldError(pointer="/query/cursor", message=str(error))]
        ) from error
    return JobList(data=jobs, next_cursor=next_cursor)


async def _owned(store: JobStore, job_id: str, owner: str) -> str:
    """The job's status, after checking it exists and is the caller's (404 otherwise, as for any
    id this API never issues: ids are opaque, and a string that is no UUID never reaches a key)."""
    status = await store.status(job_id, owner) if re.fullmatch(UUID_PATTERN, job_id) else None
    if status is None:
        raise ProblemError(404, f"no job {job_id!r}", code="job_not_found")
    return status


@router.get(
    "/{job_id}",
    operation_id="jobs-get",
    response_model=Job,
    responses=problem_responses(401, 404, 422, 429, 503),
)
async def get_job(
    job_id: JobId,
    store: StoreDep,
    owner: OwnerDep,
    prefer: Annotated[
        str | None,
        Header(max_length=200, description="`wait=N`: hold up to N <= 60 s until the job finishes."),
    ] = None,
) -> Response:
    """One job: status, progress, output or error (with `Prefer: wait=N`, once it finished or N
    seconds passed: a long poll that costs the store a few bytes per check)."""
    status = await _owned(store, job_id, owner)
    wait_s = _wait_seconds(prefer)
    headers = {}
    if wait_s > 0:
        await _wait_until_finished(store, job_id, owner, status, wait_s)
        headers["Preference-Applied"] = f"wait={wait_s:g}"
    return await _job_response(store, job_id, owner, headers=headers)


@router.post(
    "/{job_id}/cancel",
    operation_id="jobs-cancel",
    response_model=Job,
    responses=problem_responses(401, 404, 409, 422, 503),
)
async def cancel_job(job_id: JobId, store: StoreDep, owner: OwnerDep, settings: SettingsDep) -> Response:
    """Cancel: a queued job (or one whose worker is lost) at once, a running one at its solver's
    next check (status `canceling`)."""
    await _owned(store, job_id, owner)
    with job_context(job_id):
        outcome = await store.cancel(job_id, settings.worker_lost_s)
        if outcome in ("succeeded", "failed"):
            raise ProblemError(409, f"the job already {outcome}; nothing to cancel", code="job_finished")
        log.info("cancel requested", extra={"outcome": outcome})
    return await _job_response(store, job_id, owner)


@router.get(
    "/{job_id}/events",
    operation_id="jobs-events",
    response_model=list[Event],
    responses=problem_responses(401, 404, 422, 503),
)
async def job_events(
    job_id: JobId,
    store: StoreDep,
    owner: OwnerDep,
    after: Annotated[int, Query(ge=0, le=10_000_000, description="Only events with seq > after.")] = 0,
    limit: Annotated[int, Query(ge=1, le=1000)] = 1000,
) -> list[Event]:
    """The job's log: lifecycle, progress and solver messages, oldest first."""
    await _owned(store, job_id, owner)
    return await store.events(job_id, after, limit)


STREAM_POLL_S = 0.25
STREAM_HEARTBEAT_S = 15.0
STREAM_MAX_S = 600.0
"""a stream ends after this long even if its job has not (EventSource reconnects with Last-Event-ID)"""


@router.get(
    "/{job_id}/events/stream",
    operation_id="jobs-events-stream",
    response_class=StreamingResponse,
    responses={
        200: {
            "description": "Server-sent events: one `id: <seq>`, `event: <type>`, `data: <event JSON>` "
            "message per event, oldest first, as they happen; an `end` event once the job finished "
            "and every event was sent. Reconnect with `Last-Event-ID` (or `after`) to go on.",
            "content": {
                "text/event-stream": {
                    "schema": {  # one server-sent event
                        "type": "object",
                        "required": ["event", "data"],
                        "properties": {
                            "id": {"type": "string", "description": "The event's seq."},
                            "event": {"type": "string", "description": "The event's type, or 'end'."},
                            "data": {"type": "string", "description": "The event as JSON."},
                        },
                    }
                }
            },
        },
        **problem_responses(401, 404, 422, 429, 503),
    },
)
async def job_events_stream(
    job_id: JobId,
    store: StoreDep,
    owner: OwnerDep,
    after: Annotated[int, Query(ge=0, le=10_000_000, description="Only events with seq > after.")] = 0,
    last_event_id: Annotated[
        str | None, Header(max_length=20, description="The last seq received (a reconnecting EventSource).")
    ] = None,
) -> StreamingResponse:
    """The job's events as a server-sent event stream, live until the job finishes."""
    await _owned(store, job_id, owner)
    if last_event_id is not None and re.fullmatch(r"[0-9]{1,8}", last_event_id):
        after = max(after, min(int(last_event_id), 10_000_000))
    return StreamingResponse(
        _event_stream(store, job_id, owner, after),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )


async def _event_stream(store: JobStore, job_id: str, owner: str, after: int) -> AsyncIterator[bytes]:
    """Polls the events list and the status alone (a few bytes) every STREAM_POLL_S."""
    started = last_sent = time.monotonic()
    seen = after
    while True:
        try:
            events = await store.events(job_id, seen, 1000)
            status = await store.status(job_id, owner)
        except RedisError:
            yield b'event: error\ndata: {"detail": "the job store is unreachable"}\n\n'
            return
        for event in events:
            seen = event.seq
            yield f"id: {event.seq}\nevent: {event.type}\ndata: {event.model_dump_json()}\n\n".encode()
            last_sent = time.monotonic()
        if status is None or (status in FINISHED_STATUSES and not events):
            yield f"event: end\ndata: {json.dumps({'status': status or 'deleted'})}\n\n".encode()
            return
        now = time.monotonic()
        if now - started > STREAM_MAX_S:
            return
        if now - last_sent > STREAM_HEARTBEAT_S:
            yield b": keep-alive\n\n"
            last_sent = now
        if not events:
            await asyncio.sleep(STREAM_POLL_S)


@router.get(
    "/{job_id}/artifacts/{name}",
    operation_id="jobs-artifact",
    response_class=Response,
    responses={
        200: {
            "description": "The file, with its media type.",
            "content": {
                "application/octet-stream": BINARY,
                "image/png": BINARY,
                "image/svg+xml": {"schema": {"type": "string"}},
                "application/json": {},
            },
        },
        **problem_responses(401, 404, 422, 503),
    },
)
async def job_artifact(
    job_id: JobId, name: Annotated[str, Path(min_length=1, max_length=200)], store: StoreDep, owner: OwnerDep
) -> Response:
    """A file the job produced (plots as PNG, large JSON)."""
    await _owned(store, job_id, owner)
    found = await store.artifact(job_id, name)
    if found is None:
        raise ProblemError(404, f"job {job_id!r} has no artifact {name!r}", code="artifact_not_found")
    data, content_type = found
    return Response(content=data, media_type=content_type)


@router.delete(
    "/{job_id}",
    operation_id="jobs-delete",
    status_code=204,
    response_class=Response,
    responses=problem_responses(401, 404, 409, 422, 503),
)
async def delete_job(job_id: JobId, store: StoreDep, owner: OwnerDep, settings: SettingsDep) -> Response:
    """Delete a finished job (or one whose worker is lost) with its events and artifacts."""
    await _owned(store, job_id, owner)
    outcome = await store.delete(job_id, settings.worker_lost_s)
    if outcome == "missing":
        raise ProblemError(404, f"no job {job_id!r}", code="job_not_found")
    if outcome != "deleted":
        raise ProblemError(
            409, f"the job is {outcome}; cancel it or wait until it finishes", code="job_not_finished"
        )
    return Response(status_code=204)
