"""The coverage gradient theorem (dissertation eq. 7.2) as `torch.autograd.Function`s: forward = the
reward as a masked sum over bins, backward = the theorem's interior and boundary terms.

∂r/∂u_i = ∫_{in(Q∩S_i)} ∂f(u, q)/∂u_i dq + ∮_{Q∩∂S_i} (f(u, q) - f(u\\i, q)) (∂q/∂u_i)ᵀ n_q dq.
For a disc of radius h tan θ around p, (∂q/∂p)ᵀ n = n and (∂q/∂h)ᵀ n = tan θ. The boundary
integral is a sum over `boundary_points` points evenly spaced on the circle, weighted by the
density of the bin each falls in.

Each sum over the forest comes two ways with the same value and gradient: over every bin holding
trees (`SurveillanceReward`, `ChopValue`), or over a window of bins around each disc
(`WindowedSurveillance`, `WindowedChopValue`; the bins outside hold no mass within the disc).
`engine.coverage.rewards` picks the cheaper per call; a window wins for small discs on large grids.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor

from engine.coverage.field import CoverageForest
from engine.coverage.params import CoverageParams, sensing_quality, sensing_quality_slope

CHUNK_ELEMENTS = 1 << 23
"""elements per chunk of a batch's largest intermediate: bounds the working memory (~64 MB in float64)"""


