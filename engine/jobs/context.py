"""What a job handler is given (`JobContext`) and the loop wired to it (`run_with_context`).

A handler takes its job's validated input and a `JobContext` (progress, cancellation, logs, the
caller's forests and models, artifacts, the deadline), so the Celery task that calls it stays a few
lines of glue and the handlers run the same from a notebook (`NullContext`).

The deadline is how a job ends inside its time: the worker sets it from the task's soft time limit
less a reserve (`loop_deadline`), every `run_with_context` loop stops there with stop_reason 'time'
whatever its budget asked, and the handler spends the reserve on what comes after the loop
(evaluation, artifacts). The soft time limit itself stays the last resort.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any, Protocol

from engine.solvers.base import Budget, CanceledError, RunResult, Stepper, run
from media.records import ForestData

JobCanceledError = CanceledError
"""Raised by a handler (or an evaluator it calls) when the job was canceled."""

ProgressReport = Callable[[float, str, dict[str, float]], None]
"""(fraction of the job done, message, metrics): what `JobContext.progress` takes"""


RESERVE_FRACTION = 0.25
RESERVE_MIN_S = 60.0
RESERVE_MAX_S = 300.0
"""of a job's soft time limit, kept after its loops for the work that follows (the exact
evaluators, pictures, registering a model): a quarter, at least a minute and at most five (the
trainers' scoring of their final model takes well under that; their schemas' budgets already leave
more where it takes longer, as policy.train's 2400 s), and at most half, for the seconds-long
limits of tests. forest.solve's 900 s keep 225 s; trajectory.train's 3500 s, 300 s."""


def loop_deadline(started: float, soft_limit_s: float) -> float:
    """The deadline of a job started at `started` (`time.monotonic()`) with this soft time limit."""
    reserve = min(max(RESERVE_MIN_S, RESERVE_FRACTION * soft_limit_s), RESERVE_MAX_S)
    return started + soft_limit_s - min(reserve, 0.5 * soft_limit_s)


class JobContext(Protocol):
    @property
    def job_id(self) -> str: ...
    @property
    def deadline(self) -> float | None:
        """The `time.monotonic()` instant the job's loops must end by (None: no limit)."""
        ...

    def progress(self, fraction: float, message: str, metrics: dict[str, float]) -> None: ...
    def should_stop(self) -> bool: ...
    def log(self, message: str, level: str = "info", data: dict[str, Any] | None = None) -> None: ...
    def forest(self, forest_id: str) -> ForestData: ...
    def save_artifact(self, name: str, data: bytes, content_type: str) -> None: ...
    def register_model(self, name: str, checkpoint: bytes, info: dict[str, Any]) -> None: ...
    def model_checkpoint(self, name: str) -> bytes | None: ...


class NullContext:
    """A context for library use: no progress, never canceled; forests from a dict, artifacts and
    models kept in memory (models fall back to the shipped ones)."""

    job_id = "library"
    deadline: float | None = None
    """library use has no time limit"""

    def __init__(self, forests: dict[str, ForestData] | None = None) -> None:
        self.forests = forests or {}
        self.artifacts: dict[str, bytes] = {}
        self.models: dict[str, tuple[bytes, dict[str, Any]]] = {}

    def register_model(self, name: str, checkpoint: bytes, info: dict[str, Any]) -> None:
        self.models[name] = (checkpoint, info)

    def model_checkpoint(self, name: str) -> bytes | None:
        if name in self.models:
            return self.models[name][0]
        from core.modelstore import CHECKOUT_MODELS_DIR, shipped_checkpoint

        path = shipped_checkpoint(name, CHECKOUT_MODELS_DIR)  # the checkout's: the engine reads no settings
        return path.read_bytes() if path else None

    def forest(self, forest_id: str) -> ForestData:
        if forest_id not in self.forests:
            raise ValueError(f"unknown forest {forest_id!r}")
        return self.forests[forest_id]

    def save_artifact(self, name: str, data: bytes, content_type: str) -> None:
        self.artifacts[name] = data

    def progress(self, fraction: float, message: str, metrics: dict[str, float]) -> None:
        pass

    def should_stop(self) -> bool:
        return False

    def log(self, message: str, level: str = "info", data: dict[str, Any] | None = None) -> None:
        pass


def scaled(report: ProgressReport, share: float, start: float = 0.0) -> ProgressReport:
    """`report` with fractions mapped into [start, start + share]: one part of a job that has more
    to do."""

    def scaled_report(fraction: float, message: str, metrics: dict[str, float]) -> None:
        report(start + fraction * share, message, metrics)

    return scaled_report


def seconds_left(context: JobContext) -> float | None:
    """Seconds until the job's deadline (0 once past it; None without one)."""
    if context.deadline is None:
        return None
    return max(context.deadline - time.monotonic(), 0.0)


def clamped_seconds(requested: float, context: JobContext, label: str) -> float:
    """A wall-clock budget within the job's deadline. A cut is logged: the budget stays as the
    schema documents it, and the job type's time limit is what it cannot pass."""
    left = seconds_left(context)
    if left is None or requested <= left:
        return requested
    if requested > left + 1.0:  # not the rounding of a budget clamped a moment ago
        context.log(
            f"{label}: a budget of {requested:g} s runs past the job's time limit; clamped to {left:.0f} s",
            "warning",
            {"requested_s": requested, "clamped_s": left},
        )
    return left


def run_with_context(
    solver: Stepper,
    budget: Budget,
    context: JobContext,
    label: str,
    report: ProgressReport | None = None,
) -> RunResult:
    """The shared loop, wired to a job's cancellation, its deadline (a longer `budget.max_seconds`
    is clamped: the run ends with 'time' and its result so far) and to `report` (default: the
    job's progress)."""
    report = report or context.progress
    if budget.max_seconds is not None:
        budget = replace(budget, max_seconds=clamped_seconds(budget.max_seconds, context, label))

    def on_progress(iteration: int, fraction: float, metrics: dict[str, float]) -> None:
        shown = ", ".join(f"{name}={value:.4g}" for name, value in list(metrics.items())[:3])
        report(fraction, f"{label}: iteration {iteration}" + (f" ({shown})" if shown else ""), metrics)

    result = run(
        solver, budget, on_progress=on_progress, should_stop=context.should_stop, deadline=context.deadline
    )
    if result.stop_reason == "canceled":
        raise JobCanceledError(f"canceled after {result.iterations} iterations")
    return result
