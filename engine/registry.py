"""Every job type's handler, collected from the families this module names (as Celery's `include=`).

Adding a job type takes three files:
1. its input and output models, in the family's module under `schemas/`;
2. a `JobTypeSpec` line in `schemas/job_types.py` (the registry the API validates against);
3. its handler, `def handler(params: TheInput, context: JobContext) -> TheOutput`, in the family's
   jobs module, named in that module's `HANDLERS`. A new family is one more name in `FAMILIES`.
`tests/engine/test_jobs_registry.py` checks that every registered type has a handler and back.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

from pydantic import BaseModel

from engine.jobs.context import JobContext

Handler = Callable[[Any, JobContext], BaseModel]

FAMILIES = (
    "engine.classic.jobs",
    "engine.forest.jobs",
    "engine.coverage.jobs",
    "engine.trajectories.jobs",
    "engine.jobs.debug",
)
"""the modules whose `HANDLERS` dicts (job-type name -> handler) make up the registry"""


def collect(families: tuple[str, ...] = FAMILIES) -> dict[str, Handler]:
    handlers: dict[str, Handler] = {}
    for family in families:
        module = importlib.import_module(family)
        for job_type, handler in module.HANDLERS.items():
            if job_type in handlers:
                raise RuntimeError(f"job type {job_type!r} has two handlers ({family} and another)")
            handlers[job_type] = handler
    return handlers


HANDLERS: dict[str, Handler] = collect()
"""every job type's handler, by job-type name"""
