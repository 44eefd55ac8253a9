"""The coverage forest on the wire (SPEC §3, API.md): what `coverage.solve` and `coverage.evaluate` play on.

A coverage forest is `{"boundary", "density", "geographic"?}` or a stored forest's id (its disc is
the boundary, its trees or density the density):

- `boundary`: a ring `[[x, y], ...]` or a GeoJSON Polygon / MultiPolygon (holes allowed), in [-1, 1]²,
  or in lon/lat degrees when `geographic` is true or the GeoJSON names CRS84 / EPSG:4326 in a `crs`
  member. Geographic forests are projected into the square (`schemas.geometry.Projection`).
- `density`: `{"trees": [[x, y], ...]}` (each tree weighs 1), `{"grid": [[...]], "total": T}` (a raster,
  row 0 at the bottom: y = -1, or the boundary box's south edge when geographic; T trees in all inside
  the forest) or `{"uniform": T}`.

Everything decidable about a forest is decided here, at submit: shapes, caps, coordinate ranges and
the geometry's validity (`schemas.geometry`, pure Python). Each rule JSON Schema can state is in the
models' schemas too; the others are listed in tests/service/schemathesis_hooks.py.

Union-typed fields (`forest`, `boundary`) are read by a wrap validator that picks the branch by the
JSON type, so errors point into the input (`/input/forest/boundary/coordinates/1/3/0`), not at
a union member's name.

Over 400 lines on purpose: the inline coverage forest (rings, GeoJSON, densities) with the
validators that point errors into it.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    FiniteFloat,
    TypeAdapter,
    ValidationError,
    ValidatorFunctionWrapHandler,
    WrapValidator,
    model_validator,
)

from schemas.forests import UUID_PATTERN
from schemas.games import StrictInput, when_given
from schemas.geometry import Projection, polygon_problem

MAX_VERTICES = 10_000
"""boundary vertices in all (rings and polygons together)"""
MAX_RINGS = 100
"""rings in all (shells and holes)"""
MAX_TREES = 100_000
MAX_GRID_SIDE = 1000
MAX_MASS = 1e9
"""a density's total trees"""
DEFAULT_TREES = 10_000.0
MAX_LATITUDE = 85.0
"""geographic forests: |latitude| at most this (an equirectangular projection fails at the poles)"""
GEOGRAPHIC_CRS = (
    "urn:ogc:def:crs:OGC:1.3:CRS84",
    "urn:ogc:def:crs:OGC::CRS84",
    "http://www.opengis.net/def/crs/OGC/1.3/CRS84",
    "OGC:CRS84",
    "CRS84",
    "urn:ogc:def:crs:EPSG::4326",
    "http://www.opengis.net/def/crs/EPSG/0/4326",
    "EPSG:4326",
)
"""`crs.properties.name` values that mark a GeoJSON boundary as lon/lat"""

Loc = tuple[int | str, ...]
# Position schemas state the type too: with prefixItems, `items` covers only the entries after them.
LONGITUDE: dict[str, Any] = {"type": "number", "minimum": -180, "maximum": 180}
LATITUDE: dict[str, Any] = {"type": "number", "minimum": -MAX_LATITUDE, "maximum": MAX_LATITUDE}
UNIT: dict[str, Any] = {"type": "number", "minimum": -1, "maximum": 1}
HEIGHT: dict[str, Any] = {"type": "number", "minimum": 0, "maximum": 1}


def invalid(loc: Loc, message: str, value: Any = None) -> ValidationError:
    """A value error at `loc` (relative to the model or field raising it), as a ValueError raised in a
    validator would be at the field itself."""
    return ValidationError.from_exception_data(
        "coverage", [{"type": "value_error", "loc": loc, "input": value, "ctx": {"error": message}}]
    )


Vertex = Annotated[
    list[FiniteFloat],
    Field(
        min_length=2,
        max_length=2,
        json_schema_extra={"prefixItems": [LONGITUDE, LATITUDE]},
        description="[x, y] in [-1, 1]², or [lon, lat] when geographic",
    ),
]
GeoPosition = Annotated[
    list[FiniteFloat],
    Field(
        min_length=2,
        max_length=3,
        json_schema_extra={"prefixItems": [LONGITUDE, LATITUDE]},
        description="[x, y] (or [lon, lat]); a third value (altitude) is ignored",
    ),
]
Ring = Annotated[list[Vertex], Field(min_length=3, max_length=MAX_VERTICES)]
GeoRing = Annotated[list[GeoPosition], Field(min_length=3, max_length=MAX_VERTICES)]
GeoPolygonRings = Annotated[list[GeoRing], Field(min_length=1, max_length=MAX_RINGS)]


