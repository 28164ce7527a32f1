"""Loading and checking the input photos of the front end."""

from __future__ import annotations

from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from sparsepose_method.errors import SparsePoseInputError
from sparsepose_method.frontend.scene_prior import sha256_of_file
from sparsepose_method.image_files import image_size, load_image_uint8

MIN_VIEWS = 3
TEXTURE_SIDE = 1000
"""The texture check runs on the photos at most this long (cheap at any photo size)."""


def load_rgb(path: Path, min_side: Optional[int] = None) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB of an image file, decoded by :func:`~sparsepose_method.image_files.load_image_uint8`
    (EXIF orientation, grey/palette/16-bit handling, clear errors), at a reduced size whose longer side
    is at least ``min_side`` where the format allows it (JPEG).

    Convention: an alpha channel (e.g. NeRF-synthetic renders) is composited onto white, the
    background NeRF methods train these scenes with.
    """
    image = load_image_uint8(Path(path), keep_alpha=True, min_side=min_side)
    if image.shape[-1] == 4:
        alpha = image[..., 3:].astype(np.float32) / 255.0
        image = np.round(image[..., :3] * alpha + 255.0 * (1.0 - alpha)).astype(np.uint8)
    return image


def to_gray(rgb: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` uint8 -> ``(H, W)`` float32 luminance in [0, 1] (ITU-R 601 weights)."""
    return (rgb.astype(np.float32) @ np.array([0.299, 0.587, 0.114], dtype=np.float32)) / 255.0


def working_size(width: int, height: int, max_side: int) -> Tuple[int, int]:
    """``(width, height)`` scaled so that the longer side is at most ``max_side`` (rounded, at least 1).

    Convention: images already within ``max_side`` keep their size (never enlarged).
    """
    scale = min(1.0, float(max_side) / float(max(width, height)))
    return max(1, int(round(width * scale))), max(1, int(round(height * scale)))


def resize_rgb(rgb: np.ndarray, size: Tuple[int, int]) -> np.ndarray:
    """``(H, W, 3)`` uint8 resized to ``size = (width, height)`` with an area (box) filter, which
    averages every source pixel when shrinking (no aliasing); the same array when the size is equal."""
    from PIL import Image

    if (rgb.shape[1], rgb.shape[0]) == tuple(size):
        return rgb
    return np.asarray(Image.fromarray(rgb).resize(tuple(int(s) for s in size), Image.BOX))


def scale_intrinsics(intrinsics: np.ndarray, from_sizes: np.ndarray, to_sizes: np.ndarray) -> np.ndarray:
    """``(N, 3, 3)`` pinhole matrices of images of ``from_sizes`` ``(N, 2)`` for the same views at
    ``to_sizes``: pixel coordinates scale per axis (``x_to = x_from * W_to / W_from``), so the first
    row of K scales by the width ratio and the second by the height ratio."""
    out = np.array(intrinsics, dtype=np.float64, copy=True)
    ratio = np.asarray(to_sizes, dtype=np.float64) / np.asarray(from_sizes, dtype=np.float64)
    out[:, 0, :] *= ratio[:, 0:1]
    out[:, 1, :] *= ratio[:, 1:2]
    return out


def texture_score(gray: np.ndarray) -> float:
    """99th percentile of the gradient magnitude (intensity in [0, 1] per pixel).

    Convention: a constant image gives 0. The high percentile keeps a small textured object on a
    plain background (most pixels flat) well above the rejection threshold.
    """
    gy, gx = np.gradient(gray.astype(np.float64))
    mag = np.hypot(gx, gy)
    return float(np.percentile(mag, 99))


