"""Double oracle for the forest game with one guard (McMahan, Gordon & Blum, ICML 2003).

A restricted game over finite sets of guard positions G and lumberjack stops L is solved
exactly by LP (`GrowingZeroSumLP`: the sets only grow, so each solve starts from the last
basis); each side's best response to the other's restricted mix over the whole disc is added to
its set, until the two best responses certify the mix: with ε_D the
attacker's best-response reward against the defender's mix and ε_A the defender's against the
attacker's, the game's value V (the defender's) satisfies -ε_D <= V <= ε_A, so the duality gap
ε_D + ε_A bounds how far either mix is from optimal. Payoffs are the game's own reward at the
exact points, not bin averages as in DLP.

Any number n of lumberjacks reduces to one: each lumberjack's score depends only on its own stop
and the guard (separability, SPEC §2), so r_A is a sum of n identical one-lumberjack games.
The value is n times the one-lumberjack value, the defender's equilibrium mix is the same, and
every lumberjack draws its stop independently from the one-lumberjack attacker mix.

Best responses are the exact evaluator's searches (a polar grid refined around its best cells:
`engine.forest.exploitability`), exact to their final resolution, so the certificate is too. The bounds
kept are the best seen over all iterations (each restricted mix is a valid strategy), and the
strategies returned are the ones that attain them.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from engine.forest.exploitability import (
    PEAKS,
    GuardScores,
    StopCheck,
    StopScores,
    meeting_maxima,
    merged,
    placement_payoffs,
    separated_maxima,
)
from engine.forest.game import ForestGame
from engine.game import MixedStrategy
from engine.solvers.lp import GrowingZeroSumLP


@dataclass(frozen=True)
class DoubleOracleConfig:
    tolerance: float = 0.01
    """stop once the gap is at most this fraction of |value|"""
    absolute_tolerance: float = 1e-9
    """... or at most this (a forest with no trees has value 0)"""
    samples: int = 1000
    """samples of each side's mix in `strategy()`"""
    average: int = 8
    """certify the average of this many last restricted equilibria too, not only the last"""
    responses: int = 4
    """distinct best-response peaks per side tried each iteration (those that improve join)"""
    radial: int = 101
    """radii of the certifying best-response searches' grid (then refined): the evaluator's"""
    angular: int = 360
    """angles of the certifying searches' grid"""
    screen_radial: int = 51
    """radii of the screening searches' grid, which propose the responses most iterations add"""
    screen_angular: int = 180
    """angles of the screening searches' grid"""


def rounded_counts(probabilities: np.ndarray, count: int) -> np.ndarray:
    """Integer counts summing to `count` within 1 of probabilities·count (largest remainders)."""
    scaled = probabilities / probabilities.sum() * count
    copies = np.floor(scaled).astype(int)
    short = count - int(copies.sum())
    copies[np.argsort(-(scaled - copies), kind="stable")[:short]] += 1
    return copies


def mix_samples(points: Tensor, probabilities: np.ndarray, count: int) -> Tensor:
    """`count` samples [count, ...] of a mix over points [K, ...] whose frequencies match the
    probabilities to 1/count (`rounded_counts`): the samples *are* the mix so rounded, without
    the noise of drawing them at random."""
    copies = rounded_counts(probabilities, count)
    return points[torch.from_numpy(np.repeat(np.arange(points.shape[0]), copies))]


Maxima = list[tuple[tuple[float, float], float]]
"""best-response peaks, best first: ((ρ, φ), value)"""


