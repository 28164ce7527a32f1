"""Local features and matches for the classical front end (pycolmap SIFT, torch mutual-NN matching)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from itertools import combinations
from typing import Dict, List, Sequence, Tuple

import numpy as np


@dataclass
class ImageFeatures:
    """SIFT of one image.

    Attributes:
        keypoints: ``(K, 2)`` float64 pixel positions (x right, y down; pixel centres at +0.5).
        descriptors: ``(K, 128)`` float32, unit L2 norm.
    """

    keypoints: np.ndarray
    descriptors: np.ndarray


def quiet_pycolmap() -> None:
    """Silence pycolmap's glog INFO lines (progress is reported by the front end itself)."""
    import pycolmap

    pycolmap.logging.minloglevel = 2


def extract_sift(
    gray_images: Sequence[np.ndarray],
    max_features: int = 8192,
    peak_threshold: float = 0.004,
    affine_shape: bool = False,
    domain_size_pooling: bool = False,
) -> List[ImageFeatures]:
    """SIFT keypoints + descriptors with pycolmap (CPU) for ``(H, W)`` float32 images in [0, 1].

    ``peak_threshold`` below COLMAP's default (0.0067) keeps more features on low-contrast objects;
    ``affine_shape``/``domain_size_pooling`` trade time for invariance to strong viewpoint change.
    """
    import pycolmap

    quiet_pycolmap()
    options = pycolmap.FeatureExtractionOptions()
    options.num_threads = -1
    options.sift.max_num_features = int(max_features)
    options.sift.peak_threshold = float(peak_threshold)
    options.sift.estimate_affine_shape = bool(affine_shape)
    options.sift.domain_size_pooling = bool(domain_size_pooling)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        sift = pycolmap.Sift(options, device=pycolmap.Device.cpu)
    out = []
    for gray in gray_images:
        kp, desc = sift.extract(np.ascontiguousarray(gray, dtype=np.float32))
        desc = np.asarray(desc, dtype=np.float32)
        desc /= np.maximum(np.linalg.norm(desc, axis=1, keepdims=True), 1e-12)
        out.append(ImageFeatures(keypoints=np.asarray(kp[:, :2], dtype=np.float64), descriptors=desc))
    return out


def mutual_nn_ratio_matches(desc1: np.ndarray, desc2: np.ndarray, ratio: float = 0.85) -> np.ndarray:
    r"""Mutual nearest neighbours passing Lowe's ratio test.

    Args:
        desc1: ``(K1, D)`` unit-norm descriptors; desc2: ``(K2, D)``.
        ratio: keep ``i -> j`` when :math:`d_1 < \text{ratio} \cdot d_2` (first vs second neighbour).

    Returns:
        ``(M, 2)`` int64 index pairs ``(i, j)``.

    Convention: fewer than 2 descriptors on either side gives an empty ``(0, 2)`` array.
    """
    import torch

    if len(desc1) < 2 or len(desc2) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    a = torch.from_numpy(np.ascontiguousarray(desc1, dtype=np.float32))
    b = torch.from_numpy(np.ascontiguousarray(desc2, dtype=np.float32))
    dist = torch.sqrt(torch.clamp(2.0 - 2.0 * (a @ b.T), min=0.0))
    best2, idx2 = dist.topk(2, dim=1, largest=False)
    forward = idx2[:, 0]
    backward = dist.argmin(dim=0)
    keep = (backward[forward] == torch.arange(len(forward))) & (best2[:, 0] < ratio * best2[:, 1])
    rows = torch.nonzero(keep).ravel()
    return torch.stack([rows, forward[rows]], dim=1).numpy().astype(np.int64)


def match_all_pairs(features: Sequence[ImageFeatures], ratio: float = 0.85) -> Dict[Tuple[int, int], np.ndarray]:
    """``{(i, j): (M, 2) matches}`` for every pair ``i < j`` (exhaustive: fine for few views)."""
    return {
        (i, j): mutual_nn_ratio_matches(features[i].descriptors, features[j].descriptors, ratio)
        for i, j in combinations(range(len(features)), 2)
    }


def fundamental_from_poses(k1: np.ndarray, w2c1: np.ndarray, k2: np.ndarray, w2c2: np.ndarray) -> np.ndarray:
    r"""``(3, 3)`` fundamental matrix with :math:`x_2^T F x_1 = 0` for pixels of two pinhole cameras.

    :math:`F = K_2^{-T} [t]_\times R K_1^{-1}` with :math:`(R, t)` the pose of camera 2 relative to 1.
    """
    rel = np.asarray(w2c2) @ np.linalg.inv(np.asarray(w2c1))
    t = rel[:3, 3]
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    return np.linalg.inv(k2).T @ tx @ rel[:3, :3] @ np.linalg.inv(k1)


def epipolar_distance(fmat: np.ndarray, x1: np.ndarray, x2: np.ndarray, pairwise: bool = False) -> np.ndarray:
    """Symmetric point-to-epipolar-line distance in pixels.

    ``(K, 2)`` x ``(L, 2)`` -> ``(K, L)`` for all combinations, or, with ``pairwise``, ``(K, 2)`` x
    ``(K, 2)`` -> ``(K,)`` for corresponding rows. Convention: the larger of the two one-sided
    distances (in image 1 and in image 2) is returned.
    """
    h1 = np.c_[x1, np.ones(len(x1))]
    h2 = np.c_[x2, np.ones(len(x2))]
    l2 = h1 @ fmat.T  # lines in image 2, (K, 3)
    l1 = h2 @ fmat  # lines in image 1, (L, 3)
    n2 = np.maximum(np.linalg.norm(l2[:, :2], axis=1), 1e-12)
    n1 = np.maximum(np.linalg.norm(l1[:, :2], axis=1), 1e-12)
    if pairwise:
        alg = np.abs((h2 * l2).sum(axis=1))  # x2^T F x1 per row
        return np.maximum(alg / n1, alg / n2)
    alg = np.abs(l2 @ h2.T)  # (K, L)
    return np.maximum(alg / n2[:, None], alg / n1[None, :])


def guided_matches(
    feat1: ImageFeatures, feat2: ImageFeatures, fmat: np.ndarray, max_epipolar_px: float, ratio: float = 0.9
) -> np.ndarray:
    """Mutual nearest neighbours among keypoint pairs within ``max_epipolar_px`` of each other's
    epipolar lines, with the ratio test applied among those candidates only (COLMAP-style guided
    matching: far more correct matches than unguided matching once the geometry is known).

    Returns ``(M, 2)`` int64 index pairs. Convention: no candidates gives ``(0, 2)``.
    """
    import torch

    if len(feat1.keypoints) < 2 or len(feat2.keypoints) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    allowed = torch.from_numpy(epipolar_distance(fmat, feat1.keypoints, feat2.keypoints) <= max_epipolar_px)
    a = torch.from_numpy(feat1.descriptors)
    b = torch.from_numpy(feat2.descriptors)
    dist = torch.sqrt(torch.clamp(2.0 - 2.0 * (a @ b.T), min=0.0))
    dist = torch.where(allowed, dist, torch.full_like(dist, 10.0))
    best2, idx2 = dist.topk(2, dim=1, largest=False)
    forward = idx2[:, 0]
    backward = dist.argmin(dim=0)
    keep = (best2[:, 0] < 10.0) & (backward[forward] == torch.arange(len(forward)))
    keep &= (best2[:, 1] >= 10.0) | (best2[:, 0] < ratio * best2[:, 1])
    rows = torch.nonzero(keep).ravel()
    return torch.stack([rows, forward[rows]], dim=1).numpy().astype(np.int64)
