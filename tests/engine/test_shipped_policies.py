"""The shipped forest policies (`models/policies.json`, written by bench/train_policies.py): each
loads as its manifest says and reproduces the held-out scores recorded there; the held-out forests
and the test forests G1–G10 were never trained on."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from engine.forest.amortised import load_policy, policy_strategy
from engine.forest.baselines import best_ring
from engine.forest.cnn import ForestCNN, forest_image
from engine.forest.exploitability import exploitability
from engine.forest.jobs.algorithms import refine_policy
from engine.forest.jobs.shared import build_forest_game
from engine.forest.jobs.solve import solve_forest
from engine.forest.jobs.train import forest_game, generated_forests, train_policy
from engine.jobs.context import JobCanceledError, NullContext
from engine.solvers.policies import seeded
from media.generated import KINDS as GENERATED_KINDS
from media.generated import generated_density
from media.presets import PRESET_TREES
from media.records import ForestData
from schemas.forests import POLICY_SYMMETRIES, ForestParams, ForestSolveInput, PolicySolve
from schemas.policies import GENERATED_TEST_SEEDS, PolicyTrainInput

ROOT = Path(__file__).resolve().parents[2]
MANIFEST = json.loads((ROOT / "models" / "policies.json").read_text())


def recorded_held_out(entry: dict) -> dict[str, dict[str, float]]:
    """{'kind:seed': metrics} of the held-out forests, which follow the training seeds."""
    return {
        key.split(":", 1)[1]: value
        for key, value in entry["metrics"].items()
        if key.startswith("validation:")
    }


def held_out_seeds(entry: dict) -> list[int]:
    return [int(label.split(":")[1]) for label in recorded_held_out(entry)]


def test_the_m1_and_m8_policies_are_shipped_within_the_repositorys_file_limit() -> None:
    """m = n = 8 fits since its net pools before the dense layer (`ForestCNN.pool`): 2.7 MB where
    the thesis's net is 24 MB, over the repository's 5 MB per file."""
    shipped = {(entry["guards"], entry["lumberjacks"]) for entry in MANIFEST}
    assert {(1, 1), (8, 8)} <= shipped
    for entry in MANIFEST:
        assert (ROOT / "models" / f"{entry['name']}.pt").stat().st_size < 5_000_000, entry["name"]


@pytest.mark.slow
@pytest.mark.parametrize("entry", MANIFEST, ids=[entry["name"] for entry in MANIFEST])
def test_a_shipped_policy_reproduces_its_recorded_held_out_scores(entry: dict) -> None:
    net, meta = load_policy((ROOT / "models" / f"{entry['name']}.pt").read_bytes())
    assert (meta["guards"], meta["lumberjacks"], meta["game"]) == (
        entry["guards"],
        entry["lumberjacks"],
        entry["game"],
    )
    params = ForestParams(**entry["game"])
    recorded = recorded_held_out(entry)
    assert len(recorded) >= 10
    seeds = held_out_seeds(entry)
    assert min(seeds) > GENERATED_TEST_SEEDS  # never the test forests' seeds
    kinds = list(dict.fromkeys(label.split(":")[0] for label in recorded))
    held_out = dict(generated_forests(kinds, min(seeds), len(recorded)))
    assert set(held_out) == set(recorded)
    for label in list(recorded)[:3]:  # three of them: the exact search at m = 8 takes seconds each
        game = forest_game(held_out[label], entry["guards"], entry["lumberjacks"], params)
        epsilon = exploitability(
            game, policy_strategy(net, game, params.samples, params.seed, POLICY_SYMMETRIES)
        ).total
        assert epsilon == pytest.approx(recorded[label]["exploitability"], rel=1e-3), label


UNSEEN_SEED = 3000
"""Above every shipped recipe's training and held-out seeds (checked) and the test forests' (1–4)."""


@pytest.mark.slow
@pytest.mark.parametrize("entry", MANIFEST, ids=[entry["name"] for entry in MANIFEST])
def test_a_shipped_policy_is_never_far_worse_than_the_best_ring_on_forests_it_never_saw(entry: dict) -> None:
    """One forest of each generated kind, none of them trained on or looked at: the policy's exact ε_D
    at most 10% above the best ring strategy's on each, and no higher on average (the ring needs a
    search per forest; the policy answers at once), as `forest.solve` answers by default (eight views).
    Measured with the policies trained on the views: m = 1 0.72-1.01× (mean 0.86), m = 8 0.47-0.90×
    (mean 0.73); before, in one view, 0.81-1.05× (mean 0.98) and 0.59-0.96× (mean 0.83). An
    untrained net of the same shape (seed 0, widened) fails in eight views too: 1.03-1.04× at m = 1
    (mean 1.03), 1.07-1.14× at m = 8 (mean 1.10)."""
    net, _ = load_policy((ROOT / "models" / f"{entry['name']}.pt").read_bytes())
    params = ForestParams(**entry["game"])
    candidates = 20 if entry["guards"] == 1 else 5  # m = 8: ~2 s per candidate on 1000 samples
    ratios = {}
    for label, forest in generated_forests(GENERATED_KINDS, UNSEEN_SEED, len(GENERATED_KINDS)):
        assert int(label.split(":")[1]) > max(held_out_seeds(entry)), label
        game = forest_game(forest, entry["guards"], entry["lumberjacks"], params)
        policy = exploitability(
            game, policy_strategy(net, game, params.samples, params.seed, POLICY_SYMMETRIES)
        ).total
        ring = best_ring(game, candidates=candidates, samples=params.samples, seed=params.seed)[0]
        ratios[label] = policy / ring
    assert max(ratios.values()) <= 1.1, ratios
    assert sum(ratios.values()) / len(ratios) <= 1.0, ratios


@pytest.mark.slow
def test_refining_a_policys_answer_on_its_forest_lowers_its_exploitability_below_the_ring() -> None:
    """`refine.steps`: descent on this forest alone from the policy's answer, through the handler.
    On the unseen clusters forest the m = 1 policy answers 132.5 in eight views (the ring 183.3; the
    policy before it was trained on the views, 191.9); 50 steps on the views take it to 119.3."""
    forest_id = "00000000-0000-4000-8000-000000000001"
    context = NullContext(
        {forest_id: ForestData("preset", PRESET_TREES, density=generated_density("clusters", UNSEEN_SEED))}
    )
    request = {"forest": forest_id, "algorithm": "policy", "model": "forest-policy-m1"}
    instant = solve_forest(ForestSolveInput.model_validate(request), context)
    context.artifacts.clear()
    refined = solve_forest(ForestSolveInput.model_validate({**request, "refine": {"steps": 50}}), context)
    assert (refined.iterations, refined.stop_reason) == (50, "iterations")
    assert len(refined.convergence) > 3 and "grid_exploitability" in refined.convergence[-1]
    assert {"convergence.png", "strategy.png"} <= set(context.artifacts)
    game = build_forest_game(context.forest(forest_id), 1, 1, ForestParams())
    ring = best_ring(game, samples=1000)[0]
    assert refined.exploitability < min(instant.exploitability, ring)
    assert refined.unrefined_exploitability == instant.exploitability and refined.refinement_kept


@pytest.mark.slow
def test_a_refinement_that_ends_worse_answers_with_the_policys_own_strategy() -> None:
    """Descent follows a soft, sampled estimate of ε_D, so it can end above its start; Adam at
    α = 1 on the m = 1 policy does (its exact ε_D rises above the instant 132.5 on the unseen
    clusters forest). The handler then answers with the policy's own samples, and says so."""
    forest_id = "00000000-0000-4000-8000-000000000001"
    context = NullContext(
        {forest_id: ForestData("preset", PRESET_TREES, density=generated_density("clusters", UNSEEN_SEED))}
    )
    request = {"forest": forest_id, "algorithm": "policy", "model": "forest-policy-m1"}
    instant = solve_forest(ForestSolveInput.model_validate(request), context)
    harsh = PolicySolve.model_validate({**request, "refine": {"steps": 20, "learning_rate": 1.0}})
    game = build_forest_game(context.forest(forest_id), 1, 1, ForestParams())
    checkpoint = context.model_checkpoint("forest-policy-m1")
    assert checkpoint is not None
    overshot, _ = refine_policy(load_policy(checkpoint)[0], game, harsh, context)
    worse = exploitability(game, policy_strategy(overshot, game, 1000, 0, POLICY_SYMMETRIES)).total
    assert worse > instant.exploitability  # the premise: this refinement alone would answer worse
    answer = solve_forest(ForestSolveInput(harsh), context)
    assert answer.refinement_kept is False and answer.iterations == 20
    assert answer.exploitability == answer.unrefined_exploitability == instant.exploitability
    assert answer.refined_exploitability == pytest.approx(worse)
    assert answer.defender.samples == instant.defender.samples


