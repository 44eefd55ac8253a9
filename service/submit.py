"""A job submit's body, read once: its type, size cap, strict validation, canonical JSON and the few
input values the route's checks need, with big bodies read in a process of their own.

Measured (2026-12-25): one key submitting 14 MB `matrix.solve` bodies back to back held the event
loop for ~1.2 s each (two parses, a re-serialisation, a parse for the echo), and every other key's
`/v1/health` waited up to 1 s (p99 879 ms). A thread does not help: the parsers hold the GIL (a
14 MB validation in a thread stopped the loop for 150 of its 157 ms). So a body above
`OFFLOAD_BYTES` goes to `SubmitParser`'s process, which hands back the canonical input JSON as one
string (cheap to pass) and the values the checks read; the API stores and echoes that string
without parsing it again. A smaller body is read the same way in the API process: one parse.
"""

from __future__ import annotations

import asyncio
import functools
import hashlib
import json
import multiprocessing
import re
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, create_model

from core.jobstore import dumps
from schemas.job_types import JobTypeSpec, input_field_set, input_value, offered_job_types
from schemas.jobs import JobCreate
from schemas.problems import FieldError
from service.problems import ProblemError, field_errors

OFFLOAD_BYTES = 1024 * 1024
"""bodies above this are read in the parser's process"""
SUBMIT_TYPE = re.compile(rb'^\s*\{\s*"type"\s*:\s*"([A-Za-z0-9_.-]{1,100})"')
"""a body that starts with its type (as the clients and most JSON writers send it)"""


class _Head(BaseModel):
    """A body's type alone, for one that does not start with it (its other keys are skipped)."""

    model_config = ConfigDict(extra="ignore")
    type: str = Field(max_length=100)


@dataclass(frozen=True)
class ParsedSubmit:
    """What the route needs of a valid submit: nothing in it is the input's bulk but `input_json`."""

    job_type: str
    input_json: str
    """the validated input, serialised as it is stored and served"""
    metadata: dict[str, Any] | None
    body_hash: str
    """of the canonical request (type, input, metadata; sorted keys): what an Idempotency-Key binds"""
    forest_ids: list[tuple[str, str]] = field(default_factory=list)
    values: dict[str, Any] = field(default_factory=dict)
    """dotted input path -> value, for every path the route's checks read"""
    given: frozenset[str] = frozenset()
    """the paths of `values` the request gave (not defaults)"""

    def value(self, path: str) -> Any:
        return self.values.get(path)


@dataclass(frozen=True)
class Refusal:
    """A refused body, as plain data (it crosses the process boundary)."""

    status: int
    detail: str
    code: str | None = None
    errors: list[dict[str, str]] = field(default_factory=list)

    def problem(self) -> ProblemError:
        errors = [FieldError.model_validate(error) for error in self.errors]
        headers = {"Retry-After": "5"} if self.status == 503 else None
        return ProblemError(self.status, self.detail, code=self.code, errors=errors or None, headers=headers)


@functools.cache
def _body_model(spec: JobTypeSpec) -> TypeAdapter[Any]:
    """The whole body as `spec`'s: JobCreate's envelope (no other keys, bounded metadata) with the
    type's input model, read strictly from the JSON text (JSON's own types only: no "5" for a
    number; arrays may be tuples, and NaN literals fail as not finite)."""
    name = f"{spec.input_model.__name__}Submit"
    body = create_model(name, __base__=JobCreate, input=(spec.input_model, ...))
    return TypeAdapter(body)


def checked_paths(spec: JobTypeSpec, validated: BaseModel) -> list[str]:
    """The input paths the route's checks read: model names, a policy's game (m, n, constants) and
    its pooling."""
    paths = [spec.registers_model] if spec.registers_model else []
    for ref in spec.model_refs:
        paths += [ref.field, *([ref.pool_field] if ref.pool_field else [])]
    paths += ["guards", "lumberjacks"]
    params = input_value(validated, "params")
    if isinstance(params, BaseModel):
        paths += [f"params.{name}" for name in type(params).model_fields]
    return paths


def _jsonable(value: Any) -> Any:
    return value.model_dump(mode="json") if isinstance(value, BaseModel) else value


def _refusal_of(error: ValidationError) -> Refusal:
    raw = error.errors(include_url=False)
    invalid = next((e for e in raw if e.get("type") == "json_invalid"), None)
    if invalid is not None:
        reason = invalid.get("ctx", {}).get("error", "parse error")
        return Refusal(400, f"the body is not valid JSON: {reason}", "malformed_json")
    errors = field_errors(raw, ())
    summary = "; ".join(f"{e.pointer}: {e.message}" for e in errors[:5])
    return Refusal(422, f"the request is invalid: {summary}", None, [e.model_dump() for e in errors])


