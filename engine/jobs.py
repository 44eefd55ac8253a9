"""Engine entry points for job types: typed input -> game + solver -> the shared loop -> typed output.

Each handler takes the job's validated input and a `JobContext` (progress, cancellation, logs),
so the Celery task that calls it stays a few lines of glue and the handlers run the same from a
notebook. Adding a job type means a handler here and one line in `HANDLERS`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any, Protocol

import torch
from pydantic import BaseModel

from engine.games.base import MixedStrategy, Player, expected_rewards
from engine.games.continuous import ConcaveConvexGame, CournotGame, ScalarActionGame
from engine.games.forest import Forest, ForestGame, polar_to_cartesian
from engine.games.matrix import MatrixGame
from engine.solvers.base import Budget, CanceledError, RunResult, Solver, run
from engine.solvers.deepfp import DeepFPConfig, DeepFPSolver, ExactOracle
from engine.solvers.deepfp_nets import ScalarCodec
from engine.solvers.dlp import DLPConfig, DLPSolver
from engine.solvers.exploitability import evaluate
from engine.solvers.fictitious_play import ContinuousFictitiousPlay, MatrixFictitiousPlay
from engine.solvers.forest_deepfp import forest_deepfp_solver
from engine.solvers.forest_exploitability import (
    ForestBestResponse,
    defender_best_response,
    evolutionary_exploitability,
)
from engine.solvers.forest_exploitability import exploitability as forest_exploitability
from engine.solvers.lp import MatrixLPSolver
from engine.trajectories.checkpoints import checkpoint_bytes, load_checkpoint
from engine.trajectories.models import TrajectoryModel, build_model
from engine.trajectories.pipeline import dataset_splits, parameter_count, split_metrics, training_setup
from engine.trajectories.train import Trainer
from engine.trajectories.train import evaluate as evaluate_predictions
from forests.records import ForestData
from forests.render import render_curves, render_forest
from schemas.forests import (
    ForestEvaluateInput,
    ForestEvaluateOutput,
    ForestParams,
    ForestSolveInput,
    ForestSolveOutput,
    StrategyOut,
)
from schemas.games import (
    ContinuousSolveInput,
    ContinuousSolveOutput,
    ConvergencePoint,
    DebugOutput,
    MatrixSolveInput,
    MatrixSolveOutput,
    SleepInput,
)
from schemas.trajectories import (
    TrajectoryEvaluateInput,
    TrajectoryEvaluateOutput,
    TrajectoryTrainInput,
    TrajectoryTrainOutput,
)

JobCanceledError = CanceledError
"""Raised by a handler (or an evaluator it calls) when the job was canceled."""


class JobContext(Protocol):
    def progress(self, fraction: float, message: str, metrics: dict[str, float]) -> None: ...
    def should_stop(self) -> bool: ...
    def log(self, message: str, level: str = "info", data: dict[str, Any] | None = None) -> None: ...
    def forest(self, forest_id: str) -> ForestData: ...
    def save_artifact(self, name: str, data: bytes, content_type: str) -> None: ...
    def register_model(self, name: str, checkpoint: bytes, info: dict[str, Any]) -> None: ...
    def model_checkpoint(self, name: str) -> bytes | None: ...

    @property
    def job_id(self) -> str: ...


class NullContext:
    """A context for library use: no progress, never canceled; forests from a dict, artifacts and
    models kept in memory (models fall back to the shipped ones)."""

    job_id = "library"

    def __init__(self, forests: dict[str, ForestData] | None = None) -> None:
        self.forests = forests or {}
        self.artifacts: dict[str, bytes] = {}
        self.models: dict[str, tuple[bytes, dict[str, Any]]] = {}

    def register_model(self, name: str, checkpoint: bytes, info: dict[str, Any]) -> None:
        self.models[name] = (checkpoint, info)

    def model_checkpoint(self, name: str) -> bytes | None:
        if name in self.models:
            return self.models[name][0]
        from service.modelstore import shipped_checkpoint

        path = shipped_checkpoint(name)
        return path.read_bytes() if path else None

    def forest(self, forest_id: str) -> ForestData:
        if forest_id not in self.forests:
            raise ValueError(f"unknown forest {forest_id!r}")
        return self.forests[forest_id]

    def save_artifact(self, name: str, data: bytes, content_type: str) -> None:
        self.artifacts[name] = data

    def progress(self, fraction: float, message: str, metrics: dict[str, float]) -> None:
        pass

    def should_stop(self) -> bool:
        return False

    def log(self, message: str, level: str = "info", data: dict[str, Any] | None = None) -> None:
        pass


def run_with_context(solver: Solver, budget: Budget, context: JobContext, label: str) -> RunResult:
    """The shared loop, wired to a job's progress and cancellation hooks."""

    def on_progress(iteration: int, fraction: float, metrics: dict[str, float]) -> None:
        shown = ", ".join(f"{name}={value:.4g}" for name, value in list(metrics.items())[:3])
        context.progress(
            fraction, f"{label}: iteration {iteration}" + (f" ({shown})" if shown else ""), metrics
        )

    result = run(solver, budget, on_progress=on_progress, should_stop=context.should_stop)
    if result.stop_reason == "canceled":
        raise JobCanceledError(f"canceled after {result.iterations} iterations")
    return result


