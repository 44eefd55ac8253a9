"""`CoverageForest`s from what jobs are given: a wire forest (`schemas.coverage_forest.CoverageForestInput`,
validated at submit) or a stored forest (`media.records.ForestData`: its disc and its trees).

Geographic forests are projected into [-1, 1]² by the same `Projection` the schema checked samples
with; their density raster covers the boundary's lon/lat box, so it is resampled onto the grid's
bins here (a bin takes the raster cell under its centre, nothing outside the box).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
import torch
from shapely.geometry.base import BaseGeometry

from engine.coverage.field import CoverageForest, Grid, disc_forest_geometry
from media.records import ForestData
from schemas.coverage_forest import CoverageForestInput
from schemas.geometry import Projection

Rings = list[list[list[tuple[float, float]]]]
"""polygons[p][r] = the ring's (x, y) points in [-1, 1]² (ring 0 the shell)"""


@dataclass(frozen=True)
class BuiltForest:
    forest: CoverageForest
    rings: Rings
    """the outline, for pictures"""
    projection: Projection | None = None
    """lon/lat -> square, for geographic forests"""


def _project(points: list[list[float]], projection: Projection | None) -> list[tuple[float, float]]:
    if projection is None:
        return [(float(p[0]), float(p[1])) for p in points]
    return [projection.forward(p[0], p[1]) for p in points]


def boundary_geometry(rings: Rings) -> BaseGeometry:
    """The (Multi)Polygon of the rings; ValueError if shapely finds it invalid (which the submit-time
    check rules out but for float rounding at a near-contact)."""
    parts = [shapely.Polygon(polygon[0], polygon[1:]) for polygon in rings]
    geometry = parts[0] if len(parts) == 1 else shapely.MultiPolygon(parts)
    if not geometry.is_valid:
        raise ValueError(f"the boundary is not a valid polygon: {shapely.is_valid_reason(geometry)}")
    return geometry


def _geographic_raster(
    values: np.ndarray, rings: list[list[list[list[float]]]], projection: Projection, grid: Grid
) -> np.ndarray:
    """A raster over the boundary's lon/lat box (row 0 south) -> [B1, B2] values on the grid's bins."""
    lons = [p[0] for polygon in rings for ring in polygon for p in ring]
    lats = [p[1] for polygon in rings for ring in polygon for p in ring]
    x0, y0 = projection.forward(min(lons), min(lats))
    x1, y1 = projection.forward(max(lons), max(lats))
    centres = grid.centres.numpy()  # [B1, B2, 2]
    u = (centres[..., 0] - x0) / (x1 - x0)
    v = (centres[..., 1] - y0) / (y1 - y0)
    inside = (u >= 0) & (u < 1) & (v >= 0) & (v < 1)
    rows = np.clip((v * values.shape[0]).astype(np.int64), 0, values.shape[0] - 1)
    columns = np.clip((u * values.shape[1]).astype(np.int64), 0, values.shape[1] - 1)
    return np.where(inside, values[rows, columns], 0.0)


def coverage_forest(spec: CoverageForestInput, grid: Grid) -> BuiltForest:
    """The forest a job input describes, on `grid`."""
    projection = spec.projection()
    source = spec.polygons()
    rings = [[_project(ring, projection) for ring in polygon] for polygon in source]
    geometry = boundary_geometry(rings)
    density = spec.density
    if density.trees is not None:
        trees = torch.tensor(_project(density.trees, projection), dtype=torch.float64)
        forest = CoverageForest.from_trees(geometry, trees, grid)
        if forest.total <= 0:
            raise ValueError("no tree lies inside the boundary")
    elif density.grid is not None:
        assert density.total is not None  # the schema pairs them
        values = np.asarray(density.grid, dtype=np.float64)
        if projection is not None:
            values = _geographic_raster(values, source, projection, grid)
        forest = CoverageForest.from_grid(geometry, torch.from_numpy(values), density.total, grid)
    else:
        assert density.uniform is not None
        forest = CoverageForest.uniform(geometry, density.uniform, grid)
    return BuiltForest(forest, rings, projection)


def stored_coverage_forest(data: ForestData, grid: Grid) -> BuiltForest:
    """A forest of `POST /v1/forests` as a coverage forest: the unit disc, its trees or its density
    (stored with row 0 at y = +1, flipped to the grid's row 0 at y = -1)."""
    geometry = disc_forest_geometry()
    ring = [(float(x), float(y)) for x, y in np.asarray(geometry.exterior.coords)[:-1]]
    if data.trees is not None:
        forest = CoverageForest.from_trees(
            geometry, torch.from_numpy(np.asarray(data.trees, np.float64)), grid
        )
    elif data.density is not None:
        values = torch.from_numpy(np.ascontiguousarray(np.flipud(np.asarray(data.density, np.float64))))
        forest = CoverageForest.from_grid(geometry, values, data.trees_total, grid)
    else:
        raise ValueError("the forest has neither trees nor a density")
    return BuiltForest(forest, [[ring]])
