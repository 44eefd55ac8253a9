"""The orjson route class answers exactly as FastAPI's own route; its collector pauses and freezes end.

Two tiny apps, one with `FastJSONRoute` and one with FastAPI's `APIRoute`, both with the service's
error handlers, get the same awkward bodies; every answer must match, status and body.
"""

from __future__ import annotations

import asyncio
import gc
import json
from typing import Any

import httpx
import numpy as np
import pytest
from fastapi import APIRouter, FastAPI
from fastapi.routing import APIRoute
from pydantic import BaseModel

from core.gcpause import gc_paused
from service import fastjson
from service.fastjson import BIG_BODY_BYTES, FastJSONRoute
from service.problems import install_handlers


class Payload(BaseModel):
    values: list[float | None] = []
    count: int = 0
    name: str = ""
    extra: dict[str, Any] = {}


def make_app(route_class: type[APIRoute]) -> FastAPI:
    app = FastAPI()
    install_handlers(app)
    router = APIRouter(route_class=route_class)

    @router.post("/echo")
    async def echo(payload: Payload) -> dict:
        enabled = gc.isenabled()
        await asyncio.sleep(0)  # the request's first wait
        return {
            **payload.model_dump(),
            "gc_enabled": enabled,
            "gc_enabled_after_a_wait": gc.isenabled(),
            "frozen": gc.get_freeze_count(),
        }

    app.include_router(router)
    return app


def answers(route_class: type[APIRoute], bodies: list[bytes]) -> list[tuple[int, Any]]:
    async def run() -> list[tuple[int, Any]]:
        transport = httpx.ASGITransport(app=make_app(route_class))
        async with httpx.AsyncClient(transport=transport, base_url="http://test") as client:
            results = []
            for body in bodies:
                response = await client.post(
                    "/echo", content=body, headers={"content-type": "application/json"}
                )
                results.append((response.status_code, response.json()))
            return results

    return asyncio.run(run())


AWKWARD = [
    b'{"values": [1.5, null, 2]}',
    b'{"values": [NaN, 1]}',  # orjson refuses NaN literals: the stdlib reads it, pydantic decides
    b'{"values": [Infinity]}',
    b'{"values": [1e400]}',
    b'{"count": 18446744073709551616}',  # 2**64: orjson would make it a float
    b'{"count": -9223372036854775809}',
    b'{"extra": {"big": 123456789012345678901234567890}}',
    b'{"values": [0.12345678901234567890123]}',
    b'{"values": [0.0010000000474974513, -1.5e-1234567890123456789, 1E+1234567890123456789]}',
    b'{"extra": {"ids": ["12345678901234567890"]}, "count": -12345678901234567890}',
    b'{"count": 1, "count": 2}',
    b'{"name": "caf\xc3\xa9"}',
    b'\xef\xbb\xbf{"count": 1}',  # a byte-order mark
    b'{"values": [1,',
    b"\xff",
    b"[]",
]


def test_the_route_class_answers_every_awkward_body_as_fastapis_own():
    assert answers(FastJSONRoute, AWKWARD) == answers(APIRoute, AWKWARD)


def test_only_integers_of_19_digits_or_more_go_to_the_stdlib():
    assert fastjson.has_long_integer(b"[1, -18446744073709551616]")
    assert fastjson.has_long_integer(b"12345678901234567890")
    assert fastjson.has_long_integer(b'["12345678901234567890"]')  # in a string: harmless, slower
    # long fractions (float32 values written as float64) and exponents read alike in both parsers
    assert not fastjson.has_long_integer(b"[0.0010000000474974513, 0." + b"1" * 60 + b"]")
    assert not fastjson.has_long_integer(b"[1e-1234567890123456789, 2E+1234567890123456789]")
    assert fastjson.has_long_integer(b"[0." + b"1" * 60 + b", 1" + b"2" * 20 + b"]")


def test_a_big_body_is_parsed_with_the_collector_paused_until_its_request_waits():
    body = json.dumps({"values": [0.25] * (BIG_BODY_BYTES // 5)}).encode()
    assert len(body) > BIG_BODY_BYTES
    seen = []
    original = fastjson.loads

    def spying_loads(raw: bytes) -> Any:
        seen.append(gc.isenabled())
        return original(raw)

    fastjson.loads = spying_loads
    try:
        (status, echoed), (small_status, small) = answers(FastJSONRoute, [body, b'{"count": 3}'])
    finally:
        fastjson.loads = original
    assert seen == [False, True]  # paused for the big body only
    assert status == small_status == 200 and echoed["values"][-1] == 0.25 and small["count"] == 3
    # the big body's pause spans FastAPI's validation and the handler's synchronous start, no wait
    assert not echoed["gc_enabled"] and echoed["gc_enabled_after_a_wait"]
    assert small["gc_enabled"] and small["gc_enabled_after_a_wait"] and gc.isenabled()
    assert echoed["frozen"] > 0 and small["frozen"] == 0  # the big body (and all else alive) frozen
    assert gc.get_freeze_count() == 0  # and thawed when its request ended


def test_the_collector_comes_back_when_the_last_pause_ends_even_after_an_error():
    assert gc.isenabled()
    with gc_paused():
        assert not gc.isenabled()
        with gc_paused():
            assert not gc.isenabled()
        assert not gc.isenabled()  # the outer pause is still on
    assert gc.isenabled()
    first, second = gc_paused(), gc_paused()
    first.__enter__()
    second.__enter__()
    first.__exit__(None, None, None)  # ends before the one opened after it
    assert not gc.isenabled()
    second.__exit__(None, None, None)
    assert gc.isenabled()
    with pytest.raises(RuntimeError), gc_paused():
        raise RuntimeError("the handler failed")
    assert gc.isenabled()


def test_a_collector_disabled_before_stays_disabled():
    gc.disable()
    try:
        with gc_paused():
            pass
        assert not gc.isenabled()
    finally:
        gc.enable()


def test_dumps_writes_what_orjson_refuses():
    assert json.loads(fastjson.dumps({"id": "\ud83d", "x": [1.5, None]})) == {
        "id": "\ud83d",
        "x": [1.5, None],
    }
    assert json.loads(fastjson.dumps({"id": "\ud83d", "x": np.array([[1.5, 2.0]])})) == {
        "id": "\ud83d",
        "x": [[1.5, 2.0]],
    }


def test_dumps_writes_float64_arrays_as_the_same_python_floats():
    values = np.round(np.random.default_rng(0).normal(scale=50, size=(200, 12, 2)), 6)
    values[0, :4] = [[0.0, -0.0], [1e16, 1e-7], [123456.789012, 5e-324], [1.7976931348623157e308, 0.1]]
    assert fastjson.dumps({"rows": list(values)}) == fastjson.dumps({"rows": values.tolist()})
