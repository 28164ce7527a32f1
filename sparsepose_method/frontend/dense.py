"""Dense per-view depth and confidence by multi-view plane sweep (torch, CPU), plus fusion.

For each reference view, fronto-parallel planes at depths uniform in inverse depth between the
view's sparse-point depth range are swept; each source view is warped onto the reference with the
plane-induced mapping (``grid_sample``) and compared by zero-mean normalized cross-correlation
(NCC) over a square window. The depth with the best mean NCC over the sources that see the pixel
wins (parabolic sub-plane refinement). Confidence = NCC score x local texture x cross-view
geometric consistency (forward-backward reprojection). Unreliable pixels are filled by confidence-
weighted, image-guided (joint bilateral) normalized convolution over a pyramid, with a low confidence.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import List, Sequence, Tuple

import numpy as np
import torch
import torch.nn.functional as F


@dataclass
class DenseSettings:
    """Options of :func:`estimate_dense_depths`."""

    max_side: int = 256
    """Stereo runs at this longer side (maps are upsampled to the image size afterwards)."""
    num_depths: int = 96
    """Most depth planes per view; fewer when the sweep's largest disparity span (pixels at stereo
    resolution, over all source views) is smaller, so that planes are ~1 px of disparity apart."""
    min_depths: int = 24
    """Fewest depth planes per view."""
    window: int = 7
    """NCC window side in pixels (odd)."""
    depth_range_margin: float = 0.3
    """Sweep range = sparse depths' [2, 98] percentiles widened by this fraction of their span."""
    min_ncc: float = 0.3
    """NCC below this gives zero matching confidence."""
    min_texture: float = 0.01
    """Local intensity standard deviation below this (in [0, 1] units) is textureless: zero confidence."""
    consistency_px: float = 1.5
    """Forward-backward reprojection error (pixels at stereo resolution) for full consistency."""
    consistency_rel_depth: float = 0.02
    """Relative depth disagreement for full consistency."""
    filled_confidence: float = 0.05
    """Confidence given to depths filled in by completion (reliable pixels keep theirs)."""
    reliable_confidence: float = 0.3
    """Pixels below this confidence are treated as unreliable and completed."""
    max_sources: int = 4
    """Source views per reference view: those whose optical axes are closest in direction (with 3
    views both others are used)."""


def _resize(img: torch.Tensor, size: Tuple[int, int], mode: str = "bilinear") -> torch.Tensor:
    if mode in ("bilinear", "bicubic"):
        return F.interpolate(img, size=size, mode=mode, align_corners=False)
    return F.interpolate(img, size=size, mode=mode)


def _local_stats(img: torch.Tensor, window: int) -> Tuple[torch.Tensor, torch.Tensor]:
    pad = window // 2
    mean = F.avg_pool2d(F.pad(img, [pad] * 4, mode="reflect"), window, stride=1)
    sq = F.avg_pool2d(F.pad(img * img, [pad] * 4, mode="reflect"), window, stride=1)
    return mean, (sq - mean * mean).clamp(min=0.0).sqrt()


def _pixel_grid(height: int, width: int) -> torch.Tensor:
    ys, xs = torch.meshgrid(torch.arange(height, dtype=torch.float64) + 0.5, torch.arange(width, dtype=torch.float64) + 0.5, indexing="ij")
    return torch.stack([xs, ys, torch.ones_like(xs)], dim=-1).reshape(-1, 3)


def _warp_coords(depth: torch.Tensor, k_ref, w2c_ref, k_src, w2c_src, height, width):
    """Pixels of the reference at ``depth`` ``(P,)`` or ``(D, P)`` -> source pixels and source z."""
    rays = _pixel_grid(height, width) @ torch.linalg.inv(k_ref).T  # (P, 3), z = 1
    rel = w2c_src @ torch.linalg.inv(w2c_ref)
    cam_ref = rays * depth[..., None]
    cam_src = cam_ref @ rel[:3, :3].T + rel[:3, 3]
    z = cam_src[..., 2]
    uv = cam_src[..., :2] / z.clamp(min=1e-9)[..., None] * torch.diagonal(k_src)[:2] + k_src[:2, 2]
    return uv, z


