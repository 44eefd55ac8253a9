"""The coverage games' job types (SPEC §3, chapter 7): `coverage.solve` and `coverage.evaluate`,
their inputs and outputs; the forest they play on is `schemas.coverage_forest`.

Over 400 lines on purpose: one job family's wire shapes, whose cross-field rules (mode, algorithm,
budget) read together, as the other families' modules under `schemas/` are.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    FiniteFloat,
    model_validator,
)

from schemas.coverage_forest import (
    GEOGRAPHIC,
    HEIGHT,
    LATITUDE,
    LONGITUDE,
    UNIT,
    CoverageForestField,
    CoverageForestInput,
    coordinate_problem,
    invalid,
)
from schemas.games import ByAlgorithm, Integer, OptionalInteger, StrictInput, when

MAX_DRONES = 16
MAX_LUMBERJACKS = 16
"""as engine.coverage.rewards (the schemas cannot import it; a test checks they agree)"""
DEFAULT_BINS = 200
MIN_BINS, MAX_BINS = 20, 400
"""bins per side of the discretisation: every reward batch grows with its square"""
MAX_SAMPLES = 10_000
MAX_SAMPLE_POSITIONS = 20_000
"""samples × resources of a strategy to evaluate"""
SURVEILLANCE_ALGORITHMS = ("gen", "ga-diff", "agen-diff", "ga-nn", "ga-gnn", "agen-nn", "agen-gnn")
GENETIC_ALGORITHMS = ("gen", "agen-diff", "agen-nn", "agen-gnn")
"""their `population` is Algorithm 4's K, a multiple of 3"""
ADVERSARIAL_ALGORITHMS = ("deepfp",)

# --- game constants and budgets -------------------------------------------------------------------


class CoverageGameParams(StrictInput):
    """SPEC §3's constants (names as engine.coverage.rewards.CoverageParams)."""

    view_angle: FiniteFloat = Field(
        default=math.pi / 6, gt=0, le=1.4, description="θ (radians): a drone at height h sees radius h·tan θ."
    )
    optimal_height: FiniteFloat = Field(default=0.2, gt=0, le=1, description="h_opt, where P_H = 1.")
    quality_sharpness: FiniteFloat = Field(
        default=4.0, gt=0, le=50, description="K in P_H(h) = exp(K(h_opt - h))·(h/h_opt)^(K·h_opt)."
    )
    chop_radius: FiniteFloat = Field(default=0.1, ge=0.01, le=0.5, description="R_L, a lumberjack's disc.")
    capture_rate: FiniteFloat = Field(default=3.0, ge=0, le=100, description="K_a in P_C.")
    chop_value: FiniteFloat = Field(
        default=0.1, gt=0, le=1000, description="κ: a lumberjack scores κ × the trees in its disc."
    )
    intrinsic_weight: FiniteFloat = Field(
        default=0.001, ge=0, le=1, description="μ: the defender learns on r_D + μ·r_D,1p (never reported)."
    )
    overlap_normaliser: FiniteFloat | None = Field(
        default=None, gt=0, le=10, description="The α normaliser of P_C (null: π R_L², the chop disc's area)."
    )
    boundary_points: Integer = Field(
        default=256, ge=16, le=4096, description="Points per circle of the coverage gradient's boundary term."
    )


class CoverageBudget(StrictInput):
    """How long a solve may run. Unset counts are the service's defaults for the algorithm
    (engine/coverage/search.py SERVICE_OVERRIDES, CoverageDeepFPConfig.service)."""

    iterations: OptionalInteger = Field(
        default=None,
        ge=1,
        le=100_000,
        description="gen / agen: generations; ga: ascent steps; deepfp: fictitious-play iterations "
        "(default: the service's budget for the algorithm).",
    )
    max_seconds: FiniteFloat = Field(
        default=240.0,
        gt=0,
        le=3600,
        description="Wall-clock budget of the search (clamped to the job type's time limit, less time "
        "for the evaluation); a solve stopped by it returns its strategy so far.",
    )
    gradient_steps: OptionalInteger = Field(
        default=None, ge=0, le=1000, description="agen: ascent steps per member per generation."
    )
    inner_steps: OptionalInteger = Field(
        default=None, ge=0, le=1000, description="deepfp: Adam steps per best response per iteration."
    )


