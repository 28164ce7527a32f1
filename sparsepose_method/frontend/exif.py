"""Focal length from the photos' EXIF: the camera's own calibration, where three views cannot give one.

Three views constrain the focal length weakly: on DTU scan24's standard split, bundle adjustment started
at the calibrated cameras with the focal free ends at 0.83 of the calibrated focal, with a lower
reprojection error than the calibrated cameras (``benchmarks/results/frontend_depth_bias.md``). A phone
or camera writes its focal into every photo, so when the photos carry one, the front end uses it.

EXIF describes the frame the camera recorded (``PixelXDimension`` x ``PixelYDimension``), not
necessarily the file: a photo resized afterwards keeps its field of view, a cropped one does not. So
the file's size is compared with the recorded one first (:func:`frame_relation`): the same aspect
ratio at another size is a resize, another aspect ratio a crop, no recorded size unknown.
``FocalLengthIn35mmFilm`` holds for the recorded full frame only; ``FocalPlaneXResolution`` (pixels per
unit on the sensor) scales with a resize and not with a crop. Where that leaves more than one value
(a crop: was it resized too?), :func:`focal_readings` returns each reading and the front end lets the
matches decide (:mod:`.classical`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional, Sequence, Tuple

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
    """One reading of the focal length recorded in EXIF."""

    relative: float
    """Focal length / longer side of the photo as stored (independent of portrait/landscape)."""
    source: str
    """Which tags gave it and how, e.g. ``FocalLengthIn35mmFilm 26 mm`` or ``FocalLengthIn35mmFilm 28 mm
    on the recorded 4032x3024 frame, cropped to 378x378 keeping the shorter side``."""
    kind: str = ""
    """Which reading this is (the same kind is compared across photos): ``35mm``, ``35mm-crop-as-frame``,
    ``plane``, with ``@<scale rule>`` for the crop readings."""


@dataclass
class ExifFocalTags:
    """The EXIF values a focal reading needs, and the photo's stored size (None: tag absent or unusable)."""

    stored_size: Tuple[int, int]
    focal_35mm: Optional[float] = None
    focal_plane_px: Optional[float] = None
    """``FocalLength`` (mm) x ``FocalPlaneXResolution`` (px per unit) / unit: the focal in pixels of the
    recorded frame; ``focal_plane_source`` says from which values."""
    focal_plane_source: str = ""
    recorded_size: Optional[Tuple[int, int]] = None
    """``(PixelXDimension, PixelYDimension)``."""


def frame_relation(stored_size: Sequence[int], recorded_size: Optional[Sequence[int]],
                   aspect_tolerance: float = 0.01) -> Tuple[str, float]:
    """How a stored photo relates to the frame its EXIF describes: ``(relation, scale)``.

    ``relation`` is ``as recorded`` (same size), ``resized`` (same aspect ratio within
    ``aspect_tolerance``, relative, at another size: ``scale`` = stored / recorded longer side),
    ``cropped`` (another aspect ratio; ``scale`` is unknown, NaN: a crop may have been resized too) or
    ``unknown`` (no recorded size; NaN). Sizes are ``(width, height)``; the sides are compared sorted,
    so a portrait file of a landscape recording (rotated by an editor) is the same frame.

    Convention: a recorded size with a zero or negative side counts as absent (``unknown``).
    """
    stored = sorted(int(x) for x in stored_size)
    if stored[0] <= 0:
        raise ValueError(f"stored_size must be two positive pixel counts, got {tuple(stored_size)}")
    if recorded_size is None or min(recorded_size) <= 0:
        return "unknown", float("nan")
    recorded = sorted(float(x) for x in recorded_size)
    if stored == [int(round(x)) for x in recorded]:
        return "as recorded", 1.0
    if abs((stored[1] / stored[0]) / (recorded[1] / recorded[0]) - 1.0) <= aspect_tolerance:
        return "resized", stored[1] / recorded[1]
    return "cropped", float("nan")


