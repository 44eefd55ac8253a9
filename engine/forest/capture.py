"""Capture sets of the forest game: where a guard must stand to ambush a lumberjack (SPEC §2).

A lumberjack stopping at (ρ, φ) walks the radial segment from ρ·(cos φ, sin φ) to the boundary;
a guard ambushes it within R_g of that segment, so its capture set is a capsule (a segment's
R_g-neighbourhood) cut to the disc. Shapely holds each as a polygon whose arcs are chords between
points on the true arcs: inscribed, so any point of a polygon truly ambushes (up to the rule's
1e-12 tolerance). The defender's oracle (Algorithm 3) and its exact best response for one guard
both work on these polygons.
"""

from __future__ import annotations

import numpy as np
import shapely

DISK = shapely.Point(0.0, 0.0).buffer(1.0, quad_segs=16)
"""the forest, inscribed: guards stand inside it"""


def stop_cartesian(stops: np.ndarray) -> np.ndarray:
    """[L, 2] polar stops -> [L, 2] cartesian."""
    return np.stack((stops[:, 0] * np.cos(stops[:, 1]), stops[:, 0] * np.sin(stops[:, 1])), -1)


def capture_sets(stops: np.ndarray, guard_radius: float, segments: int = 4) -> np.ndarray:
    """[L, 2] polar stops -> [L] shapely polygons: the guard positions that ambush each lumberjack
    (`segments` chords per quarter circle)."""
    ends = np.stack((np.cos(stops[:, 1]), np.sin(stops[:, 1])), -1)
    path = np.stack((stop_cartesian(stops), ends), axis=1)  # [L, 2 endpoints, 2]
    capsules = shapely.buffer(shapely.linestrings(path), guard_radius, quad_segs=segments)
    return shapely.intersection(capsules, DISK)


def axes_close(stops: np.ndarray, guard_radius: float) -> np.ndarray:
    """[L, L]: the two radial paths pass within 2 R_g (else their capture sets cannot meet)."""
    ends = np.stack((np.cos(stops[:, 1]), np.sin(stops[:, 1])), -1)
    lines = shapely.linestrings(np.stack((stop_cartesian(stops), ends), axis=1))
    distance = shapely.distance(lines[:, None], lines[None, :])  # [L, L]
    return distance <= 2 * guard_radius + 1e-9


def meeting_points(stops: np.ndarray, guard_radius: float, segments: int = 16) -> np.ndarray:
    """[L, 2] polar stops -> [K, 2] cartesian guard positions among which lies a best single-guard
    answer to any mix over these stops, up to the polygons' chords (≤ R_g·(1 - cos(π/4s))).

    A guard's reward against a mix over stops is constant on each cell of the arrangement of the
    capture polygons, and the best cell is the intersection of some of them: a convex polygon
    whose vertices are each a vertex of one polygon or a crossing of two polygons' edges, hence a
    vertex of one polygon or of the intersection of two. So the candidates are the vertices of
    every polygon and of every meeting pair, with each pair's centroid (an interior point, robust to
    rounding at the edges).
    """
    sets = capture_sets(stops, guard_radius, segments)
    first, second = np.nonzero(np.triu(axes_close(stops, guard_radius), k=1))
    pairs = shapely.intersection(sets[first], sets[second])
    pairs = pairs[~shapely.is_empty(pairs)]
    return np.concatenate(
        (
            shapely.get_coordinates(sets),
            shapely.get_coordinates(pairs),
            shapely.get_coordinates(shapely.centroid(pairs)),
        )
    )
