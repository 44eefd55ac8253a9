"""The registry of job types: name -> input/output schema, time limits, Celery task name.

The API validates inputs against these models and sends tasks by name, so it never needs the
engine; the workers map the same names to engine entry points.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

from pydantic import BaseModel, RootModel

from schemas.coverage import (
    CoverageEvaluateInput,
    CoverageEvaluateOutput,
    CoverageSolveInput,
    CoverageSolveOutput,
)
from schemas.forests import ForestEvaluateInput, ForestEvaluateOutput, ForestSolveInput, ForestSolveOutput
from schemas.games import (
    ContinuousSolveInput,
    ContinuousSolveOutput,
    CrashInput,
    DebugOutput,
    MatrixSolveInput,
    MatrixSolveOutput,
    SleepInput,
)
from schemas.policies import PolicyTrainInput, PolicyTrainOutput
from schemas.trajectories import (
    TrajectoryEvaluateInput,
    TrajectoryEvaluateOutput,
    TrajectoryTrainInput,
    TrajectoryTrainOutput,
)

MIB = 1024 * 1024


@dataclass(frozen=True)
class ModelRef:
    """An input field naming a registered model the job uses, checked at submit (else the job would
    fail on a worker, minutes later): one the caller may use, of this kind, and a forest policy fitting
    the request's m, n and game constants."""

    field: str
    """dotted path in the input; where the chosen algorithm's model has no such field, nothing to check"""
    kind: Literal["forest_policy", "trajectory"]
    builtin: tuple[str, ...] = ()
    """names that need no registry entry (the constant-velocity model)"""
    pool_field: str | None = None
    """a setting that, when given, must equal the policy net's pooling (training goes on with its net)"""


Workload = Literal["solve", "train"]
"""the Celery queues jobs are routed to by type (core/celery_app.py `QUEUES` names their lists)"""


@dataclass(frozen=True)
class JobTypeSpec:
    name: str
    description: str
    input_model: type[BaseModel]
    output_model: type[BaseModel]
    soft_time_limit_s: float
    """the task gets SoftTimeLimitExceeded here and fails cleanly: the last resort, as every loop
    stops earlier at the job's deadline with what it has (engine/jobs/context.py `loop_deadline`)"""
    time_limit_s: float
    """the worker process is killed here"""
    debug: bool = False
    """only offered when INTERPLAY_DEBUG_JOBS is on (tests and fault drills)"""
    max_input_bytes: int = 20 * MIB
    """a request body for this type larger than this is 413 before it is parsed (the service's body
    limit, INTERPLAY_MAX_BODY_BYTES, caps every type; types whose inputs are small say so here)"""
    forest_fields: tuple[str, ...] = ()
    """input fields (dotted paths) holding a forest id or a list of them, checked to exist (and be the
    caller's) at submit time; a field that may also hold an inline forest (coverage jobs) is checked
    only where it holds ids (strings)"""
    model_refs: tuple[ModelRef, ...] = ()
    """input fields naming a registered model the job uses"""
    registers_model: str | None = None
    """the input field naming the model a training job registers (not a shipped model's name)"""
    queue: Workload = "solve"
    """the workload whose workers run it (`interplay worker --queues`): 'train' for the hour-long
    trainings, so that they never hold every worker a minutes-long solve is waiting for"""

    def forest_ids(self, validated: BaseModel) -> list[tuple[str, str]]:
        """(JSON pointer, forest id) of every forest id in `forest_fields`; inline forests are skipped."""
        named: list[tuple[str, str]] = []
        for field in self.forest_fields:
            value = input_value(validated, field)
            pointer = "/input/" + field.replace(".", "/")
            if isinstance(value, str):
                named.append((pointer, value))
            elif isinstance(value, list):
                named += [(f"{pointer}/{i}", item) for i, item in enumerate(value) if isinstance(item, str)]
        return named

    @property
    def task_name(self) -> str:
        return f"interplay.{self.name}"


