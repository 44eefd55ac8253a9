"""Best-response oracles for the forest game: the defender's (dissertation §6.3.2.1, Algorithm 3) and
the attacker's exact one (`ForestAttackerOracle`, below), which DeepFP mixes into its network's play.

Draw m_D attacker actions from the belief; each of their lumberjack stops l has a capture set
s(l), the guard positions within R_g of its radial path (a capsule, held as a convex polygon),
worth w(l) = chop(l) + r_pen to the defender (the swing from the lumberjack's trees to its
penalty). Rounds k = 1…K intersect the sets of the previous round with the original sets, so
round k holds (k+1)-fold intersections whose weights add; then guards go greedily, one at a time,
into the set of largest remaining weight, and the lumberjacks each guard truly catches stop
counting for the other sets.

Changes from the thesis, for speed and determinism (the oracle runs once per game):
- every geometric operation is one vectorised shapely call over all candidate pairs;
- a pair is only intersected when the two capsules' axes pass within 2 R_g of each other (a cheap
  exact test: disjoint capsules cannot intersect) and each subset is generated once, by adding
  lumberjacks in increasing index order, so round k never recomputes a set;
- each round keeps at most `max_sets` sets (the heaviest): beyond a few hundred, the sets left out
  are light subsets of kept ones and never win the greedy step;
- a guard goes to its set's centroid (inside, since the set is convex) rather than an arbitrary
  interior point, and which lumberjacks it catches is decided by the game's exact path test,
  not by the polygons;
- guards left over once every sampled lumberjack is caught go to the heaviest original sets,
  so they still stand where the attacker tends to go;
- identical stops are merged into one of summed weight (the exact attacker response repeats one).
"""

from __future__ import annotations

import math

import numpy as np
import shapely
import torch
from torch import Tensor

from engine.forest.capture import axes_close, capture_sets
from engine.forest.exploitability import polar_grid, swing_on_polar_grid
from engine.forest.game import TWO_PI, ForestGame, path_distance_sq, polar_to_cartesian


