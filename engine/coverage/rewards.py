"""Rewards of the spatial coverage games (SPEC §3, dissertation §3.3.5–3.3.6, chapter 7), batched,
with gradients from the coverage gradient theorem (eq. 7.2, `engine.coverage.kernels`) instead of
learned reward models.

Drones are u_i = (x_i, y_i, h_i) ∈ [-1, 1]² × [0, 1]; drone i sees the disc S_i of radius
h_i·tan θ with quality P_H(h_i). Lumberjacks are p_j = (x_j, y_j), each chopping the disc of
radius R_L. Integrals over the forest are masked sums over the bins of a `CoverageForest`; a point
is in a disc when its bin's anchor is. Each integral sums every bin with trees or only a window
of bins around each disc, whichever touches fewer elements: the same value and gradient.
"""

from __future__ import annotations

import torch
from torch import Tensor

from engine.coverage.field import CoverageForest
from engine.coverage.kernels import (
    ChopValue,
    LensArea,
    SurveillanceReward,
    WindowedChopValue,
    WindowedSurveillance,
    lens_area,
    surveillance_window_bins,
)
from engine.coverage.params import (
    MAX_DRONES,
    MAX_LUMBERJACKS,
    CoverageParams,
    sensing_quality,
    sensing_quality_slope,
)

__all__ = [
    "MAX_DRONES",
    "MAX_LUMBERJACKS",
    "CoverageParams",
    "adversarial_rewards",
    "attacker_rewards",
    "capture_probabilities",
    "chop_values",
    "lens_area",
    "sensing_quality",
    "sensing_quality_slope",
    "surveillance_reward",
]


def surveillance_reward(drones: Tensor, forest: CoverageForest, params: CoverageParams) -> Tensor:
    """r_D,1p = ∫_Q cvg ρ for drones [..., m, 3] -> [...], differentiable by the theorem.

    Windowed when m windows hold fewer bins than the forest's bins with trees (the windowed kernel
    meets each bin once per drone whose window holds it: [B, m, P, m] against [B, m, K])."""
    shape, m = drones.shape[:-2], drones.shape[-2]
    flat = drones.reshape(-1, m, 3)
    if flat.shape[0] == 0:
        return drones.sum((-1, -2)) * 0  # still on the graph, so an empty batch can be backpropagated
    kernel: type[torch.autograd.Function] = SurveillanceReward
    if m * surveillance_window_bins(flat, forest, params) < forest.active[1].numel():
        kernel = WindowedSurveillance
    values: Tensor = kernel.apply(flat, forest, params)
    return values.reshape(shape)


def chop_values(lumberjacks: Tensor, forest: CoverageForest, params: CoverageParams) -> Tensor:
    """V(p) = κ·(trees within R_L of p) for lumberjacks [..., 2] -> [...], differentiable (theorem)."""
    shape = lumberjacks.shape[:-1]
    flat = lumberjacks.reshape(-1, 1, 2)  # [P, 1, 2]
    if flat.shape[0] == 0:
        return lumberjacks.sum(-1) * 0
    window = forest.window_bins(params.chop_radius)
    kernel: type[torch.autograd.Function] = ChopValue
    if window < forest.active[1].numel():
        kernel = WindowedChopValue
    values: Tensor = kernel.apply(flat, forest, params)
    return values.reshape(shape)


def capture_probabilities(
    drones: Tensor, lumberjacks: Tensor, params: CoverageParams, sparse: bool = False
) -> Tensor:
    """P_C,ij = P_H(h_i)·(1 - exp(-K_a α_ij / normaliser)): drones [..., m, 3], lumberjacks [..., n, 2]
    -> [..., m, n], the leading dimensions broadcasting.

    α_ij = 0 exactly when ||p_j - p_i|| >= R_L + h_i tan θ, so drones outside I_j never catch j.
    `sparse`: evaluate the lens areas only where the discs overlap (most pairs, on a search grid)."""
    radius = drones[..., 2] * params.tan_view  # [..., m]
    dx = drones[..., :, None, 0] - lumberjacks[..., None, :, 0]  # [..., m, n]
    dy = drones[..., :, None, 1] - lumberjacks[..., None, :, 1]
    distance = (dx * dx + dy * dy).clamp(min=1e-18).sqrt()
    reach = radius[..., None].expand_as(distance)
    if sparse:
        near = distance < reach + params.chop_radius
        overlap = torch.zeros_like(distance)
        d, r = distance[near], reach[near]
        overlap[near] = LensArea.apply(d, r, torch.full_like(d, params.chop_radius))
    else:
        overlap = LensArea.apply(distance, reach, torch.full_like(distance, params.chop_radius))
    quality = sensing_quality(drones[..., 2], params)[..., None]  # [..., m, 1]
    return quality * (1 - torch.exp(-params.capture_rate * overlap / params.normaliser))


def attacker_rewards(drones: Tensor, lumberjacks: Tensor, values: Tensor, params: CoverageParams) -> Tensor:
    """r_A = Σ_j V_j (2 Π_i (1 - P_C,ij) - 1) with the chop values given (so a lumberjack's V is
    computed once however many drone samples it meets).

    drones [..., m, 3], lumberjacks [..., n, 2] and values [..., n] broadcast over the leading batch
    dimensions -> r_A [...]. Differentiable in all three."""
    escape = (1 - capture_probabilities(drones, lumberjacks, params)).prod(dim=-2)  # [..., n]
    return (values * (2 * escape - 1)).sum(-1)


def adversarial_rewards(
    drones: Tensor, lumberjacks: Tensor, forest: CoverageForest, params: CoverageParams
) -> tuple[Tensor, Tensor]:
    """(r_D, r_A) [B] each: lumberjack j scores V_j with probability Π_i (1 - P_C,ij), -V_j otherwise."""
    r_attacker = attacker_rewards(drones, lumberjacks, chop_values(lumberjacks, forest, params), params)
    return -r_attacker, r_attacker
