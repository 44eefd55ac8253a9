"""What every job handler shares: its `JobContext` and the `run()` loop wired to it.

The handlers themselves live with their game family (`engine/<family>/jobs.py`); `engine.registry`
collects them.
"""

from engine.jobs.context import JobCanceledError, JobContext, NullContext, run_with_context

__all__ = ["JobCanceledError", "JobContext", "NullContext", "run_with_context"]
