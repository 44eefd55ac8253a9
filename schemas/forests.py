"""Forests (the resource) and the forest-game job types: `forest.solve`, `forest.evaluate`.

Over 400 lines on purpose: one job family's wire shapes (the forest resource, each algorithm's
settings and `forest.solve`'s input by algorithm), as the other families' modules under `schemas/`
are.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from datetime import datetime
from typing import Annotated, Any, Literal, get_args

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    FiniteFloat,
    ValidationInfo,
    field_validator,
    model_validator,
)

from schemas.games import ByAlgorithm, Integer, OptionalInteger, StrictInput, when, when_given
from schemas.trajectories import MODEL_NAME_PATTERN

MAX_TREES = 100_000
MAX_RESOURCES = 64
MAX_DEEPFP_RESOURCES = 16
MAX_SAMPLES = 100_000
MAX_DOUBLE_ORACLE_ITERATIONS = 10_000
MAX_EVALUATED_POSITIONS = 200_000
"""samples × resources a strategy to evaluate may hold (the exact search costs ~36k stops × this)"""
PRESET_NAMES = ("F1", "F2", "F3", "F4", "F5")
UUID_PATTERN = r"^[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}$"
ForestId = Annotated[str, Field(pattern=UUID_PATTERN, description="A forest id from `POST /v1/forests`.")]


UnitCoordinate = Annotated[FiniteFloat, Field(ge=-1, le=1)]
"""x or y of a point in the unit disk (being inside the disk itself is checked per point)"""


class ForestCreate(BaseModel):
    """JSON body of `POST /v1/forests`: a tree list or a preset (images go as multipart)."""

    model_config = ConfigDict(
        extra="forbid",
        allow_inf_nan=False,
        # Exactly one of the two, as the route checks; null counts as absent. (if/then/else rather
        # than oneOf: client generators read a oneOf beside properties as a union of its branches.)
        json_schema_extra=when_given(
            "trees",
            "array",
            {"properties": {"preset": {"type": "null"}}},
            {"required": ["preset"], "properties": {"preset": {"type": "string"}}},
        ),
    )

    trees: list[tuple[UnitCoordinate, UnitCoordinate]] | None = Field(
        default=None,
        min_length=1,
        max_length=MAX_TREES,
        description=f"Tree positions [x, y] inside the unit disk (1 to {MAX_TREES:,}).",
    )
    preset: Literal["F1", "F2", "F3", "F4", "F5"] | None = Field(
        default=None, description="One of the thesis's representative forests."
    )
    name: str | None = Field(default=None, max_length=200)


class ForestInfo(BaseModel):
    id: str = Field(json_schema_extra={"pattern": UUID_PATTERN})
    kind: Literal["image", "trees", "preset"]
    trees_total: float = Field(description="Trees in the forest (a density's total mass).")
    preset: str | None = None
    name: str | None = None
    tree_count: int | None = Field(default=None, description="Points of a tree list.")
    grid_size: int | None = Field(default=None, description="Side of a density grid.")
    created_at: datetime
    urls: dict[str, str] = Field(default_factory=dict)


class ForestParams(StrictInput):
    """Forest game constants (SPEC §2; DeepFP chapter defaults) and evaluation settings."""

    guard_radius: FiniteFloat = Field(default=0.1, gt=0, le=1, description="R_g")
    chop_radius: FiniteFloat = Field(
        default=0.04,
        ge=0.01,
        le=0.2,
        description="R_l, in [0.01, 0.2]: chop fields are exact on a 0.005 grid; their cost grows as R_l²",
    )
    ambush_penalty: FiniteFloat = Field(default=4.0, ge=0, le=1e6, description="r_pen")
    samples: Integer = Field(default=1000, ge=1000, le=20_000, description="Samples of each mixed strategy.")
    seed: Integer = Field(default=0, ge=0, le=2**31 - 1)


class PolarStrategy(BaseModel):
    """A mixed strategy as samples of pure actions: samples[k][resource] = [radius, angle] (polar)
    or [x, y] (cartesian); either way every position lies in the unit disk."""

    model_config = ConfigDict(
        allow_inf_nan=False,
        # _inside_the_disk for polar samples (cartesian ones need x² + y² <= 1: not expressible).
        json_schema_extra={
            "allOf": [
                when(
                    "coordinates",
                    "cartesian",
                    {},
                    {
                        "properties": {
                            "samples": {
                                "items": {"items": {"prefixItems": [{"minimum": 0, "maximum": 1 + 1e-9}]}}
                            }
                        }
                    },
                )
            ]
        },
    )

    samples: list[
        Annotated[list[tuple[FiniteFloat, FiniteFloat]], Field(min_length=1, max_length=MAX_RESOURCES)]
    ] = Field(min_length=1, max_length=MAX_SAMPLES)
    coordinates: Literal["polar", "cartesian"] = Field(default="polar", validate_default=True)

    @field_validator("samples")
    @classmethod
    def _rectangular(cls, samples: list[list[tuple[float, float]]]) -> list[list[tuple[float, float]]]:
        width = len(samples[0])
        if not 1 <= width <= MAX_RESOURCES:
            raise ValueError(f"each sample needs 1 to {MAX_RESOURCES} resources")
        if width * len(samples) > MAX_EVALUATED_POSITIONS:
            raise ValueError(
                f"samples × resources is {width * len(samples)}; at most {MAX_EVALUATED_POSITIONS}"
            )
        for index, sample in enumerate(samples):
            if len(sample) != width:
                raise ValueError(f"sample {index} has {len(sample)} resources but sample 0 has {width}")
        return samples

    @field_validator("coordinates")
    @classmethod
    def _inside_the_disk(cls, coordinates: str, info: ValidationInfo) -> str:
        for index, sample in enumerate(info.data.get("samples") or []):
            for resource, (a, b) in enumerate(sample):
                radius = a if coordinates == "polar" else math.hypot(a, b)
                if not 0 <= radius <= 1 + 1e-9:
                    raise ValueError(
                        f"sample {index}, resource {resource}: radius {radius:g} is outside [0, 1]"
                    )
        return coordinates

    def polar(self) -> list[list[tuple[float, float]]]:
        """The samples as [radius, angle in [0, 2π)]."""
        if self.coordinates == "polar":
            return [[(r, phi % (2 * math.pi)) for r, phi in sample] for sample in self.samples]
        return [
            [(min(math.hypot(x, y), 1.0), math.atan2(y, x) % (2 * math.pi)) for x, y in sample]
            for sample in self.samples
        ]


class DeepFPParams(StrictInput):
    """DeepFP's settings for `forest.solve` (SPEC §2.2); defaults finish in 5 minutes on 2 cores."""

    games: Integer = Field(default=40_000, ge=10, le=400_000, description="max_games: the game budget.")
    max_seconds: FiniteFloat = Field(
        default=240.0,
        gt=0,
        le=3000,
        description="Wall-clock budget for play (evaluation comes after; clamped to the job's time "
        "limit less a reserve for it); a solve stopped by it still returns the strategy so far.",
    )
    memory_fraction: FiniteFloat = Field(
        default=1.0, gt=0, le=1, description="η: the belief keeps the most recent η·games games."
    )
    oracle_batch: Integer = Field(
        default=3, ge=1, le=32, description="m_D: attacker actions per oracle call."
    )
    exact_fraction: FiniteFloat | None = Field(
        default=None,
        ge=0,
        le=1,
        description="Probability that each lumberjack plays the exact best response to the defender's "
        "belief instead of the attacker network's. Default: 1 with the exact guard oracle (fictitious "
        "play with best responses to the whole belief on both sides; the network is not trained), 0.25 "
        "with the sampled one. 0: the thesis's DeepFP, which can miss whole regions.",
    )
    guard_oracle: Literal["exact", "sampled"] = Field(
        default="exact",
        description="The defender's best response. 'exact': against the attacker's whole belief on a "
        "101×360 grid of positions, exact for one guard; for several guards greedy (each guard where it "
        "catches the most the others leave, then moved in turn while any gains), since no exact "
        "response is known. 'sampled': Algorithm 3 on oracle_batch attacker actions (the thesis's).",
    )
    reward_model: Literal["surrogate", "learned"] = Field(
        default="surrogate",
        description="What the attacker's best-response network trains against: 'surrogate', the game's "
        "reward with a soft ambush (differentiable, fast); 'learned', the thesis's game-model network.",
    )
    model_pretrain_steps: Integer = Field(
        default=2000,
        ge=0,
        le=100_000,
        description="'learned': game-model steps on random games before play starts.",
    )
    evaluate_every: Integer = Field(
        default=2000,
        ge=0,
        le=400_000,
        description="Games between exploitability estimates in progress events (0: only at the end).",
    )
    evaluation_samples: Integer = Field(
        default=2000, ge=100, le=20_000, description="Belief samples used by the progress estimates."
    )
    reweight_seconds: FiniteFloat = Field(
        default=30.0,
        ge=0,
        le=300,
        description="After play, seconds to choose the belief's weights again: the least exploitable mix "
        "over the placements played (an LP grown by the attacker's exact best responses), kept only "
        "if its ε_D is lower than the plain average's, within what play left of the job's time. 0: "
        "return the belief as played.",
    )


