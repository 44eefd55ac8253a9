"""The job artifacts as figures people can read (matplotlib, drawn on the workers): axes in the
forest's units, colour bars, legends and the answer's numbers in the title, as PNG and as SVG.

- `plot_forest`: a forest game's strategy (`strategy.png`): the tree density (Greens, trees per cell)
  or tree points, the boundary circle, guard samples blue, lumberjack samples red, the attacker's
  best response orange (its radial path from the edge, the stop and its chop disc);
- `plot_curves`: convergence curves (`convergence.png`), one panel per series;
- `plot_coverage`: a coverage game (`coverage.png`): tree mass per bin, the outline, drone discs
  shaded by sensing quality, lumberjack samples and the best response's chop discs.

Only the object API (`Figure` + `FigureCanvasAgg`): no pyplot, so no global figure registry to leak
into and nothing to close; a figure is freed with its last reference. The API process never imports
this module (it keeps Pillow's `media.render` for its own two pictures): matplotlib is the engine
extra's, and tests/engine/test_plots.py checks the API's imports.

Over 400 lines on purpose: every artifact figure of every family, drawn in one style (axes,
colour bars, titles), so a change of style is made once.
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import ListedColormap, Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch
from matplotlib.ticker import MaxNLocator

if TYPE_CHECKING:
    from matplotlib.typing import RcKeyType  # matplotlib 3.9 on; annotations only

Polar = Sequence[float]
"""(ρ, φ) in the unit disc"""
XY = Sequence[float]
Disc = tuple[float, float, float, float]
"""(x, y, radius, quality) in [-1, 1]² units"""
ArtifactSaver = Callable[[str, bytes, str], None]
"""(name, data, content type): `JobContext.save_artifact`"""

GUARD_BLUE = "#2850dc"
LUMBERJACK_RED = "#dc2828"
RESPONSE_ORANGE = "#ff8c00"
TREE_GREEN = "#1e821e"
OUTSIDE_GREY = "0.93"

SQUARE_INCHES, SQUARE_DPI = 6.0, 120
"""strategy.png and coverage.png: 720 × 720 pixels, laid out on 6 inches so the text keeps its
size against the drawing (at 480 pixels the labels were too small to read on the page)"""
CURVES_WIDTH_INCHES, CURVES_DPI, PANEL_INCHES = 6.4, 150, 2.4
"""convergence.png: 960 pixels wide, 360 per panel"""
MAX_TREE_POINTS = 5000
"""tree points drawn of a tree list (evenly thinned): enough to see the forest"""
COVERAGE_LAYER_PIXELS = 240
"""the grid a mixed strategy's sensing coverage is computed on, per side"""
TREE_COLOURS = ListedColormap(matplotlib.colormaps["Greens"](np.linspace(0.0, 0.8, 256)), "trees")
"""tree density: Greens short of its near-black end, so the densest cells leave the samples and
drone discs drawn over them visible (a uniform forest is all its densest colour)"""
QUALITY_COLOURS = ListedColormap(matplotlib.colormaps["Blues"](np.linspace(0.25, 1.0, 256)), "quality")
"""one placement's discs by P_H: Blues without its near-white end, so a poor drone still shows"""

RC: dict[RcKeyType, Any] = {
    "svg.fonttype": "none",  # text stays text in the SVG: smaller, selectable, searchable
    "svg.hashsalt": "interplay",  # fixed element ids: the same figure, the same SVG
    "font.size": 8.0,
    "axes.titlesize": 8.5,
    "figure.titlesize": 9.0,
    "legend.fontsize": 7.5,
    "axes.labelsize": 8.0,
    "xtick.labelsize": 7.0,
    "ytick.labelsize": 7.0,
    "image.interpolation": "nearest",  # a density grid's cells, not a blur of them
}


@dataclass(frozen=True)
class Picture:
    """One figure, rendered both ways."""

    png: bytes
    svg: bytes

    def save(self, save_artifact: ArtifactSaver, stem: str) -> None:
        """As `<stem>.png` (the name clients download) and `<stem>.svg` beside it."""
        save_artifact(f"{stem}.png", self.png, "image/png")
        save_artifact(f"{stem}.svg", self.svg, "image/svg+xml")


def number(value: float) -> str:
    """A number as the titles show it: four significant digits, whole numbers from 1000 on."""
    if not math.isfinite(value):
        return str(value)
    return f"{value:.0f}" if abs(value) >= 1000 else f"{value:.4g}"


@contextmanager
def _style() -> Iterator[None]:
    # rc_context restores the process's settings afterwards: the figures share no state
    with matplotlib.rc_context(RC):
        yield


