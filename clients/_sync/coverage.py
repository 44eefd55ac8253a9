# Generated from clients/_async/coverage.py by scripts/unasync.py: do not edit.
"""`CoverageSolution` and `CoverageEvaluation`: the results of `client.solve_coverage` and
`client.evaluate_coverage`, with the job's `coverage.png` one call away."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from pydantic import PrivateAttr

from schemas.coverage import CoverageEvaluateOutput, CoverageSolveOutput

if TYPE_CHECKING:
    from clients._sync.client import Client


def _save_artifact(client: Client | None, job_id: str, name: str, path: str | Path) -> Path:
    if client is None:
        raise RuntimeError("this result is not attached to a client")
    picture = client.jobs.artifact(job_id, name)
    target = Path(path)
    target.write_bytes(picture)
    return target


class CoverageSolution(CoverageSolveOutput):
    """The output of a `coverage.solve` job, with its job id."""

    job_id: str
    _client: Client | None = PrivateAttr(default=None)

    def save_plot(self, path: str | Path, name: str = "coverage.png") -> Path:
        """Write the job's `coverage.png` (density, outline, drone discs shaded by P_H, lumberjacks,
        best response) to `path`."""
        return _save_artifact(self._client, self.job_id, name, path)


class CoverageEvaluation(CoverageEvaluateOutput):
    """The output of a `coverage.evaluate` job, with its job id."""

    job_id: str
    _client: Client | None = PrivateAttr(default=None)

    def save_plot(self, path: str | Path, name: str = "coverage.png") -> Path:
        """Write the job's `coverage.png` to `path`."""
        return _save_artifact(self._client, self.job_id, name, path)
