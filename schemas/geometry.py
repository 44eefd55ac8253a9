"""Polygon validity and the lon/lat projection of coverage forests, in pure Python: the API checks
boundaries at submit, and schemas import nothing but pydantic (no shapely, no engine).

`polygon_problem` decides whether rings make a valid (Multi)Polygon in the sense the engine's
shapely needs, stricter in one way: no two rings (nor a ring and itself) may meet at all, except
consecutive edges at their shared vertex. Shapely would also accept a hole touching its shell at a
single point; refusing it keeps the check simple and every accepted boundary valid.

The check: each ring needs 3 distinct vertices and no spike (an edge folding back along the
previous one); then a Shamos–Hoey sweep (O(n log n), stops at the first contact) finds whether any
two non-consecutive edges meet; with no contacts, containment is decided by one vertex per ring:
every hole inside its shell and outside the other holes, no polygon of a MultiPolygon inside
another's filled area.

`Projection` maps lon/lat (degrees) into [-1, 1]²: equirectangular at the bounding box's middle
latitude (x = Δlon·cos φ₀, y = Δlat), centred on the box and scaled so its longer side spans
[-FIT, FIT] (the aspect is kept).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

Point = tuple[float, float]
Loc = tuple[int, ...]
FIT = 0.98
"""a geographic forest's longer side spans [-FIT, FIT] once projected"""
EARTH_RADIUS_M = 6_371_008.8
"""mean Earth radius: a degree of latitude is π R / 180 ≈ 111.2 km"""


@dataclass(frozen=True)
class Ring:
    """A ring's distinct vertices (no closing repeat, no consecutive duplicates), each with its index
    in the input (for error pointers)."""

    points: list[Point]
    indices: list[int]


@dataclass(frozen=True)
class GeometryProblem:
    loc: Loc
    """where, relative to the boundary: (polygon, ring, vertex) indices, as deep as known"""
    message: str


def clean_ring(coordinates: Sequence[Sequence[float]]) -> Ring:
    """A ring's distinct vertices, open (the closing repeat of GeoJSON rings is dropped)."""
    points: list[Point] = []
    indices: list[int] = []
    for index, position in enumerate(coordinates):
        point = (float(position[0]), float(position[1]))
        if not points or point != points[-1]:
            points.append(point)
            indices.append(index)
    while len(points) > 1 and points[-1] == points[0]:
        points.pop()
        indices.pop()
    return Ring(points, indices)


def signed_area(points: Sequence[Point]) -> float:
    """The shoelace area, positive for a counter-clockwise ring."""
    total = 0.0
    count = len(points)
    for index in range(count):
        x1, y1 = points[index]
        x2, y2 = points[(index + 1) % count]
        total += x1 * y2 - x2 * y1
    return total / 2


def _orientation(ax: float, ay: float, bx: float, by: float, cx: float, cy: float) -> float:
    return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)


def segments_meet(a: Sequence[float], b: Sequence[float]) -> bool:
    """Whether closed segments a = (x1, y1, x2, y2) and b meet (cross, touch or overlap)."""
    ax, ay, bx, by = a[0], a[1], a[2], a[3]
    cx, cy, dx, dy = b[0], b[1], b[2], b[3]
    if (
        max(ax, bx) < min(cx, dx)
        or max(cx, dx) < min(ax, bx)
        or max(ay, by) < min(cy, dy)
        or max(cy, dy) < min(ay, by)
    ):
        return False
    o1 = _orientation(ax, ay, bx, by, cx, cy)
    o2 = _orientation(ax, ay, bx, by, dx, dy)
    if (o1 > 0 and o2 > 0) or (o1 < 0 and o2 < 0):
        return False
    o3 = _orientation(cx, cy, dx, dy, ax, ay)
    o4 = _orientation(cx, cy, dx, dy, bx, by)
    return not ((o3 > 0 and o4 > 0) or (o3 < 0 and o4 < 0))


class _Edge:
    """Edge `index` of ring `ring` (of `size` vertices), from vertex `index` to the next; (ax, ay) and
    (bx, by) are its left and right ends, lexicographically by (x, y)."""

    __slots__ = ("ax", "ay", "bx", "by", "index", "ring", "size", "slope")

    def __init__(self, a: Point, b: Point, ring: int, index: int, size: int) -> None:
        (self.ax, self.ay), (self.bx, self.by) = (a, b) if a <= b else (b, a)
        self.ring, self.index, self.size = ring, index, size
        self.slope = math.inf if self.ax == self.bx else (self.by - self.ay) / (self.bx - self.ax)

    def key(self, px: float, py: float) -> tuple[float, float]:
        """Its place on the sweep line at event (px, py): its y there, then its direction onwards
        (-inf for an edge ending at x = px, whose direction no longer matters)."""
        if self.ax == self.bx:  # vertical: the point of it nearest the event
            return min(max(py, self.ay), self.by), (-math.inf if py >= self.by else math.inf)
        if px == self.bx:
            return self.by, -math.inf
        if px == self.ax:
            return self.ay, self.slope
        return self.ay + (self.by - self.ay) * (px - self.ax) / (self.bx - self.ax), self.slope

    def adjacent(self, other: _Edge) -> bool:
        """Consecutive edges of one ring (which share a vertex by construction)."""
        return self.ring == other.ring and (self.index - other.index) % self.size in (1, self.size - 1)