def _sample(img: torch.Tensor, uv: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Bilinear sample ``(1, C, h, w)`` at pixel coords ``(..., P, 2)``; out of bounds -> NaN."""
    h, w = img.shape[-2:]
    grid = torch.stack([uv[..., 0] / w * 2 - 1, uv[..., 1] / h * 2 - 1], dim=-1).float()
    shape = grid.shape[:-1]
    grid = grid.reshape(1, -1, 1, 2)
    out = F.grid_sample(img, grid, mode="bilinear", padding_mode="zeros", align_corners=False)[0, :, :, 0]
    inside = (grid[0, :, 0, 0].abs() <= 1) & (grid[0, :, 0, 1].abs() <= 1)
    out = torch.where(inside[None], out, torch.full_like(out, float("nan")))
    return out.reshape(img.shape[1], *shape)


def plane_sweep(
    ref: torch.Tensor, sources: Sequence[torch.Tensor], k: Sequence[torch.Tensor], w2c: Sequence[torch.Tensor],
    near: float, far: float, settings: DenseSettings,
) -> Tuple[torch.Tensor, torch.Tensor]:
    """Depth ``(h, w)`` and NCC score ``(h, w)`` of ``ref`` (gray ``(1, 1, h, w)``) against sources.

    ``k``/``w2c`` hold the reference first, then the sources (at the stereo resolution).
    """
    _, _, height, width = ref.shape
    # Disparity span: how far a reference pixel's match moves between the near and far plane.
    centre_ref = torch.linalg.inv(w2c[0])[:3, 3]
    baseline = max(float(torch.linalg.norm(torch.linalg.inv(m)[:3, 3] - centre_ref)) for m in w2c[1:])
    span_px = float(k[0][0, 0]) * baseline * (1.0 / near - 1.0 / far)
    num_depths = int(np.clip(np.ceil(span_px), settings.min_depths, settings.num_depths))
    inv = torch.linspace(1.0 / far, 1.0 / near, num_depths, dtype=torch.float64)
    depths = 1.0 / inv
    mean_r, std_r = _local_stats(ref, settings.window)
    pad = settings.window // 2
    scores = torch.zeros(num_depths, height, width)
    counts = torch.zeros(num_depths, height, width)
    for s, src in enumerate(sources):
        for d_idx, depth in enumerate(depths):
            uv, z = _warp_coords(depth.expand(height * width), k[0], w2c[0], k[s + 1], w2c[s + 1], height, width)
            warped = _sample(src, uv, height, width).reshape(1, 1, height, width)
            valid = torch.isfinite(warped) & (z.reshape(1, 1, height, width) > 0)
            warped = torch.nan_to_num(warped, nan=0.0)
            mean_s, std_s = _local_stats(warped, settings.window)
            cross = F.avg_pool2d(F.pad(ref * warped, [pad] * 4, mode="reflect"), settings.window, stride=1)
            ncc = (cross - mean_r * mean_s) / (std_r * std_s + 1e-6)
            ncc = torch.where(valid & (std_s > 1e-4), ncc, torch.zeros_like(ncc))
            scores[d_idx] += ncc[0, 0]
            counts[d_idx] += valid[0, 0].float()
    mean_score = torch.where(counts > 0, scores / counts.clamp(min=1), torch.full_like(scores, -1.0))
    best = mean_score.argmax(dim=0)
    best_score = mean_score.gather(0, best[None])[0]
    # Parabolic refinement in inverse depth.
    lo, hi = (best - 1).clamp(min=0), (best + 1).clamp(max=num_depths - 1)
    s0, s1, s2 = mean_score.gather(0, lo[None])[0], best_score, mean_score.gather(0, hi[None])[0]
    denom = s0 - 2 * s1 + s2
    offset = torch.where((denom < 0) & (lo != best) & (hi != best), 0.5 * (s0 - s2) / denom, torch.zeros_like(denom))
    step = (inv[1] - inv[0]).item() if num_depths > 1 else 0.0
    inv_best = inv[best] + offset.double().clamp(-0.5, 0.5) * step
    return (1.0 / inv_best).float(), best_score


def fill_unreliable(depth: torch.Tensor, conf: torch.Tensor, guide: torch.Tensor, reliable: float) -> torch.Tensor:
    """Edge-aware completion: confidence-weighted normalized convolution over a pyramid, the finest
    level guided by the image (joint bilateral), for pixels with ``conf < reliable``.

    Args: depth, conf ``(h, w)``; guide ``(1, 1, h, w)`` gray image. Returns the completed depth.
    Convention: if no pixel is reliable the median depth is used everywhere.
    """
    import kornia

    weight = torch.where(conf >= reliable, conf, torch.zeros_like(conf))
    if weight.sum() <= 0:
        return torch.full_like(depth, float(torch.nanmedian(depth)))
    inv = torch.where(weight > 0, 1.0 / depth.clamp(min=1e-9), torch.zeros_like(depth))
    num, den = (inv * weight)[None, None], weight[None, None]
    levels = []
    n, d = num, den
    while min(n.shape[-2:]) > 4:
        levels.append((n, d))
        n, d = F.avg_pool2d(n, 2, ceil_mode=True), F.avg_pool2d(d, 2, ceil_mode=True)
    levels.append((n, d))
    coarse = torch.where(d > 0, n / d.clamp(min=1e-12), torch.full_like(n, float((num.sum() / den.sum()))))
    for n, d in reversed(levels[:-1]):
        up = F.interpolate(coarse, size=n.shape[-2:], mode="bilinear", align_corners=False)
        blend = (d / (d + 1e-3)).clamp(0, 1)
        coarse = torch.where(d > 0, blend * n / d.clamp(min=1e-12) + (1 - blend) * up, up)
    num_jb = kornia.filters.joint_bilateral_blur(num, guide, (9, 9), 0.1, (3.0, 3.0))
    den_jb = kornia.filters.joint_bilateral_blur(den, guide, (9, 9), 0.1, (3.0, 3.0))
    fine = torch.where(den_jb > 1e-3, num_jb / den_jb.clamp(min=1e-12), coarse)
    filled = torch.where(den > 0, num / den.clamp(min=1e-12), fine)[0, 0]
    return 1.0 / filled.clamp(min=1e-9)


@torch.no_grad()
def estimate_dense_depths(
    grays: Sequence[np.ndarray], intrinsics: np.ndarray, cam_to_world: np.ndarray,
    depth_ranges: np.ndarray, settings: DenseSettings,
) -> Tuple[List[np.ndarray], List[np.ndarray]]:
    """Depth and confidence for every view at its full image size.

    Args:
        grays: ``N`` ``(H_i, W_i)`` float32 images in [0, 1].
        intrinsics: ``(N, 3, 3)``; cam_to_world ``(N, 4, 4)`` OpenCV.
        depth_ranges: ``(N, 2)`` sweep [near, far] per view (z-depth).

    Returns:
        ``N`` depth maps ``(H_i, W_i)`` float32 (finite, > 0) and ``N`` confidences in [0, 1].
    """
    n = len(grays)
    small, ks = [], []
    for gray, k in zip(grays, intrinsics):
        height, width = gray.shape
        scale = min(1.0, settings.max_side / max(height, width))
        h, w = max(8, int(round(height * scale))), max(8, int(round(width * scale)))
        img = _resize(torch.from_numpy(np.ascontiguousarray(gray, dtype=np.float32))[None, None], (h, w), "area")
        small.append(img)
        kk = np.array(k, dtype=np.float64)
        kk[0] *= w / width
        kk[1] *= h / height
        ks.append(torch.from_numpy(kk))
    w2c = [torch.from_numpy(np.linalg.inv(np.asarray(c, dtype=np.float64))) for c in cam_to_world]
    raw_depth, raw_score, sources = [], [], []
    axes = np.asarray(cam_to_world)[:, :3, 2]
    for i in range(n):
        others = sorted((j for j in range(n) if j != i), key=lambda j: -float(axes[i] @ axes[j]))[: settings.max_sources]
        sources.append(others)
        near, far = float(depth_ranges[i, 0]), float(depth_ranges[i, 1])
        depth, score = plane_sweep(small[i], [small[j] for j in others], [ks[i]] + [ks[j] for j in others],
                                   [w2c[i]] + [w2c[j] for j in others], near, far, settings)
        raw_depth.append(depth)
        raw_score.append(score)
    depths, confs = [], []
    for i in range(n):
        _, _, h, w = small[i].shape
        _, std = _local_stats(small[i], settings.window)
        match_conf = ((raw_score[i] - settings.min_ncc) / (1 - settings.min_ncc)).clamp(0, 1)
        texture = (std[0, 0] / settings.min_texture).clamp(0, 1)
        # Geometric consistency: forward-backward reprojection through each other view, best one counts.
        consistency = torch.zeros(h, w)
        ref_pix = _pixel_grid(h, w)[:, :2]
        for j in sources[i]:
            hj, wj = small[j].shape[-2:]
            uv, z = _warp_coords(raw_depth[i].double().reshape(-1), ks[i], w2c[i], ks[j], w2c[j], h, w)
            dj = _sample(raw_depth[j][None, None], uv, hj, wj)[0]
            # Back-project the source depth at uv into the reference frame.
            rays_j = torch.cat([uv, torch.ones_like(uv[:, :1])], dim=1) @ torch.linalg.inv(ks[j]).T
            pts_j = rays_j * dj.double()[:, None]
            rel = w2c[i] @ torch.linalg.inv(w2c[j])
            pts_i = pts_j @ rel[:3, :3].T + rel[:3, 3]
            proj = pts_i[:, :2] / pts_i[:, 2:3].clamp(min=1e-9) * torch.diagonal(ks[i])[:2] + ks[i][:2, 2]
            err_px = (proj - ref_pix).norm(dim=1)
            err_rel = (pts_i[:, 2] - raw_depth[i].double().reshape(-1)).abs() / raw_depth[i].double().reshape(-1)
            c = torch.exp(-(err_px / settings.consistency_px) ** 2) * torch.exp(-(err_rel / settings.consistency_rel_depth) ** 2)
            c = torch.where(torch.isfinite(c) & (z > 0), c, torch.zeros_like(c))
            consistency = torch.maximum(consistency, c.reshape(h, w).float())
        conf = (match_conf * texture * consistency).clamp(0, 1)
        filled = fill_unreliable(raw_depth[i], conf, small[i], settings.reliable_confidence)
        depth = torch.where(conf >= settings.reliable_confidence, raw_depth[i], filled)
        conf = torch.where(conf >= settings.reliable_confidence, conf, torch.full_like(conf, settings.filled_confidence))
        height, width = grays[i].shape
        inv_up = _resize((1.0 / depth)[None, None], (height, width))[0, 0]
        conf_up = _resize(conf[None, None], (height, width))[0, 0].clamp(0, 1)
        depths.append((1.0 / inv_up.clamp(min=1e-12)).numpy().astype(np.float32))
        confs.append(conf_up.numpy().astype(np.float32))
    return depths, confs


def fuse_point_cloud(
    depths: Sequence[np.ndarray], confs: Sequence[np.ndarray], images: Sequence[np.ndarray], intrinsics: np.ndarray,
    cam_to_world: np.ndarray, min_confidence: float = 0.5, stride: int = 2, voxel_fraction: float = 0.004,
    outlier_neighbors: int = 20, outlier_std: float = 2.0,
) -> Tuple[np.ndarray, np.ndarray]:
    """Back-project confident depth pixels of all views, then clean with open3d.

    Cleaning: voxel downsampling (voxel = ``voxel_fraction`` x the cloud's bounding-box diagonal)
    and statistical outlier removal (``outlier_neighbors``, ``outlier_std``).

    Returns:
        points ``(M, 3)`` float32 (world frame of ``cam_to_world``), colors ``(M, 3)`` uint8.
        Convention: if no pixel reaches ``min_confidence`` the most confident 5% of pixels are used.
    """
    import open3d as o3d

    all_pts, all_rgb = [], []
    for depth, conf, img, k, c2w in zip(depths, confs, images, intrinsics, cam_to_world):
        h, w = depth.shape
        ys, xs = np.mgrid[0:h:stride, 0:w:stride]
        d, c = depth[ys, xs], conf[ys, xs]
        thr = min_confidence if (c >= min_confidence).any() else np.quantile(c, 0.95)
        keep = (c >= thr) & np.isfinite(d) & (d > 0)
        rays = np.stack([xs[keep] + 0.5, ys[keep] + 0.5, np.ones(keep.sum())], axis=1) @ np.linalg.inv(k).T
        cam = rays * d[keep][:, None]
        all_pts.append(cam @ c2w[:3, :3].T + c2w[:3, 3])
        all_rgb.append(img[ys, xs][keep])
    points = np.concatenate(all_pts)
    colors = np.concatenate(all_rgb)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.colors = o3d.utility.Vector3dVector(colors.astype(np.float64) / 255.0)
    diag = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0))) if len(points) else 0.0
    if diag > 0:
        cloud = cloud.voxel_down_sample(voxel_fraction * diag)
    if len(cloud.points) > outlier_neighbors:
        cloud, _ = cloud.remove_statistical_outlier(nb_neighbors=outlier_neighbors, std_ratio=outlier_std)
    return np.asarray(cloud.points, dtype=np.float32), (np.asarray(cloud.colors) * 255).round().astype(np.uint8)
