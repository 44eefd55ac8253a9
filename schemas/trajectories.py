"""Trajectory prediction on the wire: scenes, `POST /v1/predictions`, models, and the
`trajectory.train` / `trajectory.evaluate` job types.

Over 400 lines on purpose: one family's wire shapes (scenes, predictions, models and both job
types), whose caps on pair tensors read together.
"""

from __future__ import annotations

import itertools
import json
import math
from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    FiniteFloat,
    Strict,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from schemas.games import Integer, OptionalInteger, StrictInput, when, when_given

MAX_AGENTS = 1000
"""agents in one scene"""
MAX_SCENES = 1000
"""scenes in one batched prediction"""
MAX_SCENE_POSITIONS = 200_000
"""agents × observed steps over a whole request"""
MAX_PAIR_STEPS = 10_000_000
"""Σ over scenes of agents² × (observed + horizon): FQA's cost (~1 µs each on one CPU core)"""
MAX_DECISION_PAIR_STEPS = 100_000
"""with `decisions`: Σ over scenes of agents² × (observed - 1 + horizon), each K (≤ 9) decisions
returned as JSON numbers (~7 MB of JSON at the cap)"""
MAX_OBSERVED = 200
MAX_HORIZON = 100
MODEL_NAME_PATTERN = r"^[a-z0-9][a-z0-9._-]{0,63}$"
DATASET_NAMES = ("eth_ucy", "fqa_ethucy", "fqa_ngsim", "nba", "charges", "collisions", "trajnet_dev")
Point = Annotated[tuple[float, float], Strict(False)]
"""[x, y]: a JSON array, also where the model is strict (strict tuples take tuple objects only)"""


class SceneAgent(BaseModel):
    # Strict, as the whole request: JSON's own types only ("1" is no number), as the document says.
    model_config = ConfigDict(extra="forbid", strict=True)

    id: str = Field(min_length=1, max_length=100, description="The agent's id, echoed in the answer.")
    positions: list[Point | None] = Field(
        min_length=1,
        max_length=MAX_OBSERVED,
        description="Observed [x, y] per step, oldest first; null where the agent was not seen "
        "(at least 2 steps observed).",
        # Checked with the scene's other rules in Scene.problems; stated here for the document.
        json_schema_extra={"contains": {"type": "array"}, "minContains": 2},
    )


