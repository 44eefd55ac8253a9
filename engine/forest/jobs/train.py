"""`policy.train`: a defender CNN trained over many forests (engine/forest/amortised.py),
scored on held-out forests beside the best ring strategy and registered in the model registry,
where `forest.solve` with `algorithm: "policy"` finds it."""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict

from engine.forest.amortised import (
    ForestPolicyTrainer,
    PolicyTrainingConfig,
    load_policy,
    policy_checkpoint,
    policy_strategy,
)
from engine.forest.baselines import best_ring
from engine.forest.cnn import ForestCNN
from engine.forest.exploitability import exploitability
from engine.forest.game import Forest, ForestGame
from engine.forest.jobs.shared import (
    curve_series,
    descent_panel,
    forest_from_data,
    forest_game,
    game_constants,
    registered_policy,
)
from engine.jobs.context import JobCanceledError, JobContext, ProgressReport, run_with_context, scaled
from engine.solvers.base import Budget
from media.generated import generated_density
from media.plots import Panel, Picture, plot_curves
from media.presets import PRESET_TREES
from schemas.forests import POLICY_SYMMETRIES
from schemas.policies import PolicyTrainInput, PolicyTrainOutput, PolicyValidation

TRAINING_FIELD_SIZE = 201
"""the chop field's grid for training forests: a quarter of the evaluator's 401² cells (0.2 s and
0.3 MB per forest instead of 1.2 s and 1.3 MB); the held-out scores use the evaluator's own"""


RING_SAMPLES = 1000
"""samples of each ring candidate in the held-out comparison (20 candidates × the exact search)"""


def generated_forests(kinds: Sequence[str], seed: int, count: int) -> Iterator[tuple[str, Forest]]:
    """Forest i: `kinds[i % len(kinds)]` drawn with seed `seed + i`, with the presets' tree count."""
    for index in range(count):
        kind = kinds[index % len(kinds)]
        yield (
            f"{kind}:{seed + index}",
            Forest.from_density(generated_density(kind, seed + index), PRESET_TREES),
        )


def held_out_forests(params: PolicyTrainInput, context: JobContext) -> list[tuple[str, Forest]]:
    """The held-out forests, labelled: the `validation` generated forests that follow the training
    seeds, then the `validation_uploaded` ones. `train_policy` reads them before training, so a
    forest deleted during the run cannot cost the trained policy."""
    sources = params.forests
    generated = generated_forests(sources.kinds, sources.seed + sources.generated, sources.validation)
    uploaded = [
        (f"uploaded:{forest_id}", forest_from_data(context.forest(forest_id)))
        for forest_id in sources.validation_uploaded
    ]
    return [*generated, *uploaded]


HeldOut = list[tuple[str, ForestGame]]
"""the held-out forests' games on the evaluator's own grid, labelled as `held_out_forests`"""


def held_out_games(params: PolicyTrainInput, context: JobContext) -> HeldOut:
    return [
        (label, forest_game(forest, params.guards, params.lumberjacks, params.params))
        for label, forest in held_out_forests(params, context)
    ]


def ring_scores(
    held_out: HeldOut, params: PolicyTrainInput, context: JobContext, report: ProgressReport | None = None
) -> dict[str, float]:
    """label -> ε_D of the best of 20 ring strategies on each held-out forest. The ring does not
    depend on the policy, so `train_policy` scores it before training: the ring search is most of
    the held-out cost (30-40 s per forest at m = 8, 56 s at m = n = 16, against 1.5-2.4 s for the
    policy's own score at m = 8), and after the training loop only the deadline's reserve is left
    (engine.jobs.context)."""
    report = report or context.progress
    rings: dict[str, float] = {}
    for index, (label, game) in enumerate(held_out):
        if context.should_stop():
            raise JobCanceledError("canceled while scoring the ring baselines of the held-out forests")
        report(index / len(held_out), f"best ring on held-out {label}", {})
        rings[label] = best_ring(
            game, samples=RING_SAMPLES, seed=params.params.seed, should_stop=context.should_stop
        )[0]
    return rings


def held_out_scores(
    net: ForestCNN,
    params: PolicyTrainInput,
    context: JobContext,
    rings: dict[str, float] | None = None,
    held_out: HeldOut | None = None,
    report: ProgressReport | None = None,
) -> list[PolicyValidation]:
    """The policy's exact ε_D beside the best ring's on the held-out forests (`held_out`, else
    `held_out_games`; `rings`: the ring's scores already known, the rest are searched here). The
    policy answers as `forest.solve` does by default, for `POLICY_SYMMETRIES` views of each forest."""
    report = report or context.progress
    held_out = held_out_games(params, context) if held_out is None else held_out
    known = rings or {}
    missing = [(label, game) for label, game in held_out if label not in known]
    rings = {**known, **ring_scores(missing, params, context, scaled(report, 0.5))}
    share = 0.5 if missing else 0.0
    rows: list[PolicyValidation] = []
    for index, (label, game) in enumerate(held_out):
        report(share + (1 - share) * index / len(held_out), f"scoring the policy on held-out {label}", {})
        strategy = policy_strategy(net, game, params.params.samples, params.params.seed, POLICY_SYMMETRIES)
        epsilon = exploitability(game, strategy, should_stop=context.should_stop).total
        rows.append(PolicyValidation(forest=label, exploitability=epsilon, ring_exploitability=rings[label]))
    return rows


