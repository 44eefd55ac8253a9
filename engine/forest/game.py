"""The forest security game (dissertation §3.3.4, chapters 5–6; SPEC §2).

A circular forest of radius 1. The defender places m guards at polar (d, θ); the attacker sends
n lumberjacks, each walking radially in from the boundary point (1, φ) to a stopping point
(ρ, φ), chopping the trees within R_l of it, and walking back. A lumberjack is ambushed if a
guard lies within R_g of any point of its radial path: it then scores -r_pen and loses its trees;
otherwise it scores the tree mass within R_l. r_A = Σ_j score_j, r_D = -r_A (per-lumberjack
counting: overlapping lumberjacks both count shared trees, SPEC §2).

Chopped mass comes from a `ChopField`: the exact tree mass within R_l at the nodes of a fine
grid (spacing 0.005 by default), bilinear in between. That makes rewards a few gathers per
lumberjack — the batched reward runs at millions of games per second — while staying within
the change of the count over 0.005 of motion; `Forest.chop_mass_exact` is the exact count for checks.
"""

from __future__ import annotations

import hashlib
import math
import threading
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import Tensor

from engine.game import GameInfo, Player

TWO_PI = 2 * math.pi
REWARD_CHUNK = 8192


def polar_to_cartesian(polar: Tensor) -> Tensor:
    """[..., 2] (radius, angle) -> [..., 2] (x, y)."""
    radius, angle = polar[..., 0], polar[..., 1]
    return torch.stack((radius * torch.cos(angle), radius * torch.sin(angle)), dim=-1)


def path_distance_sq(
    guard_x: Tensor, guard_y: Tensor, rho: Tensor, cos_phi: Tensor, sin_phi: Tensor
) -> Tensor:
    """Squared distance from guards to radial paths {r·(cos φ, sin φ) : ρ <= r <= 1}; arguments broadcast."""
    along = guard_x * cos_phi + guard_y * sin_phi  # the guard's projection on the path's line
    offset = along - torch.maximum(along, rho).clamp(
        max=1.0
    )  # to the closest path point, r = clamp(along, ρ, 1)
    return guard_x * guard_x + guard_y * guard_y - along * along + offset * offset


@dataclass
class Forest:
    """Trees as weighted points in the unit disk: a tree list (weight 1 each) or a density's pixels."""

    points: Tensor  # [T, 2] cartesian
    weights: Tensor  # [T]

    def __post_init__(self) -> None:
        if (
            self.points.dim() != 2
            or self.points.shape[-1] != 2
            or self.points.shape[0] != self.weights.shape[0]
        ):
            raise ValueError("points must be [T, 2] with one weight per point")
        if self.points.shape[0] and float(self.points.norm(dim=-1).max()) > 1 + 1e-9:
            raise ValueError("every tree must lie inside the unit disk")

    @classmethod
    def from_trees(cls, trees: Tensor | np.ndarray | list) -> Forest:
        points = torch.as_tensor(np.asarray(trees, dtype=np.float64).reshape(-1, 2))
        return cls(points, torch.ones(points.shape[0], dtype=torch.float64))

    @classmethod
    def from_density(cls, density: np.ndarray, total: float) -> Forest:
        """A density grid over [-1, 1]² (row 0 at y = +1, as an image) scaled to `total` trees in the disk."""
        grid = np.asarray(density, dtype=np.float64)
        rows, cols = grid.shape
        ys = 1 - (np.arange(rows) + 0.5) * 2 / rows
        xs = -1 + (np.arange(cols) + 0.5) * 2 / cols
        x, y = np.meshgrid(xs, ys)
        inside = (x**2 + y**2 <= 1.0) & (grid > 0)
        mass = grid[inside]
        if mass.sum() <= 0:
            return cls(torch.zeros((0, 2), dtype=torch.float64), torch.zeros(0, dtype=torch.float64))
        points = np.stack((x[inside], y[inside]), axis=-1)
        return cls(torch.from_numpy(points), torch.from_numpy(mass * (total / mass.sum())))

    @property
    def total(self) -> float:
        return float(self.weights.sum())

    def fingerprint(self) -> str:
        """A digest of the trees and their weights: equal forests, equal fingerprints."""
        digest = hashlib.blake2b(digest_size=16)
        for part in (self.points, self.weights):
            digest.update(part.to(torch.float64).contiguous().numpy().tobytes())
        return digest.hexdigest()

    def chop_mass_exact(self, stops: Tensor, radius: float, max_pairs: int = 5_000_000) -> Tensor:
        """[Q, 2] cartesian -> [Q] tree mass within `radius` of each stop (KD-tree, exact).

        Stops are processed in chunks of at most `max_pairs` (stop, tree) pairs, counted first,
        so a dense forest or a large radius costs time, not memory.
        """
        queries = stops.reshape(-1, 2).numpy()
        mass = np.zeros(queries.shape[0])
        if self.points.shape[0] == 0:
            return torch.from_numpy(mass)
        trees, weights = cKDTree(self.points.numpy()), self.weights.numpy()
        neighbours = trees.query_ball_point(queries, radius, return_length=True)  # [Q] pair counts
        bounds = np.searchsorted(
            np.cumsum(neighbours), np.arange(max_pairs, neighbours.sum() + max_pairs, max_pairs)
        )
        start = 0
        for end in [*np.unique(np.minimum(bounds + 1, len(queries))), len(queries)]:
            if end <= start:
                continue
            pairs = cKDTree(queries[start:end]).sparse_distance_matrix(
                trees, radius, output_type="coo_matrix"
            )
            mass[start:end] = np.bincount(pairs.row, weights=weights[pairs.col], minlength=end - start)
            start = end
        return torch.from_numpy(mass)


