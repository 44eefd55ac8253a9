"""DeepFP (Algorithm 2) and the forest oracle (Algorithm 3) against known answers."""

from __future__ import annotations

import math
from typing import TypeVar

import pytest
import torch

from engine.classic.continuous import ConcaveConvexGame, CournotGame
from engine.classic.jobs import continuous_deepfp_solver
from engine.forest.baselines import best_ring
from engine.forest.deepfp import forest_deepfp_solver
from engine.forest.dlp import DLPConfig, DLPSolver
from engine.forest.double_oracle import DoubleOracleConfig, ForestDoubleOracle
from engine.forest.exploitability import (
    exploitability,
    frequencies,
    guard_values,
    polar_grid,
    stop_values,
)
from engine.forest.game import TWO_PI, Forest, ForestGame, path_distance_sq, polar_to_cartesian
from engine.forest.jobs.algorithms import deepfp_exact_fraction
from engine.forest.oracle import ForestAttackerOracle, ForestDefenderOracle, ForestGuardTally
from engine.forest.presets import generated_forest, preset_forest
from engine.forest.reweight import least_exploitable_mix
from engine.game import Player
from engine.solvers.base import Budget, run
from engine.solvers.deepfp import BeliefMemory, DeepFPConfig, DeepFPSolver, ExactOracle
from engine.solvers.deepfp_nets import ScalarCodec
from engine.solvers.lp import solve_zero_sum
from schemas.forests import DeepFPParams

TallyOracle = TypeVar("TallyOracle", ForestAttackerOracle, ForestGuardTally)


def solve(game, best_responses: tuple[str, str], games: int, seed: int = 0) -> tuple[float, float]:
    solver = continuous_deepfp_solver(game, best_responses, games, seed)
    run(solver, Budget(max_iterations=games))
    defender, attacker = solver.strategy()
    return float(defender.mean()), float(attacker.mean())


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_concave_convex_with_both_players_on_networks_reaches_the_equilibrium(seed: int) -> None:
    x, y = solve(ConcaveConvexGame(), ("network", "network"), 3000, seed)
    assert math.dist((x, y), (1 / 3, 5 / 6)) < 0.05


@pytest.mark.slow
def test_concave_convex_with_one_oracle_reaches_the_equilibrium() -> None:
    x, y = solve(ConcaveConvexGame(), ("oracle", "network"), 3000)
    assert math.dist((x, y), (1 / 3, 5 / 6)) < 0.05


def test_concave_convex_with_both_oracles_is_fictitious_play() -> None:
    x, y = solve(ConcaveConvexGame(), ("oracle", "oracle"), 3000)
    assert math.dist((x, y), (1 / 3, 5 / 6)) < 0.01


@pytest.mark.slow
@pytest.mark.parametrize("best_responses", [("network", "network"), ("network", "oracle")])
def test_cournot_on_networks_reaches_one_third(best_responses: tuple[str, str]) -> None:
    q_1, q_2 = solve(CournotGame(a=2.0, c=1.0), best_responses, 3000)
    assert abs(q_1 - 1 / 3) < 0.05 and abs(q_2 - 1 / 3) < 0.05


def test_cournot_parameters_move_the_equilibrium() -> None:
    q_1, q_2 = solve(CournotGame(a=4.0, c=1.0), ("oracle", "oracle"), 2000)
    assert q_1 == pytest.approx(1.0, abs=0.01) and q_2 == pytest.approx(1.0, abs=0.01)


def test_memory_keeps_the_most_recent_games_in_order() -> None:
    memory = BeliefMemory(3, ((), ()))
    for game in range(5):
        memory.store(torch.tensor(float(game)), torch.tensor(-float(game)), torch.zeros(2))
    assert memory.belief(Player.DEFENDER).tolist() == [2.0, 3.0, 4.0]
    assert memory.belief(Player.ATTACKER).tolist() == [-2.0, -3.0, -4.0]
    assert DeepFPConfig(max_games=1000, memory_fraction=0.01).memory_size == 10


def uniform_game(guards: int, trees: int = 20_000) -> ForestGame:
    generator = torch.Generator().manual_seed(0)
    radius = torch.rand(trees, generator=generator, dtype=torch.float64).sqrt() * 0.999
    angle = TWO_PI * torch.rand(trees, generator=generator, dtype=torch.float64)
    points = torch.stack((radius * torch.cos(angle), radius * torch.sin(angle)), -1)
    return ForestGame(Forest.from_trees(points), guards=guards, lumberjacks=1)