def _too_deep(raw: bytes) -> Refusal:
    """A body nested past the strict parser's limit (200 levels): valid JSON, so a 422 naming where,
    from the envelope's own checks (metadata's depth) or else the input."""
    try:
        JobCreate.model_validate(json.loads(raw))
    except ValidationError as error:
        return _refusal_of(error)
    except (ValueError, RecursionError) as error:
        return Refusal(400, f"the body is not valid JSON: {error}", "malformed_json")
    message = "nests deeper than 200 levels"
    return Refusal(
        422, f"the request is invalid: /input: {message}", None, [{"pointer": "/input", "message": message}]
    )


def leading_type(body: bytes) -> str | None:
    """The job type a submit's body starts with (`{"type": "matrix.solve", ...`), else None; read
    from its first bytes alone, so the middleware can cap the rest before it arrives."""
    match = SUBMIT_TYPE.match(body[:512])
    return match.group(1).decode() if match else None


def _job_type(raw: bytes) -> str | Refusal:
    leading = leading_type(raw)
    if leading is not None:
        return leading
    try:
        return _Head.model_validate_json(raw).type
    except ValidationError as error:
        return _refusal_of(error)


def parse_submit(raw: bytes, debug_jobs: bool) -> ParsedSubmit | Refusal:
    """Read a submit's body (pure: it runs in the API or in the parser's process alike)."""
    job_type = _job_type(raw)
    if isinstance(job_type, Refusal):
        return job_type
    offered = {spec.name: spec for spec in offered_job_types(debug_jobs)}
    spec = offered.get(job_type)
    if spec is None:
        known = ", ".join(offered)
        message = f"must be one of: {known}"
        return Refusal(
            422,
            f"unknown job type {job_type!r}; known types: {known}",
            "unknown_job_type",
            [{"pointer": "/type", "message": message}],
        )
    if len(raw) > spec.max_input_bytes:
        detail = f"a {spec.name} request is at most {spec.max_input_bytes} bytes; this one has {len(raw)}"
        return Refusal(413, detail, "body_too_large")
    try:
        body = _body_model(spec).validate_json(raw, strict=True)
    except ValidationError as error:
        if "recursion limit" in str(error):
            return _too_deep(raw)
        return _refusal_of(error)
    validated = body.input
    input_ = validated.model_dump(mode="json")
    # The validated input with sorted keys: the same request re-serialised (key order, spacing,
    # 1 for 1.0) hashes the same.
    canonical = {"type": spec.name, "input": input_, "metadata": body.metadata}
    paths = checked_paths(spec, validated)
    return ParsedSubmit(
        job_type=spec.name,
        input_json=dumps(input_),
        metadata=body.metadata,
        body_hash=hashlib.sha256(json.dumps(canonical, sort_keys=True).encode()).hexdigest(),
        forest_ids=spec.forest_ids(validated),
        values={path: _jsonable(input_value(validated, path)) for path in paths},
        given=frozenset(path for path in paths if input_field_set(validated, path)),
    )


class SubmitParser:
    """Reads submits for one API process: small bodies here, big ones in a process of its own
    (started at the first big body, one at a time: a key's big submits queue there, not on the
    event loop), restarted if it dies."""

    def __init__(self, debug_jobs: bool) -> None:
        self.debug_jobs = debug_jobs
        self._pool: ProcessPoolExecutor | None = None
        self._owner_locks: dict[str, asyncio.Lock] = {}  # one per configured key (and 'public')

    async def parse(self, raw: bytes, owner: str = "public") -> ParsedSubmit:
        """The submit, or ProblemError (400, 413, 422; 503 if the parser died twice on it)."""
        if len(raw) <= OFFLOAD_BYTES:
            parsed = parse_submit(raw, self.debug_jobs)
        else:
            # one big body of a key at a time: its others wait here, not in the process's queue,
            # so another key's big submit waits for at most one of each other key's
            async with self._owner_locks.setdefault(owner, asyncio.Lock()):
                parsed = await self._parse_apart(raw)
        if isinstance(parsed, Refusal):
            raise parsed.problem()
        return parsed

    def _live_pool(self) -> ProcessPoolExecutor:
        if self._pool is None:
            # spawn: a clean interpreter (the API's event loop and sockets are not forked into it)
            self._pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"))
        return self._pool

    async def _parse_apart(self, raw: bytes) -> ParsedSubmit | Refusal:
        loop = asyncio.get_running_loop()
        for _ in range(2):  # a process that died (killed, out of memory) is replaced once
            pool = self._live_pool()
            try:
                return await loop.run_in_executor(pool, parse_submit, raw, self.debug_jobs)
            except BrokenProcessPool:
                if self._pool is pool:
                    self._pool = None
                    pool.shutdown(wait=False, cancel_futures=True)
        return Refusal(
            503, "the submit could not be read: its parser stopped twice; retry later", "parser_lost"
        )

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None
