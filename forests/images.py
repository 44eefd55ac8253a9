"""Uploaded forest images -> tree-density grids, safely (size caps before decoding, no bombs)."""

from __future__ import annotations

import io
import warnings

import numpy as np
from PIL import Image, UnidentifiedImageError

MAX_SIDE = 4096
MIN_SIDE = 16
GRID = 200
"""densities are resampled to GRID × GRID over [-1, 1]² (the image's inscribed circle is the forest)"""
FORMATS = {"PNG", "JPEG"}


class ForestImageError(ValueError):
    def __init__(self, message: str, status: int = 422) -> None:
        super().__init__(message)
        self.status = status


def density_from_image(data: bytes, trees_are: str = "dark", grid: int = GRID) -> np.ndarray:
    """PNG/JPEG bytes -> [grid, grid] density in [0, 1] (row 0 at the top, as the image)."""
    if trees_are not in ("dark", "bright"):
        raise ForestImageError("density must be 'dark' (dark pixels are trees) or 'bright'")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            image = Image.open(io.BytesIO(data))  # reads the header only
            if image.format not in FORMATS:
                raise ForestImageError(f"send a PNG or JPEG image, not {image.format or 'this'}", status=415)
            width, height = image.size
            if width > MAX_SIDE or height > MAX_SIDE:
                raise ForestImageError(f"the image is {width}×{height}; at most {MAX_SIDE}×{MAX_SIDE} pixels")
            if width < MIN_SIDE or height < MIN_SIDE:
                raise ForestImageError(
                    f"the image is {width}×{height}; at least {MIN_SIDE}×{MIN_SIDE} pixels"
                )
            image.load()  # decodes; a truncated or corrupt file fails here
    except ForestImageError:
        raise
    except UnidentifiedImageError as error:
        raise ForestImageError("the upload is not a PNG or JPEG image", status=415) from error
    except (
        OSError,
        SyntaxError,
        ValueError,
        Image.DecompressionBombError,
        Image.DecompressionBombWarning,
    ) as error:
        raise ForestImageError(f"the image could not be decoded ({error}); is it truncated?") from error
    side = min(width, height)
    left, top = (width - side) // 2, (height - side) // 2
    square = image.convert("L").crop((left, top, left + side, top + side))
    pixels = np.asarray(square.resize((grid, grid), Image.Resampling.BOX), dtype=np.float64) / 255.0
    return 1.0 - pixels if trees_are == "dark" else pixels