def _curve(result: RunResult) -> list[ConvergencePoint]:
    return [
        ConvergencePoint(
            iteration=int(point["iteration"]),
            metrics={k: v for k, v in point.items() if k != "iteration" and math.isfinite(v)},
        )
        for point in result.curve
    ]


def solve_matrix(params: MatrixSolveInput, context: JobContext) -> MatrixSolveOutput:
    game = MatrixGame(params.payoff)
    solver: Solver
    if params.algorithm == "lp":
        solver = MatrixLPSolver(game)
        budget = Budget(max_iterations=1)
    else:
        solver = MatrixFictitiousPlay(game, target_gap=params.target_gap)
        budget = Budget(max_iterations=params.iterations, max_seconds=params.max_seconds)
    result = run_with_context(solver, budget, context, params.algorithm)
    row, column = solver.strategy()
    evaluation = evaluate(game, row, column)
    value = solver.value if isinstance(solver, MatrixLPSolver) else evaluation.rewards[0]
    return MatrixSolveOutput(
        algorithm=params.algorithm,
        row_strategy=row.probabilities.tolist(),
        column_strategy=column.probabilities.tolist(),
        value=value,
        duality_gap=evaluation.duality_gap,
        row_exploitability=evaluation.best_responses[Player.ATTACKER].value,
        column_exploitability=evaluation.best_responses[Player.DEFENDER].value,
        row_best_response=int(evaluation.best_responses[Player.ATTACKER].action),
        column_best_response=int(evaluation.best_responses[Player.DEFENDER].action),
        iterations=result.iterations,
        wall_time_s=result.elapsed_s,
        stop_reason=result.stop_reason,
        convergence=_curve(result) if params.algorithm != "lp" else [],
    )


def build_continuous_game(name: str, params: dict[str, float]) -> ScalarActionGame:
    if name == "concave_convex":
        return ConcaveConvexGame()
    if name == "cournot":
        return CournotGame(a=params.get("a", 2.0), c=params.get("c", 1.0))
    raise ValueError(f"unknown continuous game {name!r}")


def continuous_deepfp_solver(
    game: ScalarActionGame, best_responses: tuple[str, str], games: int, seed: int = 0
) -> DeepFPSolver:
    """DeepFP on a simple game (§6.3.1): each player on a network or on the exact oracle."""
    oracles = {
        player: ExactOracle(game, player) for player in Player if best_responses[int(player)] == "oracle"
    }
    codecs = (ScalarCodec(*game.bounds[0]), ScalarCodec(*game.bounds[1]))
    return DeepFPSolver(game, codecs, DeepFPConfig.simple_game(max_games=games, seed=seed), oracles)


