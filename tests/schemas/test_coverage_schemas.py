"""The coverage job inputs: the pure-Python polygon check agrees with shapely, bad inputs name their
field, the projection inverts, and the JSON schemas state the same rules the validators check (all
but the ones listed as inexpressible in tests/service/schemathesis_hooks.py)."""

from __future__ import annotations

import json
import math
import random
from typing import Any

import jsonschema
import pytest
import shapely
from pydantic import TypeAdapter, ValidationError, create_model

from schemas.coverage import AdversarialDeepFP, CoverageEvaluateInput, CoverageSolveInput
from schemas.geometry import Projection, polygon_problem

SQUARE = [[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]]
SOLVE = TypeAdapter(create_model("SolveBody", input=(CoverageSolveInput, ...)))
EVALUATE = TypeAdapter(create_model("EvaluateBody", input=(CoverageEvaluateInput, ...)))


def shapely_valid(polygons: list[list[list[tuple[float, float]]]]) -> bool:
    parts = [shapely.Polygon(polygon[0], polygon[1:]) for polygon in polygons]
    return bool((parts[0] if len(parts) == 1 else shapely.MultiPolygon(parts)).is_valid)


@pytest.mark.parametrize("lattice", [True, False], ids=["lattice", "random"])
def test_the_polygon_check_agrees_with_shapely(lattice: bool) -> None:
    # Lattice points make every degenerate case common: shared vertices, collinear and overlapping
    # edges, vertices on edges. A single ring is valid exactly when shapely says so; with several
    # rings the check may refuse more (rings touching at a point) but never accepts what shapely refuses.
    rng = random.Random(7)

    def point() -> tuple[float, float]:
        if lattice:
            return float(rng.randint(0, 3)), float(rng.randint(0, 3))
        return rng.uniform(-1, 1), rng.uniform(-1, 1)

    agreed = refused_more = 0
    for _ in range(3000):
        shell = [point() for _ in range(rng.randint(3, 8))]
        assert (polygon_problem([[shell]]) is None) == shapely_valid([[shell]]), shell
        polygons = [[shell, [point() for _ in range(rng.randint(3, 5))]]]
        if rng.random() < 0.5:
            polygons = [[shell], [[point() for _ in range(rng.randint(3, 5))]]]
        mine, theirs = polygon_problem(polygons) is None, shapely_valid(polygons)
        assert theirs or not mine, polygons
        agreed += mine == theirs
        refused_more += theirs and not mine
    assert refused_more < agreed / 50


def test_the_polygon_check_handles_holes_parts_and_ten_thousand_vertices() -> None:
    hole = [(-0.1, -0.1), (0.1, -0.1), (0.1, 0.1), (-0.1, 0.1)]
    assert polygon_problem([[SQUARE, hole]]) is None
    problem = polygon_problem([[SQUARE, [(x + 0.9, y) for x, y in hole]]])
    assert problem is not None and problem.loc[:2] == (0, 1)
    assert polygon_problem([[hole, SQUARE]]) is not None  # the shell inside its hole
    island = [[(x * 0.5, y * 0.5) for x, y in hole]]
    assert polygon_problem([[SQUARE, hole], island]) is None  # an island in the lake
    overlap = polygon_problem([[SQUARE], [[(x + 0.2, y) for x, y in hole]]])
    assert overlap is not None and overlap.loc == (1,) and "overlaps" in overlap.message
    circle = [
        (0.9 * math.cos(2 * math.pi * k / 10_000), 0.9 * math.sin(2 * math.pi * k / 10_000))
        for k in range(10_000)
    ]
    assert polygon_problem([[circle]]) is None
    spikes = [
        (
            (0.9 if k % 2 else 0.001) * math.cos(2 * math.pi * k / 10_000),
            (0.9 if k % 2 else 0.001) * math.sin(2 * math.pi * k / 10_000),
        )
        for k in range(10_000)
    ]
    assert polygon_problem([[spikes]]) is None  # a star: 10,000 edges crowding the centre
    crossed = [*spikes[:5000], (-0.5, 0.3), *spikes[5001:]]  # an inner vertex pulled across others
    assert polygon_problem([[crossed]]) is not None and not shapely_valid([[crossed]])