def crop_scales(stored_size: Sequence[int], recorded_size: Sequence[int]) -> List[Tuple[float, str]]:
    """The scales (stored pixels per recorded pixel) a crop of ``recorded_size`` to ``stored_size`` may
    have been made at, each with its rule: ``1`` (cropped at the recorded resolution), the shorter side
    kept and the longer side kept (cropped after or before a resize that kept that side).

    Convention: a scale under which the stored photo would not fit inside the scaled recorded frame is
    impossible and left out; scales within 1% of each other are one (the first rule listed is kept).
    """
    stored = sorted(float(x) for x in stored_size)
    recorded = sorted(float(x) for x in recorded_size)
    rules = [(1.0, "at the recorded resolution"), (stored[0] / recorded[0], "keeping the shorter side"),
             (stored[1] / recorded[1], "keeping the longer side")]
    out: List[Tuple[float, str]] = []
    for scale, rule in rules:
        fits = all(s <= scale * r * 1.01 for s, r in zip(stored, recorded))  # 1%: resizers round
        if fits and all(abs(scale / kept - 1.0) > 0.01 for kept, _ in out):
            out.append((scale, rule))
    return out


def focal_readings(tags: ExifFocalTags) -> List[ExifFocal]:
    """Every focal length the tags allow for the photo as stored, the most likely first.

    As recorded or resized (:func:`frame_relation`): ``FocalLengthIn35mmFilm`` on the photo's frame, and
    the focal-plane focal scaled by the resize. Cropped: both tags on the recorded frame, at each scale
    :func:`crop_scales` allows, and the 35 mm tag as if it described the cropped frame (editors that
    rewrite it). Unknown: the 35 mm tag on the photo's frame, the focal-plane focal at the photo's
    resolution (what a file without a recorded size most likely is).

    Convention: no usable tag gives an empty list; readings within 1% of each other are kept once (the
    first), so more than one reading means the tags are ambiguous for this file.
    """
    width, height = tags.stored_size
    longer = float(max(width, height))
    relation, scale = frame_relation(tags.stored_size, tags.recorded_size)
    readings: List[ExifFocal] = []
    f35, plane = tags.focal_35mm, tags.focal_plane_px
    if relation in ("as recorded", "resized", "unknown"):
        note = f", photo resized from {tags.recorded_size[0]}x{tags.recorded_size[1]}" if relation == "resized" else ""
        if f35 is not None:
            readings.append(ExifFocal(focal_relative_from_35mm(f35, width, height), f"FocalLengthIn35mmFilm {f35:g} mm{note}", "35mm"))
        if plane is not None:
            if relation == "unknown":
                readings.append(ExifFocal(plane / longer, f"{tags.focal_plane_source} (no recorded size: taken as the "
                                          "photo's own resolution)", "plane"))
            else:
                scaled = f", scaled x{scale:.4g}{note}" if relation == "resized" else ""
                readings.append(ExifFocal(plane * scale / longer, f"{tags.focal_plane_source}{scaled}", "plane"))
    else:
        rec_w, rec_h = tags.recorded_size
        frame = f"the recorded {rec_w}x{rec_h} frame, cropped to {width}x{height}"
        for crop_scale, rule in crop_scales(tags.stored_size, tags.recorded_size):
            if f35 is not None:
                f35_px = focal_relative_from_35mm(f35, rec_w, rec_h) * max(rec_w, rec_h)
                readings.append(ExifFocal(f35_px * crop_scale / longer, f"FocalLengthIn35mmFilm {f35:g} mm on {frame} {rule}",
                                          f"35mm@{rule}"))
            if plane is not None:
                readings.append(ExifFocal(plane * crop_scale / longer, f"{tags.focal_plane_source} on {frame} {rule}",
                                          f"plane@{rule}"))
        if f35 is not None:
            readings.append(ExifFocal(focal_relative_from_35mm(f35, width, height),
                                      f"FocalLengthIn35mmFilm {f35:g} mm as the cropped {width}x{height} frame's own", "35mm-crop-as-frame"))
    distinct: List[ExifFocal] = []
    for reading in readings:
        if all(abs(reading.relative / kept.relative - 1.0) > 0.01 for kept in distinct):
            distinct.append(reading)
    return distinct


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


