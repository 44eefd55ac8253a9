"""Big JSON bodies, fast: parsed with orjson, handled with the cyclic garbage collector paused.

The big bodies (1000-scene predictions, forest tree lists) are mostly numbers. For a 4 MB batch of
1000 scenes (measured, 2026-12-12):
- the stdlib parser took 263 ms, orjson 43 ms;
- the garbage collector's full passes over the ~1M lists such a request creates (none of them in
  cycles) doubled the whole API call: 788 ms with it, ~430 ms with it paused.
Routers opt in with `APIRouter(route_class=FastJSONRoute)`.
"""

from __future__ import annotations

import contextlib
import gc
import json
from collections.abc import Callable, Coroutine, Iterator
from typing import Any

import orjson
from fastapi import Request, Response
from fastapi.routing import APIRoute

BIG_BODY_BYTES = 256 * 1024
"""requests above this run with the garbage collector paused"""
_pauses = 0
_was_enabled = True


@contextlib.contextmanager
def gc_paused() -> Iterator[None]:
    """Pause the cyclic collector (reference counting still frees everything acyclic). Nests, and
    concurrent requests on one event loop share the pause: it ends when the last of them does."""
    global _pauses, _was_enabled
    if _pauses == 0:
        _was_enabled = gc.isenabled()
        gc.disable()
    _pauses += 1
    try:
        yield
    finally:
        _pauses -= 1
        if _pauses == 0 and _was_enabled:
            gc.enable()


class FastJSONRequest(Request):
    async def json(self) -> Any:
        if not hasattr(self, "_json"):
            body = await self.body()
            try:
                self._json = orjson.loads(body)
            except orjson.JSONDecodeError:
                # NaN / Infinity literals and >64-bit integers, which orjson refuses: the stdlib's
                # reading (or its error message) keeps the old answers, e.g. a 422 pointing at a NaN
                self._json = json.loads(body)
        return self._json


def _declared_length(request: Request) -> int:
    try:
        return int(request.headers.get("content-length", "0"))
    except ValueError:
        return 0


class FastJSONRoute(APIRoute):
    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def fast_json_handler(request: Request) -> Response:
            fast = FastJSONRequest(request.scope, request.receive)
            if _declared_length(request) < BIG_BODY_BYTES:
                return await handler(fast)
            with gc_paused():
                return await handler(fast)

        return fast_json_handler
