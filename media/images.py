"""Uploaded forest images -> tree-density grids, safely (size caps before decoding, no bombs)."""

from __future__ import annotations

import io
import warnings

import numpy as np
from PIL import Image, UnidentifiedImageError

MAX_SIDE = 4096
MIN_SIDE = 16
MAX_JPEG_SCANS = 20
"""scans (SOS markers) a JPEG may have: a progressive file is redecoded once per scan, and a crafted
one with thousands of empty scans passes the size caps and costs seconds of uncancellable CPU (~1.3
ms a scan, issue 38's drill). Pillow's progressive colour JPEG (libjpeg's script) has 10; counted
before decoding."""
GRID = 200
"""densities are resampled to GRID × GRID over [-1, 1]² (the image's inscribed circle is the forest)"""
OPENERS = ("PNG", "JPEG")
"""the only Pillow plugins an upload's bytes reach: no other format's parser runs on untrusted input"""
FORMATS = {"PNG", "JPEG", "MPO"}
"""what those open as: MPO is a phone camera's multi-picture JPEG (its first picture is used); Pillow
opens it through JPEG's plugin, which is why it is no opener of its own"""
MAGIC = (
    ((b"GIF87a", b"GIF89a"), 0, "a GIF"),
    ((b"BM",), 0, "a BMP"),
    ((b"II*\x00", b"MM\x00*"), 0, "a TIFF"),
    ((b"WEBP",), 8, "a WebP"),
    ((b"ftyp",), 4, "a HEIF/AVIF"),
)
"""(prefixes, offset, name) of formats people send instead, to name them in the refusal (no parsing)"""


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
            image = Image.open(io.BytesIO(data), formats=OPENERS)  # reads the header only
            if image.format not in FORMATS:  # unreachable with OPENERS; kept as a guard
                raise ForestImageError(f"send a PNG or JPEG image, not {image.format or 'this'}", status=415)
            width, height = image.size
            if width > MAX_SIDE or height > MAX_SIDE:
                raise ForestImageError(f"the image is {width}×{height}; at most {MAX_SIDE}×{MAX_SIDE} pixels")
            if width < MIN_SIDE or height < MIN_SIDE:
                raise ForestImageError(
                    f"the image is {width}×{height}; at least {MIN_SIDE}×{MIN_SIDE} pixels"
                )
            if image.format != "PNG" and (scans := jpeg_scans(data)) > MAX_JPEG_SCANS:
                raise ForestImageError(
                    f"the JPEG has {scans} scans; at most {MAX_JPEG_SCANS} are decoded (save it as a "
                    "baseline JPEG or a PNG)"
                )
            image.load()  # decodes; a truncated or corrupt file fails here
    except ForestImageError:
        raise
    except UnidentifiedImageError as error:
        seen = _looks_like(data)
        start = f"send a PNG or JPEG image, not {seen}" if seen else "the upload is not a PNG or JPEG image"
        raise ForestImageError(f"{start} (only PNG and JPEG uploads are read)", status=415) from error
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
    square = _brightness(image).crop((left, top, left + side, top + side))
    pixels = np.asarray(square.resize((grid, grid), Image.Resampling.BOX), dtype=np.float64).clip(0.0, 1.0)
    density = 1.0 - pixels if trees_are == "dark" else pixels
    return density * disk_mask(grid)  # pixels outside the inscribed circle carry no trees


def jpeg_scans(data: bytes) -> int:
    """The scans (SOS markers) of a JPEG's first picture, counted by walking its markers: header
    segments are skipped by their lengths and entropy-coded data to its next marker, so bytes inside
    an APP segment (an EXIF thumbnail) are not counted; at EOI the first picture ends (an MPO's
    further pictures are not decoded)."""
    if not data.startswith(b"\xff\xd8"):
        return 0
    position, scans, size = 2, 0, len(data)
    while position + 1 < size:
        if data[position] != 0xFF:  # entropy-coded data: on to its next marker
            position = data.find(b"\xff", position)
            if position < 0:
                break
            continue
        marker = data[position + 1]
        if marker == 0xFF:  # a fill byte before a marker
            position += 1
        elif marker in (0x00, 0x01) or 0xD0 <= marker <= 0xD7:  # stuffing, TEM, restarts: no length
            position += 2
        elif marker == 0xD9:  # EOI
            break
        else:
            scans += marker == 0xDA
            position += 2 + int.from_bytes(data[position + 2 : position + 4], "big")
    return scans


def _looks_like(data: bytes) -> str | None:
    """What a refused upload seems to be, by its first bytes alone (for the message); None: unknown."""
    return next((name for prefixes, offset, name in MAGIC if data.startswith(prefixes, offset)), None)


def _brightness(image: Image.Image) -> Image.Image:
    """Brightness in [0, 1] as an 'F' image: 16-bit greys keep their range; alpha goes onto white."""
    if image.mode in ("I;16", "I;16B", "I;16L", "I"):
        values = np.asarray(image, dtype=np.float64)
        scale = 65535.0 if image.mode.startswith("I;16") else max(float(values.max()), 1.0)
        return Image.fromarray((values / scale).astype(np.float32), mode="F")
    if image.mode in ("RGBA", "LA", "PA") or (image.mode == "P" and "transparency" in image.info):
        rgba = image.convert("RGBA")
        image = Image.alpha_composite(Image.new("RGBA", rgba.size, (255, 255, 255, 255)), rgba)
    grey = np.asarray(image.convert("L"), dtype=np.float32) / 255.0
    return Image.fromarray(grey, mode="F")


def disk_mask(grid: int) -> np.ndarray:
    """[grid, grid] 1 where a pixel's centre lies in the unit disk (the forest), else 0."""
    centres = -1 + (np.arange(grid) + 0.5) * 2 / grid
    x, y = np.meshgrid(centres, centres)
    return (x**2 + y**2 <= 1.0).astype(np.float64)
