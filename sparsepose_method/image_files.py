"""Reading user photos the same way everywhere (EXIF rotation, any bit depth or mode, clear errors),
and finding them in a folder. Shared by the front end and the data pipeline."""

from __future__ import annotations

import math
from pathlib import Path
from typing import List, Optional, Tuple

import numpy as np

from sparsepose_method.errors import SparsePoseInputError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".webp")


def load_image_uint8(
    path: Path, size: Optional[Tuple[int, int]] = None, keep_alpha: bool = True, min_side: Optional[int] = None
) -> np.ndarray:
    """Decode an image file to ``(H, W, 3)`` or ``(H, W, 4)`` uint8.

    EXIF orientation is applied; grayscale and palette images become RGB; 16-bit and float images are
    rescaled to 8 bits by their type's range; an alpha channel is kept when ``keep_alpha``.

    Args:
        path: image file.
        size: optional ``(width, height)`` to resize to (area filter when shrinking).
        keep_alpha: return RGBA for images that have transparency.
        min_side: decode at a reduced size whose longer side is still at least this (JPEG only:
            libjpeg's DCT scaling by 1/2, 1/4 or 1/8, measured 7x faster than the full decode of a
            4032x3024 photo); other formats, and photos already within it, decode in full.

    Raises:
        SparsePoseInputError: the file cannot be decoded.
    """
    from PIL import Image, ImageOps

    try:
        with Image.open(path) as img:
            if min_side is not None and img.format == "JPEG" and max(img.size) > min_side:
                scale = min_side / max(img.size)
                # draft() keeps every side at least the requested one (EXIF rotation does not change the longer side).
                img.draft(img.mode, (math.ceil(img.size[0] * scale), math.ceil(img.size[1] * scale)))
            img = ImageOps.exif_transpose(img)
            img.load()
    except Exception as exc:  # PIL raises many types for unreadable files
        raise SparsePoseInputError(
            f"The image {path} cannot be decoded ({type(exc).__name__}: {exc}).",
            "Replace or remove that file; every file with an image extension must be a readable image.",
        ) from exc
    has_alpha = img.mode in ("RGBA", "LA", "PA") or (img.mode == "P" and "transparency" in img.info)
    if img.mode in ("I;16", "I;16B", "I;16L", "I", "F"):
        array = np.asarray(img, dtype=np.float64)
        top = 65535.0 if img.mode.startswith("I;16") or array.max(initial=0) > 255 else 255.0
        if img.mode == "F":
            top = 1.0 if array.max(initial=0) <= 1.0 else 255.0
        array = np.clip(array / top * 255.0 + 0.5, 0, 255).astype(np.uint8)
        array = np.repeat(array[:, :, None], 3, axis=2)
        img = Image.fromarray(array, "RGB")
    elif keep_alpha and has_alpha:
        img = img.convert("RGBA")
    else:
        img = img.convert("RGB")
    if size is not None and tuple(img.size) != tuple(size):
        shrinking = size[0] < img.size[0]
        img = img.resize(tuple(size), resample=Image.Resampling.BOX if shrinking else Image.Resampling.BILINEAR)
    return np.asarray(img, dtype=np.uint8).copy()


def list_images(folder: Path) -> List[Path]:
    """Image files directly inside ``folder``, sorted by name (hidden files skipped)."""
    return sorted(
        p for p in folder.iterdir() if p.is_file() and not p.name.startswith(".") and p.suffix.lower() in IMAGE_SUFFIXES
    )


def image_size(path: Path) -> tuple[int, int]:
    """``(width, height)`` of an image file as stored (EXIF orientation applied), without decoding it."""
    from PIL import Image

    try:
        with Image.open(path) as img:
            orientation = img.getexif().get(0x0112, 1)
            width, height = img.size
    except Exception as exc:  # PIL raises many types for unreadable files
        raise SparsePoseInputError(
            f"The image {path} cannot be read ({type(exc).__name__}: {exc}).",
            "Replace or remove that file; every file with an image extension in the folder must be a readable image.",
        ) from exc
    # EXIF orientations 5-8 swap width and height once the rotation is applied.
    return (height, width) if orientation in (5, 6, 7, 8) else (width, height)