class DoubleOracleParams(StrictInput):
    """The double oracle's settings for `forest.solve` (m = 1): it stops at the first of the three."""

    tolerance: FiniteFloat = Field(
        default=0.01,
        gt=0,
        le=1,
        description="Stop once the certified duality gap ε_D + ε_A is at most this fraction of |value|.",
    )
    max_iterations: Integer = Field(
        default=1000, ge=1, le=MAX_DOUBLE_ORACLE_ITERATIONS, description="Restricted games solved at most."
    )
    max_seconds: FiniteFloat = Field(
        default=60.0,
        gt=0,
        le=600,
        description="Wall-clock budget (clamped to the job's time limit less a reserve for the evaluation); "
        "a solve stopped by it returns its best certified strategies so far.",
    )
    responses: Integer = Field(
        default=4,
        ge=1,
        le=16,
        description="Distinct best-response peaks per side tried each iteration (those that improve join).",
    )


POLICY_GRADIENT_ALGORITHMS = ("optgradfp", "optgrad", "stackgradfp", "stackgrad", "ca")
"""chapter 5's policy-gradient family: OptGradFP and its baselines (engine/solvers/optgradfp.py)"""
MAX_POLICY_GRADIENT_EPISODES = 5000
MAX_POLICY_GRADIENT_SAMPLES = 50
"""n_s at most Table 5.1's largest, so that every episode's samples (the FP variants' default memory)
stay within MAX_POLICY_GRADIENT_MEMORY"""
MAX_POLICY_GRADIENT_MEMORY = MAX_POLICY_GRADIENT_EPISODES * MAX_POLICY_GRADIENT_SAMPLES
"""games a replay memory may hold: 250,000, 128 MB of actions at m = n = 16"""