def caught(game: ForestGame, guards: torch.Tensor, stops: torch.Tensor) -> torch.Tensor:
    """[L] whether any guard [m, 2] ambushes each stop [L, 2] (the game's exact test)."""
    gx, gy = guards[:, 0] * torch.cos(guards[:, 1]), guards[:, 0] * torch.sin(guards[:, 1])
    rho, phi = stops[:, 0], stops[:, 1]
    distance_sq = path_distance_sq(gx[:, None], gy[:, None], rho, torch.cos(phi), torch.sin(phi))
    return (distance_sq <= game.guard_radius**2 + 1e-12).any(0)


def test_oracle_catches_lumberjacks_on_one_ray_with_one_guard() -> None:
    game = uniform_game(guards=1)
    stops = torch.tensor([[0.2, 1.0], [0.5, 1.0], [0.8, 1.05]], dtype=torch.float64)
    guards = ForestDefenderOracle(game).allocate(stops)
    assert caught(game, guards, stops).all()


def test_oracle_spends_one_guard_per_far_apart_lumberjack() -> None:
    game = uniform_game(guards=3)
    stops = torch.tensor([[0.3, 0.0], [0.3, 2.1], [0.3, 4.2]], dtype=torch.float64)
    guards = ForestDefenderOracle(game).allocate(stops)
    assert guards.shape == (3, 2) and caught(game, guards, stops).all()
    assert (guards[:, 0] <= 1).all()


def test_oracle_prefers_the_heavier_group() -> None:
    # two lumberjacks share a ray at angle 0, a single one stands at angle π: the guard takes the pair
    game = uniform_game(guards=1)
    stops = torch.tensor([[0.4, 0.0], [0.6, 0.02], [0.5, math.pi]], dtype=torch.float64)
    guards = ForestDefenderOracle(game).allocate(stops)
    assert caught(game, guards, stops).tolist() == [True, True, False]


def test_oracle_weights_lumberjacks_by_the_trees_they_would_cut() -> None:
    trees = torch.tensor([[0.5, 0.0]] * 200 + [[-0.5, 0.0]] * 10, dtype=torch.float64)
    game = ForestGame(Forest.from_trees(trees), guards=1, lumberjacks=1)
    stops = torch.tensor([[0.5, math.pi], [0.5, 0.0]], dtype=torch.float64)
    guards = ForestDefenderOracle(game).allocate(stops)
    assert caught(game, guards, stops).tolist() == [False, True]


def test_surrogate_reward_matches_the_game_away_from_the_ambush_boundary() -> None:
    game = ForestGame(preset_forest("F1"), guards=2, lumberjacks=3)
    generator = torch.Generator().manual_seed(0)
    u_defender = game.sample_actions(Player.DEFENDER, 4000, generator)
    u_attacker = game.sample_actions(Player.ATTACKER, 4000, generator)
    hard = game.lumberjack_scores(u_defender, u_attacker)
    gx = (u_defender[..., 0] * torch.cos(u_defender[..., 1]))[:, :, None]
    gy = (u_defender[..., 0] * torch.sin(u_defender[..., 1]))[:, :, None]
    rho, phi = u_attacker[..., 0][:, None], u_attacker[..., 1][:, None]
    distance = path_distance_sq(gx, gy, rho, torch.cos(phi), torch.sin(phi)).clamp(min=0).sqrt()
    clear = ((distance - game.guard_radius).abs() > 0.05).all(-1).all(-1)  # [B]
    soft = game.surrogate_reward(u_defender[clear], u_attacker[clear])[1]
    assert clear.sum() > 500
    # 0.05 from the boundary is 5 softness widths: each guard's soft catch is within 0.7% of 0 or 1,
    # so a lumberjack's score is off by at most 2 guards × 0.7% of its swing chop + r_pen
    stops = torch.stack((rho * torch.cos(phi), rho * torch.sin(phi)), -1)[clear, 0]  # [B, n, 2]
    swing = (game.chop(stops) + game.ambush_penalty).sum(-1)  # [B]
    assert ((soft - hard[clear].sum(-1)).abs() <= 0.014 * swing).all()
    # its gradient in the attacker's action is the finite difference's (trees and guards both count)
    single = ForestGame(preset_forest("F1"))
    guard = torch.tensor([[[0.45, 0.5]]], dtype=torch.float64)
    stop = torch.tensor([[[0.5, 0.3]]], dtype=torch.float64, requires_grad=True)
    single.surrogate_reward(guard, stop)[1].sum().backward()
    assert stop.grad is not None and stop.grad.abs().sum() > 1
    for axis in (0, 1):
        step = torch.zeros(1, 1, 2, dtype=torch.float64)
        step[..., axis] = 1e-4
        ahead = single.surrogate_reward(guard, stop.detach() + step)[1]
        behind = single.surrogate_reward(guard, stop.detach() - step)[1]
        assert float((ahead - behind) / 2e-4) == pytest.approx(float(stop.grad[0, 0, axis]), rel=0.05)


