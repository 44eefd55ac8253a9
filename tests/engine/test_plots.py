"""The job artifacts' figures (media/plots.py): each a PNG Pillow reads at the size clients expect
and an SVG whose text (legend, colour bars, the title's numbers) stays searchable text; the same
input gives the same bytes; the handlers save both; the API process never loads matplotlib."""

from __future__ import annotations

import io
import math
import time
import xml.etree.ElementTree as ElementTree

import httpx
import numpy as np
import pytest
from PIL import Image

from clients import Client
from engine.coverage.jobs import solve_coverage
from engine.forest.jobs.solve import evaluate_forest, solve_forest
from engine.jobs.context import NullContext
from media import plots
from media.presets import PRESET_TREES, preset_density
from media.records import ForestData
from schemas.coverage import CoverageSolveInput
from schemas.forests import ForestEvaluateInput, ForestSolveInput
from tests.stack import Stack, run_python
from tests.test_layering import project_imports

FOREST_ID = "00000000-0000-4000-8000-0000000000f1"
QUAD = [[-0.8, -0.7], [0.8, -0.7], [0.6, 0.8], [-0.7, 0.6]]
SVG = "{http://www.w3.org/2000/svg}"


def polar_samples(count: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.stack((np.sqrt(rng.uniform(0, 1, count)), rng.uniform(0, 2 * math.pi, count)), axis=-1)


def svg_text(svg: bytes) -> str:
    """Every text node of the SVG, joined: what a reader (or a search) finds in it."""
    root = ElementTree.fromstring(svg)
    assert root.tag == f"{SVG}svg"
    return "\n".join("".join(node.itertext()) for node in root.iter(f"{SVG}text"))


def png_size(png: bytes) -> tuple[int, int]:
    assert png.startswith(b"\x89PNG\r\n\x1a\n")
    image = Image.open(io.BytesIO(png))
    image.load()  # decodes the whole image, not only the header
    return image.size


def forest_picture(**overrides: object) -> plots.Picture:
    arguments: dict[str, object] = {
        "density": preset_density("F1"),
        "trees_total": PRESET_TREES,
        "guards": polar_samples(400, 1).tolist(),
        "lumberjacks": polar_samples(400, 2).tolist(),
        "best_response": [(0.35, 1.0)],
        "chop_radius": 0.04,
        "title": f"dlp: m = 1, n = 1\nε_D = {plots.number(238.14)}, value = {plots.number(-190.2)}",
    }
    return plots.plot_forest(**{**arguments, **overrides})  # type: ignore[arg-type]


def test_the_strategy_figure_shows_its_legend_colour_bar_axes_and_numbers() -> None:
    picture = forest_picture()
    assert png_size(picture.png) == (720, 720)
    text = svg_text(picture.svg)
    for label in ("trees", "guards (samples)", "lumberjacks (samples)", "best response (path and stop)"):
        assert label in text
    assert "trees per cell (200 × 200 grid)" in text
    assert "ε_D = 238.1" in text and "value = -190.2" in text and "m = 1, n = 1" in text
    assert "−1.0" in text and "x (the forest's radius is 1)" in text  # axes in the disc's units
    assert b"<image" in picture.svg  # the density rasterized inside the SVG
    assert len(picture.svg) < 400_000 and len(picture.png) < 200_000


def test_a_tree_list_forest_is_drawn_as_points() -> None:
    rng = np.random.default_rng(0)
    trees = rng.uniform(-0.6, 0.6, (50_000, 2))  # thinned to MAX_TREE_POINTS, rasterized
    picture = forest_picture(density=None, trees=trees, trees_total=None, lumberjacks=[])
    assert png_size(picture.png) == (720, 720)
    text = svg_text(picture.svg)
    assert "trees" in text and "guards (samples)" in text and "trees per cell" not in text
    assert "lumberjacks (samples)" not in text  # nothing drawn, nothing named
    assert len(picture.svg) < 400_000


def test_the_curves_figure_has_a_panel_per_series_with_labels() -> None:
    games = [0.0, 500.0, 1000.0, 1500.0]
    picture = plots.plot_curves(
        [
            plots.Panel(
                "exploitability ε_D (exact, on the defender's belief)",
                "ε_D",
                [(g, 300 / (1 + g)) for g in games],
            ),
            plots.Panel("expected attacker reward", "E[r_A]", [(0.0, math.nan), (1.0, 2.5)]),
            plots.Panel("nothing yet", "OBU", []),
        ],
        x_label="games",
        title="forest.solve deepfp: m = 2, n = 2",
    )
    assert png_size(picture.png) == (960, 3 * 360)
    text = svg_text(picture.svg)
    assert "exploitability ε_D (exact, on the defender's belief)" in text and "E[r_A]" in text
    assert text.count("games") >= 3 and "no data" in text and "forest.solve deepfp: m = 2, n = 2" in text


@pytest.mark.parametrize("samples", [1, 50])
def test_the_coverage_figure_shades_drones_by_quality(samples: int) -> None:
    rng = np.random.default_rng(samples)
    mass = np.ones((50, 50))
    discs = [(float(x), float(y), 0.25, float(q)) for x, y, q in rng.uniform(0, 0.5, (2 * samples, 3))]
    picture = plots.plot_coverage(
        mass,
        [[QUAD]],
        discs=discs,
        samples=samples,
        lumberjacks=rng.uniform(-0.5, 0.5, (samples, 2)).tolist(),
        best_response=[(0.4, -0.3)],
        title=f"coverage.solve adversarial deepfp: m = 2, n = 1\nε_D = {plots.number(12.345)}",
        unit="1 unit = 729 m",
    )
    assert png_size(picture.png) == (720, 720)
    text = svg_text(picture.svg)
    for label in (
        "trees",
        "drone discs (by P_H)",
        "forest outline",
        "lumberjacks (samples)",
        "best response",
    ):
        assert label in text
    assert "trees per bin (50 × 50 bins)" in text and "ε_D = 12.35" in text and "1 unit = 729 m" in text
    assert ("drone sensing quality P_H" if samples == 1 else "expected sensing quality") in text


def test_the_same_input_gives_the_same_bytes_quickly() -> None:
    started = time.perf_counter()
    first = forest_picture()
    elapsed = time.perf_counter() - started
    assert forest_picture() == first  # no dates, fixed SVG ids
    assert elapsed < 5.0  # a few hundred ms on a quiet machine; loose for a loaded one


def test_numbers_read_as_in_the_titles() -> None:
    assert [plots.number(x) for x in (238.14, -0.012345, 12345.6, 4.0)] == ["238.1", "-0.01235", "12346", "4"]


def test_a_policy_solve_and_an_evaluation_save_strategy_png_and_svg() -> None:
    context = NullContext({FOREST_ID: ForestData("preset", PRESET_TREES, density=preset_density("F1"))})
    params = {"forest": FOREST_ID, "algorithm": "policy", "model": "forest-policy-m1"}
    out = solve_forest(ForestSolveInput.model_validate(params), context)
    assert set(context.artifacts) == {"strategy.png", "strategy.svg"}
    assert png_size(context.artifacts["strategy.png"]) == (720, 720)
    text = svg_text(context.artifacts["strategy.svg"])
    assert "forest.solve policy (forest-policy-m1): m = 1, n = 1" in text
    assert (
        f"ε_D = {plots.number(out.exploitability)}" in text and f"value = {plots.number(out.value)}" in text
    )
    context.artifacts.clear()
    pair = {"defender": {"samples": out.defender.samples[:20]}, "attacker": {"samples": out.attacker.samples}}
    scored = evaluate_forest(ForestEvaluateInput.model_validate({"forest": FOREST_ID, **pair}), context)
    assert set(context.artifacts) == {"strategy.png", "strategy.svg"}
    text = svg_text(context.artifacts["strategy.svg"])
    assert (
        "forest.evaluate (exact): m = 1, n = 1" in text
        and f"ε_D = {plots.number(scored.exploitability)}" in text
    )
    assert scored.value is not None and f"value = {plots.number(scored.value)}" in text


def test_a_coverage_solve_saves_coverage_png_and_svg() -> None:
    context = NullContext()
    params = {
        "forest": {"boundary": QUAD},
        "drones": 2,
        "bins": 50,
        "budget": {"iterations": 2, "gradient_steps": 2},
    }
    out = solve_coverage(CoverageSolveInput.model_validate(params), context)
    assert set(context.artifacts) == {"coverage.png", "coverage.svg"}
    assert png_size(context.artifacts["coverage.png"]) == (720, 720)
    text = svg_text(context.artifacts["coverage.svg"])
    assert out.reward is not None and "coverage.solve surveillance agen-diff: m = 2" in text
    assert f"reward = {plots.number(out.reward)}" in text


def test_the_api_serves_the_svg_beside_the_png(stack: Stack, client: Client) -> None:
    forest = client.forests.upload(preset="F1")
    solution = client.solve_forest(forest, algorithm="policy", model="forest-policy-m1", timeout=120)
    base = f"{stack.url}/v1/jobs/{solution.job_id}/artifacts"
    png, svg = httpx.get(f"{base}/strategy.png", timeout=30), httpx.get(f"{base}/strategy.svg", timeout=30)
    assert png.headers["content-type"] == "image/png" and png_size(png.content) == (720, 720)
    assert svg.headers["content-type"].startswith("image/svg+xml")
    assert f"ε_D = {plots.number(solution.exploitability)}" in svg_text(svg.content)


def test_the_api_never_imports_matplotlib() -> None:
    # in the source, lazily too (tests/test_layering.py's walk), and in a process that loads the app
    found = [
        str(i)
        for i in project_imports()
        if i.importer.split(".")[0] == "service"
        and (i.target.split(".")[0] == "matplotlib" or i.target == "media.plots")
    ]
    assert found == []
    probe = (
        "import sys, service.app; "
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'matplotlib' or m == 'media.plots'))"
    )
    result = run_python(
        ["-c", probe], env={"INTERPLAY_REDIS_URL": "redis://127.0.0.1:1/0", "PATH": "/usr/bin"}
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"
