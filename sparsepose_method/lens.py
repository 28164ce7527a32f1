"""Lens distortion as nerfstudio, COLMAP and OpenCV describe it, and the pixel maps between a photo and
its pinhole (undistorted) view.

One description is used everywhere in the project (:class:`~sparsepose_method.cameras.PosedViews`, the
prior's manifest, the dataparser's nerfstudio ``Cameras``): a lens model name from :data:`LENS_MODELS`
and six coefficients in nerfstudio's order ``(k1, k2, k3, k4, p1, p2)``, in normalized image
coordinates, so they do not change when an image is resized.

- ``pinhole``: no distortion (all six are zero).
- ``opencv``: OpenCV's / COLMAP's radial-tangential model, radial ``1 + k1 r^2 + k2 r^4 + k3 r^6`` and
  tangential ``p1, p2`` (``k4`` is 0: OpenCV's plain model has no ``r^8`` term). nerfstudio's
  ``CameraType.PERSPECTIVE`` with ``distortion_params``.
- ``fisheye``: OpenCV's fisheye (COLMAP ``OPENCV_FISHEYE``), equidistant with
  ``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)``, ``p1 = p2 = 0``.
  nerfstudio's ``CameraType.FISHEYE`` with ``distortion_params``.

Pixel convention: intrinsics follow COLMAP and nerfstudio (the centre of pixel column ``i`` is at
``x = i + 0.5``); OpenCV's functions put it at ``x = i``, so :func:`opencv_intrinsics` shifts the
principal point by half a pixel and every function here takes and returns the project's convention.
"""

from __future__ import annotations

from typing import Tuple

import numpy as np

LENS_MODELS = ("pinhole", "opencv", "fisheye")
"""Lens model names, see the module docstring."""

NUM_COEFFICIENTS = 6
"""``(k1, k2, k3, k4, p1, p2)``, nerfstudio's ``distortion_params`` order."""

# Newton / fixed-point iterations for OpenCV's point undistortion: its default of 5 leaves errors of
# tenths of a pixel at the corners of a phone lens (k1 ~ 0.06, measured on the fox capture's camera).
_UNDISTORT_CRITERIA = (3, 100, 1e-12)  # cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS


def check_lens(model: str, coefficients: np.ndarray) -> np.ndarray:
    """``coefficients`` as a float64 ``(6,)`` array after checking they fit ``model``.

    Convention: ``pinhole`` with non-zero coefficients, ``opencv`` with ``k4 != 0`` and ``fisheye`` with
    tangential terms are errors (no library this project talks to has such a model).

    Raises:
        ValueError: an unknown model, a wrong shape, non-finite values or coefficients the model lacks.
    """
    coefficients = np.asarray(coefficients, dtype=np.float64).reshape(-1)
    if model not in LENS_MODELS:
        raise ValueError(f"unknown lens model {model!r}; expected one of {', '.join(LENS_MODELS)}")
    if coefficients.shape != (NUM_COEFFICIENTS,) or not np.isfinite(coefficients).all():
        raise ValueError(f"distortion coefficients must be 6 finite numbers (k1, k2, k3, k4, p1, p2), got {coefficients}")
    unused = {"pinhole": [0, 1, 2, 3, 4, 5], "opencv": [3], "fisheye": [4, 5]}[model]
    if np.any(coefficients[unused] != 0):
        names = ", ".join(("k1", "k2", "k3", "k4", "p1", "p2")[i] for i in unused if coefficients[i] != 0)
        raise ValueError(f"the {model} lens model has no {names} term")
    return coefficients


def is_distorted(model: str, coefficients: np.ndarray) -> bool:
    """Whether pixels of this lens differ from a pinhole's (a fisheye always does, even with k = 0)."""
    return model == "fisheye" or bool(np.any(np.asarray(coefficients) != 0))


def opencv_intrinsics(intrinsics: np.ndarray) -> np.ndarray:
    """``(3, 3)`` pinhole matrix in OpenCV's pixel convention (principal point half a pixel lower)."""
    k = np.array(intrinsics, dtype=np.float64)
    k[0, 2] -= 0.5
    k[1, 2] -= 0.5
    return k


def opencv_coefficients(model: str, coefficients: np.ndarray) -> np.ndarray:
    """The coefficient vector OpenCV's functions take: ``(k1, k2, p1, p2, k3)`` or fisheye ``(k1..k4)``."""
    k1, k2, k3, k4, p1, p2 = check_lens(model, coefficients)
    if model == "fisheye":
        return np.array([k1, k2, k3, k4])
    return np.array([k1, k2, p1, p2, k3])


