"""Jobs, their progress, events and listings, as they travel over HTTP."""

from __future__ import annotations

import json
import math
from datetime import datetime
from typing import Any, Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, field_validator

from schemas.forests import UUID_PATTERN
from schemas.problems import Problem

JobStatus = Literal["queued", "running", "canceling", "succeeded", "failed", "canceled"]
FINISHED_STATUSES: frozenset[str] = frozenset({"succeeded", "failed", "canceled"})
EventLevel = Literal["debug", "info", "warning", "error"]
EVENT_LEVELS: frozenset[str] = frozenset(get_args(EventLevel))


MAX_METADATA_DEPTH = 16
MAX_METADATA_BYTES = 64 * 1024


def _escape(key: object) -> str:
    return str(key).replace("~", "~0").replace("/", "~1")


def _check_metadata(value: Any, pointer: str, depth: int) -> None:
    if depth > MAX_METADATA_DEPTH:
        raise ValueError(f"{pointer}: nested deeper than {MAX_METADATA_DEPTH} levels")
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"{pointer}: numbers must be finite")
    if isinstance(value, dict):
        for key, child in value.items():
            _check_metadata(child, f"{pointer}/{_escape(key)}", depth + 1)
    elif isinstance(value, list):
        for index, child in enumerate(value):
            _check_metadata(child, f"{pointer}/{index}", depth + 1)


class JobCreate(BaseModel):
    """Body of `POST /v1/jobs`. `input` is validated against the schema of `type`."""

    model_config = ConfigDict(extra="forbid")

    type: str = Field(description="A job type from `GET /v1/job-types`, e.g. 'matrix.solve'.", max_length=100)
    input: dict[str, Any] = Field(description="The job type's input; see its schema in `GET /v1/job-types`.")
    metadata: dict[str, Any] | None = Field(
        default=None,
        description=f"Free-form labels kept with the job and returned unchanged (JSON, at most "
        f"{MAX_METADATA_DEPTH} levels deep and {MAX_METADATA_BYTES // 1024} KiB).",
    )

    @field_validator("metadata")
    @classmethod
    def _bounded_metadata(cls, metadata: dict[str, Any] | None) -> dict[str, Any] | None:
        if metadata is None:
            return None
        _check_metadata(metadata, "/metadata", 1)
        if len(json.dumps(metadata)) > MAX_METADATA_BYTES:
            raise ValueError(f"metadata is larger than {MAX_METADATA_BYTES // 1024} KiB")
        return metadata


class Progress(BaseModel):
    fraction: float = Field(default=0.0, ge=0.0, le=1.0, description="Share of the budget done, 0..1.")
    message: str = Field(default="", description="What the job is doing now.")


class JobSummary(BaseModel):
    """A job as `GET /v1/jobs` lists it: everything but its input and output (GET the job for those)."""

    id: str = Field(json_schema_extra={"pattern": UUID_PATTERN})
    type: str
    status: JobStatus
    error: Problem | None = Field(default=None, description="Set when the job failed.")
    progress: Progress = Field(default_factory=Progress)
    metrics: dict[str, Any] = Field(default_factory=dict, description="The solver's latest metrics.")
    metadata: dict[str, Any] | None = None
    attempt: int = Field(default=0, description="How many times a worker has started this job.")
    created_at: datetime
    started_at: datetime | None = None
    completed_at: datetime | None = None
    artifacts: list[str] = Field(default_factory=list, description="Names under `urls.artifacts`.")
    urls: dict[str, str] = Field(default_factory=dict, description="Links: self, cancel, events, artifacts.")

    @property
    def finished(self) -> bool:
        return self.status in FINISHED_STATUSES


class Job(JobSummary):
    """A job, the unit of every long computation."""

    input: dict[str, Any]
    output: dict[str, Any] | None = Field(default=None, description="Set only once the job succeeded.")


class JobList(BaseModel):
    data: list[JobSummary] = Field(description="Newest first; each without input and output.")
    next_cursor: str | None = Field(description="Pass as `cursor` for the next page; null on the last.")


class Event(BaseModel):
    """One entry of a job's log: lifecycle changes, progress and messages from the solver."""

    seq: int = Field(description="1-based position in the job's log; pass the last seen as `after`.")
    created_at: datetime
    level: EventLevel
    type: str = Field(description="'created', 'started', 'progress', 'log', 'succeeded', 'failed', ...")
    message: str
    data: dict[str, Any] = Field(default_factory=dict)


class JobTypeInfo(BaseModel):
    """One entry of `GET /v1/job-types`."""

    name: str
    description: str
    input_schema: dict[str, Any]
    output_schema: dict[str, Any]
    soft_time_limit_s: float
    time_limit_s: float
    max_input_bytes: int = Field(description="A larger request body for this type is 413.")


class JobTypeList(BaseModel):
    data: list[JobTypeInfo]


class Health(BaseModel):
    status: Literal["ok"]
    version: str


class Usage(BaseModel):
    """What the calling key stores and runs against its quotas (docs/tenancy.md says how bytes are
    counted: what Redis spends on them, allocation and entries included)."""

    stored_bytes: int = Field(description="Bytes charged for the key's jobs, forests and trained models.")
    max_stored_bytes: int = Field(description="The storage quota; a submit or upload past it is 429.")
    artifact_bytes: int = Field(description="Bytes of the key's job artifacts (also in stored_bytes).")
    max_artifact_bytes: int = Field(description="Past it a job's further artifacts are dropped.")
    active_jobs: int = Field(description="Queued and running jobs.")
    max_active_jobs: int
    forests: int = Field(description="Uploaded forests kept.")
    max_forests: int
    models: int = Field(description="Trained models kept.")
    max_models: int


class Readiness(BaseModel):
    status: Literal["ready", "unready"]
    store: bool = Field(description="The job store (Redis) answered.")
    workers: int = Field(description="Workers that sent a heartbeat recently.")
    predictors: int = Field(default=0, description="Predictors (POST /v1/predictions) alive; not required.")
    detail: str = ""
