"""Inputs and outputs of the classic-game job types: `matrix.solve` and `continuous.solve`."""

from __future__ import annotations

import functools
import typing
from typing import Annotated, Any, Generic, Literal, TypeVar

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    FiniteFloat,
    RootModel,
    ValidationError,
    ValidationInfo,
    ValidatorFunctionWrapHandler,
    field_validator,
    model_validator,
)
from pydantic_core import InitErrorDetails
from pydantic_core.core_schema import ErrorType as ErrorTypeLiteral

MAX_MATRIX_SIDE = 1000
MAX_PAYOFF = 1e12
"""|payoff| bound: sums over two million fictitious-play iterations stay far from overflow"""
BoundedFloat = Annotated[float, Field(ge=-MAX_PAYOFF, le=MAX_PAYOFF, allow_inf_nan=False)]
MAX_GAME_SECONDS = 600
"""matrix.solve's and continuous.solve's soft time limit (schemas/job_types.py; a test checks they
agree): a longer wall-clock budget could never be spent"""
GameSeconds = Annotated[
    FiniteFloat | None,
    Field(
        gt=0,
        le=MAX_GAME_SECONDS,
        description="Wall-clock budget (at most the job type's time limit, and clamped to what the "
        "deployment leaves it); a run stopped by it still returns its strategy.",
    ),
]
"""the wall-clock budget of the matrix and continuous games"""


def _whole_number_as_int(value: Any) -> Any:
    """12.0 as 12: JSON Schema's integer is any number without a fraction, which strict validation
    (int objects only) would refuse."""
    return int(value) if isinstance(value, float) and value.is_integer() else value


Integer = Annotated[int, BeforeValidator(_whole_number_as_int)]
"""an integer field of a request, as the document's `integer` (12 and 12.0; not "12" nor true)"""
OptionalInteger = Annotated[int | None, BeforeValidator(_whole_number_as_int)]
"""Integer or null (not `Integer | None`: its bounds would reach the JSON schema as 'ge', 'le')"""


