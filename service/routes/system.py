"""/v1/health, /v1/ready, /v1/usage and /v1/job-types."""

from __future__ import annotations

from fastapi import APIRouter

from core import jobstore as js
from core import modelstore
from schemas.job_types import JOB_TYPES, time_limits
from schemas.jobs import Health, JobTypeInfo, JobTypeList, Readiness, Usage
from service import __version__
from service.deps import OwnerDep, SettingsDep, StoreDep
from service.problems import ProblemError, problem_responses, store_unavailable

router = APIRouter(prefix="/v1", tags=["system"])
HEARTBEAT_WINDOW_S = 15.0


@router.get("/health", operation_id="health", response_model=Health)
async def health() -> Health:
    """Liveness: the API process answers."""
    return Health(status="ok", version=__version__)


@router.get("/ready", operation_id="ready", response_model=Readiness, responses=problem_responses(503))
async def ready(store: StoreDep) -> Readiness:
    """Readiness: the job store answers and at least one worker sent a heartbeat recently."""
    try:
        await store.ping()
        workers = await store.workers_alive(HEARTBEAT_WINDOW_S)
        predictors = await store.predictors_alive(HEARTBEAT_WINDOW_S)
    except Exception as error:
        raise store_unavailable("the job store", error) from error
    if workers == 0:
        raise ProblemError(
            503,
            "no worker has sent a heartbeat in the last 15 s",
            code="no_workers",
            headers={"Retry-After": "5"},
        )
    return Readiness(status="ready", store=True, workers=workers, predictors=predictors)


@router.get("/usage", operation_id="usage", response_model=Usage, responses=problem_responses(401, 503))
async def usage(store: StoreDep, settings: SettingsDep, owner: OwnerDep) -> Usage:
    """What your key stores and runs, against its quotas."""
    try:
        async with store.redis.pipeline(transaction=False) as pipe:
            pipe.hmget(js.usage_key(owner), ["stored_bytes", "artifact_bytes"])
            pipe.scard(js.active_key(owner))
            pipe.scard(js.forests_key(owner))
            pipe.hlen(modelstore.models_key(owner))
            (stored, artifacts), active, forests, models = await pipe.execute()
    except Exception as error:
        raise store_unavailable("the job store", error) from error
    return Usage(
        stored_bytes=max(0, int(stored or 0)),
        max_stored_bytes=settings.max_stored_bytes,
        artifact_bytes=max(0, int(artifacts or 0)),
        max_artifact_bytes=settings.max_artifact_bytes,
        active_jobs=int(active),
        max_active_jobs=settings.max_active_jobs,
        forests=int(forests),
        max_forests=settings.max_forests,
        models=int(models),
        max_models=settings.max_models,
    )


@router.get(
    "/job-types", operation_id="job-types-list", response_model=JobTypeList, responses=problem_responses(401)
)
async def job_types(settings: SettingsDep, _owner: OwnerDep) -> JobTypeList:
    """Every job type with its input and output JSON schemas and time limits."""
    entries = []
    for spec in JOB_TYPES.values():
        if spec.debug and not settings.debug_jobs:
            continue
        soft, hard = time_limits(spec, settings.max_job_seconds)
        entries.append(
            JobTypeInfo(
                name=spec.name,
                description=spec.description,
                input_schema=spec.input_model.model_json_schema(),
                output_schema=spec.output_model.model_json_schema(),
                soft_time_limit_s=soft,
                time_limit_s=hard,
                max_input_bytes=spec.max_input_bytes,
            )
        )
    return JobTypeList(data=entries)