def _edges(rings: Sequence[Sequence[Point]]) -> list[_Edge]:
    edges = []
    for ring_number, points in enumerate(rings):
        size = len(points)
        for index in range(size):
            edges.append(_Edge(points[index], points[(index + 1) % size], ring_number, index, size))
    return edges


def first_contact(rings: Sequence[Sequence[Point]]) -> tuple[tuple[int, int], tuple[int, int]] | None:
    """Two edges, as (ring, edge index) each, that meet though they are not consecutive edges of one
    ring; None when there are none. A Shamos–Hoey sweep in (x, y) order: at each event the edge is
    tested against its neighbours on the sweep line, and against every edge through the event point."""
    edges = _edges(rings)
    events: list[tuple[float, float, int, int]] = []  # (x, y, 0 = insert | 1 = remove, edge)
    for number, edge in enumerate(edges):
        events.append((edge.ax, edge.ay, 0, number))
        events.append((edge.bx, edge.by, 1, number))
    events.sort()
    active: list[int] = []

    def meets(i: int, j: int) -> bool:
        first, second = edges[i], edges[j]
        if first.adjacent(second):
            return False
        return segments_meet(
            (first.ax, first.ay, first.bx, first.by), (second.ax, second.ay, second.bx, second.by)
        )

    def found(i: int, j: int) -> tuple[tuple[int, int], tuple[int, int]]:
        pair = sorted([(edges[i].ring, edges[i].index), (edges[j].ring, edges[j].index)])
        return pair[0], pair[1]

    def scan(number: int, position: int, step: int, px: float, py: float) -> int | None:
        """From `position` outwards by `step`: every edge through the event point, then the first other."""
        while 0 <= position < len(active):
            other = active[position]
            if other != number and meets(number, other):
                return other
            if edges[other].key(px, py)[0] != py:
                return None
            position += step
        return None

    for px, py, kind, number in events:
        edge = edges[number]
        if kind == 0:
            key = (py, edge.slope)
            position = bisect.bisect_left(active, key, key=lambda i: edges[i].key(px, py))
            active.insert(position, number)
            for start, step in ((position - 1, -1), (position + 1, 1)):
                other = scan(number, start, step, px, py)
                if other is not None:
                    return found(number, other)
        else:
            position = _position(active, number, edges, px, py)
            for start, step in ((position - 1, -1), (position + 1, 1)):
                other = scan(number, start, step, px, py)
                if other is not None:
                    return found(number, other)
            active.pop(position)
            if 0 < position < len(active) and meets(active[position - 1], active[position]):
                return found(active[position - 1], active[position])
    return None


def _position(active: list[int], number: int, edges: list[_Edge], px: float, py: float) -> int:
    """Where edge `number` is in the sweep line, at its right end (px, py): found by bisection among
    the edges ending there, or by a scan should float rounding have put it elsewhere."""
    position = bisect.bisect_left(active, (py, -math.inf), key=lambda i: edges[i].key(px, py))
    while position < len(active) and edges[active[position]].key(px, py) == (py, -math.inf):
        if active[position] == number:
            return position
        position += 1
    return active.index(number)


def inside(point: Point, ring: Sequence[Point]) -> bool:
    """Whether `point` is inside `ring` (even-odd ray casting; a point on the ring may go either way)."""
    px, py = point
    result = False
    count = len(ring)
    x1, y1 = ring[count - 1]
    for x2, y2 in ring:
        if (y1 > py) != (y2 > py) and px < x1 + (py - y1) * (x2 - x1) / (y2 - y1):
            result = not result
        x1, y1 = x2, y2
    return result


def _bounds(points: Sequence[Point]) -> tuple[float, float, float, float]:
    xs = [x for x, _ in points]
    ys = [y for _, y in points]
    return min(xs), min(ys), max(xs), max(ys)


def _within(inner: tuple[float, float, float, float], outer: tuple[float, float, float, float]) -> bool:
    return outer[0] <= inner[0] and outer[1] <= inner[1] and inner[2] <= outer[2] and inner[3] <= outer[3]


def _spike(ring: Ring) -> int | None:
    """The input index of a vertex where the ring folds back along its previous edge, if any."""
    points, count = ring.points, len(ring.points)
    for index in range(count):
        (ax, ay), (bx, by), (cx, cy) = points[index - 1], points[index], points[(index + 1) % count]
        cross = (bx - ax) * (cy - by) - (by - ay) * (cx - bx)
        if cross == 0 and (bx - ax) * (cx - bx) + (by - ay) * (cy - by) < 0:
            return ring.indices[index]
    return None