def read_exif_tags(path: Path) -> Optional[ExifFocalTags]:
    """The focal-related EXIF values of one photo and its stored size, or None when it has no usable focal.

    ``FocalLengthIn35mmFilm``; ``FocalLength`` (mm) with ``FocalPlaneXResolution`` (pixels per unit on
    the sensor, unit from ``FocalPlaneResolutionUnit``, inch by default); ``PixelX/YDimension``.

    Convention: unreadable files, missing, zero or non-finite tags give None (nothing is guessed); a
    recorded size is kept only when both dimensions are usable.
    """
    from PIL import Image

    try:
        with Image.open(path) as img:
            size = img.size
            exif = img.getexif().get_ifd(_EXIF_IFD)
    except Exception:  # noqa: BLE001 - any decoding problem is reported by the image checks
        return None
    tags = ExifFocalTags(stored_size=(int(size[0]), int(size[1])), focal_35mm=_positive(exif.get(_FOCAL_LENGTH_35MM)))
    focal_mm = _positive(exif.get(_FOCAL_LENGTH))
    x_resolution = _positive(exif.get(_FOCAL_PLANE_X_RESOLUTION))
    try:
        unit_mm = _UNIT_MM.get(int(exif.get(_FOCAL_PLANE_RESOLUTION_UNIT, 2) or 0))
    except (TypeError, ValueError):
        unit_mm = None
    if focal_mm is not None and x_resolution is not None and unit_mm is not None:
        tags.focal_plane_px = focal_mm * x_resolution / unit_mm
        tags.focal_plane_source = f"FocalLength {focal_mm:g} mm at {x_resolution / unit_mm:g} px/mm"
    recorded = (_positive(exif.get(_PIXEL_X_DIMENSION)), _positive(exif.get(_PIXEL_Y_DIMENSION)))
    if None not in recorded:
        tags.recorded_size = (int(round(recorded[0])), int(round(recorded[1])))
    if tags.focal_35mm is None and tags.focal_plane_px is None:
        return None
    return tags


def read_exif_readings(path: Path) -> List[ExifFocal]:
    """Every focal reading of one photo (:func:`focal_readings`); empty when it has no usable EXIF focal."""
    tags = read_exif_tags(Path(path))
    return focal_readings(tags) if tags is not None else []


def read_exif_focal(path: Path) -> Optional[ExifFocal]:
    """The most likely focal length of one photo from its EXIF (the first of :func:`read_exif_readings`),
    or None when it has none usable.

    Convention: as :func:`read_exif_tags`; an ambiguous file (a crop) still gives one reading here, the
    front end compares all of them (:func:`shared_exif_readings`).
    """
    readings = read_exif_readings(path)
    return readings[0] if readings else None


def shared_exif_readings(paths: Sequence[Path], tolerance: float = 0.01) -> Tuple[List[ExifFocal], str]:
    """The focal readings every photo shares, one value per reading, and a sentence saying what was found.

    The front end models one shared focal, so a reading is kept only when every photo has it (same
    ``kind``) and the photos agree within ``tolerance`` (relative); its median is returned. More than
    one reading: the tags are ambiguous for these files (a crop), and the matches decide.

    Convention: an empty list, a photo without EXIF focal or disagreeing photos (a zoom changed between
    shots) give ``([], reason)``.
    """
    paths = [Path(p) for p in paths]
    found = [read_exif_readings(p) for p in paths]
    missing = [p.name for p, f in zip(paths, found) if not f]
    if not paths or missing:
        shown = ", ".join(missing[:3]) + (" ..." if len(missing) > 3 else "")
        return [], f"no EXIF focal length in {shown or 'the photos'}"
    shared: List[ExifFocal] = []
    spread = None
    for first in found[0]:
        same_kind = [next((r for r in readings if r.kind == first.kind), None) for readings in found]
        if any(r is None for r in same_kind):
            continue
        ordered = sorted(same_kind, key=lambda r: r.relative)
        low, high, median = ordered[0].relative, ordered[-1].relative, ordered[len(ordered) // 2]
        if high - low > tolerance * median.relative:
            spread = spread or (low, high)
            continue
        if all(abs(median.relative / kept.relative - 1.0) > tolerance for kept in shared):
            shared.append(median)
    if not shared:
        low, high = spread or (float("nan"), float("nan"))
        return [], (f"EXIF focal lengths differ between photos ({low:.3f}-{high:.3f} x longer side); "
                    "one shared focal is estimated instead")
    if len(shared) == 1:
        return shared, f"EXIF focal {shared[0].relative:.3f} x longer side ({shared[0].source})"
    listed = "; ".join(f"{r.relative:.3f} ({r.source})" for r in shared)
    return shared, f"the EXIF focal is ambiguous for these files, {len(shared)} readings x longer side: {listed}"


def shared_exif_focal(paths: Sequence[Path], tolerance: float = 0.01) -> Tuple[Optional[ExifFocal], str]:
    """The first shared reading of :func:`shared_exif_readings` (None where there is none) and its sentence."""
    readings, message = shared_exif_readings(paths, tolerance)
    return (readings[0] if readings else None), message