def validation_metrics(rows: list[PolicyValidation]) -> dict[str, dict[str, float]]:
    """The registry's `metrics`: the held-out means under "validation", and each forest's scores."""
    metrics = {
        f"validation:{row.forest}": {
            "exploitability": row.exploitability,
            "ring_exploitability": row.ring_exploitability,
        }
        for row in rows
    }
    if rows:
        metrics["validation"] = {
            "exploitability": sum(row.exploitability for row in rows) / len(rows),
            "ring_exploitability": sum(row.ring_exploitability for row in rows) / len(rows),
        }
    return metrics


def train_policy(params: PolicyTrainInput, context: JobContext) -> PolicyTrainOutput:
    sources = params.forests
    start = None  # init_model's net: go on training it
    if params.init_model is not None:
        start = registered_policy(
            context, params.init_model, params.guards, params.lumberjacks, params.params, "init_model"
        )
    total = sources.generated + len(sources.uploaded)
    forests = [forest for _, forest in generated_forests(sources.kinds, sources.seed, sources.generated)]
    forests += [forest_from_data(context.forest(forest_id)) for forest_id in sources.uploaded]
    held_out = held_out_games(params, context)
    # progress: the training forests to 0.05, the held-out rings to 0.15, training to 0.95
    ring_share = 0.1 if held_out else 0.0
    train_from = 0.05 + ring_share
    games = []
    for index, forest in enumerate(forests):
        games.append(
            forest_game(forest, params.guards, params.lumberjacks, params.params, TRAINING_FIELD_SIZE)
        )
        if index % 20 == 19:
            if context.should_stop():
                raise JobCanceledError("canceled while preparing the training forests")
            context.progress(
                0.05 * (index + 1) / total, f"prepared {index + 1} of {total} training forests", {}
            )
    settings = params.training
    config = PolicyTrainingConfig(
        guards=params.guards,
        lumberjacks=params.lumberjacks,
        trainer=settings.trainer,
        episodes=settings.episodes,
        forests_per_episode=min(settings.forests_per_episode, total),
        samples=settings.samples,
        batch=settings.batch,
        memory=settings.memory,
        learning_rate=settings.learning_rate,
        response_samples=settings.response_samples,
        initial_deviation=settings.initial_deviation,
        temperature=settings.temperature,
        softness=settings.softness,
        pool=settings.pool if start is None else start.pool,
        symmetries=settings.symmetries,
        seed=params.params.seed,
    )
    trainer = ForestPolicyTrainer(games, config, should_stop=context.should_stop, defender=start)
    rings = ring_scores(held_out, params, context, scaled(context.progress, ring_share, 0.05))
    started = time.monotonic()
    report = scaled(context.progress, 0.95 - train_from, train_from)
    result = run_with_context(
        trainer,
        Budget(max_iterations=config.episodes, max_seconds=settings.max_seconds),
        context,
        "episode",
        report,
    )
    train_seconds = time.monotonic() - started
    meta = {"guards": params.guards, "lumberjacks": params.lumberjacks, "game": game_constants(params.params)}
    checkpoint = policy_checkpoint(trainer.defender, params.guards, meta)
    served = load_policy(checkpoint)[0]  # scored as stored (float16 weights), so as it will answer
    validation = held_out_scores(
        served, params, context, rings, held_out, scaled(context.progress, 0.04, 0.95)
    )
    name = params.name or f"forest-policy-m{params.guards}-n{params.lumberjacks}-{context.job_id[:8]}"
    policy_epsilon = _mean([row.exploitability for row in validation])
    ring_epsilon = _mean([row.ring_exploitability for row in validation])
    parameters = sum(parameter.numel() for parameter in trainer.defender.parameters())
    info = {
        "name": name,
        "kind": "forest_policy",
        "dataset": f"{sources.generated} generated ({', '.join(sources.kinds)}) "
        f"+ {len(sources.uploaded)} uploaded forests"
        + (f", from {params.init_model}" if params.init_model else ""),
        "guards": params.guards,
        "lumberjacks": params.lumberjacks,
        "game": meta["game"],
        "parameters": parameters,
        "config": {
            **{key: value for key, value in asdict(config).items() if key not in ("guards", "lumberjacks")},
            "learning_rate": config.alpha,
        },
        "metrics": validation_metrics(validation),
        "epochs": trainer.episode,
        "train_seconds": train_seconds,
        "job_id": context.job_id,
    }
    context.register_model(name, checkpoint, info)
    title = f"policy.train {name}: m = {params.guards}, n = {params.lumberjacks}, {config.trainer} trainer"
    _training_picture(result.curve, title, config.trainer).save(context.save_artifact, "convergence")
    return PolicyTrainOutput(
        model=name,
        guards=params.guards,
        lumberjacks=params.lumberjacks,
        trainer=config.trainer,
        episodes=trainer.episode,
        stop_reason=result.stop_reason,
        train_seconds=train_seconds,
        forests=total,
        parameters=parameters,
        validation=validation,
        validation_exploitability=policy_epsilon,
        ring_exploitability=ring_epsilon,
        convergence=result.curve,
    )


def _training_picture(curve: list[dict[str, float]], title: str, trainer: str) -> Picture:
    if trainer == "descent":
        panels = [descent_panel(curve, "the episode's forests")]
    else:
        panels = [
            Panel(
                "exact ε_D of the policy on the episode's forests (the exact trainer)",
                "ε_D",
                curve_series(curve, "exploitability"),
            ),
            Panel(
                "the defender's mean reward in its gradient step's games",
                "E[r_D]",
                curve_series(curve, "reward_defender"),
            ),
        ]
    return plot_curves(
        panels,
        x_label="episodes",
        title=title,
    )


def _mean(values: list[float]) -> float | None:
    return sum(values) / len(values) if values else None


