"""Adversarial coverage: the exploitability evaluator against independent brute force, and DeepFP
(§7.2.6) against a random defender and DeepFP's own brnet (Table 7.2's order)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
import torch

from engine.coverage.deepfp import CoverageDeepFP, CoverageDeepFPConfig, coverage_deepfp_solver
from engine.coverage.exploitability import exploitability
from engine.coverage.field import CoverageForest, Grid
from engine.coverage.game import AdversarialCoverageGame
from engine.coverage.rewards import CoverageParams
from engine.game import Player
from engine.solvers.base import Budget, CanceledError, Solver, run
from tests.engine.coverage_fixtures import SHAPE, random_drones, two_clusters

PARAMS = CoverageParams()


# --- an independent reference: numpy, closed forms written out again ------------------------------


def lens_np(d: np.ndarray, r1: np.ndarray, r2: float) -> np.ndarray:
    """Area of the intersection of discs of radii r1, r2 at distance d (the textbook formula)."""
    d, r1 = np.broadcast_arrays(d, r1)
    area = np.zeros(d.shape)
    nested = d <= np.abs(r1 - r2)
    area[nested] = math.pi * np.minimum(r1, r2)[nested] ** 2
    part = (d < r1 + r2) & ~nested
    dp, rp = d[part], r1[part]
    a = np.arccos(np.clip((dp**2 + rp**2 - r2**2) / (2 * dp * rp), -1, 1))
    b = np.arccos(np.clip((dp**2 + r2**2 - rp**2) / (2 * dp * r2), -1, 1))
    kite = (-dp + rp + r2) * (dp + rp - r2) * (dp - rp + r2) * (dp + rp + r2)
    area[part] = rp**2 * a + r2**2 * b - 0.5 * np.sqrt(np.clip(kite, 0, None))
    return area


def reference_values(forest: CoverageForest, drones: np.ndarray, points: np.ndarray) -> np.ndarray:
    """E over drone samples [S, m, 3] of one lumberjack's score at each point [C, 2], by brute force."""
    anchors, mass = (t.numpy() for t in forest.active)
    chop = np.concatenate(
        [
            ((((part[:, None, :] - anchors[None]) ** 2).sum(-1) <= PARAMS.chop_radius**2) @ mass)
            for part in np.array_split(points, max(1, len(points) // 2000))
        ]
    )
    chop *= PARAMS.chop_value
    k, h_opt = PARAMS.quality_sharpness, PARAMS.optimal_height
    h = np.maximum(drones[..., 2], 1e-9)  # [S, m]
    quality = np.exp(k * (h_opt - h)) * (h / h_opt) ** (k * h_opt)
    distance = np.linalg.norm(points[None, None] - drones[:, :, None, :2], axis=-1)  # [S, m, C]
    overlap = lens_np(distance, (h * PARAMS.tan_view)[..., None], PARAMS.chop_radius)
    caught = quality[..., None] * (
        1 - np.exp(-PARAMS.capture_rate * overlap / (math.pi * PARAMS.chop_radius**2))
    )
    escape = (1 - caught).prod(axis=1).mean(axis=0)  # [C]
    return chop * (2 * escape - 1)


def lattice(count: int) -> np.ndarray:
    ticks = -1 + (np.arange(count) + 0.5) * (2 / count)
    x, y = np.meshgrid(ticks, ticks)
    return np.stack([x.ravel(), y.ravel()], axis=1)


# --- exploitability ---------------------------------------------------------------------------------


@pytest.mark.parametrize("m", [1, 2])
def test_the_grid_exploitability_matches_a_brute_force_fine_grid(m: int) -> None:
    """Both are lower bounds on the true maximum (the value jumps wherever a bin's trees cross the disc
    edge), so the search must find at least what a 4× finer brute-force lattice finds, and what it
    reports must be what its point earns by the reference's own arithmetic."""
    forest = two_clusters(50)
    game = AdversarialCoverageGame(forest, m, 2)
    drones = random_drones(10, m, seed=10 + m, low=0.1, high=0.4)
    drones[:, 0, :2] = torch.tensor([0.35, 0.2])  # the first drone guards the dense cluster
    response = exploitability(game, drones, bins=40)
    reference = reference_values(forest, drones.numpy(), lattice(160))  # spacing 1/80
    best = float(reference.max())
    assert best > 50  # the test means something: a lumberjack scores
    assert response.total == pytest.approx(2 * response.value)
    assert best * 0.995 <= response.value <= best * 1.1
    again = reference_values(forest, drones.numpy(), np.array([response.point]))[0]
    assert response.value == pytest.approx(again, rel=1e-9)
    assert response.action == [response.point, response.point]


def test_a_defender_that_sees_nothing_is_exploited_at_n_times_the_best_chop_value() -> None:
    forest = two_clusters(50)
    game = AdversarialCoverageGame(forest, 2, 3)
    blind = torch.zeros(4, 2, 3, dtype=torch.float64)  # on the ground: P_H(0) = 0, nobody is caught
    blind[:, :, :2] = torch.tensor([0.35, 0.2])
    response = exploitability(game, blind, bins=50)
    # κ × the most trees a disc of radius R_L holds, by brute force over a lattice 4× finer
    anchors, mass = (t.numpy() for t in forest.active)

    def trees_within(points: np.ndarray) -> np.ndarray:
        return np.concatenate(
            [
                (((part[:, None] - anchors[None]) ** 2).sum(-1) <= PARAMS.chop_radius**2) @ mass
                for part in np.array_split(points, max(1, len(points) // 2000))
            ]
        )

    best_chop = PARAMS.chop_value * float(trees_within(lattice(200)).max())
    assert best_chop * 0.999 <= response.value <= best_chop * 1.02
    assert response.total == pytest.approx(3 * response.value)
    assert response.value == pytest.approx(PARAMS.chop_value * trees_within(np.array([response.point]))[0])


def test_exploitability_is_zero_when_every_tree_is_guarded() -> None:
    """A lumberjack can always stand where no tree is (scoring 0), so ε ≥ 0 even when every disc with
    trees in it is caught more often than not."""
    patch = shapely.Point(0, 0).buffer(0.05)
    forest = CoverageForest.uniform(patch, 1000.0, Grid(100))
    game = AdversarialCoverageGame(forest, 4, 2)
    guards = torch.tensor([[[0.0, 0.0, 0.3]] * 4], dtype=torch.float64)  # [1, 4, 3]
    response = exploitability(game, guards, bins=50)
    assert response.total == 0.0
    # and where trees are, the lumberjack loses: the zero is the treeless point, not a lucky draw
    near = reference_values(forest, guards.numpy(), np.array([[0.0, 0.0], [0.1, 0.05]]))
    assert (near < 0).all()
    unguarded = exploitability(game, guards.clone().index_fill_(2, torch.tensor([2]), 0.0), bins=50)
    assert unguarded.total > 0


def test_gradient_restarts_do_not_beat_the_grid() -> None:
    forest = two_clusters(100)
    game = AdversarialCoverageGame(forest, 2, 2)
    drones = random_drones(40, 2, seed=5, low=0.1, high=0.4)
    response = exploitability(game, drones, method="both", bins=50, gradient_steps=150)
    assert response.grid_total is not None and response.gradient_total is not None
    assert response.gradient_total <= response.grid_total * 1.01
    assert response.gradient_total >= 0.5 * response.grid_total  # the ascent does climb
    assert response.total == max(response.grid_total, response.gradient_total)
    assert len(response.gradient_action) == 2


def test_the_search_can_be_canceled() -> None:
    game = AdversarialCoverageGame(two_clusters(60), 1, 1)
    with pytest.raises(CanceledError):
        exploitability(game, random_drones(20, 1, seed=0), should_stop=lambda: True)


# --- DeepFP --------------------------------------------------------------------------------------


def solve(game: AdversarialCoverageGame, **settings: object) -> tuple[Solver, float]:
    """A small budget: 20 iterations × 30 inner steps, at lr 0.003 (the thesis's 0.001 is for 1000 × 100)."""
    budget = {"iterations": 20, "inner_steps": 30, "learning_rate": 3e-3, "evaluate_every": 0}
    config = CoverageDeepFPConfig(**{**budget, **settings})  # type: ignore[arg-type]
    solver = coverage_deepfp_solver(game, config)
    run(solver, Budget(max_iterations=config.iterations))
    defender, _ = solver.strategy()
    return solver, exploitability(game, defender.samples, bins=40).total


def twin_clusters() -> CoverageForest:
    """Two equal dense clusters far apart: a gradient best response cannot jump from one to the
    other (Fig. 7.3), a population's fresh members can."""
    grid = Grid(50)
    centres = grid.centres
    density = (
        torch.exp(-(centres - torch.tensor([0.45, 0.3])).square().sum(-1) / 0.02)
        + torch.exp(-(centres - torch.tensor([-0.45, -0.4])).square().sum(-1) / 0.02)
        + 0.05
    )
    return CoverageForest.from_grid(SHAPE, density, 20_000.0, grid)


@pytest.mark.slow
@pytest.mark.parametrize("m", [1, 2])
def test_pop4_is_less_exploitable_than_a_random_defender_and_than_brnet(m: int) -> None:
    """Table 7.2's order (diff+pop4 < diff+brnet) at a budget 1/170 of the thesis's. Seeds 0–3 gave
    pop4 82–108 vs brnet 176–210 (m = 1) and 93–228 vs 323–419 (m = 2); a random defender ~195, ~360."""
    game = AdversarialCoverageGame(twin_clusters(), m, m)
    uniform = game.sample_actions(Player.DEFENDER, 200, torch.Generator().manual_seed(0))
    random_epsilon = exploitability(game, uniform, bins=40).total
    _, pop4 = solve(game, best_response="pop", population=4)
    _, brnet = solve(game, best_response="brnet")
    assert pop4 < 0.8 * random_epsilon
    assert pop4 < 0.8 * brnet


def test_one_iteration_stores_one_game_and_keeps_the_best_half_of_the_population() -> None:
    game = AdversarialCoverageGame(two_clusters(50), 2, 2)
    solver = CoverageDeepFP(game, CoverageDeepFPConfig(iterations=5, inner_steps=3, population=4))
    before = {player: solver.populations[player].actions.clone() for player in Player}
    metrics = solver.step()
    assert solver.memory.size == 1
    assert set(metrics) >= {"reward_defender", "reward_attacker", "attacker_br_value", "defender_br_value"}
    assert metrics["reward_defender"] == -metrics["reward_attacker"]
    for player in Player:
        population = solver.populations[player]
        fresh = population.steps == 0  # re-initialised: no Adam step yet
        assert int(fresh.sum()) == 2
        assert not bool(fresh[solver.played[player]])  # the played member is a kept one
        assert not torch.equal(population.actions[fresh], before[player][fresh])
    run(solver, Budget(max_iterations=4))
    defender, attacker = solver.strategy()
    assert defender.samples.shape == (5, 2, 3) and attacker.samples.shape == (5, 2, 2)
    assert bool((defender.samples[..., 2] >= 0).all()) and bool((defender.samples.abs() <= 1).all())


def test_the_same_seed_gives_the_same_solve() -> None:
    game = AdversarialCoverageGame(two_clusters(40), 1, 1)
    state = torch.random.get_rng_state()
    first, _ = solve(game, iterations=4, inner_steps=3, best_response="brnet")
    assert torch.equal(torch.random.get_rng_state(), state)  # torch's global generator is left alone
    second, _ = solve(game, iterations=4, inner_steps=3, best_response="brnet")
    assert torch.equal(first.strategy()[0].samples, second.strategy()[0].samples)


def test_the_learned_reward_model_fits_the_games_it_is_trained_on() -> None:
    game = AdversarialCoverageGame(two_clusters(40), 1, 1)
    solver, epsilon = solve(
        game, iterations=6, inner_steps=3, reward_model="nn", model_pretrain_steps=300, model_steps=5
    )
    assert isinstance(solver, CoverageDeepFP) and solver.model is not None
    scale = solver.model.scale
    assert solver.model_error < (0.3 * scale) ** 2  # rms error under 30% of the reward scale
    assert epsilon >= 0


def test_the_config_rejects_what_it_cannot_run() -> None:
    for bad in ({"population": 0}, {"best_response": "gradient"}, {"reward_model": "gnn"}, {"iterations": 0}):
        with pytest.raises(ValueError):
            CoverageDeepFPConfig(**bad)  # type: ignore[arg-type]
    service = CoverageDeepFPConfig.service()
    assert service.iterations * service.inner_steps < 1000 * 100
