"""The trajectory folders a worker would take from its settings, for the bench scripts that run the
engine in their own process (INTERPLAY_DATA_ROOT, INTERPLAY_CACHE_DIR, INTERPLAY_CACHE_MAX_BYTES)."""

from __future__ import annotations

from core.config import get_settings
from engine.trajectories.data import use_data_root
from engine.trajectories.simulate import use_cache_dir


def use_settings_folders() -> None:
    settings = get_settings()
    use_data_root(settings.data_root)
    use_cache_dir(settings.cache_dir, settings.cache_max_bytes)
