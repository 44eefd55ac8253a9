"""A stored forest (the job store's hash) decoded into arrays, for the engine and for rendering."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from media.presets import PRESET_TREES, preset_density


@dataclass(frozen=True)
class ForestData:
    kind: str
    """'image', 'trees' or 'preset'"""
    trees_total: float
    density: np.ndarray | None = None
    """[G, G] density grid, row 0 at y = +1 (images and presets)"""
    trees: np.ndarray | None = None
    """[T, 2] cartesian tree points (tree lists)"""

    @classmethod
    def from_record(cls, record: Mapping[str, object]) -> ForestData:
        def text(name: str) -> str:
            value = record.get(name) or b""
            return value.decode() if isinstance(value, bytes) else str(value)

        kind = text("kind")
        data = record.get("data") or b""
        assert isinstance(data, bytes)
        if kind == "preset":
            return cls(kind, PRESET_TREES, density=preset_density(text("preset")))
        if kind == "image":
            size = int(text("grid_size"))
            grid = np.frombuffer(data, dtype=np.float32).reshape(size, size).astype(np.float64)
            return cls(kind, float(text("trees_total")), density=grid)
        if kind == "trees":
            return cls(
                kind, float(text("trees_total")), trees=np.frombuffer(data, dtype=np.float64).reshape(-1, 2)
            )
        raise ValueError(f"unknown forest kind {kind!r}")
