"""Point clouds as PLY: the trained model's (rendered depth, back-projected) and the prior's fused cloud.

``ns-export pointcloud`` does not run on sparsepose (it needs the pixel sampler of nerfstudio's own
data managers), so the model's cloud is made here: every chosen view is rendered at its own pose,
each pixel's expected ray distance is turned into a 3D point, and the union is cleaned with open3d.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Iterator, Optional, Sequence, Tuple

import numpy as np

from sparsepose_method.export.files import new_file

if TYPE_CHECKING:
    from nerfstudio.cameras.cameras import Cameras
    from nerfstudio.models.base_model import Model


def backproject(
    origins: np.ndarray, directions: np.ndarray, distance: np.ndarray, accumulation: np.ndarray, min_accumulation: float
) -> Tuple[np.ndarray, np.ndarray]:
    r"""Points :math:`o + t\,d` of rays whose accumulated opacity reaches ``min_accumulation``.

    Args:
        origins: ``(R, 3)`` ray origins.
        directions: ``(R, 3)`` unit ray directions.
        distance: ``(R,)`` expected distance along each ray (nerfstudio's ``expected_depth``).
        accumulation: ``(R,)`` accumulated opacity in [0, 1].
        min_accumulation: rays below this see mostly empty space; they are left out.

    Returns:
        ``(K, 3)`` points and the ``(K,)`` boolean mask of kept rays.

    Convention:
        Non-finite or negative distances are left out; with no ray kept, ``K = 0``.

    Raises:
        ValueError: inputs of different ray counts or not of the shapes above.
    """
    origins = np.asarray(origins, dtype=np.float64)
    directions = np.asarray(directions, dtype=np.float64)
    distance = np.asarray(distance, dtype=np.float64).reshape(-1)
    accumulation = np.asarray(accumulation, dtype=np.float64).reshape(-1)
    count = len(distance)
    if origins.shape != (count, 3) or directions.shape != (count, 3) or accumulation.shape != (count,):
        raise ValueError(
            f"expected origins (R, 3), directions (R, 3), distance (R,), accumulation (R,) with R={count}, got "
            f"{origins.shape}, {directions.shape}, {distance.shape}, {accumulation.shape}"
        )
    keep = np.isfinite(distance) & (distance >= 0) & (accumulation >= min_accumulation)
    return origins[keep] + directions[keep] * distance[keep, None], keep


def render_views(model: "Model", cameras: "Cameras", downscale_factor: float = 1.0) -> Iterator[Tuple]:
    """Yield ``(ray_bundle, outputs)`` per camera, rendered as ``ns-render`` renders (``get_outputs_for_camera``).

    Each camera is rendered at ``1 / downscale_factor`` of its resolution; ``outputs`` hold ``(H, W, C)``
    tensors (rgb, accumulation, depth, expected_depth, ...), the bundle the rays they came from.
    """
    import copy

    import torch

    cameras = copy.deepcopy(cameras).to(model.device)  # a copy: rescaling works in place
    if downscale_factor != 1.0:
        cameras.rescale_output_resolution(1.0 / downscale_factor)
    model.eval()
    for index in range(len(cameras)):
        camera = cameras[index : index + 1]
        with torch.no_grad():
            outputs = model.get_outputs_for_camera(camera)
            rays = camera.generate_rays(camera_indices=0, keep_shape=True)
        yield rays, outputs


def render_point_cloud(
    model: "Model", cameras: "Cameras", downscale_factor: float = 1.0, min_accumulation: float = 0.5
) -> Tuple[np.ndarray, np.ndarray]:
    """``(K, 3)`` points (the model's frame) and ``(K, 3)`` uint8 colours from rendering every camera.

    Cameras are rendered by :func:`render_views`; pixels are kept by :func:`backproject`.
    """
    points, colors = [], []
    for rays, outputs in render_views(model, cameras, downscale_factor):
        kept, mask = backproject(
            rays.origins.reshape(-1, 3).cpu().numpy(),
            rays.directions.reshape(-1, 3).cpu().numpy(),
            outputs["expected_depth"].reshape(-1).cpu().numpy(),
            outputs["accumulation"].reshape(-1).cpu().numpy(),
            min_accumulation,
        )
        rgb = outputs["rgb"].reshape(-1, 3).clamp(0.0, 1.0).cpu().numpy()[mask]
        points.append(kept)
        colors.append(np.round(rgb * 255.0).astype(np.uint8))
    return np.concatenate(points), np.concatenate(colors)


def depth_range(
    model: "Model",
    camera_sets: Sequence["Cameras"],
    downscale_factor: float = 4.0,
    quantiles: Tuple[float, float] = (0.02, 0.98),
    min_accumulation: float = 0.5,
) -> Tuple[float, float, int]:
    """Quantiles of the rendered ``depth`` (what ``ns-render`` colours) of all cameras in ``camera_sets``,
    over the pixels with enough opacity.

    Returns ``(low, high, pixels)``: the two quantiles and how many pixels they were taken over.

    Convention:
        With no pixel reaching ``min_accumulation`` all finite pixels are used (``pixels`` says how many).
    """
    depths, opacities = [], []
    for cameras in camera_sets:
        for _, outputs in render_views(model, cameras, downscale_factor):
            depths.append(outputs["depth"].reshape(-1).cpu().numpy())
            opacities.append(outputs["accumulation"].reshape(-1).cpu().numpy())
    depth, opacity = np.concatenate(depths), np.concatenate(opacities)
    finite = np.isfinite(depth)
    chosen = finite & (opacity >= min_accumulation)
    if not chosen.any():
        chosen = finite
    low, high = np.quantile(depth[chosen], quantiles)
    return float(low), float(high), int(chosen.sum())


def clean_point_cloud(
    points: np.ndarray,
    colors: Optional[np.ndarray],
    voxel_size: float = 0.005,
    outlier_neighbors: int = 20,
    outlier_std_ratio: float = 2.0,
):
    """An open3d cloud of ``points`` ``(M, 3)`` (``colors`` ``(M, 3)`` uint8), thinned and cleaned.

    ``voxel_size > 0`` merges the points of each voxel (several views see the same surface); then
    open3d's statistical outlier removal drops points whose mean distance to ``outlier_neighbors``
    neighbours is more than ``outlier_std_ratio`` standard deviations above the average.

    Convention:
        ``voxel_size <= 0`` skips thinning, ``outlier_neighbors <= 0`` skips outlier removal; fewer
        points than ``outlier_neighbors + 1`` are kept as they are.
    """
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64).reshape(-1, 3)))
    if colors is not None:
        cloud.colors = o3d.utility.Vector3dVector(np.asarray(colors, dtype=np.float64).reshape(-1, 3) / 255.0)
    if voxel_size > 0 and len(cloud.points) > 0:
        cloud = cloud.voxel_down_sample(voxel_size)
    if outlier_neighbors > 0 and len(cloud.points) > outlier_neighbors:
        cloud, _ = cloud.remove_statistical_outlier(nb_neighbors=outlier_neighbors, std_ratio=outlier_std_ratio)
    return cloud


def write_ply(path: Path, points: np.ndarray, colors: Optional[np.ndarray] = None) -> Path:
    """Write a binary PLY (float xyz, uint8 rgb) readable by open3d; ``path`` must not exist yet."""
    import open3d as o3d

    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    tensor_cloud = o3d.t.geometry.PointCloud(o3d.core.Tensor(points.astype(np.float32)))
    if colors is not None:
        tensor_cloud.point.colors = o3d.core.Tensor(np.asarray(colors, dtype=np.uint8).reshape(-1, 3))
    with new_file(path) as temporary:
        if not o3d.t.io.write_point_cloud(str(temporary), tensor_cloud):
            raise OSError(f"open3d could not write {path}")
    return Path(path)
