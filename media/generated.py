"""A family of generated test forests unlike the presets: clusters, polygons, broken rings, strips.

The presets F1–F5 are what the solvers were tuned on; these are what they are judged on. Each
forest is a named, seeded, closed-form density on the presets' grid (row 0 at y = +1, scaled to
`PRESET_TREES` trees in the disk), so a name always means one forest. `generated_density(kind,
seed)` makes any member of a kind; `GENERATED` names the fixed set the benchmarks and tests use.

Pure numpy, like `media.presets`.
"""

from __future__ import annotations

import numpy as np

from media.presets import PRESET_GRID

KINDS = ("clusters", "polygons", "ring", "strips")

GENERATED: dict[str, tuple[str, int]] = {
    "G1": ("clusters", 1),
    "G2": ("clusters", 2),
    "G3": ("clusters", 3),
    "G4": ("clusters", 4),
    "G5": ("polygons", 1),
    "G6": ("polygons", 2),
    "G7": ("ring", 1),
    "G8": ("ring", 2),
    "G9": ("strips", 1),
    "G10": ("strips", 2),
}
"""the fixed family: name -> (kind, seed)"""


def _coordinates(size: int) -> tuple[np.ndarray, np.ndarray]:
    centres = -1 + (np.arange(size) + 0.5) * 2 / size
    x, y = np.meshgrid(centres, centres[::-1])  # row 0 at y = +1, as an image
    return x, y


def _clusters(x: np.ndarray, y: np.ndarray, random: np.random.Generator) -> np.ndarray:
    """2–6 Gaussian stands, weights 1–6, spreads 0.03–0.2, centres within radius 0.85."""
    count = int(random.integers(2, 7))
    density = np.full_like(x, 0.01)
    for _ in range(count):
        radius, angle = 0.85 * np.sqrt(random.random()), 2 * np.pi * random.random()
        cx, cy = radius * np.cos(angle), radius * np.sin(angle)
        spread, weight = random.uniform(0.03, 0.2), random.uniform(1.0, 6.0)
        density += weight * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * spread**2))
    return density


def _inside_convex(x: np.ndarray, y: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Whether each point lies inside the convex polygon with counter-clockwise `corners` [K, 2]."""
    inside = np.ones_like(x, dtype=bool)
    for (ax, ay), (bx, by) in zip(corners, np.roll(corners, -1, axis=0), strict=True):
        inside &= (bx - ax) * (y - ay) - (by - ay) * (x - ax) >= 0
    return inside


def _polygons(x: np.ndarray, y: np.ndarray, random: np.random.Generator) -> np.ndarray:
    """2–5 filled convex polygons of uniform density, each its own weight, on a sparse floor."""
    count = int(random.integers(2, 6))
    density = np.full_like(x, 0.01)
    for _ in range(count):
        radius, angle = 0.75 * np.sqrt(random.random()), 2 * np.pi * random.random()
        centre = np.array([radius * np.cos(angle), radius * np.sin(angle)])
        angles = np.sort(random.uniform(0, 2 * np.pi, int(random.integers(3, 8))))
        size = random.uniform(0.08, 0.3)
        corners = centre + size * np.stack((np.cos(angles), np.sin(angles)), -1)
        density += random.uniform(1.0, 4.0) * _inside_convex(x, y, corners)
    return density


def _ring(x: np.ndarray, y: np.ndarray, random: np.random.Generator) -> np.ndarray:
    """A ring of radius 0.3–0.8 and width 0.05–0.15 with 1–3 treeless gaps of 20–70°."""
    radius, angle = np.hypot(x, y), np.mod(np.arctan2(y, x), 2 * np.pi)
    centre, width = random.uniform(0.3, 0.8), random.uniform(0.05, 0.15)
    ring = np.abs(radius - centre) < width / 2
    for _ in range(int(random.integers(1, 4))):
        start, span = random.uniform(0, 2 * np.pi), np.radians(random.uniform(20, 70))
        ring &= np.mod(angle - start, 2 * np.pi) > span
    return 0.005 + ring.astype(float)


def _strips(x: np.ndarray, y: np.ndarray, random: np.random.Generator) -> np.ndarray:
    """1–3 thin dense strips (width 0.02–0.06, length 0.6–1.6) at random angles."""
    density = np.full_like(x, 0.005)
    for _ in range(int(random.integers(1, 4))):
        radius, angle = 0.5 * np.sqrt(random.random()), 2 * np.pi * random.random()
        cx, cy = radius * np.cos(angle), radius * np.sin(angle)
        direction = random.uniform(0, np.pi)
        along = (x - cx) * np.cos(direction) + (y - cy) * np.sin(direction)
        across = -(x - cx) * np.sin(direction) + (y - cy) * np.cos(direction)
        width, length = random.uniform(0.02, 0.06), random.uniform(0.6, 1.6)
        density += random.uniform(2.0, 8.0) * ((np.abs(across) < width / 2) & (np.abs(along) < length / 2))
    return density


def generated_density(kind: str, seed: int, size: int = PRESET_GRID) -> np.ndarray:
    """[size, size] non-negative density of the `kind` forest drawn with `seed` (row 0 at y = +1)."""
    makers = {"clusters": _clusters, "polygons": _polygons, "ring": _ring, "strips": _strips}
    if kind not in makers:
        raise ValueError(f"unknown kind {kind!r}; kinds: {', '.join(KINDS)}")
    x, y = _coordinates(size)
    return makers[kind](x, y, np.random.default_rng([KINDS.index(kind), seed]))


def named_density(name: str, size: int = PRESET_GRID) -> np.ndarray:
    """The density of one of `GENERATED`'s forests."""
    if name not in GENERATED:
        raise ValueError(f"unknown generated forest {name!r}; names: {', '.join(GENERATED)}")
    return generated_density(*GENERATED[name], size=size)
