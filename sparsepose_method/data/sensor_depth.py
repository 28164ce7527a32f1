"""Sensor depth (nerfstudio's ``depth_file_path``: Record3D, Polycam, ... through ``ns-process-data``) as
the depth prior of a posed dataset, in place of the plane sweep's.

The files hold z-depth along the camera axis in the dataset's depth unit (16-bit PNGs in millimetres
with nerfstudio's ``depth_unit_scale_factor`` of 1e-3, or ``.npy``), 0 where the sensor has no value,
often at a lower resolution than the photos. They become a :class:`ScenePrior` in the dataset's own
frame (identity normalization), so that the dataparser scales, resizes and splits them exactly as the
plane sweep's prior.
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional, Sequence, Tuple

import numpy as np

from sparsepose_method.cameras import PosedViews
from sparsepose_method.errors import SparsePoseInputError
from sparsepose_method.frontend.scene_prior import ScenePrior


def read_depth_file(path: Path, unit_scale: float, size: Tuple[int, int]) -> np.ndarray:
    """A sensor depth file as ``(H, W)`` float32 z-depth in dataset units, resized to ``size``
    ``(width, height)`` by nearest neighbour (as nerfstudio's ``get_depth_image_from_path``).

    Convention: values that are 0, negative or not finite (no reading) become NaN.

    Raises:
        SparsePoseInputError: the file cannot be read, or has more than one channel.
    """
    import cv2

    path = Path(path)
    if path.suffix.lower() == ".npy":
        raw = np.load(path)
    else:
        raw = cv2.imread(str(path), cv2.IMREAD_ANYDEPTH)
    if raw is None or np.asarray(raw).ndim != 2:
        raise SparsePoseInputError(
            f"The depth map {path} cannot be read as a one-channel depth image.",
            "Give depth_file_path a 16-bit PNG (values in the unit --depth-unit-scale-factor converts) or a "
            ".npy array of shape (H, W), as ns-process-data writes them.",
        )
    depth = np.asarray(raw, dtype=np.float32) * np.float32(unit_scale)
    width, height = size
    if depth.shape != (height, width):
        depth = cv2.resize(depth, (width, height), interpolation=cv2.INTER_NEAREST)
    return np.where(np.isfinite(depth) & (depth > 0), depth, np.nan).astype(np.float32)


def back_project(depth: np.ndarray, intrinsics: np.ndarray, cam_to_world: np.ndarray, lens_model: str = "pinhole",
                 distortion: Optional[np.ndarray] = None, stride: int = 4) -> np.ndarray:
    """World points ``(M, 3)`` of every ``stride``-th pixel of a ``(H, W)`` z-depth map with a value.

    ``intrinsics`` ``(3, 3)``, ``cam_to_world`` ``(4, 4)`` OpenCV; the depth is on the photo's own
    pixels, so a distorted lens is undone first (:func:`sparsepose_method.lens.undistort_pixels`).
    Convention: a map without values gives ``(0, 3)``.
    """
    from sparsepose_method.lens import pixel_centres, undistort_pixels

    height, width = depth.shape
    pixels = pixel_centres((width, height))[::stride, ::stride].reshape(-1, 2)
    z = depth[::stride, ::stride].reshape(-1)
    keep = np.isfinite(z)
    pinhole = undistort_pixels(pixels[keep], intrinsics, lens_model, np.zeros(6) if distortion is None else distortion)
    rays = np.concatenate([pinhole, np.ones((len(pinhole), 1))], axis=1) @ np.linalg.inv(intrinsics).T
    points = rays * z[keep][:, None] @ cam_to_world[:3, :3].T + cam_to_world[:3, 3]
    return points[np.isfinite(points).all(axis=1)]


def sensor_depth_prior(views: PosedViews, indices: Sequence[int], unit_scale: float, confidence: float) -> ScenePrior:
    """The prior of the views at ``indices`` from their sensor depth files: depth in dataset units,
    confidence ``confidence`` where the sensor has a value and 0 elsewhere, and the cloud of the
    back-projected depths (the dataparser's near/far and normalization read it).

    Raises:
        SparsePoseInputError: a view has no depth file, no view has a single depth value, or the
            confidence is outside (0, 1].
    """
    if not 0.0 < confidence <= 1.0:
        raise SparsePoseInputError(f"--sensor-depth-confidence must be in (0, 1], got {confidence}.",
                                   "Use e.g. 0.9 (the plane sweep's confident pixels are 0.3 to 1).")
    indices = list(indices)
    paths = views.depth_paths or [None] * len(views)
    missing = [views.names[i] for i in indices if paths[i] is None]
    if missing:
        raise SparsePoseInputError(
            f"The training view(s) {', '.join(missing[:6])} have no depth_file_path, though other frames do.",
            "Give every frame its depth file, or pass --pipeline.datamanager.dataparser.sensor-depth ignore to "
            "use the plane sweep's depth for all views.",
        )
    depths: List[np.ndarray] = []
    clouds: List[np.ndarray] = []
    for i in indices:
        depth = read_depth_file(paths[i], unit_scale, tuple(int(v) for v in views.image_sizes[i]))
        depths.append(depth)
        clouds.append(back_project(depth, views.intrinsics[i], views.cam_to_world[i], views.lens_models[i], views.distortion[i]))
    points = np.concatenate(clouds)
    if len(points) == 0:
        raise SparsePoseInputError(
            f"The depth files of {', '.join(views.names[i] for i in indices[:6])} hold no depth (every value is 0).",
            "Check depth_file_path and --depth-unit-scale-factor, or pass --pipeline.datamanager.dataparser."
            "sensor-depth ignore.",
        )
    return ScenePrior(
        names=[views.names[i] for i in indices],
        images_dir=Path(views.image_paths[indices[0]]).parent,
        intrinsics=views.intrinsics[indices],
        cam_to_world=views.cam_to_world[indices],
        depths=depths,
        confidences=[np.where(np.isfinite(d), np.float32(confidence), np.float32(0.0)) for d in depths],
        points=points.astype(np.float32),
        backend="sensor",
        settings={"depth_unit_scale_factor": unit_scale, "confidence": confidence},
        quality={"pose_method": "dataset"},
        lens_models=[views.lens_models[i] for i in indices],
        distortion=views.distortion[indices],
    )