CHOP_CACHE_ENTRIES = 16
"""chop fields kept per process: 1.3 MB each at the default size"""
_chop_cache: OrderedDict[tuple[str, float, int], ChopField] = OrderedDict()
_chop_cache_lock = threading.Lock()


class ChopField:
    """Tree mass within `radius`, exact on a (size × size) node grid over [-1, 1]², bilinear between."""

    def __init__(self, forest: Forest, radius: float, size: int = 401) -> None:
        self.radius, self.size = radius, size
        axis = torch.linspace(-1.0, 1.0, size, dtype=torch.float64)
        y, x = torch.meshgrid(axis, axis, indexing="ij")
        nodes = torch.stack((x.reshape(-1), y.reshape(-1)), dim=-1)  # [size², 2]
        self.table = forest.chop_mass_exact(nodes, radius).reshape(size, size)  # [y, x] float64

    @classmethod
    def cached(cls, forest: Forest, radius: float, size: int = 401) -> ChopField:
        """The field of `forest`, built once per process (LRU of `CHOP_CACHE_ENTRIES`).

        Forests are immutable, and building a field costs 0.3–1 s, which every forest job paid and
        which a solver that evaluates many times pays once. The key is the forest's content, so a
        changed forest can never read a stale field; fields are shared, so nothing may write them.
        """
        key = (forest.fingerprint(), float(radius), int(size))
        with _chop_cache_lock:
            field = _chop_cache.get(key)
            if field is not None:
                _chop_cache.move_to_end(key)
                return field
        field = cls(forest, radius, size)  # outside the lock: two builders of one key waste, not block
        with _chop_cache_lock:
            _chop_cache[key] = field
            _chop_cache.move_to_end(key)
            while len(_chop_cache) > CHOP_CACHE_ENTRIES:
                _chop_cache.popitem(last=False)
        return field

    def __call__(self, stops: Tensor) -> Tensor:
        """[..., 2] cartesian -> [...] bilinear chop mass."""
        scale = (self.size - 1) / 2.0
        gx = ((stops[..., 0] + 1.0) * scale).clamp(0, self.size - 1)
        gy = ((stops[..., 1] + 1.0) * scale).clamp(0, self.size - 1)
        # the last cell takes the far edge (fraction 1): a bound like size - 1 - 1e-6 rounds back
        # to size - 1 in float32, which indexed past the table for stops on the rim (y = 1)
        x0, y0 = gx.floor().long().clamp(max=self.size - 2), gy.floor().long().clamp(max=self.size - 2)
        fx, fy = (gx - x0).to(self.table.dtype), (gy - y0).to(self.table.dtype)
        flat = self.table.reshape(-1)
        base = y0 * self.size + x0
        top = flat[base] * (1 - fx) + flat[base + 1] * fx
        bottom = flat[base + self.size] * (1 - fx) + flat[base + self.size + 1] * fx
        return top * (1 - fy) + bottom * fy


