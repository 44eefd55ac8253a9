"""Exact solution of two-player zero-sum matrix games by linear programming (HiGHS via scipy).

The row player maximises v subject to xᵀA_j >= v for every column j, Σx = 1, x >= 0 (von Neumann's
minimax theorem). The duals of the column constraints are a minimax strategy of the column player
(LP duality), so one solve gives both sides. The discretised-LP baseline of the forest game
(SPEC §2.2) reuses `solve_zero_sum`.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.optimize import linprog

from engine.game import MixedStrategy, PayoffMatrixGame, Player


def solve_zero_sum(payoff: np.ndarray, method: str = "highs") -> tuple[np.ndarray, np.ndarray, float]:
    """(row strategy, column strategy, value) of the zero-sum game with row payoffs `payoff` [rows, cols].

    `method` is scipy's HiGHS variant ("highs" picks one). A zero-sum game's LP is always feasible and
    bounded, so a method that reports otherwise failed numerically: dual simplex solves it again (interior
    point called a generated forest's 1440 × 1440 DLP infeasible, which dual simplex solved in 1.2 s).
    """
    rows, cols = payoff.shape
    # Variables (x_1..x_rows, v); minimise -v.
    cost = np.zeros(rows + 1)
    cost[-1] = -1.0
    # v - Σ_i x_i A_ij <= 0 for every column j.
    a_ub = np.hstack([-payoff.T, np.ones((cols, 1))])
    b_ub = np.zeros(cols)
    a_eq = np.hstack([np.ones((1, rows)), np.zeros((1, 1))])
    bounds = [(0.0, None)] * rows + [(None, None)]
    result = linprog(cost, A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=[1.0], bounds=bounds, method=method)
    if result.status != 0 and method != "highs-ds":
        result = linprog(cost, A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=[1.0], bounds=bounds, method="highs-ds")
    if result.status != 0:
        raise RuntimeError(f"the LP solver failed: {result.message}")
    row_strategy = np.clip(result.x[:rows], 0.0, None)
    # HiGHS reports the multipliers of A_ub x <= b_ub as <= 0 for a minimisation.
    column_strategy = np.clip(-result.ineqlin.marginals, 0.0, None)
    return (
        row_strategy / row_strategy.sum(),
        column_strategy / column_strategy.sum(),
        float(result.x[-1]) + 0.0,
    )


class MatrixLPSolver:
    """Solves a matrix game exactly in one `step()`."""

    def __init__(self, game: PayoffMatrixGame) -> None:
        self.game = game
        self._solution: tuple[np.ndarray, np.ndarray, float] | None = None

    @property
    def done(self) -> bool:
        return self._solution is not None

    def step(self) -> dict[str, float]:
        self._solution = solve_zero_sum(self.game.payoff.numpy())
        return {"value": self._solution[2]}

    @property
    def value(self) -> float:
        if self._solution is None:
            raise RuntimeError("call step() first")
        return self._solution[2]

    def strategy(self) -> tuple[MixedStrategy, MixedStrategy]:
        if self._solution is None:
            raise RuntimeError("call step() first")
        row, column, _ = self._solution
        return (
            self.game.mixed(torch.from_numpy(row), Player.DEFENDER),
            self.game.mixed(torch.from_numpy(column), Player.ATTACKER),
        )


class GrowingZeroSumLP:
    """`solve_zero_sum`'s LP for a game that only grows (a double oracle's restricted game): rows
    and columns are added in place, and each solve restarts HiGHS' dual simplex from the last
    basis instead of from scratch. New columns are constraints the old optimum may violate (dual
    simplex repairs them), new rows are variables at zero (the old basis stays feasible).

    Variables: v (free), then x_1 … x_rows >= 0; constraints: Σx = 1, then x·A_j - v >= 0 per column.
    """

    def __init__(self) -> None:
        import highspy

        self._highs = highspy.Highs()
        self._highs.setOptionValue("output_flag", False)
        self._highs.setOptionValue("solver", "simplex")
        self._highs.addVar(-highspy.kHighsInf, highspy.kHighsInf)
        self._highs.changeColCost(0, -1.0)  # minimise -v
        self._highs.addRow(1.0, 1.0, 0, np.zeros(0, dtype=np.int32), np.zeros(0))  # Σx = 1
        self._inf = highspy.kHighsInf
        self._ok = highspy.HighsModelStatus.kOptimal
        self._time_limit = highspy.HighsModelStatus.kTimeLimit
        self.rows = 0
        self.columns = 0

    def add_rows(self, payoffs: np.ndarray) -> None:
        """New row actions with their payoffs [a, columns] against every existing column."""
        payoffs = np.asarray(payoffs, dtype=np.float64)
        if payoffs.ndim != 2 or payoffs.shape[1] != self.columns:
            raise ValueError(f"new rows need one payoff per column ({self.columns})")
        for row in payoffs:
            indices = np.arange(self.columns + 1, dtype=np.int32)  # constraint 0 is Σx = 1
            self._highs.addCol(0.0, 0.0, self._inf, indices.size, indices, np.concatenate(([1.0], row)))
            self.rows += 1

    def add_columns(self, payoffs: np.ndarray) -> None:
        """New column actions with their payoffs [rows, b] against every existing row."""
        payoffs = np.asarray(payoffs, dtype=np.float64)
        if payoffs.ndim != 2 or payoffs.shape[0] != self.rows:
            raise ValueError(f"new columns need one payoff per row ({self.rows})")
        for column in payoffs.T:
            indices = np.arange(self.rows + 1, dtype=np.int32)  # variable 0 is v
            self._highs.addRow(0.0, self._inf, indices.size, indices, np.concatenate(([-1.0], column)))
            self.columns += 1

    def solve(self, time_limit: float | None = None) -> tuple[np.ndarray, np.ndarray, float]:
        """(row strategy [rows], column strategy [columns], value), as `solve_zero_sum` answers;
        TimeoutError past `time_limit` seconds."""
        self._highs.setOptionValue("time_limit", self._inf if time_limit is None else max(time_limit, 1e-3))
        self._highs.run()
        if self._highs.getModelStatus() == self._time_limit:
            raise TimeoutError("the LP solver ran out of time")
        if self._highs.getModelStatus() != self._ok:
            raise RuntimeError(
                f"the LP solver failed: {self._highs.modelStatusToString(self._highs.getModelStatus())}"
            )
        solution = self._highs.getSolution()
        values = np.asarray(solution.col_value)
        row_strategy = np.clip(values[1:], 0.0, None)
        column_strategy = np.abs(np.asarray(solution.row_dual)[1:])  # x·A_j - v >= 0: duals of one sign
        return (
            row_strategy / row_strategy.sum(),
            column_strategy / column_strategy.sum(),
            float(values[0]) + 0.0,
        )
