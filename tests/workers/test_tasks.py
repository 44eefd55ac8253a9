"""Task-body helpers that need no broker."""

from __future__ import annotations

import pytest
from pydantic import BaseModel

from workers.outputs import NonFiniteOutputError, checked_output


class Output(BaseModel):
    value: float


def test_non_finite_output_is_refused_with_a_clear_error() -> None:
    assert checked_output(Output(value=1.5)) == {"value": 1.5}
    with pytest.raises(NonFiniteOutputError, match="non-finite"):
        checked_output(Output(value=float("inf")))