def test_the_projection_inverts_and_keeps_the_aspect() -> None:
    projection = Projection.fit([[10.0, 50.0], [10.02, 50.0], [10.02, 50.012], [10.0, 50.012]])
    corners = [projection.forward(10.0, 50.0), projection.forward(10.02, 50.012)]
    assert corners[0][0] == pytest.approx(-0.98) and corners[1][0] == pytest.approx(0.98)
    width, height = corners[1][0] - corners[0][0], corners[1][1] - corners[0][1]
    assert width / height == pytest.approx(0.02 * math.cos(math.radians(50.006)) / 0.012)
    lon, lat = projection.inverse(*projection.forward(10.013, 50.002))
    assert (lon, lat) == pytest.approx((10.013, 50.002))


def pointers(adapter: TypeAdapter[Any], body: dict[str, Any] | str) -> list[str]:
    """The JSON pointers of the errors validating `body` as a job's input (as the API reads it)."""
    raw = body if isinstance(body, str) else json.dumps({"input": body})
    try:
        adapter.validate_json(raw, strict=True)
    except ValidationError as error:
        return ["".join(f"/{part}" for part in e["loc"]) for e in error.errors()]
    return []


BAD_SOLVES: list[tuple[str, dict[str, Any] | str, str]] = [
    (
        "bow tie",
        {"forest": {"boundary": [[0, 0], [0.5, 0.5], [0.5, 0], [0, 0.5]]}},
        "/input/forest/boundary/0",
    ),
    (
        "hole outside its shell",
        {
            "forest": {
                "boundary": {"type": "Polygon", "coordinates": [SQUARE, [[0.6, 0.6], [0.7, 0.6], [0.7, 0.7]]]}
            }
        },
        "/input/forest/boundary/coordinates/1",
    ),
    (
        "not a geometry",
        {"forest": {"boundary": {"type": "Point", "coordinates": [0, 0]}}},
        "/input/forest/boundary/type",
    ),
    ("no coordinates", {"forest": {"boundary": {"type": "Polygon"}}}, "/input/forest/boundary/coordinates"),
    (
        "flat polygon",
        {"forest": {"boundary": {"type": "Polygon", "coordinates": SQUARE}}},
        "/input/forest/boundary/coordinates/0/0",
    ),
    (
        "NaN",
        '{"input": {"forest": {"boundary": [[0, 0], [0.5, NaN], [0.5, 0.5]]}}}',
        "/input/forest/boundary/1/1",
    ),
    (
        "outside the square",
        {"forest": {"boundary": [[0, 0], [1.5, 0], [0, 1]]}},
        "/input/forest/boundary/1/0",
    ),
    (
        "ragged grid",
        {"forest": {"boundary": SQUARE, "density": {"grid": [[1, 2], [3]], "total": 5}}},
        "/input/forest/density/grid/1",
    ),
    (
        "negative grid",
        {"forest": {"boundary": SQUARE, "density": {"grid": [[1, -2]], "total": 5}}},
        "/input/forest/density/grid/0/1",
    ),
    (
        "grid without total",
        {"forest": {"boundary": SQUARE, "density": {"grid": [[1]]}}},
        "/input/forest/density/total",
    ),
    (
        "two densities",
        {"forest": {"boundary": SQUARE, "density": {"uniform": 5, "trees": [[0, 0]]}}},
        "/input/forest/density",
    ),
    (
        "tree outside",
        {"forest": {"boundary": SQUARE, "density": {"trees": [[0, 0], [0, 2]]}}},
        "/input/forest/density/trees/1/1",
    ),
    ("m = 0", {"forest": {"boundary": SQUARE}, "drones": 0}, "/input/drones"),
    ("m = 17", {"forest": {"boundary": SQUARE}, "drones": 17}, "/input/drones"),
    (
        "n = 17",
        {"forest": {"boundary": SQUARE}, "mode": "adversarial", "lumberjacks": 17},
        "/input/lumberjacks",
    ),
    ("n in surveillance", {"forest": {"boundary": SQUARE}, "lumberjacks": 1}, "/input/lumberjacks"),
    ("deepfp in surveillance", {"forest": {"boundary": SQUARE}, "algorithm": "deepfp"}, "/input/algorithm"),
    (
        "gen K not 3k",
        {"forest": {"boundary": SQUARE}, "algorithm": "gen", "population": 4},
        "/input/population",
    ),
    (
        "geographic latitude",
        {"forest": {"boundary": [[0, 89], [1, 89], [1, 88]], "geographic": True}},
        "/input/forest/boundary/0/1",
    ),
    ("bad id", {"forest": "F1"}, "/input/forest"),
    ("a number", {"forest": 3}, "/input/forest"),
]