class PolicyGradientParams(StrictInput):
    """OptGradFP's and its baselines' settings for `forest.solve` (SPEC §2.1). Left out, each comes
    from the algorithm's column of the thesis's Table 5.1 (OptGrad: E = n_s = n_b = 50)."""

    episodes: Integer = Field(
        default=400, ge=1, le=MAX_POLICY_GRADIENT_EPISODES, description="ep_max (β = 9 / ep_max)."
    )
    samples: OptionalInteger = Field(
        default=None, ge=1, le=MAX_POLICY_GRADIENT_SAMPLES, description="n_s: actions per episode."
    )
    batch: OptionalInteger = Field(default=None, ge=1, le=5000, description="n_b: games per gradient step.")
    memory: OptionalInteger = Field(
        default=None,
        ge=1,
        le=MAX_POLICY_GRADIENT_MEMORY,
        description="E: the replay memory keeps this many last games (default: every episode's for the FP "
        "variants, n_s for the others).",
    )
    learning_rate: FiniteFloat | None = Field(
        default=None, gt=0, le=10, description="α (default: Table 5.1's for 'cnn', 0.3 for 'free')."
    )
    best_response_steps: OptionalInteger = Field(
        default=None,
        ge=1,
        le=200,
        description="CA, StackGrad, StackGradFP: soft steps that train a fresh policy into an emulated best "
        "response (default 10 for forests).",
    )
    policy: Literal["cnn", "free"] = Field(
        default="cnn",
        description="'cnn': the thesis's network from a 120×120 image of the forest to the logit-normal "
        "means and deviations; 'free': the means and deviations as free parameters (one forest).",
    )
    max_seconds: FiniteFloat = Field(
        default=600.0,
        gt=0,
        le=1800,
        description="Wall-clock budget for training (clamped to the job's time limit less a reserve for "
        "the evaluation); a solve stopped by it returns the policies so far.",
    )