def chunks(batch: int, per_row: int) -> list[slice]:
    """Slices of a batch with at most `CHUNK_ELEMENTS` // `per_row` rows each."""
    size = max(1, CHUNK_ELEMENTS // max(per_row, 1))
    return [slice(start, min(start + size, batch)) for start in range(0, batch, size)]


def _circle(centres: Tensor, radii: Tensor, count: int) -> tuple[Tensor, Tensor, Tensor]:
    """centres [..., 2], radii [...] -> (points [..., L, 2], outward normals [L, 2], arc element [...])."""
    angles = torch.arange(count, dtype=centres.dtype) * (2 * math.pi / count)
    normals = torch.stack((torch.cos(angles), torch.sin(angles)), dim=-1)  # [L, 2]
    points = centres[..., None, :] + radii[..., None, None] * normals
    return points, normals, radii * (2 * math.pi / count)


def _exclusive_products(factors: Tensor, dim: int) -> Tensor:
    """Π_{j≠i} factors_j along `dim`, without dividing (a factor may be exactly 0)."""
    ones = torch.ones_like(factors.narrow(dim, 0, 1))
    head = factors.narrow(dim, 0, factors.shape[dim] - 1)
    before = torch.cumprod(torch.cat([ones, head], dim), dim)
    tail = factors.flip(dim).narrow(dim, 0, factors.shape[dim] - 1)
    after = torch.cumprod(torch.cat([ones, tail], dim), dim).flip(dim)
    return before * after


# --- areal surveillance ----------------------------------------------------------------------------


def _miss_at(drones: Tensor, points: Tensor, params: CoverageParams) -> Tensor:
    """[b, m, 3], points [K, 2] -> [b, m, K]: 1 - P_H(h_i)·1[q_k ∈ S_i]."""
    radius = drones[..., 2] * params.tan_view  # [b, m]
    # per component: the broadcast (q - p)².sum(-1) is 2-4× slower (BENCHMARKS, "Areal surveillance")
    dx = points[:, 0] - drones[..., 0, None]  # [b, m, K]
    dy = points[:, 1] - drones[..., 1, None]
    inside = dx * dx + dy * dy <= radius[..., None].square()
    return 1 - sensing_quality(drones[..., 2], params)[..., None] * inside


def _boundary_gain(drones: Tensor, forest: CoverageForest, params: CoverageParams) -> Tensor:
    """The theorem's boundary term of r_D,1p: ∂r/∂(x_i, y_i, h_i) from ∂S_i [b, m, 3]."""
    height = drones[..., 2]
    quality = sensing_quality(height, params)  # [b, m]
    radius = height * params.tan_view
    circle, normals, arc = _circle(drones[..., :2], radius, params.boundary_points)  # [b, m, L, 2]
    density = forest.density_at(circle)  # [b, m, L]
    # others' miss factors at drone i's circle points: [b, m(i), L, m(j)], drone i's own factor 1
    dx = circle[:, :, :, None, 0] - drones[:, None, None, :, 0]
    dy = circle[:, :, :, None, 1] - drones[:, None, None, :, 1]
    covers = dx * dx + dy * dy <= radius[:, None, None, :].square()
    factors = 1 - quality[:, None, None, :] * covers
    own = torch.eye(drones.shape[1], dtype=torch.bool)[None, :, None, :]
    factors = torch.where(own, torch.ones_like(factors), factors)
    gain = quality[..., None] * factors.prod(-1) * density  # [b, m, L]: (f(u) - f(u\i)) ρ on ∂S_i
    position = (gain[..., None] * normals).sum(-2) * arc[..., None]  # [b, m, 2]
    return torch.cat([position, (gain.sum(-1) * arc * params.tan_view)[..., None]], dim=-1)


def _boundary_terms(drones: Tensor, forest: CoverageForest, params: CoverageParams) -> Tensor:
    """`_boundary_gain` for a whole batch [B, m, 3] -> [B, m, 3], in chunks of its [b, m, L, m] factors."""
    m = drones.shape[1]
    per_row = m * m * params.boundary_points
    return torch.cat(
        [_boundary_gain(drones[part], forest, params) for part in chunks(drones.shape[0], per_row)]
    )


def _with_interior(boundary: Tensor, interior: Tensor) -> Tensor:
    """The theorem's two terms as one gradient [B, m, 3]: the interior term moves only the height."""
    return boundary + torch.cat([torch.zeros_like(boundary[..., :2]), interior[..., None]], dim=-1)


class SurveillanceReward(torch.autograd.Function):
    """r_D,1p(u) = ∫_Q cvg(q) ρ(q) dq, cvg = 1 - Π_{i: q ∈ S_i}(1 - P_H(h_i)); drones [B, m, 3] -> [B],
    summed over every bin holding trees.

    backward: the coverage gradient theorem. Interior: ∂cvg/∂h_i = P_H'(h_i)·Π_{j≠i}(1 - P_j 1_{S_j})
    inside S_i (position has no interior term); boundary: f(u) - f(u\\i) = P_i·Π_{j≠i}(1 - P_j 1_{S_j})
    on ∂S_i, times n for the position and tan θ for the height. The forward's miss factors are kept
    for it when the batch fits one chunk, and recomputed chunk by chunk otherwise.
    """

    @staticmethod
    def forward(ctx: Any, drones: Tensor, forest: CoverageForest, params: CoverageParams) -> Tensor:
        ctx.forest, ctx.params = forest, params
        ctx.save_for_backward(drones)
        points, mass = (t.to(drones.dtype) for t in forest.active)  # [K, 2], [K]
        parts = chunks(drones.shape[0], drones.shape[1] * points.shape[0])
        rewards = []
        for part in parts:
            miss = _miss_at(drones[part], points, params)  # [b, m, K]
            rewards.append((1 - miss.prod(dim=1)) @ mass)
        ctx.miss = miss if ctx.needs_input_grad[0] and len(parts) == 1 else None
        return torch.cat(rewards)

    @staticmethod
    def backward(ctx: Any, grad_output: Tensor) -> tuple[Tensor, None, None]:
        (drones,) = ctx.saved_tensors
        forest, params = ctx.forest, ctx.params
        points, mass = (t.to(drones.dtype) for t in forest.active)
        if ctx.miss is not None:
            interior = _interior_term(drones, ctx.miss, mass, params)
            ctx.miss = None
        else:
            interior = torch.cat(
                [
                    _interior_term(drones[part], _miss_at(drones[part], points, params), mass, params)
                    for part in chunks(drones.shape[0], drones.shape[1] * points.shape[0])
                ]
            )
        gradient = _with_interior(_boundary_terms(drones, forest, params), interior)
        return gradient * grad_output[:, None, None], None, None


def _interior_term(drones: Tensor, miss: Tensor, mass: Tensor, params: CoverageParams) -> Tensor:
    """[b, m, 3] and their miss factors [b, m, K] -> the interior term ∂r/∂h_i [b, m]:
    P_H'(h_i)·Σ_k w_k 1[q_k ∈ S_i] Π_{j≠i} miss_jk."""
    others = _exclusive_products(miss, dim=1)  # [b, m, K]
    inside = miss < 1  # in S_i with P_i > 0 (P_i = 0 adds nothing either way)
    return ((others * inside) @ mass) * sensing_quality_slope(drones[..., 2], params)


def surveillance_window_bins(drones: Tensor, forest: CoverageForest, params: CoverageParams) -> int:
    """P, the bins in each drone's window for this batch (wide enough for its largest disc)."""
    return forest.window_bins(_largest_radius(drones, params))


def _largest_radius(drones: Tensor, params: CoverageParams) -> float:
    return float(drones[..., 2].detach().max()) * params.tan_view


def _windows(
    drones: Tensor, forest: CoverageForest, params: CoverageParams, radius: float
) -> tuple[Tensor, Tensor, Tensor]:
    """(mass [b, m, P], miss [b, m(i), P, m(j)] = 1 - P_H(h_j)·1[q ∈ S_j], inside [b, m, P, m]) at the
    bins of drone i's window (every window `radius` wide)."""
    mass, x, y = (t.flatten(-2).to(drones.dtype) for t in forest.window(drones[..., :2], radius))  # [b, m, P]
    disc = drones[..., 2] * params.tan_view  # [b, m]
    dx = x[..., None] - drones[:, None, None, :, 0]  # [b, m, P, m]
    dy = y[..., None] - drones[:, None, None, :, 1]
    inside = dx * dx + dy * dy <= disc[:, None, None, :].square()
    quality = sensing_quality(drones[..., 2], params)  # [b, m]
    return mass, 1 - quality[:, None, None, :] * inside, inside


def _windowed_interior(drones: Tensor, mass: Tensor, miss: Tensor, params: CoverageParams) -> Tensor:
    """The interior term ∂r/∂h_i [b, m] from drone i's window (mass [b, m, P], miss [b, m, P, m])."""
    own = torch.eye(drones.shape[1], dtype=torch.bool)[None, :, None, :]
    others = torch.where(own, torch.ones_like(miss), miss).prod(-1)  # [b, m, P]: Π_{j≠i} miss_j
    covering = (torch.where(own, miss, torch.ones_like(miss)) < 1).any(-1)  # [b, m, P]: in S_i, P_i > 0
    return (others * covering * mass).sum(-1) * sensing_quality_slope(drones[..., 2], params)


class WindowedSurveillance(torch.autograd.Function):
    """`SurveillanceReward` summed over a window of bins around each drone. A bin inside c discs is
    met in c windows, so each meeting counts 1/c; the backward is the same theorem (interior term
    over the window, boundary term on each circle). Windows are kept for the backward when the
    batch fits one chunk, and rebuilt chunk by chunk otherwise."""

    @staticmethod
    def forward(ctx: Any, drones: Tensor, forest: CoverageForest, params: CoverageParams) -> Tensor:
        ctx.forest, ctx.params = forest, params
        ctx.save_for_backward(drones)
        m = drones.shape[1]
        ctx.radius = radius = _largest_radius(drones, params)
        ctx.per_row = m * m * forest.window_bins(radius)
        parts = chunks(drones.shape[0], ctx.per_row)
        own = torch.eye(m, dtype=torch.bool)[None, :, None, :]  # [1, m, 1, m]
        rewards = []
        for part in parts:
            mass, miss, inside = _windows(drones[part], forest, params, radius)  # [b, m, P(, m)]
            in_own = (inside & own).any(-1)  # [b, m, P]: q ∈ S_i
            share = in_own / inside.sum(-1).clamp(min=1).to(
                drones.dtype
            )  # [b, m, P]: 1/c for the discs holding q
            rewards.append((share * mass * (1 - miss.prod(-1))).sum((-1, -2)))
        ctx.windows = (mass, miss) if ctx.needs_input_grad[0] and len(parts) == 1 else None
        return torch.cat(rewards)

    @staticmethod
    def backward(ctx: Any, grad_output: Tensor) -> tuple[Tensor, None, None]:
        (drones,) = ctx.saved_tensors
        forest, params = ctx.forest, ctx.params
        if ctx.windows is not None:
            mass, miss = ctx.windows
            interior = _windowed_interior(drones, mass, miss, params)
            ctx.windows = None
        else:
            parts = []
            for part in chunks(drones.shape[0], ctx.per_row):
                mass, miss, _ = _windows(drones[part], forest, params, ctx.radius)
                parts.append(_windowed_interior(drones[part], mass, miss, params))
            interior = torch.cat(parts)
        gradient = _with_interior(_boundary_terms(drones, forest, params), interior)
        return gradient * grad_output[:, None, None], None, None


# --- a lumberjack's chop value ---------------------------------------------------------------------


class ChopValue(torch.autograd.Function):
    """V_j = κ ∫_{S_A,j ∩ Q} ρ: lumberjacks [B, n, 2] -> [B, n], summed over every bin holding trees;
    backward: κ ∮_{∂S_A,j} ρ n (the theorem with f = κ inside the disc, so only its boundary term)."""

    @staticmethod
    def forward(ctx: Any, lumberjacks: Tensor, forest: CoverageForest, params: CoverageParams) -> Tensor:
        ctx.forest, ctx.params = forest, params
        ctx.save_for_backward(lumberjacks)
        points, mass = (t.to(lumberjacks.dtype) for t in forest.active)
        values = []
        radius_sq = params.chop_radius**2
        for part in chunks(lumberjacks.shape[0], lumberjacks.shape[1] * points.shape[0]):
            dx = points[:, 0] - lumberjacks[part, :, 0, None]  # [b, n, K]
            dy = points[:, 1] - lumberjacks[part, :, 1, None]
            values.append((dx * dx + dy * dy <= radius_sq).to(mass.dtype) @ mass * params.chop_value)
        return torch.cat(values)

    @staticmethod
    def backward(ctx: Any, grad_output: Tensor) -> tuple[Tensor, None, None]:
        (lumberjacks,) = ctx.saved_tensors
        forest, params = ctx.forest, ctx.params
        gradients = []
        for part in chunks(lumberjacks.shape[0], 2 * lumberjacks.shape[1] * params.boundary_points):
            radii = torch.full(lumberjacks[part].shape[:-1], params.chop_radius, dtype=lumberjacks.dtype)
            circle, normals, arc = _circle(lumberjacks[part], radii, params.boundary_points)  # [b, n, L, 2]
            density = forest.density_at(circle)  # [b, n, L]
            gradients.append((density[..., None] * normals).sum(-2) * arc[..., None] * params.chop_value)
        return torch.cat(gradients) * grad_output[..., None], None, None


class WindowedChopValue(ChopValue):
    """`ChopValue` summed over a window of bins around each lumberjack; the backward is ChopValue's."""

    @staticmethod
    def forward(ctx: Any, lumberjacks: Tensor, forest: CoverageForest, params: CoverageParams) -> Tensor:
        ctx.forest, ctx.params = forest, params
        ctx.save_for_backward(lumberjacks)
        window = forest.window_bins(params.chop_radius)
        values = []
        for part in chunks(lumberjacks.shape[0], lumberjacks.shape[1] * window):
            chopper = lumberjacks[part]
            mass, x, y = (t.to(lumberjacks.dtype) for t in forest.window(chopper, params.chop_radius))
            dx = x - chopper[..., 0, None, None]  # [b, n, W, W]
            dy = y - chopper[..., 1, None, None]
            inside = dx * dx + dy * dy <= params.chop_radius**2
            values.append((mass * inside).sum((-1, -2)) * params.chop_value)
        return torch.cat(values)


# --- lens areas ------------------------------------------------------------------------------------


def lens_area(distance: Tensor, radius_a: Tensor, radius_b: Tensor) -> Tensor:
    """Area of the intersection of two discs (closed form), differentiable in all three by autograd."""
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


class LensArea(torch.autograd.Function):
    """`lens_area` with its gradient in closed form (fewer ops than autograd through the formula): the
    coverage gradient theorem for a lens. Moving the centres apart loses the common chord,
    ∂A/∂d = -2 h with h = √kite / (2d); growing a disc adds its arc inside the other,
    ∂A/∂r_a = 2 r_a α_a (α_a the half-angle the chord subtends at a's centre); nested discs grow
    only with the smaller one (2π r); apart, nothing moves."""

    @staticmethod
    def forward(ctx: Any, distance: Tensor, radius_a: Tensor, radius_b: Tensor) -> Tensor:
        ctx.save_for_backward(distance, radius_a, radius_b)
        return lens_area(distance, radius_a, radius_b)

    @staticmethod
    def backward(ctx: Any, grad_output: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        d, ra, rb = ctx.saved_tensors
        partial = (d < ra + rb) & (d > (ra - rb).abs())
        dp = torch.where(partial, d, torch.ones_like(d))
        cos_a = ((dp * dp + ra * ra - rb * rb) / (2 * dp * ra.clamp(min=1e-300))).clamp(-1.0, 1.0)
        cos_b = ((dp * dp + rb * rb - ra * ra) / (2 * dp * rb.clamp(min=1e-300))).clamp(-1.0, 1.0)
        half_chord = ra * (1 - cos_a * cos_a).clamp(min=0).sqrt()
        zero = torch.zeros_like(d)
        nested = ~partial & (d <= (ra - rb).abs())
        grad_d = torch.where(partial, -2 * half_chord, zero)
        grad_a = torch.where(
            partial, 2 * ra * torch.acos(cos_a), torch.where(nested & (ra <= rb), 2 * math.pi * ra, zero)
        )
        grad_b = torch.where(
            partial, 2 * rb * torch.acos(cos_b), torch.where(nested & (rb < ra), 2 * math.pi * rb, zero)
        )
        return grad_d * grad_output, grad_a * grad_output, grad_b * grad_output