def resolve_views(images_dir: Path, views: Optional[Sequence[Union[str, int]]] = None) -> List[Path]:
    """The image files to use: all images of ``images_dir`` (sorted), or those named by ``views``.

    ``views`` items are file names (relative to ``images_dir``) or integer indices into the sorted
    image list (strings of digits count as indices unless such a file exists).
    """
    from sparsepose_method.image_files import list_images

    images_dir = Path(images_dir)
    if not images_dir.is_dir():
        raise SparsePoseInputError(
            f"The image folder {images_dir} does not exist or is not a folder.",
            "Pass the folder that holds your photos.",
        )
    available = list_images(images_dir)
    if not views:
        return available
    chosen: List[Path] = []
    for item in views:
        text = str(item)
        if isinstance(item, (int, np.integer)) or (text.isdigit() and not (images_dir / text).exists()):
            index = int(text)
            if not 0 <= index < len(available):
                raise SparsePoseInputError(
                    f"--views index {index} is out of range: {images_dir} has {len(available)} images (0-{len(available) - 1}).",
                    "Use indices into the name-sorted image list, or file names.",
                )
            chosen.append(available[index])
        else:
            path = images_dir / text
            if not path.is_file():
                raise SparsePoseInputError(
                    f"--views names {text}, which is not a file in {images_dir}.",
                    "Give file names relative to the image folder, or indices into its name-sorted list.",
                )
            chosen.append(path)
    if len(set(chosen)) != len(chosen):
        raise SparsePoseInputError("--views names the same image more than once.", "List each view once.")
    return chosen


def check_input_images(
    image_paths: Sequence[Path], min_texture: float = 0.004, hashes: Optional[List[str]] = None,
    decode_side: Optional[int] = None,
) -> Dict[str, object]:
    """Reject inputs the front end cannot work with, naming the failing images.

    Checks: at least 3 images; no two files with identical bytes; every image readable and with
    some texture (99th-percentile gradient magnitude ``>= min_texture``, intensities in [0, 1]).

    Returns ``{"sha256": [...], "images": [(H, W, 3) uint8, ...], "sizes": (N, 2)}`` so files are
    read once: the images decoded at a reduced size with a longer side of at least ``decode_side``
    where the format allows (:func:`load_rgb`; None: in full), ``sizes`` the photos' own (width, height).
    """
    paths = [Path(p) for p in image_paths]
    if len(paths) < MIN_VIEWS:
        names = ", ".join(p.name for p in paths) or "none"
        raise SparsePoseInputError(
            f"The front end needs at least {MIN_VIEWS} photos of the scene, got {len(paths)} ({names}).",
            "Add photos of the same scene taken from different positions (3 or more), or pass more --views.",
        )
    digests = hashes if hashes is not None else [sha256_of_file(p) for p in paths]
    seen: Dict[str, Path] = {}
    for path, digest in zip(paths, digests):
        if digest in seen:
            raise SparsePoseInputError(
                f"{path.name} and {seen[digest].name} are identical files (same bytes).",
                "Each view must be a different photo; remove the duplicate or pick other --views.",
            )
        seen[digest] = path
    images = [load_rgb(p, min_side=None if decode_side is None else max(decode_side, TEXTURE_SIDE)) for p in paths]
    sizes = np.array([image_size(p) for p in paths], dtype=np.int64)
    # Measured at most 1000 px wide, where it costs little at any photo size; smaller photos are as they are.
    flat = [p.name for p, img in zip(paths, images)
            if texture_score(to_gray(resize_rgb(img, working_size(img.shape[1], img.shape[0], TEXTURE_SIDE)))) < min_texture]
    if flat:
        raise SparsePoseInputError(
            f"These images have no texture to match (nearly uniform): {', '.join(flat)}.",
            "Replace them with photos showing the scene's detail, or leave them out with --views.",
        )
    return {"sha256": digests, "images": images, "sizes": sizes}


def full_size_images(image_paths: Sequence[Path], images: Sequence[np.ndarray], sizes: np.ndarray) -> List[np.ndarray]:
    """The photos at their own ``sizes`` ``(N, 2)``: those of ``images`` already at that size are kept, the
    others (decoded at a reduced size for the poses) are decoded again in full."""
    return [img if (img.shape[1], img.shape[0]) == tuple(size) else load_rgb(path)
            for path, img, size in zip(image_paths, images, np.asarray(sizes))]
