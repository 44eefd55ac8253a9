"""Job handlers: a job's validated input and a `JobContext` -> the engine -> its typed output.

One module per job family (`games`, `forest`, `trajectory`, `debug`), each ending in a
`HANDLERS` dict from job-type name to handler; this package merges them once into `HANDLERS`,
which the workers' one Celery task looks up by the job's type.

Adding a job type takes three files:
1. its input and output models, in the family's module under `schemas/`;
2. a `JobTypeSpec` line in `schemas/job_types.py` (the registry the API validates against);
3. its handler, `def handler(params: TheInput, context: JobContext) -> TheOutput`, in the family's
   module here, named in that module's `HANDLERS`. A new family is a new module here with its own
   `HANDLERS`: it is found by name, nothing else to edit.
`tests/engine/test_jobs_registry.py` checks that every registered type has a handler and back.
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable
from typing import Any

from pydantic import BaseModel

from engine.jobs.context import JobCanceledError, JobContext, NullContext, run_with_context
from engine.jobs.forest import evaluate_forest, solve_forest
from engine.jobs.games import continuous_deepfp_solver, solve_continuous, solve_matrix
from engine.jobs.trajectory import evaluate_trajectory, train_trajectory

Handler = Callable[[Any, JobContext], BaseModel]

NOT_FAMILIES = frozenset({"context"})


def _collect() -> dict[str, Handler]:
    handlers: dict[str, Handler] = {}
    for module_info in sorted(pkgutil.iter_modules(__path__), key=lambda info: info.name):
        if module_info.name in NOT_FAMILIES:
            continue
        module = importlib.import_module(f"{__name__}.{module_info.name}")
        for job_type, handler in getattr(module, "HANDLERS", {}).items():
            if job_type in handlers:
                raise RuntimeError(f"job type {job_type!r} has two handlers ({module.__name__} and another)")
            handlers[job_type] = handler
    return handlers


HANDLERS: dict[str, Handler] = _collect()
"""every job type's handler, by job-type name"""

__all__ = [
    "HANDLERS",
    "Handler",
    "JobCanceledError",
    "JobContext",
    "NullContext",
    "continuous_deepfp_solver",
    "evaluate_forest",
    "evaluate_trajectory",
    "run_with_context",
    "solve_continuous",
    "solve_forest",
    "solve_matrix",
    "train_trajectory",
]
