"""The discretisation framework of chapter 7 (§7.2.4, appendix B.2): the target space, not the actions.

[-1, 1]² is cut into `bins` × `bins` square bins (200 × 200 by default); spatial maps are
[B1, B2] tensors with row 0 at y = -1 and column 0 at x = -1. A shape is a [B1, B2] class map
(`EXTERIOR`, `BOUNDARY`, `INTERIOR`; `one_hot` gives the thesis's (B1, B2, 3) binary tensors),
made for polygons by the divide-and-conquer filler of appendix B.2 (a box disjoint from the shape
is exterior, one within it interior, any other is split until it is one bin: boundary), and for
discs in closed form. A `CoverageForest` holds the forest Q and its tree density as a mass per
bin (trees, or density × area, clipped to Q), so integrals over Q are masked sums.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import shapely
import torch
from shapely.geometry.base import BaseGeometry
from torch import Tensor

EXTERIOR, BOUNDARY, INTERIOR = 0, 1, 2
DEFAULT_BINS = 200
MAX_BINS = 1000
"""bins per side at most: the per-bin tensors of a batch grow with its square"""


@dataclass(frozen=True)
class Grid:
    """`bins` × `bins` square bins over [-1, 1]²."""

    bins: int = DEFAULT_BINS

    def __post_init__(self) -> None:
        if not 2 <= self.bins <= MAX_BINS:
            raise ValueError(f"bins must be in [2, {MAX_BINS}]")

    @property
    def width(self) -> float:
        return 2.0 / self.bins

    @property
    def bin_area(self) -> float:
        return self.width**2

    @cached_property
    def centres(self) -> Tensor:
        """[B1, B2, 2] (x, y) of each bin's centre, float64."""
        ticks = -1.0 + (torch.arange(self.bins, dtype=torch.float64) + 0.5) * self.width
        y, x = torch.meshgrid(ticks, ticks, indexing="ij")
        return torch.stack((x, y), dim=-1)

    def bin_of(self, points: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """points [..., 2] -> (row, column, inside the grid), indices clamped into range."""
        column = torch.floor((points[..., 0] + 1.0) / self.width).long()
        row = torch.floor((points[..., 1] + 1.0) / self.width).long()
        inside = (column >= 0) & (column < self.bins) & (row >= 0) & (row < self.bins)
        return row.clamp(0, self.bins - 1), column.clamp(0, self.bins - 1), inside

    def boxes(
        self, rows: np.ndarray, columns: np.ndarray, rows_end: np.ndarray, columns_end: np.ndarray
    ) -> np.ndarray:
        """shapely boxes covering bins [row, row_end) × [column, column_end), vectorised."""
        w = self.width
        return shapely.box(-1 + columns * w, -1 + rows * w, -1 + columns_end * w, -1 + rows_end * w)


def one_hot(classes: Tensor) -> Tensor:
    """[..., B1, B2] class map -> [..., B1, B2, 3] binary (exterior, boundary, interior)."""
    return torch.nn.functional.one_hot(classes.long(), 3).to(torch.uint8)


def rasterise(geometry: BaseGeometry, grid: Grid) -> Tensor:
    """[B1, B2] class map of a shapely geometry (appendix B.2's divide and conquer, level by level).

    Each level tests all its boxes in one vectorised shapely call; a box is split in four (or two,
    on the edge of the grid) until it is a single bin.
    """
    classes = np.zeros((grid.bins, grid.bins), dtype=np.uint8)
    shapely.prepare(geometry)
    # pending boxes as [row, column, row_end, column_end]
    pending = np.array([[0, 0, grid.bins, grid.bins]], dtype=np.int64)
    while len(pending):
        boxes = grid.boxes(pending[:, 0], pending[:, 1], pending[:, 2], pending[:, 3])
        disjoint = shapely.disjoint(geometry, boxes)
        within = ~disjoint & shapely.contains(geometry, boxes)
        for box in pending[within]:
            classes[box[0] : box[2], box[1] : box[3]] = INTERIOR
        undecided = pending[~disjoint & ~within]
        single = (undecided[:, 2] - undecided[:, 0] == 1) & (undecided[:, 3] - undecided[:, 1] == 1)
        classes[undecided[single, 0], undecided[single, 1]] = BOUNDARY
        pending = _split(undecided[~single])
    return torch.from_numpy(classes)


def _split(boxes: np.ndarray) -> np.ndarray:
    """Each box [r0, c0, r1, c1] into its (up to) four quadrants, dropping empty halves."""
    if not len(boxes):
        return boxes
    row_mid = (boxes[:, 0] + boxes[:, 2]) // 2
    column_mid = (boxes[:, 1] + boxes[:, 3]) // 2
    parts = []
    for rows in ((boxes[:, 0], row_mid), (row_mid, boxes[:, 2])):
        for columns in ((boxes[:, 1], column_mid), (column_mid, boxes[:, 3])):
            part = np.stack([rows[0], columns[0], rows[1], columns[1]], axis=1)
            parts.append(part[(part[:, 2] > part[:, 0]) & (part[:, 3] > part[:, 1])])
    return np.concatenate(parts)


def disc_classes(centres: Tensor, radii: Tensor, grid: Grid) -> Tensor:
    """Closed form for discs: centres [..., 2], radii [...] -> [..., B1, B2] class maps."""
    offset = (grid.centres - centres[..., None, None, :]).abs()  # [..., B1, B2, 2]
    half = grid.width / 2
    nearest = (offset - half).clamp(min=0).square().sum(-1)  # squared distance to the bin's nearest point
    farthest = (offset + half).square().sum(-1)
    radius_sq = radii[..., None, None].square()
    classes = torch.full(nearest.shape, BOUNDARY, dtype=torch.uint8)
    classes[farthest <= radius_sq] = INTERIOR
    classes[nearest > radius_sq] = EXTERIOR
    return classes


def area_fractions(geometry: BaseGeometry, classes: Tensor, grid: Grid) -> Tensor:
    """[B1, B2] the share of each bin inside the geometry: 1 inside, exact (shapely) on the boundary."""
    fractions = (classes == INTERIOR).to(torch.float64)
    rows, columns = (index.numpy() for index in torch.nonzero(classes == BOUNDARY, as_tuple=True))
    if len(rows):
        boxes = grid.boxes(rows, columns, rows + 1, columns + 1)
        shares = shapely.area(shapely.intersection(geometry, boxes)) / grid.bin_area
        fractions[rows, columns] = torch.from_numpy(np.clip(shares, 0.0, 1.0))
    return fractions


@dataclass(frozen=True)
class CoverageForest:
    """A forest Q ⊂ [-1, 1]² with its trees as a mass per bin (clipped to Q)."""

    geometry: BaseGeometry
    grid: Grid
    mass: Tensor
    """[B1, B2] float64 trees (or density × area) in each bin, zero outside Q"""
    classes: Tensor
    """[B1, B2] Q's class map"""
    trees: Tensor | None = None
    """[T, 2] the tree points inside Q, when the forest was given as trees"""
    anchors: Tensor | None = None
    """[B1, B2, 2] where each bin's mass sits: its trees' centroid (tree forests), else the bin centre"""

    @property
    def total(self) -> float:
        return float(self.mass.sum())

    @cached_property
    def density(self) -> Tensor:
        """[B1, B2] mass per unit area (for line integrals across bins)."""
        return self.mass / self.grid.bin_area

    @cached_property
    def active(self) -> tuple[Tensor, Tensor]:
        """(points [K, 2], mass [K]) of the bins holding any mass: what every integral sums over.

        A bin's point is where its mass sits (the centroid of its trees), so a disc edge crossing a
        bin misplaces only trees on both sides of it, not the whole bin."""
        keep = self.mass > 0
        anchors = self.grid.centres if self.anchors is None else self.anchors
        return anchors[keep], self.mass[keep]

    def density_at(self, points: Tensor) -> Tensor:
        """points [..., 2] -> [...] mass per unit area of the bin each lies in (0 off the grid)."""
        row, column, inside = self.grid.bin_of(points)
        return self.density.to(points.dtype)[row, column] * inside

    def window(self, points: Tensor, radius: float) -> tuple[Tensor, Tensor, Tensor]:
        """The bins around each point that can lie within `radius` of it.

        points [..., 2] -> (mass, anchor x, anchor y), each [..., W, W] with W = 2w + 1,
        w = window_reach(radius): a bin's mass sits inside the bin, so a bin more than w rows or
        columns from the point's own bin is farther than `radius`. Bins off the grid are padding
        with no mass."""
        w = self.window_reach(radius)
        pad, mass, x, y = self._padded(w)
        row, column, _ = self.grid.bin_of(points.detach().clamp(-1.0, 1.0))  # [...]
        offsets = torch.arange(-w, w + 1) + pad
        rows = row[..., None, None] + offsets[:, None]  # [..., W, 1]
        columns = column[..., None, None] + offsets[None, :]  # [..., 1, W]
        return mass[rows, columns], x[rows, columns], y[rows, columns]

    def window_reach(self, radius: float) -> int:
        """w: the rows and columns either side of a point's bin that `window` takes for `radius`."""
        return math.floor(radius / self.grid.width) + 1

    def window_bins(self, radius: float) -> int:
        """W², the bins of one `window` for `radius`."""
        return (2 * self.window_reach(radius) + 1) ** 2

    def _padded(self, w: int) -> tuple[int, Tensor, Tensor, Tensor]:
        """(pad, mass, anchor x, anchor y), the maps padded by at least `w` empty bins per side,
        built once per forest (forests are immutable) and rebuilt only for a wider window."""
        cached: tuple[int, Tensor, Tensor, Tensor] | None = self.__dict__.get("_padded_maps")
        if cached is None or cached[0] < w:
            # at least half the grid, so most windows reuse one padding; wider windows pad again
            pad = max(w, math.ceil(2.0 / self.grid.width) // 2 + 2)
            anchors = self.grid.centres if self.anchors is None else self.anchors  # [B1, B2, 2]
            sides = (pad, pad, pad, pad)
            mass, x, y = (
                torch.nn.functional.pad(t, sides) for t in (self.mass, anchors[..., 0], anchors[..., 1])
            )
            cached = (pad, mass, x, y)
            object.__setattr__(self, "_padded_maps", cached)  # a cache on a frozen dataclass
        return cached

    def coarsened(self, bins: int) -> CoverageForest:
        """The forest on a coarser grid of about `bins` per side (a divisor of its own): each coarse
        bin holds the mass of the fine bins it covers, at their mass-weighted centroid (so still
        inside it). The same forest for any integral, with disc edges resolved to the coarse bins."""
        fine = self.grid.bins
        factor = max(
            (f for f in range(1, fine + 1) if fine % f == 0 and fine // f >= min(bins, fine)), default=1
        )
        if factor == 1:
            return self
        coarse = fine // factor
        anchors = self.grid.centres if self.anchors is None else self.anchors  # [B1, B2, 2]

        def pool(t: Tensor) -> Tensor:  # [B1, B2, ...] -> [b1, b2, ...] sums over factor × factor blocks
            shaped = t.reshape(coarse, factor, coarse, factor, *t.shape[2:])
            return shaped.sum(dim=(1, 3))

        mass = pool(self.mass)
        centroids = pool(anchors * self.mass[..., None]) / mass.clamp(min=1e-300)[..., None]
        grid = Grid(coarse)
        coarse_anchors = torch.where(mass[..., None] > 0, centroids, grid.centres)
        classes = self.classes.reshape(coarse, factor, coarse, factor)
        lowest, highest = classes.amin(dim=(1, 3)), classes.amax(dim=(1, 3))
        pooled = torch.where(lowest == highest, lowest, torch.full_like(lowest, BOUNDARY))
        return CoverageForest(self.geometry, grid, mass, pooled, self.trees, coarse_anchors)

    @classmethod
    def from_trees(cls, geometry: BaseGeometry, trees: Tensor, grid: Grid | None = None) -> CoverageForest:
        """Trees [T, 2] weigh 1 each; those outside Q are dropped."""
        grid = grid or Grid()
        points = trees.to(torch.float64).reshape(-1, 2)
        shapely.prepare(geometry)
        inside_q = shapely.contains_xy(geometry, points[:, 0].numpy(), points[:, 1].numpy())
        kept = points[torch.from_numpy(inside_q)]
        row, column, inside = grid.bin_of(kept)
        kept, row, column = kept[inside], row[inside], column[inside]
        flat = row * grid.bins + column
        mass = torch.zeros(grid.bins * grid.bins, dtype=torch.float64)
        mass.index_add_(0, flat, torch.ones(len(kept), dtype=torch.float64))
        sums = torch.zeros(grid.bins * grid.bins, 2, dtype=torch.float64).index_add_(0, flat, kept)
        centroids = sums / mass.clamp(min=1)[:, None]
        anchors = torch.where(mass[:, None] > 0, centroids, grid.centres.reshape(-1, 2))
        return cls(
            geometry,
            grid,
            mass.reshape(grid.bins, grid.bins),
            rasterise(geometry, grid),
            kept,
            anchors.reshape(grid.bins, grid.bins, 2),
        )

    @classmethod
    def from_grid(
        cls, geometry: BaseGeometry, values: Tensor, total: float, grid: Grid | None = None
    ) -> CoverageForest:
        """A density raster [R, C] (row 0 at y = -1, any size) over [-1, 1]², scaled to `total` trees in Q."""
        grid = grid or Grid()
        values = values.to(torch.float64)
        if values.shape != (grid.bins, grid.bins):  # resample: each bin takes its centre's raster cell
            rows = ((grid.centres[..., 1] + 1) / 2 * values.shape[0]).long().clamp(0, values.shape[0] - 1)
            columns = ((grid.centres[..., 0] + 1) / 2 * values.shape[1]).long().clamp(0, values.shape[1] - 1)
            values = values[rows, columns]
        classes = rasterise(geometry, grid)
        mass = values.clamp(min=0) * area_fractions(geometry, classes, grid)
        if float(mass.sum()) <= 0:
            raise ValueError("the density is zero everywhere inside the forest")
        return cls(geometry, grid, mass * (total / mass.sum()), classes)

    @classmethod
    def uniform(cls, geometry: BaseGeometry, total: float, grid: Grid | None = None) -> CoverageForest:
        grid = grid or Grid()
        return cls.from_grid(geometry, torch.ones(grid.bins, grid.bins, dtype=torch.float64), total, grid)


def disc_forest_geometry(radius: float = 1.0, segments: int = 1024) -> BaseGeometry:
    """The forest game's disc as a polygon (a stored forest used as a coverage forest)."""
    angles = np.linspace(0, 2 * math.pi, segments, endpoint=False)
    return shapely.Polygon(np.stack([radius * np.cos(angles), radius * np.sin(angles)], axis=1))