def test_a_refinement_trains_and_answers_in_the_policys_views() -> None:
    """The refined net is descended on, and answers with, the mixture of its answers for the same
    `symmetries` views the policy answers in. A step of α = 1e-9 moves nothing, so the refined
    strategy scores as the policy's own in those views (on this forest m = 1 answers 127.4 as it
    lies, 132.5 in eight views), and the descent's own estimate at its start is the one for those
    views (118.9 and 124.5), not the same number for both."""
    forest_id = "00000000-0000-4000-8000-000000000001"
    context = NullContext(
        {forest_id: ForestData("preset", PRESET_TREES, density=generated_density("clusters", UNSEEN_SEED))}
    )
    still = {"steps": 1, "learning_rate": 1e-9, "batch": 32}
    answers = {
        views: solve_forest(
            ForestSolveInput.model_validate(
                {
                    "forest": forest_id,
                    "algorithm": "policy",
                    "model": "forest-policy-m1",
                    "symmetries": views,
                    "refine": still,
                }
            ),
            context,
        )
        for views in (1, 8)
    }
    for answer in answers.values():
        assert answer.refined_exploitability == pytest.approx(answer.unrefined_exploitability, rel=1e-3)
    own = {views: answer.unrefined_exploitability for views, answer in answers.items()}
    start = {views: answer.convergence[0]["grid_exploitability"] for views, answer in answers.items()}
    assert abs(own[8] - own[1]) > 2.0 and abs(start[8] - start[1]) > 2.0
    assert (start[8] > start[1]) == (own[8] > own[1])