class ForestGame:
    """m guards vs n lumberjacks; actions are polar: u_defender [B, m, 2], u_attacker [B, n, 2]."""

    def __init__(
        self,
        forest: Forest,
        guards: int = 1,
        lumberjacks: int = 1,
        guard_radius: float = 0.1,
        chop_radius: float = 0.04,
        ambush_penalty: float = 4.0,
        field_size: int = 401,
    ) -> None:
        if guards < 1 or lumberjacks < 1:
            raise ValueError("the game needs at least one guard and one lumberjack")
        if not (guard_radius > 0 and chop_radius > 0 and ambush_penalty >= 0):
            raise ValueError("radii must be positive and the ambush penalty non-negative")
        self.forest = forest
        self.guards, self.lumberjacks = guards, lumberjacks
        self.guard_radius, self.chop_radius, self.ambush_penalty = guard_radius, chop_radius, ambush_penalty
        self.chop = ChopField.cached(forest, chop_radius, field_size)
        self.info = GameInfo(
            name="forest", zero_sum=True, differentiable=False, action_shapes=((guards, 2), (lumberjacks, 2))
        )

    def sample_actions(self, player: Player, count: int, generator: torch.Generator) -> Tensor:
        resources = self.guards if Player(player) is Player.DEFENDER else self.lumberjacks
        radius = torch.rand(count, resources, generator=generator, dtype=torch.float64)
        angle = TWO_PI * torch.rand(count, resources, generator=generator, dtype=torch.float64)
        return torch.stack((radius, angle), dim=-1)

    def lumberjack_scores(self, u_defender: Tensor, u_attacker: Tensor) -> Tensor:
        """[B, m, 2], [B, n, 2] -> [B, n] each lumberjack's score (its reward contribution)."""
        return self._scores(u_defender, u_attacker)[0]

    def _geometry(self, u_defender: Tensor, u_attacker: Tensor) -> tuple[Tensor, Tensor]:
        """(squared guard-to-path distances [B, m, n], chopped mass at each stop [B, n])."""
        guard_x = u_defender[..., 0] * torch.cos(u_defender[..., 1])  # [B, m]
        guard_y = u_defender[..., 0] * torch.sin(u_defender[..., 1])  # [B, m]
        rho, cos_phi, sin_phi = (
            u_attacker[..., 0],
            torch.cos(u_attacker[..., 1]),
            torch.sin(u_attacker[..., 1]),
        )
        # elementwise broadcasting beats bmm at these tiny m, n
        distance_sq = path_distance_sq(
            guard_x.unsqueeze(2),
            guard_y.unsqueeze(2),
            rho.unsqueeze(1),
            cos_phi.unsqueeze(1),
            sin_phi.unsqueeze(1),
        )  # [B, m, n]
        stops = torch.stack((cos_phi * rho, sin_phi * rho), dim=-1)  # [B, n, 2]
        return distance_sq, self.chop(stops).to(u_attacker.dtype)

    def ambushes(self, distance_sq: Tensor) -> Tensor:
        """Whether guards at these squared distances from paths ambush them: within R_g, with a
        tolerance so a guard exactly at R_g counts whatever the rounding (the one rule everywhere)."""
        return distance_sq <= self.guard_radius**2 + 1e-12

    def _scores(self, u_defender: Tensor, u_attacker: Tensor) -> tuple[Tensor, Tensor]:
        distance_sq, chopped = self._geometry(u_defender, u_attacker)
        caught = self.ambushes(distance_sq).any(dim=1)  # [B, n]
        return torch.where(caught, -self.ambush_penalty, chopped), caught

    def surrogate_reward(
        self, u_defender: Tensor, u_attacker: Tensor, softness: float = 0.1
    ) -> tuple[Tensor, Tensor]:
        """A differentiable stand-in for `reward`: [B, m, 2], [B, n, 2] -> (r_D [B], r_A [B]).

        Each guard catches with probability sigmoid((R_g - distance) / (softness·R_g)) instead of
        a step at R_g, and a lumberjack scores its expected value chop·(1 - P) - r_pen·P. The chop
        field is bilinear, so the gradient also points towards denser trees. DeepFP's attacker
        network can train on it directly (`reward_model="surrogate"`) instead of a learned model.
        """
        distance_sq, chopped = self._geometry(u_defender, u_attacker)
        escape = self.soft_escape(distance_sq, softness).prod(dim=1)  # [B, n]: no guard catches
        r_attacker = self.expected_chop(chopped, escape).sum(-1)  # [B]
        return -r_attacker, r_attacker

    def expected_chop(self, chop: Tensor, escape: Tensor) -> Tensor:
        """A lumberjack's expected reward at a stop worth `chop` that it leaves unambushed with
        probability `escape`: chop·escape - r_pen·(1 - escape), elementwise."""
        return chop * escape - self.ambush_penalty * (1 - escape)

    def soft_escape(self, distance_sq: Tensor, softness: float = 0.1) -> Tensor:
        """The differentiable stand-in for "not ambushed" at these squared guard-to-path distances:
        sigmoid((distance - R_g) / (softness·R_g)), elementwise."""
        distance = (distance_sq.clamp(min=0) + 1e-12).sqrt()
        return torch.sigmoid((distance - self.guard_radius) / (softness * self.guard_radius))

    def reward(self, u_defender: Tensor, u_attacker: Tensor) -> tuple[Tensor, Tensor]:
        # Chunks keep the [B, m, n] intermediates in cache: ~2× the throughput of one huge batch.
        chunks = [
            self.lumberjack_scores(
                u_defender[start : start + REWARD_CHUNK], u_attacker[start : start + REWARD_CHUNK]
            )
            for start in range(0, u_defender.shape[0], REWARD_CHUNK)
        ]
        r_attacker = torch.cat(chunks).sum(-1) if chunks else torch.zeros(0, dtype=u_attacker.dtype)  # [B]
        return -r_attacker, r_attacker