class ForestDefenderOracle:
    """Algorithm 3: m guards against `batch` attacker actions drawn from the belief."""

    def __init__(
        self, game: ForestGame, batch: int = 3, rounds: int = 4, max_sets: int = 256, segments: int = 4
    ) -> None:
        if batch < 1 or rounds < 0 or max_sets < 1:
            raise ValueError("batch and max_sets must be positive and rounds non-negative")
        self.game, self.batch, self.rounds, self.max_sets = game, batch, rounds, max_sets
        self.segments = segments
        """quarter-circle segments of the polygons: inscribed, so a polygon point is truly within R_g"""

    def respond(self, opponent_actions: Tensor, generator: torch.Generator) -> Tensor:
        """opponent_actions [N, n, 2] polar -> guards [m, 2] polar."""
        picks = torch.randint(opponent_actions.shape[0], (self.batch,), generator=generator)
        return self.allocate(opponent_actions[picks].reshape(-1, 2).double())

    def capture_sets(self, stops: np.ndarray) -> np.ndarray:
        """[L, 2] polar stops -> [L] shapely polygons: guard positions that ambush each lumberjack."""
        return capture_sets(stops, self.game.guard_radius, self.segments)

    def allocate(self, stops: Tensor) -> Tensor:
        """[L, 2] polar lumberjack stops -> [m, 2] polar guard positions."""
        game = self.game
        # identical stops (the exact best response repeats one) are one set of summed weight:
        # duplicates would only multiply the candidate intersections
        stops_np, multiplicity = np.unique(stops.numpy(), axis=0, return_counts=True)
        count = stops_np.shape[0]
        cartesian = np.stack(
            (stops_np[:, 0] * np.cos(stops_np[:, 1]), stops_np[:, 0] * np.sin(stops_np[:, 1])), -1
        )
        weights = (game.chop(torch.from_numpy(cartesian)).numpy() + game.ambush_penalty) * multiplicity  # [L]
        base = self.capture_sets(stops_np)
        polygons, members = [base], [np.eye(count, dtype=bool)]  # members[k]: [S_k, L] lumberjacks per set
        adjacent = axes_close(stops_np, game.guard_radius)  # [L, L]
        frontier_polys, frontier_members = base, members[0]
        frontier_last = np.arange(count)  # the highest lumberjack index in each frontier set
        for _ in range(self.rounds):
            # a frontier set may gain lumberjack j > its last index if j's capsule is close to all members
            compatible = (~frontier_members[:, None, :] | adjacent[None, :, :]).all(-1)  # [S, L]
            compatible &= np.arange(count)[None, :] > frontier_last[:, None]
            set_index, lumberjack = np.nonzero(compatible)
            if set_index.size == 0:
                break
            merged = shapely.intersection(frontier_polys[set_index], base[lumberjack])
            nonempty = ~shapely.is_empty(merged) & (shapely.area(merged) > 0)
            if not nonempty.any():
                break
            set_index, lumberjack, merged = set_index[nonempty], lumberjack[nonempty], merged[nonempty]
            new_members = frontier_members[set_index].copy()
            new_members[np.arange(lumberjack.size), lumberjack] = True
            if lumberjack.size > self.max_sets:
                keep = np.argsort(-(new_members @ weights), kind="stable")[: self.max_sets]
                set_index, lumberjack, merged, new_members = (
                    set_index[keep],
                    lumberjack[keep],
                    merged[keep],
                    new_members[keep],
                )
            polygons.append(merged)
            members.append(new_members)
            frontier_polys, frontier_members, frontier_last = merged, new_members, lumberjack
        return self._greedy(np.concatenate(polygons), np.concatenate(members), weights, stops_np)

    def _greedy(
        self, polygons: np.ndarray, members: np.ndarray, weights: np.ndarray, stops: np.ndarray
    ) -> Tensor:
        game = self.game
        centroids = shapely.get_coordinates(shapely.centroid(polygons))  # [S, 2]
        uncaught = np.ones(weights.shape[0], dtype=bool)
        rho, cos_phi, sin_phi = (
            torch.from_numpy(v) for v in (stops[:, 0], np.cos(stops[:, 1]), np.sin(stops[:, 1]))
        )
        guards: list[tuple[float, float]] = []
        for _ in range(game.guards):
            remaining = members @ (weights * uncaught)  # [S]
            best = int(np.argmax(remaining))
            if remaining[best] <= 0:  # everyone sampled is caught: stand where the attacker goes most
                best = int(np.argsort(-weights)[len(guards) % weights.shape[0]])  # base set i is stop i
            x, y = centroids[best]
            guards.append((float(np.hypot(x, y)), float(np.arctan2(y, x)) % TWO_PI))
            distance_sq = path_distance_sq(torch.tensor(x), torch.tensor(y), rho, cos_phi, sin_phi)  # [L]
            uncaught &= ~game.ambushes(distance_sq).numpy()
        result = torch.tensor(guards, dtype=torch.float64)  # [m, 2]
        result[:, 0] = result[:, 0].clamp(0.0, 1.0)
        return result


