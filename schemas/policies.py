"""`policy.train`: amortised defender policies for the forest game, trained over many forests
(dissertation §5.6.5.5; engine/forest/amortised.py), answered by `forest.solve` with
`algorithm: "policy"`."""

from __future__ import annotations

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

from schemas.forests import MAX_DEEPFP_RESOURCES, ForestId, ForestParams, Symmetries, views_rules
from schemas.games import Integer, StrictInput, when, when_given
from schemas.trajectories import MODEL_NAME_PATTERN

ForestKind = Literal["clusters", "polygons", "ring", "strips"]
FOREST_KINDS: tuple[ForestKind, ...] = ("clusters", "polygons", "ring", "strips")
"""media.generated's families"""
MAX_TRAINING_FORESTS = 500
MAX_UPLOADED_FORESTS = 100
MAX_POLICY_MEMORY_GAMES = 500_000
"""forests × memory: the thesis's E for many states; at m = n = 16, 256 MB of stored actions"""
MAX_DESCENT_GUARD_SAMPLES = 8192
"""'descent': forests per episode × batch × m, the guards each step scores against its 2,304 stops
(at the cap, ~19M distances and their gradients, ~0.5 GB)"""
MAX_TRAINING_SECONDS = 2400
MAX_VALIDATION_FORESTS = 20
GENERATED_TEST_SEEDS = 4
"""the fixed test forests G1–G10 are seeds 1–4 of the kinds (media.generated.GENERATED)"""


def _held_out_cap() -> list[dict[str, Any]]:
    """JSON Schema for `_held_out`'s cap on validation + len(validation_uploaded): one rule per
    `validation` count (absent: its default)."""

    def at_most(count: int) -> dict[str, Any]:
        return {"properties": {"validation_uploaded": {"maxItems": MAX_VALIDATION_FORESTS - count}}}

    default = PolicyForests.model_fields["validation"].default
    rules = [{"if": {"required": ["validation"]}, "else": at_most(default)}]
    rules += [when("validation", count, at_most(count)) for count in range(1, MAX_VALIDATION_FORESTS + 1)]
    return rules


class PolicyForests(StrictInput):
    """The forests a policy trains on: generated ones, drawn from forest families like the presets,
    and/or uploaded ones."""

    model_config = ConfigDict(
        json_schema_extra=lambda schema: schema.setdefault("allOf", []).extend(_held_out_cap())
    )

    generated: Integer = Field(
        default=200, ge=0, le=MAX_TRAINING_FORESTS, description="Generated training forests."
    )
    kinds: list[ForestKind] = Field(
        default_factory=lambda: list(FOREST_KINDS),
        min_length=1,
        max_length=len(FOREST_KINDS),
        description="Families the generated forests cycle through.",
        json_schema_extra={"uniqueItems": True},
    )
    seed: Integer = Field(
        default=1000,
        ge=GENERATED_TEST_SEEDS + 1,
        le=2**31 - 1 - 2 * MAX_TRAINING_FORESTS,
        description="Generated forest i is `kinds[i % len(kinds)]` drawn with seed `seed + i`; the held-out "
        f"validation forests follow. Above {GENERATED_TEST_SEEDS}, so the test forests G1–G10 stay unseen.",
    )
    uploaded: list[ForestId] = Field(
        default_factory=list,
        max_length=MAX_UPLOADED_FORESTS,
        description="Your uploaded forests to train on too.",
    )
    validation: Integer = Field(
        default=10,
        ge=0,
        le=MAX_VALIDATION_FORESTS,
        description="Held-out generated forests on which the trained policy is scored (exact ε_D) beside the "
        "best ring strategy.",
    )
    validation_uploaded: list[ForestId] = Field(
        default_factory=list,
        max_length=MAX_VALIDATION_FORESTS,
        description="Your uploaded forests to score the trained policy on as well, never trained on: "
        "held-out forests like your own, where the generated ones are the generator's families. With "
        f"`validation`, at most {MAX_VALIDATION_FORESTS} held-out forests.",
        json_schema_extra={"uniqueItems": True},
    )

    @field_validator("kinds")
    @classmethod
    def _distinct(cls, kinds: list[str]) -> list[str]:
        if len(set(kinds)) != len(kinds):
            raise ValueError("kinds must be distinct")
        return kinds

    @field_validator("validation_uploaded")
    @classmethod
    def _held_out(cls, forests: list[str], info: ValidationInfo) -> list[str]:
        if len(set(forests)) != len(forests):
            raise ValueError("validation_uploaded must be distinct")
        trained_on = sorted(set(info.data.get("uploaded", ())) & set(forests))
        if trained_on:
            raise ValueError(f"{trained_on[0]} is in uploaded too: a forest trained on is not held out")
        generated = info.data.get("validation", 0)
        if generated + len(forests) > MAX_VALIDATION_FORESTS:
            raise ValueError(
                f"validation ({generated}) + validation_uploaded ({len(forests)}) held-out forests: at most "
                f"{MAX_VALIDATION_FORESTS} (each costs the policy's and 20 ring strategies' exact scores)"
            )
        return forests


