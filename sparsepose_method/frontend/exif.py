"""Focal length from the photos' EXIF: the camera's own calibration, where three views cannot give one.

Three views constrain the focal length weakly: on DTU scan24's standard split, bundle adjustment started
at the calibrated cameras with the focal free ends at 0.83 of the calibrated focal, with a lower
reprojection error than the calibrated cameras (``benchmarks/results/frontend_depth_bias.md``). A phone
or camera writes its focal into every photo, so when the photos carry one, the front end uses it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence, Tuple

# EXIF tag numbers (CIPA DC-008 / Exif 2.3)
_EXIF_IFD = 0x8769
_FOCAL_LENGTH = 0x920A
_FOCAL_LENGTH_35MM = 0xA405
_FOCAL_PLANE_X_RESOLUTION = 0xA20E
_FOCAL_PLANE_RESOLUTION_UNIT = 0xA210
_PIXEL_X_DIMENSION = 0xA002
_PIXEL_Y_DIMENSION = 0xA003

FULL_FRAME_DIAGONAL_MM = math.hypot(36.0, 24.0)
"""Diagonal of the 36 x 24 mm frame that "35 mm equivalent" focal lengths refer to (43.27 mm)."""

_UNIT_MM = {2: 25.4, 3: 10.0, 4: 1.0, 5: 1e-3}
"""FocalPlaneResolutionUnit -> millimetres: 2 inch, 3 cm (Exif); 4 mm, 5 um (used by some makers)."""


@dataclass
class ExifFocal:
    """A focal length read from EXIF."""

    relative: float
    """Focal length / longer image side (independent of resizing and of portrait/landscape)."""
    source: str
    """Which tags gave it, e.g. ``FocalLengthIn35mmFilm 26 mm``."""


def focal_relative_from_35mm(focal_35mm: float, width: int, height: int) -> float:
    r"""Focal / longer side of a ``width x height`` image whose 35 mm equivalent focal is ``focal_35mm``.

    The equivalence matches diagonal fields of view:
    :math:`f / \max(w, h) = f_{35} \sqrt{w^2 + h^2} / (43.27\,\text{mm} \cdot \max(w, h))`,
    so a 4:3 photo gives :math:`f_{35} / 34.6` and a 3:2 photo :math:`f_{35} / 36`.
    """
    if not (focal_35mm > 0 and width > 0 and height > 0):
        raise ValueError(f"focal_35mm, width and height must be positive, got {focal_35mm}, {width}, {height}")
    return float(focal_35mm) * math.hypot(width, height) / (FULL_FRAME_DIAGONAL_MM * max(width, height))


def _positive(value) -> Optional[float]:
    try:
        number = float(value)
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return number if math.isfinite(number) and number > 0 else None


def read_exif_focal(path: Path) -> Optional[ExifFocal]:
    """The focal length of one photo from its EXIF, or None when it has none usable.

    ``FocalLengthIn35mmFilm`` is preferred; otherwise ``FocalLength`` (mm) with
    ``FocalPlaneXResolution`` (pixels per unit on the sensor, unit from ``FocalPlaneResolutionUnit``),
    relative to the sensor image's longer side (``PixelX/YDimension``, else the stored image's size).

    Convention: unreadable files, missing, zero or non-finite tags give None (nothing is guessed).
    """
    from PIL import Image

    try:
        with Image.open(path) as img:
            size = img.size
            exif = img.getexif().get_ifd(_EXIF_IFD)
    except Exception:  # noqa: BLE001 - any decoding problem is reported by the image checks
        return None
    width, height = size
    f35 = _positive(exif.get(_FOCAL_LENGTH_35MM))
    if f35 is not None:
        return ExifFocal(focal_relative_from_35mm(f35, width, height), f"FocalLengthIn35mmFilm {f35:g} mm")
    focal_mm = _positive(exif.get(_FOCAL_LENGTH))
    x_resolution = _positive(exif.get(_FOCAL_PLANE_X_RESOLUTION))
    unit_mm = _UNIT_MM.get(int(exif.get(_FOCAL_PLANE_RESOLUTION_UNIT, 2) or 0))
    if focal_mm is None or x_resolution is None or unit_mm is None:
        return None
    sensor_w = _positive(exif.get(_PIXEL_X_DIMENSION)) or width
    sensor_h = _positive(exif.get(_PIXEL_Y_DIMENSION)) or height
    focal_px = focal_mm * x_resolution / unit_mm
    return ExifFocal(focal_px / max(sensor_w, sensor_h), f"FocalLength {focal_mm:g} mm at {x_resolution / unit_mm:g} px/mm")


def shared_exif_focal(paths: Sequence[Path], tolerance: float = 0.01) -> Tuple[Optional[ExifFocal], str]:
    """One focal for all photos from EXIF, and a sentence saying what was found.

    The front end models one shared focal, so EXIF is used only when every photo has one and they
    agree within ``tolerance`` (relative); their median is returned.

    Convention: an empty list, a photo without EXIF focal or disagreeing photos (a zoom changed between
    shots) give ``(None, reason)``.
    """
    paths = [Path(p) for p in paths]
    found = [read_exif_focal(p) for p in paths]
    missing = [p.name for p, f in zip(paths, found) if f is None]
    if not paths or missing:
        shown = ", ".join(missing[:3]) + (" ..." if len(missing) > 3 else "")
        return None, f"no EXIF focal length in {shown or 'the photos'}"
    ordered = sorted(found, key=lambda f: f.relative)
    low, high, median = ordered[0].relative, ordered[-1].relative, ordered[len(ordered) // 2]
    if high - low > tolerance * median.relative:
        return None, (f"EXIF focal lengths differ between photos ({low:.3f}-{high:.3f} x longer side); "
                      "one shared focal is estimated instead")
    return median, f"EXIF focal {median.relative:.3f} x longer side ({median.source})"