def test_policy_training_goes_on_from_a_registered_policy() -> None:
    """`init_model`: `policy.train` starts from the policy's weights, not a fresh net. At α = 1e-9
    one episode leaves them where they were (up to the float16 they are stored as), so the
    registered policy answers as the shipped one does, where a fresh net answers otherwise."""
    context = NullContext()
    tuning = {
        "name": "m1-tuned",
        "init_model": "forest-policy-m1",
        "forests": {"generated": 2, "validation": 1},
        "training": {"episodes": 1, "forests_per_episode": 1, "learning_rate": 1e-9},
    }
    output = train_policy(PolicyTrainInput.model_validate(tuning), context)
    assert output.episodes == 1 and "from forest-policy-m1" in context.models["m1-tuned"][1]["dataset"]
    shipped_checkpoint = context.model_checkpoint("forest-policy-m1")
    assert shipped_checkpoint is not None
    shipped, tuned = load_policy(shipped_checkpoint)[0], load_policy(context.models["m1-tuned"][0])[0]
    assert tuned.pool == shipped.pool == 3  # the start's net, not a fresh one's default
    image = forest_image(next(generated_forests(GENERATED_KINDS, UNSEEN_SEED, 1))[1])
    fresh = seeded(lambda: ForestCNN(1, shipped.pool), 0).widen(1.0)
    with torch.no_grad():
        start_mean, tuned_mean, fresh_mean = (net(image)[0] for net in (shipped, tuned, fresh))
    assert torch.allclose(tuned_mean, start_mean, atol=1e-2)
    assert (fresh_mean - start_mean).abs().max() > 0.1
    for wrong, message in (
        ({"guards": 2}, "guards = 1"),
        ({"params": {"ambush_penalty": 10}}, "ambush_penalty"),
    ):
        with pytest.raises(ValueError, match=message):
            train_policy(PolicyTrainInput.model_validate({**tuning, **wrong}), context)
    with pytest.raises(ValueError, match="not a forest policy"):
        train_policy(PolicyTrainInput.model_validate({**tuning, "init_model": "fqa-eth-ucy"}), context)


