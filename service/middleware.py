"""Pure ASGI middleware: the request-body size limit (enforced while streaming), the access guard
(API key or a loopback-only open mode, before any body is read) and the access log."""

from __future__ import annotations

import asyncio
import hmac
import json
import logging
import re
import time
import uuid
from dataclasses import dataclass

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
    otherwise make everyone else's request wait behind 50 of its own. Waiting requests — a submit
    or a job read with `Prefer: wait=N` (N > 0), a job's event stream — are many and long and idle
    while they wait, so they are counted apart: at most `waits_per_owner` of one key at once, and
    past that 429 (each holds a connection and polls the store).
    """

    def __init__(self, app: ASGIApp, per_owner: int, waits_per_owner: int) -> None:
        self.app, self.per_owner, self.waits_per_owner = app, per_owner, waits_per_owner
        self.slots: dict[str, asyncio.Semaphore] = {}  # one per configured key (and 'public')
        self.waiting: dict[str, int] = {}

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        owner = scope.get("state", {}).get("owner")
        if scope["type"] != "http" or owner is None:
            await self.app(scope, receive, send)
            return
        if _waits(scope):
            if self.waiting.get(owner, 0) >= self.waits_per_owner:
                detail = (
                    f"this key has {self.waits_per_owner} waiting requests (long polls, event streams) "
                    "open on this API process, its limit: close some, or poll without waiting"
                )
                headers = [(b"retry-after", b"5")]
                await send_problem(scope, send, 429, "too_many_waits", "Too many requests", detail, headers)
                return
            self.waiting[owner] = self.waiting.get(owner, 0) + 1
            try:
                await self.app(scope, receive, send)
            finally:
                self.waiting[owner] -= 1
            return
        slots = self.slots.setdefault(owner, asyncio.Semaphore(self.per_owner))
        async with slots:
            await self.app(scope, receive, send)


JOB_PATH = re.compile(r"^/v1/jobs/[0-9a-f-]{36}$")
STREAM_PATH = re.compile(r"^/v1/jobs/[0-9a-f-]{36}/events/stream$")
PREFER_WAIT = re.compile(rb"(?:^|[;,\s])wait\s*=\s*(\d+(?:\.\d+)?)", re.IGNORECASE)


def _waits(scope: Scope) -> bool:
    """A request that waits: an event stream, or a submit or a job read with `Prefer: wait=N > 0`."""
    method, path = scope["method"], scope["path"]
    if method == "GET" and STREAM_PATH.match(path):
        return True
    if not ((method == "POST" and path == "/v1/jobs") or (method == "GET" and JOB_PATH.match(path))):
        return False
    for name, value in scope.get("headers", []):
        if name == b"prefer" and (match := PREFER_WAIT.search(value)) and float(match.group(1)) > 0:
            return True
    return False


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


HOST_HEADER = re.compile(r"^(?P<name>\[[0-9A-Fa-f:.]+\]|[^:\[\]]+)(?::[0-9]{1,5})?$")
PROXY_HEADERS = (b"forwarded", b"x-forwarded-for", b"x-forwarded-host", b"x-real-ip")


def _host_name(host_header: str) -> str | None:
    """`Host` without its port ('example.org:8000' -> 'example.org', '[::1]:8000' -> '[::1]'); None
    for anything that is no host."""
    match = HOST_HEADER.match(host_header)
    return match.group("name") if match else None


def _origin_host(origin: str) -> str | None:
    """The host name of an `Origin` ('https://example.org:8443' -> 'example.org'); None for 'null'
    and anything that is no http(s) origin."""
    scheme, _, rest = origin.partition("://")
    return _host_name(rest.split("/", 1)[0]) if scheme in ("http", "https") else None


@dataclass(frozen=True)
class BrowserGuards:
    """What an open service (no keys) refuses, each switched off by its own setting: a request that
    did not arrive on loopback (`allow_open`), a `Host` that is neither loopback nor allowed
    (`allowed_hosts`, '*' for any), another site's `Origin` (`allow_foreign_origin`) and a browser's
    `Sec-Fetch-Site: cross-site` (`allow_cross_site`)."""

    allow_open: bool = False
    allowed_hosts: tuple[str, ...] = ()
    allow_foreign_origin: bool = False
    allow_cross_site: bool = False

    @classmethod
    def from_settings(cls, settings: Settings) -> BrowserGuards:
        return cls(
            allow_open=settings.allow_open,
            allowed_hosts=tuple(settings.allowed_host_list),
            allow_foreign_origin=settings.allow_foreign_origin,
            allow_cross_site=settings.allow_cross_site,
        )

    def _host_allowed(self, name: str | None) -> bool:
        if name is None:
            return False
        return is_loopback(name) or "*" in self.allowed_hosts or name.lower() in self.allowed_hosts

    def refusal(self, scope: Scope, headers: dict[bytes, bytes]) -> tuple[str, str] | None:
        """(code, detail) of why this keyless request is refused, None if it may go on."""
        if not self.allow_open and not _arrived_locally(scope, headers):
            return "host_not_allowed", (
                "this service runs without API keys and answers only on localhost; "
                "open it as http://127.0.0.1 or http://localhost, or configure INTERPLAY_API_KEYS"
            )
        host = headers.get(b"host", b"").decode("latin-1")
        if host and not self._host_allowed(_host_name(host)):
            allowed = "".join(f", {name}" for name in self.allowed_hosts)
            return "host_not_allowed", (
                f"this service without API keys answers only to loopback hosts{allowed} "
                "(INTERPLAY_ALLOWED_HOSTS), not to this Host"
            )
        origin = headers.get(b"origin", b"").decode("latin-1")
        if origin and not self.allow_foreign_origin and not self._host_allowed(_origin_host(origin)):
            return "cross_site_refused", "another site's page may not call this service without API keys"
        if headers.get(b"sec-fetch-site") == b"cross-site" and not self.allow_cross_site:
            return "cross_site_refused", "another site's page may not call this service without API keys"
        return None


def _arrived_locally(scope: Scope, headers: dict[bytes, bytes]) -> bool:
    """On a loopback address and not forwarded by a proxy (which would expose the open service to
    whoever reaches the proxy)."""
    server = scope.get("server")
    if server is not None and not is_loopback(str(server[0])):
        return False
    return not any(name in headers for name in PROXY_HEADERS)


class AccessGuardMiddleware:
    """Decides who the caller is before the app reads a byte of the body.

    With keys configured, a request without a valid key is 401 at once (a 20 MB body from a
    stranger is never parsed), and the owner id lands in `scope["state"]["owner"]`. Open mode
    (no keys) keeps a browser's guards (`BrowserGuards`): a request from off this machine (unless
    the operator opted in with `allow_open`), one naming a Host not allowed (a DNS-rebinding page
    in the user's browser), or another site's page calling in, is 403.
    """

    def __init__(self, app: ASGIApp, keys: list[str], guards: BrowserGuards | None = None) -> None:
        self.app = app
        self.keys = [key.encode() for key in keys]
        self.guards = guards or BrowserGuards()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = dict(scope.get("headers", []))
        state = scope.setdefault("state", {})
        if not self.keys:
            refusal = self.guards.refusal(scope, headers)
            if refusal is not None:
                await send_problem(scope, send, 403, refusal[0], "Forbidden", refusal[1])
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


PAGE_POLICY = (
    "default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' blob: data:; "
    "connect-src 'self'; object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'"
)
"""the page: its own script and styles (a legend's swatch sets its colour inline), pictures fetched
as blobs, no frames around it"""
DOCS_POLICY = (
    "default-src 'self'; script-src 'self' 'unsafe-inline' https://cdn.jsdelivr.net; "
    "style-src 'self' 'unsafe-inline' https://cdn.jsdelivr.net; "
    "img-src 'self' data: https://fastapi.tiangolo.com; object-src 'none'; base-uri 'none'; "
    "frame-ancestors 'none'"
)
"""/docs and /redoc: FastAPI's pages load Swagger UI and ReDoc from the CDN with an inline script"""
API_POLICY = "default-src 'none'; frame-ancestors 'none'; base-uri 'none'"
"""JSON, pictures and streams: nothing in them may run or be framed"""


def _security_headers(policy: str) -> list[tuple[bytes, bytes]]:
    return [
        (b"x-content-type-options", b"nosniff"),
        (b"referrer-policy", b"no-referrer"),
        (b"x-frame-options", b"DENY"),
        (b"content-security-policy", policy.encode()),
    ]


PAGE_HEADERS, DOCS_HEADERS, API_HEADERS = map(_security_headers, (PAGE_POLICY, DOCS_POLICY, API_POLICY))


class SecurityHeadersMiddleware:
    """Every response says: no MIME sniffing, no referrer, no framing, and what may run in it (a
    Content-Security-Policy per kind of page); a header the route set itself is kept."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        path = scope.get("path", "")
        if path in ("/docs", "/redoc", "/docs/oauth2-redirect"):
            extra = DOCS_HEADERS
        elif path == "/" or path.startswith("/static/"):
            extra = PAGE_HEADERS
        else:
            extra = API_HEADERS

        async def with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                present = {name.lower() for name, _ in message.get("headers", [])}
                message["headers"] = [*message.get("headers", []), *(h for h in extra if h[0] not in present)]
            await send(message)

        await self.app(scope, receive, with_headers)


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