@pytest.mark.parametrize(
    ("body", "pointer"), [case[1:] for case in BAD_SOLVES], ids=[case[0] for case in BAD_SOLVES]
)
def test_bad_solve_inputs_name_their_field(body: dict[str, Any] | str, pointer: str) -> None:
    found = pointers(SOLVE, body)
    assert any(p == pointer or p.startswith(pointer + "/") for p in found), found


def test_bad_evaluate_inputs_name_their_field() -> None:
    forest = {"boundary": SQUARE}
    high = {"forest": forest, "defender": {"samples": [[[0, 0, 0.2]], [[0, 0, 1.5]]]}}
    assert pointers(EVALUATE, high) == ["/input/defender/samples/1/0/2"]
    low = {"forest": forest, "defender": {"samples": [[[0, 0, -0.1]]]}}
    assert pointers(EVALUATE, low) == ["/input/defender/samples/0/0/2"]
    ragged = {"forest": forest, "defender": {"samples": [[[0, 0, 0.2]], [[0, 0, 0.2], [0, 0, 0.2]]]}}
    assert pointers(EVALUATE, ragged) == ["/input/defender/samples/1"]
    attacker = {
        "forest": forest,
        "defender": {"samples": [[[0, 0, 0.2]]]},
        "attacker": {"samples": [[[0, 0]]]},
    }
    assert pointers(EVALUATE, attacker) == ["/input/attacker"]  # surveillance has no attacker
    lonlat = {"forest": forest, "defender": {"samples": [[[0, 0, 0.2]]], "coordinates": "lonlat"}}
    assert pointers(EVALUATE, lonlat) == ["/input/defender/coordinates"]
    geographic = {"boundary": [[10, 50], [11, 50], [11, 51]], "geographic": True}
    away = {"forest": geographic, "defender": {"samples": [[[13, 50.5, 0.2]]], "coordinates": "lonlat"}}
    assert pointers(EVALUATE, away) == ["/input/defender/samples/0/0"]
    inside = {"forest": geographic, "defender": {"samples": [[[10.8, 50.2, 0.2]]], "coordinates": "lonlat"}}
    assert pointers(EVALUATE, inside) == []


def test_defaults_are_resolved_and_survive_a_round_trip() -> None:
    surveillance = CoverageSolveInput.model_validate({"forest": {"boundary": SQUARE}}).root
    assert surveillance.algorithm == "agen-diff" and surveillance.forest.density.uniform == 10_000  # type: ignore[union-attr]
    adversarial = CoverageSolveInput.model_validate({"forest": {"boundary": SQUARE}, "mode": "adversarial"})
    adversarial = adversarial.root
    assert isinstance(adversarial, AdversarialDeepFP)
    assert (adversarial.algorithm, adversarial.lumberjacks, adversarial.best_response) == ("deepfp", 1, "pop")
    assert (adversarial.population, adversarial.reward_model, adversarial.method) == (4, "diff", "grid")
    for model in (surveillance, adversarial):
        stored = model.model_dump(mode="json")
        assert CoverageSolveInput.model_validate(stored).model_dump(mode="json") == stored


def schema_verdict(
    model: type[CoverageSolveInput] | type[CoverageEvaluateInput], document: dict[str, Any]
) -> bool:
    return jsonschema.Draft202012Validator(model.model_json_schema()).is_valid(document)


