"""PNG pictures the API draws itself (Pillow only: the API process never imports matplotlib):
a stored forest (`GET /v1/forests/{id}/image.png`) and predicted trajectories
(`POST /v1/predictions?plot=1`). The job artifacts are drawn on the workers by forests/plots.py.

Trees green (darker = denser), guard samples blue, lumberjack samples red, the best-response
lumberjack's stop and radial path highlighted in orange.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence

import numpy as np
from PIL import Image, ImageDraw

Polar = Sequence[float]


def _to_pixel(x: float, y: float, size: int) -> tuple[float, float]:
    return (x + 1) * (size - 1) / 2, (1 - y) * (size - 1) / 2


def _polar_pixel(point: Polar, size: int) -> tuple[float, float]:
    rho, phi = point[0], point[1]
    return _to_pixel(rho * math.cos(phi), rho * math.sin(phi), size)


def render_forest(
    density: np.ndarray | None = None,
    trees: np.ndarray | None = None,
    guards: Sequence[Polar] = (),
    lumberjacks: Sequence[Polar] = (),
    best_response: Sequence[Polar] = (),
    size: int = 480,
) -> bytes:
    """A PNG of a forest (a density grid, row 0 at y = +1, or cartesian tree points) with overlays."""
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
    for point in guards:
        px, py = _polar_pixel(point, size)
        draw.ellipse((px - 2, py - 2, px + 2, py + 2), fill=(40, 80, 220))
    for point in lumberjacks:
        px, py = _polar_pixel(point, size)
        draw.ellipse((px - 2, py - 2, px + 2, py + 2), fill=(220, 40, 40))
    for point in best_response:
        edge = _polar_pixel((1.0, point[1]), size)
        stop = _polar_pixel(point, size)
        draw.line((edge, stop), fill=(255, 140, 0), width=3)
        draw.ellipse((stop[0] - 6, stop[1] - 6, stop[0] + 6, stop[1] + 6), outline=(255, 140, 0), width=3)
    buffer = io.BytesIO()
    canvas.save(buffer, format="PNG")
    return buffer.getvalue()


TRAJECTORY_COLOURS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189)]


def render_trajectories(
    observed: Sequence[Sequence[tuple[float, float] | None]],
    predicted: Sequence[Sequence[tuple[float, float]]],
    title: str = "",
    size: int = 560,
) -> bytes:
    """A PNG of one scene: each agent's observed path (solid, dots) and predicted path (thin, ring at
    the end), one colour per agent, equal scales on both axes."""
    points = [p for path in observed for p in path if p is not None] + [p for path in predicted for p in path]
    xs, ys = [p[0] for p in points], [p[1] for p in points]
    low_x, high_x, low_y, high_y = min(xs), max(xs), min(ys), max(ys)
    span = max(high_x - low_x, high_y - low_y, 1e-6) * 1.1
    centre_x, centre_y = (low_x + high_x) / 2, (low_y + high_y) / 2
    margin, top = 20, 30
    inner = size - 2 * margin

    def pixel(point: Sequence[float]) -> tuple[float, float]:
        return (
            margin + (point[0] - centre_x + span / 2) / span * inner,
            top + (centre_y + span / 2 - point[1]) / span * inner,
        )

    canvas = Image.new("RGB", (size, size + top - margin), "white")
    draw = ImageDraw.Draw(canvas)
    draw.text((margin, 8), f"{title}  (solid: observed, thin: predicted)", fill="black")
    for index, (seen, future) in enumerate(zip(observed, predicted, strict=True)):
        colour = TRAJECTORY_COLOURS[index % len(TRAJECTORY_COLOURS)]
        seen_pixels = [pixel(p) for p in seen if p is not None]
        if len(seen_pixels) > 1:
            draw.line(seen_pixels, fill=colour, width=3)
        for x, y in seen_pixels:
            draw.ellipse((x - 2, y - 2, x + 2, y + 2), fill=colour)
        future_pixels = ([seen_pixels[-1]] if seen_pixels else []) + [pixel(p) for p in future]
        if len(future_pixels) > 1:
            draw.line(future_pixels, fill=colour, width=1)
        if future_pixels:
            x, y = future_pixels[-1]
            draw.ellipse((x - 4, y - 4, x + 4, y + 4), outline=colour, width=2)
    buffer = io.BytesIO()
    canvas.save(buffer, format="PNG")
    return buffer.getvalue()
