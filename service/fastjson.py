"""Big JSON bodies, fast: parsed with orjson, with the cyclic garbage collector kept off them.

The big bodies (1000-scene predictions, trajectory rows) are mostly numbers in ~1M lists, none
of them in a cycle: the stdlib parser is ~6× slower than orjson on them, and the collector's full
passes over them cost as much as the rest of the call (BENCHMARKS.md, "orjson, and the collector
kept off big bodies"). So a big body's request runs with the collector paused from its parse to
its first wait (through FastAPI's validation and the handler's synchronous start), and the parsed
body is frozen (`gc.freeze()`: later collections skip it, and everything else alive then) until
the request ends (`gc.unfreeze()`); handlers wrap their own heavy synchronous steps after a wait in
`gc_paused()`. Neither a pause nor a freeze stops the collector across a wait for new objects (the
pause ends at the event loop's next turn), so a slow upload or a long wait for a worker costs other
requests nothing. Routers opt in with `APIRouter(route_class=FastJSONRoute)`.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import json
from collections.abc import Callable, Coroutine
from typing import Any

import orjson
from fastapi import Request, Response
from fastapi.routing import APIRoute
from starlette.background import BackgroundTask

from core.gcpause import gc_paused

BIG_BODY_BYTES = 256 * 1024
"""bodies above this are parsed with the collector paused"""
DIGITS_AS_ZERO = bytes.maketrans(b"123456789", b"000000000")
LONG_RUN = b"0" * 19
"""19 digits, once every digit reads 0"""


def has_long_integer(body: bytes) -> bool:
    """Whether a number in `body` starts with 19+ digits: maybe an integer beyond 64 bits, which
    orjson reads as a float (silently). Digit runs inside a fraction or an exponent do not count:
    they are common (a float32 such as 0.001 written as float64 is 0.0010000000474974513) and both
    parsers read them alike. With `bytes.translate` and `find` (C loops) this is ~1 ms per MB; a
    regular expression for the same took 20 ms per MB on number-dense bodies, as long as orjson's
    whole parse (and counting fraction digits sent those bodies to the 3x slower stdlib)."""
    digits = body.translate(DIGITS_AS_ZERO)
    start = digits.find(LONG_RUN)
    while start >= 0:  # the first find in a run of digits is at its start; later ones follow a digit
        before = body[start - 1 : start] if start else b""
        in_exponent = before == b"-" and body[start - 2 : start - 1] in (b"e", b"E")
        if not before.isdigit() and before not in (b".", b"e", b"E", b"+") and not in_exponent:
            return True
        start = digits.find(LONG_RUN, start + len(LONG_RUN))
    return False


def loads(body: bytes) -> Any:
    """JSON as the stdlib reads it, at orjson's speed where the two agree: NaN / Infinity literals
    (which orjson refuses) and integers of 19+ digits (which orjson turns into floats) go to the
    stdlib, so their answers stay what they were (e.g. a 422 pointing at a NaN)."""
    if not has_long_integer(body):
        try:
            return orjson.loads(body)
        except orjson.JSONDecodeError:
            pass
    return json.loads(body)


def dumps(content: Any) -> bytes:
    """Compact JSON, numpy arrays as nested lists (orjson writes a float64 as it writes the same
    Python float); the stdlib for what orjson refuses (strings with lone surrogates)."""
    try:
        return orjson.dumps(content, option=orjson.OPT_SERIALIZE_NUMPY)
    except TypeError:
        return json.dumps(content, separators=(",", ":"), default=_plain).encode()


def _plain(value: Any) -> Any:
    if hasattr(value, "tolist"):  # a numpy array or scalar
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def freeze_validated(request: Request) -> None:
    """Freeze again once the handler runs, for a request whose body was frozen: the validated models
    (as many objects again) then stay out of the collections too, until the request ends."""
    if getattr(request, "froze", False):
        gc.freeze()


def free_after_sending(request: Request, *objects: Any) -> BackgroundTask | None:
    """For a request whose body was frozen: a background task for its answer that holds the request
    (its parsed body) and `objects` (its validated body, the answer's content) until the answer is
    sent, so they are freed after it, not before: freeing a 1000-scene batch's ~1M objects took
    ~16 ms (measured). None for the others (nothing worth deferring)."""
    return BackgroundTask(_release, request, *objects) if getattr(request, "froze", False) else None


async def _release(*_objects: Any) -> None:
    """Nothing: the task's references go with it, once the answer is out. (Async, so that Starlette
    does not hand it to a worker thread.)"""


class FastJSONRequest(Request):
    froze = False
    """whether this request froze the collector's tracked objects (to unfreeze when it ends)"""
    _pause: contextlib.AbstractContextManager[None] | None = None

    async def json(self) -> Any:
        if not hasattr(self, "_json"):
            body = await self.body()
            if len(body) < BIG_BODY_BYTES:
                self._json = loads(body)
            else:
                self._pause_until_a_wait()
                self._json = loads(body)
                # in the pause: the first collection after it would walk every object just parsed
                gc.freeze()
                self.froze = True
        return self._json

    def _pause_until_a_wait(self) -> None:
        """Pause the collector until this request first waits (the event loop's next turn): the
        parse, FastAPI's validation (~as many objects again) and the handler's synchronous start.
        Collections during validation alone were ~20 ms of a 1000-scene batch (measured)."""
        self._pause = gc_paused()
        self._pause.__enter__()
        asyncio.get_running_loop().call_soon(self.end_pause)

    def end_pause(self) -> None:
        """End this request's pause, if it still holds one."""
        if self._pause is not None:
            pause, self._pause = self._pause, None
            pause.__exit__(None, None, None)


class FastJSONRoute(APIRoute):
    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def fast_json_handler(request: Request) -> Response:
            fast = FastJSONRequest(request.scope, request.receive, request._send)
            try:
                return await handler(fast)
            finally:
                fast.end_pause()  # a handler that never waited
                if fast.froze:
                    # every frozen request thaws everything when it ends, so cyclic garbage frozen
                    # with it waits one request at most, however many overlap
                    gc.unfreeze()

        return fast_json_handler