JOB_TYPES: dict[str, JobTypeSpec] = {
    spec.name: spec
    for spec in [
        JobTypeSpec(
            "matrix.solve",
            "Solve a two-player zero-sum matrix game (up to 1000×1000) by LP or fictitious play.",
            MatrixSolveInput,
            MatrixSolveOutput,
            soft_time_limit_s=600,
            time_limit_s=630,
        ),
        JobTypeSpec(
            "continuous.solve",
            "Solve the concave-convex or Cournot game by fictitious play; compare to the analytic NE.",
            ContinuousSolveInput,
            ContinuousSolveOutput,
            soft_time_limit_s=600,
            time_limit_s=630,
            max_input_bytes=MIB,
        ),
        JobTypeSpec(
            "forest.solve",
            "Solve the forest security game on an uploaded forest: strategy, best response, exploitability.",
            ForestSolveInput,
            ForestSolveOutput,
            soft_time_limit_s=900,
            time_limit_s=930,
            forest_fields=("forest",),
            max_input_bytes=MIB,
            model_refs=(ModelRef("model", "forest_policy"),),
        ),
        JobTypeSpec(
            "forest.evaluate",
            "Score a defender strategy (samples) on a forest: exact exploitability and best response.",
            ForestEvaluateInput,
            ForestEvaluateOutput,
            soft_time_limit_s=600,
            time_limit_s=630,
            forest_fields=("forest",),
        ),
        JobTypeSpec(
            "coverage.solve",
            "Drone coverage of a polygonal forest: surveillance placements (gen / ga / agen) or drones "
            "against lumberjacks (DeepFP), with exploitability.",
            CoverageSolveInput,
            CoverageSolveOutput,
            soft_time_limit_s=900,
            time_limit_s=930,
            forest_fields=("forest",),
        ),
        JobTypeSpec(
            "coverage.evaluate",
            "Score drone placements on a coverage forest: surveillance reward, or rewards and exploitability "
            "against lumberjacks.",
            CoverageEvaluateInput,
            CoverageEvaluateOutput,
            soft_time_limit_s=600,
            time_limit_s=630,
            forest_fields=("forest",),
        ),
        JobTypeSpec(
            "policy.train",
            "Train a defender policy (a CNN from a forest's image to its strategy) over many forests; "
            "registers it by name for forest.solve's algorithm 'policy'.",
            PolicyTrainInput,
            PolicyTrainOutput,
            soft_time_limit_s=3500,
            time_limit_s=3600,
            forest_fields=("forests.uploaded", "forests.validation_uploaded"),
            max_input_bytes=MIB,
            model_refs=(ModelRef("init_model", "forest_policy", pool_field="training.pool"),),
            registers_model="name",
            queue="train",
        ),
        JobTypeSpec(
            "trajectory.train",
            "Train a trajectory predictor (FQA or a thesis baseline: VLSTM, SLSTM, NRI, GN, GSAGE, GAT) "
            "on a dataset; registers the best model by name.",
            TrajectoryTrainInput,
            TrajectoryTrainOutput,
            soft_time_limit_s=3500,
            time_limit_s=3600,
            model_refs=(ModelRef("init_model", "trajectory"),),
            registers_model="name",
            queue="train",
        ),
        JobTypeSpec(
            "trajectory.evaluate",
            "Score a trajectory model on dataset splits: thesis RMSE, future RMSE, ADE/FDE.",
            TrajectoryEvaluateInput,
            TrajectoryEvaluateOutput,
            soft_time_limit_s=600,
            time_limit_s=630,
            model_refs=(ModelRef("model", "trajectory", builtin=("cvm",)),),
        ),
        JobTypeSpec(
            "debug.sleep",
            "Sleep with progress and cooperative cancellation (fault drills).",
            SleepInput,
            DebugOutput,
            soft_time_limit_s=120,
            time_limit_s=130,
            debug=True,
            max_input_bytes=64 * 1024,
        ),
        JobTypeSpec(
            "debug.crash",
            "Kill the worker process running it, every attempt (fault drills).",
            CrashInput,
            DebugOutput,
            soft_time_limit_s=60,
            time_limit_s=70,
            debug=True,
            max_input_bytes=64 * 1024,
        ),
    ]
}


def input_value(validated: BaseModel, field: str) -> Any:
    """The value at a dotted path of a validated input, through a `ByAlgorithm` input's chosen model;
    None where there is no such field (another algorithm's setting)."""
    value: Any = validated
    for part in field.split("."):
        if isinstance(value, RootModel):
            value = value.root
        value = getattr(value, part, None)
    return value


def input_field_set(validated: BaseModel, field: str) -> bool:
    """Whether the request gave the field at this dotted path (rather than leaving its default)."""
    parent, _, name = field.rpartition(".")
    holder = input_value(validated, parent) if parent else validated
    if isinstance(holder, RootModel):
        holder = holder.root
    return isinstance(holder, BaseModel) and name in holder.model_fields_set


def time_limits(spec: JobTypeSpec, max_job_seconds: float) -> tuple[float, float]:
    """(soft, hard) limits of `spec`, capped by the deployment's `max_job_seconds`."""
    hard = min(spec.time_limit_s, max_job_seconds)
    soft = min(spec.soft_time_limit_s, hard * 0.95)
    return soft, hard


def offered_job_types(debug_jobs: bool) -> list[JobTypeSpec]:
    """The job types a deployment offers: the debug ones only when INTERPLAY_DEBUG_JOBS is on."""
    return [spec for spec in JOB_TYPES.values() if debug_jobs or not spec.debug]
