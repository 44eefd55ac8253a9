"""Every error the API returns is RFC 9457 problem+json: exceptions and handlers live here."""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import ValidationError
from redis.exceptions import ConnectionError as RedisConnectionError
from redis.exceptions import OutOfMemoryError as RedisOutOfMemoryError
from redis.exceptions import ReadOnlyError as RedisReadOnlyError
from redis.exceptions import TimeoutError as RedisTimeoutError
from starlette.exceptions import HTTPException as StarletteHTTPException

from core.config import Settings
from schemas.problems import PROBLEM_CONTENT_TYPE, FieldError, Problem
from service.store import QuotaExceededError

log = logging.getLogger(__name__)

TITLES = {
    400: "Bad request",
    401: "Unauthorized",
    403: "Forbidden",
    404: "Not found",
    405: "Method not allowed",
    409: "Conflict",
    413: "Request body too large",
    415: "Unsupported media type",
    422: "Invalid request",
    429: "Too many requests",
    500: "Internal error",
    503: "Service unavailable",
}
HTTP_METHODS = frozenset({"get", "put", "post", "delete", "options", "head", "patch", "trace"})
CODES = {
    400: "bad_request",
    401: "unauthorized",
    403: "forbidden",
    404: "not_found",
    405: "method_not_allowed",
    409: "conflict",
    413: "body_too_large",
    415: "unsupported_media_type",
    422: "validation_error",
    429: "rate_limited",
    500: "internal_error",
    503: "unavailable",
}


class ProblemError(Exception):
    """Raise anywhere in a request to answer with this problem."""

    def __init__(
        self,
        status: int,
        detail: str,
        code: str | None = None,
        errors: list[FieldError] | None = None,
        headers: dict[str, str] | None = None,
    ) -> None:
        super().__init__(detail)
        self.status, self.detail, self.code = status, detail, code or CODES.get(status, "error")
        self.errors, self.headers = errors, headers


def store_unavailable(what: str, error: Exception) -> ProblemError:
    """503 + Retry-After for a Redis that did not answer (`what`: the part that needed it). The
    client's error names the store's host and port: it goes to the log (with the request id), the
    caller learns only what was unreachable."""
    log.warning("%s unreachable: %s", what, error)
    detail = f"{what} is unreachable; try again shortly"
    return ProblemError(503, detail, code="store_unavailable", headers={"Retry-After": "2"})


def storage_problem(settings: Settings) -> ProblemError:
    """429 for a key whose jobs, forests and models hold its byte quota (no Retry-After: it frees
    up as finished jobs expire or are deleted, and as forests and models are deleted)."""
    return ProblemError(
        429,
        f"this key's jobs, forests and trained models hold its storage quota of "
        f"{settings.max_stored_bytes} bytes (GET /v1/usage): DELETE finished jobs, forests and models "
        f"no longer needed (finished jobs also expire after {settings.retention_days:g} days)",
        code="storage_quota_exceeded",
    )


def quota_problem(error: QuotaExceededError, settings: Settings, what: str = "submits") -> ProblemError:
    """429 for a submit (or an upload: `what`) past the key's rate or its cap on active jobs (with
    Retry-After), or its storage quota."""
    if error.which == "storage":
        return storage_problem(settings)
    if error.which == "rate":
        retry = max(1, math.ceil(error.retry_after_s or 1.0))
        rate, burst, things = (
            (settings.upload_rate, settings.upload_burst, "forest uploads")
            if what == "uploads"
            else (settings.submit_rate, settings.submit_burst, "jobs")
        )
        return ProblemError(
            429,
            f"too many {what}: this key may make {rate:g} {things} per second "
            f"(bursts of {burst}); retry in {retry} s",
            code="rate_limited",
            headers={"Retry-After": str(retry)},
        )
    return ProblemError(
        429,
        f"this key has {settings.max_active_jobs} jobs queued or running, its limit; "
        "wait for some to finish or cancel them",
        code="too_many_active_jobs",
        headers={"Retry-After": "5"},
    )


def problem_response(
    status: int,
    detail: str,
    instance: str | None,
    code: str | None = None,
    errors: list[FieldError] | None = None,
    headers: dict[str, str] | None = None,
) -> JSONResponse:
    problem = Problem.make(
        status, code or CODES.get(status, "error"), TITLES.get(status, "Error"), detail, instance, errors
    )
    return JSONResponse(
        problem.model_dump(exclude_none=True),
        status_code=status,
        media_type=PROBLEM_CONTENT_TYPE,
        headers=headers,
    )


