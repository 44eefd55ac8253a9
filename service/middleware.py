"""Pure ASGI middleware: the request-body size limit (enforced while streaming), the access guard
(API key or a loopback-only open mode, before any body is read) and the access log."""

from __future__ import annotations

import asyncio
import hmac
import json
import logging
import time
import uuid

from fastapi import HTTPException
from redis.exceptions import RedisError
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from core.config import Settings
from core.exposure import is_loopback
from schemas.problems import PROBLEM_CONTENT_TYPE, Problem
from service.problems import quota_problem
from service.store import QuotaExceededError, SubmitLimits, owner_of

access_log = logging.getLogger("service.access")


class BodyTooLargeError(HTTPException):
    """An HTTPException so FastAPI's body parser re-raises it as is (it turns other errors into 400)."""

    def __init__(self, max_bytes: int) -> None:
        super().__init__(413, f"the body exceeds the limit of {max_bytes} bytes")


class BodySizeLimitMiddleware:
    """Answers 413 as soon as Content-Length, or the bytes received so far, exceed `max_bytes`.

    A chunked upload is cut off at the first chunk past the limit; nothing past it is buffered.
    """

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        for name, value in scope.get("headers", []):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = -1
                if declared > self.max_bytes:
                    await self._reject(scope, send)
                    return
        received = 0
        response_started = False

        async def limited_receive() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_bytes:
                    raise BodyTooLargeError(self.max_bytes)
            return message

        async def tracking_send(message: Message) -> None:
            nonlocal response_started
            if message["type"] == "http.response.start":
                response_started = True
            await send(message)

        try:
            await self.app(scope, limited_receive, tracking_send)
        except BodyTooLargeError:
            if not response_started:
                await self._reject(scope, send)

    async def _reject(self, scope: Scope, send: Send) -> None:
        detail = f"the body exceeds the limit of {self.max_bytes} bytes"
        await send_problem(scope, send, 413, "body_too_large", "Request body too large", detail)


async def send_problem(
    scope: Scope,
    send: Send,
    status: int,
    code: str,
    title: str,
    detail: str,
    headers: list[tuple[bytes, bytes]] | None = None,
) -> None:
    """Answer with a problem+json before the app runs, and close: the body is never read."""
    problem = Problem.make(status, code, title, detail, scope.get("path"))
    body = json.dumps(problem.model_dump(exclude_none=True)).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", PROBLEM_CONTENT_TYPE.encode()),
                (b"content-length", str(len(body)).encode()),
                (b"connection", b"close"),
                *(headers or []),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})


class FairShareMiddleware:
    """At most `per_owner` requests of one key in this process's handlers at once; the rest wait
    their turn without costing anything.

    The event loop serves ready handlers in turn, so a key with 50 requests in flight would
    otherwise make everyone else's request wait behind 50 of its own. A submit that asks to wait
    for its job (`Prefer: wait`) is not counted while it waits: every such submit spends one of
    the key's rate-limited tokens, and they are meant to be many and long; nor is a long poll
    of one job (`GET /v1/jobs/{id}` with `Prefer: wait`) or its event stream, which hold no CPU
    while they wait.
    """

    def __init__(self, app: ASGIApp, per_owner: int) -> None:
        self.app, self.per_owner = app, per_owner
        self.slots: dict[str, asyncio.Semaphore] = {}  # one per configured key (and 'public')

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        owner = scope.get("state", {}).get("owner")
        if scope["type"] != "http" or owner is None or _waits(scope):
            await self.app(scope, receive, send)
            return
        slots = self.slots.setdefault(owner, asyncio.Semaphore(self.per_owner))
        async with slots:
            await self.app(scope, receive, send)


def _waits(scope: Scope) -> bool:
    if scope["method"] == "GET" and scope["path"].endswith("/events/stream"):
        return True  # a live event stream: long, and idle between events
    return scope["method"] in ("GET", "POST") and any(
        name == b"prefer" and b"wait" in value.lower() for name, value in scope.get("headers", [])
    )