Symmetries = Literal[1, 2, 4, 8]
POLICY_SYMMETRIES: Symmetries = 8
"""views of the forest a policy answers for by default (`ForestSolveInput.symmetries`): all eight, the
least exploitable of 1, 4 and 8 on the held-out and the test forests at m = 1 and 8, within the 20 ms
of model time (BENCHMARKS "Amortised policies")"""


def views_rules(field: str, default: int, batch_of: Callable[[int], dict[str, Any]]) -> list[dict[str, Any]]:
    """JSON Schema for "the batch is a multiple of `field`", a `Symmetries` (absent: `default`), one
    rule per view count: `batch_of(views)` is the schema that holds the batch to `multipleOf` views."""
    counts = get_args(Symmetries)
    rules: list[dict[str, Any]] = []
    for views in counts[1:]:  # 1 divides every batch
        if views == default:  # an absent field counts too
            others = {"required": [field], "properties": {field: {"enum": [v for v in counts if v != views]}}}
            rules.append({"if": others, "else": batch_of(views)})
        else:
            rules.append(when(field, views, batch_of(views)))
    return rules


MAX_REFINE_STEPS = 2000
"""per-forest descent steps after a policy's answer (~0.03 s each at m = 8 on one core in one view,
0.06-0.08 s in eight)"""


class PolicyRefineParams(StrictInput):
    """`algorithm: "policy"` only: per-forest exploitability descent from the policy's answer. The
    policy's network is copied and trained on this forest alone (the trainer `policy.train` calls
    `descent`), so the answer keeps the policy's shape of strategy and only gets less exploitable.
    `steps` 0 (the default): the policy answers at once, as trained."""

    steps: Integer = Field(
        default=0,
        ge=0,
        le=MAX_REFINE_STEPS,
        description="Descent steps on this forest (0: none; at m = 8 in eight views a step took "
        "0.06-0.08 s on one core, 50 steps 2.9-4.0 s).",
    )
    batch: Integer = Field(
        default=32,
        ge=2,
        le=256,
        description="Policy samples per step, split between the request's `symmetries` views: a "
        "multiple of them.",
    )
    learning_rate: FiniteFloat = Field(
        default=1e-3,
        gt=0,
        le=1,
        description="Adam's step size (1e-3: chosen on held-out forests at m = 8; descent's temperature and "
        "softness are the trainer's defaults).",
    )
    max_seconds: FiniteFloat = Field(
        default=300.0,
        gt=0,
        le=1800,
        description="Wall-clock budget for the steps (clamped to the job's time limit less a reserve for "
        "the evaluation); a refinement stopped by it answers with the policy so far.",
    )

    @model_validator(mode="after")
    def _settings_need_steps(self) -> PolicyRefineParams:
        if self.steps == 0 and self != type(self).model_construct():  # the defaults, unvalidated
            raise ValueError("refine settings need steps >= 1: with steps 0 the policy answers as trained")
        return self


