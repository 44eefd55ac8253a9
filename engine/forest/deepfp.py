"""DeepFP wired for the forest game (§6.3.2): attacker on a best-response network, defender on the oracle.

The attacker's network is assisted by the exact best response (`ForestAttackerOracle`): with
`config.exact_fraction` > 0 each lumberjack goes to the exact best stop against the defender's
whole belief with that probability (see `deepfp`'s docstring for why).

The defender can answer the attacker's whole belief on a grid (`exact_guard`, `ForestGuardTally`:
exact for one guard, greedy for several) instead of Algorithm 3's few sampled actions. With
`exact_fraction` 1 on the attacker's side too, this is fictitious play with best responses to the
whole belief on both sides, and the network is not trained (docs/forest.md: why that is the
service's default).

The evaluator that progress reports use is the exact one of `engine.forest.exploitability`, run on the
defender's belief (its distinct actions with their frequencies, or thinned to `eval_samples` when a
network made every action distinct), plus E[r_A] under both beliefs.
"""

from __future__ import annotations

from collections.abc import Callable

from torch import Tensor

from engine.forest.exploitability import exploitability, frequencies
from engine.forest.game import ForestGame
from engine.forest.oracle import ForestAttackerOracle, ForestDefenderOracle, ForestGuardTally
from engine.game import MixedStrategy, Player, expected_rewards
from engine.solvers.deepfp import DeepFPConfig, DeepFPSolver, Evaluator
from engine.solvers.deepfp_nets import PolarCodec, default_reward_scale


def forest_evaluator(
    game: ForestGame,
    eval_samples: int = 2000,
    should_stop: Callable[[], bool] | None = None,
) -> Evaluator:
    def evaluate(defender: MixedStrategy, attacker: MixedStrategy) -> dict[str, float]:
        guards, frequency = frequencies(defender.samples)
        weights: Tensor | None = frequency
        if guards.shape[0] > eval_samples:  # Algorithm 3's placements are nearly all distinct: thin them
            guards, weights = defender.thinned(eval_samples).samples, None  # [S, m, 2]
        response = exploitability(game, guards, should_stop=should_stop, weights=weights)
        r_defender, r_attacker = expected_rewards(game, defender, attacker, max_samples=300)
        return {
            "exploitability": response.total,
            "reward_attacker": r_attacker,
            "reward_defender": r_defender,
        }

    return evaluate


def forest_deepfp_solver(
    game: ForestGame,
    config: DeepFPConfig | None = None,
    oracle_batch: int = 3,
    oracle_rounds: int = 4,
    evaluate_every: int = 0,
    eval_samples: int = 2000,
    should_stop: Callable[[], bool] | None = None,
    exact_guard: bool = False,
) -> DeepFPSolver:
    """DeepFP on `game` with the thesis's split: BR network for the attacker, Algorithm 3 for the defender.

    `exact_guard`: the defender answers the attacker's whole belief on a grid (`ForestGuardTally`,
    exact for one guard, greedy for several) instead of `oracle_batch` sampled actions."""
    config = config or DeepFPConfig()
    if config.reward_scale == 1.0:
        peak = float(game.chop.table.max()) + game.ambush_penalty
        config.reward_scale = default_reward_scale(game.lumberjacks * peak)
    codecs = (PolarCodec(game.guards), PolarCodec(game.lumberjacks))
    oracle: ForestDefenderOracle | ForestGuardTally = (
        ForestGuardTally(game)
        if exact_guard
        else ForestDefenderOracle(game, batch=oracle_batch, rounds=oracle_rounds)
    )
    return DeepFPSolver(
        game,
        codecs,
        config,
        oracles={Player.DEFENDER: oracle},
        evaluator=forest_evaluator(game, eval_samples, should_stop) if evaluate_every else None,
        evaluate_every=evaluate_every,
        exact_oracles={Player.ATTACKER: ForestAttackerOracle(game)} if config.exact_fraction else None,
    )
