"""Local features and matches for the classical front end (pycolmap SIFT, torch mutual-NN matching)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from itertools import combinations
from typing import TYPE_CHECKING, Dict, List, Optional, Sequence, Tuple

import numpy as np

if TYPE_CHECKING:
    import torch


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


SIFT_UPSAMPLE_MAX_SIDE = 800
"""Images whose longer side is at most this are upsampled 2x for SIFT's first octave (COLMAP's
default ``first_octave = -1``); larger ones start at their own resolution. The upsampling exists for
small images: at 1008 px it found 6x the keypoints of the same view at 504 px (13.5k vs 2.3k on a
horns view upsampled from 504, i.e. interpolation detail) at 4.6x the time, and made matching the
slowest stage (``benchmarks/frontend_scaling.py``)."""


def sift_first_octave(width: int, height: int) -> int:
    """COLMAP's ``first_octave`` for an image of this size: -1 (2x upsampled) up to
    :data:`SIFT_UPSAMPLE_MAX_SIDE`, else 0."""
    return -1 if max(width, height) <= SIFT_UPSAMPLE_MAX_SIDE else 0


def extract_sift(
    gray_images: Sequence[np.ndarray],
    max_features: int = 8192,
    peak_threshold: float = 0.004,
    affine_shape: bool = False,
    domain_size_pooling: bool = False,
    workers: Optional[int] = None,
) -> List[ImageFeatures]:
    """SIFT keypoints + descriptors with pycolmap (CPU) for ``(H, W)`` float32 images in [0, 1].

    ``peak_threshold`` below COLMAP's default (0.0067) keeps more features on low-contrast objects;
    ``affine_shape``/``domain_size_pooling`` trade time for invariance to strong viewpoint change.
    The first octave follows :func:`sift_first_octave`. The photos are independent: ``workers`` forked
    processes take one each (:func:`~sparsepose_method.frontend.parallel.map_forked`; None:
    :func:`~sparsepose_method.frontend.parallel.pool_size` of the usable CPUs), with the same features
    as one process.
    """
    from sparsepose_method.frontend.parallel import map_forked, pool_size, usable_cpus

    options = (int(max_features), float(peak_threshold), bool(affine_shape), bool(domain_size_pooling))
    grays = list(gray_images)
    return map_forked(lambda gray: _sift_of_image(gray, *options), grays, workers or pool_size(len(grays), usable_cpus()))


_SIFT_EXTRACTORS: Dict[tuple, object] = {}
"""pycolmap extractors of this process by (process id, options): a forked worker builds its own."""


def _sift_of_image(gray: np.ndarray, max_features: int, peak_threshold: float, affine_shape: bool,
                   domain_size_pooling: bool) -> ImageFeatures:
    import os

    import pycolmap

    quiet_pycolmap()
    octave = sift_first_octave(gray.shape[1], gray.shape[0])
    key = (os.getpid(), octave, max_features, peak_threshold, affine_shape, domain_size_pooling)
    if key not in _SIFT_EXTRACTORS:
        options = pycolmap.FeatureExtractionOptions()
        options.num_threads = -1
        options.sift.max_num_features = max_features
        options.sift.peak_threshold = peak_threshold
        options.sift.estimate_affine_shape = affine_shape
        options.sift.domain_size_pooling = domain_size_pooling
        options.sift.first_octave = octave
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            _SIFT_EXTRACTORS[key] = pycolmap.Sift(options, device=pycolmap.Device.cpu)
    kp, desc = _SIFT_EXTRACTORS[key].extract(np.ascontiguousarray(gray, dtype=np.float32))
    desc = np.asarray(desc, dtype=np.float32)
    desc /= np.maximum(np.linalg.norm(desc, axis=1, keepdims=True), 1e-12)
    return ImageFeatures(keypoints=np.asarray(kp[:, :2], dtype=np.float64), descriptors=desc)


def mutual_best_rows(sim: torch.Tensor, forward: torch.Tensor) -> torch.Tensor:
    """Rows ``i`` whose best column ``forward[i]`` has ``i`` as its best row: the mutual nearest
    neighbours of a ``(K1, K2)`` similarity matrix, given ``forward = sim.argmax(dim=1)`` ``(K1,)``.

    Returns a ``(K1,)`` bool torch tensor: ``sim.argmax(dim=0)[forward] == arange(K1)`` wherever no
    two rows tie for a column's best. A column maximum is read in one pass over memory laid out by
    rows; ``argmax`` down the columns cost about 7x as much and was a quarter of the matching time at
    3,000 keypoints per view.

    Convention: where several rows whose best is the same column tie for that column's best, only the
    first of them counts (one match per column, as with ``argmax``, which would take the first of all
    tied rows, whatever their own best).
    """
    import torch

    rows = torch.arange(len(forward))
    best = sim[rows, forward]
    mutual = best >= sim.amax(dim=0)[forward]
    candidates = torch.nonzero(mutual).ravel()
    if len(candidates):
        # Ties: keep the first row of each column, as argmax does.
        _, first = np.unique(forward[candidates].numpy(), return_index=True)
        mutual[:] = False
        mutual[candidates[np.sort(first)]] = True
    return mutual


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
    # For unit vectors the distance sqrt(2 - 2 s) falls as the similarity s rises: neighbours are
    # found on the similarity matrix and only the two kept per row are turned into distances
    # (elementwise work on the whole K1 x K2 matrix was most of the matching time).
    sim = a @ b.T
    top2, idx2 = sim.topk(2, dim=1)
    best2 = torch.sqrt(torch.clamp(2.0 - 2.0 * top2, min=0.0))
    forward = idx2[:, 0]
    keep = mutual_best_rows(sim, forward) & (best2[:, 0] < ratio * best2[:, 1])
    rows = torch.nonzero(keep).ravel()
    return torch.stack([rows, forward[rows]], dim=1).numpy().astype(np.int64)


def match_pairs(
    features: Sequence[ImageFeatures], pairs: Sequence[Tuple[int, int]], ratio: float = 0.85
) -> Dict[Tuple[int, int], np.ndarray]:
    """``{(i, j): (M, 2) matches}`` (:func:`mutual_nn_ratio_matches`) for each listed pair ``i < j``."""
    return {(i, j): mutual_nn_ratio_matches(features[i].descriptors, features[j].descriptors, ratio) for i, j in pairs}


def match_all_pairs(features: Sequence[ImageFeatures], ratio: float = 0.85) -> Dict[Tuple[int, int], np.ndarray]:
    """``{(i, j): (M, 2) matches}`` for every pair ``i < j`` (exhaustive: fine for few views)."""
    return match_pairs(features, list(combinations(range(len(features)), 2)), ratio)


def retrieval_pairs(
    features: Sequence[ImageFeatures], neighbours: int = 5, sample: int = 1024, ratio: float = 0.85, seed: int = 0
) -> List[Tuple[int, int]]:
    """Which pairs of ``N`` views to match: each view with the ``neighbours`` views it shares most
    descriptors with, plus the edges of the maximum spanning tree of that similarity (so the pair
    graph is connected whenever any matches join the views).

    The similarity of two views is the number of mutual nearest-neighbour ratio-test matches between
    ``sample`` descriptors drawn (seeded) from each: all-pairs work on a small subset, ~1/64 of the
    cost of matching 8k features, so full matching and verification stay linear in ``N``.

    Returns sorted pairs ``(i, j)``, ``i < j``. Convention: with ``N <= neighbours + 1`` this is every
    pair; views without any similar view keep their ``neighbours`` best partners regardless.
    """
    n = len(features)
    if n <= neighbours + 1:
        return list(combinations(range(n), 2))
    rng = np.random.default_rng(seed)
    subsets = []
    for f in features:
        take = rng.choice(len(f.descriptors), min(sample, len(f.descriptors)), replace=False) if len(f.descriptors) else []
        subsets.append(f.descriptors[np.sort(np.asarray(take, dtype=np.int64))])
    score = np.zeros((n, n))
    for i, j in combinations(range(n), 2):
        score[i, j] = score[j, i] = len(mutual_nn_ratio_matches(subsets[i], subsets[j], ratio))
    chosen = set()
    for i in range(n):
        order = [j for j in np.argsort(-score[i], kind="stable") if j != i][:neighbours]
        chosen.update((min(i, j), max(i, j)) for j in order)
    # Prim's maximum spanning tree on the similarity.
    in_tree, best, parent = np.zeros(n, dtype=bool), np.full(n, -np.inf), -np.ones(n, dtype=np.int64)
    best[0] = 0.0
    for _ in range(n):
        v = int(np.argmax(np.where(in_tree, -np.inf, best)))
        in_tree[v] = True
        if parent[v] >= 0:
            chosen.add((min(v, parent[v]), max(v, parent[v])))
        closer = ~in_tree & (score[v] > best)
        best[closer], parent[closer] = score[v, closer], v
    return sorted((int(i), int(j)) for i, j in chosen)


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
    # The same symmetric epipolar distance as :func:`epipolar_distance`, in float32 torch: for 8k
    # keypoints per view the float64 numpy (K, L) matrices were most of the guided matching time.
    fm = torch.from_numpy(np.asarray(fmat, dtype=np.float32))
    h1 = torch.cat([torch.from_numpy(feat1.keypoints.astype(np.float32)), torch.ones(len(feat1.keypoints), 1)], dim=1)
    h2 = torch.cat([torch.from_numpy(feat2.keypoints.astype(np.float32)), torch.ones(len(feat2.keypoints), 1)], dim=1)
    l2 = h1 @ fm.T  # epipolar lines in image 2 of the keypoints of image 1, (K, 3)
    l1 = h2 @ fm  # and in image 1 of those of image 2, (L, 3)
    inv_n2 = 1.0 / l2[:, :2].norm(dim=1).clamp(min=1e-12)
    inv_n1 = 1.0 / l1[:, :2].norm(dim=1).clamp(min=1e-12)
    # (K, L) matrices are computed in place where possible: their memory traffic is most of the time.
    distance = torch.maximum(inv_n2[:, None], inv_n1[None, :]).mul_((l2 @ h2.T).abs_())
    off_band = ~(distance <= max_epipolar_px)
    del distance
    a = torch.from_numpy(feat1.descriptors)
    b = torch.from_numpy(feat2.descriptors)
    # Similarity instead of distance (monotone for unit vectors); -3 marks pairs off the epipolar band.
    sim = (a @ b.T).masked_fill_(off_band, -3.0)
    top2, idx2 = sim.topk(2, dim=1)
    best2 = torch.sqrt(torch.clamp(2.0 - 2.0 * top2, min=0.0))
    forward = idx2[:, 0]
    keep = (top2[:, 0] > -3.0) & mutual_best_rows(sim, forward)
    keep &= (top2[:, 1] <= -3.0) | (best2[:, 0] < ratio * best2[:, 1])
    rows = torch.nonzero(keep).ravel()
    return torch.stack([rows, forward[rows]], dim=1).numpy().astype(np.int64)