def polygon_problem(polygons: Sequence[Sequence[Sequence[Sequence[float]]]]) -> GeometryProblem | None:
    """Why polygons[p][r] (ring 0 the shell, then holes; each a list of [x, y, ...] positions) are not
    a valid (Multi)Polygon, or None. `loc` is (p, r) or (p, r, vertex) into the input."""
    cleaned: list[list[Ring]] = []
    for p, polygon in enumerate(polygons):
        rings = []
        for r, coordinates in enumerate(polygon):
            ring = clean_ring(coordinates)
            if len(ring.points) < 3:
                return GeometryProblem((p, r), "a ring needs at least 3 distinct vertices")
            vertex = _spike(ring)
            if vertex is not None:
                return GeometryProblem((p, r, vertex), f"the ring folds back on itself at vertex {vertex}")
            rings.append(ring)
        cleaned.append(rings)
    flat = [(p, r, ring) for p, rings in enumerate(cleaned) for r, ring in enumerate(rings)]
    contact = first_contact([ring.points for _, _, ring in flat])
    if contact is not None:
        (first, edge), (second, other_edge) = contact
        p, r, ring = flat[first]
        q, s, other = flat[second]
        vertex, other_vertex = ring.indices[edge], other.indices[other_edge]
        if first == second:
            message = (
                f"the ring crosses or touches itself: edges from vertices {vertex} and {other_vertex} meet"
            )
        else:
            where = f"ring {s}" if p == q else f"polygon {q}, ring {s}"
            message = (
                f"the edge from vertex {vertex} meets {where} (edge from vertex {other_vertex}): "
                "rings may not cross or touch"
            )
        return GeometryProblem((p, r, vertex), message)
    for p, r, ring in flat:
        if signed_area(ring.points) == 0:  # a simple ring has an area: a safety net for rounding
            return GeometryProblem((p, r), "the ring encloses no area")
    # No contacts: one vertex of a ring tells whether it is inside another.
    boxes = [[_bounds(ring.points) for ring in rings] for rings in cleaned]
    for p, rings in enumerate(cleaned):
        shell = rings[0].points
        for r in range(1, len(rings)):
            hole = rings[r].points
            if not _within(boxes[p][r], boxes[p][0]) or not inside(hole[0], shell):
                return GeometryProblem((p, r), f"hole {r} lies outside its shell")
            for t in range(1, r):
                if _within(boxes[p][r], boxes[p][t]) and inside(hole[0], rings[t].points):
                    return GeometryProblem((p, r), f"hole {r} lies inside hole {t}")
                if _within(boxes[p][t], boxes[p][r]) and inside(rings[t].points[0], hole):
                    return GeometryProblem((p, t), f"hole {t} lies inside hole {r}")
    for p, rings in enumerate(cleaned):
        for q in range(len(cleaned)):
            if q == p or not _within(boxes[q][0], boxes[p][0]):
                continue
            corner = cleaned[q][0].points[0]
            if inside(corner, rings[0].points) and not any(inside(corner, hole.points) for hole in rings[1:]):
                return GeometryProblem((q,), f"polygon {q} overlaps polygon {p}: the parts must be disjoint")
    return None


@dataclass(frozen=True)
class Projection:
    """lon/lat degrees <-> the forest's [-1, 1]² (equirectangular at `lat0`, then scaled)."""

    lon0: float
    lat0: float
    """the bounding box's centre"""
    scale: float
    """square units per degree of latitude"""

    @property
    def cos_lat(self) -> float:
        return math.cos(math.radians(self.lat0))

    @property
    def metres_per_unit(self) -> float:
        return math.pi * EARTH_RADIUS_M / 180 / self.scale

    @classmethod
    def fit(cls, points: Iterable[Sequence[float]]) -> Projection:
        """The projection that fits these lon/lat points' bounding box into [-FIT, FIT]²."""
        lons, lats = [], []
        for position in points:
            lons.append(float(position[0]))
            lats.append(float(position[1]))
        lon0, lat0 = (min(lons) + max(lons)) / 2, (min(lats) + max(lats)) / 2
        cos_lat = math.cos(math.radians(lat0))
        half = max((max(lons) - min(lons)) / 2 * cos_lat, (max(lats) - min(lats)) / 2)
        if not half > 0:
            raise ValueError("the boundary has no extent")
        return cls(lon0, lat0, FIT / half)

    def forward(self, lon: float, lat: float) -> Point:
        return (lon - self.lon0) * self.cos_lat * self.scale, (lat - self.lat0) * self.scale

    def inverse(self, x: float, y: float) -> Point:
        return self.lon0 + x / (self.scale * self.cos_lat), self.lat0 + y / self.scale
