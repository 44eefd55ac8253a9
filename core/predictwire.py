"""The messages between the API and the predictors (`ip:predict` and the reply lists): a JSON header
line, then float64 values as raw bytes.

A 1000-scene batch holds ~100k [x, y] points each way. As JSON lists, writing, parsing and turning
them into arrays (and back) cost the API and the predictor ~100 ms of a 1000-window CVM request
(measured: ~55 ms for the scenes, ~40 ms for the predictions); as bytes, ~2 ms. The request carries
every agent's observed positions, scene after scene, agent after agent (NaN where unseen), with
`shapes` [[agents, steps], ...] in its header; the answer carries the predictions, [Σ agents,
horizon, 2] in the same order. The API and the predictors must run the same version of it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import orjson

VERSION = 2
"""in every header (`wire`): a predictor refuses requests of another version from 2 on with a problem
the API can read. Version 1 (JSON lists, before the header) cannot be told apart: its predictors
drop these messages as unreadable and this predictor drops its, so a mixed deployment answers 503
prediction_timeout after the API's wait. Upgrade the API and the workers together."""
SEPARATOR = b"\n"
"""ends the header: orjson never writes a raw newline (newlines in strings are escaped)"""


def encode(header: dict[str, Any], values: np.ndarray | None = None) -> bytes:
    """The header as one JSON line, then `values` as C-order float64 bytes (none for a problem)."""
    line = orjson.dumps({**header, "wire": VERSION}) + SEPARATOR
    if values is None:
        return line
    return line + np.ascontiguousarray(values, dtype=np.float64).tobytes()


def decode(message: bytes) -> tuple[dict[str, Any], np.ndarray]:
    """(header, values): the values flat and read-only, a view of `message` (no copy). ValueError
    (orjson.JSONDecodeError is one) for a message that is not one of these."""
    end = message.index(SEPARATOR)
    header = orjson.loads(message[:end])
    if not isinstance(header, dict):
        raise ValueError("the header is not a JSON object")
    return header, np.frombuffer(message, dtype=np.float64, offset=end + 1)


def split_scenes(values: np.ndarray, shapes: list[list[int]]) -> list[np.ndarray]:
    """A request's flat positions -> one [agents, steps, 2] view per scene of `shapes`."""
    sizes = [agents * steps * 2 for agents, steps in shapes]
    if sum(sizes) != len(values):
        raise ValueError(f"{len(values)} values for scenes of {sum(sizes)}")
    ends = np.cumsum(sizes)
    return [
        values[end - size : end].reshape(agents, steps, 2)
        for (agents, steps), size, end in zip(shapes, sizes, ends.tolist(), strict=True)
    ]