class Scene(BaseModel):
    """One scene: every agent observed over the same steps (null marks an absent step)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    agents: list[SceneAgent] = Field(min_length=1, max_length=MAX_AGENTS)

    def problems(self, pointer: str, finite: bool = False) -> list[tuple[str, str]]:
        """(JSON pointer, message) for everything a model cannot take: ragged steps, non-finite
        values, agents seen fewer than twice, duplicate ids. `finite`: the caller has checked in bulk
        that every observed value is finite (the API, on the array it sends the predictor), so they
        are not scanned one by one here (that scan was most of this check's time)."""
        found: list[tuple[str, str]] = []
        lengths = {len(agent.positions) for agent in self.agents}
        if len(lengths) > 1:
            found.append(
                (
                    f"{pointer}/agents",
                    f"every agent needs the same number of steps (null where unseen); got {sorted(lengths)}",
                )
            )
        seen_ids: set[str] = set()
        for index, agent in enumerate(self.agents):  # pointers are written only for a problem
            if agent.id in seen_ids:
                found.append((f"{pointer}/agents/{index}/id", f"duplicate agent id {agent.id!r}"))
            seen_ids.add(agent.id)
            positions = agent.positions
            if not (finite or _all_finite(positions)):
                found.append(
                    (
                        f"{pointer}/agents/{index}/positions",
                        "positions must be finite numbers (use null for unseen)",
                    )
                )
            elif len(positions) - positions.count(None) < 2:
                found.append(
                    (f"{pointer}/agents/{index}/positions", "an agent needs at least 2 observed positions")
                )
        return found


def _all_finite(positions: list[Point | None]) -> bool:
    return all(math.isfinite(x) and math.isfinite(y) for x, y in (p for p in positions if p is not None))


class PredictionRequest(BaseModel):
    """`POST /v1/predictions`: one `scene`, or many `scenes` predicted in one batch."""

    model_config = ConfigDict(
        extra="forbid",
        strict=True,
        protected_namespaces=(),
        # Exactly one of the two, as _one_of checks; null counts as absent (if/then/else, as in
        # ForestCreate).
        json_schema_extra=when_given(
            "scene",
            "object",
            {"properties": {"scenes": {"type": "null"}}},
            {"required": ["scenes"], "properties": {"scenes": {"type": "array"}}},
        ),
    )

    model: str = Field(
        pattern=MODEL_NAME_PATTERN, description="A model name from `GET /v1/models`, or 'cvm'."
    )
    scene: Scene | None = None
    scenes: list[Scene] | None = Field(default=None, min_length=1, max_length=MAX_SCENES)
    horizon: Integer = Field(default=12, ge=1, le=MAX_HORIZON, description="Future steps to predict.")
    decisions: bool = Field(
        default=False,
        description="Also return FQA's fuzzy decisions for every ordered pair of agents at every "
        "rollout step (which agents each prediction attended to, and how): FQA models only, "
        f"at most {MAX_DECISION_PAIR_STEPS:,} agent-pair steps per request.",
    )

    @model_validator(mode="after")
    def _one_of(self) -> PredictionRequest:
        if (self.scene is None) == (self.scenes is None):
            raise ValueError("send exactly one of 'scene' and 'scenes'")
        return self

    def all_scenes(self) -> list[Scene]:
        return [self.scene] if self.scene is not None else list(self.scenes or [])

    def problems(self, finite: bool = False) -> list[tuple[str, str]]:
        """Every scene's problems (`Scene.problems`, `finite` as there), then the request's size limits."""
        if self.scene is not None:
            found = self.scene.problems("/scene", finite)
        else:
            found = [
                p for i, scene in enumerate(self.scenes or []) for p in scene.problems(f"/scenes/{i}", finite)
            ]
        positions = sum(len(a.agents) * len(a.agents[0].positions) for a in self.all_scenes())
        pair_steps = sum(
            len(a.agents) ** 2 * (len(a.agents[0].positions) + self.horizon) for a in self.all_scenes()
        )
        if pair_steps > MAX_PAIR_STEPS:
            found.append(
                (
                    "",
                    f"{pair_steps:,} agent-pair steps (agents² × (observed + horizon), summed over scenes) "
                    f"in one request; the limit is {MAX_PAIR_STEPS:,}: send fewer or smaller scenes, "
                    "or a shorter horizon",
                )
            )
        if positions > MAX_SCENE_POSITIONS:
            found.append(
                ("", f"{positions:,} agent-steps in one request; the limit is {MAX_SCENE_POSITIONS:,}")
            )
        if self.decisions:
            decided = sum(
                len(a.agents) ** 2 * (len(a.agents[0].positions) - 1 + self.horizon)
                for a in self.all_scenes()
            )
            if decided > MAX_DECISION_PAIR_STEPS:
                found.append(
                    (
                        "/decisions",
                        f"{decided:,} agent-pair steps of decisions (agents² × (observed - 1 + horizon)); "
                        f"the limit is {MAX_DECISION_PAIR_STEPS:,}: send fewer agents or a shorter horizon",
                    )
                )
        return found


MAX_COMPARED_MODELS = 6
"""models in one comparison picture (media/render.py has a colour for each)"""


class PredictionComparisonRequest(BaseModel):
    """`POST /v1/predictions/compare`: one scene predicted by several models, drawn as one picture."""

    model_config = ConfigDict(extra="forbid", strict=True, protected_namespaces=())

    models: list[Annotated[str, Field(pattern=MODEL_NAME_PATTERN)]] = Field(
        min_length=1,
        max_length=MAX_COMPARED_MODELS,
        description="Model names from `GET /v1/models` (or 'cvm'), each drawn in its own colour.",
        json_schema_extra={"uniqueItems": True},
    )
    scene: Scene
    horizon: Integer = Field(default=12, ge=1, le=MAX_HORIZON, description="Future steps to predict.")
    truth: dict[str, Annotated[list[Point | None], Field(max_length=MAX_HORIZON)]] | None = Field(
        default=None,
        max_length=MAX_AGENTS,
        description="The ground truth to draw beside the predictions: agent id -> its next positions "
        "(up to `horizon` of them; null where unseen).",
    )

    def problems(self) -> list[tuple[str, str]]:
        """The scene's and the size limits' problems (as a prediction's), repeated models, and truth
        for agents the scene lacks or longer than the horizon."""
        found = PredictionRequest(model=self.models[0], scene=self.scene, horizon=self.horizon).problems()
        if len(set(self.models)) != len(self.models):
            found.append(("/models", "each model once"))
        ids = {agent.id for agent in self.scene.agents}
        for agent, path in (self.truth or {}).items():
            pointer = "/truth/" + agent.replace("~", "~0").replace("/", "~1")
            if agent not in ids:
                found.append((pointer, "no agent of the scene has this id"))
            elif len(path) > self.horizon:
                found.append((pointer, f"{len(path)} positions; at most the horizon, {self.horizon}"))
            elif not _all_finite(path):
                found.append((pointer, "positions must be finite numbers (use null for unseen)"))
        return found


class PredictedAgent(BaseModel):
    id: str
    predicted: list[Point] = Field(description="`horizon` future [x, y] positions.")


class PairDecisions(BaseModel):
    sender: str = Field(description="The agent whose message the decisions weigh.")
    receiver: str = Field(description="The agent whose prediction reads it.")
    decisions: list[list[float] | None] = Field(
        description="Per rollout step t (observed - 1 + horizon of them; step t makes the prediction "
        "of step t + 1), FQA's K decisions D_sr in [0, 1] (8, or 9 with human knowledge), as they "
        "chose between each decision's yes and no responses; null where the message did not count "
        "(an agent absent, or beyond the model's edge_distance). Only pairs with a counted step."
    )


class PredictedScene(BaseModel):
    agents: list[PredictedAgent]
    decisions: list[PairDecisions] | None = Field(default=None, description="With `decisions`.")


class PredictionResponse(BaseModel):
    model_config = ConfigDict(protected_namespaces=())

    model: str
    horizon: int
    agents: list[PredictedAgent] | None = Field(
        default=None, description="The scene's agents (single scene)."
    )
    scenes: list[PredictedScene] | None = Field(default=None, description="Per scene (batched request).")
    decisions: list[PairDecisions] | None = Field(
        default=None, description="With `decisions`: the single scene's (batched: in each scene)."
    )
    unit: str = Field(default="", description="Units of the positions (those of the model's training data).")
    elapsed_ms: float = Field(description="Model time, excluding HTTP and queueing.")


class ModelInfo(BaseModel):
    """A trained model, shipped with the service or registered by a job: a trajectory predictor
    (`trajectory.train`) or a forest defender policy (`policy.train`)."""

    model_config = ConfigDict(protected_namespaces=())

    name: str
    kind: str = Field(
        description="A trajectory model kind ('fqa', 'vlstm', 'slstm', 'nri', 'gn', 'gsage', 'gat', 'cvm') "
        "or 'forest_policy' (forest.solve)."
    )
    source: Literal["shipped", "trained"]
    dataset: str
    fold: str | None = None
    unit: str = ""
    scale: float = 1.0
    observed_steps: int | None = Field(
        default=None, description="Trajectory models: observed steps per window."
    )
    guards: int | None = Field(default=None, description="Forest policies: m, the guards it places.")
    lumberjacks: int | None = Field(default=None, description="Forest policies: n, the lumberjacks it faces.")
    game: dict[str, float] | None = Field(
        default=None, description="Forest policies: the game constants it was trained for."
    )
    owner: str | None = Field(
        default=None, exclude=True, description="The owner id of the key that trained it (never served)."
    )
    max_step: float | None = Field(
        default=None,
        description="The longest step between consecutive frames in the training data (its units): "
        "the speed range the model has seen.",
    )
    parameters: int
    config: dict[str, Any] = Field(default_factory=dict)
    metrics: dict[str, dict[str, float]] = Field(default_factory=dict, description="split -> metric -> value")
    epochs: int | None = None
    train_seconds: float | None = None
    job_id: str | None = None
    created_at: datetime
    description: str = ""


class ModelList(BaseModel):
    data: list[ModelInfo]


ModelKind = Literal["fqa", "vlstm", "slstm", "nri", "gn", "gsage", "gat", "cvm"]


class FQAOptions(StrictInput):
    """FQA config fields a user may set (engine.trajectories.models.FQAConfig), with sane bounds."""

    hidden: Integer = Field(default=32, ge=4, le=256)
    decisions: Integer = Field(default=8, ge=1, le=32)
    key_dim: Integer = Field(default=4, ge=1, le=32)
    response_dim: Integer = Field(default=6, ge=1, le=32)
    response_hidden: Integer = Field(default=41, ge=4, le=256)
    attention: Integer = Field(default=32, ge=4, le=256)
    human_knowledge: bool = False
    edge_distance: float | None = Field(default=None, gt=0)
    interactions: bool = True
    use_decisions: bool = True
    inert: bool = False
    center: bool = False
    frame: Literal["scene", "agent", "heading"] = Field(
        default="scene",
        description="'agent': each agent reads its own position as its displacement since its last "
        "observed step (where it stands in a wide scene cannot drive its prediction); "
        "'heading': the same, turned so that the agent's heading over the observed steps is the x "
        "axis (equivariant to any rotation of the scene, keeping a forward direction); "
        "'scene': its position in the scene, as the thesis.",
    )
    rotations: Integer = Field(
        default=1,
        ge=1,
        le=12,
        description="Predict as the mean over this many rotations of the scene, each turned back "
        "(frame averaging): no preferred direction; that many rollouts per prediction.",
    )
    zero_init: bool = Field(
        default=False,
        description="Start the Δv head at zero: the untrained model is constant velocity, and "
        "training learns the residual over it.",
    )
    still_distance: float | None = Field(
        default=None,
        gt=0,
        description="An agent that moved less than this over the observed steps (model units, as "
        "edge_distance: the data divided by the dataset's scale) has no heading: its learned Δv is "
        "zero, so a standing agent stays put.",
    )


class VLSTMOptions(StrictInput):
    embedding: Integer = Field(default=32, ge=4, le=256)
    hidden: Integer = Field(default=64, ge=4, le=512)
    center: bool = False
    inertia: bool = Field(
        default=False,
        description="False: the thesis's baseline (predicts the offset from [p, mask]); "
        "true: predicts Δv on top of constant velocity, as FQA does.",
    )


class CVMOptions(StrictInput):
    center: bool = False


EdgeDistance = Field(
    default=None,
    gt=0,
    description="The dce variant: only edges between agents closer than this (model units: the data "
    "divided by the dataset's scale; 0.5 in the thesis).",
)
OffsetOrInertia = Field(
    default=False,
    description="False: predicts the offset to the next position (the thesis's baseline); "
    "true: Δv on top of constant velocity, as FQA does.",
)


class SLSTMOptions(StrictInput):
    """Social LSTM (engine.trajectories.models.SLSTMConfig)."""

    embedding: Integer = Field(default=20, ge=4, le=256)
    hidden: Integer = Field(default=40, ge=4, le=256)
    grid: Integer = Field(default=4, ge=1, le=8, description="Cells per side of the social grid.")
    neighbourhood: float = Field(default=0.5, gt=0, description="The grid's side, in model units.")
    center: bool = False
    inertia: bool = OffsetOrInertia


class NRIOptions(StrictInput):
    """Neural Relational Inference (engine.trajectories.models.NRIConfig)."""

    hidden: Integer = Field(default=32, ge=4, le=128)
    edge_types: Integer = Field(default=3, ge=1, le=8)
    encoder_steps: Integer = Field(default=8, ge=1, le=30, description="Observed steps the encoder reads.")
    temperature: float = Field(default=0.5, gt=0, le=10)
    variance: float = Field(default=5e-5, gt=0, le=1)
    center: bool = False


class GNOptions(StrictInput):
    """Graph Networks (engine.trajectories.models.GNConfig)."""

    embedding: Integer = Field(default=10, ge=2, le=128)
    node_state: Integer = Field(default=45, ge=2, le=128)
    edge_state: Integer = Field(default=8, ge=2, le=32)
    global_state: Integer = Field(default=8, ge=2, le=64)
    latent: Integer = Field(default=32, ge=4, le=128)
    edge_distance: float | None = EdgeDistance
    center: bool = False
    inertia: bool = OffsetOrInertia


class GSAGEOptions(StrictInput):
    """GraphSAGE in FQA's predictor (engine.trajectories.models.PooledConfig)."""

    hidden: Integer = Field(default=32, ge=4, le=256)
    attention: Integer = Field(default=32, ge=4, le=128)
    edge_distance: float | None = EdgeDistance
    center: bool = False


class GATOptions(GSAGEOptions):
    """GAT in FQA's predictor (engine.trajectories.models.GATConfig)."""

    heads: Integer = Field(default=8, ge=1, le=16)


MODEL_OPTIONS: dict[str, type[StrictInput]] = {
    "fqa": FQAOptions,
    "vlstm": VLSTMOptions,
    "slstm": SLSTMOptions,
    "nri": NRIOptions,
    "gn": GNOptions,
    "gsage": GSAGEOptions,
    "gat": GATOptions,
    "cvm": CVMOptions,
}

PAIR_BUDGET = 8192
"""engine/trajectories/batch.py's PAIR_BUDGET (the schemas cannot import it; a test checks they
agree): training runs a batch in chunks of at most this many agent pairs, or one larger scene alone"""
MAX_TRAINING_PAIR_BYTES = 2 * 1024**3
"""FQA training's pair tensors of one chunk, as `fqa_pair_bytes` estimates them (a worker's peak,
beside some 0.3 GB of process): the default options need 0.72 GB on the named datasets and 1.0 GB
on custom data of MAX_WINDOW_AGENTS agents; decisions = key_dim = 32 alone would need 7.3 GB"""


def fqa_pair_floats(options: FQAOptions) -> float:
    """Floats autograd keeps per agent pair per step in FQA training: fitted to measured peaks (one
    60-agent scene a step, each option raised alone from the defaults; 730 at the defaults, close
    to the 650 that 100 and 200 agents measured, and above the 12,000 measured at every option's
    largest), so an upper estimate."""
    decisions = options.decisions + (1 if options.human_knowledge else 0)
    return (
        options.hidden
        + 6 * options.decisions * options.key_dim
        + 4 * options.response_hidden
        + 5.5 * decisions * options.response_dim
        + 2.5 * options.attention
    )


def fqa_pair_bytes(options: FQAOptions, custom: bool) -> float:
    """Training's pair tensors in one chunk: the pairs of PAIR_BUDGET, or of one window of custom
    data's MAX_WINDOW_AGENTS (the named datasets' windows hold at most 65 agents, 4,225 pairs), over
    the longest window's steps (custom data's are 20 or 21 frames, nba's 30)."""
    pairs = max(PAIR_BUDGET, MAX_WINDOW_AGENTS**2) if custom else PAIR_BUDGET
    steps = 21 if custom else 30
    return pairs * steps * fqa_pair_floats(options) * 4


DatasetName = Literal["eth_ucy", "fqa_ethucy", "fqa_ngsim", "nba", "charges", "collisions"]
"""the datasets a model may be trained on"""
EvaluationDatasetName = Literal[DatasetName, "trajnet_dev"]
"""and those it may be scored on: trajnet_dev (wide-area Stanford Drone scenes) only stands for
users' unseen scenes, so it cannot be trained on"""
FoldName = Literal["eth", "hotel", "univ", "zara1", "zara2"]
SplitName = Literal["train", "val", "test"]


SpeedFactor = Annotated[float, Field(gt=0, le=10)]


def _test_split_only() -> list[SplitName]:
    return ["test"]


class TrainingParams(StrictInput):
    """SPEC §4's training defaults; `max_seconds` bounds the wall time (the best model so far is kept)."""

    learning_rate: float = Field(default=1e-3, gt=0, le=1)
    lr_decay: float = Field(default=0.8, gt=0, le=1)
    lr_decay_every: Integer = Field(default=5, ge=1)
    batch_size: Integer = Field(default=32, ge=1, le=1024)
    min_epochs: Integer = Field(default=50, ge=0, le=1000)
    max_epochs: Integer = Field(default=100, ge=1, le=1000)
    patience: Integer = Field(default=10, ge=1, le=1000)
    burn_in: bool = True
    epoch_fraction: float = Field(
        default=1.0, gt=0, le=1, description="Random fraction of the training scenes visited per epoch."
    )
    rotate: bool | None = Field(
        default=None,
        description="Random rotation augmentation; default: on for centred models and frame 'agent'.",
    )
    flip: bool = Field(default=False, description="Mirror half of the training scenes (augmentation).")
    speed_scale: tuple[SpeedFactor, SpeedFactor] | None = Field(
        default=None,
        description="Scale each training scene's coordinates (its speeds and distances) by a factor "
        "drawn uniformly from [low, high] (augmentation).",
    )
    loss_steps: Literal["all", "future"] = Field(
        default="all",
        description="'all': every next-step prediction is in the loss (SPEC); 'future': only the "
        "predicted steps after the observed ones (what ADE/FDE score), and the best epoch is "
        "chosen on them.",
    )
    loss: Literal["mse", "displacement"] = Field(
        default="mse",
        description="'mse': masked squared error (SPEC); 'displacement': mean Euclidean error (what "
        "ADE averages), with the best epoch chosen on validation ADE.",
    )
    max_seconds: float = Field(
        default=3000,
        gt=0,
        le=3300,
        description="Wall-clock budget (checked every batch; clamped to the job's time limit, 3500 s, "
        "less a reserve for the final scores).",
    )

    @model_validator(mode="after")
    def _ordered_range(self) -> TrainingParams:
        if self.speed_scale is not None and self.speed_scale[0] > self.speed_scale[1]:
            raise ValueError("speed_scale must be [low, high] with low <= high")
        return self


# Custom data is windowed on dense grids and trained on pair tensors, so its sizes are capped here
# (a 422 at submit, naming data.rows) and not found out by a worker's OOM. The shipped datasets'
# largest file, NGSIM us-101_1, has 64,443 rows, 5,357 frames, 5,615 agents (a 30M-cell grid) and
# at most 15 agents in a frame; ETH-UCY's students001 has 75 in a frame.
MAX_TRAJECTORY_ROWS = 200_000
"""rows of custom data (3× us-101_1's; a 20 MB body could hold 2 million short ones)"""
MAX_TRAJECTORY_AGENTS = 20_000
"""distinct agent ids in custom data"""
MAX_TRAJECTORY_FRAMES = 20_000
"""distinct frame ids in custom data (windowing loops over them: one window each)"""
MAX_TRAJECTORY_GRID = 40_000_000
"""agents × frames: windowing (engine/trajectories/data.py `_grid`) holds the rows as dense [agents,
frames] float64 positions and a mask, 17 bytes a cell: 680 MB at this cap"""
MAX_WINDOW_AGENTS = 128
"""agents in one frame, so in any window (both protocols keep only agents present at one of its
frames): training's pair tensors grow with its square (measured: a one-scene step of FQA with the
default options takes 0.55 GB at 100 agents, 2 GB at 200; about 0.85 GB at 128)"""


def _data_rows(rows: str | list[tuple[float, float, float, float]]) -> list[tuple[float, float]]:
    """(frame, agent) of each row, checked as the engine will read them (engine/trajectories/data.py
    `parse_rows`): text lines of 4 numbers, or JSON rows in the text, all finite; a ValueError
    names the first bad one, or says there are more than MAX_TRAJECTORY_ROWS."""
    if isinstance(rows, list):  # JSON rows of the body: the schema checked them
        if len(rows) > MAX_TRAJECTORY_ROWS:
            raise ValueError(f"{len(rows):,} rows; custom data takes at most {MAX_TRAJECTORY_ROWS:,}")
        return [(frame, agent) for frame, agent, _, _ in rows]
    is_json = rows.lstrip().startswith("[")
    if is_json:
        try:
            parsed = json.loads(rows)
        except (ValueError, RecursionError) as error:  # not JSON, or nested past the parser's depth
            raise ValueError(f"JSON rows are not valid JSON: {error}") from error
    else:
        parsed = [parts for parts in map(str.split, rows.splitlines()) if parts]
    if len(parsed) > MAX_TRAJECTORY_ROWS:
        raise ValueError(f"{len(parsed):,} rows; custom data takes at most {MAX_TRAJECTORY_ROWS:,}")
    try:  # in bulk; row by row only to name a bad one
        values = [(float(f), float(a), float(x), float(y)) for f, a, x, y in parsed]
        good = all(type(row) is list for row in parsed) and all(
            map(math.isfinite, itertools.chain.from_iterable(values))
        )
    except (TypeError, ValueError, OverflowError):  # not 4 values, "x", an integer past float's range
        good = False
    if good:
        return [(frame, agent) for frame, agent, _, _ in values]
    if is_json:
        index = next(index for index, row in enumerate(parsed) if _finite_numbers(row) is None)
        raise ValueError(f"row {index} is not 4 finite numbers [frame, agent, x, y]")
    number = next(
        number
        for number, line in enumerate(rows.splitlines(), start=1)
        if line.split() and _finite_numbers(line.split()) is None
    )
    raise ValueError(f"line {number} is not 4 finite numbers 'frame agent x y'")


def _finite_numbers(values: Any) -> list[float] | None:
    """A row of 4 numbers (or number strings) as floats; None unless it is, all finite."""
    if type(values) is not list or len(values) != 4:
        return None
    try:
        numbers = [float(value) for value in values]
    except (TypeError, ValueError, OverflowError):
        return None
    return numbers if all(map(math.isfinite, numbers)) else None


def check_trajectory_rows(rows: str | list[tuple[float, float, float, float]]) -> None:
    """Every cap on custom rows (a ValueError naming the one exceeded): rows, distinct agents and
    frames, their grid, agents in one frame."""
    frames: dict[float, set[float]] = {}  # frame -> its agents (a row repeated is one cell)
    for frame, agent in _data_rows(rows):
        present = frames.get(frame)
        if present is None:
            frames[frame] = present = set()
        present.add(agent)
    agents = set().union(*frames.values())
    crowds = {frame: len(present) for frame, present in frames.items()}
    if len(agents) > MAX_TRAJECTORY_AGENTS:
        raise ValueError(
            f"{len(agents):,} distinct agents; custom data takes at most {MAX_TRAJECTORY_AGENTS:,}"
        )
    if len(crowds) > MAX_TRAJECTORY_FRAMES:
        raise ValueError(
            f"{len(crowds):,} distinct frames; custom data takes at most {MAX_TRAJECTORY_FRAMES:,}"
        )
    if len(agents) * len(crowds) > MAX_TRAJECTORY_GRID:
        raise ValueError(
            f"{len(agents):,} agents × {len(crowds):,} frames is a grid of {len(agents) * len(crowds):,} "
            f"cells; at most {MAX_TRAJECTORY_GRID:,} (split the file by time)"
        )
    if crowds:
        frame = max(crowds, key=crowds.__getitem__)
        if (crowd := crowds[frame]) > MAX_WINDOW_AGENTS:
            raise ValueError(
                f"frame {frame:g} has {crowd:,} agents; a window takes at most {MAX_WINDOW_AGENTS}"
            )


class TrajectoryData(StrictInput):
    """A user's own trajectories: `frame agent x y` rows (text, whitespace separated, or JSON rows)."""

    rows: str | list[tuple[FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat]] = Field(
        description=f"'frame agent x y' lines, or [[frame, agent, x, y], ...]: at most "
        f"{MAX_TRAJECTORY_ROWS:,} rows, {MAX_TRAJECTORY_AGENTS:,} distinct agents, "
        f"{MAX_TRAJECTORY_FRAMES:,} distinct frames, {MAX_TRAJECTORY_GRID:,} agents × frames and "
        f"{MAX_WINDOW_AGENTS} agents in one frame.",
    )
    protocol: Literal["social_gan", "fqa"] = Field(
        default="social_gan",
        description="Windowing: 20 frames, every agent present (social_gan), or the thesis's masks (fqa).",
    )
    scale: float = Field(
        default=1.0, gt=0, description="Divide positions by this before the model sees them."
    )

    @field_validator("rows")
    @classmethod
    def _bounded(
        cls, rows: str | list[tuple[float, float, float, float]]
    ) -> str | list[tuple[float, float, float, float]]:
        check_trajectory_rows(rows)
        return rows


def _training_rules(schema: dict[str, Any]) -> None:
    """What TrajectoryTrainInput._consistent checks, for the document: the options of the model's
    kind (fqa by default), 'data' exactly with dataset 'custom', 'fold' only with 'eth_ucy'."""
    options = {
        kind: {"properties": {"model_options": model.model_json_schema()}}
        for kind, model in MODEL_OPTIONS.items()
    }
    schema["allOf"] = [
        {"if": {"properties": {"model": {"const": "fqa"}}}, "then": options["fqa"]},  # absent = fqa
        *(when("model", kind, options[kind]) for kind in MODEL_OPTIONS if kind != "fqa"),
        when(
            "dataset",
            "custom",
            {"required": ["data"], "properties": {"data": {"type": "object"}}},
            {"properties": {"data": {"type": "null"}}},
        ),
        {
            "if": {"required": ["fold"], "properties": {"fold": {"type": "string"}}},
            "then": {"required": ["dataset"], "properties": {"dataset": {"const": "eth_ucy"}}},
        },
    ]
    schema["properties"]["name"]["not"] = {"enum": ["cvm"]}


class TrajectoryTrainInput(StrictInput):
    """`trajectory.train`: fit a model on a named dataset (or your rows) and register the best checkpoint."""

    model_config = ConfigDict(extra="forbid", protected_namespaces=(), json_schema_extra=_training_rules)

    name: Annotated[str, Field(pattern=MODEL_NAME_PATTERN)] | None = Field(
        default=None, description="Register the model under this name (default: '<model>-<dataset>-<job>')."
    )
    dataset: DatasetName | Literal["custom"] = "fqa_ethucy"
    fold: FoldName | None = Field(default=None, description="ETH-UCY benchmark fold (eth_ucy only).")
    data: TrajectoryData | None = Field(default=None, description="Your rows, with dataset 'custom'.")
    model: ModelKind = "fqa"
    init_model: Annotated[str, Field(pattern=MODEL_NAME_PATTERN)] | None = Field(
        default=None,
        description="Start from this registered model's weights and config (fine-tuning); same kind.",
    )
    model_options: dict[str, Any] = Field(
        default_factory=dict,
        description="Model config fields, e.g. {'human_knowledge': true} or {'edge_distance': 0.5}.",
    )
    training: TrainingParams = Field(default_factory=TrainingParams)
    seed: Integer = Field(default=0, ge=0, le=2**31 - 1)
    synthetic_scenes: OptionalInteger = Field(
        default=None,
        ge=20,
        le=20_000,
        description="Scenes to generate for charges / collisions (default: thesis).",
    )

    @field_validator("model_options")
    @classmethod
    def _fits_in_memory(cls, options: dict[str, Any], info: ValidationInfo) -> dict[str, Any]:
        if info.data.get("model", "fqa") != "fqa" or info.data.get("init_model") is not None:
            return options  # no pair tensors, or the checkpoint's config (one this check passed)
        try:
            config = FQAOptions.model_validate(options, strict=True)
        except ValidationError:
            return options  # _consistent reports it
        if not config.interactions:
            return options
        needed = fqa_pair_bytes(config, custom=info.data.get("dataset") == "custom")
        if needed > MAX_TRAINING_PAIR_BYTES:
            raise ValueError(
                f"FQA training with these options would hold about {needed / 1024**3:.1f} GiB of pair "
                f"tensors at once; at most {MAX_TRAINING_PAIR_BYTES / 1024**3:.0f} GiB: lower decisions × "
                "key_dim, response_dim, response_hidden, attention or hidden"
            )
        return options

    @model_validator(mode="after")
    def _consistent(self) -> TrajectoryTrainInput:
        # 422 at submit, not a failed job; strict, as the rest of the input: 32, not "32"
        MODEL_OPTIONS[self.model].model_validate(self.model_options, strict=True)
        if self.name == "cvm":
            raise ValueError("'cvm' is the built-in constant-velocity model; pick another name")
        if self.dataset == "custom" and self.data is None:
            raise ValueError("dataset 'custom' needs 'data'")
        if self.dataset != "custom" and self.data is not None:
            raise ValueError("'data' goes with dataset 'custom'")
        if self.fold is not None and self.dataset != "eth_ucy":
            raise ValueError("'fold' applies to dataset 'eth_ucy' only")
        return self


class SplitMetrics(BaseModel):
    rmse: float | None = Field(
        default=None, description="Thesis RMSE over every predicted step (data units)."
    )
    rmse_future: float | None = Field(default=None, description="RMSE over the steps after T_obs only.")
    ade: float | None = None
    fde: float | None = None
    scenes: int
    agent_steps: int


class TrajectoryTrainOutput(BaseModel):
    model_config = ConfigDict(protected_namespaces=())

    model: str = Field(description="The registered model's name (use it in POST /v1/predictions).")
    kind: str
    dataset: str
    epochs: int
    best_epoch: int
    stop_reason: str
    train_seconds: float
    parameters: int
    metrics: dict[str, SplitMetrics] = Field(description="'val' and 'test' (where the dataset has one).")
    history: list[dict[str, float]] = Field(description="Per-epoch losses and validation RMSE.")


def _evaluation_rules(schema: dict[str, Any]) -> None:
    """What TrajectoryEvaluateInput._consistent checks, for the document: 'fold' only with 'eth_ucy',
    and trajnet_dev's one split, 'test'."""
    schema["allOf"] = [
        {
            "if": {"required": ["fold"], "properties": {"fold": {"type": "string"}}},
            "then": {"required": ["dataset"], "properties": {"dataset": {"const": "eth_ucy"}}},
        },
        {
            "if": {"required": ["dataset"], "properties": {"dataset": {"const": "trajnet_dev"}}},
            "then": {"properties": {"splits": {"items": {"const": "test"}}}},
        },
    ]


class TrajectoryEvaluateInput(StrictInput):
    """`trajectory.evaluate`: score a registered model (or 'cvm') on dataset splits."""

    model_config = ConfigDict(extra="forbid", protected_namespaces=(), json_schema_extra=_evaluation_rules)

    model: str = Field(
        pattern=MODEL_NAME_PATTERN, description="A name from GET /v1/models, or 'cvm' (constant velocity)."
    )
    dataset: EvaluationDatasetName = Field(
        default="fqa_ethucy",
        description="'trajnet_dev': ten Stanford Drone campus scenes (metres, 0.4 s steps), test split only.",
    )
    fold: FoldName | None = None
    splits: list[SplitName] = Field(default_factory=_test_split_only, min_length=1)
    seed: Integer = Field(
        default=0, ge=0, le=2**31 - 1, description="Seed of the synthetic sets (and of custom splits)."
    )
    synthetic_scenes: OptionalInteger = Field(
        default=None, ge=20, le=20_000, description="As in trajectory.train."
    )

    @model_validator(mode="after")
    def _consistent(self) -> TrajectoryEvaluateInput:
        if self.fold is not None and self.dataset != "eth_ucy":
            raise ValueError("'fold' applies to dataset 'eth_ucy' only")
        if self.dataset == "trajnet_dev" and any(split != "test" for split in self.splits):
            raise ValueError("trajnet_dev is for evaluation only: its one split is 'test'")
        return self


class TrajectoryEvaluateOutput(BaseModel):
    model_config = ConfigDict(protected_namespaces=())

    model: str
    dataset: str
    fold: str | None = None
    metrics: dict[str, SplitMetrics]
