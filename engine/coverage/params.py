"""The coverage games' constants (SPEC §3) and the drones' sensing quality P_H."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

MAX_DRONES = 16
MAX_LUMBERJACKS = 16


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
