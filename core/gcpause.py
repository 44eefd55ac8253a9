"""`gc_paused()`: the cyclic garbage collector off around code that builds ~1M acyclic objects
(a big JSON batch, parsed or written). Shared by the API (`service.fastjson`) and the predictor,
so it imports nothing heavy."""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator

_pauses = 0
_was_enabled = True


@contextlib.contextmanager
def gc_paused() -> Iterator[None]:
    """Pause the cyclic collector (reference counting still frees everything acyclic); nests.
    Use it around synchronous code only: a pause held across an `await` would hold it for every
    other request on the event loop too."""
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