class ForestSolveCommon(StrictInput):
    """What every `forest.solve` algorithm takes: the forest, m and n, and the game's constants."""

    forest: ForestId
    guards: Integer = Field(default=1, ge=1, le=MAX_DEEPFP_RESOURCES, description="m")
    lumberjacks: Integer = Field(default=1, ge=1, le=MAX_DEEPFP_RESOURCES, description="n")
    params: ForestParams = Field(default_factory=ForestParams)


OneResource = Annotated[Integer, Field(default=1, ge=1, le=1)]


class DeepFPSolve(ForestSolveCommon):
    """Deep Fictitious Play with the best-response oracle (chapter 6; any m, n <= 16): the default."""

    algorithm: Literal["deepfp"] = "deepfp"
    deepfp: DeepFPParams = Field(default_factory=DeepFPParams, description="DeepFP's settings.")


class DLPSolve(ForestSolveCommon):
    """The discretised LP baseline (SPEC §2.2): one guard against one lumberjack."""

    algorithm: Literal["dlp"]
    guards: OneResource = Field(default=1, description="m (the LP's one guard)")
    lumberjacks: OneResource = Field(default=1, description="n (the LP's one lumberjack)")

    @field_validator("guards", "lumberjacks", mode="before")
    @classmethod
    def _one_each(cls, count: Any) -> Any:
        if count != 1 and isinstance(count, int | float) and not isinstance(count, bool):
            raise ValueError("dlp accepts only guards = lumberjacks = 1")
        return count


class DoubleOracleSolve(ForestSolveCommon):
    """Exact best responses grown into a restricted LP until the certified duality gap is small (one
    guard, its exact defender best response; n <= 16)."""

    algorithm: Literal["double_oracle"]
    guards: OneResource = Field(default=1, description="m (the exact defender best response's one guard)")

    @field_validator("guards", mode="before")
    @classmethod
    def _one_guard(cls, count: Any) -> Any:
        if count != 1 and isinstance(count, int | float) and not isinstance(count, bool):
            raise ValueError("double_oracle accepts only guards = 1 (its exact defender best response)")
        return count

    double_oracle: DoubleOracleParams = Field(
        default_factory=DoubleOracleParams, description="The double oracle's settings."
    )


class PolicyGradientSolve(ForestSolveCommon):
    """'optgradfp': policy gradients with fictitious play (chapter 5, any m, n <= 16), and its baselines
    'optgrad' (no long memory), 'stackgradfp', 'stackgrad' and 'ca' (emulated best responses)."""

    algorithm: Literal["optgradfp", "optgrad", "stackgradfp", "stackgrad", "ca"]
    policy_gradient: PolicyGradientParams = Field(
        default_factory=PolicyGradientParams, description="OptGradFP's and its baselines' settings."
    )


class PolicySolve(ForestSolveCommon):
    """A trained defender policy (`model`, from `policy.train` or shipped) answers at once, without
    solving (or, with `refine`, after descent steps on this forest)."""

    model_config = ConfigDict(
        # _batch_splits_into_the_views, for the document (with steps 0 refine keeps its defaults,
        # whose batch every view count divides)
        json_schema_extra={
            "allOf": [
                *views_rules(
                    "symmetries",
                    POLICY_SYMMETRIES,
                    lambda views: {
                        "properties": {"refine": {"properties": {"batch": {"multipleOf": views}}}}
                    },
                )
            ]
        }
    )

    algorithm: Literal["policy"]
    model: str = Field(
        pattern=MODEL_NAME_PATTERN,
        description="A forest policy from GET /v1/models (kind 'forest_policy'), trained for these guards, "
        "lumberjacks and game constants.",
    )
    refine: PolicyRefineParams = Field(
        default_factory=PolicyRefineParams,
        description="Descent steps on this forest from the policy's answer.",
    )
    symmetries: Symmetries = Field(
        default=POLICY_SYMMETRIES,
        validate_default=True,  # the default's 8 views split refine.batch too
        description="The policy answers for this many of the square's symmetric views of the forest (1: as "
        "it lies; 2: and its half turn; 4: its quarter turns; 8: and their mirror images) in one batch, "
        "and its strategy is their equal mixture, turned back. The mixture's ε_D is at most the views' "
        "mean, and lower where the net's answers differ between views (BENCHMARKS). With `refine` the "
        "net is refined on the same views' mixture (`refine.batch` split between them, so a multiple of "
        "this) and answers with it.",
    )

    @field_validator("symmetries")
    @classmethod
    def _batch_splits_into_the_views(cls, symmetries: int, info: ValidationInfo) -> int:
        refine = info.data.get("refine")
        if refine is not None and refine.steps and refine.batch % symmetries:
            raise ValueError(
                f"refine.batch ({refine.batch}) must be a multiple of symmetries ({symmetries}): "
                "refinement splits its batch between the views; change refine.batch or symmetries"
            )
        return symmetries