class DeletesAForestWhileTraining(NullContext):
    """A context whose user deletes a held-out forest once training has started."""

    def __init__(self, forests: dict[str, ForestData], doomed: str) -> None:
        super().__init__(forests)
        self.doomed = doomed
        self.messages: list[tuple[float, str]] = []

    def progress(self, fraction: float, message: str, metrics: dict[str, float]) -> None:
        self.messages.append((fraction, message))
        if "episode" in message:
            self.forests.pop(self.doomed, None)


def test_held_out_forests_are_read_and_their_rings_searched_before_training() -> None:
    """`validation_uploaded` forests are read before training, as the training forests are, so the
    policy is still scored on one deleted during training and registered; read after training, the
    job would fail. The ring search, most of the held-out cost and independent of the policy, runs
    before training too: a run that trains up to its job's deadline has only the policy's own exact
    scores left for the reserve after it (engine.jobs.context), not 20 rings per forest."""
    forest_id = "00000000-0000-4000-8000-000000000002"
    data = ForestData("preset", PRESET_TREES, density=generated_density("strips", UNSEEN_SEED))
    context = DeletesAForestWhileTraining({forest_id: data}, forest_id)
    request = {
        "name": "held-out-mine",
        "forests": {"generated": 2, "validation": 0, "validation_uploaded": [forest_id]},
        "training": {"episodes": 2, "forests_per_episode": 1},
    }
    output = train_policy(PolicyTrainInput.model_validate(request), context)
    assert forest_id not in context.forests  # the premise: it went during the run
    (row,) = output.validation
    assert (
        row.forest == f"uploaded:{forest_id}" and row.exploitability > 0 and "held-out-mine" in context.models
    )
    assert context.models["held-out-mine"][1]["metrics"][f"validation:uploaded:{forest_id}"][
        "exploitability"
    ] == (row.exploitability)
    messages = [message for _, message in context.messages]
    rings = [index for index, message in enumerate(messages) if message.startswith("best ring")]
    episodes = [index for index, message in enumerate(messages) if message.startswith("episode")]
    assert len(rings) == 1 and episodes and rings[0] < episodes[0]
    assert [message[:18] for message in messages[episodes[-1] + 1 :]] == ["scoring the policy"]
    fractions = [fraction for fraction, _ in context.messages]
    assert fractions == sorted(fractions) and fractions[0] >= 0 and fractions[-1] < 1


class CancelsDuringTheRings(NullContext):
    """A context whose user cancels the job once the first ring search has begun."""

    def __init__(self) -> None:
        super().__init__()
        self.canceled = False
        self.messages: list[str] = []

    def progress(self, fraction: float, message: str, metrics: dict[str, float]) -> None:
        self.messages.append(message)
        self.canceled = self.canceled or message.startswith("best ring")

    def should_stop(self) -> bool:
        return self.canceled


def test_canceling_during_the_held_out_rings_ends_the_job_before_training() -> None:
    """The ring search checks the job's cancellation inside each forest's exact searches, so a
    cancel during it ends the job there: no episode, no model."""
    context = CancelsDuringTheRings()
    request = {"name": "never", "forests": {"generated": 2, "validation": 3}, "training": {"episodes": 5}}
    with pytest.raises(JobCanceledError, match="during a best-response search"):  # within the forest's
        train_policy(PolicyTrainInput.model_validate(request), context)
    assert [message for message in context.messages if message.startswith("best ring")] == [
        context.messages[-1]
    ]  # in the first forest's search, not after 20 rings
    assert not any(message.startswith("episode") for message in context.messages) and not context.models

