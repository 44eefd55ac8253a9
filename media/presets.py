"""The thesis's representative forests F1–F5, rebuilt as deterministic smooth tree densities.

Pure numpy: the API renders presets and the engine plays on them from this one definition.

The thesis's forests are images (tree densities); each preset here is a closed-form density on a
200 × 200 grid over [-1, 1]², scaled to 10,000 trees in the unit disk (SPEC §2: about 10⁴ trees,
about 16 per lumberjack on a uniform forest). No randomness: a name always means one forest.
"""

from __future__ import annotations

import numpy as np

PRESET_TREES = 10_000.0
PRESET_GRID = 200
PRESETS = {
    "F1": "a dense central patch",
    "F2": "uniform",
    "F3": "a dense arch of trees plus a small central patch",
    "F4": "a ring with a treeless sector",
    "F5": "three dense patches with nearly empty space between",
}


def _coordinates(size: int) -> tuple[np.ndarray, np.ndarray]:
    centres = -1 + (np.arange(size) + 0.5) * 2 / size
    x, y = np.meshgrid(centres, centres[::-1])  # row 0 at y = +1, as an image
    return x, y


def _bump(x: np.ndarray, y: np.ndarray, cx: float, cy: float, spread: float) -> np.ndarray:
    return np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * spread**2))


def preset_density(name: str, size: int = PRESET_GRID) -> np.ndarray:
    """[size, size] non-negative density of preset `name` (row 0 at y = +1)."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; presets: {', '.join(PRESETS)}")
    x, y = _coordinates(size)
    radius, angle = np.hypot(x, y), np.mod(np.arctan2(y, x), 2 * np.pi)
    if name == "F1":
        density = 0.15 + 6.0 * _bump(x, y, 0.0, 0.0, 0.15)
    elif name == "F2":
        density = np.ones_like(x)
    elif name == "F3":
        in_arch = (angle > np.pi / 6) & (angle < 5 * np.pi / 6)
        arch = np.exp(-((radius - 0.6) ** 2) / (2 * 0.06**2)) * in_arch
        density = 0.1 + 3.0 * arch + 3.0 * _bump(x, y, 0.0, 0.0, 0.06)
    elif name == "F4":
        ring = (radius > 0.45) & (radius < 0.8) & (angle > np.pi / 3)  # the sector [0°, 60°) is treeless
        density = ring.astype(float)
    else:
        patches = [
            6.0 * _bump(x, y, 0.6 * np.cos(a), 0.6 * np.sin(a), 0.08)
            for a in (np.pi / 2, 7 * np.pi / 6, 11 * np.pi / 6)
        ]
        density = 0.02 + np.sum(patches, axis=0)
    return density