@pytest.mark.slow
@pytest.mark.timeout(900)  # 100–250 s of real DeepFP games; the default 300 s bites on a loaded machine
def test_deepfp_on_the_forest_comes_near_the_lp_in_a_few_thousand_games() -> None:
    game = ForestGame(preset_forest("F1"))
    config = DeepFPConfig(max_games=3000, reward_model="surrogate")
    solver = forest_deepfp_solver(game, config, evaluate_every=1500)
    run(solver, Budget(max_iterations=3000))
    defender, attacker = solver.strategy()
    assert defender.samples.shape == (3000, 1, 2) and attacker.samples.shape == (3000, 1, 2)
    epsilon = exploitability(game, defender.thinned(2000).samples).total
    lp = DLPSolver(game, DLPConfig(samples=2000))
    lp.step()
    assert -lp.value <= epsilon < 1.2 * exploitability(game, lp.strategy()[0].samples).total
    assert [point.games for point in solver.history] == [1500, 3000]
    assert solver.history[-1].metrics["exploitability"] == pytest.approx(epsilon, rel=0.05)
    assert solver.timings.oracle > 0 and solver.timings.br_networks > 0


@pytest.mark.slow
def test_deepfp_with_the_learned_game_model_trains_it() -> None:
    game = ForestGame(preset_forest("F2"), guards=2, lumberjacks=2)
    config = DeepFPConfig(max_games=200, reward_model="learned", model_pretrain_steps=100)
    solver = forest_deepfp_solver(game, config)
    run(solver, Budget(max_iterations=200))
    rewards = solver.memory.rewards[: solver.memory.size, 1]
    assert solver.model is not None and math.isfinite(solver.model_error)
    assert solver.model_error < float(rewards.var()) * 3  # learned something of the reward's spread


def observed(
    oracle: TallyOracle, belief: torch.Tensor, game: ForestGame, generator: torch.Generator
) -> TallyOracle:
    """`oracle` after the memory's churn: `belief` [N, k, 2] stored, then 5 other random actions of
    the same player stored and dropped again, so the tally must end where `belief` alone puts it."""
    for action in belief:
        oracle.observe(action, 1.0)
    player = Player.DEFENDER if isinstance(oracle, ForestAttackerOracle) else Player.ATTACKER
    passing = game.sample_actions(player, 5, generator)
    for sign in (1.0, -1.0):
        for action in passing:
            oracle.observe(action, sign)
    return oracle


def test_the_attacker_oracle_tallies_the_belief_exactly() -> None:
    game = ForestGame(preset_forest("F3"), guards=2, lumberjacks=3)
    generator = torch.Generator().manual_seed(0)
    guards = game.sample_actions(Player.DEFENDER, 50, generator)  # [50, 2, 2]
    oracle = observed(ForestAttackerOracle(game, radial=21, angular=72), guards, game, generator)
    expected = stop_values(game, guards, oracle.stops)  # [C] the exact evaluator on the same grid
    assert torch.allclose(oracle.values(), expected, atol=1e-9)
    response = oracle.respond(guards, generator)
    assert response.shape == (3, 2) and bool((response == response[0]).all())  # separable: one stop
    assert float(stop_values(game, guards, response[:1])[0]) == pytest.approx(float(expected.max()))
    fresh = ForestAttackerOracle(game, radial=21, angular=72)  # standalone: tallies the given belief
    assert torch.equal(fresh.respond(guards, generator), response)
    other = guards[:10]  # a belief of another size rebuilds the tally rather than answering the old one
    fresh.respond(other, generator)
    assert torch.allclose(fresh.values(), stop_values(game, other, fresh.stops), atol=1e-9)