TRAINER_SETTINGS: dict[str, tuple[str, ...]] = {
    "symmetries": ("descent",),
    "samples": ("exact", "optgradfp"),
    "memory": ("exact", "optgradfp"),
    "response_samples": ("exact",),
    "temperature": ("descent",),
    "softness": ("descent",),
}
"""`training` settings only some trainers read; given to another trainer they are a 422, not ignored"""


PolicyTrainer = Literal["descent", "exact", "optgradfp"]
TRAINERS: tuple[str, ...] = get_args(PolicyTrainer)
DEFAULT_TRAINER: PolicyTrainer = "descent"


def _trainer_rules() -> list[dict[str, Any]]:
    """JSON Schema for `_settings_for_their_trainers` and `_views_share_the_batch`: a setting keeps
    its default unless the trainer (absent: descent) reads it; the views split the batch."""

    def trainer_in(trainers: list[str]) -> dict[str, Any]:
        return {"required": ["trainer"], "properties": {"trainer": {"enum": trainers}}}

    def keeps(setting: str, value: object) -> dict[str, Any]:
        return {"properties": {setting: {"const": value}}}

    rules = views_rules("symmetries", 1, lambda views: {"properties": {"batch": {"multipleOf": views}}})
    for setting, owners in TRAINER_SETTINGS.items():
        default = PolicyTrainingParams.model_fields[setting].default
        if DEFAULT_TRAINER in owners:  # so an absent trainer reads it
            rules.append(
                {"if": trainer_in([t for t in TRAINERS if t not in owners]), "then": keeps(setting, default)}
            )
        else:
            rules.append({"if": trainer_in(list(owners)), "else": keeps(setting, default)})
    return rules


class PolicyTrainingParams(StrictInput):
    model_config = ConfigDict(
        json_schema_extra=lambda schema: schema.setdefault("allOf", []).extend(_trainer_rules())
    )

    trainer: PolicyTrainer = Field(
        default=DEFAULT_TRAINER,
        description="'descent': exploitability descent, pathwise gradients of a soft maximum over attacker "
        "stops of the policy's exact-form exploitability (soft capture); 'exact': fictitious play against "
        "the exact attacker best response (DeepFP's oracle) per forest; 'optgradfp': the thesis's, an "
        "attacker CNN trained alongside.",
    )
    episodes: Integer = Field(default=2000, ge=1, le=50_000, description="ep_max (β = 9 / ep_max).")
    forests_per_episode: Integer = Field(default=8, ge=1, le=32, description="Training forests per episode.")
    samples: Integer = Field(
        default=25, ge=1, le=50, description="n_s: actions stored per forest per episode."
    )
    batch: Integer = Field(
        default=64,
        ge=2,
        le=500,
        description="n_b: stored games per forest per step (2 at least: the baseline); 'descent': policy "
        "samples per forest per step.",
    )
    memory: Integer = Field(default=200, ge=1, le=5000, description="E per forest: opponent actions kept.")
    learning_rate: FiniteFloat | None = Field(
        default=None,
        gt=0,
        le=1,
        description="α; null: the trainer's own (descent 2e-4, exact and optgradfp 5e-4).",
    )
    response_samples: Integer = Field(
        default=100, ge=10, le=1000, description="'exact': policy samples each exact best response answers."
    )
    initial_deviation: FiniteFloat = Field(
        default=1.0,
        ge=0,
        le=5,
        description="The deviation heads' starting raw value (deviations start at about it + 0.1 in logit "
        "space; 1.7 is close to uniform over radius and angle).",
    )
    temperature: FiniteFloat = Field(
        default=0.02,
        ge=0.001,
        le=1,
        description="'descent': the soft maximum's temperature over stops, in units of the densest stop's "
        "trees.",
    )
    softness: FiniteFloat = Field(
        default=0.15, ge=0.01, le=2, description="'descent': the soft capture's width, in units of R_g."
    )
    pool: Integer = Field(
        default=3,
        ge=1,
        le=9,
        description="The CNN's average pooling before its dense layer: 1 is the thesis's net (24 MB at "
        "m = 8), 3 has 9× fewer weights.",
    )
    symmetries: Symmetries = Field(
        default=1,
        description="'descent': train the equal mixture of the net's answers for this many symmetric views "
        "of each forest, the strategy forest.solve answers with (its `symmetries`, 8 by default); `batch` "
        "is split between the views and must be a multiple of this. 1: the net's answer for the forest as "
        "drawn.",
    )
    max_seconds: FiniteFloat = Field(
        default=1800.0,
        gt=0,
        le=MAX_TRAINING_SECONDS,
        description="Wall-clock budget for training; a run stopped by it registers the policy so far (the "
        "job's limit, 3500 s, leaves the rest for preparing the forests and scoring the held-out ones; "
        "a deployment's lower limit clamps it).",
    )

    def changed(self, setting: str) -> bool:
        """Whether `setting` differs from its default (a default spelt out is no change)."""
        return bool(getattr(self, setting) != type(self).model_fields[setting].default)

    @model_validator(mode="after")
    def _settings_for_their_trainers(self) -> PolicyTrainingParams:
        for setting, trainers in TRAINER_SETTINGS.items():
            if self.trainer not in trainers and self.changed(setting):
                owners = " and ".join(f"'{trainer}'" for trainer in trainers)
                raise ValueError(
                    f"{setting} is for the {owners} trainer{'s' if len(trainers) > 1 else ''} only, "
                    f"not {self.trainer!r}, which does not read it"
                )
        return self

    @model_validator(mode="after")
    def _views_share_the_batch(self) -> PolicyTrainingParams:
        if self.batch % self.symmetries:
            raise ValueError(
                f"batch ({self.batch}) must be a multiple of symmetries ({self.symmetries}): the views "
                "share each forest's samples"
            )
        return self


