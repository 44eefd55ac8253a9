"""Client exceptions, all built from the API's problem+json (or a job's `error`)."""

from __future__ import annotations

import httpx

from schemas.jobs import Job
from schemas.problems import Problem


class APIError(Exception):
    """The API answered with an error; `problem` holds its RFC 9457 body."""

    def __init__(self, problem: Problem, response: httpx.Response | None = None) -> None:
        super().__init__(f"{problem.status} {problem.title}: {problem.detail}")
        self.problem = problem
        self.status = problem.status
        self.code = problem.code
        self.response = response

    @classmethod
    def from_response(cls, response: httpx.Response) -> APIError:
        try:
            problem = Problem.model_validate(response.json())
        except ValueError:
            problem = Problem.make(
                response.status_code,
                "http_error",
                response.reason_phrase or "HTTP error",
                response.text[:500],
                str(response.request.url),
            )
        return cls(problem, response)


class JobFailed(Exception):
    def __init__(self, job: Job) -> None:
        detail = job.error.detail if job.error else "no detail"
        super().__init__(f"job {job.id} failed: {detail}")
        self.job = job
        self.problem = job.error


class JobCanceled(Exception):
    def __init__(self, job: Job) -> None:
        super().__init__(f"job {job.id} was canceled")
        self.job = job


class JobTimeout(TimeoutError):
    def __init__(self, job: Job, timeout: float) -> None:
        super().__init__(f"job {job.id} still {job.status} after {timeout:g} s")
        self.job = job
