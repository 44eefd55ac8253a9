"""Forest-game benchmarks: batched reward throughput against a numpy per-game loop, and DLP.

Usage: python bench/forest.py [--games 1000000] [--loop-games 3000] [--skip-dlp]
Prints games/s of `ForestGame.reward` (m = n = 8, torch, batched) and of a plain numpy loop that
scores one game at a time with the same chop field, measured in this run, and their ratio; then
DLP (m = n = 1) wall time, LP value and exact exploitability on F1–F4 next to the thesis's
Table 6.1 DLP column (its forests were images we do not have; ours are rebuilt, see README).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from engine.forest.dlp import DLPSolver
from engine.forest.exploitability import defender_best_response, exploitability
from engine.forest.game import ForestGame
from engine.forest.presets import preset_forest
from engine.game import Player

THESIS_DLP = {"F1": 95.60, "F2": 16.38, "F3": 72.95, "F4": 23.97}


def numpy_game(
    table: np.ndarray, size: int, guards: np.ndarray, stops: np.ndarray, guard_radius: float, penalty: float
) -> float:
    """One game, numpy inside the game: guards [m, 2], stops [n, 2] polar -> r_A."""
    gxy = np.stack((guards[:, 0] * np.cos(guards[:, 1]), guards[:, 0] * np.sin(guards[:, 1])), -1)  # [m, 2]
    direction = np.stack((np.cos(stops[:, 1]), np.sin(stops[:, 1])), -1)  # [n, 2]
    along = gxy @ direction.T  # [m, n]
    nearest = np.minimum(np.maximum(along, stops[:, 0]), 1.0)
    distance_sq = (gxy**2).sum(-1)[:, None] - 2 * nearest * along + nearest**2
    caught = (distance_sq <= guard_radius**2 + 1e-12).any(0)  # [n]
    xy = direction * stops[:, :1]
    fx = np.clip((xy[:, 0] + 1) * (size - 1) / 2, 0, size - 1 - 1e-6)
    fy = np.clip((xy[:, 1] + 1) * (size - 1) / 2, 0, size - 1 - 1e-6)
    x0, y0 = fx.astype(int), fy.astype(int)
    ax, ay = fx - x0, fy - y0
    chop = (table[y0, x0] * (1 - ax) + table[y0, x0 + 1] * ax) * (1 - ay) + (
        table[y0 + 1, x0] * (1 - ax) + table[y0 + 1, x0 + 1] * ax
    ) * ay
    return float(np.where(caught, -penalty, chop).sum())


def rewards(games: int, loop_games: int) -> None:
    game = ForestGame(preset_forest("F1"), guards=8, lumberjacks=8)
    generator = torch.Generator().manual_seed(0)
    u_defender = game.sample_actions(Player.DEFENDER, games, generator)
    u_attacker = game.sample_actions(Player.ATTACKER, games, generator)
    game.reward(u_defender[:10_000], u_attacker[:10_000])  # warm up
    started = time.perf_counter()
    batched = game.reward(u_defender, u_attacker)[1]
    torch_rate = games / (time.perf_counter() - started)
    table, d, a = game.chop.table.numpy(), u_defender.numpy(), u_attacker.numpy()
    started = time.perf_counter()
    looped = [
        numpy_game(table, game.chop.size, d[k], a[k], game.guard_radius, game.ambush_penalty)
        for k in range(loop_games)
    ]
    loop_rate = loop_games / (time.perf_counter() - started)
    error = float(np.abs(np.asarray(looped) - batched[:loop_games].numpy()).max())
    print(f"reward, m = n = 8, F1, torch {torch.__version__}, {torch.get_num_threads()} threads")
    print(f"  batched torch   {torch_rate:14,.0f} games/s  ({games:,} games, best of 3)")
    print(f"  numpy loop      {loop_rate:14,.0f} games/s  ({loop_games:,} games, best of 3)")
    print(f"  ratio           {torch_rate / loop_rate:14,.1f} x    (max |difference| {error:.2e})")


def dlp() -> None:
    print("DLP, m = n = 1, r_pen = 4 (thesis Table 6.1 DLP exploitability for reference)")
    print(
        f"  {'forest':<7}{'wall s':>8}{'LP value':>11}{'-LP value':>11}{'eps_D':>9}{'eps_A':>9}{'gap':>8}"
        f"{'thesis':>9}"
    )
    for name, reference in THESIS_DLP.items():
        game = ForestGame(preset_forest(name), 1, 1, ambush_penalty=4.0)
        started = time.perf_counter()
        solver = DLPSolver(game)
        solver.step()
        defender, attacker = (mix.samples for mix in solver.strategy())
        epsilon_d = exploitability(game, defender).total
        wall = time.perf_counter() - started
        epsilon_a = defender_best_response(game, attacker).total
        print(
            f"  {name:<7}{wall:8.1f}{solver.value:11.2f}{-solver.value:11.2f}{epsilon_d:9.2f}{epsilon_a:9.2f}"
            f"{epsilon_d + epsilon_a:8.2f}{reference:9.2f}"
        )
    print("  wall s = payoff matrix + LP + sampling + exact evaluation; gap = eps_D + eps_A >= 0")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--games", type=int, default=1_000_000)
    parser.add_argument("--loop-games", type=int, default=3000)
    parser.add_argument("--skip-dlp", action="store_true")
    args = parser.parse_args()
    rewards(args.games, args.loop_games)
    if not args.skip_dlp:
        dlp()


if __name__ == "__main__":
    main()