ForestSolveVariant = DeepFPSolve | DLPSolve | DoubleOracleSolve | PolicyGradientSolve | PolicySolve


class ForestSolveInput(ByAlgorithm[Annotated[ForestSolveVariant, Field(discriminator="algorithm")]]):
    """`forest.solve`'s input: one algorithm's settings beside the forest, m, n and the constants
    (`algorithm` left out: 'deepfp')."""

    @classmethod
    def default_algorithm(cls, data: dict[str, Any]) -> str:
        return "deepfp"


class ForestEvaluateInput(StrictInput):
    forest: ForestId
    lumberjacks: Integer = Field(default=1, ge=1, le=MAX_RESOURCES, description="n")
    defender: PolarStrategy
    method: Literal["exact", "evolutionary", "both"] = Field(
        default="exact",
        description="exact: grid + refinement (separability); evolutionary: the thesis's search.",
    )
    attacker: PolarStrategy | None = Field(
        default=None,
        description="The attacker's strategy, n lumberjacks per sample: adds ε_A, the duality gap and "
        "the value's bounds (certified for one guard; the greedy oracle's estimate for more).",
    )
    params: ForestParams = Field(default_factory=ForestParams)

    @field_validator("attacker")
    @classmethod
    def _attacker_has_n_lumberjacks(
        cls, attacker: PolarStrategy | None, info: ValidationInfo
    ) -> PolarStrategy | None:
        lumberjacks = info.data.get("lumberjacks")
        if attacker is not None and lumberjacks is not None and len(attacker.samples[0]) != lumberjacks:
            raise ValueError(f"each attacker sample needs lumberjacks = {lumberjacks} stops")
        return attacker


class StrategyOut(BaseModel):
    samples: list[list[list[float]]]
    coordinates: Literal["polar"] = "polar"
    density: list[list[list[float]]] = Field(
        default_factory=list,
        description="Per resource, a 40×40 histogram of its positions over [-1, 1]² (row 0 at y = +1).",
    )


class MixSupport(BaseModel):
    guards: list[list[float]] = Field(description="Guard positions [rho, phi] with positive probability.")
    guard_probabilities: list[float]
    stops: list[list[float]] = Field(description="Lumberjack stops [rho, phi] with positive probability.")
    stop_probabilities: list[float]
    duality_gap: float = Field(description="The certified ε_D + ε_A of these mixes (n lumberjacks).")
    value_bounds: list[float] = Field(description="[lower, upper] on the game's value from these mixes.")