class CoverageSolveCommon(StrictInput):
    """What every `coverage.solve` algorithm takes: the forest, m drones, the game's constants, the
    budget, the discretisation and the seed."""

    forest: CoverageForestField
    drones: Integer = Field(default=1, ge=1, le=MAX_DRONES, description="m")
    params: CoverageGameParams = Field(default_factory=CoverageGameParams)
    budget: CoverageBudget = Field(default_factory=CoverageBudget)
    bins: Integer = Field(
        default=DEFAULT_BINS, ge=MIN_BINS, le=MAX_BINS, description="Bins per side of the discretisation."
    )
    seed: Integer = Field(default=0, ge=0, le=2**31 - 1)


class GeneticSurveillance(CoverageSolveCommon):
    """Areal surveillance (one player: m drones maximise the trees they see) by Algorithm 4's genetic
    search: 'gen' alone, or 'agen-diff' (the default), 'agen-nn', 'agen-gnn' with gradient steps from
    the framework or a learned nn / gnn reward model."""

    mode: Literal["surveillance"] = "surveillance"
    algorithm: Literal["agen-diff", "gen", "agen-nn", "agen-gnn"] = "agen-diff"
    population: OptionalInteger = Field(
        default=None, ge=1, le=48, multiple_of=3, description="K: the population (a multiple of 3; 6)."
    )


class GradientSurveillance(CoverageSolveCommon):
    """Areal surveillance by gradient ascent from random restarts: 'ga-diff' (the framework's
    gradients), 'ga-nn', 'ga-gnn' (a learned reward model's)."""

    mode: Literal["surveillance"] = "surveillance"
    algorithm: Literal["ga-diff", "ga-nn", "ga-gnn"]
    population: OptionalInteger = Field(default=None, ge=1, le=48, description="The restarts (default 6).")


class AdversarialDeepFP(CoverageSolveCommon):
    """Adversarial coverage: m drones against n lumberjacks (zero-sum), by DeepFP (§7.2.6)."""

    mode: Literal["adversarial"]
    algorithm: Literal["deepfp"] = "deepfp"
    lumberjacks: Integer = Field(default=1, ge=1, le=MAX_LUMBERJACKS, description="n")
    best_response: Literal["pop", "brnet"] = Field(
        default="pop",
        description="'pop' (K deterministic best responses per player) or 'brnet' (DeepFP's best-response "
        "network).",
    )
    population: OptionalInteger = Field(
        default=None, ge=1, le=48, description="K: pop's best responses per player (4); unused by brnet."
    )
    reward_model: Literal["diff", "nn"] = Field(
        default="diff",
        description="What best responses climb: 'diff' (the framework) or 'nn' (a learned reward model).",
    )
    method: Literal["grid", "gradient", "both"] = Field(
        default="grid",
        description="How the final ε_D is found: 'grid' (dense grid + refinement), 'gradient' (the "
        "thesis's 30 gradient-ascent restarts) or 'both' (the larger).",
    )
    samples: Integer = Field(
        default=1000,
        ge=1,
        le=MAX_SAMPLES,
        description="Samples of each mixed strategy returned (the beliefs, evenly thinned or each entry "
        "repeated equally).",
    )

    @model_validator(mode="after")
    def _pop_population(self) -> AdversarialDeepFP:
        if self.best_response == "pop" and self.population is None:
            self.population = 4
        return self


CoverageSolveVariant = GeneticSurveillance | GradientSurveillance | AdversarialDeepFP


