"""From cameras to a :class:`ScenePrior`, shared by every backend: plane-sweep depth ranges, the normalized frame, and :func:`assemble_prior` (dense depth,
fused cloud, normalization, near/far)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np

from sparsepose_method.errors import SparsePoseInputError
from sparsepose_method.frontend.bounds import near_far_from_points
from sparsepose_method.frontend.dense import estimate_dense_depths, fuse_point_cloud
from sparsepose_method.frontend.images import to_gray
from sparsepose_method.frontend.scene_prior import ScenePrior
from sparsepose_method.frontend.settings import FrontendSettings, Progress, say
from sparsepose_method.frontend.sfm import project_batch


def sweep_ranges(points: np.ndarray, intrinsics: np.ndarray, cam_to_world: np.ndarray, sizes: np.ndarray, margin: float) -> np.ndarray:
    """``(N, 2)`` plane-sweep depth ranges from sparse points: robust [3, 97] percentiles of the
    visible points' depths, widened by ``margin`` of their span (falls back to all views' range)."""
    w2c = np.linalg.inv(cam_to_world)
    out = np.full((len(cam_to_world), 2), np.nan)
    for v in range(len(cam_to_world)):
        uv, z = project_batch(points, w2c[v][None], intrinsics[v][None])
        uv, z = uv[:, 0], z[:, 0]
        inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & (uv[:, 0] < sizes[v, 0]) & (uv[:, 1] < sizes[v, 1])
        if inside.sum() >= 5:
            lo, hi = np.percentile(z[inside], [3, 97])
            span = max(hi - lo, 0.05 * hi)
            out[v] = max(lo - margin * span, 0.2 * lo), hi + margin * span
    seen = np.isfinite(out[:, 0])
    if not seen.any():
        centre = optical_axes_meeting_point(cam_to_world)
        if centre is None:
            raise SparsePoseInputError(
                "No sparse 3D point is visible in any view and the cameras do not look at a common point, so no "
                "depth range can be estimated.",
                "The photos must overlap: take them closer together so that the same surfaces are seen twice.",
            )
        # Object-centric fallback (e.g. wide-baseline turntable views without matches): sweep from a
        # fifth to twice the distance of the point the optical axes meet at.
        dist = np.einsum("nc,nc->n", centre[None] - cam_to_world[:, :3, 3], cam_to_world[:, :3, 2])
        return np.stack([0.2 * dist, 2.0 * dist], axis=1)
    out[~seen] = out[seen, 0].min(), out[seen, 1].max()
    return out


def optical_axes_meeting_point(cam_to_world: np.ndarray) -> Optional[np.ndarray]:
    """Least-squares point closest to all optical axes, or None when it is not in front of every
    camera or the axes are (near) parallel."""
    lhs, rhs = np.zeros((3, 3)), np.zeros(3)
    for c2w in cam_to_world:
        d = c2w[:3, 2] / np.linalg.norm(c2w[:3, 2])
        proj = np.eye(3) - np.outer(d, d)
        lhs += proj
        rhs += proj @ c2w[:3, 3]
    if np.linalg.cond(lhs) > 1e6:
        return None
    point = np.linalg.solve(lhs, rhs)
    ahead = np.einsum("nc,nc->n", point[None] - cam_to_world[:, :3, 3], cam_to_world[:, :3, 2])
    return point if (ahead > 0).all() else None


def normalize_frame(points: np.ndarray, cam_to_world: np.ndarray) -> Dict[str, object]:
    """Normalization of the prior frame: centre = median of the cloud, scale so the cloud's 95th
    percentile distance from it is 1. ``{"scale": s, "center": c}``, ``x_prior = s (x - c)``."""
    centre = np.median(points, axis=0) if len(points) else cam_to_world[:, :3, 3].mean(axis=0)
    radius = np.percentile(np.linalg.norm(points - centre, axis=1), 95) if len(points) else 1.0
    scale = 1.0 / radius if radius > 0 else 1.0
    return {"scale": float(scale), "center": [float(x) for x in centre]}


def assemble_prior(
    image_paths: Sequence[Path], images: Sequence[np.ndarray], hashes: Sequence[str], intrinsics: np.ndarray,
    cam_to_world: np.ndarray, sparse_points: np.ndarray, settings: FrontendSettings, backend: str,
    seconds: Dict[str, float], unregistered: Sequence[str] = (), progress: Optional[Progress] = None,
    depths: Optional[List[np.ndarray]] = None, confidences: Optional[List[np.ndarray]] = None,
    quality: Optional[Dict[str, object]] = None, lens_models: Optional[Sequence[str]] = None,
    distortion: Optional[np.ndarray] = None,
) -> ScenePrior:
    """Dense depth (unless given), fused cloud, normalization and near/far -> :class:`ScenePrior`.

    With a lens (``lens_models``, ``distortion`` ``(N, 6)``, :mod:`sparsepose_method.lens`) that is not a
    pinhole, ``intrinsics`` are the photos' pinhole part and ``images`` (and given ``depths``) the photos'
    pinhole views (:func:`~sparsepose_method.lens.pinhole_view`, same intrinsics and size), on which the
    plane sweep and the fusion run; the depth and confidence maps are then resampled onto the photos'
    pixels, so depth at ``(u, v)`` is the depth of the ray through the real lens at ``(u, v)``; photo
    pixels whose ray leaves the pinhole view get NaN depth, confidence 0.
    """
    from sparsepose_method import lens

    n = len(images)
    lens_models = list(lens_models) if lens_models is not None else ["pinhole"] * n
    distortion = np.zeros((n, 6)) if distortion is None else np.asarray(distortion, dtype=np.float64)
    distorted = [lens.is_distorted(m, d) for m, d in zip(lens_models, distortion)]
    sizes = np.array([(img.shape[1], img.shape[0]) for img in images])
    if depths is None:
        say(progress, f"front end: dense depth for {len(images)} views (plane sweep)")
        t0 = time.perf_counter()
        ranges = sweep_ranges(sparse_points, intrinsics, cam_to_world, sizes, settings.dense.depth_range_margin)
        depths, confidences = estimate_dense_depths([to_gray(i) for i in images], intrinsics, cam_to_world, ranges, settings.dense)
        seconds["dense"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    points, colors = fuse_point_cloud(depths, confidences, images, intrinsics, cam_to_world, settings.fusion_min_confidence)
    norm = normalize_frame(points, cam_to_world)
    s, c = norm["scale"], np.asarray(norm["center"])
    c2w = cam_to_world.astype(np.float64).copy()
    c2w[:, :3, 3] = s * (c2w[:, :3, 3] - c)
    points_n = (s * (points - c)).astype(np.float32)
    depths_n = [(d * s).astype(np.float32) for d in depths]
    near_far = near_far_from_points(points_n, c2w, intrinsics, sizes, margin=settings.near_far_margin)
    if any(distorted):
        depths_n, confidences = _on_photo_pixels(depths_n, confidences, intrinsics, lens_models, distortion, distorted)
    seconds["fusion"] = time.perf_counter() - t0
    say(progress, f"front end: fused cloud of {len(points_n)} points")
    return ScenePrior(
        names=[Path(p).name for p in image_paths],
        images_dir=Path(image_paths[0]).parent,
        intrinsics=np.asarray(intrinsics, dtype=np.float64),
        cam_to_world=c2w,
        depths=depths_n,
        confidences=[np.clip(cf, 0, 1).astype(np.float32) for cf in confidences],
        points=points_n,
        colors=colors,
        image_sha256=list(hashes),
        backend=backend,
        settings=settings.to_dict(),
        seconds=seconds,
        normalization=norm,
        near_far=near_far,
        unregistered=list(unregistered),
        quality=dict(quality or {}),
        lens_models=lens_models,
        distortion=distortion,
    )


def _on_photo_pixels(depths, confidences, intrinsics, lens_models, distortion, distorted):
    """Pinhole-view depth and confidence maps resampled on the photos' pixels (see :func:`assemble_prior`).

    Inverse depth is interpolated (as the dense stage upsamples), so a pixel between a near and a far
    surface does not get a depth in mid-air that neither has."""
    from sparsepose_method import lens

    out_depths, out_confs = [], []
    for depth, conf, k, model, coefficients, bent in zip(depths, confidences, intrinsics, lens_models, distortion, distorted):
        if not bent:
            out_depths.append(depth)
            out_confs.append(conf)
            continue
        height, width = depth.shape
        positions = lens.photo_pixels_in_pinhole_view((width, height), k, model, coefficients)
        inverse = np.where(np.isfinite(depth) & (depth > 0), 1.0 / np.maximum(depth, 1e-12), 0.0).astype(np.float32)
        inverse = lens.resample_at(inverse, positions)
        known = lens.resample_at(np.isfinite(depth).astype(np.float32), positions, nearest=True) > 0
        known &= inverse > 0
        out_depths.append(np.where(known, 1.0 / np.maximum(inverse, 1e-12), np.nan).astype(np.float32))
        confidence = lens.resample_at(np.nan_to_num(conf).astype(np.float32), positions)
        out_confs.append(np.where(known, confidence, 0.0).astype(np.float32))
    return out_depths, out_confs