def json_pointer(location: Sequence[Any]) -> str:
    """RFC 6901: '' is the whole document, '/a~1b/0' the key 'a/b' then index 0."""
    return "".join("/" + str(part).replace("~", "~0").replace("/", "~1") for part in location)


def field_errors(errors: Sequence[Mapping[str, Any]], prefix: Sequence[Any] = ()) -> list[FieldError]:
    """Pydantic errors as (pointer, message) pairs; request locations ('body', 'query') are folded in."""
    result = []
    for error in errors:
        location = list(prefix) + list(error.get("loc", ()))
        if location and location[0] == "body":
            location = location[1:]
        message = error.get("msg", "invalid value")
        if location and location[0] in ("query", "path", "header"):
            message = f"{location[0]} parameter '{location[1] if len(location) > 1 else ''}': {message}"
        result.append(FieldError(pointer=json_pointer(location), message=message))
    return result


def validation_problem(error: ValidationError, prefix: Sequence[Any]) -> ProblemError:
    errors = field_errors(error.errors(include_url=False), prefix)
    summary = "; ".join(f"{e.pointer}: {e.message}" for e in errors[:5])
    return ProblemError(422, f"the request is invalid: {summary}", errors=errors)


def documented_methods(app: FastAPI, path: str) -> list[str]:
    """The methods the OpenAPI document gives the path (a path template's `{name}` matches one
    segment): the same list clients see, whatever the router's internal layout."""
    templates: list[tuple[re.Pattern[str], list[str]]] | None = getattr(app.state, "path_methods", None)
    if templates is None:
        templates = []
        for template, item in app.openapi().get("paths", {}).items():
            pattern = "/".join(
                "[^/]+" if part.startswith("{") and part.endswith("}") else re.escape(part)
                for part in template.split("/")
            )
            methods = sorted(method.upper() for method in item if method in HTTP_METHODS)
            templates.append((re.compile(pattern), methods))
        app.state.path_methods = templates
    return next((methods for pattern, methods in templates if pattern.fullmatch(path)), [])


def install_handlers(app: FastAPI) -> None:
    @app.exception_handler(ProblemError)
    async def _problem(request: Request, exc: ProblemError) -> JSONResponse:
        return problem_response(exc.status, exc.detail, request.url.path, exc.code, exc.errors, exc.headers)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        raw = list(exc.errors())
        if any(e.get("type") == "json_invalid" for e in raw):
            context = next(e for e in raw if e.get("type") == "json_invalid").get("ctx", {})
            return problem_response(
                400,
                f"the body is not valid JSON: {context.get('error', 'parse error')}",
                request.url.path,
                "malformed_json",
            )
        errors = field_errors(raw)
        summary = "; ".join(f"{e.pointer}: {e.message}" for e in errors[:5])
        return problem_response(422, f"the request is invalid: {summary}", request.url.path, errors=errors)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        detail = exc.detail if isinstance(exc.detail, str) else TITLES.get(exc.status_code, "error")
        headers = getattr(exc, "headers", None)
        methods = documented_methods(request.app, request.url.path) if exc.status_code == 405 else []
        if methods:
            # Starlette names the methods of the first route that matched the path only; a path
            # with GET and DELETE routes must list both (RFC 9110 §15.5.6).
            headers = {**(headers or {}), "Allow": ", ".join(methods)}
        return problem_response(exc.status_code, detail, request.url.path, headers=headers)

    @app.exception_handler(RedisConnectionError)
    @app.exception_handler(RedisTimeoutError)
    @app.exception_handler(RedisOutOfMemoryError)  # noeviction and full: refuse new work, keep the old
    @app.exception_handler(RedisReadOnlyError)  # a replica during failover
    async def _store_down(request: Request, exc: Exception) -> JSONResponse:
        log.warning("job store unreachable: %s", exc)
        return problem_response(
            503,
            "the job store is unreachable; retry shortly",
            request.url.path,
            "store_unavailable",
            headers={"Retry-After": "2"},
        )

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return problem_response(500, "an unexpected error occurred; it has been logged", request.url.path)


def problem_responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI entries for the problem responses a route really returns: problem+json only (a
    `model` here would also document an application/json body that is never sent)."""
    return {
        status: {
            "description": TITLES.get(status, "Error"),
            "content": {PROBLEM_CONTENT_TYPE: {"schema": {"$ref": "#/components/schemas/Problem"}}},
        }
        for status in statuses
    }
