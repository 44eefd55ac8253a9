"""The least exploitable mix over a fixed support of guard placements: fictitious play's belief reweighted.

Fictitious play's belief is the plain average of its best responses, and that average converges
slowly (on G7 with m = n = 2, ε_D still moved by ±2% between checkpoints after 25,000 games),
while the set of placements it has played stops growing much earlier. So, after play, the weights
are chosen again: given the support P (the belief's distinct placements), find

    min over mixes x on P of ε_D(x) = max over stops s of one lumberjack's score against x

by an attacker-side oracle (the defender's half of a double oracle: McMahan, Gordon & Blum, ICML
2003). The restricted game over P × stops L is solved by LP, and L grows by the attacker's best
responses to the LP's mix (the evaluator's own search, `engine.forest.exploitability.separated_maxima`)
until none beats the restricted value by more than the tolerance: the mix is then optimal over P
against every stop, to the search's resolution. The belief's own average is one mix on P, so the
optimum is never worse; `least_exploitable_mix` reports both scores, and a budget that ends early
still returns the best mix scored.

Any number of guards: a placement's payoff against a stop is the game's own reward
(`placement_payoffs`), and lumberjacks separate (SPEC §2), so one lumberjack's game is the whole
game's, n times over.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from engine.forest.exploitability import (
    PEAKS,
    StopCheck,
    StopScores,
    placement_payoffs,
    separated_maxima,
)
from engine.forest.game import ForestGame
from engine.solvers.lp import GrowingZeroSumLP

MAX_SEED_STOPS = 2000
"""seed stops kept (those the average scores worst against): a network's play makes every stop
distinct, and each is an LP constraint over every placement"""


@dataclass(frozen=True)
class ReweightedMix:
    placements: Tensor
    """[K, m, 2] polar: the support's placements of positive probability"""
    probabilities: Tensor
    """[K], summing to 1"""
    exploitability: float
    """ε_D of the mix (n lumberjacks): the search's, or the restricted game's when that is higher"""
    average_exploitability: float
    """ε_D of the belief's own average, scored the same way"""
    iterations: int
    """LP solves"""
    optimal: bool
    """whether the search found no stop beating the restricted value (to the tolerance)"""


def least_exploitable_mix(
    game: ForestGame,
    placements: Tensor,
    probabilities: Tensor,
    stops: Tensor,
    max_seconds: float,
    tolerance: float = 1e-3,
    should_stop: StopCheck = None,
) -> ReweightedMix:
    """Reweight the belief `placements` [P, m, 2] with frequencies `probabilities` [P]; `stops` [L, 2]
    (the attacker belief's, possibly none) seed the attacker's side with the average's peaks. Stops
    after `max_seconds` with the best mix scored so far; `tolerance` is relative to the restricted
    value."""
    started = time.monotonic()
    placements, probabilities = placements.to(torch.float64), probabilities.to(torch.float64)

    def maxima(mix: Tensor) -> list[tuple[tuple[float, float], float]]:
        """`PEAKS` separate best stops against `mix` [P], so the best is the evaluator's ε_D / n."""
        support = mix > 0  # an LP vertex has few: the search scores only those
        return separated_maxima(
            StopScores(game, placements[support], mix[support], should_stop),
            PEAKS,
            game.guard_radius / 2,
        )

    found = maxima(probabilities)
    seeds = torch.cat((stops.to(torch.float64).reshape(-1, 2), torch.tensor([p for p, _ in found])))
    payoffs = placement_payoffs(game, placements, seeds)  # [P, L] r_D per lumberjack
    scores = -(probabilities @ payoffs)  # [L] the attacker's score at each seed against the average
    if seeds.shape[0] > MAX_SEED_STOPS:
        keep = torch.topk(scores, MAX_SEED_STOPS).indices
        seeds, payoffs, scores = seeds[keep], payoffs[:, keep], scores[keep]
    # the search is a lower bound on the max over stops; the seeds' exact scores are one too
    average = max(found[0][1], float(scores.max()))
    best_mix, best = probabilities, average
    lp = GrowingZeroSumLP()
    lp.add_rows(np.zeros((placements.shape[0], 0)))
    lp.add_columns(payoffs.numpy())
    iterations, optimal = 0, False
    while (left := max_seconds - (time.monotonic() - started)) > 0:
        try:
            row_mix, _, value = lp.solve(time_limit=left)  # value: r_D per lumberjack over the stops held
        except TimeoutError:
            break
        iterations += 1
        mix = torch.from_numpy(row_mix)
        found = maxima(mix)
        score = max(found[0][1], -value)  # the restricted game's value holds the mix to -value exactly
        if score < best:
            best_mix, best = mix, score
        slack = tolerance * max(abs(value), 1e-9)
        if found[0][1] <= -value + slack:
            optimal = True
            break
        better = [point for point, peak in found if peak > -value + slack]
        lp.add_columns(placement_payoffs(game, placements, torch.tensor(better, dtype=torch.float64)).numpy())
    keep = best_mix > 0
    return ReweightedMix(
        placements=placements[keep],
        probabilities=best_mix[keep] / best_mix[keep].sum(),
        exploitability=game.lumberjacks * best,
        average_exploitability=game.lumberjacks * average,
        iterations=iterations,
        optimal=optimal,
    )
