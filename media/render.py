"""Pictures the API draws itself (Pillow and hand-written SVG: the API process never imports
matplotlib): a stored forest (`GET /v1/forests/{id}/image.png`) and predicted trajectories
(`POST /v1/predictions?plot=1`, `&format=svg`). The job artifacts are drawn on the workers by
media/plots.py.

Trees green (darker = denser), outside the disk grey; strategies are drawn on the forest by
media/plots.py.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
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
