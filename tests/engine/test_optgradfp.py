"""OptGradFP and its baselines (dissertation ch. 5): the replay memory, OBU, and what each algorithm
does on games with known answers."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from engine.classic.matrix import ROCK_PAPER_SCISSORS, MatrixGame
from engine.forest.cnn import IMAGE_SIZE, ForestCNN, FreeParameters, LogitNormalPolicy, forest_image
from engine.forest.exploitability import exploitability
from engine.forest.game import ForestGame
from engine.forest.optgradfp import FOREST_SETTINGS
from engine.forest.presets import preset_forest
from engine.game import MixedStrategy, Player
from engine.solvers.exploitability import opponent_best_response_utility
from engine.solvers.optgradfp import MATRIX_SETTINGS, PolicyGradientConfig, PolicyGradientFP
from engine.solvers.policies import SoftmaxPolicy


def softmax_solver(game: MatrixGame, config: PolicyGradientConfig) -> PolicyGradientFP:
    rows, columns = game.shape
    return PolicyGradientFP(game, (lambda: SoftmaxPolicy(rows), lambda: SoftmaxPolicy(columns)), config)


def test_the_replay_memory_keeps_the_last_games_in_order_of_arrival() -> None:
    solver = softmax_solver(MatrixGame(ROCK_PAPER_SCISSORS), PolicyGradientConfig(samples=4, memory=6))
    for start in (0, 4, 8):  # 12 games through a memory of 6
        games = torch.arange(start, start + 4)
        solver._store((games, games + 100))
    assert solver.stored == 6
    defender, attacker = solver.memory
    assert defender is not None and attacker is not None
    assert sorted(defender.tolist()) == list(range(6, 12))  # the oldest six were overwritten
    assert sorted(attacker.tolist()) == list(range(106, 112))


def test_obu_of_a_pure_rps_strategy_is_one_and_of_the_uniform_mix_at_most_one() -> None:
    game = MatrixGame(ROCK_PAPER_SCISSORS)
    rock = game.mixed(torch.tensor([1.0, 0.0, 0.0]), Player.DEFENDER)
    assert opponent_best_response_utility(game, rock) == pytest.approx(1.0)  # paper, among 25 random tries
    uniform = game.mixed(torch.full((3,), 1 / 3), Player.DEFENDER)
    assert opponent_best_response_utility(game, uniform) <= 1.0


def test_obu_is_a_lower_bound_of_the_exact_forest_exploitability() -> None:
    game = ForestGame(preset_forest("F1"), guards=2, lumberjacks=2)
    generator = torch.Generator().manual_seed(3)
    ring = torch.stack(
        (torch.full((500, 2), 0.3, dtype=torch.float64), 6.283 * torch.rand(500, 2, generator=generator)), -1
    )
    obu = opponent_best_response_utility(game, MixedStrategy(ring), k=25, generator=generator)
    assert 0 < obu <= exploitability(game, ring).total


def test_optgradfp_finds_a_dominant_strategy_on_both_sides() -> None:
    game = MatrixGame([[1.0, 2.0], [0.0, 0.5]])  # row 0 dominates; against it, column 0 is best
    solver = softmax_solver(game, MATRIX_SETTINGS["optgradfp"])
    solver.train()
    defender, attacker = solver.strategy()
    assert float(defender.probabilities[0]) > 0.9 and float(attacker.probabilities[0]) > 0.9
    average = solver.average_probabilities()
    assert average is not None and float(average[0][0]) > 0.7


@pytest.mark.slow
def test_ca_oscillates_on_rps_while_its_average_approaches_uniform() -> None:
    """Cournot adjustment best-responds to the opponent's current policy: its iterates cycle round
    the pure strategies (Fig. 5.3a), and only their average comes near (1/3, 1/3, 1/3)."""
    solver = softmax_solver(MatrixGame(ROCK_PAPER_SCISSORS), replace(MATRIX_SETTINGS["ca"], episodes=300))
    iterates = []
    for _ in range(solver.config.episodes):
        solver.step()
        iterates.append(solver.policies[0].probabilities().detach())  # type: ignore[attr-defined]
    late = torch.stack(iterates[150:])  # [150, 3]
    assert float((late.amax(0) - late.amin(0)).min()) > 0.5  # every action's probability swings widely
    average = solver.average_probabilities()
    assert average is not None and float((average[0] - 1 / 3).abs().max()) < 0.05


def test_the_policy_network_maps_a_forest_image_to_logit_normal_parameters() -> None:
    game = ForestGame(preset_forest("F3"), guards=3, lumberjacks=3)
    image = forest_image(game.forest)
    assert image.shape == (1, 1, IMAGE_SIZE, IMAGE_SIZE) and float(image.max()) == pytest.approx(1.0)
    mean, deviation = ForestCNN(3)(image)
    assert mean.shape == deviation.shape == (1, 3, 2) and float(deviation.detach().min()) >= 0.1
    actions, log_prob = LogitNormalPolicy(ForestCNN(3), image).sample(7, torch.Generator().manual_seed(0))
    assert actions.shape == (7, 3, 2) and log_prob.shape == (7,) and log_prob.requires_grad
    assert bool((actions[..., 0] >= 0).all() and (actions[..., 0] <= 1).all())
    assert bool((actions[..., 1] >= 0).all() and (actions[..., 1] <= 6.2832).all())


def test_optgradfp_lowers_the_exact_exploitability_of_a_random_defender_policy() -> None:
    game = ForestGame(preset_forest("F1"))
    image = forest_image(game.forest)
    config = replace(FOREST_SETTINGS["optgradfp"], learning_rate=0.3)
    solver = PolicyGradientFP(
        game,
        (
            lambda: LogitNormalPolicy(FreeParameters(1), image),
            lambda: LogitNormalPolicy(FreeParameters(1), image),
        ),
        config,
    )
    before = exploitability(game, solver.strategy()[0].samples).total
    for _ in range(config.episodes):
        metrics = solver.step()
    after = exploitability(game, solver.strategy()[0].samples).total
    assert after < 0.9 * before and metrics["obu"] < before
