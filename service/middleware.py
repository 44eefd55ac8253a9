"""Pure ASGI middleware: the request-body size limits (per route, and per job type for a submit,
from Content-Length and while streaming), the access guard (API key or a loopback-only open mode,
before any body is read), the fair share, the submit gate and the access log."""

from __future__ import annotations

import asyncio
import contextlib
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
from core.logs import request_context
from schemas.job_types import offered_job_types
from schemas.problems import PROBLEM_CONTENT_TYPE, Problem
from service.problems import quota_problem
from service.store import JobStore, QuotaExceededError, SubmitLimits, owner_of
from service.submit import leading_type

access_log = logging.getLogger("service.access")


class BodyTooLargeError(HTTPException):
    """An HTTPException so FastAPI's body parser re-raises it as is (it turns other errors into 400)."""

    def __init__(self, max_bytes: int) -> None:
        super().__init__(413, f"the body exceeds the limit of {max_bytes} bytes")
        self.max_bytes = max_bytes


SMALL_BODY_BYTES = 64 * 1024
"""the body of any request but a submit, an upload or a prediction (a cancel has none)"""
BIG_BODY_ROUTES = frozenset(
    {
        ("POST", "/v1/jobs"),
        ("POST", "/v1/forests"),
        ("POST", "/v1/predictions"),
        ("POST", "/v1/predictions/compare"),
    }
)
"""a comparison's scene has a prediction's limits, so its route has a prediction's body limit"""


def _declared_length(scope: Scope) -> int | None:
    for name, value in scope.get("headers", []):
        if name == b"content-length":
            try:
                return int(value)
            except ValueError:
                return None
    return None


class _CountedExchange:
    """A request's `receive` counted against `limit` (BodyTooLargeError past it; None: uncounted),
    replaying a first message already read, and its `send` watched for the response's status."""

    def __init__(self, receive: Receive, send: Send, limit: int | None, first: Message | None = None) -> None:
        self._receive, self._send, self.limit, self._first = receive, send, limit, first
        self.received = len(first.get("body", b"")) if first else 0
        self.status = 0
        """the response's status once it started (0: not yet)"""

    async def receive(self) -> Message:
        if self._first is not None:
            message, self._first = self._first, None
            return message
        message = await self._receive()
        if message["type"] == "http.request" and self.limit is not None:
            self.received += len(message.get("body", b""))
            if self.received > self.limit:
                raise BodyTooLargeError(self.limit)
        return message

    async def send(self, message: Message) -> None:
        if message["type"] == "http.response.start":
            self.status = message["status"]
        await self._send(message)


class BodySizeLimitMiddleware:
    """Answers 413 as soon as Content-Length, or the bytes received so far, exceed the route's
    limit: `max_bytes` for a submit, an upload or a prediction, `SMALL_BODY_BYTES` for the rest
    (a submit's own job type's limit is `SubmitGateMiddleware`'s, which knows the caller).

    A chunked upload is cut off at the first chunk past the limit; nothing past it is buffered.
    """

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    def limit(self, scope: Scope) -> int:
        big = (scope["method"], scope["path"].rstrip("/") or "/") in BIG_BODY_ROUTES
        return self.max_bytes if big else min(self.max_bytes, SMALL_BODY_BYTES)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self.limit(scope)
        declared = _declared_length(scope)
        if declared is not None and declared > limit:
            await self._reject(scope, send, limit)
            return
        exchange = _CountedExchange(receive, send, limit)
        try:
            await self.app(scope, exchange.receive, exchange.send)
        except BodyTooLargeError:
            if not exchange.status:
                await self._reject(scope, send, limit)

    async def _reject(self, scope: Scope, send: Send, limit: int) -> None:
        detail = f"the body exceeds this route's limit of {limit} bytes"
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
PREFER_WAIT_PATTERN = r"(?:^|[;,\t ])wait[\t ]*=[\t ]*([0-9]+(?:\.[0-9]+)?)"
"""`wait=N` in a Prefer header, separated by HTTP's own whitespace (tab, space) only: the route
(`routes/jobs.py`) reads the same pattern, so a request waits for both or for neither"""
PREFER_WAIT = re.compile(PREFER_WAIT_PATTERN.encode(), re.IGNORECASE)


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


SPENDS_TOKEN = frozenset({400, 413, 415, 422})
"""a submit refused for its body spends a rate token as an accepted one does"""