def test_the_json_schema_states_the_rules_it_can() -> None:
    forest = {"boundary": SQUARE}
    agreeing = [
        {"forest": {"boundary": [[0, 0], [1.5, 0], [0, 1]]}},  # outside [-1, 1]² without geographic
        {
            "forest": {
                "boundary": [[0, 0], [2, 0], [0, 2]],
                "geographic": True,
                "density": {"trees": [[5, 5]]},
            }
        },
        {"forest": {"boundary": SQUARE, "density": {"grid": [[0, 0]], "total": 1}}},  # zero grid
        {"forest": {"boundary": SQUARE, "density": {"grid": [[1]]}}},  # no total
        {"forest": {"boundary": SQUARE, "density": {"uniform": 1, "total": 1}}},
        {"forest": {"boundary": SQUARE, "density": {"trees": [[0, 0]], "uniform": 3}}},
        {"forest": {"boundary": SQUARE, "density": {}}},
        {"forest": forest, "lumberjacks": 2},
        {"forest": forest, "mode": "adversarial", "algorithm": "gen"},
        {"forest": forest, "algorithm": "gen", "population": 5},
        {"forest": forest, "population": 4},  # agen-diff, the default
        {"forest": {"boundary": [[0, 0], [1, 89], [1, 0]], "geographic": True}},
        {"forest": {"boundary": {"type": "Polygon", "coordinates": [[[0, 0], [2, 0], [0, 2]]]}}},
        {
            "forest": {
                "boundary": {
                    "type": "MultiPolygon",
                    "coordinates": [[[[0, 0], [0.2, 0], [0, 0.2]]], [[[0.5, 0.5], [3, 0.5], [0.5, 0.9]]]],
                }
            }
        },
    ]
    for document in agreeing:
        schema, model = schema_verdict(CoverageSolveInput, document), pointers(SOLVE, document) == []
        assert schema == model, (document, schema, model)
    accepted = [
        {"forest": forest, "population": 6},
        {"forest": forest, "algorithm": "ga-diff", "population": 4},
        {"forest": forest, "mode": "adversarial", "population": 5, "lumberjacks": 3},
        {
            "forest": {
                "boundary": {
                    "type": "Polygon",
                    "coordinates": [[[10, 50], [11, 50], [11, 51], [10, 50]]],
                    "crs": {"type": "name", "properties": {"name": "EPSG:4326"}},
                }
            }
        },
    ]
    for document in accepted:
        assert schema_verdict(CoverageSolveInput, document) and pointers(SOLVE, document) == [], document
    evaluations = [
        {"forest": forest, "defender": {"samples": [[[0, 0, 1.5]]]}},
        {"forest": forest, "defender": {"samples": [[[None, None, None]]]}},  # prefixItems state the type
        {"forest": forest, "defender": {"samples": [[[0, 0, 0.5]]], "coordinates": "lonlat"}},
        {"forest": forest, "defender": {"samples": [[[0, 0, 0.5]]]}, "method": "grid"},
        {"forest": forest, "mode": "adversarial", "defender": {"samples": [[[0, 0, 0.5]]]}, "method": "both"},
        {
            "forest": forest,
            "mode": "adversarial",
            "defender": {"samples": [[[0, 0, 0.5]]]},
            "attacker": {"samples": [[[2, 0]]]},
        },
    ]
    for document in evaluations:
        schema, model = schema_verdict(CoverageEvaluateInput, document), pointers(EVALUATE, document) == []
        assert schema == model, (document, schema, model)
    # inexpressible: the schema accepts, the validators refuse (tests/service/schemathesis_hooks.py)
    for document in [
        {"forest": {"boundary": [[0, 0], [0.5, 0.5], [0.5, 0], [0, 0.5]]}},
        {"forest": {"boundary": SQUARE, "density": {"grid": [[1, 2], [3]], "total": 5}}},
    ]:
        assert schema_verdict(CoverageSolveInput, document) and pointers(SOLVE, document) != []
