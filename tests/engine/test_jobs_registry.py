"""The job-type registry (schemas) and the handlers (engine) name the same types with the same shapes."""

from __future__ import annotations

import inspect
import typing

from engine.registry import HANDLERS
from schemas.job_types import JOB_TYPES


def test_every_registered_job_type_has_a_handler_and_every_handler_a_type() -> None:
    assert set(HANDLERS) == set(JOB_TYPES)


def test_each_handler_takes_its_types_input_model_and_returns_its_output_model() -> None:
    for name, handler in HANDLERS.items():
        hints = typing.get_type_hints(handler)
        first_parameter = next(iter(inspect.signature(handler).parameters))
        spec = JOB_TYPES[name]
        assert hints[first_parameter] is spec.input_model, name
        assert hints["return"] is spec.output_model, name