class SubmitGateMiddleware:
    """Guards `POST /v1/jobs` for a known caller, before and while its body is read.

    - Past its key's rate or active-jobs limit it is refused before the body is read: a flood of
      submits then costs one Redis round trip each, not a parse (the create script re-checks both
      atomically; this only answers early).
    - A body that starts with its `type` is held to that type's `max_input_bytes` from its
      Content-Length and while it streams: 413 before it is parsed. A body with its type further
      on is held to the route's limit here and to its type's after the parse.
    - A submit refused for its body (400, 413, 415, 422) spends a token of the key's rate.
    """

    def __init__(self, app: ASGIApp, limits: SubmitLimits, settings: Settings) -> None:
        self.app, self.limits, self.settings = app, limits, settings
        offered = offered_job_types(settings.debug_jobs)
        self.type_limits = {spec.name: spec.max_input_bytes for spec in offered}

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        owner = scope.get("state", {}).get("owner")
        submit = scope["type"] == "http" and scope["method"] == "POST" and scope["path"] == "/v1/jobs"
        if not (submit and owner):
            await self.app(scope, receive, send)
            return
        store = scope["app"].state.store
        try:
            await store.check_submit(owner, self.limits)
        except QuotaExceededError as error:
            problem = quota_problem(error, self.settings)
            headers = [(k.lower().encode(), v.encode()) for k, v in (problem.headers or {}).items()]
            await send_problem(scope, send, 429, problem.code, "Too many requests", problem.detail, headers)
            return
        except RedisError:
            pass  # the create answers 503 itself
        first = await receive()
        job_type = leading_type(first.get("body", b"")) if first["type"] == "http.request" else None
        limit = self.type_limits.get(job_type or "")
        exchange = _CountedExchange(receive, send, limit, first)
        size = max(_declared_length(scope) or 0, exchange.received)
        if job_type is not None and limit is not None and size > limit:
            await self._too_large(scope, send, owner, job_type, limit, size)
            return
        try:
            await self.app(scope, exchange.receive, exchange.send)
        except BodyTooLargeError as error:
            # past the type's limit, counted here: its own 413; past the route's (counted outside): theirs
            if exchange.status or job_type is None or error.max_bytes != limit:
                raise
            await self._too_large(scope, send, owner, job_type, error.max_bytes, exchange.received)
            return
        if exchange.status in SPENDS_TOKEN:
            await self._spend(store, owner)

    async def _too_large(
        self, scope: Scope, send: Send, owner: str, job_type: str, limit: int, size: int
    ) -> None:
        detail = f"a {job_type} request is at most {limit} bytes; this one has at least {size}"
        await send_problem(scope, send, 413, "body_too_large", "Request body too large", detail)
        await self._spend(scope["app"].state.store, owner)

    async def _spend(self, store: JobStore, owner: str) -> None:
        with contextlib.suppress(RedisError):  # the refusal stands; only its charge is lost
            await store.spend_token(owner, self.limits)


PUBLIC_PATHS = frozenset(
    {"/", "/v1/health", "/v1/ready", "/metrics", "/openapi.json", "/docs", "/docs/oauth2-redirect", "/redoc"}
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

    def __init__(
        self,
        app: ASGIApp,
        keys: list[str] | dict[str, str | None],
        guards: BrowserGuards | None = None,
    ) -> None:
        self.app = app
        owners = keys if isinstance(keys, dict) else dict.fromkeys(keys)
        # key bytes -> owner id, decided once: a named owner's id is its name, a bare key's its hash
        self.keys = [(key.encode(), owner_of(key, name)) for key, name in owners.items()]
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
        owner = self._owner(key) if key is not None else None
        if owner is not None:
            state["owner"] = owner
        elif not _public(scope.get("path", "")):
            detail = "a valid API key is required: send 'Authorization: Bearer <key>'"
            challenge = [(b"www-authenticate", b"Bearer")]
            await send_problem(scope, send, 401, "invalid_api_key", "Unauthorized", detail, challenge)
            return
        await self.app(scope, receive, send)

    def _owner(self, key: str) -> str | None:
        presented, found = key.encode(), None
        for known, owner in self.keys:  # every key compared, in constant time each
            if hmac.compare_digest(presented, known):
                found = owner
        return found


PAGE_POLICY = (
    "default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' blob: data:; "
    "connect-src 'self'; object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'"
)
"""the page: its own script and styles (a legend's swatch sets its colour inline), pictures fetched
as blobs, no frames around it"""
DOCS_POLICY = (
    "default-src 'self'; script-src 'self' 'unsafe-inline' https://cdn.jsdelivr.net; "
    "style-src 'self' 'unsafe-inline' https://cdn.jsdelivr.net; worker-src blob:; "
    "img-src 'self' data:; object-src 'none'; base-uri 'none'; frame-ancestors 'none'"
)
"""/docs and /redoc (`routes/docs.py`): Swagger UI and ReDoc from the CDN, pinned and
integrity-checked, started by an inline script"""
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
            with request_context(request_id):  # every log line of the request, and the job it creates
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