# --- the forest --------------------------------------------------------------------------------


class GeoJSONCrsName(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: Literal[GEOGRAPHIC_CRS] = Field(description="A lon/lat CRS: CRS84 or EPSG:4326.")  # type: ignore[valid-type]


class GeoJSONCrs(BaseModel):
    """GeoJSON 2008's named CRS member; only lon/lat CRSs are accepted (RFC 7946 drops the member)."""

    model_config = ConfigDict(extra="forbid")
    type: Literal["name"]
    properties: GeoJSONCrsName


class GeoJSONPolygon(BaseModel):
    """A GeoJSON Polygon: the shell, then holes (rings may be closed or open)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    type: Literal["Polygon"]
    coordinates: GeoPolygonRings
    bbox: list[FiniteFloat] | None = Field(default=None, min_length=4, max_length=6)
    crs: GeoJSONCrs | None = None


class GeoJSONMultiPolygon(BaseModel):
    """A GeoJSON MultiPolygon: disjoint polygons, each a shell then holes."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    type: Literal["MultiPolygon"]
    coordinates: list[GeoPolygonRings] = Field(min_length=1, max_length=MAX_RINGS)
    bbox: list[FiniteFloat] | None = Field(default=None, min_length=4, max_length=6)
    crs: GeoJSONCrs | None = None


_RING: TypeAdapter[list[list[float]]] = TypeAdapter(Ring)
_POLYGON = TypeAdapter(GeoJSONPolygon)
_MULTIPOLYGON = TypeAdapter(GeoJSONMultiPolygon)
BoundaryValue = list[list[float]] | GeoJSONPolygon | GeoJSONMultiPolygon


def _boundary(value: Any, handler: ValidatorFunctionWrapHandler) -> BoundaryValue:
    """A ring for an array, the GeoJSON geometry its `type` names for an object."""
    if isinstance(value, GeoJSONPolygon | GeoJSONMultiPolygon):
        return value
    if isinstance(value, list | tuple):
        return _RING.validate_python(list(value), strict=True)
    if isinstance(value, dict):
        kind = value.get("type")
        if kind == "Polygon":
            return _POLYGON.validate_python(value, strict=True)
        if kind == "MultiPolygon":
            return _MULTIPOLYGON.validate_python(value, strict=True)
        raise invalid(("type",), "a GeoJSON boundary is a 'Polygon' or a 'MultiPolygon' geometry", kind)
    raise invalid(
        (), "the boundary is a ring [[x, y], ...] or a GeoJSON Polygon / MultiPolygon object", value
    )


Boundary = Annotated[
    Ring | GeoJSONPolygon | GeoJSONMultiPolygon,
    WrapValidator(_boundary),
    Field(
        description="The forest's outline: a ring [[x, y], ...] (closed or not) or a GeoJSON Polygon / "
        f"MultiPolygon with holes; at most {MAX_VERTICES:,} vertices and {MAX_RINGS} rings in all. "
        "Rings may not cross or touch (each other or themselves); holes lie inside their shell."
    ),
]

GridValue = Annotated[FiniteFloat, Field(ge=0, le=1e12)]
GridRow = Annotated[list[GridValue], Field(min_length=1, max_length=MAX_GRID_SIDE)]


class CoverageDensity(StrictInput):
    """Exactly one of `trees`, `grid` (with `total`) or `uniform`."""

    model_config = ConfigDict(
        # _one_kind, for the document: trees alone, grid with total, or uniform alone (null is absent).
        json_schema_extra=when_given(
            "trees",
            "array",
            {
                "properties": {
                    "grid": {"type": "null"},
                    "total": {"type": "null"},
                    "uniform": {"type": "null"},
                }
            },
            when_given(
                "grid",
                "array",
                {
                    "required": ["total"],
                    "properties": {"total": {"type": "number"}, "uniform": {"type": "null"}},
                },
                {
                    "required": ["uniform"],
                    "properties": {"uniform": {"type": "number"}, "total": {"type": "null"}},
                },
            ),
        )
    )

    trees: list[Vertex] | None = Field(
        default=None,
        min_length=1,
        max_length=MAX_TREES,
        description=f"Tree positions (1 to {MAX_TREES:,}), each weighing 1; trees outside the boundary "
        "are dropped.",
    )
    grid: list[GridRow] | None = Field(
        default=None,
        min_length=1,
        max_length=MAX_GRID_SIDE,
        json_schema_extra={"contains": {"contains": {"exclusiveMinimum": 0}}},
        description=f"A density raster (rectangular, up to {MAX_GRID_SIDE}×{MAX_GRID_SIDE}, >= 0, some "
        "value > 0), row 0 at the bottom, over [-1, 1]² (geographic: over the boundary's lon/lat box).",
    )
    total: FiniteFloat | None = Field(
        default=None, gt=0, le=MAX_MASS, description="With `grid`: the trees inside the forest in all."
    )
    uniform: FiniteFloat | None = Field(
        default=None, gt=0, le=MAX_MASS, description="A uniform density: this many trees in the forest."
    )

    @model_validator(mode="after")
    def _one_kind(self) -> CoverageDensity:
        given = [name for name in ("trees", "grid", "uniform") if getattr(self, name) is not None]
        if len(given) != 1:
            raise invalid((), "give exactly one of trees, grid (with total) or uniform", given)
        if (self.grid is None) != (self.total is None):
            raise invalid(("total",), "total goes with grid (and only with it)", self.total)
        if self.grid is not None:
            width = len(self.grid[0])
            for index, row in enumerate(self.grid):
                if len(row) != width:
                    raise invalid(
                        ("grid", index), f"row {index} has {len(row)} values but row 0 has {width}", len(row)
                    )
            if not any(value > 0 for row in self.grid for value in row):
                raise invalid(("grid",), "the grid is zero everywhere: no trees", None)
        return self

    @property
    def kind(self) -> Literal["trees", "grid", "uniform"]:
        return "trees" if self.trees is not None else "grid" if self.grid is not None else "uniform"


def _default_density() -> CoverageDensity:
    return CoverageDensity(uniform=DEFAULT_TREES)


def _unit_positions(depth: int) -> dict[str, Any]:
    """JSON Schema: positions nested `depth` arrays deep have x, y in [-1, 1]."""
    schema: dict[str, Any] = {"prefixItems": [UNIT, UNIT]}
    for _ in range(depth):
        schema = {"items": schema}
    return schema


def _geojson_type(name: str) -> dict[str, Any]:
    return {"type": "object", "required": ["type"], "properties": {"type": {"const": name}}}


GEOGRAPHIC: dict[str, Any] = {
    "anyOf": [
        {"required": ["geographic"], "properties": {"geographic": {"const": True}}},
        {
            "required": ["boundary"],
            "properties": {
                "boundary": {"type": "object", "required": ["crs"], "properties": {"crs": {"type": "object"}}}
            },
        },
    ]
}
"""JSON Schema: a forest object in lon/lat (the flag, or a GeoJSON boundary with a crs)"""
UNIT_FOREST: dict[str, Any] = {
    "properties": {
        "boundary": {
            "allOf": [
                {"if": {"type": "array"}, "then": _unit_positions(1)},
                {"if": _geojson_type("Polygon"), "then": {"properties": {"coordinates": _unit_positions(2)}}},
                {
                    "if": _geojson_type("MultiPolygon"),
                    "then": {"properties": {"coordinates": _unit_positions(3)}},
                },
            ]
        },
        "density": {"properties": {"trees": _unit_positions(1)}},
    }
}
"""JSON Schema: a forest object not in lon/lat has its coordinates in [-1, 1]"""


class CoverageForestInput(StrictInput):
    """A coverage forest Q ⊂ [-1, 1]² (or in lon/lat, projected there) with its tree density."""

    model_config = ConfigDict(
        json_schema_extra={"allOf": [{"if": GEOGRAPHIC, "then": {}, "else": UNIT_FOREST}]}
    )

    boundary: Boundary
    density: CoverageDensity = Field(
        default_factory=_default_density,
        description=f'The trees: {{"trees": [[x, y], ...]}}, {{"grid": [[...]], "total": T}} or '
        f'{{"uniform": T}} (default: uniform, {DEFAULT_TREES:,.0f} trees).',
    )
    geographic: bool = Field(
        default=False,
        description="Coordinates are [lon, lat] degrees (also implied by a GeoJSON crs member): projected "
        f"equirectangularly into [-1, 1]² keeping the aspect; |lat| <= {MAX_LATITUDE:g}.",
    )

    @property
    def is_geographic(self) -> bool:
        return self.geographic or (not isinstance(self.boundary, list) and self.boundary.crs is not None)

    def polygons(self) -> list[list[list[list[float]]]]:
        """polygons[p][r][v] = [x, y] (ring 0 of each polygon its shell), in the input's coordinates."""
        if isinstance(self.boundary, GeoJSONPolygon):
            rings = [self.boundary.coordinates]
        elif isinstance(self.boundary, GeoJSONMultiPolygon):
            rings = self.boundary.coordinates
        else:
            rings = [[self.boundary]]
        return [[[position[:2] for position in ring] for ring in polygon] for polygon in rings]

    def boundary_loc(self, loc: tuple[int, ...]) -> Loc:
        """(polygon, ring, vertex, coordinate...) -> the location of that part of `boundary`."""
        if isinstance(self.boundary, GeoJSONMultiPolygon):
            return ("boundary", "coordinates", *loc)
        if isinstance(self.boundary, GeoJSONPolygon):
            return ("boundary", "coordinates", *loc[1:])
        return ("boundary", *loc[2:])

    def projection(self) -> Projection | None:
        """lon/lat -> [-1, 1]² for a geographic forest (fitted to its boundary), else None."""
        if not self.is_geographic:
            return None
        return Projection.fit(vertex for polygon in self.polygons() for ring in polygon for vertex in ring)

    @model_validator(mode="after")
    def _valid_geometry(self) -> CoverageForestInput:
        polygons = self.polygons()
        vertices = sum(len(ring) for polygon in polygons for ring in polygon)
        rings = sum(len(polygon) for polygon in polygons)
        if vertices > MAX_VERTICES:
            raise invalid(("boundary",), f"the boundary has {vertices} vertices; at most {MAX_VERTICES:,}")
        if rings > MAX_RINGS:
            raise invalid(("boundary",), f"the boundary has {rings} rings; at most {MAX_RINGS}")
        geographic = self.is_geographic
        for p, polygon in enumerate(polygons):
            for r, ring in enumerate(polygon):
                for v, (x, y) in enumerate(ring):
                    out_of_range = coordinate_problem(x, y, geographic)
                    if out_of_range is not None:
                        axis, message = out_of_range
                        raise invalid(self.boundary_loc((p, r, v, axis)), f"vertex {v}: {message}", [x, y])
        problem = polygon_problem(polygons)
        if problem is not None:
            raise invalid(self.boundary_loc(problem.loc), problem.message)
        for index, (x, y) in enumerate(self.density.trees or []):
            coordinate = coordinate_problem(x, y, geographic)
            if coordinate is not None:
                axis, message = coordinate
                raise invalid(("density", "trees", index, axis), f"tree {index}: {message}", [x, y])
        return self


def coordinate_problem(x: float, y: float, geographic: bool) -> tuple[int, str] | None:
    """(axis, why) when (x, y) is out of range: [-1, 1]², or lon/lat when geographic."""
    if geographic:
        if not -180 <= x <= 180:
            return 0, f"longitude {x:g} is outside [-180, 180]"
        if not -MAX_LATITUDE <= y <= MAX_LATITUDE:
            return 1, f"latitude {y:g} is outside [-{MAX_LATITUDE:g}, {MAX_LATITUDE:g}]"
        return None
    for axis, value in enumerate((x, y)):
        if not -1 <= value <= 1:
            return axis, f"{'xy'[axis]} = {value:g} is outside [-1, 1] (set geographic for lon/lat)"
    return None


ForestId = Annotated[str, Field(pattern=UUID_PATTERN)]
_FOREST_ID: TypeAdapter[str] = TypeAdapter(ForestId)
_FOREST = TypeAdapter(CoverageForestInput)


def _forest(value: Any, handler: ValidatorFunctionWrapHandler) -> str | CoverageForestInput:
    if isinstance(value, CoverageForestInput):
        return value
    if isinstance(value, str):
        return _FOREST_ID.validate_python(value, strict=True)
    if isinstance(value, dict):
        return _FOREST.validate_python(value, strict=True)
    raise invalid(
        (), "the forest is an id from POST /v1/forests or an object with a boundary and a density", value
    )


CoverageForestField = Annotated[
    ForestId | CoverageForestInput,
    WrapValidator(_forest),
    Field(
        description="A forest id from `POST /v1/forests` (its disc and trees), or "
        '{"boundary": ..., "density": ..., "geographic"?: bool}.'
    ),
]
