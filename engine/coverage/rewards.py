"""Rewards of the spatial coverage games (SPEC §3, dissertation §3.3.5–3.3.6, chapter 7), batched,
with gradients from the coverage gradient theorem (eq. 7.2) instead of learned reward models.

Drones are u_i = (x_i, y_i, h_i) ∈ [-1, 1]² × [0, 1]; drone i sees the disc S_i of radius
h_i·tan θ with quality P_H(h_i). Lumberjacks are p_j = (x_j, y_j), each chopping the disc of
radius R_L. Integrals over the forest are masked sums over the bins of a `CoverageForest`; a point
is in a disc when its bin centre is.

The theorem: ∂r/∂u_i = ∫_{in(Q∩S_i)} ∂f(u, q)/∂u_i dq + ∮_{Q∩∂S_i} (f(u, q) - f(u\\i, q)) (∂q/∂u_i)ᵀ n_q dq.
For a disc of radius h tan θ around p, (∂q/∂p)ᵀ n = n and (∂q/∂h)ᵀ n = tan θ. The boundary
integral is a sum over `boundary_points` points evenly spaced on the circle, weighted by the
density of the bin each falls in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from engine.coverage.field import CoverageForest

MAX_DRONES = 16
MAX_LUMBERJACKS = 16
_CHUNK_ELEMENTS = 1 << 23
"""drones × bins elements per chunk of a batch: bounds the working memory (~100 MB in float64)"""


@dataclass(frozen=True)
class CoverageParams:
    """SPEC §3's constants, all parameters."""

    view_angle: float = math.pi / 6
    """θ: a drone at height h sees a disc of radius h·tan θ"""
    optimal_height: float = 0.2
    """h_opt, where the sensing quality P_H is 1"""
    quality_sharpness: float = 4.0
    """K in P_H(h) = exp(K(h_opt - h))·(h/h_opt)^(K·h_opt)"""
    chop_radius: float = 0.1
    """R_L, the radius of a lumberjack's chopping disc"""
    capture_rate: float = 3.0
    """K_a in P_C = P_H·(1 - exp(-K_a α / normaliser))"""
    chop_value: float = 0.1
    """κ: a lumberjack scores κ × the trees in its disc"""
    intrinsic_weight: float = 0.001
    """μ: the defender learns on r_D + μ·r_D,1p (never in reported rewards)"""
    overlap_normaliser: float | None = None
    """the α normaliser; None is the chopping disc's area π R_L² (α/normaliser is the overlapped share)"""
    boundary_points: int = 256
    """points on each circle for the theorem's boundary integral"""

    @property
    def tan_view(self) -> float:
        return math.tan(self.view_angle)

    @property
    def normaliser(self) -> float:
        return self.overlap_normaliser or math.pi * self.chop_radius**2


def sensing_quality(height: Tensor, params: CoverageParams) -> Tensor:
    """P_H(h) = exp(K(h_opt - h))·(h/h_opt)^(K·h_opt): 0 on the ground, 1 at h_opt."""
    k, h_opt = params.quality_sharpness, params.optimal_height
    safe = height.clamp(min=1e-9)  # h^(K h_opt - 1) is infinite at 0
    return torch.exp(k * (h_opt - safe)) * (safe / h_opt) ** (k * h_opt)


def sensing_quality_slope(height: Tensor, params: CoverageParams) -> Tensor:
    """dP_H/dh = P_H·(K h_opt / h - K)."""
    k, h_opt = params.quality_sharpness, params.optimal_height
    safe = height.clamp(min=1e-9)
    return sensing_quality(safe, params) * (k * h_opt / safe - k)


def _circle(centres: Tensor, radii: Tensor, count: int) -> tuple[Tensor, Tensor, Tensor]:
    """centres [..., 2], radii [...] -> (points [..., L, 2], outward normals [L, 2], arc element [...])."""
    angles = torch.arange(count, dtype=centres.dtype) * (2 * math.pi / count)
    normals = torch.stack((torch.cos(angles), torch.sin(angles)), dim=-1)  # [L, 2]
    points = centres[..., None, :] + radii[..., None, None] * normals
    return points, normals, radii * (2 * math.pi / count)