def _render(figure: Figure) -> Picture:
    """PNG and SVG of a figure built under `_style()` (the SVG settings apply when saving)."""
    FigureCanvasAgg(figure)
    png, svg = io.BytesIO(), io.BytesIO()
    figure.savefig(png, format="png", metadata={"Software": None})
    # constrained layout is much of a save's time: the SVG keeps the positions the PNG's found
    figure.set_layout_engine("none")
    figure.savefig(svg, format="svg", metadata={"Date": None})
    return Picture(png.getvalue(), svg.getvalue())


def _square_figure(title: str) -> tuple[Figure, Axes]:
    figure = Figure(figsize=(SQUARE_INCHES, SQUARE_INCHES), dpi=SQUARE_DPI, layout="constrained")
    axes = figure.add_subplot()
    axes.set_facecolor(OUTSIDE_GREY)
    axes.set_xlim(-1.05, 1.05)
    axes.set_ylim(-1.05, 1.05)
    axes.set_aspect("equal")
    axes.set_xticks(np.linspace(-1, 1, 5))
    axes.set_yticks(np.linspace(-1, 1, 5))
    if title:
        axes.set_title(title)
    return figure, axes


def _cartesian(points: Sequence[Polar]) -> np.ndarray:
    """[K, 2] polar (ρ, φ) -> [K, 2] cartesian."""
    polar = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    return np.stack((polar[:, 0] * np.cos(polar[:, 1]), polar[:, 0] * np.sin(polar[:, 1])), axis=-1)


def _legend(axes: Axes, handles: list[Line2D | Patch]) -> None:
    # below the axes: nothing of the forest is hidden under it
    axes.legend(
        handles=handles,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.09),
        ncol=min(len(handles), 2),
        frameon=False,
        handlelength=1.6,
        columnspacing=1.2,
    )


def _dot(colour: str, label: str, size: float = 5.0) -> Line2D:
    return Line2D([], [], linestyle="none", marker="o", markersize=size, color=colour, label=label)


def plot_forest(
    density: np.ndarray | None = None,
    trees: np.ndarray | None = None,
    trees_total: float | None = None,
    guards: Sequence[Polar] = (),
    lumberjacks: Sequence[Polar] = (),
    best_response: Sequence[Polar] = (),
    chop_radius: float | None = None,
    title: str = "",
) -> Picture:
    """A forest game's strategy on the unit disc: a `density` grid (row 0 at y = +1; scaled to
    `trees_total` trees in the disc, it reads as trees per cell) or cartesian `trees` [T, 2], guard
    and lumberjack samples (polar), the best response's stops (each with its radial path from the
    edge and, given `chop_radius`, its chop disc)."""
    with _style():
        figure, axes = _square_figure(title)
        boundary = Circle((0, 0), 1.0, fill=False, edgecolor="black", linewidth=1.2, zorder=3)
        axes.add_patch(boundary)
        handles: list[Line2D | Patch] = []
        if density is not None:
            grid = np.asarray(density, dtype=np.float64)
            rows, columns = grid.shape
            ys = 1 - (np.arange(rows) + 0.5) * 2 / rows
            xs = -1 + (np.arange(columns) + 0.5) * 2 / columns
            inside = np.hypot(*np.meshgrid(xs, ys)) <= 1.0
            mass = float(grid[inside].sum())
            scaled = trees_total is not None and mass > 0
            shown = grid * (trees_total / mass) if trees_total is not None and mass > 0 else grid
            # cells outside the disc hold no trees of the game: clipped away, grey behind
            image = axes.imshow(
                np.ma.masked_where(~inside, shown),
                cmap=TREE_COLOURS,
                origin="upper",
                extent=(-1, 1, -1, 1),
                vmin=0,
                rasterized=True,
            )
            image.set_clip_path(boundary)
            bar = figure.colorbar(image, ax=axes, shrink=0.8, pad=0.02)
            bar.set_label(f"trees per cell ({rows} × {columns} grid)" if scaled else "tree density")
            handles.append(Patch(facecolor="#41ab5d", label="trees"))
        else:
            axes.add_patch(Circle((0, 0), 1.0, facecolor="white", edgecolor="none", zorder=0))
        if trees is not None and len(trees):
            points = np.asarray(trees, dtype=np.float64).reshape(-1, 2)
            points = points[:: max(1, math.ceil(len(points) / MAX_TREE_POINTS))]
            axes.scatter(
                points[:, 0], points[:, 1], s=1.5, color=TREE_GREEN, linewidths=0, rasterized=True, zorder=1
            )
            handles.append(_dot(TREE_GREEN, "trees", 3.0))
        if len(guards):
            xy = _cartesian(guards)
            axes.scatter(xy[:, 0], xy[:, 1], s=9, color=GUARD_BLUE, alpha=0.6, linewidths=0, zorder=4)
            handles.append(_dot(GUARD_BLUE, "guards (samples)"))
        if len(lumberjacks):
            xy = _cartesian(lumberjacks)
            axes.scatter(xy[:, 0], xy[:, 1], s=9, color=LUMBERJACK_RED, alpha=0.6, linewidths=0, zorder=4)
            handles.append(_dot(LUMBERJACK_RED, "lumberjacks (samples)"))
        for rho, phi in {(float(point[0]), float(point[1])) for point in best_response}:
            stop = (rho * math.cos(phi), rho * math.sin(phi))
            axes.plot(
                [math.cos(phi), stop[0]],
                [math.sin(phi), stop[1]],
                color=RESPONSE_ORANGE,
                linewidth=2.5,
                zorder=5,
            )
            axes.plot(
                *stop,
                marker="o",
                markersize=9,
                markerfacecolor="none",
                markeredgewidth=2.5,
                color=RESPONSE_ORANGE,
                zorder=6,
            )
            if chop_radius:
                axes.add_patch(
                    Circle(stop, chop_radius, fill=False, edgecolor=RESPONSE_ORANGE, linestyle="--", zorder=5)
                )
        if len(best_response):
            handles.append(
                Line2D(
                    [],
                    [],
                    color=RESPONSE_ORANGE,
                    linewidth=2.5,
                    marker="o",
                    markersize=7,
                    markerfacecolor="none",
                    label="best response (path and stop)",
                )
            )
        axes.set_xlabel("x (the forest's radius is 1)")
        axes.set_ylabel("y")
        _legend(axes, handles)
        return _render(figure)


