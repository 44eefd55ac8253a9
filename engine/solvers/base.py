"""The solver interface and the one loop that drives every solver.

The loop owns budgets (iterations, wall clock, the job's deadline), progress reporting, cooperative
cancellation and the convergence curve, so each algorithm only says how to take one step.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal, Protocol, runtime_checkable

from engine.game import MixedStrategy

StopReason = Literal["converged", "iterations", "time", "canceled"]


class CanceledError(Exception):
    """Raised by long evaluators when their `should_stop` check says the work was canceled."""


@runtime_checkable
class Stepper(Protocol):
    """Anything `run()` can drive: a solver, a trainer, a drill; advanced one iteration at a time."""

    @property
    def done(self) -> bool:
        """True once it has converged (an exact solver after its one step)."""
        ...

    def step(self) -> dict[str, float]:
        """Run one iteration; return its metrics (e.g. {'duality_gap': ...})."""
        ...


@runtime_checkable
class Solver(Stepper, Protocol):
    """A game-solving algorithm: a `Stepper` whose state is a pair of mixed strategies."""

    def strategy(self) -> tuple[MixedStrategy, MixedStrategy]:
        """The current (defender, attacker) mixed strategies."""
        ...


@dataclass(frozen=True)
class Budget:
    max_iterations: int
    """stop after this many iterations"""
    max_seconds: float | None = None
    """stop once this much wall-clock time has passed (the strategy so far is still returned)"""


ProgressCallback = Callable[[int, float, dict[str, float]], None]
"""(iteration, fraction of the budget done, latest metrics)"""


@dataclass
class RunResult:
    iterations: int
    elapsed_s: float
    stop_reason: StopReason
    metrics: dict[str, float]
    curve: list[dict[str, float]] = field(default_factory=list)
    """metrics at roughly log-spaced iterations, each with its 'iteration'"""


def run(
    solver: Stepper,
    budget: Budget,
    on_progress: ProgressCallback | None = None,
    should_stop: Callable[[], bool] | None = None,
    progress_interval_s: float = 0.5,
    curve_points: int = 200,
    deadline: float | None = None,
) -> RunResult:
    """Step `solver` until it converges, the budget is spent or `should_stop()` says so.

    `should_stop` and `on_progress` are called between iterations at most every
    `progress_interval_s` (they may touch the network), and always after the last iteration.
    `deadline` (a `time.monotonic()` instant, the job's: `JobContext.deadline`) ends the run with
    'time' whatever `budget.max_seconds` asks, so a solver past its job's time still returns its
    strategy so far; at least one iteration is always taken.
    """
    if budget.max_iterations < 1:
        raise ValueError("the iteration budget must be at least 1")
    started = time.monotonic()
    max_seconds = budget.max_seconds
    if deadline is not None:
        left = max(deadline - started, 0.0)
        max_seconds = left if max_seconds is None else min(max_seconds, left)
    next_report = started + progress_interval_s
    # Log-spaced recording keeps both the early transient and the tail of a long run in ~curve_points rows.
    growth = math.exp(math.log(max(budget.max_iterations, 2)) / max(curve_points - 1, 1))
    next_record = 1.0
    curve: list[dict[str, float]] = []
    metrics: dict[str, float] = {}
    stop_reason: StopReason = "iterations"
    iteration = 0
    while iteration < budget.max_iterations:
        metrics = solver.step()
        iteration += 1
        if iteration >= next_record or solver.done:
            curve.append({"iteration": float(iteration), **metrics})
            while next_record <= iteration:
                next_record = max(next_record * growth, next_record + 1)
        if solver.done:
            stop_reason = "converged"
            break
        now = time.monotonic()
        if max_seconds is not None and now - started >= max_seconds:
            stop_reason = "time"
            break
        if now >= next_report:
            next_report = now + progress_interval_s
            if should_stop is not None and should_stop():
                stop_reason = "canceled"
                break
            if on_progress is not None:
                fraction = _fraction(iteration, now - started, budget.max_iterations, max_seconds)
                on_progress(iteration, fraction, metrics)
    if curve and curve[-1]["iteration"] != iteration:
        curve.append({"iteration": float(iteration), **metrics})
    elapsed = time.monotonic() - started
    if on_progress is not None and stop_reason != "canceled":
        on_progress(iteration, 1.0, metrics)
    return RunResult(
        iterations=iteration, elapsed_s=elapsed, stop_reason=stop_reason, metrics=metrics, curve=curve
    )


def _fraction(iteration: int, elapsed_s: float, max_iterations: int, max_seconds: float | None) -> float:
    fraction = iteration / max_iterations
    if max_seconds:
        fraction = max(fraction, elapsed_s / max_seconds)
    return min(fraction, 1.0)