class StrictInput(BaseModel):
    """Base of every job input: unknown fields and non-finite numbers are errors, not ignored."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


RootT = TypeVar("RootT")


class ByAlgorithm(RootModel[RootT], Generic[RootT]):
    """A job input that is one of several models told apart by its `algorithm`: each model holds only
    its algorithm's settings, and pydantic writes the `oneOf` and its `discriminator` into the JSON
    Schema. Subclass as `ByAlgorithm[Annotated[A | B, Field(discriminator="algorithm")]]`.

    The wire stays flat (`{"algorithm": "dlp", "guards": 1, ...}`, the chosen model is `.root`). A
    missing (or null) `algorithm` takes `default_algorithm(data)`, and null stays what it was before
    the split, "not given": a null the chosen model cannot hold is dropped (its default applies).
    Errors point into the input as a flat model's would (pydantic puts the chosen tag in front of
    each location); another algorithm's setting is named as such, and an unknown algorithm is an
    error at `algorithm`.

    Validated with the context `{"stored": True}` (the workers do, for a job's stored input), keys
    that are not the chosen model's are dropped instead of refused: an API from before the split
    stored every algorithm's defaults, and its queued jobs must still run."""

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "default_algorithm" not in cls.__dict__ and not cls.__name__.startswith("ByAlgorithm["):
            raise TypeError(f"{cls.__name__} must say its default_algorithm(data)")

    @classmethod
    def default_algorithm(cls, data: dict[str, Any]) -> str:
        raise NotImplementedError

    @classmethod
    def prepare(cls, data: dict[str, Any]) -> dict[str, Any]:
        """The request before its model is chosen (a subclass checks what spans the models here)."""
        return data

    @classmethod
    @functools.cache  # per class: asked on every validation
    def variants(cls) -> dict[str, type[BaseModel]]:
        """algorithm name -> the model holding its settings"""
        found: dict[str, type[BaseModel]] = {}
        for variant in typing.get_args(cls.model_fields["root"].annotation):
            for name in typing.get_args(variant.model_fields["algorithm"].annotation):
                found[name] = variant
        return found

    @model_validator(mode="wrap")
    @classmethod
    def _by_algorithm(cls, data: Any, handler: ValidatorFunctionWrapHandler, info: ValidationInfo) -> Any:
        if isinstance(data, dict):
            data = cls.prepare(data)
            if data.get("algorithm") is None:
                data = {**data, "algorithm": cls.default_algorithm(data)}
            variant = cls.variants().get(data["algorithm"]) if isinstance(data["algorithm"], str) else None
            if variant is not None:
                stored = bool((info.context or {}).get("stored"))
                data = {key: value for key, value in data.items() if _kept(variant, key, value, stored)}
        try:
            return handler(data)
        except ValidationError as error:
            raise ValidationError.from_exception_data(
                error.title, [cls._flat(details, data) for details in error.errors()]
            ) from None

    @classmethod
    def _flat(cls, details: Any, data: Any) -> InitErrorDetails:
        variants = cls.variants()
        algorithm = data.get("algorithm") if isinstance(data, dict) else None
        loc = tuple(details["loc"])
        if isinstance(algorithm, str) and algorithm in variants and loc[:1] == (algorithm,):
            loc = loc[1:]
        kind, ctx = details["type"], details.get("ctx")
        if kind in ("union_tag_invalid", "union_tag_not_found"):
            loc, kind = ("algorithm",), "value_error"
            ctx = {"error": f"must be one of: {', '.join(variants)}"}
        elif kind == "extra_forbidden" and len(loc) == 1 and algorithm in variants:
            owners = [name for name, variant in variants.items() if loc[0] in variant.model_fields]
            if owners:
                kind, names = "value_error", ", ".join(map(repr, owners))
                ctx = {"error": f"{loc[0]} is for algorithm {names}, not {algorithm!r}"}
        if kind not in ERROR_TYPES:  # a validator's own PydanticCustomError: kept as a value error
            kind, ctx = "value_error", {"error": details["msg"]}
        error = InitErrorDetails(type=kind, loc=loc, input=details["input"])
        if ctx is not None:
            error["ctx"] = ctx
        return error


ERROR_TYPES = frozenset(typing.get_args(ErrorTypeLiteral))
"""pydantic-core's own error types, which `ValidationError.from_exception_data` can rebuild"""


def _kept(variant: type[BaseModel], key: str, value: Any, stored: bool) -> bool:
    """Whether a request's key goes on to the chosen model: its own fields (a null only where the
    field holds one: else null is "not given"), and another's non-null setting to be refused by name,
    unless the input is a stored one, whose other settings are an older API's spelt-out defaults."""
    field = variant.model_fields.get(key)
    if field is not None:
        holds_null = field.annotation is None or type(None) in typing.get_args(field.annotation)
        return value is not None or holds_null
    return value is not None and not stored


def when(
    field: str, value: str | int, then: dict[str, Any], otherwise: dict[str, Any] | None = None
) -> dict[str, Any]:
    """JSON Schema for `if field == value then ... else ...` (an absent field takes the `else`),
    to state in the document the rules that a model's validators check across fields."""
    rule: dict[str, Any] = {
        "if": {"required": [field], "properties": {field: {"const": value}}},
        "then": then,
    }
    if otherwise is not None:
        rule["else"] = otherwise
    return rule


def when_given(field: str, json_type: str, then: dict[str, Any], otherwise: dict[str, Any]) -> dict[str, Any]:
    """JSON Schema for `if field is given (as json_type, not null) then ... else ...`."""
    return {
        "if": {"required": [field], "properties": {field: {"type": json_type}}},
        "then": then,
        "else": otherwise,
    }


PayoffRow = Annotated[list[BoundedFloat], Field(min_length=1, max_length=MAX_MATRIX_SIDE)]


class MatrixSolveCommon(StrictInput):
    """What every `matrix.solve` algorithm takes: the payoff matrix and a wall-clock budget."""

    payoff: list[PayoffRow] = Field(
        min_length=1,
        max_length=MAX_MATRIX_SIDE,
        description="The row player's payoffs A[i][j] (zero-sum: the column player gets -A[i][j]); "
        f"rectangular, at most {MAX_MATRIX_SIDE}×{MAX_MATRIX_SIDE}, each |A[i][j]| <= {MAX_PAYOFF:g}.",
        examples=[[[0, -1, 1], [1, 0, -1], [-1, 1, 0]]],
    )
    max_seconds: GameSeconds = None

    @field_validator("payoff")
    @classmethod
    def _rectangular(cls, payoff: list[list[float]]) -> list[list[float]]:
        width = len(payoff[0])
        if not 1 <= width <= MAX_MATRIX_SIDE:
            raise ValueError(f"row 0 has {width} entries; rows need 1 to {MAX_MATRIX_SIDE} entries")
        for index, row in enumerate(payoff):
            if len(row) != width:
                raise ValueError(
                    f"row {index} has {len(row)} entries but row 0 has {width}: rows must be equal"
                )
        return payoff


class MatrixLP(MatrixSolveCommon):
    """'lp': the exact equilibrium by linear programming (HiGHS): the default."""

    algorithm: Literal["lp"] = "lp"


class MatrixFictitiousPlay(MatrixSolveCommon):
    """'fictitious_play': Brown's iterative method."""

    algorithm: Literal["fictitious_play"]
    iterations: Integer = Field(default=20_000, ge=1, le=2_000_000, description="The iteration budget.")
    target_gap: FiniteFloat | None = Field(
        default=None, gt=0, description="Stop early once the duality gap is this small."
    )


class MatrixPolicyGradient(MatrixSolveCommon):
    """'optgradfp': policy gradients with fictitious play on softmax policies (dissertation ch. 5, the
    RPS settings of §5.6.2), and its baselines 'optgrad', 'stackgradfp', 'stackgrad' and 'ca'."""

    algorithm: Literal["optgradfp", "optgrad", "stackgradfp", "stackgrad", "ca"]
    episodes: Integer = Field(default=1000, ge=1, le=20_000, description="ep_max (β = 9 / ep_max).")
    seed: Integer = Field(default=0, ge=0, le=2**31 - 1)


MatrixSolveVariant = MatrixLP | MatrixFictitiousPlay | MatrixPolicyGradient


class MatrixSolveInput(ByAlgorithm[Annotated[MatrixSolveVariant, Field(discriminator="algorithm")]]):
    """`matrix.solve`'s input: the payoff matrix and one algorithm's settings (`algorithm` left out:
    'lp')."""

    @classmethod
    def default_algorithm(cls, data: dict[str, Any]) -> str:
        return "lp"


class ConvergencePoint(BaseModel):
    iteration: int
    metrics: dict[str, float]


class MatrixSolveOutput(BaseModel):
    algorithm: str
    row_strategy: list[float]
    column_strategy: list[float]
    value: float = Field(description="The game value (LP) or the row player's expected payoff (FP).")
    duality_gap: float = Field(description="row_exploitability + column_exploitability; 0 at equilibrium.")
    row_exploitability: float = Field(description="ε_D: the column player's best-response reward.")
    column_exploitability: float = Field(description="ε_A: the row player's best-response reward.")
    row_best_response: int
    column_best_response: int
    average_row_strategy: list[float] | None = Field(
        default=None, description="OptGradFP and its baselines: the row policy averaged over the episodes."
    )
    average_column_strategy: list[float] | None = Field(
        default=None, description="OptGradFP and its baselines: the column policy averaged over the episodes."
    )
    iterations: int
    wall_time_s: float
    stop_reason: str
    convergence: list[ConvergencePoint] = Field(default_factory=list)


CONTINUOUS_PARAMS: dict[str, dict[str, float]] = {"concave_convex": {}, "cournot": {"a": 2.0, "c": 1.0}}


class ContinuousSolveInput(StrictInput):
    model_config = ConfigDict(
        # What _params_for_game and _deepfp_games check, but c < a when both are given.
        json_schema_extra={
            "allOf": [
                when("game", "concave_convex", {"properties": {"params": {"maxProperties": 0}}}),
                when(
                    "game",
                    "cournot",
                    {
                        "properties": {
                            "params": {
                                "propertyNames": {"enum": ["a", "c"]},
                                "properties": {"a": {"exclusiveMinimum": 0}, "c": {"minimum": 0}},
                                "allOf": [  # the default of the one left out: a = 2, c = 1
                                    {
                                        "if": {"not": {"required": ["c"]}},
                                        "then": {"properties": {"a": {"exclusiveMinimum": 1}}},
                                    },
                                    {
                                        "if": {"not": {"required": ["a"]}},
                                        "then": {"properties": {"c": {"exclusiveMaximum": 2}}},
                                    },
                                ],
                            }
                        }
                    },
                ),
                when("algorithm", "deepfp", {"properties": {"iterations": {"maximum": 200_000}}}),
            ]
        }
    )

    game: Literal["concave_convex", "cournot"] = Field(description="Which game of SPEC §1.")
    params: dict[str, BoundedFloat] = Field(
        default_factory=dict,
        description="Game parameters: cournot takes a (price intercept, default 2) and c (unit cost, "
        "default 1) with a > 0 and 0 <= c < a; concave_convex takes none.",
    )
    algorithm: Literal["fictitious_play", "deepfp"] = Field(
        default="fictitious_play",
        description="'fictitious_play': exact best responses to the opponent's mean; 'deepfp': DeepFP "
        "(SPEC §2.2) with a best-response network or an oracle per player (see `best_responses`).",
    )
    best_responses: tuple[Literal["network", "oracle"], Literal["network", "oracle"]] = Field(
        default=("network", "network"),
        description="DeepFP: per player, a best-response network (one sigmoid layer from 2-D noise, "
        "trained on the exact reward) or the exact best-response oracle of SPEC §1.",
    )
    seed: Integer = Field(default=0, ge=0, le=2**31 - 1, description="DeepFP: the random seed.")
    iterations: Integer = Field(
        default=20_000,
        ge=1,
        le=2_000_000,
        description="The iteration budget (DeepFP: games; at most 200,000, about 1 ms each).",
    )
    max_seconds: GameSeconds = None
    initial: tuple[BoundedFloat, BoundedFloat] | None = Field(
        default=None, description="Both players' first actions (default: the middle of each range)."
    )

    @field_validator("iterations")
    @classmethod
    def _deepfp_games(cls, iterations: int, info: ValidationInfo) -> int:
        if info.data.get("algorithm") == "deepfp" and iterations > 200_000:
            raise ValueError("deepfp plays at most 200,000 games")
        return iterations

    @field_validator("params")
    @classmethod
    def _params_for_game(cls, params: dict[str, float], info: ValidationInfo) -> dict[str, float]:
        game = info.data.get("game")
        if game is None:  # the game itself was invalid; that error is reported on its own
            return params
        allowed = CONTINUOUS_PARAMS[game]
        unknown = sorted(set(params) - set(allowed))
        if unknown:
            names = ", ".join(allowed) or "none"
            raise ValueError(f"unknown parameter(s) {unknown} for {game}; it takes: {names}")
        merged = {**allowed, **params}
        if game == "cournot":
            if not merged["a"] > 0:
                raise ValueError("params.a (the price intercept) must be > 0")
            if not 0 <= merged["c"] < merged["a"]:
                raise ValueError("params.c (the unit cost) must satisfy 0 <= c < a")
        return merged


class ContinuousSolveOutput(BaseModel):
    game: str
    params: dict[str, float]
    algorithm: str
    equilibrium: list[float] = Field(description="The mean action of each player's final strategy.")
    analytic_equilibrium: list[float]
    distance: float = Field(description="Euclidean distance of `equilibrium` to the analytic equilibrium.")
    value: list[float] = Field(description="[E r_1, E r_2] under the final mixed strategies.")
    exploitability: float = Field(description="NashConv: the sum of both players' best-response gains.")
    best_response_gains: list[float]
    iterations: int
    wall_time_s: float
    stop_reason: str
    convergence: list[ConvergencePoint] = Field(default_factory=list)


class SleepInput(StrictInput):
    """Debug job: sleeps in `steps` equal slices, reporting progress and honouring cancellation."""

    seconds: FiniteFloat = Field(default=1.0, ge=0, le=60)
    steps: Integer = Field(default=10, ge=1, le=10_000)
    ignore_deadline: bool = Field(
        default=False,
        description="Sleep on past the job's deadline into its soft time limit (the last-resort drill); "
        "by default the sleep ends at the deadline, as every solver's loop does, and succeeds.",
    )


class CrashInput(StrictInput):
    """Debug job: kills the worker process that runs it (a SIGKILL of itself), every attempt."""


class DebugOutput(BaseModel):
    detail: dict[str, Any] = Field(default_factory=dict)