class CoverageSolveInput(ByAlgorithm[Annotated[CoverageSolveVariant, Field(discriminator="algorithm")]]):
    """`coverage.solve`'s input: one algorithm's settings beside the forest, the drones and the budget
    (`algorithm` left out: 'agen-diff' for surveillance, 'deepfp' for `mode: "adversarial"`)."""

    @classmethod
    def default_algorithm(cls, data: dict[str, Any]) -> str:
        return "deepfp" if data.get("mode") == "adversarial" else "agen-diff"

    @classmethod
    def prepare(cls, data: dict[str, Any]) -> dict[str, Any]:
        """The mode, and an algorithm of the mode: said as such, before a model is chosen."""
        mode, algorithm = data.get("mode", "surveillance"), data.get("algorithm")
        if mode not in ("surveillance", "adversarial"):
            raise invalid(("mode",), "mode is 'surveillance' or 'adversarial'", mode)
        if mode == "adversarial" and algorithm is not None and algorithm not in ADVERSARIAL_ALGORITHMS:
            raise invalid(
                ("algorithm",), f"adversarial algorithms: {', '.join(ADVERSARIAL_ALGORITHMS)}", algorithm
            )
        if mode == "surveillance" and algorithm in ADVERSARIAL_ALGORITHMS:
            names = ", ".join(SURVEILLANCE_ALGORITHMS)
            message = f"surveillance algorithms: {names} (deepfp is mode 'adversarial')"
            raise invalid(("algorithm",), message, algorithm)
        return data


# --- evaluation -------------------------------------------------------------------------------------

Drone = Annotated[
    list[FiniteFloat],
    Field(
        min_length=3,
        max_length=3,
        json_schema_extra={"prefixItems": [LONGITUDE, LATITUDE, HEIGHT]},
        description="[x, y, h], h in [0, 1]; [lon, lat, h] for 'lonlat'",
    ),
]
Lumberjack = Annotated[
    list[FiniteFloat],
    Field(
        min_length=2,
        max_length=2,
        json_schema_extra={"prefixItems": [LONGITUDE, LATITUDE]},
        description="[x, y], or [lon, lat] for 'lonlat'",
    ),
]
Coordinates = Literal["cartesian", "lonlat"]
LONLAT: dict[str, Any] = {"required": ["coordinates"], "properties": {"coordinates": {"const": "lonlat"}}}


def _samples_rules() -> dict[str, Any]:
    """JSON Schema: cartesian samples (the default) have x, y in [-1, 1]."""
    unit = {"prefixItems": [UNIT, UNIT]}
    return {
        "allOf": [{"if": LONLAT, "then": {}, "else": {"properties": {"samples": {"items": {"items": unit}}}}}]
    }


def _check_samples(samples: list[list[list[float]]], coordinates: str, what: str) -> None:
    """Rectangular, within the caps, and in range (heights in [0, 1], cartesian x, y in [-1, 1])."""
    width = len(samples[0])
    if width * len(samples) > MAX_SAMPLE_POSITIONS:
        raise invalid(
            ("samples",),
            f"samples × {what}s is {width * len(samples)}; at most {MAX_SAMPLE_POSITIONS:,}",
            len(samples),
        )
    for index, sample in enumerate(samples):
        if len(sample) != width:
            raise invalid(
                ("samples", index),
                f"sample {index} has {len(sample)} {what}s but sample 0 has {width}",
                len(sample),
            )
        for resource, position in enumerate(sample):
            if len(position) == 3 and not 0 <= position[2] <= 1:
                raise invalid(
                    ("samples", index, resource, 2),
                    f"sample {index}, {what} {resource}: height {position[2]:g} is outside [0, 1]",
                    position[2],
                )
            problem = coordinate_problem(position[0], position[1], coordinates == "lonlat")
            if problem is not None:
                axis, message = problem
                raise invalid(
                    ("samples", index, resource, axis),
                    f"sample {index}, {what} {resource}: {message}",
                    position,
                )


class CoverageDroneSamples(StrictInput):
    """A defender mixed strategy as samples: samples[k][i] = [x, y, h] of drone i."""

    model_config = ConfigDict(json_schema_extra=_samples_rules())

    samples: list[Annotated[list[Drone], Field(min_length=1, max_length=MAX_DRONES)]] = Field(
        min_length=1,
        max_length=MAX_SAMPLES,
        description=f"Equally likely placements, each 1 to {MAX_DRONES} drones (the same number in every "
        f"sample); samples × drones <= {MAX_SAMPLE_POSITIONS:,}.",
    )
    coordinates: Coordinates = Field(
        default="cartesian", description="'cartesian' ([-1, 1]²) or 'lonlat' (a geographic forest's degrees)."
    )

    @model_validator(mode="after")
    def _in_range(self) -> CoverageDroneSamples:
        _check_samples(self.samples, self.coordinates, "drone")
        return self


