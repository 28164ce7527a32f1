"""Scene normalization: one similarity transform that puts any capture at a standard size."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np


@dataclass(frozen=True)
class SceneNormalization:
    """World-to-normalized similarity: ``x_n = scale * (rotation @ x + translation)``.

    Attributes:
        rotation: ``(3, 3)`` orthonormal, applied first (``auto-orient``: mean camera up -> +z).
        translation: ``(3,)`` applied after the rotation.
        scale: positive factor applied last; depths in world units times ``scale`` are normalized depths.
    """

    rotation: np.ndarray
    translation: np.ndarray
    scale: float

    @property
    def transform(self) -> np.ndarray:
        """``(3, 4)`` ``[R | t]`` without the scale (nerfstudio's ``dataparser_transform``)."""
        return np.concatenate([self.rotation, self.translation[:, None]], axis=1)

    def apply_to_points(self, points: np.ndarray) -> np.ndarray:
        """``(M, 3)`` world points to normalized points."""
        return self.scale * (np.asarray(points, dtype=np.float64) @ self.rotation.T + self.translation)

    def apply_to_poses(self, cam_to_world: np.ndarray) -> np.ndarray:
        """``(N, 4, 4)`` camera-to-world (any axis convention) to normalized camera-to-world."""
        out = np.array(cam_to_world, dtype=np.float64, copy=True)
        out[:, :3, :3] = self.rotation @ out[:, :3, :3]
        out[:, :3, 3] = self.apply_to_points(out[:, :3, 3])
        return out


def _rotation_taking(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation taking unit vector ``a`` to unit vector ``b`` (Rodrigues)."""
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    if np.linalg.norm(v) < 1e-12:
        if c > 0:
            return np.eye(3)
        # 180 degrees about any axis orthogonal to a.
        axis = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx * (1.0 / (1.0 + c))


def region_of_interest(
    cam_to_world: np.ndarray,
    points: Optional[np.ndarray] = None,
    depth_bounds: Optional[np.ndarray] = None,
) -> np.ndarray:
    """Points that describe where the scene is, from the best source available.

    Args:
        cam_to_world: ``(N, 4, 4)`` OpenCV camera-to-world (z forward).
        points: ``(M, 3)`` scene points (e.g. the prior's fused cloud), preferred when given.
        depth_bounds: ``(N, 2)`` near/far z-depths per camera (LLFF), used when there is no cloud.

    Returns:
        ``(K, 3)`` finite points: the cloud; else the points on each optical axis at the near and
        far bounds; else the camera centres and the point closest to all optical axes.
    """
    if points is not None:
        finite = np.asarray(points, dtype=np.float64)
        finite = finite[np.isfinite(finite).all(axis=1)]
        if len(finite) > 0:
            return finite
    centers = cam_to_world[:, :3, 3]
    axes = cam_to_world[:, :3, 2]
    if depth_bounds is not None and np.isfinite(depth_bounds).all():
        return np.concatenate([centers + axes * depth_bounds[:, :1], centers + axes * depth_bounds[:, 1:2]])
    # Least-squares point nearest to all optical axes (the "focus" of the rig).
    projector = np.eye(3)[None] - axes[:, :, None] * axes[:, None, :]
    lhs, rhs = projector.sum(0), np.einsum("nij,nj->i", projector, centers)
    if np.linalg.cond(lhs) < 1e8:
        focus = np.linalg.solve(lhs, rhs)
    else:  # parallel axes (a single camera, or a pure translation along one axis)
        focus = centers.mean(0) + axes.mean(0)
    return np.concatenate([centers, focus[None]])


def normalize_scene(
    cam_to_world: np.ndarray,
    points: Optional[np.ndarray] = None,
    depth_bounds: Optional[np.ndarray] = None,
    orient: bool = True,
    robust_quantile: float = 0.01,
) -> SceneNormalization:
    r"""Similarity that maps the scene's region of interest into the cube :math:`[-1, 1]^3`.

    The rotation takes the mean camera up vector (:math:`-y` in OpenCV) to :math:`+z`; the box of the
    region of interest (:func:`region_of_interest`, trimmed to the ``robust_quantile`` ..
    ``1 - robust_quantile`` quantiles when it has at least 50 points) is then centred at the origin
    and its largest half-extent scaled to 1. Multiplying the input's scale by any positive factor
    gives the same normalized scene.

    Args:
        cam_to_world: ``(N, 4, 4)`` OpenCV camera-to-world, ``N >= 1``.
        points: optional ``(M, 3)`` scene points.
        depth_bounds: optional ``(N, 2)`` near/far per camera.
        orient: rotate so that "up" is ``+z`` (nerfstudio viewer convention).
        robust_quantile: fraction trimmed on each side of each axis.

    Returns:
        :class:`SceneNormalization`.

    Convention:
        A region with zero extent (one camera and nothing else, coincident points) keeps scale 1
        about its centre rather than dividing by zero.

    Raises:
        ValueError: ``cam_to_world`` not ``(N, 4, 4)`` with ``N >= 1``, or non-finite poses.
    """
    cam_to_world = np.asarray(cam_to_world, dtype=np.float64)
    if cam_to_world.ndim != 3 or cam_to_world.shape[1:] != (4, 4) or cam_to_world.shape[0] < 1:
        raise ValueError(f"cam_to_world must be (N, 4, 4) with N >= 1, got {cam_to_world.shape}")
    if not np.isfinite(cam_to_world).all():
        raise ValueError("cam_to_world contains NaN or inf")
    rotation = np.eye(3)
    if orient:
        up = -cam_to_world[:, :3, 1].mean(0)
        norm = np.linalg.norm(up)
        if norm > 1e-8:
            rotation = _rotation_taking(up / norm, np.array([0.0, 0.0, 1.0]))
    roi = region_of_interest(cam_to_world, points, depth_bounds) @ rotation.T
    if len(roi) >= 50:
        low, high = np.quantile(roi, [robust_quantile, 1.0 - robust_quantile], axis=0)
    else:
        low, high = roi.min(0), roi.max(0)
    center = 0.5 * (low + high)
    half_extent = float(np.max(0.5 * (high - low)))
    scale = 1.0 / half_extent if half_extent > 1e-12 * max(1.0, float(np.abs(center).max())) else 1.0
    return SceneNormalization(rotation=rotation, translation=-center, scale=scale)
