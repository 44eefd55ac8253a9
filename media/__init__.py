"""Forest data without torch: presets, safe image decoding into tree densities, PNG rendering.

numpy + Pillow only, so the API process can validate uploads and render forests while the
engine and workers use the very same definitions.
"""
