"""Drill jobs (offered only with INTERPLAY_DEBUG_JOBS): a sleep through the real loop, and a crash."""

from __future__ import annotations

import os
import signal
import time

import torch

from engine.jobs.context import JobCanceledError, JobContext, run_with_context
from engine.solvers.base import Budget, run
from schemas.games import CrashInput, DebugOutput, SleepInput


class SleepStepper:
    """Every step is a sleep: drives the real loop for progress and cancel drills."""

    done = False

    def __init__(self, pause_s: float) -> None:
        self.pause_s = pause_s

    def step(self) -> dict[str, float]:
        time.sleep(self.pause_s)
        return {}


def sleep(params: SleepInput, context: JobContext) -> DebugOutput:
    """debug.sleep: the shared loop over `steps` sleeps, so cancellation and the deadline are
    exercised for real (`ignore_deadline`: the soft time limit instead)."""
    stepper = SleepStepper(params.seconds / params.steps)
    budget = Budget(max_iterations=params.steps)
    if params.ignore_deadline:

        def report(iteration: int, fraction: float, metrics: dict[str, float]) -> None:
            context.progress(fraction, f"sleep: iteration {iteration}", metrics)

        result = run(stepper, budget, on_progress=report, should_stop=context.should_stop)
        if result.stop_reason == "canceled":
            raise JobCanceledError(f"canceled after {result.iterations} iterations")
    else:
        result = run_with_context(stepper, budget, context, "sleep")
    detail = {
        "slept_s": result.elapsed_s,
        "steps": result.iterations,
        "stop_reason": result.stop_reason,
        "torch_threads": torch.get_num_threads(),
    }
    return DebugOutput(detail=detail)


def crash(_params: CrashInput, _context: JobContext) -> DebugOutput:
    """debug.crash: die the way a segfault or the OOM killer would, mid-job."""
    os.kill(os.getpid(), signal.SIGKILL)
    raise AssertionError("unreachable: SIGKILL cannot be caught")


HANDLERS = {"debug.sleep": sleep, "debug.crash": crash}
