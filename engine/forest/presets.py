"""Preset and generated forests as engine `Forest`s (the densities live in `media`)."""

from __future__ import annotations

from engine.forest.game import Forest
from media.generated import GENERATED, named_density
from media.presets import PRESET_TREES, PRESETS, preset_density

__all__ = ["GENERATED", "PRESETS", "generated_forest", "preset_density", "preset_forest"]


def preset_forest(name: str) -> Forest:
    return Forest.from_density(preset_density(name), PRESET_TREES)


def generated_forest(name: str) -> Forest:
    """One of `media.generated.GENERATED`'s test forests, with the presets' tree count."""
    return Forest.from_density(named_density(name), PRESET_TREES)