class CoverageLumberjackSamples(StrictInput):
    """An attacker mixed strategy as samples: samples[k][j] = [x, y] of lumberjack j."""

    model_config = ConfigDict(json_schema_extra=_samples_rules())

    samples: list[Annotated[list[Lumberjack], Field(min_length=1, max_length=MAX_LUMBERJACKS)]] = Field(
        min_length=1,
        max_length=MAX_SAMPLES,
        description=f"Equally likely actions, each 1 to {MAX_LUMBERJACKS} lumberjacks (the same number in "
        f"every sample); samples × lumberjacks <= {MAX_SAMPLE_POSITIONS:,}.",
    )
    coordinates: Coordinates = "cartesian"

    @model_validator(mode="after")
    def _in_range(self) -> CoverageLumberjackSamples:
        _check_samples(self.samples, self.coordinates, "lumberjack")
        return self


LONLAT_SAMPLES: dict[str, Any] = {
    "anyOf": [
        {"required": ["defender"], "properties": {"defender": LONLAT}},
        {"required": ["attacker"], "properties": {"attacker": {"type": "object", **LONLAT}}},
    ]
}


class CoverageEvaluateInput(StrictInput):
    model_config = ConfigDict(
        # _consistent, for the document: adversarial-only fields; lon/lat samples need a geographic forest.
        json_schema_extra={
            "allOf": [
                when(
                    "mode",
                    "adversarial",
                    {},
                    {
                        "properties": {
                            name: {"type": "null"} for name in ("attacker", "lumberjacks", "method")
                        }
                    },
                ),
                {"if": LONLAT_SAMPLES, "then": {"properties": {"forest": {"type": "object", **GEOGRAPHIC}}}},
            ]
        }
    )

    forest: CoverageForestField
    mode: Literal["surveillance", "adversarial"] = "surveillance"
    defender: CoverageDroneSamples
    attacker: CoverageLumberjackSamples | None = Field(
        default=None,
        description="adversarial: the attacker's strategy (without it, rewards are against the best "
        "response).",
    )
    lumberjacks: OptionalInteger = Field(
        default=None,
        ge=1,
        le=MAX_LUMBERJACKS,
        description="adversarial: n (default: the attacker samples' width, else 1).",
    )
    method: Literal["grid", "gradient", "both"] | None = Field(
        default=None, description="adversarial: how ε_D is found (default 'grid')."
    )
    params: CoverageGameParams = Field(default_factory=CoverageGameParams)
    bins: Integer = Field(default=DEFAULT_BINS, ge=MIN_BINS, le=MAX_BINS)
    seed: Integer = Field(default=0, ge=0, le=2**31 - 1)

    @model_validator(mode="after")
    def _consistent(self) -> CoverageEvaluateInput:
        if self.mode == "surveillance":
            for name in ("attacker", "lumberjacks", "method"):
                if getattr(self, name) is not None:
                    raise invalid((name,), f"{name} is for mode 'adversarial' only", None)
        else:
            width = len(self.attacker.samples[0]) if self.attacker is not None else None
            if width is not None and self.lumberjacks is not None and self.lumberjacks != width:
                raise invalid(
                    ("lumberjacks",),
                    f"lumberjacks is {self.lumberjacks} but the attacker samples hold {width} lumberjacks",
                    self.lumberjacks,
                )
            self.lumberjacks = self.lumberjacks or width or 1
            self.method = self.method or "grid"
        lonlat = [
            (name, strategy)
            for name, strategy in (("defender", self.defender), ("attacker", self.attacker))
            if strategy is not None and strategy.coordinates == "lonlat"
        ]
        if lonlat:
            projection = self.forest.projection() if isinstance(self.forest, CoverageForestInput) else None
            if projection is None:
                raise invalid(
                    (lonlat[0][0], "coordinates"), "lon/lat samples need a geographic forest object", "lonlat"
                )
            for name, strategy in lonlat:
                for index, sample in enumerate(strategy.samples):
                    for resource, position in enumerate(sample):
                        x, y = projection.forward(position[0], position[1])
                        if not (-1 <= x <= 1 and -1 <= y <= 1):
                            raise invalid(
                                (name, "samples", index, resource),
                                f"sample {index}, position {resource} lies outside the forest's square once "
                                "projected",
                                position,
                            )
        return self


