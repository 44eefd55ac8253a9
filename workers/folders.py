"""The trajectory folders from the deployment's settings, handed to the engine (which reads no
settings itself): the worker does this at start, and so do the test process and the bench scripts
that run the engine in their own process."""

from __future__ import annotations

from core.config import get_settings


def use_settings_folders() -> None:
    """INTERPLAY_DATA_ROOT, INTERPLAY_CACHE_DIR and INTERPLAY_CACHE_MAX_BYTES into the engine."""
    from engine.trajectories.data import use_data_root
    from engine.trajectories.simulate import use_cache_dir

    settings = get_settings()
    use_data_root(settings.data_root)
    use_cache_dir(settings.cache_dir, settings.cache_max_bytes)
