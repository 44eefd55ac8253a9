"""Fictitious play (Brown 1951; Robinson 1951) with exact best responses.

Each iteration both players best-respond, simultaneously, to the opponent's empirical mixture of
past actions (its belief); the averages converge to a Nash equilibrium in two-player zero-sum
games (Robinson) and in the continuous games of SPEC §1, whose best responses depend only on the
opponent's mean action (dissertation §3.3.2–3.3.3).
"""

from __future__ import annotations

import math

import torch

from engine.game import MixedStrategy, PayoffMatrixGame, Player, ScalarGame


class MatrixFictitiousPlay:
    """Fictitious play on a zero-sum matrix game; metrics carry the exact duality gap."""

    def __init__(self, game: PayoffMatrixGame, target_gap: float | None = None) -> None:
        self.game = game
        self.target_gap = target_gap
        rows, cols = game.shape
        self.row_counts = torch.zeros(rows, dtype=torch.float64)
        self.column_counts = torch.zeros(cols, dtype=torch.float64)
        # Running sums of the payoff vectors each side faces: A·counts_col and counts_rowᵀ·A.
        self._row_payoff_sum = torch.zeros(rows, dtype=torch.float64)
        self._column_payoff_sum = torch.zeros(cols, dtype=torch.float64)
        self.iterations = 0
        self._gap = float("inf")

    @property
    def done(self) -> bool:
        return self.target_gap is not None and self._gap <= self.target_gap

    def step(self) -> dict[str, float]:
        if self.iterations == 0:
            row, column = 0, 0  # a fixed opening keeps runs reproducible
        else:
            row = int(torch.argmax(self._row_payoff_sum))
            column = int(torch.argmin(self._column_payoff_sum))
        payoff = self.game.payoff
        self.row_counts[row] += 1
        self.column_counts[column] += 1
        self._row_payoff_sum += payoff[:, column]
        self._column_payoff_sum += payoff[row, :]
        self.iterations += 1
        best_row_value = float(self._row_payoff_sum.max()) / self.iterations
        worst_column_value = float(self._column_payoff_sum.min()) / self.iterations
        self._gap = best_row_value - worst_column_value
        return {"duality_gap": self._gap, "lower_value": worst_column_value, "upper_value": best_row_value}

    def strategy(self) -> tuple[MixedStrategy, MixedStrategy]:
        total = max(self.iterations, 1)
        return (
            self.game.mixed(self.row_counts / total, Player.DEFENDER),
            self.game.mixed(self.column_counts / total, Player.ATTACKER),
        )


class ContinuousFictitiousPlay:
    """Fictitious play on a scalar-action game with closed-form best responses to the mean.

    The belief of each player is the full history of its actions (the strategy returned); the
    best response needs only its running mean. With a known `target` equilibrium the metrics
    include the distance of the mean actions to it.
    """

    def __init__(
        self,
        game: ScalarGame,
        initial: tuple[float, float] | None = None,
        target: tuple[float, float] | None = None,
    ) -> None:
        self.game = game
        self.target = target
        if initial is None:
            (low_d, high_d), (low_a, high_a) = game.bounds
            initial = (0.5 * (low_d + high_d), 0.5 * (low_a + high_a))
        self._initial = (game.clip(Player.DEFENDER, initial[0]), game.clip(Player.ATTACKER, initial[1]))
        self._history: list[tuple[float, float]] = []
        self._sums = [0.0, 0.0]

    @property
    def done(self) -> bool:
        return False

    def step(self) -> dict[str, float]:
        if not self._history:
            actions = self._initial
        else:
            count = len(self._history)
            mean_d, mean_a = self._sums[0] / count, self._sums[1] / count
            actions = (
                self.game.best_response_to_mean(Player.DEFENDER, mean_a),
                self.game.best_response_to_mean(Player.ATTACKER, mean_d),
            )
        self._history.append(actions)
        self._sums[0] += actions[0]
        self._sums[1] += actions[1]
        count = len(self._history)
        means = (self._sums[0] / count, self._sums[1] / count)
        metrics = {"mean_defender": means[0], "mean_attacker": means[1]}
        if self.target is not None:
            metrics["distance"] = math.dist(means, self.target)
        return metrics

    def strategy(self) -> tuple[MixedStrategy, MixedStrategy]:
        if not self._history:
            raise RuntimeError("call step() first")
        history = torch.tensor(self._history, dtype=torch.float64)  # [T, 2]
        return MixedStrategy(history[:, 0]), MixedStrategy(history[:, 1])