# --- outputs ---------------------------------------------------------------------------------------


class CoverageStrategy(BaseModel):
    samples: list[list[list[float]]] = Field(
        description="samples[k][i]: drone [x, y, h] or lumberjack [x, y], in [-1, 1]²."
    )
    coordinates: Literal["cartesian"] = "cartesian"
    samples_lonlat: list[list[list[float]]] | None = Field(
        default=None, description="Geographic forests: the same samples as [lon, lat(, h)]."
    )


class CoverageProjection(BaseModel):
    """How a geographic forest was projected: x = (lon - lon0)·cos(lat0)·scale, y = (lat - lat0)·scale."""

    lon0: float
    lat0: float
    scale: float = Field(description="Square units per degree of latitude.")
    metres_per_unit: float = Field(description="Metres per square unit (heights h too are in these units).")


class CoverageSolveOutput(BaseModel):
    mode: Literal["surveillance", "adversarial"]
    algorithm: str
    drones: int
    lumberjacks: int | None = None
    defender: CoverageStrategy = Field(description="Surveillance: one sample, the placement found.")
    attacker: CoverageStrategy | None = None
    reward: float | None = Field(
        default=None, description="Surveillance: r_D,1p, the trees the placement sees (expected)."
    )
    coverage_fraction: float | None = Field(default=None, description="Surveillance: reward / trees_total.")
    exploitability: float | None = Field(
        default=None,
        description="Adversarial: ε_D, the attacker's best-response reward to the defender samples.",
    )
    best_response: list[list[float]] | None = Field(
        default=None, description="Adversarial: the attacker's best response, n × [x, y]."
    )
    best_response_lonlat: list[list[float]] | None = None
    rewards: list[float] | None = Field(
        default=None, description="Adversarial: [E r_D, E r_A] under the returned strategies (no μ term)."
    )
    value: float | None = Field(default=None, description="Adversarial: E[r_D], as rewards[0].")
    exploitability_method: str | None = None
    trees_total: float = Field(description="The trees inside the forest (after clipping to the boundary).")
    iterations: int
    stop_reason: str = Field(description="'iterations', 'time' (the max_seconds budget) or 'converged'.")
    wall_time_s: float
    solve_seconds: float = Field(description="Seconds of the search alone.")
    max_seconds: float = Field(description="The search's wall-clock budget after clamping.")
    convergence: list[dict[str, float]] = Field(default_factory=list)
    timings: dict[str, float] = Field(default_factory=dict)
    params: dict[str, Any]
    bins: int
    projection: CoverageProjection | None = None


class CoverageEvaluateOutput(BaseModel):
    mode: Literal["surveillance", "adversarial"]
    reward: float | None = Field(default=None, description="Surveillance: mean r_D,1p over the samples.")
    sample_rewards: list[float] | None = Field(
        default=None, description="Surveillance: r_D,1p of each sample."
    )
    rewards: list[float] | None = Field(
        default=None,
        description="Adversarial: [r_D, r_A] against the attacker samples (or the best response).",
    )
    rewards_against: Literal["attacker", "best_response"] | None = None
    exploitability: float | None = Field(default=None, description="Adversarial: ε_D.")
    best_response: list[list[float]] | None = None
    best_response_lonlat: list[list[float]] | None = None
    method: str | None = None
    samples_used: int = Field(description="Defender samples the expectations were taken over.")
    trees_total: float
    wall_time_s: float
    projection: CoverageProjection | None = None
