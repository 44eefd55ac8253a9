"""Preset forests as engine `Forest`s (the densities themselves live in `forests.presets`)."""

from __future__ import annotations

from engine.games.forest import Forest
from forests.presets import PRESET_TREES, PRESETS, preset_density

__all__ = ["PRESETS", "preset_density", "preset_forest"]


def preset_forest(name: str) -> Forest:
    return Forest.from_density(preset_density(name), PRESET_TREES)
