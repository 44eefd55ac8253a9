"""Pictures the API draws itself (Pillow and hand-written SVG: the API process never imports
matplotlib): a stored forest (`GET /v1/forests/{id}/image.png`) and predicted trajectories
(`POST /v1/predictions?plot=1`, `&format=svg`). The job artifacts are drawn on the workers by
media/plots.py.

Trees green (darker = denser), outside the disk grey; strategies are drawn on the forest by
media/plots.py.
"""

from __future__ import annotations

import io
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from html import escape

import numpy as np
from PIL import Image, ImageDraw


def _to_pixel(x: float, y: float, size: int) -> tuple[float, float]:
    return (x + 1) * (size - 1) / 2, (1 - y) * (size - 1) / 2


def render_forest(
    density: np.ndarray | None = None,
    trees: np.ndarray | None = None,
    size: int = 480,
) -> bytes:
    """A PNG of a forest (a density grid, row 0 at y = +1, or cartesian tree points)."""
    canvas = Image.new("RGB", (size, size), "white")
    if density is not None:
        grid = np.asarray(density, dtype=np.float64)
        level = grid / grid.max() if grid.max() > 0 else grid
        green = np.stack((255 - 200 * level, 255 - 90 * level, 255 - 200 * level), axis=-1).astype(np.uint8)
        canvas = Image.fromarray(green, "RGB").resize((size, size), Image.Resampling.NEAREST)
    draw = ImageDraw.Draw(canvas)
    if trees is not None:
        points = np.asarray(trees)
        step = max(1, len(points) // 20_000)  # thin huge lists; the picture does not need them all
        for x, y in points[::step]:
            px, py = _to_pixel(float(x), float(y), size)
            draw.point((px, py), fill=(30, 130, 30))
    # pixels outside the forest's disk: grey; the boundary circle in black
    mask = Image.new("L", (size, size), 255)
    ImageDraw.Draw(mask).ellipse((0, 0, size - 1, size - 1), fill=0)
    canvas.paste((235, 235, 235), mask=mask)
    draw.ellipse((0, 0, size - 1, size - 1), outline="black", width=2)
    buffer = io.BytesIO()
    canvas.save(buffer, format="PNG")
    return buffer.getvalue()


TRAJECTORY_COLOURS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189)]
Path2 = Sequence[Sequence[float] | None]


class _SceneLayout:
    """Where a scene's points land on a square picture of `size` px (equal scales, north up), and
    a scale bar of a round length (1, 2 or 5 × 10^k units) near a fifth of the width."""

    margin, top = 20, 34

    def __init__(self, paths: Sequence[Path2], size: int) -> None:
        points = [p for path in paths for p in path if p is not None]
        xs, ys = [p[0] for p in points], [p[1] for p in points]
        self.span = max(max(xs) - min(xs), max(ys) - min(ys), 1e-6) * 1.1
        self.centre = ((min(xs) + max(xs)) / 2, (min(ys) + max(ys)) / 2)
        self.size, self.inner = size, size - 2 * self.margin
        target = self.span / 5
        power = 10 ** math.floor(math.log10(target))
        self.bar = next(step * power for step in (5, 2, 1) if step * power <= target)
        self.bar_pixels = self.bar / self.span * self.inner

    def pixel(self, point: Sequence[float]) -> tuple[float, float]:
        return (
            self.margin + (point[0] - self.centre[0] + self.span / 2) / self.span * self.inner,
            self.top + (self.centre[1] + self.span / 2 - point[1]) / self.span * self.inner,
        )

    @property
    def height(self) -> int:
        return self.size + self.top - self.margin + 18


def _paths(observed: Sequence[Path2], predicted: Sequence[Path2]) -> list[tuple[list, list]]:
    """Per agent: its observed points, and its predicted ones starting from the last observed."""
    out = []
    for seen, future in zip(observed, predicted, strict=True):
        kept = [p for p in seen if p is not None]
        out.append((kept, kept[-1:] + [p for p in future if p is not None]))
    return out


def render_trajectories(
    observed: Sequence[Path2],
    predicted: Sequence[Path2],
    title: str = "",
    unit: str = "",
    size: int = 560,
) -> bytes:
    """A PNG of one scene: each agent's observed path (thick, dots) and predicted path (thin, ring
    at the end), one colour per agent, equal scales, a scale bar in `unit` and a legend."""
    layout = _SceneLayout([*observed, *predicted], size)
    canvas = Image.new("RGB", (size, layout.height), "white")
    draw = ImageDraw.Draw(canvas)
    draw.text((layout.margin, 6), title, fill="black")
    draw.text((layout.margin, 19), "thick + dots: observed   thin + ring: predicted", fill=(90, 90, 90))
    for index, (seen, future) in enumerate(_paths(observed, predicted)):
        colour = TRAJECTORY_COLOURS[index % len(TRAJECTORY_COLOURS)]
        seen_pixels = [layout.pixel(p) for p in seen]
        if len(seen_pixels) > 1:
            draw.line(seen_pixels, fill=colour, width=3)
        for x, y in seen_pixels:
            draw.ellipse((x - 2, y - 2, x + 2, y + 2), fill=colour)
        future_pixels = [layout.pixel(p) for p in future]
        if len(future_pixels) > 1:
            draw.line(future_pixels, fill=colour, width=1)
        if future_pixels:
            x, y = future_pixels[-1]
            draw.ellipse((x - 4, y - 4, x + 4, y + 4), outline=colour, width=2)
    y = layout.height - 12
    draw.line((layout.margin, y, layout.margin + layout.bar_pixels, y), fill="black", width=3)
    draw.text((layout.margin + layout.bar_pixels + 6, y - 6), f"{layout.bar:g} {unit}".strip(), fill="black")
    buffer = io.BytesIO()
    canvas.save(buffer, format="PNG")
    return buffer.getvalue()