FRESH_NET_SETTINGS = ("initial_deviation",)
"""`training` settings that shape a fresh net only: with `init_model` they are a 422, not ignored
(its `pool` the API checks at submit against the start's net, which it must match)"""


def _fresh_net_rules() -> list[dict[str, Any]]:
    """JSON Schema for `_fresh_net_settings`: with `init_model` given, they keep their defaults."""
    defaults = PolicyTrainingParams.model_fields
    kept = {setting: {"const": defaults[setting].default} for setting in FRESH_NET_SETTINGS}
    return [when_given("init_model", "string", {"properties": {"training": {"properties": kept}}}, {})]


class PolicyTrainInput(StrictInput):
    model_config = ConfigDict(
        json_schema_extra=lambda schema: schema.setdefault("allOf", []).extend(_fresh_net_rules())
    )

    name: Annotated[str, Field(pattern=MODEL_NAME_PATTERN)] | None = Field(
        default=None, description="Register the policy under this name (default: derived from the job id)."
    )
    guards: Integer = Field(default=1, ge=1, le=MAX_DEEPFP_RESOURCES, description="m")
    lumberjacks: Integer = Field(default=1, ge=1, le=MAX_DEEPFP_RESOURCES, description="n")
    params: ForestParams = Field(
        default_factory=ForestParams, description="The game's constants (the policy answers for these only)."
    )
    forests: PolicyForests = Field(default_factory=PolicyForests)
    training: PolicyTrainingParams = Field(default_factory=PolicyTrainingParams)
    init_model: Annotated[str, Field(pattern=MODEL_NAME_PATTERN)] | None = Field(
        default=None,
        description="Start from this forest policy's weights instead of a fresh net (fine-tuning, e.g. a "
        "shipped policy on your own forests). It must be for the same guards, lumberjacks and game "
        "constants. Its net brings its pooling and deviations: training.pool, if given, must be its pool, "
        "and training.initial_deviation must keep its default.",
    )

    @field_validator("init_model")
    @classmethod
    def _fresh_net_settings(cls, init_model: str | None, info: ValidationInfo) -> str | None:
        training = info.data.get("training")
        if init_model is None or training is None:
            return init_model
        for setting in FRESH_NET_SETTINGS:
            if training.changed(setting):
                raise ValueError(
                    f"training.{setting} shapes a fresh net; init_model {init_model!r} starts from its own "
                    "weights, so leave it out"
                )
        return init_model

    @model_validator(mode="after")
    def _bounded(self) -> PolicyTrainInput:
        total = self.forests.generated + len(self.forests.uploaded)
        if total < 1:
            raise ValueError("forests: at least one training forest (generated or uploaded)")
        if total * self.training.memory > MAX_POLICY_MEMORY_GAMES:
            raise ValueError(
                f"training.memory × training forests is {total * self.training.memory:,}; at most "
                f"{MAX_POLICY_MEMORY_GAMES:,} stored games"
            )
        training = self.training
        guard_samples = min(training.forests_per_episode, total) * training.batch * self.guards
        if training.trainer == "descent" and guard_samples > MAX_DESCENT_GUARD_SAMPLES:
            raise ValueError(
                f"training.forests_per_episode × training.batch × guards is {guard_samples:,}; the "
                f"'descent' trainer scores at most {MAX_DESCENT_GUARD_SAMPLES:,} guards per step"
            )
        return self


class PolicyValidation(BaseModel):
    forest: str = Field(description="The held-out forest: 'kind:seed' (generated) or 'uploaded:ID'.")
    exploitability: float = Field(
        description="ε_D of the trained policy's answer as forest.solve gives it by default (its "
        "`symmetries`: eight views mixed), on the exact evaluator."
    )
    ring_exploitability: float = Field(description="ε_D of the best of 20 ring strategies.")


class PolicyTrainOutput(BaseModel):
    model: str
    guards: int
    lumberjacks: int
    trainer: str
    episodes: int
    stop_reason: str
    train_seconds: float
    forests: int = Field(description="Training forests.")
    parameters: int
    validation: list[PolicyValidation]
    validation_exploitability: float | None = Field(
        default=None, description="Mean ε_D of the policy over the held-out forests."
    )
    ring_exploitability: float | None = Field(
        default=None, description="Mean ε_D of the best ring strategy over the same forests."
    )
    convergence: list[dict[str, float]] = Field(
        default_factory=list, description="Training metrics at log-spaced episodes."
    )