@dataclass(frozen=True)
class Panel:
    """One chart of `plot_curves`: its title, y label and points (x, y)."""

    title: str
    y_label: str
    points: Sequence[tuple[float, float]]


def plot_curves(panels: Sequence[Panel], x_label: str, title: str = "") -> Picture:
    """Line charts stacked vertically, one per panel, each with its axis labels and a grid;
    non-finite points are left out and a panel without any says "no data"."""
    with _style():
        figure = Figure(
            figsize=(CURVES_WIDTH_INCHES, PANEL_INCHES * max(len(panels), 1)),
            dpi=CURVES_DPI,
            layout="constrained",
        )
        if title:
            figure.suptitle(title)
        for index, panel in enumerate(panels):
            axes = figure.add_subplot(len(panels), 1, index + 1)
            axes.set_title(panel.title, loc="left")
            axes.set_xlabel(x_label)
            axes.set_ylabel(panel.y_label)
            axes.grid(True, color="0.85", linewidth=0.6)
            finite = [(x, y) for x, y in panel.points if math.isfinite(x) and math.isfinite(y)]
            if not finite:
                axes.text(
                    0.5, 0.5, "no data", transform=axes.transAxes, ha="center", va="center", color="0.45"
                )
                axes.set_xticks([])
                axes.set_yticks([])
                continue
            xs, ys = zip(*finite, strict=True)
            if all(float(x).is_integer() for x in xs):  # iterations, games, episodes: whole ticks
                axes.xaxis.set_major_locator(MaxNLocator(integer=True))
            axes.plot(
                xs,
                ys,
                color="#1e5ac8",
                linewidth=1.6,
                marker="o" if len(finite) <= 60 else None,
                markersize=3,
            )
            axes.ticklabel_format(axis="both", style="sci", scilimits=(-4, 5), useOffset=False)
        return _render(figure)


def _pixel(x: float, y: float, size: int) -> tuple[float, float]:
    """[-1, 1]² -> pixel centres of a `size` grid with row 0 at y = -1."""
    return (x + 1) * size / 2 - 0.5, (y + 1) * size / 2 - 0.5


def coverage_layer(discs: Sequence[Disc], samples: int, size: int = COVERAGE_LAYER_PIXELS) -> np.ndarray:
    """[size, size] (row 0 at y = -1) Σ quality of the discs covering each pixel, per sample: a mixed
    strategy's expected sensing quality at each point."""
    layer = np.zeros((size, size), dtype=np.float64)
    scale = size / 2
    for x, y, radius, quality in discs:
        if radius <= 0 or quality <= 0:
            continue
        cx, cy = _pixel(x, y, size)
        r = radius * scale
        x0, x1 = max(int(cx - r), 0), min(int(cx + r) + 2, size)
        y0, y1 = max(int(cy - r), 0), min(int(cy + r) + 2, size)
        if x0 >= x1 or y0 >= y1:
            continue
        xs, ys = np.meshgrid(np.arange(x0, x1), np.arange(y0, y1))
        layer[y0:y1, x0:x1] += quality * ((xs - cx) ** 2 + (ys - cy) ** 2 <= r * r)
    return layer / max(samples, 1)