class SubmitGateMiddleware:
    """Refuses a job submit past its key's rate or active-jobs limit before reading the body.

    A flood of submits then costs the API one Redis round trip each instead of a parse and a
    validation, so the event loop stays free for everyone else's requests. The create script
    re-checks both limits atomically; this only answers early.
    """

    def __init__(self, app: ASGIApp, limits: SubmitLimits, settings: Settings) -> None:
        self.app, self.limits, self.settings = app, limits, settings

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        owner = scope.get("state", {}).get("owner")
        if scope["type"] == "http" and scope["method"] == "POST" and scope["path"] == "/v1/jobs" and owner:
            try:
                await scope["app"].state.store.check_submit(owner, self.limits)
            except QuotaExceededError as error:
                problem = quota_problem(error, self.settings)
                headers = [
                    (name.lower().encode(), value.encode()) for name, value in (problem.headers or {}).items()
                ]
                await send_problem(
                    scope, send, 429, problem.code, "Too many requests", problem.detail, headers
                )
                return
            except RedisError:
                pass  # the create answers 503 itself
        await self.app(scope, receive, send)


PUBLIC_PATHS = frozenset(
    {"/", "/v1/health", "/v1/ready", "/openapi.json", "/docs", "/docs/oauth2-redirect", "/redoc"}
)
"""answered without a key: the page, liveness, readiness and the API's own description"""
PUBLIC_PREFIXES = ("/static/",)
"""the page's files"""


def _public(path: str) -> bool:
    return path in PUBLIC_PATHS or path.startswith(PUBLIC_PREFIXES)


def presented_key(headers: dict[bytes, bytes]) -> str | None:
    """The key of `Authorization: Bearer <key>`, else of `X-API-Key`."""
    authorization = headers.get(b"authorization", b"").decode("latin-1")
    if authorization.lower().startswith("bearer "):
        return authorization[7:].strip() or None
    return headers.get(b"x-api-key", b"").decode("latin-1") or None


def _host_name(host_header: str) -> str:
    """`Host` without its port: 'example.org:8000' -> 'example.org', '[::1]:8000' -> '[::1]'."""
    if host_header.startswith("["):
        return host_header.split("]", 1)[0] + "]"
    return host_header.rsplit(":", 1)[0] if host_header.count(":") == 1 else host_header


class AccessGuardMiddleware:
    """Decides who the caller is before the app reads a byte of the body.

    With keys configured, a request without a valid key is 401 at once (a 20 MB body from a
    stranger is never parsed), and the owner id lands in `scope["state"]["owner"]`. Open mode
    (no keys) is for loopback: unless the operator opted in (`allow_open`), a request that did not
    arrive on a loopback address, or names another host in `Host` (a DNS-rebinding page in the
    user's browser), is 403.
    """

    def __init__(self, app: ASGIApp, keys: list[str], allow_open: bool) -> None:
        self.app = app
        self.keys = [key.encode() for key in keys]
        self.allow_open = allow_open

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = dict(scope.get("headers", []))
        state = scope.setdefault("state", {})
        if not self.keys:
            if not self.allow_open and not self._local(scope, headers):
                detail = (
                    "this service runs without API keys and answers only on localhost; "
                    "open it as http://127.0.0.1 or http://localhost, or configure INTERPLAY_API_KEYS"
                )
                await send_problem(scope, send, 403, "host_not_allowed", "Forbidden", detail)
                return
            state["owner"] = owner_of(None)
            await self.app(scope, receive, send)
            return
        key = presented_key(headers)
        if key is not None and any(hmac.compare_digest(key.encode(), known) for known in self.keys):
            state["owner"] = owner_of(key)
        elif not _public(scope.get("path", "")):
            detail = "a valid API key is required: send 'Authorization: Bearer <key>'"
            challenge = [(b"www-authenticate", b"Bearer")]
            await send_problem(scope, send, 401, "invalid_api_key", "Unauthorized", detail, challenge)
            return
        await self.app(scope, receive, send)

    @staticmethod
    def _local(scope: Scope, headers: dict[bytes, bytes]) -> bool:
        server = scope.get("server")
        if server is not None and not is_loopback(str(server[0])):
            return False
        host = headers.get(b"host", b"").decode("latin-1")
        return not host or is_loopback(_host_name(host))


class AccessLogMiddleware:
    """One structured log line per request, with an X-Request-Id (pure ASGI: no body buffering)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        headers = dict(scope.get("headers", []))
        request_id = headers.get(b"x-request-id", b"").decode(errors="replace")[:64] or uuid.uuid4().hex[:16]
        status = 500

        async def send_with_id(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
                message["headers"] = [*message.get("headers", []), (b"x-request-id", request_id.encode())]
            await send(message)

        try:
            await self.app(scope, receive, send_with_id)
        finally:
            access_log.info(
                "%s %s %s",
                scope["method"],
                scope["path"],
                status,
                extra={
                    "request_id": request_id,
                    "status": status,
                    "duration_ms": round((time.perf_counter() - started) * 1000, 2),
                },
            )
