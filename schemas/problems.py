"""RFC 9457 problem details: the single error shape of the HTTP API and of failed jobs."""

from __future__ import annotations

from pydantic import BaseModel, Field

PROBLEM_CONTENT_TYPE = "application/problem+json"
PROBLEM_TYPE_BASE = "https://interplay.dev/problems/"


class FieldError(BaseModel):
    """One offending part of a request, located by a JSON pointer into the body (RFC 6901)."""

    pointer: str = Field(description="JSON pointer to the offending value, e.g. '/input/payoff/0/1'.")
    message: str = Field(description="What is wrong with it and what to send instead.")


class Problem(BaseModel):
    """An error, as `application/problem+json`."""

    type: str = Field(description="A URI naming the kind of problem.")
    title: str = Field(description="Short, human-readable summary of the kind of problem.")
    status: int = Field(description="The HTTP status code (for job errors: the code it would have had).")
    detail: str = Field(default="", description="What went wrong in this occurrence and how to fix it.")
    instance: str | None = Field(default=None, description="The request path or job that produced it.")
    code: str = Field(description="A stable machine-readable error code, e.g. 'validation_error'.")
    errors: list[FieldError] | None = Field(default=None, description="Per-field errors, when any.")

    @classmethod
    def make(
        cls,
        status: int,
        code: str,
        title: str,
        detail: str = "",
        instance: str | None = None,
        errors: list[FieldError] | None = None,
    ) -> Problem:
        return cls(
            type=PROBLEM_TYPE_BASE + code.replace("_", "-"),
            title=title,
            status=status,
            detail=detail,
            instance=instance,
            code=code,
            errors=errors,
        )