class ForestSolveOutput(BaseModel):
    algorithm: str
    guards: int
    lumberjacks: int
    defender: StrategyOut
    attacker: StrategyOut
    exploitability: float = Field(description="ε_D: the attacker's best-response reward (exact evaluator).")
    best_response: list[list[float]] = Field(description="The attacker's best response: n × [rho, phi].")
    value: float = Field(description="E[r_D] under the returned mixed strategies (from their samples).")
    attacker_exploitability: float | None = Field(
        default=None,
        description="ε_A: the defender's best-response reward against the returned attacker samples "
        "(m = 1: the exact search over guard positions; m > 1: the greedy oracle's, a lower bound).",
    )
    duality_gap: float | None = Field(
        default=None,
        description="ε_D + ε_A of the returned samples (>= 0): how far the pair is from an equilibrium.",
    )
    gap_certified: bool | None = Field(
        default=None,
        description="Whether ε_A is an exact best response (m = 1), so the gap and `value_bounds` are a "
        "certificate; for m > 1 the greedy oracle's ε_A can fall short and the gap is not one.",
    )
    value_bounds: list[float] | None = Field(
        default=None,
        description="m = 1: [-ε_D, ε_A], bounds on the game's value (the defender's) from the two best "
        "responses.",
    )
    defender_best_response: list[list[float]] | None = Field(
        default=None, description="The defender's best response found for ε_A: m × [rho, phi]."
    )
    lp_value: float | None = None
    bin_probabilities: list[list[float]] | None = Field(
        default=None, description="DLP: the defender's probability per [angular bin][radial bin]."
    )
    wall_time_s: float
    params: dict[str, Any]
    games: int | None = Field(default=None, description="DeepFP: games played.")
    belief_exploitability: float | None = Field(
        default=None,
        description="DeepFP: ε_D of the defender's belief as played (its plain average), before "
        "reweighting; `exploitability` is the answer's, never higher.",
    )
    stop_reason: str | None = Field(
        default=None, description="Iterative solvers: 'converged', 'iterations' or 'time'."
    )
    game_model_error: float | None = Field(
        default=None, description="DeepFP 'learned': the game model's recent mean squared error per reward."
    )
    convergence: list[dict[str, float]] = Field(
        default_factory=list,
        description="DeepFP: per evaluation, games, seconds, exploitability and expected rewards; the "
        "double oracle, the policy-gradient solvers and a refined policy: their metrics at log-spaced "
        "iterations.",
    )
    timings: dict[str, float] = Field(
        default_factory=dict, description="DeepFP: seconds per part (oracle, networks, evaluation, ...)."
    )
    iterations: int | None = Field(
        default=None,
        description="double_oracle: restricted games solved; optgradfp and baselines: episodes; policy: "
        "refinement steps (`refine`).",
    )
    opponent_best_response_utility: float | None = Field(
        default=None,
        description="OBU (dissertation §5.6.5.2): the best of k = 25 random attacker actions by its mean "
        "reward against 25 samples of the defender's strategy; a weak lower bound on `exploitability`, "
        "reported as the thesis's chapter 5 does.",
    )
    model_time_ms: float | None = Field(
        default=None,
        description="policy: milliseconds of the policy network's forward pass and sampling (after the "
        "refinement, which it does not count).",
    )
    unrefined_exploitability: float | None = Field(
        default=None,
        description="policy with `refine`: ε_D of the policy's own answer before refinement (the same exact "
        "evaluator and samples).",
    )
    refined_exploitability: float | None = Field(
        default=None,
        description="policy with `refine`: ε_D of the refined net's strategy, the answer when "
        "`refinement_kept` (the same exact evaluator and samples).",
    )
    refinement_kept: bool | None = Field(
        default=None,
        description="policy with `refine`: whether the answer is the refined strategy. False when refinement "
        "did not lower ε_D below `unrefined_exploitability`; the answer is then the policy's own.",
    )
    support: MixSupport | None = Field(
        default=None,
        description="double_oracle: the certified mixes as points with probabilities (the samples "
        "repeat them), per lumberjack (every lumberjack draws from the attacker's), and their gap.",
    )


class ForestEvaluateOutput(BaseModel):
    exploitability: float
    best_response: list[list[float]]
    per_lumberjack: float
    method: str
    evolutionary_exploitability: float | None = None
    value: float | None = Field(default=None, description="With an attacker: E[r_D] under both strategies.")
    attacker_exploitability: float | None = Field(
        default=None, description="With an attacker: ε_A (see forest.solve's output)."
    )
    duality_gap: float | None = Field(default=None, description="With an attacker: ε_D + ε_A.")
    gap_certified: bool | None = None
    value_bounds: list[float] | None = None
    defender_best_response: list[list[float]] | None = None
    wall_time_s: float
