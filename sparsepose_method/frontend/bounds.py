"""Near/far sampling bounds per camera from the fused point cloud (paper eqs. 9-10)."""

from __future__ import annotations

from typing import Optional

import numpy as np


def near_far_from_points(
    points: np.ndarray,
    cam_to_world: np.ndarray,
    intrinsics: Optional[np.ndarray] = None,
    image_sizes: Optional[np.ndarray] = None,
    margin: float = 0.05,
    min_near_fraction: float = 0.5,
) -> np.ndarray:
    r"""Per-camera near/far z-depths that enclose the cloud, widened by a margin.

    For camera :math:`i`, with :math:`z` the depths of the cloud points in front of it (and inside
    its image when ``intrinsics`` and ``image_sizes`` are given):

    .. math::
        t_n = z_{min} - \xi (z_{max} - z_{min}), \qquad t_f = z_{max} + \xi (z_{max} - z_{min})

    Args:
        points: ``(M, 3)`` cloud in world coordinates.
        cam_to_world: ``(N, 4, 4)`` camera-to-world, OpenCV axes (z forward).
        intrinsics: ``(N, 3, 3)`` pinhole matrices; with ``image_sizes`` restricts to visible points.
        image_sizes: ``(N, 2)`` ``(width, height)``.
        margin: :math:`\xi`, fraction of the depth range added on both sides (paper: 0.05).
        min_near_fraction: ``t_n`` is at least this fraction of :math:`z_{min}`, so it stays positive
            (and the nearest point stays inside) when the margin would reach behind the camera.

    Returns:
        ``(N, 2)`` float64 ``[near, far]`` z-depths, ``0 < near < far``.

    Convention:
        A camera that sees no point of the cloud gets the bounds of all the other cameras together
        (min near, max far). A constant depth (:math:`z_{max} = z_{min}`) is widened by ``margin``
        times that depth, and ``far`` is at least ``near * (1 + 1e-6)``, so ``near < far`` always
        holds. Non-finite points are ignored.

    Raises:
        ValueError: wrong shapes, negative margin, or no camera sees any finite point.
    """
    points = np.asarray(points, dtype=np.float64)
    cam_to_world = np.asarray(cam_to_world, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (M, 3), got {points.shape}")
    if cam_to_world.ndim != 3 or cam_to_world.shape[1:] != (4, 4):
        raise ValueError(f"cam_to_world must be (N, 4, 4), got {cam_to_world.shape}")
    if not np.isfinite(margin) or margin < 0:
        raise ValueError(f"margin must be a finite number >= 0, got {margin}")
    points = points[np.isfinite(points).all(axis=1)]
    num_cams = cam_to_world.shape[0]
    bounds = np.full((num_cams, 2), np.nan)
    world_to_cam = np.linalg.inv(cam_to_world)
    for i in range(num_cams):
        cam_points = points @ world_to_cam[i, :3, :3].T + world_to_cam[i, :3, 3]
        z = cam_points[:, 2]
        visible = z > 0
        if intrinsics is not None and image_sizes is not None:
            with np.errstate(divide="ignore", invalid="ignore"):
                pix = cam_points @ np.asarray(intrinsics[i], dtype=np.float64).T
                uv = pix[:, :2] / pix[:, 2:3]
            width, height = image_sizes[i]
            visible &= (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height)
        if visible.any():
            bounds[i] = z[visible].min(), z[visible].max()
    seen = np.isfinite(bounds[:, 0])
    if not seen.any():
        raise ValueError(
            "no camera sees any point of the cloud: the cloud is empty, non-finite or behind every camera"
        )
    bounds[~seen] = bounds[seen, 0].min(), bounds[seen, 1].max()
    z_min, z_max = bounds[:, 0], bounds[:, 1]
    spread = z_max - z_min
    spread = np.where(spread > 0, spread, z_max)
    near = z_min - margin * spread
    far = z_max + margin * spread
    near = np.maximum(near, min_near_fraction * z_min)
    far = np.maximum(far, near * (1.0 + 1e-6))
    return np.stack([near, far], axis=1)