def _chunks(batch: int, per_row: int) -> list[slice]:
    size = max(1, _CHUNK_ELEMENTS // max(per_row, 1))
    return [slice(start, min(start + size, batch)) for start in range(0, batch, size)]


def _exclusive_products(factors: Tensor, dim: int) -> Tensor:
    """Π_{j≠i} factors_j along `dim`, without dividing (a factor may be exactly 0)."""
    ones = torch.ones_like(factors.narrow(dim, 0, 1))
    head = factors.narrow(dim, 0, factors.shape[dim] - 1)
    before = torch.cumprod(torch.cat([ones, head], dim), dim)
    tail = factors.flip(dim).narrow(dim, 0, factors.shape[dim] - 1)
    after = torch.cumprod(torch.cat([ones, tail], dim), dim).flip(dim)
    return before * after


class SurveillanceReward(torch.autograd.Function):
    """r_D,1p(u) = ∫_Q cvg(q) ρ(q) dq, cvg = 1 - Π_{i: q ∈ S_i}(1 - P_H(h_i)); drones [B, m, 3] -> [B].

    backward: the coverage gradient theorem. Interior: ∂cvg/∂h_i = P_H'(h_i)·Π_{j≠i}(1 - P_j 1_{S_j})
    inside S_i (position has no interior term); boundary: f(u) - f(u\\i) = P_i·Π_{j≠i}(1 - P_j 1_{S_j})
    on ∂S_i, times n for the position and tan θ for the height.
    """

    @staticmethod
    def forward(ctx: Any, drones: Tensor, forest: CoverageForest, params: CoverageParams) -> Tensor:
        ctx.forest, ctx.params = forest, params
        ctx.save_for_backward(drones)
        points, mass = (t.to(drones.dtype) for t in forest.active)  # [K, 2], [K]
        rewards = []
        for part in _chunks(drones.shape[0], drones.shape[1] * points.shape[0]):
            miss = _miss_at(drones[part], points, params)  # [b, m, K]
            rewards.append((1 - miss.prod(dim=1)) @ mass)
        return torch.cat(rewards)

    @staticmethod
    def backward(ctx: Any, grad_output: Tensor) -> tuple[Tensor, None, None]:
        (drones,) = ctx.saved_tensors
        forest, params = ctx.forest, ctx.params
        points, mass = (t.to(drones.dtype) for t in forest.active)
        grads = []
        for part in _chunks(drones.shape[0], drones.shape[1] * max(points.shape[0], params.boundary_points)):
            grads.append(_surveillance_gradient(drones[part], points, mass, forest, params))
        return torch.cat(grads) * grad_output[:, None, None], None, None


def _miss_at(drones: Tensor, points: Tensor, params: CoverageParams) -> Tensor:
    """[b, m, 3], points [K, 2] -> [b, m, K]: 1 - P_H(h_i)·1[q_k ∈ S_i]."""
    radius = drones[..., 2] * params.tan_view  # [b, m]
    distance_sq = (points[None, None] - drones[..., None, :2]).square().sum(-1)  # [b, m, K]
    inside = distance_sq <= radius[..., None].square()
    return 1 - sensing_quality(drones[..., 2], params)[..., None] * inside


def _surveillance_gradient(
    drones: Tensor, points: Tensor, mass: Tensor, forest: CoverageForest, params: CoverageParams
) -> Tensor:
    """[b, m, 3] -> ∂r/∂u [b, m, 3] by the theorem."""
    height = drones[..., 2]
    quality = sensing_quality(height, params)  # [b, m]
    # interior term (height only): Σ_k w_k 1[q_k ∈ S_i] Π_{j≠i} miss_jk, times P_H'(h_i)
    miss = _miss_at(drones, points, params)  # [b, m, K]
    others = _exclusive_products(miss, dim=1)  # [b, m, K]
    inside = miss < 1  # in S_i with P_i > 0 (P_i = 0 adds nothing either way)
    interior = ((others * inside) @ mass) * sensing_quality_slope(height, params)  # [b, m]
    # boundary term on each drone's circle
    radius = height * params.tan_view
    circle, normals, arc = _circle(drones[..., :2], radius, params.boundary_points)  # [b, m, L, 2]
    density = forest.density_at(circle)  # [b, m, L]
    # others' miss factors at drone i's circle points: [b, m(i), L, m(j)], drone i's own factor 1
    distance_sq = (circle[:, :, :, None, :] - drones[:, None, None, :, :2]).square().sum(-1)
    covers = distance_sq <= radius[:, None, None, :].square()
    factors = 1 - quality[:, None, None, :] * covers
    own = torch.eye(drones.shape[1], dtype=torch.bool)[None, :, None, :]
    factors = torch.where(own, torch.ones_like(factors), factors)
    gain = quality[..., None] * factors.prod(-1) * density  # [b, m, L]: (f(u) - f(u\i)) ρ on ∂S_i
    position = (gain[..., None] * normals).sum(-2) * arc[..., None]  # [b, m, 2]
    height_boundary = gain.sum(-1) * arc * params.tan_view  # [b, m]
    return torch.cat([position, (interior + height_boundary)[..., None]], dim=-1)


class ChopValue(torch.autograd.Function):
    """V_j = κ ∫_{S_A,j ∩ Q} ρ: lumberjacks [B, n, 2] -> [B, n]; backward: κ ∮_{∂S_A,j} ρ n (the
    theorem with f = κ inside the disc, so only its boundary term)."""

    @staticmethod
    def forward(ctx: Any, lumberjacks: Tensor, forest: CoverageForest, params: CoverageParams) -> Tensor:
        ctx.forest, ctx.params = forest, params
        ctx.save_for_backward(lumberjacks)
        points, mass = (t.to(lumberjacks.dtype) for t in forest.active)
        values = []
        radius_sq = params.chop_radius**2
        for part in _chunks(lumberjacks.shape[0], lumberjacks.shape[1] * points.shape[0]):
            distance_sq = (points[None, None] - lumberjacks[part, :, None, :]).square().sum(-1)  # [b, n, K]
            values.append((distance_sq <= radius_sq).to(mass.dtype) @ mass * params.chop_value)
        return torch.cat(values)

    @staticmethod
    def backward(ctx: Any, grad_output: Tensor) -> tuple[Tensor, None, None]:
        (lumberjacks,) = ctx.saved_tensors
        forest, params = ctx.forest, ctx.params
        radii = torch.full(lumberjacks.shape[:-1], params.chop_radius, dtype=lumberjacks.dtype)
        circle, normals, arc = _circle(lumberjacks, radii, params.boundary_points)  # [B, n, L, 2]
        density = forest.density_at(circle)  # [B, n, L]
        gradient = (density[..., None] * normals).sum(-2) * arc[..., None] * params.chop_value  # [B, n, 2]
        return gradient * grad_output[..., None], None, None


def lens_area(distance: Tensor, radius_a: Tensor, radius_b: Tensor) -> Tensor:
    """Area of the intersection of two discs (closed form), differentiable in all three."""
    small, large = torch.minimum(radius_a, radius_b), torch.maximum(radius_a, radius_b)
    apart = distance >= radius_a + radius_b
    nested = distance <= large - small
    # the partial-overlap formula on inputs kept safe where it is not used (NaN-free gradients)
    partial = ~apart & ~nested
    d = torch.where(partial, distance, (radius_a + radius_b) / 2 + 1e-3).clamp(min=1e-12)
    ra = torch.where(partial, radius_a, torch.ones_like(radius_a))
    rb = torch.where(partial, radius_b, torch.ones_like(radius_b))
    cos_a = ((d.square() + ra.square() - rb.square()) / (2 * d * ra)).clamp(-1 + 1e-12, 1 - 1e-12)
    cos_b = ((d.square() + rb.square() - ra.square()) / (2 * d * rb)).clamp(-1 + 1e-12, 1 - 1e-12)
    kite = ((-d + ra + rb) * (d + ra - rb) * (d - ra + rb) * (d + ra + rb)).clamp(min=1e-24)
    overlap = ra.square() * torch.acos(cos_a) + rb.square() * torch.acos(cos_b) - 0.5 * kite.sqrt()
    area = torch.where(partial, overlap, torch.zeros_like(overlap))
    return torch.where(nested, math.pi * small.square(), area)


def capture_probabilities(drones: Tensor, lumberjacks: Tensor, params: CoverageParams) -> Tensor:
    """P_C,ij = P_H(h_i)·(1 - exp(-K_a α_ij / normaliser)): [B, m, 3], [B, n, 2] -> [B, m, n].

    α_ij = 0 exactly when ||p_j - p_i|| >= R_L + h_i tan θ, so drones outside I_j never catch j.
    """
    radius = drones[..., 2] * params.tan_view  # [B, m]
    distance = (drones[:, :, None, :2] - lumberjacks[:, None, :, :]).square().sum(-1).clamp(min=1e-18).sqrt()
    chop = torch.full_like(distance, params.chop_radius)
    overlap = lens_area(distance, radius[..., None].expand_as(distance), chop)  # [B, m, n]
    quality = sensing_quality(drones[..., 2], params)[..., None]
    return quality * (1 - torch.exp(-params.capture_rate * overlap / params.normaliser))


def adversarial_rewards(
    drones: Tensor, lumberjacks: Tensor, forest: CoverageForest, params: CoverageParams
) -> tuple[Tensor, Tensor]:
    """(r_D, r_A) [B] each: lumberjack j scores V_j with probability Π_i (1 - P_C,ij), -V_j otherwise."""
    values = ChopValue.apply(lumberjacks, forest, params)  # [B, n]
    escape = (1 - capture_probabilities(drones, lumberjacks, params)).prod(dim=1)  # [B, n]
    r_attacker = (values * (2 * escape - 1)).sum(-1)
    return -r_attacker, r_attacker


def surveillance_reward(drones: Tensor, forest: CoverageForest, params: CoverageParams) -> Tensor:
    """r_D,1p [B] for drones [B, m, 3] (differentiable by the theorem)."""
    return SurveillanceReward.apply(drones, forest, params)