def plot_coverage(
    mass: np.ndarray,
    rings: Sequence[Sequence[Sequence[XY]]],
    discs: Sequence[Disc] = (),
    samples: int = 1,
    lumberjacks: Sequence[XY] = (),
    best_response: Sequence[XY] = (),
    chop_radius: float = 0.1,
    title: str = "",
    unit: str = "",
) -> Picture:
    """A coverage game on [-1, 1]²: `mass` [B1, B2] trees per bin (row 0 at y = -1), the outline
    `rings` (polygons of rings of (x, y)), drone `discs` from `samples` placements (one placement:
    each disc filled by its quality P_H; a mixed strategy: the expected quality at each point),
    lumberjack positions and the best response's chop discs. `unit` says what one unit is (e.g.
    "1 unit = 520 m")."""
    with _style():
        figure, axes = _square_figure(title)
        grid = np.asarray(mass, dtype=np.float64)
        trees = axes.imshow(
            np.ma.masked_where(grid <= 0, grid),
            cmap=TREE_COLOURS,
            origin="lower",
            extent=(-1, 1, -1, 1),
            vmin=0,
            vmax=max(float(grid.max()), 1e-12),
            rasterized=True,
            zorder=0,
        )
        axes.set_facecolor("white")
        handles: list[Line2D | Patch] = [Patch(facecolor="#41ab5d", label="trees")]
        quality_norm = Normalize(0.0, 1.0)
        if samples == 1:
            for x, y, radius, quality in discs:
                colour = QUALITY_COLOURS(quality_norm(quality))
                axes.add_patch(
                    Circle(
                        (x, y),
                        radius,
                        facecolor=colour,
                        alpha=0.6,
                        edgecolor=GUARD_BLUE,
                        linewidth=1,
                        zorder=2,
                    )
                )
                axes.plot(x, y, marker="o", markersize=3, color=GUARD_BLUE, zorder=3)
            blues = ScalarMappable(norm=quality_norm, cmap=QUALITY_COLOURS)
            quality_label = "drone sensing quality P_H"
        else:
            layer = coverage_layer(discs, samples)
            top = max(float(layer.max()), 1e-12)
            # the stronger the coverage, the more opaque: where no drone reaches, the trees show
            blues = axes.imshow(
                layer,
                cmap="Blues",
                origin="lower",
                extent=(-1, 1, -1, 1),
                vmin=0,
                vmax=top,
                alpha=0.75 * np.clip(layer / top, 0, 1) ** 0.5,
                rasterized=True,
                zorder=1,
            )
            quality_label = f"expected sensing quality Σ P_H ({samples} samples)"
        if discs:
            handles.append(Patch(facecolor="#6baed6", edgecolor=GUARD_BLUE, label="drone discs (by P_H)"))
        for polygon in rings:
            for ring in polygon:
                outline = np.asarray(ring, dtype=np.float64).reshape(-1, 2)
                closed = np.vstack((outline, outline[:1]))
                axes.plot(closed[:, 0], closed[:, 1], color="black", linewidth=1.2, zorder=3)
        handles.append(Line2D([], [], color="black", linewidth=1.2, label="forest outline"))
        if len(lumberjacks):
            xy = np.asarray(lumberjacks, dtype=np.float64).reshape(-1, 2)
            axes.scatter(xy[:, 0], xy[:, 1], s=9, color=LUMBERJACK_RED, alpha=0.6, linewidths=0, zorder=4)
            handles.append(_dot(LUMBERJACK_RED, "lumberjacks (samples)"))
        for point in best_response:
            centre = (float(point[0]), float(point[1]))
            axes.add_patch(
                Circle(centre, chop_radius, fill=False, edgecolor=RESPONSE_ORANGE, linewidth=2.2, zorder=5)
            )
            axes.plot(*centre, marker="+", markersize=9, markeredgewidth=2, color=RESPONSE_ORANGE, zorder=6)
        if len(best_response):
            handles.append(
                Line2D(
                    [],
                    [],
                    linestyle="none",
                    marker="o",
                    markersize=9,
                    markerfacecolor="none",
                    markeredgewidth=2,
                    color=RESPONSE_ORANGE,
                    label="best response (chop disc)",
                )
            )
        tree_bar = figure.colorbar(trees, ax=axes, shrink=0.8, pad=0.02, fraction=0.05)
        tree_bar.set_label(f"trees per bin ({grid.shape[0]} × {grid.shape[1]} bins)")
        if discs:
            quality_bar = figure.colorbar(blues, ax=axes, shrink=0.8, pad=0.02, fraction=0.05)
            quality_bar.set_label(quality_label)
        axes.set_xlabel("x" + (f" ({unit})" if unit else ""))
        axes.set_ylabel("y")
        _legend(axes, handles)
        return _render(figure)