def trajectories_svg(
    observed: Sequence[Path2],
    predicted: Sequence[Path2],
    title: str = "",
    unit: str = "",
    size: int = 560,
) -> bytes:
    """The same picture as `render_trajectories`, as SVG (text stays text; paths are polylines)."""
    layout = _SceneLayout([*observed, *predicted], size)

    def points(path: list) -> str:
        return " ".join(f"{x:.1f},{y:.1f}" for x, y in map(layout.pixel, path))

    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{size}" height="{layout.height}" '
        f'viewBox="0 0 {size} {layout.height}" font-family="sans-serif">',
        '<rect width="100%" height="100%" fill="white"/>',
        f'<text x="{layout.margin}" y="16" font-size="13">{escape(title)}</text>',
        f'<text x="{layout.margin}" y="30" font-size="11" fill="#5a5a5a">thick + dots: observed   '
        "thin + ring: predicted</text>",
    ]
    for index, (seen, future) in enumerate(_paths(observed, predicted)):
        red, green, blue = TRAJECTORY_COLOURS[index % len(TRAJECTORY_COLOURS)]
        colour = f"rgb({red},{green},{blue})"
        parts.append(f'<g class="agent" stroke="{colour}" fill="none">')
        parts.append(f'<polyline class="observed" points="{points(seen)}" stroke-width="3"/>')
        parts.append(f'<polyline class="predicted" points="{points(future)}" stroke-width="1.2"/>')
        if future:
            x, y = layout.pixel(future[-1])
            parts.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="4" stroke-width="2"/>')
        parts.append("</g>")
    y = layout.height - 12
    parts.append(
        f'<line class="scale" x1="{layout.margin}" y1="{y}" x2="{layout.margin + layout.bar_pixels:.1f}" '
        f'y2="{y}" stroke="black" stroke-width="3"/>'
    )
    label = escape(f"{layout.bar:g} {unit}".strip())
    parts.append(
        f'<text x="{layout.margin + layout.bar_pixels + 6:.1f}" y="{y + 4}" font-size="12">{label}</text>'
    )
    parts.append("</svg>")
    return "\n".join(parts).encode()


MODEL_COLOURS = [(214, 39, 40), (31, 119, 180), (44, 160, 44), (255, 127, 14), (148, 103, 189), (140, 86, 75)]
"""one per model in a comparison (observed paths are black, the ground truth grey)"""
MAX_COMPARED = len(MODEL_COLOURS)


@dataclass
class _Shape:
    """One drawing primitive of a comparison: a polyline, a dot or a text, in pixels."""

    kind: str  # "line", "dot" or "text"
    points: list[tuple[float, float]]
    colour: tuple[int, int, int]
    width: float = 1.0  # a line's width, a dot's radius, a text's font size
    dashed: bool = False
    filled: bool = False
    css: str = ""
    text: str = ""
    model: str | None = None  # the model whose prediction this draws


