"""A handler's output made ready for the job store, with no broker or store needed (tested alone)."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel

from core.jobstore import dumps


class NonFiniteOutputError(ValueError):
    pass


def checked_output(output: BaseModel) -> dict[str, Any]:
    result = output.model_dump(mode="json")
    try:
        dumps(result)
    except ValueError as error:
        raise NonFiniteOutputError(
            "the result overflowed to a non-finite number; rescale the input (e.g. smaller payoffs)"
        ) from error
    return result
