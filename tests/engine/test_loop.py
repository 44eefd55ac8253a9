"""The shared solver loop: budgets, cancellation, progress and the convergence curve."""

from __future__ import annotations

import pytest

from engine.solvers.base import Budget, run
from tests.engine.fixtures_engine import Counter


def test_iteration_budget_is_exact() -> None:
    result = run(Counter(), Budget(max_iterations=1234))
    assert result.iterations == 1234 and result.stop_reason == "iterations"
    assert result.curve[-1]["iteration"] == 1234
    assert 50 < len(result.curve) <= 201


def test_convergence_stops_the_loop() -> None:
    result = run(Counter(converge_at=7), Budget(max_iterations=100))
    assert result.iterations == 7 and result.stop_reason == "converged"


def test_wall_clock_budget_stops_and_keeps_the_work() -> None:
    result = run(Counter(pause_s=0.01), Budget(max_iterations=10_000, max_seconds=0.2))
    assert result.stop_reason == "time"
    assert 5 < result.iterations < 100


def test_should_stop_cancels_between_iterations() -> None:
    calls = []
    result = run(
        Counter(pause_s=0.005),
        Budget(max_iterations=100_000),
        should_stop=lambda: len(calls) > 2 or calls.append(1),
        progress_interval_s=0.02,
    )
    assert result.stop_reason == "canceled"
    assert result.iterations < 100_000


def test_progress_reports_fractions_up_to_one() -> None:
    seen: list[float] = []
    run(
        Counter(pause_s=0.001),
        Budget(max_iterations=200),
        on_progress=lambda i, f, m: seen.append(f),
        progress_interval_s=0.01,
    )
    assert seen[-1] == 1.0
    assert seen == sorted(seen)
    assert len(seen) > 2


def test_zero_budget_is_rejected() -> None:
    with pytest.raises(ValueError):
        run(Counter(), Budget(max_iterations=0))
