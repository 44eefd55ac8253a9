"""Big JSON bodies, fast: parsed with orjson, with the cyclic garbage collector kept off them.

The big bodies (1000-scene predictions, trajectory rows) are mostly numbers in ~1M lists, none
of them in a cycle: the stdlib parser is ~6× slower than orjson on them, and the collector's full
passes over them cost as much as the rest of the call (BENCHMARKS.md, "orjson, and the collector
kept off big bodies"). So a big body is parsed with the collector paused, then frozen
(`gc.freeze()`: later collections skip it, and everything else alive then) until its request ends
(`gc.unfreeze()`); handlers wrap their own heavy synchronous steps in `gc_paused()`. Neither a
pause nor a freeze stops the collector across an `await` for new objects, so a slow upload or a
long wait for a worker costs other requests nothing. Routers opt in with
`APIRouter(route_class=FastJSONRoute)`.
"""

from __future__ import annotations

import gc
import json
import re
from collections.abc import Callable, Coroutine
from typing import Any

import orjson
from fastapi import Request, Response
from fastapi.routing import APIRoute

from core.gcpause import gc_paused

BIG_BODY_BYTES = 256 * 1024
"""bodies above this are parsed with the collector paused"""
LONG_DIGITS = re.compile(rb"\d{19}")
"""a run this long may be an integer beyond 64 bits, which orjson reads as a float (silently)"""


def loads(body: bytes) -> Any:
    """JSON as the stdlib reads it, at orjson's speed where the two agree: NaN / Infinity literals
    (which orjson refuses) and integers of 19+ digits (which orjson turns into floats) go to the
    stdlib, so their answers stay what they were (e.g. a 422 pointing at a NaN)."""
    if LONG_DIGITS.search(body) is None:
        try:
            return orjson.loads(body)
        except orjson.JSONDecodeError:
            pass
    return json.loads(body)


def dumps(content: Any) -> bytes:
    """Compact JSON; the stdlib for what orjson refuses (strings with lone surrogates)."""
    try:
        return orjson.dumps(content)
    except TypeError:
        return json.dumps(content, separators=(",", ":")).encode()


def freeze_validated(request: Request) -> None:
    """Freeze again once the handler runs, for a request whose body was frozen: the validated models
    (as many objects again) then stay out of the collections too, until the request ends."""
    if getattr(request, "froze", False):
        gc.freeze()


class FastJSONRequest(Request):
    froze = False
    """whether this request froze the collector's tracked objects (to unfreeze when it ends)"""

    async def json(self) -> Any:
        if not hasattr(self, "_json"):
            body = await self.body()
            if len(body) < BIG_BODY_BYTES:
                self._json = loads(body)
            else:
                with gc_paused():
                    self._json = loads(body)
                gc.freeze()  # validation next allocates ~as much again: let its collections skip these
                self.froze = True
        return self._json


class FastJSONRoute(APIRoute):
    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def fast_json_handler(request: Request) -> Response:
            fast = FastJSONRequest(request.scope, request.receive, request._send)
            try:
                return await handler(fast)
            finally:
                if fast.froze:
                    # every frozen request thaws everything when it ends, so cyclic garbage frozen
                    # with it waits one request at most, however many overlap
                    gc.unfreeze()

        return fast_json_handler