class ForestAttackerOracle:
    """The attacker's exact best response to the defender's whole belief, kept up to date per game.

    By separability (SPEC §2, `engine.forest.exploitability`) every lumberjack's best response is the one
    stop p maximising chop(p)·(1 - P_catch(p)) - r_pen·P_catch(p). The oracle holds, for each stop
    of a fixed polar grid, how many stored guard placements catch it; `observe` adds or removes
    one placement ([m, 2]), testing only the stops each guard can reach (`_window`), so a response
    is an argmax over the grid, exact against every stored game rather than a sample. The grid's
    stop is returned for all n lumberjacks.

    The grid is twice as fine as the evaluator's, whose search refines its best cells: on the
    evaluator's grid, fictitious play left the defender's mix with gaps between grid stops, which
    the evaluator found, and ε_D stalled 3–5% above the equilibrium (F3, G3; BENCHMARKS).
    """

    def __init__(self, game: ForestGame, radial: int = 201, angular: int = 720) -> None:
        self.game, self.radial, self.angular = game, radial, angular
        self.stops = polar_grid(radial, angular)  # [C, 2], radius-major: stop i·angular + j
        self._rho = self.stops[:, 0]
        self._cos, self._sin = torch.cos(self.stops[:, 1]), torch.sin(self.stops[:, 1])
        self._chop = game.chop(polar_to_cartesian(self.stops)).to(torch.float64)  # [C]
        self._caught = torch.zeros(self.stops.shape[0], dtype=torch.float64)  # [C] weighted catch counts
        self._weight = 0.0

    def _window(self, x: float, y: float) -> tuple[int, Tensor]:
        """The only grid stops a guard at (x, y) can catch: (the first `rows` radii, these angular
        `columns`).

        A path at angle φ from radius ρ keeps at least r·|sin Δ| from a guard at radius r (Δ = φ - the
        guard's angle, and at least r once |Δ| > π/2) and at least ρ - r, so a catch needs
        |Δ| <= asin(R / r) and ρ <= r + R (R: the catch distance with `ambushes`' tolerance). One
        row and one column of margin absorb rounding; a guard within a hair of R of the centre gets
        every column, since the game's x² + y² may round it inside R."""
        radius, angle = math.hypot(x, y), math.atan2(y, x)
        if not math.isfinite(radius):  # catches nothing, as the game's test on it
            return 0, torch.arange(0)
        reach = math.sqrt(self.game.guard_radius**2 + 1e-12)
        rows = min(self.radial, int((radius + reach) * (self.radial - 1)) + 2)
        step = TWO_PI / self.angular
        if radius <= reach * (1 + 1e-9):
            return rows, torch.arange(self.angular)
        half = math.ceil(math.asin(reach / radius) / step) + 1
        if 2 * half + 1 >= self.angular:
            return rows, torch.arange(self.angular)
        centre = round((angle % TWO_PI) / step)
        return rows, torch.arange(centre - half, centre + half + 1) % self.angular

    def _catches(self, guards: Tensor) -> Tensor:
        """[m, 2] polar guards -> [rows, angular]: whether any of them ambushes a lumberjack stopping
        at each grid stop of the first `rows` radii (beyond them no guard reaches).

        Only each guard's window of stops is tested, a few percent of the grid away from the centre;
        inside it the test is the game's own, element for element, so the answer is the whole grid's."""
        guard_xy = polar_to_cartesian(guards.double())  # [m, 2]
        windows = [self._window(x, y) for x, y in guard_xy.tolist()]
        caught = torch.zeros(max(rows for rows, _ in windows), self.angular, dtype=torch.bool)
        rho = self._rho.view(self.radial, self.angular)[:, :1]  # [radial, 1]
        cos, sin = self._cos[: self.angular], self._sin[: self.angular]  # [angular]
        for (rows, columns), (x, y) in zip(windows, guard_xy, strict=True):
            distance_sq = path_distance_sq(x, y, rho[:rows], cos[columns], sin[columns])  # [rows, w]
            caught[:rows, columns] |= self.game.ambushes(distance_sq)
        return caught

    def observe(self, u_defender: Tensor, weight: float) -> None:
        """Add (weight 1) or remove (weight -1) one stored guard placement [m, 2] from the tally."""
        caught = self._catches(u_defender)  # [rows, angular]
        self._caught.view(self.radial, self.angular)[: caught.shape[0]] += weight * caught.to(torch.float64)
        self._weight += weight

    def values(self) -> Tensor:
        """[C] one lumberjack's expected score at each grid stop against the observed belief."""
        catch = self._caught / max(self._weight, 1e-12)  # [C]
        return self.game.expected_chop(self._chop, 1 - catch)

    def respond(self, opponent_actions: Tensor, generator: torch.Generator) -> Tensor:
        """-> [n, 2] polar: every lumberjack at the best grid stop against `opponent_actions` [N, m, 2].

        Inside DeepFP the tally already holds that belief (`observe`), so only its size is checked;
        a belief of another size (a standalone call, or another belief) rebuilds the tally from it.
        """
        if self._weight != opponent_actions.shape[0]:
            self._caught.zero_()
            self._weight = 0.0
            for guards in opponent_actions:
                self.observe(guards, 1.0)
        best = self.stops[int(self.values().argmax())]
        return best.expand(self.game.lumberjacks, 2).clone()


def greedy_defender_response(
    game: ForestGame, attacker: Tensor, seed: int = 0, batches: tuple[int, ...] = (3, 3, 3, 10, 10, 30)
) -> tuple[Tensor, float]:
    """A good m-guard answer to attacker samples [S, n, 2] -> (guards [m, 2], E[r_D] against all S).

    No exact defender best response is known for m > 1, so this is the guard tally's greedy answer to
    all the samples and Algorithm 3 on several draws of `batches` samples each, every candidate
    scored against every sample: the best is a lower bound on ε_A (a gap from it understates the
    true gap, so it is no certificate).
    """
    generator = torch.Generator().manual_seed(seed)
    candidates = [ForestGuardTally(game).respond(attacker, generator)]
    for batch in batches:
        oracle = ForestDefenderOracle(game, batch=min(batch, attacker.shape[0]))
        candidates.append(oracle.respond(attacker, generator))
    best_guards, best_value = None, -float("inf")
    for guards in candidates:
        value = float(game.reward(guards.unsqueeze(0).expand(attacker.shape[0], -1, -1), attacker)[0].mean())
        if value > best_value:
            best_guards, best_value = guards, value
    assert best_guards is not None
    return best_guards, best_value