@pytest.mark.parametrize("grid", [(201, 720), (21, 72)])
def test_the_attacker_oracle_tests_only_stops_a_guard_reaches_and_misses_none(grid: tuple[int, int]) -> None:
    """Each guard's window of stops holds every stop of the grid it catches: guards in the centre
    (within R_g, every angle), at R_g and a hair beyond it (the game's x² + y² may round such a
    guard inside), by the rim, across angle 0 = 2π, outside [0, 2π), at negative radii."""
    game = uniform_game(guards=1)
    oracle = ForestAttackerOracle(game, *grid)
    generator = torch.Generator().manual_seed(1)
    reach = math.sqrt(0.1**2 + 1e-12)
    hairs = [math.nextafter(reach, 1.0), reach + 5e-13, 0.1 + 1e-12]
    awkward = [(0.0, 0.0), (0.05, 3.0), (0.1, 1.0), (0.1 + 1e-9, 6.28), (0.3, 0.0), (0.3, TWO_PI - 1e-4),
               (0.55, -0.2), (0.7, 7.0), (1.0, 2.0), (0.999, 4.4), (-0.3, 1.0), (-0.05, 2.0),
               (0.4, 1e15), *[(hair, 0.0785 + 0.31 * k) for hair in hairs for k in range(20)]]  # fmt: skip
    drawn = torch.rand(200, 2, generator=generator, dtype=torch.float64) * torch.tensor([1.0, TWO_PI])
    guards = torch.cat((torch.tensor(awkward, dtype=torch.float64), drawn))  # [G, 2]

    def catches(guards: torch.Tensor) -> torch.Tensor:  # [C]: the window's rows, none beyond them
        near = oracle._catches(guards).reshape(-1)
        return torch.cat((near, torch.zeros(oracle.stops.shape[0] - near.shape[0], dtype=torch.bool)))

    for guard in guards:
        assert torch.equal(catches(guard[None]), caught(game, guard[None], oracle.stops))
    pair = guards[3:5]  # two guards: the union
    assert torch.equal(catches(pair), caught(game, pair, oracle.stops))


def test_the_guard_tally_answers_the_whole_belief_exactly() -> None:
    game = ForestGame(preset_forest("F3"), guards=1, lumberjacks=2)
    generator = torch.Generator().manual_seed(0)
    attacker = game.sample_actions(Player.ATTACKER, 50, generator)  # [50, 2, 2]
    tally = observed(ForestGuardTally(game, radial=21, angular=72), attacker, game, generator)
    response = tally.respond(attacker, generator)  # [1, 2]
    values = guard_values(game, attacker, tally.positions)  # [G] the exact evaluator on the same grid
    assert response.shape == (1, 2)
    assert float(guard_values(game, attacker, response)[0]) == pytest.approx(float(values.max()), abs=1e-9)
    # the same in the game's own reward, one game per stored action
    r_defender = game.reward(response.unsqueeze(0).expand(50, -1, -1), attacker)[0]
    assert float(r_defender.mean()) == pytest.approx(float(values.max()), abs=1e-9)
    fresh = ForestGuardTally(game, radial=21, angular=72)  # standalone: tallies the given belief
    assert torch.equal(fresh.respond(attacker, generator), response)


def best_pair_value(game: ForestGame, attacker: torch.Tensor, positions: torch.Tensor) -> float:
    """E[r_D] of the best two-guard placement on `positions` against `attacker` [N, n, 2], by brute
    force over every pair (an independent reference for the greedy tally)."""
    stops = attacker.reshape(-1, 2).double()  # [L, 2]
    worth = game.chop(polar_to_cartesian(stops)) + game.ambush_penalty  # [L]
    xy = polar_to_cartesian(positions)  # [G, 2]
    distance_sq = path_distance_sq(
        xy[:, 0, None], xy[:, 1, None], stops[:, 0], torch.cos(stops[:, 1]), torch.sin(stops[:, 1])
    )  # [G, L]
    covers = game.ambushes(distance_sq).double()  # [G, L]
    single = covers @ worth  # [G]
    both = (covers * worth) @ covers.T  # [G, G] weight caught by both guards of a pair
    swing = float((single[:, None] + single[None, :] - both).max())  # the best pair's catches
    uncaught = -float(game.chop(polar_to_cartesian(stops)).sum())  # E[r_D] with no guard, times N
    return (uncaught + swing) / attacker.shape[0]