def solve_continuous(params: ContinuousSolveInput, context: JobContext) -> ContinuousSolveOutput:
    game = build_continuous_game(params.game, params.params)
    analytic = game.analytic_equilibrium()
    solver: Solver
    if params.algorithm == "deepfp":
        solver = continuous_deepfp_solver(game, params.best_responses, params.iterations, params.seed)
    else:
        solver = ContinuousFictitiousPlay(game, initial=params.initial, target=analytic)
    budget = Budget(max_iterations=params.iterations, max_seconds=params.max_seconds)
    result = run_with_context(solver, budget, context, params.algorithm)
    defender, attacker = solver.strategy()
    equilibrium = [float(defender.mean()), float(attacker.mean())]
    evaluation = evaluate(game, defender, attacker)
    return ContinuousSolveOutput(
        game=params.game,
        params=params.params,
        algorithm=params.algorithm,
        equilibrium=equilibrium,
        analytic_equilibrium=list(analytic),
        distance=math.dist(equilibrium, analytic),
        value=list(evaluation.rewards),
        exploitability=evaluation.nash_conv,
        best_response_gains=[max(gain, 0.0) for gain in evaluation.gains],
        iterations=result.iterations,
        wall_time_s=result.elapsed_s,
        stop_reason=result.stop_reason,
        convergence=_curve(result),
    )


class SleepSolver:
    """A solver whose every step is a sleep: drives the real loop for progress and cancel drills."""

    done = False

    def __init__(self, pause_s: float) -> None:
        self.pause_s = pause_s

    def step(self) -> dict[str, float]:
        time.sleep(self.pause_s)
        return {}

    def strategy(self) -> tuple[MixedStrategy, MixedStrategy]:
        raise NotImplementedError("a sleep has no strategy")


def sleep(params: SleepInput, context: JobContext) -> DebugOutput:
    """Debug job: the shared loop over `steps` sleeps, so cancellation is exercised for real."""
    solver = SleepSolver(params.seconds / params.steps)
    result = run_with_context(solver, Budget(max_iterations=params.steps), context, "sleep")
    return DebugOutput(detail={"slept_s": result.elapsed_s, "steps": result.iterations})


Handler = Callable[[Any, JobContext], BaseModel]
HANDLERS: dict[str, Handler] = {
    "matrix.solve": solve_matrix,
    "continuous.solve": solve_continuous,
    "debug.sleep": sleep,
}


# --- the forest security game ---------------------------------------------------------------------


def forest_from_data(data: ForestData) -> Forest:
    if data.trees is not None:
        return Forest.from_trees(data.trees)
    if data.density is None:
        raise ValueError("the forest has neither trees nor a density")
    return Forest.from_density(data.density, data.trees_total)


def build_forest_game(data: ForestData, guards: int, lumberjacks: int, params: ForestParams) -> ForestGame:
    return ForestGame(
        forest_from_data(data),
        guards=guards,
        lumberjacks=lumberjacks,
        guard_radius=params.guard_radius,
        chop_radius=params.chop_radius,
        ambush_penalty=params.ambush_penalty,
    )


def resource_densities(samples: torch.Tensor, bins: int = 40) -> list[list[list[float]]]:
    """Per resource, a [bins, bins] histogram of its cartesian positions (row 0 at y = +1), summing to 1."""
    xy = polar_to_cartesian(samples)  # [S, k, 2]
    column = ((xy[..., 0] + 1) / 2 * bins).long().clamp(0, bins - 1)  # [S, k]
    row = ((1 - xy[..., 1]) / 2 * bins).long().clamp(0, bins - 1)
    grids = []
    for resource in range(samples.shape[1]):
        counts = torch.bincount(row[:, resource] * bins + column[:, resource], minlength=bins * bins)
        grids.append((counts.double() / samples.shape[0]).reshape(bins, bins).tolist())
    return grids


def _strategy_out(samples: torch.Tensor) -> StrategyOut:
    return StrategyOut(samples=samples.tolist(), density=resource_densities(samples))


def _picture(
    data: ForestData,
    defender: torch.Tensor,
    attacker: torch.Tensor | None,
    best_stop: tuple[float, float],
) -> bytes:
    shown = slice(0, 400)  # enough samples to see the mix, few enough to see the forest
    return render_forest(
        density=data.density,
        trees=data.trees,
        guards=defender[shown].reshape(-1, 2).tolist(),
        lumberjacks=[] if attacker is None else attacker[shown].reshape(-1, 2).tolist(),
        best_response=[best_stop],
    )