CATCH_MARGIN_SQ = 1e-6
"""squared-distance margin of `ForestGuardTally`'s catches, far above float32 rounding (~1e-8)"""


class ForestGuardTally:
    """The defender's best response to the attacker's whole belief, on a fixed polar grid of positions.

    The defender-side twin of `ForestAttackerOracle`: for each guard position of the grid the tally
    holds Σ over stored attacker actions of Σ_j caught(g, stop_j)·(chop_j + r_pen), the swing a lone
    guard there makes (`engine.forest.exploitability.guard_values`); `observe` adds or removes one attacker
    action ([n, 2], O(grid · n)), so one guard's response is an argmax over the grid against every
    stored game: exact on the grid for m = 1.
    Algorithm 3 answers m_D sampled actions instead, and the average of such answers is not a best
    response to the average: on clustered forests it leaves fictitious play short of the equilibrium.

    For m > 1 the swings of a placement do not add up over positions (two guards may catch the same
    lumberjack), and no exact response is known, so guards go greedily against the same whole belief
    (max coverage): each to the position of largest swing over the stops the guards before it left
    uncaught, then each in turn moves to its best position given the others until none moves. The
    tally then also keeps the belief's distinct lumberjack stops with their counts; the swing of a
    guard's catches is subtracted as a sum over intervals of grid radii per angle
    (`swing_on_polar_grid`). The greedy placement covers at least 1 − 1/e of the best one's swing.
    """

    def __init__(self, game: ForestGame, radial: int = 101, angular: int = 360, sweeps: int = 3) -> None:
        self.game, self.sweeps, self.radial, self.angular = game, sweeps, radial, angular
        self.positions = polar_grid(radial, angular)  # [G, 2]
        self._xy = polar_to_cartesian(self.positions).to(torch.float64)  # [G, 2]
        self._swing = torch.zeros(self.positions.shape[0], dtype=torch.float64)  # [G]
        self._weight = 0.0
        # m > 1 only: the belief's distinct stops in growing buffers (the first `_size` rows)
        self._stop_index: dict[tuple[float, float], int] = {}
        self._size = 0
        self._stops = torch.zeros(64, 2, dtype=torch.float64)  # [capacity, 2] polar
        self._count = torch.zeros(64, dtype=torch.float64)  # [capacity] stored copies (integers)
        self._worth = torch.zeros(64, dtype=torch.float64)  # [capacity] chop + r_pen

    def _coverage(self, stops: Tensor, positions: Tensor | None = None) -> Tensor:
        """[L, 2] polar stops -> [G, L] whether a guard at each grid position (or only at the grid
        indices `positions` [K]: [K, L]) catches each."""
        xy = self._xy if positions is None else self._xy[positions]  # [G or K, 2]
        distance_sq = path_distance_sq(
            xy[:, 0, None], xy[:, 1, None], stops[:, 0], torch.cos(stops[:, 1]), torch.sin(stops[:, 1])
        )  # [G or K, L]
        # grid guards and grid stops often lie exactly R_g apart, and the played action is stored in
        # float32: count a catch only with a margin, so the guard chosen also catches in the game
        return self.game.ambushes(distance_sq + CATCH_MARGIN_SQ)

    def _catches(self, position: int, stops: Tensor) -> Tensor:
        """[L] whether the guard at grid `position` catches each of `stops` [L, 2]."""
        return self._coverage(stops, torch.tensor([position]))[0]

    def observe(self, u_attacker: Tensor, weight: float) -> None:
        """Add (weight 1) or remove (weight -1) one stored attacker action [n, 2] from the tally."""
        stops = u_attacker.to(torch.float64)  # [n, 2]
        worth = self.game.chop(polar_to_cartesian(stops)) + self.game.ambush_penalty  # [n]
        self._swing += weight * self._swing_of(stops, worth.to(torch.float64))
        self._weight += weight
        if self.game.guards > 1:
            self._store(stops, worth, weight)

    def _store(self, stops: Tensor, worth: Tensor, weight: float) -> None:
        """Add `weight` copies of each of `stops` [n, 2] (worth [n] each) to the distinct stops."""
        for stop, value in zip(stops.tolist(), worth.tolist(), strict=True):
            key = (stop[0], stop[1])
            index = self._stop_index.get(key)
            if index is None:
                index = self._stop_index[key] = self._size
                if self._size == self._stops.shape[0]:  # doubling: appending stays amortised O(1)
                    self._stops = torch.cat((self._stops, torch.zeros_like(self._stops)))
                    self._count = torch.cat((self._count, torch.zeros_like(self._count)))
                    self._worth = torch.cat((self._worth, torch.zeros_like(self._worth)))
                self._stops[index] = torch.tensor(stop, dtype=torch.float64)
                self._worth[index] = value
                self._size += 1
            self._count[index] += weight
        if self._size > 1024 and bool((self._count[: self._size] < 0.5).double().mean() > 0.5):
            self._compact()

    def _compact(self) -> None:
        """Drop the stops that the memory no longer holds (a bounded memory evicts games)."""
        alive = (self._count[: self._size] > 0.5).nonzero().squeeze(1)
        self._size = int(alive.numel())
        self._stops[: self._size] = self._stops[alive]
        self._count[: self._size] = self._count[alive]
        self._worth[: self._size] = self._worth[alive]
        self._count[self._size :] = 0
        kept = self._stops[: self._size].tolist()
        self._stop_index = {(stop[0], stop[1]): i for i, stop in enumerate(kept)}

    def respond(self, opponent_actions: Tensor, generator: torch.Generator) -> Tensor:
        """-> [m, 2] polar guard positions against `opponent_actions` [N, n, 2].

        As for `ForestAttackerOracle`, a belief of another size than the tally's rebuilds it."""
        if self._weight != opponent_actions.shape[0]:
            self._swing.zero_()
            self._weight = 0.0
            self._stop_index.clear()
            self._size = 0
            self._count.zero_()
            for action in opponent_actions:
                self.observe(action, 1.0)
        if self.game.guards == 1:
            return self.positions[int(self._swing.argmax())].unsqueeze(0).clone()
        alive = self._count[: self._size] > 0.5
        stops = self._stops[: self._size][alive]  # [L, 2]
        worth = (self._count[: self._size] * self._worth[: self._size])[alive]  # [L] summed weights
        tolerance = 1e-9 * max(float(self._swing.abs().max()), 1.0)
        catches: list[Tensor] = []  # per guard: [L] the stops it catches
        placed: list[int] = []
        for _ in range(self.game.guards):
            residual = self._residual(stops, worth, catches)  # [G]
            position = int(residual.argmax())
            if float(residual[position]) <= tolerance:  # all caught: stand where the belief is heaviest
                spare = self._swing.clone()
                spare[placed] = -torch.inf
                position = int(spare.argmax())
            placed.append(position)
            catches.append(self._catches(position, stops))
        for _ in range(self.sweeps):  # each guard in turn to its best position given the others
            moved = False
            for guard in range(len(placed)):
                residual = self._residual(stops, worth, catches[:guard] + catches[guard + 1 :])  # [G]
                best = int(residual.argmax())
                if residual[best] > residual[placed[guard]] + tolerance:
                    placed[guard], catches[guard], moved = best, self._catches(best, stops), True
            if not moved:
                break
        return self.positions[placed].clone()

    def _residual(self, stops: Tensor, worth: Tensor, catches: list[Tensor]) -> Tensor:
        """[G] each position's swing over the stops that none of `catches` ([L] each) already catches."""
        if not catches:
            return self._swing
        caught = torch.stack(catches).any(0).nonzero().squeeze(1)  # [K] indices into stops
        if caught.numel() == 0:
            return self._swing
        return self._swing - self._swing_of(stops[caught], worth[caught])

    def _swing_of(self, stops: Tensor, worth: Tensor) -> Tensor:
        """[G] Σ over stops [L, 2] of worth [L] · [a guard at the grid position catches it], with the
        catch margin: by intervals of radii per angle (`swing_on_polar_grid`), not a [G, L] test."""
        reach_sq = self.game.guard_radius**2 + 1e-12 - CATCH_MARGIN_SQ  # `_coverage`'s rule
        return swing_on_polar_grid(stops, worth, self.radial, self.angular, reach_sq).reshape(-1)
