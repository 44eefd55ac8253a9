"""PNG pictures of coverage games (Pillow and numpy only, drawn on the worker).

The tree density green (darker = denser) inside the forest's outline (black); each drone's disc
shaded blue by its sensing quality P_H (a mixed strategy: the quality-weighted share of samples
covering each pixel); lumberjack samples red; the attacker's best response an orange chop disc.
"""

from __future__ import annotations

import io
from collections.abc import Sequence

import numpy as np
from PIL import Image, ImageDraw

Disc = tuple[float, float, float, float]
"""(x, y, radius, quality) in [-1, 1]² units"""
XY = Sequence[float]

DRONE_BLUE = (40, 80, 220)
LUMBERJACK_RED = (220, 40, 40)
RESPONSE_ORANGE = (255, 140, 0)


def _pixel(x: float, y: float, size: int) -> tuple[float, float]:
    return (x + 1) * (size - 1) / 2, (1 - y) * (size - 1) / 2


def _coverage_layer(discs: Sequence[Disc], samples: int, size: int) -> np.ndarray:
    """[size, size] Σ quality over the discs covering each pixel, per sample (the blue's strength)."""
    layer = np.zeros((size, size), dtype=np.float64)
    scale = (size - 1) / 2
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
        inside = (xs - cx) ** 2 + (ys - cy) ** 2 <= r * r
        layer[y0:y1, x0:x1] += quality * inside
    return layer / max(samples, 1)


def render_coverage(
    mass: np.ndarray,
    rings: Sequence[Sequence[Sequence[XY]]],
    discs: Sequence[Disc] = (),
    samples: int = 1,
    lumberjacks: Sequence[XY] = (),
    best_response: Sequence[XY] = (),
    chop_radius: float = 0.1,
    title: str = "",
    size: int = 480,
) -> bytes:
    """A PNG of a coverage forest: `mass` [B1, B2] per bin (row 0 at y = -1), the outline `rings`
    (polygons of rings of (x, y)), drone `discs` from `samples` placements, lumberjack positions and
    the best response's chop discs."""
    grid = np.flipud(np.asarray(mass, dtype=np.float64))  # row 0 at the top of the picture
    level = grid / grid.max() if grid.max() > 0 else grid
    green = np.stack((255 - 200 * level, 255 - 90 * level, 255 - 200 * level), axis=-1).astype(np.uint8)
    canvas = Image.fromarray(green, "RGB").resize((size, size), Image.Resampling.NEAREST).convert("RGBA")
    layer = _coverage_layer(discs, samples, size)
    if layer.max() > 0:
        alpha = (170 * np.clip(layer / max(layer.max(), 1e-12), 0, 1)).astype(np.uint8)
        blue = np.zeros((size, size, 4), dtype=np.uint8)
        blue[..., :3] = DRONE_BLUE
        blue[..., 3] = alpha
        canvas = Image.alpha_composite(canvas, Image.fromarray(blue, "RGBA"))
    canvas = canvas.convert("RGB")
    draw = ImageDraw.Draw(canvas)
    for polygon in rings:
        for ring in polygon:
            points = [_pixel(float(p[0]), float(p[1]), size) for p in ring]
            draw.line([*points, points[0]], fill="black", width=2)
    if samples == 1:  # one placement: each disc's edge and centre
        scale = (size - 1) / 2
        for x, y, radius, _quality in discs:
            cx, cy = _pixel(x, y, size)
            r = radius * scale
            draw.ellipse((cx - r, cy - r, cx + r, cy + r), outline=DRONE_BLUE, width=1)
            draw.ellipse((cx - 2, cy - 2, cx + 2, cy + 2), fill=DRONE_BLUE)
    for point in lumberjacks:
        px, py = _pixel(float(point[0]), float(point[1]), size)
        draw.ellipse((px - 2, py - 2, px + 2, py + 2), fill=LUMBERJACK_RED)
    chop = chop_radius * (size - 1) / 2
    for point in best_response:
        px, py = _pixel(float(point[0]), float(point[1]), size)
        draw.ellipse((px - chop, py - chop, px + chop, py + chop), outline=RESPONSE_ORANGE, width=3)
        draw.line((px - 5, py, px + 5, py), fill=RESPONSE_ORANGE, width=2)
        draw.line((px, py - 5, px, py + 5), fill=RESPONSE_ORANGE, width=2)
    if title:
        draw.text((6, 6), title, fill="black")
    buffer = io.BytesIO()
    canvas.save(buffer, format="PNG")
    return buffer.getvalue()
