"""The least exploitable mix over a fixed support of guard placements: fictitious play's belief reweighted.

Fictitious play's belief is the plain average of its best responses, and that average converges
slowly (on G7 with m = n = 2, ε_D still moved by ±2% between checkpoints after 25,000 games),
while the set of placements it has played stops growing much earlier. So, after play, the weights
are chosen again: given the support P (the belief's distinct placements), find

    min over mixes x on P of ε_D(x) = max over stops s of one lumberjack's score against x,

exactly, by an attacker-side oracle (the defender's half of a double oracle: McMahan, Gordon &
Blum, ICML 2003). The restricted game over P × stops L is solved by LP, and L grows by the
attacker's exact best responses to the LP's mix (the evaluator's own search,
`forest_exploitability.separated_maxima`) until none beats the restricted value by more than the
tolerance: the mix is then optimal over P against every stop, not only those in L. The belief's
own average is one mix on P, so the optimum is never worse; `least_exploitable_mix` returns
whichever of the two its search scores lower, so a budget that ends early loses nothing either.

Any number of guards: a placement's payoff against a stop is the game's own reward (r_pen if any
of its guards ambushes the stop, else minus the trees chopped), and lumberjacks separate (SPEC §2),
so one lumberjack's game is the whole game's, n times over.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from engine.games.forest import ForestGame
from engine.solvers.forest_double_oracle import one_lumberjack_payoffs
from engine.solvers.forest_exploitability import StopCheck, separated_maxima, stop_values
from engine.solvers.lp import GrowingZeroSumLP


def placement_payoffs(game: ForestGame, placements: Tensor, stops: Tensor) -> Tensor:
    """r_D of each placement [P, m, 2] against one lumberjack at each stop [L, 2] -> [P, L]."""
    per_guard = [
        one_lumberjack_payoffs(game, placements[:, guard], stops) for guard in range(placements.shape[1])
    ]
    return torch.stack(per_guard).amax(0)  # caught by any guard: r_pen beats every -chop


@dataclass(frozen=True)
class ReweightedMix:
    placements: Tensor
    """[K, m, 2] polar: the support's placements of positive probability"""
    probabilities: Tensor
    """[K], summing to 1"""
    exploitability: float
    """ε_D of the mix (n lumberjacks), by the evaluator's search"""
    average_exploitability: float
    """ε_D of the belief's own average, by the same search"""
    iterations: int
    """LP solves"""
    optimal: bool
    """whether the search certified the mix optimal over the support (to the tolerance)"""


def least_exploitable_mix(
    game: ForestGame,
    placements: Tensor,
    probabilities: Tensor,
    stops: Tensor,
    max_seconds: float,
    tolerance: float = 1e-3,
    responses: int = 8,
    should_stop: StopCheck = None,
) -> ReweightedMix:
    """Reweight the belief `placements` [P, m, 2] with frequencies `probabilities` [P]; `stops` [L, 2]
    seed the attacker's side (the attacker belief's stops). Stops after `max_seconds` with the best
    mix scored so far; `tolerance` is relative to the restricted value. `responses` separate peaks per
    search, as many as `forest_exploitability.exploitability` refines, so its best is the evaluator's."""
    placements, probabilities = placements.to(torch.float64), probabilities.to(torch.float64)
    started = time.monotonic()

    def maxima(mix: Tensor) -> list[tuple[tuple[float, float], float]]:
        support = mix > 0  # an LP vertex has few: the search scores only those
        return separated_maxima(
            lambda points: stop_values(game, placements[support], points, should_stop, mix[support]),
            responses,
            game.guard_radius / 2,
        )

    average = maxima(probabilities)[0][1]  # per lumberjack
    best_mix, best = probabilities, average
    lp = GrowingZeroSumLP()
    lp.add_rows(np.zeros((placements.shape[0], 0)))
    lp.add_columns(placement_payoffs(game, placements, stops.to(torch.float64)).numpy())
    iterations, optimal = 0, False
    while time.monotonic() - started < max_seconds:
        row_mix, _, value = lp.solve()  # value: r_D per lumberjack, the attacker scores -value in L
        iterations += 1
        mix = torch.from_numpy(row_mix)
        found = maxima(mix)
        if found[0][1] < best:
            best_mix, best = mix, found[0][1]
        slack = tolerance * max(abs(value), 1e-9)
        if found[0][1] <= -value + slack:
            optimal = True
            break
        better = torch.tensor(
            [point for point, score in found if score > -value + slack], dtype=torch.float64
        )
        lp.add_columns(placement_payoffs(game, placements, better).numpy())
    keep = best_mix > 0
    return ReweightedMix(
        placements=placements[keep],
        probabilities=best_mix[keep] / best_mix[keep].sum(),
        exploitability=game.lumberjacks * best,
        average_exploitability=game.lumberjacks * average,
        iterations=iterations,
        optimal=optimal,
    )