def test_the_guard_tally_places_several_guards_near_the_best_pair() -> None:
    """m = 2: no exact response is known, but on a small grid the best pair can be brute-forced; the
    greedy tally (with its local moves) must come within 2% of its swing on random beliefs, and its
    own bookkeeping must agree with the game's reward for the placement it returns."""
    game = ForestGame(preset_forest("F3"), guards=2, lumberjacks=2)
    generator = torch.Generator().manual_seed(3)
    for _ in range(3):
        attacker = game.sample_actions(Player.ATTACKER, 40, generator)  # [40, 2, 2]
        tally = observed(ForestGuardTally(game, radial=21, angular=72), attacker, game, generator)
        guards = tally.respond(attacker, generator)  # [2, 2]
        assert guards.shape == (2, 2)
        r_defender = float(game.reward(guards.unsqueeze(0).expand(40, -1, -1), attacker)[0].mean())
        best = best_pair_value(game, attacker, tally.positions)
        assert r_defender <= best + 1e-9
        no_guard = float(-game.chop(polar_to_cartesian(attacker.double())).sum(-1).mean())
        assert r_defender - no_guard >= 0.98 * (best - no_guard)
        fresh = ForestGuardTally(game, radial=21, angular=72)  # standalone, no churn: the same answer
        assert torch.equal(fresh.respond(attacker, generator), guards)


def test_the_several_guard_tally_forgets_what_a_bounded_memory_drops() -> None:
    """m = 2: 700 actions stored (1400 distinct stops), 600 dropped again, as a bounded memory does;
    the tally compacts its stops on the way and must answer as one built from the 100 left."""
    game = ForestGame(preset_forest("F3"), guards=2, lumberjacks=2)
    generator = torch.Generator().manual_seed(5)
    stored = game.sample_actions(Player.ATTACKER, 700, generator).double()  # [700, 2, 2]
    tally = ForestGuardTally(game, radial=21, angular=72)
    for action in stored:
        tally.observe(action, 1.0)
    for action in stored[:600]:
        tally.observe(action, -1.0)
    assert tally._size < 1400  # compacted (more than 1024 stops, most of them gone)
    kept = stored[600:]
    answers = [
        oracle.respond(kept, generator) for oracle in (tally, ForestGuardTally(game, radial=21, angular=72))
    ]
    values = [
        float(game.reward(guards.unsqueeze(0).expand(100, -1, -1), kept)[0].mean()) for guards in answers
    ]
    assert values[0] == pytest.approx(values[1], abs=1e-9)


def test_the_guard_tally_splits_guards_between_far_apart_groups() -> None:
    # three lumberjacks on one ray, two on the opposite one: the pair guards both rays, not one twice
    game = ForestGame(uniform_game(guards=2).forest, guards=2, lumberjacks=5)
    action = torch.tensor([[0.5, 0.0]] * 3 + [[0.5, math.pi]] * 2, dtype=torch.float64)  # [5, 2]
    guards = ForestGuardTally(game).respond(action.unsqueeze(0), torch.Generator())
    assert caught(game, guards, action).all()


def test_the_guard_tally_picks_a_guard_that_catches_once_stored_in_float32() -> None:
    # Grid stops and grid guards are often exactly R_g apart; DeepFP stores actions in float32, so
    # a guard on the capture set's edge could lose the catch it was chosen for (seen on F5: fictitious
    # play then froze on 11 guard positions, ε_D 369.9 against the equilibrium's 248)
    game = ForestGame(preset_forest("F5"))
    stops = polar_grid(101, 360)
    generator = torch.Generator().manual_seed(1)
    picks = stops[torch.randint(stops.shape[0], (40,), generator=generator)].float().double()  # [40, 2]
    for stop in picks:
        belief = stop.view(1, 1, 2)
        guard = ForestGuardTally(game).respond(belief, generator).float().double()  # as stored and played
        assert float(game.reward(guard.unsqueeze(0), belief)[0][0]) == game.ambush_penalty  # caught


