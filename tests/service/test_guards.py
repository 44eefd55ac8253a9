"""Open mode (no keys) keeps a browser's guards: the real `AccessGuardMiddleware` in process, in
front of a one-route app, over httpx's ASGI transport (the stack's own drill of the loopback default
is tests/service/test_limits.py::test_open_mode_answers_only_to_localhost)."""

from __future__ import annotations

import asyncio
import re

import httpx
import pytest
from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import PlainTextResponse
from starlette.routing import Route

from core.config import Settings
from service.middleware import AccessGuardMiddleware, BrowserGuards
from service.routes.docs import PINNED
from tests.stack import Stack


async def _ok(request: Request) -> PlainTextResponse:
    return PlainTextResponse(request.scope["state"]["owner"])


ROUTES = [Route("/v1/jobs", _ok, methods=["GET", "POST"])]


def status(
    guards: BrowserGuards, headers: dict[str, str], base: str = "http://127.0.0.1", method: str = "GET"
) -> int:
    app = AccessGuardMiddleware(Starlette(routes=ROUTES), [], guards)

    async def call() -> int:
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url=base) as client:
            files = {"file": ("forest.png", b"\x89PNG", "image/png")} if method == "POST" else None
            return (await client.request(method, "/v1/jobs", headers=headers, files=files)).status_code

    return asyncio.run(call())


FOREIGN = [
    {"Host": "attacker.example"},
    {"Origin": "https://attacker.example"},
    {"Sec-Fetch-Site": "cross-site"},
]


@pytest.mark.parametrize("headers", FOREIGN, ids=["host", "origin", "sec-fetch-site"])
def test_open_mode_still_refuses_foreign_hosts_origins_and_cross_site_pages(headers: dict[str, str]) -> None:
    opened = BrowserGuards(allow_open=True)
    assert status(opened, {}, base="http://10.0.0.5", method="GET") == 403  # its Host is not allowed either
    assert status(opened, headers) == 403
    assert status(opened, {"Sec-Fetch-Site": "cross-site"}, method="POST") == 403  # a cross-site upload
    assert status(opened, {"Origin": "http://127.0.0.1:8000", "Sec-Fetch-Site": "same-origin"}) == 200


def test_each_guard_is_switched_off_by_its_own_setting() -> None:
    lan = BrowserGuards(allow_open=True, allowed_hosts=("forest.example",))
    assert status(lan, {"Host": "forest.example:8000", "Origin": "http://forest.example:8000"}) == 200
    assert status(lan, {"Host": "FOREST.example"}) == 200  # host names are case-insensitive
    assert status(lan, {"Host": "attacker.example"}) == 403
    any_host = BrowserGuards(allow_open=True, allowed_hosts=("*",))
    assert status(any_host, {"Host": "attacker.example"}) == 200
    foreign_origin, cross_site = {"Origin": "https://a.example"}, {"Sec-Fetch-Site": "cross-site"}
    assert status(BrowserGuards(allow_open=True, allow_foreign_origin=True), foreign_origin) == 200
    assert status(BrowserGuards(allow_open=True), foreign_origin) == 403
    assert status(BrowserGuards(allow_open=True, allow_cross_site=True), cross_site) == 200
    # without allow_open, a request that did not arrive on loopback is refused whatever the Host
    assert status(BrowserGuards(allowed_hosts=("*",)), {}, base="http://10.0.0.5") == 403


def test_the_settings_name_the_guards() -> None:
    hosts = " Forest.example, , lan.local "
    settings = Settings(allow_open=True, allowed_hosts=hosts, allow_foreign_origin=True)
    guards = BrowserGuards.from_settings(settings)
    assert guards == BrowserGuards(True, ("forest.example", "lan.local"), True, False)


def test_every_response_carries_the_security_headers(stack: Stack) -> None:
    """The page, the API's JSON, a refusal, a 404 and the docs: no sniffing, no framing, a policy."""
    for path, policy in (
        ("/", "script-src 'self';"),
        ("/static/app.js", "script-src 'self';"),
        ("/v1/health", "default-src 'none'"),
        ("/v1/jobs/no-such-job", "default-src 'none'"),
        ("/docs", "https://cdn.jsdelivr.net"),
    ):
        response = httpx.get(stack.url + path)
        assert response.headers["x-content-type-options"] == "nosniff", path
        assert response.headers["x-frame-options"] == "DENY", path
        csp = response.headers["content-security-policy"]
        assert "frame-ancestors 'none'" in csp and policy in csp, (path, csp)
    refused = httpx.get(stack.url + "/v1/jobs", headers={"Host": "attacker.example"})
    assert refused.status_code == 403 and refused.headers["x-content-type-options"] == "nosniff"


def test_the_docs_pages_load_only_pinned_integrity_checked_scripts(stack: Stack) -> None:
    """The docs run on the origin that holds a key: every script and style they load from the CDN
    names one exact release and carries its SRI hash."""
    for path in ("/docs", "/redoc"):
        page = httpx.get(stack.url + path)
        assert page.status_code == 200, path
        external = re.findall(r'<(?:script|link)[^>]+(?:src|href)="(https://[^"]+)"[^>]*>', page.text)
        assert external, path
        for tag in re.findall(r"<(?:script|link)[^>]+https://[^>]+>", page.text):
            url = re.search(r'(?:src|href)="([^"]+)"', tag).group(1)
            assert re.search(r"@\d+\.\d+\.\d+/", url), url  # an exact version, not @5
            assert f'integrity="{PINNED[url]}"' in tag and 'crossorigin="anonymous"' in tag, tag
    for integrity in PINNED.values():
        assert re.fullmatch(r"sha384-[A-Za-z0-9+/]{64}", integrity)