def solve_forest(params: ForestSolveInput, context: JobContext) -> ForestSolveOutput:
    if params.algorithm == "deepfp":
        return solve_forest_deepfp(params, context)
    return solve_forest_dlp(params, context)


def solve_forest_dlp(params: ForestSolveInput, context: JobContext) -> ForestSolveOutput:
    started = time.monotonic()
    data = context.forest(params.forest)
    game = build_forest_game(data, params.guards, params.lumberjacks, params.params)
    solver = DLPSolver(game, DLPConfig(samples=params.params.samples, seed=params.params.seed))
    context.progress(0.05, "dlp: building the 1440 × 1440 bin payoff matrix and solving the LP", {})
    run_with_context(solver, Budget(max_iterations=1), context, "dlp")
    defender, attacker = solver.strategy()  # [S, 1, 2] each
    context.progress(0.7, "evaluating: exact best responses of both sides", {"lp_value": solver.value})
    attacker_response = forest_exploitability(game, defender, should_stop=context.should_stop)
    # ε_A's search plays every guard candidate against each attacker sample: 2000 of them are plenty
    defender_response = defender_best_response(game, attacker[:: max(1, attacker.shape[0] // 2000)])
    value = expected_rewards(game, MixedStrategy(defender), MixedStrategy(attacker))[0]
    assert solver.defender_mix is not None
    bins = solver.defender_mix.reshape(solver.config.angular_bins, solver.config.radial_bins)
    return _forest_output(
        params,
        context,
        data,
        defender,
        attacker,
        attacker_response,
        value,
        started,
        duality_gap=attacker_response.total + defender_response.total,
        lp_value=solver.value,
        bin_probabilities=bins.tolist(),
    )


def _forest_output(
    params: ForestSolveInput,
    context: JobContext,
    data: ForestData,
    defender: torch.Tensor,
    attacker: torch.Tensor,
    response: ForestBestResponse,
    value: float,
    started: float,
    **algorithm_fields: Any,
) -> ForestSolveOutput:
    """What every forest solver answers (samples, ε_D, best response, value) and `strategy.png`,
    plus its own fields."""
    context.save_artifact("strategy.png", _picture(data, defender, attacker, response.point), "image/png")
    return ForestSolveOutput(
        algorithm=params.algorithm,
        guards=params.guards,
        lumberjacks=params.lumberjacks,
        defender=_strategy_out(defender),
        attacker=_strategy_out(attacker),
        exploitability=response.total,
        best_response=[list(stop) for stop in response.action],
        value=value,
        wall_time_s=time.monotonic() - started,
        params=params.params.model_dump(),
        **algorithm_fields,
    )


def evaluate_forest(params: ForestEvaluateInput, context: JobContext) -> ForestEvaluateOutput:
    started = time.monotonic()
    samples = torch.tensor(params.defender.polar(), dtype=torch.float64)  # [S, m, 2]
    data = context.forest(params.forest)
    game = build_forest_game(data, samples.shape[1], params.lumberjacks, params.params)
    context.progress(0.1, f"evaluating {samples.shape[0]} defender samples ({params.method})", {})
    exact = (
        forest_exploitability(game, samples, should_stop=context.should_stop)
        if params.method in ("exact", "both")
        else None
    )
    evolutionary = (
        evolutionary_exploitability(game, samples, seed=params.params.seed)
        if params.method in ("evolutionary", "both")
        else None
    )
    chosen = exact or evolutionary
    assert chosen is not None
    context.save_artifact("strategy.png", _picture(data, samples, None, chosen.point), "image/png")
    return ForestEvaluateOutput(
        exploitability=chosen.total,
        best_response=[list(chosen.point)] * params.lumberjacks,
        per_lumberjack=chosen.value,
        method=params.method,
        evolutionary_exploitability=evolutionary.total if evolutionary is not None else None,
        wall_time_s=time.monotonic() - started,
    )


def solve_forest_deepfp(params: ForestSolveInput, context: JobContext) -> ForestSolveOutput:
    """DeepFP (Algorithm 2 with the oracle of Algorithm 3), then the exact evaluator on its beliefs."""
    started = time.monotonic()
    data = context.forest(params.forest)
    game = build_forest_game(data, params.guards, params.lumberjacks, params.params)
    settings = params.deepfp
    config = DeepFPConfig(
        max_games=settings.games,
        memory_fraction=settings.memory_fraction,
        exact_fraction=settings.exact_fraction,
        reward_model=settings.reward_model,
        model_pretrain_steps=settings.model_pretrain_steps,
        seed=params.params.seed,
    )
    solver = forest_deepfp_solver(
        game,
        config,
        oracle_batch=settings.oracle_batch,
        evaluate_every=settings.evaluate_every,
        eval_samples=settings.evaluation_samples,
        should_stop=context.should_stop,
    )
    budget = Budget(max_iterations=settings.games, max_seconds=settings.max_seconds)
    result = run_with_context(solver, budget, _Scaled(context, 0.9), "deepfp")
    context.progress(
        0.9, f"evaluating: the exact best response to {params.params.samples} belief samples", {}
    )
    defender_belief, attacker_belief = solver.strategy()
    defender = _belief_samples(defender_belief, params.params.samples)  # [S, m, 2]
    attacker = _belief_samples(attacker_belief, params.params.samples)  # [S, n, 2]
    evaluation_started = time.perf_counter()
    response = forest_exploitability(game, defender, should_stop=context.should_stop)
    value = expected_rewards(game, MixedStrategy(defender), MixedStrategy(attacker))[0]
    solver.timings.evaluation += time.perf_counter() - evaluation_started
    convergence = [
        {"games": float(point.games), "elapsed_s": point.elapsed_s, **point.metrics}
        for point in solver.history
    ]
    convergence.append(
        {
            "games": float(solver.games),
            "elapsed_s": result.elapsed_s,
            "exploitability": response.total,
            "reward_defender": value,
            "reward_attacker": -value,
        }
    )
    context.save_artifact("convergence.png", _convergence_picture(convergence), "image/png")
    return _forest_output(
        params,
        context,
        data,
        defender,
        attacker,
        response,
        value,
        started,
        games=solver.games,
        stop_reason=result.stop_reason,
        game_model_error=solver.model_error if math.isfinite(solver.model_error) else None,
        convergence=convergence,
        timings=solver.timings.as_dict(),
    )


def _belief_samples(belief: MixedStrategy, count: int) -> torch.Tensor:
    """Exactly `count` samples of an empirical belief: evenly thinned, or each game repeated in turn
    when fewer games were played (a solve stopped early by its clock): the same distribution."""
    played = belief.samples.shape[0]
    if played >= count:
        return belief.thinned(count).samples
    return belief.samples[torch.arange(count) % played]


def _convergence_picture(convergence: list[dict[str, float]]) -> bytes:
    return render_curves(
        [
            (
                "exploitability ε_D (exact, on the defender's belief)",
                [(point["games"], point["exploitability"]) for point in convergence],
            ),
            (
                "expected attacker reward E[r_A] under both beliefs",
                [(point["games"], point["reward_attacker"]) for point in convergence],
            ),
        ],
        x_label="games",
    )


class _Scaled:
    """A context whose progress fractions are scaled into [0, share] (evaluation takes the rest)."""

    def __init__(self, context: JobContext, share: float) -> None:
        self.context, self.share = context, share

    def progress(self, fraction: float, message: str, metrics: dict[str, float]) -> None:
        self.context.progress(fraction * self.share, message, metrics)

    def should_stop(self) -> bool:
        return self.context.should_stop()

    def log(self, message: str, level: str = "info", data: dict[str, Any] | None = None) -> None:
        self.context.log(message, level, data)

    def forest(self, forest_id: str) -> ForestData:
        return self.context.forest(forest_id)

    def save_artifact(self, name: str, data: bytes, content_type: str) -> None:
        self.context.save_artifact(name, data, content_type)


HANDLERS["forest.solve"] = solve_forest
HANDLERS["forest.evaluate"] = evaluate_forest


# --- trajectory prediction ------------------------------------------------------------------------


def _trajectory_model(name: str, context: JobContext) -> tuple[TrajectoryModel, dict[str, Any]]:
    """A registered model (trained or shipped) by name; 'cvm' is the parameter-free baseline."""
    if name == "cvm":
        return build_model("cvm"), {"scale": 1.0}
    checkpoint = context.model_checkpoint(name)
    if checkpoint is None:
        raise ValueError(f"unknown model {name!r}; GET /v1/models lists them")
    return load_checkpoint(checkpoint)


def train_trajectory(params: TrajectoryTrainInput, context: JobContext) -> TrajectoryTrainOutput:
    """Fit a trajectory model (SPEC §4 training), register its best validation checkpoint."""
    start = _trajectory_model(params.init_model, context)[0] if params.init_model is not None else None
    model, splits, config = training_setup(params, start)
    context.log(
        f"training {params.model} on {params.dataset}: {len(splits['train'])} train, "
        f"{len(splits['val'])} validation scenes"
    )
    trainer = Trainer(
        model,
        splits["train"],
        splits["val"],
        config,
        should_stop=context.should_stop,
        max_seconds=params.training.max_seconds,
        score_initial=params.init_model is not None,
    )
    result = run_with_context(trainer, Budget(max_iterations=config.max_epochs), context, "epoch")
    best = trainer.best_model()
    metrics = {
        "val": split_metrics(trainer.best_metrics or evaluate_predictions(best, splits["val"]), splits["val"])
    }
    if "test" in splits and len(splits["test"]):
        metrics["test"] = split_metrics(evaluate_predictions(best, splits["test"]), splits["test"])
    name = params.name or f"{params.model}-{params.dataset.replace('_', '-')}-{context.job_id[:8]}"
    reference = splits["train"]
    info = {
        "name": name,
        "kind": best.kind,
        "dataset": params.dataset,
        "fold": params.fold,
        "unit": reference.unit,
        "scale": reference.scale,
        "observed_steps": reference.observed_steps,
        "parameters": parameter_count(best),
        "config": best.describe()["config"],
        "metrics": {split: value.model_dump(exclude_none=True) for split, value in metrics.items()},
        "epochs": trainer.epoch,
        "train_seconds": trainer.train_seconds,
        "job_id": context.job_id,
    }
    meta = {"scale": reference.scale, "observed_steps": reference.observed_steps, "unit": reference.unit}
    context.register_model(name, checkpoint_bytes(best, meta), info)
    return TrajectoryTrainOutput(
        model=name,
        kind=best.kind,
        dataset=params.dataset,
        epochs=trainer.epoch,
        best_epoch=trainer.best_epoch,
        stop_reason="time" if trainer.out_of_time else result.stop_reason,
        train_seconds=trainer.train_seconds,
        parameters=parameter_count(best),
        metrics=metrics,
        history=trainer.history,
    )


def evaluate_trajectory(params: TrajectoryEvaluateInput, context: JobContext) -> TrajectoryEvaluateOutput:
    """Thesis RMSE, future-only RMSE and ADE/FDE of a model on the named dataset's splits."""
    model, _meta = _trajectory_model(params.model, context)
    splits = dataset_splits(
        params.dataset,
        params.fold,
        params.seed,
        tuple(params.splits),
        synthetic_scenes=params.synthetic_scenes,
    )
    if not splits:
        raise ValueError("ETH-UCY without a fold has no test split; name a fold or ask for train/val")
    metrics = {}
    for index, (split, dataset) in enumerate(splits.items()):
        if context.should_stop():
            raise JobCanceledError("canceled")
        context.progress(index / len(splits), f"evaluating on {split}", {})
        metrics[split] = split_metrics(evaluate_predictions(model, dataset), dataset)
    return TrajectoryEvaluateOutput(
        model=params.model, dataset=params.dataset, fold=params.fold, metrics=metrics
    )


HANDLERS["trajectory.train"] = train_trajectory
HANDLERS["trajectory.evaluate"] = evaluate_trajectory