@pytest.mark.slow
@pytest.mark.timeout(900)  # ~40 s of games; more on a loaded machine
def test_exact_fictitious_play_beats_the_thesis_deepfp_on_a_clustered_forest() -> None:
    """G3 (five clusters), m = n = 1, 3000 games: the thesis's DeepFP (the attacker's network,
    Algorithm 3 on 3 sampled actions) stalls far from the equilibrium; the service's default (exact
    best responses on both sides, `exact_fraction` 1 and the guard tally) comes within 10% of the
    certified optimum, which a double oracle brackets."""
    game = ForestGame(generated_forest("G3"))
    certified = ForestDoubleOracle(game, DoubleOracleConfig(tolerance=0.02))
    assert run(certified, Budget(max_iterations=500, max_seconds=120)).stop_reason == "converged"
    best_possible, at_most = -certified.upper, -certified.lower  # bounds on the optimal ε_D (n = 1)
    epsilons = {}
    for exact in (False, True):
        config = DeepFPConfig(max_games=3000, reward_model="surrogate", exact_fraction=float(exact))
        solver = forest_deepfp_solver(game, config, exact_guard=exact)
        run(solver, Budget(max_iterations=3000))
        guards, weights = frequencies(solver.strategy()[0].samples)
        epsilons[exact] = exploitability(game, guards, weights=weights).total
        assert epsilons[exact] >= best_possible - 1e-6  # no strategy beats the equilibrium
    assert epsilons[True] <= 1.10 * at_most
    assert epsilons[False] > 1.15 * epsilons[True]
    assert not solver.optimizers[Player.ATTACKER].state  # the network never played, so it never trained


def test_the_attacker_plays_exact_responses_unless_the_defender_samples() -> None:
    assert deepfp_exact_fraction(DeepFPParams()) == 1.0  # the guard tally and the stop tally
    assert deepfp_exact_fraction(DeepFPParams(guard_oracle="sampled")) == 0.25  # Algorithm 3's best mix
    assert deepfp_exact_fraction(DeepFPParams(exact_fraction=0.0)) == 0.0  # as asked


@pytest.mark.slow
def test_deepfp_keeps_the_exact_oracle_in_step_with_a_bounded_memory() -> None:
    game = ForestGame(preset_forest("F1"), guards=2, lumberjacks=2)
    config = DeepFPConfig(max_games=400, memory_fraction=0.25, reward_model="surrogate", exact_fraction=0.5)
    solver = forest_deepfp_solver(game, config)
    run(solver, Budget(max_iterations=400))
    oracle = solver.exact_oracles[Player.ATTACKER]
    belief = solver.memory.belief(Player.DEFENDER).double()  # [100, 2, 2]: 300 games were dropped
    assert belief.shape[0] == 100
    assert torch.allclose(oracle.values(), stop_values(game, belief, oracle.stops), atol=1e-9)
    # about half of the lumberjacks went to a grid stop (the oracle's), the rest where the network sent them
    stops = solver.memory.actions[1].double().reshape(-1, 2)  # [200, 2]
    on_grid = ((stops[:, 0] * 200 - (stops[:, 0] * 200).round()).abs() < 1e-3) & (
        (stops[:, 1] / (TWO_PI / 720) - (stops[:, 1] / (TWO_PI / 720)).round()).abs() < 1e-3
    )
    assert 0.35 < float(on_grid.double().mean()) < 0.65