def _comparison_shapes(
    observed: Sequence[Path2],
    truth: Sequence[Path2] | None,
    predictions: Mapping[str, Sequence[Path2]],
    title: str,
    unit: str,
    size: int,
) -> tuple[_SceneLayout, list[_Shape]]:
    """A comparison as drawing primitives, so the PNG and the SVG draw the same picture."""
    futures = [list(path) for path in truth] if truth is not None else [[] for _ in observed]
    every = [*observed, *futures, *(path for paths in predictions.values() for path in paths)]
    layout = _SceneLayout(every, size)
    grey, black = (150, 150, 150), (0, 0, 0)
    legend = [("observed", black)] + ([("ground truth", grey)] if truth is not None else [])
    legend += [(name, MODEL_COLOURS[index]) for index, name in enumerate(predictions)]
    layout.top = 34 + 16 * math.ceil(len(legend) / 3)  # the legend's rows under the title
    shapes = [_Shape("text", [(layout.margin, 6)], black, 13, text=title)]
    for index, (label, colour) in enumerate(legend):
        x, y = layout.margin + (index % 3) * (layout.inner / 3), 24 + 16 * (index // 3)
        dashed = label == "ground truth"
        shapes.append(_Shape("line", [(x, y + 6), (x + 22, y + 6)], colour, 3, dashed, css="legend"))
        shapes.append(_Shape("text", [(x + 28, y)], colour, 11, text=label))
    seen_paths = [[p for p in path if p is not None] for path in observed]
    for path, future in zip(seen_paths, futures, strict=True):
        points = path[-1:] + [p for p in future if p is not None]
        if len(points) > 1:
            shapes.append(_Shape("line", [layout.pixel(p) for p in points], grey, 2, True, css="truth"))
    for index, (name, paths) in enumerate(predictions.items()):
        colour = MODEL_COLOURS[index]
        for path, predicted in zip(seen_paths, paths, strict=True):
            points = path[-1:] + [p for p in predicted if p is not None]
            pixels = [layout.pixel(p) for p in points]
            shapes.append(_Shape("line", pixels, colour, 1.5, css="predicted", model=name))
            shapes.append(_Shape("dot", pixels[-1:], colour, 3, model=name))
    for path in seen_paths:
        pixels = [layout.pixel(p) for p in path]
        shapes.append(_Shape("line", pixels, black, 3, css="observed"))
        shapes.extend(_Shape("dot", [pixel], black, 2, filled=True) for pixel in pixels)
    y = layout.height - 12
    bar: list[tuple[float, float]] = [(layout.margin, y), (layout.margin + layout.bar_pixels, y)]
    shapes.append(_Shape("line", bar, black, 3, css="scale"))
    label = f"{layout.bar:g} {unit}".strip()
    shapes.append(_Shape("text", [(layout.margin + layout.bar_pixels + 6, y - 6)], black, 12, text=label))
    return layout, shapes


def render_comparison(
    observed: Sequence[Path2],
    truth: Sequence[Path2] | None,
    predictions: Mapping[str, Sequence[Path2]],
    title: str = "",
    unit: str = "",
    size: int = 640,
) -> bytes:
    """A PNG of one scene: each agent's observed path (black, dots), its ground truth when given
    (grey, dashed) and each model's prediction in the model's colour, a legend and a scale bar."""
    layout, shapes = _comparison_shapes(observed, truth, predictions, title, unit, size)
    canvas = Image.new("RGB", (size, layout.height), "white")
    draw = ImageDraw.Draw(canvas)
    for shape in shapes:
        if shape.kind == "text":
            draw.text(shape.points[0], shape.text, fill=shape.colour)
        elif shape.kind == "dot":
            for x, y in shape.points:
                box = (x - shape.width, y - shape.width, x + shape.width, y + shape.width)
                if shape.filled:
                    draw.ellipse(box, fill=shape.colour)
                else:
                    draw.ellipse(box, outline=shape.colour, width=1)
        elif len(shape.points) > 1:
            width = max(1, round(shape.width))
            if shape.dashed:  # the first half of each segment
                for start, end in itertools.pairwise(shape.points):
                    middle = ((start[0] + end[0]) / 2, (start[1] + end[1]) / 2)
                    draw.line([start, middle], fill=shape.colour, width=width)
            else:
                draw.line(shape.points, fill=shape.colour, width=width)
    buffer = io.BytesIO()
    canvas.save(buffer, format="PNG")
    return buffer.getvalue()


def comparison_svg(
    observed: Sequence[Path2],
    truth: Sequence[Path2] | None,
    predictions: Mapping[str, Sequence[Path2]],
    title: str = "",
    unit: str = "",
    size: int = 640,
) -> bytes:
    """`render_comparison`'s picture as SVG: one <g class="model" data-model=NAME> per model holding
    one polyline (class "predicted") per agent, so a reader or a test can find each model's paths."""
    layout, shapes = _comparison_shapes(observed, truth, predictions, title, unit, size)
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{size}" height="{layout.height}" '
        f'viewBox="0 0 {size} {layout.height}" font-family="sans-serif">',
        '<rect width="100%" height="100%" fill="white"/>',
    ]
    group: str | None = None
    for shape in shapes:
        if shape.model != group:
            if group is not None:
                parts.append("</g>")
            if shape.model is not None:
                parts.append(f'<g class="model" data-model="{escape(shape.model)}">')
            group = shape.model
        rgb = "rgb({},{},{})".format(*shape.colour)
        if shape.kind == "text":
            x, y = shape.points[0]
            parts.append(
                f'<text x="{x:.1f}" y="{y + shape.width:.1f}" font-size="{shape.width:g}" fill="{rgb}">'
                f"{escape(shape.text)}</text>"
            )
        elif shape.kind == "dot":
            fill = rgb if shape.filled else "none"
            parts.extend(
                f'<circle cx="{x:.1f}" cy="{y:.1f}" r="{shape.width:g}" fill="{fill}" stroke="{rgb}"/>'
                for x, y in shape.points
            )
        else:
            points = " ".join(f"{x:.1f},{y:.1f}" for x, y in shape.points)
            dash = ' stroke-dasharray="5,4"' if shape.dashed else ""
            parts.append(
                f'<polyline class="{shape.css}" points="{points}" fill="none" stroke="{rgb}" '
                f'stroke-width="{shape.width:g}"{dash}/>'
            )
    if group is not None:
        parts.append("</g>")
    parts.append("</svg>")
    return "\n".join(parts).encode()