class ForestDoubleOracle:
    """`step()`: solve the restricted LP, find both best responses, grow both sets.

    Each iteration searches a coarse screening grid; the evaluator's fine grid runs only when the
    screening gap says the mixes may be good enough. Only fine searches set the certified bounds
    (a coarse search can miss a best response, which would make a bound optimistic).
    """

    def __init__(
        self, game: ForestGame, config: DoubleOracleConfig | None = None, should_stop: StopCheck = None
    ) -> None:
        if game.guards != 1:
            raise ValueError("the double oracle handles one guard (m = 1) and any number of lumberjacks")
        self.game, self.config, self.should_stop = game, config or DoubleOracleConfig(), should_stop
        self.guards = torch.zeros(1, 2, dtype=torch.float64)  # [G, 2] polar: start at the centre
        first = self._stop_maxima(self.guards, np.ones(1), fine=False)
        self.stops = torch.tensor([point for point, _ in first], dtype=torch.float64)  # [L, 2] polar
        self.lp = GrowingZeroSumLP()
        """the restricted game: guard positions are its rows, stops its columns"""
        self.lp.add_rows(np.zeros((1, 0)))
        self.lp.add_columns(placement_payoffs(game, self.guards.unsqueeze(1), self.stops).numpy())
        self.restricted_value = math.nan
        """the restricted game's value, per lumberjack"""
        self.screening_gap = math.inf
        """the last iteration's gap from the coarse searches, per lumberjack"""
        self.lower, self.upper = -math.inf, math.inf
        """the best certified bounds on the one-lumberjack value so far"""
        self._defender: tuple[Tensor, np.ndarray] | None = None  # the (points, mix) attaining `lower`
        self._attacker: tuple[Tensor, np.ndarray] | None = None  # the (points, mix) attaining `upper`
        self._recent: deque[tuple[Tensor, np.ndarray, Tensor, np.ndarray]] = deque(maxlen=self.config.average)
        """the last LPs' mixes (supports only), newest last"""

    def _grid(self, fine: bool) -> tuple[int, int]:
        config = self.config
        return (config.radial, config.angular) if fine else (config.screen_radial, config.screen_angular)

    def _peaks(self, fine: bool) -> int:
        """Peaks per search: the certifying ones refine as many as the evaluator does, so a narrow
        escape it would find is not missed by the certificate."""
        return max(self.config.responses, PEAKS) if fine else self.config.responses

    def _stop_maxima(self, guards: Tensor, mix: np.ndarray, fine: bool) -> Maxima:
        """The attacker's best stops against guards [G, 2] mixed by `mix` [G]: per-lumberjack score."""
        weights = torch.from_numpy(mix)
        return separated_maxima(
            StopScores(self.game, guards.unsqueeze(1), weights, self.should_stop),
            self._peaks(fine),
            self.game.guard_radius / 2,
            *self._grid(fine),
        )

    def _guard_maxima(self, stops: Tensor, mix: np.ndarray, fine: bool) -> Maxima:
        """The defender's best guard positions against stops [L, 2] mixed by `mix` [L]: E[r_D]."""
        weights = torch.from_numpy(mix)
        maxima = separated_maxima(
            GuardScores(self.game, stops.unsqueeze(1), weights, self.should_stop),
            self._peaks(fine),
            self.game.guard_radius / 2,
            *self._grid(fine),
        )
        meeting = meeting_maxima(
            self.game, stops.unsqueeze(1), self.config.responses, weights, self.should_stop
        )
        return sorted([*maxima, *meeting], key=lambda item: -item[1])

    @property
    def gap(self) -> float:
        """The certified duality gap ε_D + ε_A of the whole game (n lumberjacks); inf until the
        first certification."""
        return self.game.lumberjacks * (self.upper - self.lower)

    @property
    def value(self) -> float:
        """The game's value estimate (n lumberjacks): the midpoint of the certified bounds, or the
        restricted game's value before the first certification."""
        if math.isfinite(self.lower) and math.isfinite(self.upper):
            return self.game.lumberjacks * (self.lower + self.upper) / 2
        return self.game.lumberjacks * self.restricted_value

    def _within_tolerance(self, gap: float) -> bool:
        scale = abs(self.value) if math.isfinite(self.value) else math.inf
        return gap <= self.config.tolerance * scale + self.config.absolute_tolerance

    @property
    def done(self) -> bool:
        return self._within_tolerance(self.gap)

    def certify(self) -> tuple[Maxima, Maxima]:
        """The fine searches against the last LP's mixes, and against the average of the last
        `average` LPs' mixes: they tighten the certified bounds when they can. -> (stop maxima,
        guard maxima) against the last mixes.

        The restricted game's optimal mixes are many; the LP returns a vertex, which can leave
        holes between its points that a stop outside the restricted set exploits (F2: the
        defender's bound lagged the value by 1.4% while the attacker's was tight). The average of
        successive vertices fills them."""
        if not self._recent:
            raise RuntimeError("call step() first")
        latest = self._certified(*self._recent[-1])
        if len(self._recent) > 1:
            count = len(self._recent)
            guards, guard_weights = merged(
                torch.cat([entry[0] for entry in self._recent]).unsqueeze(1),
                torch.from_numpy(np.concatenate([entry[1] for entry in self._recent]) / count),
            )
            stops, stop_weights = merged(
                torch.cat([entry[2] for entry in self._recent]).unsqueeze(1),
                torch.from_numpy(np.concatenate([entry[3] for entry in self._recent]) / count),
            )
            self._certified(guards[:, 0], guard_weights.numpy(), stops[:, 0], stop_weights.numpy())
        return latest

    def _certified(
        self, guards: Tensor, guard_mix: np.ndarray, stops: Tensor, stop_mix: np.ndarray
    ) -> tuple[Maxima, Maxima]:
        """Round both mixes to the samples, run the fine searches against them, and keep each
        whose best response certifies a tighter bound than the best so far (what is certified is
        what is served). -> (stop maxima, guard maxima)."""
        guards, guard_mix, stops, stop_mix = self._rounded(guards, guard_mix, stops, stop_mix)
        stop_maxima = self._stop_maxima(guards, guard_mix, fine=True)
        guard_maxima = self._guard_maxima(stops, stop_mix, fine=True)
        if -stop_maxima[0][1] > self.lower:
            self.lower = -stop_maxima[0][1]
            self._defender = (guards, guard_mix)
        if guard_maxima[0][1] < self.upper:
            self.upper = guard_maxima[0][1]
            self._attacker = (stops, stop_mix)
        return stop_maxima, guard_maxima

    def _rounded(
        self, guards: Tensor, guard_mix: np.ndarray, stops: Tensor, stop_mix: np.ndarray
    ) -> tuple[Tensor, np.ndarray, Tensor, np.ndarray]:
        """Both mixes rounded to `config.samples` samples, points of no sample dropped. Rounding
        282 F1 guard positions to 20,000 samples moved ε_D by 1.7%: certify the rounded mixes."""
        guard_counts = rounded_counts(guard_mix, self.config.samples)
        stop_counts = rounded_counts(stop_mix, self.config.samples)
        keep_guards, keep_stops = guard_counts > 0, stop_counts > 0
        return (
            guards[torch.from_numpy(keep_guards)],
            guard_counts[keep_guards] / self.config.samples,
            stops[torch.from_numpy(keep_stops)],
            stop_counts[keep_stops] / self.config.samples,
        )

    def step(self) -> dict[str, float]:
        defender_mix, attacker_mix, self.restricted_value = self.lp.solve()
        # the searches play only the supports: a few dozen of the hundreds of positions held
        guards, guard_mix = _support(self.guards, defender_mix)
        stops, stop_mix = _support(self.stops, attacker_mix)
        self._recent.append((guards, guard_mix, stops, stop_mix))
        stop_maxima = self._stop_maxima(guards, guard_mix, fine=False)
        guard_maxima = self._guard_maxima(stops, stop_mix, fine=False)
        self.screening_gap = stop_maxima[0][1] + guard_maxima[0][1]
        if self._within_tolerance(self.game.lumberjacks * self.screening_gap):
            stop_maxima, guard_maxima = self.certify()
        if not self.done:
            # every peak that beats the restricted value joins: fewer iterations than one per side
            margin = 1e-9 * max(1.0, abs(self.restricted_value))
            new_guards = [point for point, value in guard_maxima if value > self.restricted_value + margin]
            new_stops = [point for point, value in stop_maxima if -value < self.restricted_value - margin]
            self._grow(
                torch.tensor(new_guards or [guard_maxima[0][0]], dtype=torch.float64),
                torch.tensor(new_stops or [stop_maxima[0][0]], dtype=torch.float64),
            )
        n = self.game.lumberjacks
        metrics = {
            "screening_gap": n * self.screening_gap,
            "restricted_value": n * self.restricted_value,
            "guard_positions": float(self.guards.shape[0]),
            "stops": float(self.stops.shape[0]),
        }
        if math.isfinite(self.gap):
            metrics |= {"duality_gap": self.gap, "value_lower": n * self.lower, "value_upper": n * self.upper}
        return metrics

    def _grow(self, guards: Tensor, stops: Tensor) -> None:
        """Add guard positions [a, 2] and stops [b, 2] not already held, with their payoffs."""
        guards = guards[[not bool(((self.guards - guard).abs().amax(-1) < 1e-12).any()) for guard in guards]]
        stops = stops[[not bool(((self.stops - stop).abs().amax(-1) < 1e-12).any()) for stop in stops]]
        if guards.shape[0]:
            self.lp.add_rows(placement_payoffs(self.game, guards.unsqueeze(1), self.stops).numpy())
            self.guards = torch.cat((self.guards, guards))
        if stops.shape[0]:
            self.lp.add_columns(placement_payoffs(self.game, self.guards.unsqueeze(1), stops).numpy())
            self.stops = torch.cat((self.stops, stops))

    def mixes(self) -> tuple[tuple[Tensor, np.ndarray], tuple[Tensor, np.ndarray]]:
        """((guard positions [G, 2], probabilities [G]), (stops [L, 2], probabilities [L])) of the
        mixes that attain the certified bounds (certifying the last LP's first if nothing was yet);
        only positions with positive probability."""
        if self._defender is None or self._attacker is None:
            self.certify()
        assert self._defender is not None and self._attacker is not None
        return self._defender, self._attacker

    def strategy(self) -> tuple[MixedStrategy, MixedStrategy]:
        """`config.samples` samples of each side: guards [S, 1, 2]; lumberjacks [S, n, 2], each
        lumberjack's stops a differently ordered copy of the one-lumberjack mix (independent draws
        would add sampling noise; any joint law with these marginals earns the same)."""
        (guards, guard_mix), (stops, stop_mix) = self.mixes()
        count = self.config.samples
        defender = mix_samples(guards, guard_mix, count).unsqueeze(1)  # [S, 1, 2]
        marginal = mix_samples(stops, stop_mix, count)  # [S, 2]
        generator = torch.Generator().manual_seed(0)
        attacker = torch.stack(
            [marginal[torch.randperm(count, generator=generator)] for _ in range(self.game.lumberjacks)], 1
        )  # [S, n, 2]
        return MixedStrategy(defender), MixedStrategy(attacker)


def _support(points: Tensor, mix: np.ndarray) -> tuple[Tensor, np.ndarray]:
    keep = mix > 1e-9
    return points[torch.from_numpy(keep)], mix[keep] / mix[keep].sum()