@pytest.mark.slow
@pytest.mark.timeout(900)  # 100–250 s of real DeepFP games; the default 300 s bites on a loaded machine
def test_exact_responses_let_deepfp_beat_the_best_ring_on_f3() -> None:
    """F3 (an arch plus a centre), m = n = 2: the thesis's DeepFP never guards the centre, because
    the attacker network never goes there, so ε_D is exactly n · chop(centre); mixing in the exact
    best response (the service's default 0.25) finds it, and DeepFP then beats the best of 20 ring
    strategies (292 on 2000 samples)."""
    game = ForestGame(preset_forest("F3"), guards=2, lumberjacks=2)
    ring, _ = best_ring(game, samples=1000)
    centre = 2 * float(game.chop(torch.zeros(1, 2, dtype=torch.float64))[0])
    epsilons = {}
    for fraction in (0.0, 0.25):
        config = DeepFPConfig(max_games=2000, reward_model="surrogate", exact_fraction=fraction)
        solver = forest_deepfp_solver(game, config)
        run(solver, Budget(max_iterations=2000))
        epsilons[fraction] = exploitability(game, solver.strategy()[0].thinned(1000).samples).total
    assert epsilons[0.0] > ring
    assert epsilons[0.0] == pytest.approx(centre, rel=1e-6)  # what pins it (seeded: one outcome)
    assert epsilons[0.25] < 0.97 * ring


@pytest.mark.slow
def test_exact_responses_mix_into_a_scalar_action_game() -> None:
    """Concave-convex (SPEC §1): an attacker network assisted by its exact oracle reaches (1/3, 5/6)."""
    game = ConcaveConvexGame()
    codecs = (ScalarCodec(*game.bounds[0]), ScalarCodec(*game.bounds[1]))
    config = DeepFPConfig.simple_game(max_games=1500, exact_fraction=0.5)
    solver = DeepFPSolver(
        game, codecs, config, exact_oracles={Player.ATTACKER: ExactOracle(game, Player.ATTACKER)}
    )
    run(solver, Budget(max_iterations=1500))
    defender, attacker = solver.strategy()
    assert float(defender.mean()) == pytest.approx(1 / 3, abs=0.05)
    assert float(attacker.mean()) == pytest.approx(5 / 6, abs=0.05)
    assert solver.timings.oracle > 0


@pytest.mark.slow
@pytest.mark.parametrize("guards", [1, 2])
def test_reweighting_finds_the_least_exploitable_mix_over_the_support(guards: int) -> None:
    """The placements of a short fictitious play, weighted badly (uniformly): the reweighted mix must
    reach the optimum over that support, which an LP over every stop of a fine grid brackets
    independently (payoffs from the game's own reward): no mix on the support does better than that
    LP's value, and the LP's own mix is no better than the reweighted one by the evaluator's search."""
    game = ForestGame(preset_forest("F3"), guards=guards, lumberjacks=2)
    games = 300 * guards**2  # 1200 for two guards: after 300, F3's centre was still uncovered by all
    solver = forest_deepfp_solver(game, DeepFPConfig(max_games=games, exact_fraction=1.0), exact_guard=True)
    run(solver, Budget(max_iterations=games))
    placements, _ = frequencies(solver.strategy()[0].samples.double())  # [P, m, 2]
    count = placements.shape[0]
    uniform = torch.full((count,), 1 / count, dtype=torch.float64)
    seeds = frequencies(solver.strategy()[1].samples.double().reshape(-1, 1, 2))[0][:, 0]  # [L, 2]
    mix = least_exploitable_mix(game, placements, uniform, seeds, max_seconds=120)
    assert mix.optimal and mix.iterations > 1
    # both are the evaluator's search, a lower bound on the max tight to its resolution: ties in
    # flat regions may refine different cells
    assert mix.average_exploitability == pytest.approx(exploitability(game, placements).total, rel=0.01)
    assert mix.exploitability < mix.average_exploitability  # uniform weights are not the best
    assert float(mix.probabilities.sum()) == pytest.approx(1.0)
    stops = polar_grid(101, 360)  # [C, 2]
    pairs_defender = placements.repeat_interleave(stops.shape[0], 0)  # [P·C, m, 2]
    pairs_attacker = stops.repeat(count, 1).unsqueeze(1)  # [P·C, 1, 2]
    one_lumberjack = ForestGame(game.forest, guards=guards, lumberjacks=1)
    payoff = one_lumberjack.reward(pairs_defender, pairs_attacker)[0].reshape(count, -1)  # [P, C] r_D
    row_mix, _, value = solve_zero_sum(payoff.numpy())
    assert mix.exploitability >= -2 * value - 1e-6  # the grid's stops alone already hold any mix to -value
    grid_optimum = exploitability(game, placements, weights=torch.from_numpy(row_mix).clamp(min=0)).total
    assert mix.exploitability <= grid_optimum * 1.01