def undistort_pixels(pixels: np.ndarray, intrinsics: np.ndarray, model: str, coefficients: np.ndarray) -> np.ndarray:
    """Where the rays through photo pixels meet the pinhole image of the same ``intrinsics``.

    Args:
        pixels: ``(M, 2)`` pixel positions ``(x, y)`` in the distorted photo.
        intrinsics: ``(3, 3)`` pinhole matrix of the camera.
        model, coefficients: the lens (see the module docstring).

    Returns:
        ``(M, 2)`` positions in the pinhole image (same intrinsics). Convention: a fisheye pixel whose ray
        points 90 degrees or more away from the optical axis has no pinhole position (NaN).
    """
    import cv2

    pixels = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    if not is_distorted(model, coefficients):
        return pixels.copy()
    k_cv = opencv_intrinsics(intrinsics)
    dist = opencv_coefficients(model, coefficients)
    src = (pixels - 0.5).reshape(-1, 1, 2)
    if model == "fisheye":
        # Normalized first, then projected here, so that rays beyond 90 degrees can be marked.
        normalized = cv2.fisheye.undistortPoints(src, k_cv, dist, criteria=_UNDISTORT_CRITERIA).reshape(-1, 2)
        theta_d = np.linalg.norm((pixels - intrinsics[:2, 2]) / np.diag(intrinsics)[:2], axis=1)
        out = normalized * np.diag(intrinsics)[:2] + intrinsics[:2, 2]
        beyond = _fisheye_theta(theta_d, dist) >= np.pi / 2
        out[beyond] = np.nan
        return out
    normalized = cv2.undistortPointsIter(src, k_cv, dist, None, None, _UNDISTORT_CRITERIA).reshape(-1, 2)
    return normalized * np.diag(intrinsics)[:2] + intrinsics[:2, 2]


def _fisheye_theta(theta_d: np.ndarray, dist: np.ndarray, iterations: int = 30) -> np.ndarray:
    """The incidence angle ``theta`` of OpenCV's fisheye model for distorted radii ``theta_d`` (Newton)."""
    theta = np.array(theta_d, dtype=np.float64)
    k1, k2, k3, k4 = dist
    for _ in range(iterations):
        t2 = theta * theta
        f = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - theta_d
        df = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
        theta = theta - f / np.where(np.abs(df) > 1e-12, df, 1e-12)
    return theta


def distort_pixels(pixels: np.ndarray, intrinsics: np.ndarray, model: str, coefficients: np.ndarray) -> np.ndarray:
    """The inverse of :func:`undistort_pixels`: ``(M, 2)`` pinhole-image positions to photo pixels."""
    pixels = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    if not is_distorted(model, coefficients):
        return pixels.copy()
    rays = np.concatenate([(pixels - intrinsics[:2, 2]) / np.diag(intrinsics)[:2], np.ones((len(pixels), 1))], axis=1)
    return project_points(rays, intrinsics, model, coefficients)


def project_points(points_camera: np.ndarray, intrinsics: np.ndarray, model: str, coefficients: np.ndarray) -> np.ndarray:
    """``(M, 3)`` points in the camera frame (OpenCV axes, z forward) to ``(M, 2)`` photo pixels, by OpenCV."""
    import cv2

    points = np.asarray(points_camera, dtype=np.float64).reshape(-1, 1, 3)
    k_cv = opencv_intrinsics(intrinsics)
    dist = opencv_coefficients(model, coefficients)
    zero = np.zeros(3)
    if model == "fisheye":
        projected, _ = cv2.fisheye.projectPoints(points, zero, zero, k_cv, dist)
    else:
        projected, _ = cv2.projectPoints(points, zero, zero, k_cv, dist)
    return projected.reshape(-1, 2) + 0.5


def pixel_centres(size: Tuple[int, int]) -> np.ndarray:
    """``(H, W, 2)`` positions ``(x, y)`` of the pixel centres of a ``(width, height)`` image."""
    width, height = size
    xs, ys = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    return np.stack([xs, ys], axis=-1)


def resample_at(image: np.ndarray, positions: np.ndarray, nearest: bool = False) -> np.ndarray:
    """``image`` (``(H0, W0)`` or ``(H0, W0, C)``) sampled at ``(H, W, 2)`` positions (project convention),
    bilinearly or at the nearest pixel; positions outside it or NaN give 0."""
    import cv2

    maps = np.nan_to_num(positions - 0.5, nan=-1e6).astype(np.float32)
    interpolation = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    return cv2.remap(image, maps[..., 0], maps[..., 1], interpolation, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def pinhole_view(image: np.ndarray, intrinsics: np.ndarray, model: str, coefficients: np.ndarray) -> np.ndarray:
    """The photo ``image`` (``(H, W)`` or ``(H, W, C)``) resampled as a pinhole camera with the same
    ``intrinsics`` and size; pinhole pixels whose ray falls outside the photo are 0."""
    height, width = image.shape[:2]
    grid = pixel_centres((width, height)).reshape(-1, 2)
    sources = distort_pixels(grid, intrinsics, model, coefficients).reshape(height, width, 2)
    return resample_at(image, sources)


def photo_pixels_in_pinhole_view(size: Tuple[int, int], intrinsics: np.ndarray, model: str, coefficients: np.ndarray) -> np.ndarray:
    """``(H, W, 2)``: where the ray through each pixel centre of a ``(width, height)`` photo meets its
    pinhole view (same intrinsics and size). With :func:`resample_at`, a map of the pinhole view (z-depth,
    confidence) becomes a map on the photo's pixels; NaN where the ray has no pinhole position (a fisheye
    ray beyond 90 degrees), so those pixels get 0."""
    width, height = size
    grid = pixel_centres((width, height)).reshape(-1, 2)
    return undistort_pixels(grid, intrinsics, model, coefficients).reshape(height, width, 2)
