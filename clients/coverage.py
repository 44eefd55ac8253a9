"""Coverage helpers of the client: `client.solve_coverage(...)` and `client.evaluate_coverage(...)`.

The result classes are generated twins (clients/_async/coverage.py -> clients/_sync/coverage.py);
the job inputs they send are built in clients/_wire/coverage.py.
"""

from clients._async.coverage import AsyncCoverageEvaluation, AsyncCoverageSolution
from clients._sync.coverage import CoverageEvaluation, CoverageSolution
from clients._wire.coverage import ForestLike

__all__ = [
    "AsyncCoverageEvaluation",
    "AsyncCoverageSolution",
    "CoverageEvaluation",
    "CoverageSolution",
    "ForestLike",
]
