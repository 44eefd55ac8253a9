"""What a job handler is given (`JobContext`) and the loop wired to it (`run_with_context`).

A handler takes its job's validated input and a `JobContext` (progress, cancellation, logs, the
caller's forests and models, artifacts), so the Celery task that calls it stays a few lines of
glue and the handlers run the same from a notebook (`NullContext`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

from engine.solvers.base import Budget, CanceledError, RunResult, Stepper, run
from forests.records import ForestData

JobCanceledError = CanceledError
"""Raised by a handler (or an evaluator it calls) when the job was canceled."""

ProgressReport = Callable[[float, str, dict[str, float]], None]
"""(fraction of the job done, message, metrics): what `JobContext.progress` takes"""


class JobContext(Protocol):
    @property
    def job_id(self) -> str: ...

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

    def __init__(self, forests: dict[str, ForestData] | None = None) -> None:
        self.forests = forests or {}
        self.artifacts: dict[str, bytes] = {}
        self.models: dict[str, tuple[bytes, dict[str, Any]]] = {}

    def register_model(self, name: str, checkpoint: bytes, info: dict[str, Any]) -> None:
        self.models[name] = (checkpoint, info)

    def model_checkpoint(self, name: str) -> bytes | None:
        if name in self.models:
            return self.models[name][0]
        from core.modelstore import shipped_checkpoint

        path = shipped_checkpoint(name)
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


def scaled(report: ProgressReport, share: float) -> ProgressReport:
    """`report` with fractions mapped into [0, share]: the loop's part of a job that has more to do."""

    def scaled_report(fraction: float, message: str, metrics: dict[str, float]) -> None:
        report(fraction * share, message, metrics)

    return scaled_report


def run_with_context(
    solver: Stepper,
    budget: Budget,
    context: JobContext,
    label: str,
    report: ProgressReport | None = None,
) -> RunResult:
    """The shared loop, wired to a job's cancellation and to `report` (default: the job's progress)."""
    report = report or context.progress

    def on_progress(iteration: int, fraction: float, metrics: dict[str, float]) -> None:
        shown = ", ".join(f"{name}={value:.4g}" for name, value in list(metrics.items())[:3])
        report(fraction, f"{label}: iteration {iteration}" + (f" ({shown})" if shown else ""), metrics)

    result = run(solver, budget, on_progress=on_progress, should_stop=context.should_stop)
    if result.stop_reason == "canceled":
        raise JobCanceledError(f"canceled after {result.iterations} iterations")
    return result
