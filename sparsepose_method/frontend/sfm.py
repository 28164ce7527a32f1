"""Sparse-view structure from motion for the classical front end.

Built from pycolmap's robust estimators (LO-RANSAC essential matrix, absolute pose) and a
Levenberg-Marquardt bundle adjustment with Schur complement, for the few-view case that incremental
mappers handle badly:

- one shared pinhole camera (focal in units of the longer image side, principal point at the
  centre), reconstructed from several focal starts, the best-supported model kept (few views
  constrain the focal weakly, so a single start stays in its valley);
- an a-contrario (NFA) test on every pair's inliers instead of a bare inlier count, so that views
  sharing no content are not "registered" from 15-20 chance matches;
- guided re-matching along the epipolar lines of a first model (many more correct matches across
  40-80 degree baselines);
- three ways to place a further view: absolute pose from tracks; the meeting point of the baseline
  directions of its relative poses to two registered views; or, with one such partner, a 1-D search
  over the unknown baseline length scored by guided descriptor matches of the triangulated points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from sparsepose_method.frontend.features import ImageFeatures, quiet_pycolmap
from sparsepose_method.frontend.parallel import map_forked


@dataclass
class SfmSettings:
    """Options of :func:`reconstruct_sparse`."""

    focal_guess: float = 1.2
    """Focal length (units of the longer image side, COLMAP's default prior) of the first pass, which
    finds the overlapping pairs and guides the re-matching."""
    focal_starts: Tuple[float, ...] = (0.6, 0.9, 1.35, 2.0, 3.0)
    """Focal lengths (units of the longer side, x1.5 apart) each reconstruction is started from when
    the focal is not given; each is refined by free-focal bundle adjustment and the model explaining
    most observations within ``focal_select_px`` wins. Few views constrain the focal weakly, so a
    single start stays in the valley it starts in."""
    focal_select_px: float = 0.5
    """Reprojection error (pixels) under which an observation counts for choosing among focal starts."""
    guided_epipolar: float = 0.006
    """Guided re-matching: largest epipolar distance, fraction of the longer side (3 px at 504)."""
    guided_ratio: float = 0.9
    """Guided re-matching: ratio test among the epipolar candidates."""
    max_log_nfa: float = -5.0
    """A pair's essential-matrix inliers must have log10 NFA below this (a-contrario test) to count:
    rejects the chance agreements of 15-20 wrong matches between views that share no content."""
    guided_radius: float = 0.01
    """Scale search for a view seen by only one registered view: search radius around projected
    points, fraction of the longer image side."""
    guided_max_descriptor_distance: float = 0.75
    """Scale search: largest SIFT descriptor distance (unit vectors) for a guided match."""
    min_guided_matches: int = 8
    """Scale search: fewest guided matches to accept the best scale."""
    focal: Optional[float] = None
    """Known focal length in pixels of the images (skips the guesses; still refined unless fix_focal)."""
    fix_focal: bool = False
    """Keep the focal length fixed in bundle adjustment."""
    ransac_max_error: float = 0.004
    """Essential-matrix RANSAC threshold, as a fraction of the longer image side (2 px at 504)."""
    ransac_max_trials: int = 5000
    """Essential-matrix RANSAC iterations at most (pairs sharing no content otherwise run 100k)."""
    min_pair_inliers: int = 15
    """Fewest essential-matrix inliers for a pair to count as overlapping."""
    min_pnp_inliers: int = 12
    """Fewest absolute-pose inliers to register a view from 2D-3D tracks."""
    pnp_max_error: float = 0.012
    """Absolute-pose RANSAC threshold, fraction of the longer image side."""
    min_triangulation_angle_deg: float = 0.5
    """Tracks seen under a smaller angle are not triangulated (too uncertain in depth)."""
    max_reprojection_error: float = 0.008
    """Observations with a larger reprojection error after BA are dropped (fraction of longer side)."""
    polish_max_error: float = 0.004
    """Final polish: every track observation within this reprojection error (fraction of the longer side,
    the essential-matrix RANSAC threshold) is re-admitted and kept; larger ones are dropped."""
    seed: int = 0
    """RANSAC random seed (results are reproducible)."""
    mapper_min_views: int = 4
    """From this many views pycolmap's incremental mapper places them (our keypoints and matches, its
    verification and Ceres bundle adjustment); fewer go to the sparse-view builder here. Measured on
    horns (``benchmarks/frontend_scaling.py``): 24 views in 3.3 s with the focal 0.3% off, where the
    builder took 250 s; on three views the mapper fails on dtu_scan24 and ends fern's focal 12% off
    (the builder: 1.7%). When it leaves views out of 4-8 photos, the builder is tried too and the
    model registering more views is kept."""
    builder_fallback_max_views: int = 8
    """Largest number of views the builder is tried on after the mapper left views out."""
    mappers: Tuple[str, ...] = ("incremental", "relaxed", "global")
    """pycolmap's mappers tried in turn on 4+ views until one registers every view (the model registering
    most is kept; :data:`~sparsepose_method.frontend.colmap_model.MAPPERS`): the incremental mapper; the
    same with its initial-pair thresholds divided by ``mapper_relaxation``; GLOMAP's global mapper, which
    needs no initial pair. A forward-facing capture whose pairs all have a small triangulation angle
    ends the first with "No good initial image pair found". With the first made to fail (initial angle
    89 degrees) on 6-24 views of fern and horns, spread out and consecutive, the relaxed mapper and the
    global one both registered every view, RRA@5 100% (RTA@5 97-100%, as the defaults), the focal within
    4.1% (relaxed) and 5.3% (global); the relaxed one took 0.35-5.2 s, the global one 0.59-7.0 s, so it
    comes second (``benchmarks/results/frontend_mappers.md``)."""
    mapper_init_min_tri_angle_deg: float = 16.0
    """The incremental mapper's initial pair: smallest median triangulation angle (degrees; COLMAP's
    default, which it halves once itself before giving up)."""
    mapper_init_min_num_inliers: int = 100
    """The incremental mapper's initial pair: fewest verified matches (COLMAP's default)."""
    mapper_relaxation: float = 4.0
    """The ``relaxed`` mapper divides both initial-pair thresholds by this (16 -> 4 degrees, 100 -> 25)."""
    start_workers: Optional[int] = None
    """Processes that reconstruct the focal starts, and guided-match the pairs before them, side by side
    (forked; each result is the same as in one process). None: one per CPU this process may run on, at
    most one per job; 1: in this process."""


@dataclass
class SparseModel:
    """Result of :func:`reconstruct_sparse` for ``N`` views.

    Attributes:
        intrinsics: ``(N, 3, 3)`` pinhole matrices (shared focal relative to the longer side).
        cam_to_world: ``(N, 4, 4)`` OpenCV camera-to-world; identity rows for unregistered views.
        registered: ``(N,)`` bool.
        points: ``(M, 3)`` triangulated tracks (arbitrary similarity frame).
        obs_point: ``(O,)`` point index of each observation; obs_view ``(O,)``; obs_uv ``(O, 2)``.
        pair_inliers: ``{(i, j): number of essential-matrix inliers}`` for every tested pair.
        reprojection_error_px: mean reprojection error of the kept observations.
        focal_relative: focal / longer image side.
    """

    intrinsics: np.ndarray
    cam_to_world: np.ndarray
    registered: np.ndarray
    points: np.ndarray
    obs_point: np.ndarray
    obs_view: np.ndarray
    obs_uv: np.ndarray
    pair_inliers: Dict[Tuple[int, int], int] = field(default_factory=dict)
    reprojection_error_px: float = float("nan")
    focal_relative: float = float("nan")
    focal_starts: list = field(default_factory=list)
    """On the model chosen among focal starts: ``(observations explained, model)`` of every start's
    polished model (this one included), so the verdict can see a rival focal that fits almost as well."""

    @property
    def num_registered(self) -> int:
        return int(self.registered.sum())

    def triangulation_angles_deg(self) -> np.ndarray:
        """``(M,)`` largest angle between the viewing rays of each point (0 for single-view points)."""
        if len(self.points) == 0:
            return np.zeros(0)
        centres = self.cam_to_world[:, :3, 3]
        rays = self.points[self.obs_point] - centres[self.obs_view]
        rays /= np.maximum(np.linalg.norm(rays, axis=1, keepdims=True), 1e-12)
        # Rays padded into (M, L, 3) by track, L the longest track: every pair of a track at once.
        order = np.argsort(self.obs_point, kind="stable")
        counts = np.bincount(self.obs_point, minlength=len(self.points))
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        rank = np.arange(len(order)) - starts[self.obs_point[order]]
        padded = np.zeros((len(self.points), max(int(counts.max()), 1), 3))
        padded[self.obs_point[order], rank] = rays[order]
        present = np.linalg.norm(padded, axis=2) > 0
        cos = np.einsum("pad,pbd->pab", padded, padded)
        cos = np.where(present[:, :, None] & present[:, None, :], cos, 1.0)
        return np.degrees(np.arccos(np.clip(cos.min(axis=(1, 2)), -1.0, 1.0)))


# ------------------------------------------------------------------------------------------ helpers


def _intrinsics(focal_rel: float, size: Sequence[int]) -> np.ndarray:
    width, height = size
    f = focal_rel * max(width, height)
    return np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])


def _camera(focal_rel: float, size: Sequence[int]):
    import pycolmap

    k = _intrinsics(focal_rel, size)
    return pycolmap.Camera(model="SIMPLE_PINHOLE", width=int(size[0]), height=int(size[1]), params=[k[0, 0], k[0, 2], k[1, 2]])


def log10_nfa(num_matches: int, num_inliers: int, threshold_px: float, size: Sequence[int]) -> float:
    r"""a-contrario significance of an epipolar model (Moisan & Stival's AC-RANSAC bound).

    :math:`\log_{10} NFA = \log_{10}\big[(n - 5)\binom{n}{5}\binom{n-5}{k-5} p^{k-5}\big]` with
    :math:`p = 2 \epsilon D / A` the chance that a random point lies within :math:`\epsilon` of an
    epipolar line (``D`` image diagonal, ``A`` area). Below 0 the inliers are unlikely to be chance;
    the front end asks for much less. Convention: ``k <= 5`` or ``n <= 5`` gives +inf.
    """
    n, k = int(num_matches), int(num_inliers)
    if n <= 5 or k <= 5:
        return float("inf")
    width, height = size
    p = min(1.0, 2.0 * threshold_px * float(np.hypot(width, height)) / float(width * height))
    log_binom = lambda a, b: (math.lgamma(a + 1) - math.lgamma(b + 1) - math.lgamma(a - b + 1)) / math.log(10)  # noqa: E731
    return float(np.log10(n - 5) + log_binom(n, 5) + log_binom(n - 5, k - 5) + (k - 5) * np.log10(p))


def _rigid_to_w2c(rigid) -> np.ndarray:
    mat = np.eye(4)
    mat[:3] = np.asarray(rigid.matrix())
    return mat


def _tracks_from_matches(
    num_views: int, inlier_matches: Dict[Tuple[int, int], np.ndarray], num_keypoints: Sequence[int]
) -> List[Dict[int, int]]:
    """Union-find of ``(view, keypoint)`` nodes over pairwise matches -> tracks ``{view: keypoint}``.

    Convention: a track that would hold two keypoints of one view is inconsistent and dropped.
    """
    offsets = np.concatenate([[0], np.cumsum(num_keypoints)])
    parent = np.arange(offsets[-1])

    def find(a: int) -> int:
        root = a
        while parent[root] != root:
            root = parent[root]
        while parent[a] != root:
            parent[a], a = root, parent[a]
        return root

    for (i, j), pairs in inlier_matches.items():
        for ki, kj in pairs:
            ra, rb = find(offsets[i] + ki), find(offsets[j] + kj)
            if ra != rb:
                parent[rb] = ra
    groups: Dict[int, Dict[int, int]] = {}
    bad = set()
    for (i, j), pairs in inlier_matches.items():
        for view, col in ((i, 0), (j, 1)):
            for k in pairs[:, col]:
                root = find(offsets[view] + k)
                track = groups.setdefault(root, {})
                if track.get(view, k) != k:
                    bad.add(root)
                track[view] = int(k)
    return [t for r, t in groups.items() if r not in bad and len(t) >= 2]


def triangulate_batch(w2c: np.ndarray, intrinsics: np.ndarray, uv: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Linear (DLT) triangulation of ``T`` tracks at once.

    Args:
        w2c: ``(N, 4, 4)`` world-to-camera; intrinsics ``(N, 3, 3)``.
        uv: ``(T, N, 2)`` pixels; mask ``(T, N)`` bool, which observations to use.

    Returns:
        ``(T, 3)``; NaN rows where fewer than 2 observations are used or the solution is at infinity.
    """
    t_count, n = mask.shape
    kinv = np.linalg.inv(intrinsics)
    homo = np.concatenate([uv, np.ones((t_count, n, 1))], axis=-1)
    rays = (kinv[None] @ homo[..., None])[..., 0]
    x = rays[..., 0:1] / rays[..., 2:3]
    y = rays[..., 1:2] / rays[..., 2:3]
    proj = w2c[:, :3, :]  # (N, 3, 4)
    rows = np.stack([x * proj[None, :, 2] - proj[None, :, 0], y * proj[None, :, 2] - proj[None, :, 1]], axis=2)
    rows = rows * mask[:, :, None, None]
    a = rows.reshape(t_count, 2 * n, 4)
    # Inhomogeneous DLT (X_w = 1) via the 3x3 normal equations: a batched solve is ~10x faster than
    # a batched SVD; points at infinity (singular systems) are rejected by the callers anyway. The
    # products as matmuls: numpy's einsum does them without BLAS, 2-3.5x slower.
    lhs = a[..., :3].transpose(0, 2, 1) @ a[..., :3]
    rhs = -np.einsum("tra,tr->ta", a[..., :3], a[..., 3])
    det = np.linalg.det(lhs)
    ok = (mask.sum(axis=1) >= 2) & (np.abs(det) > 1e-18 * np.maximum(np.abs(lhs).max(axis=(1, 2)), 1e-30) ** 3)
    points = np.full((t_count, 3), np.nan)
    if ok.any():
        points[ok] = np.linalg.solve(lhs[ok], rhs[ok][..., None])[..., 0]
    return points


def refine_points(
    points: np.ndarray, w2c: np.ndarray, intrinsics: np.ndarray, uv: np.ndarray, mask: np.ndarray, iterations: int = 2
) -> np.ndarray:
    """Gauss-Newton steps on each point's pixel reprojection error (batched ``3x3`` solves), turning
    the algebraic DLT solution into the (near) maximum-likelihood point. Shapes as
    :func:`triangulate_batch`; NaN rows stay NaN, rows whose step is singular keep their value."""
    points = points.copy()
    finite = np.isfinite(points).all(axis=1)
    if not finite.any():
        return points
    x = points[finite]
    m = mask[finite].astype(np.float64)
    target = uv[finite]
    rot, trans = w2c[:, :3, :3], w2c[:, :3, 3]
    fx, fy = intrinsics[:, 0, 0], intrinsics[:, 1, 1]
    for _ in range(iterations):
        cam = np.einsum("nab,tb->tna", rot, x) + trans[None]
        z = np.where(np.abs(cam[..., 2]) < 1e-9, 1e-9, cam[..., 2])
        u = fx[None] * cam[..., 0] / z + intrinsics[None, :, 0, 2]
        v = fy[None] * cam[..., 1] / z + intrinsics[None, :, 1, 2]
        # d(u, v)/dX = d(u, v)/d(cam) @ R
        du = (fx[None, :, None] / z[..., None]) * (rot[None, :, 0, :] - (cam[..., 0] / z)[..., None] * rot[None, :, 2, :])
        dv = (fy[None, :, None] / z[..., None]) * (rot[None, :, 1, :] - (cam[..., 1] / z)[..., None] * rot[None, :, 2, :])
        ru, rv = (u - target[..., 0]) * m, (v - target[..., 1]) * m
        jtj = np.einsum("tna,tnb->tab", du * m[..., None], du) + np.einsum("tna,tnb->tab", dv * m[..., None], dv)
        jtr = np.einsum("tna,tn->ta", du, ru) + np.einsum("tna,tn->ta", dv, rv)
        ok = np.abs(np.linalg.det(jtj)) > 1e-12
        if not ok.any():
            break
        step = np.zeros_like(x)
        step[ok] = np.linalg.solve(jtj[ok], jtr[ok][..., None])[..., 0]
        x = x - step
    points[finite] = x
    return points


def project_batch(points: np.ndarray, w2c: np.ndarray, intrinsics: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """``(T, 3)`` points into ``N`` cameras -> uv ``(T, N, 2)`` and z-depth ``(T, N)``."""
    cam = np.einsum("nab,tb->tna", w2c[:, :3, :3], points) + w2c[None, :, :3, 3]
    z = cam[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = cam[..., :2] / z[..., None] * intrinsics[None, :, [0, 1], [0, 1]] + intrinsics[None, :, :2, 2]
    return uv, z


def inverse_symmetric_3x3(a: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` -> inverses of symmetric matrices by their cofactors (adjugate / determinant).

    For the bundle adjustment's per-point blocks (damped, so positive definite) this is the same to
    rounding as ``np.linalg.inv`` at a fifth of the time, which was a tenth of the adjustment's.
    Convention: a singular matrix gives inf/NaN entries (``np.linalg.inv`` would raise).
    """
    a00, a01, a02 = a[..., 0, 0], a[..., 0, 1], a[..., 0, 2]
    a11, a12, a22 = a[..., 1, 1], a[..., 1, 2], a[..., 2, 2]
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    out = np.empty(a.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_det = 1.0 / (a00 * c00 + a01 * c01 + a02 * c02)
        out[..., 0, 0], out[..., 1, 1], out[..., 2, 2] = c00 * inv_det, c11 * inv_det, c22 * inv_det
        out[..., 0, 1] = out[..., 1, 0] = c01 * inv_det
        out[..., 0, 2] = out[..., 2, 0] = c02 * inv_det
        out[..., 1, 2] = out[..., 2, 1] = c12 * inv_det
    return out


def bundle_adjust(
    w2c: np.ndarray,
    focal_rel: float,
    sizes: np.ndarray,
    uv: np.ndarray,
    mask: np.ndarray,
    fixed_view: int,
    moving: np.ndarray,
    refine_focal: bool,
    loss_scale_px: float = 2.0,
    max_nfev: int = 50,
    return_cost: bool = False,
):
    r"""Robust bundle adjustment of poses, points and optionally the shared focal length.

    Minimizes :math:`\frac{1}{2}\sum_{t, v} \delta^2 \rho(\| \pi(K, R_v X_t + t_v) - u_{tv} \|^2 / \delta^2)`
    with the soft-L1 loss :math:`\rho(s) = 2(\sqrt{1 + s} - 1)`, :math:`\delta` = ``loss_scale_px``, by
    Levenberg-Marquardt on iteratively reweighted normal equations, the points eliminated by the
    Schur complement (3x3 blocks), so each step solves a dense ``(1 + 6 V) x (1 + 6 V)`` system.
    Rotations are updated on the left, :math:`R_v \leftarrow \exp(\delta\omega_v) R_v`
    (:math:`\partial (R_v X) / \partial \delta\omega = -[R_v X]_\times`); the focal as its logarithm.
    Points start from linear triangulation + Gauss-Newton refinement; tracks that cannot be
    triangulated are ignored.

    Args:
        w2c: ``(N, 4, 4)`` world-to-camera.
        focal_rel: focal / longer side; sizes ``(N, 2)`` (width, height).
        uv: ``(T, N, 2)``; mask ``(T, N)`` observations used.
        fixed_view: pose held fixed (gauge); moving: ``(N,)`` bool poses that are optimized.
        max_nfev: most Levenberg-Marquardt iterations.

    Returns:
        ``(w2c, focal_rel)``, plus the final robust cost when ``return_cost``.
    """
    from scipy.spatial.transform import Rotation

    k0 = np.stack([_intrinsics(focal_rel, size) for size in sizes])
    points = refine_points(triangulate_batch(w2c, k0, uv, mask), w2c, k0, uv, mask)
    good = np.isfinite(points).all(axis=1)
    t_idx, v_idx = np.nonzero(mask & good[:, None])
    if len(t_idx) == 0:
        return (w2c, focal_rel, 0.0) if return_cost else (w2c, focal_rel)
    used = np.unique(t_idx)
    slot = -np.ones(len(uv), dtype=np.int64)
    slot[used] = np.arange(len(used))
    p_idx = slot[t_idx]
    # np.nonzero walks the tracks in order, so each point's observations are one contiguous run:
    # per-point sums are segment sums (np.add.reduceat), 3x faster than scattering with np.add.at.
    point_runs = np.flatnonzero(np.r_[True, p_idx[1:] != p_idx[:-1]])
    pts = points[used].copy()
    views = [int(v) for v in np.flatnonzero(moving) if v != fixed_view]
    cam_slot = -np.ones(len(w2c), dtype=np.int64)
    cam_slot[views] = np.arange(len(views))
    c_idx = cam_slot[v_idx]
    n_c = 1 + 6 * len(views)
    n_p = len(used)
    longer = sizes.max(axis=1).astype(np.float64)[v_idx]
    centre = (sizes / 2.0)[v_idx]
    target = uv[t_idx, v_idx]
    rot, trans = w2c[:, :3, :3].copy(), w2c[:, :3, 3].copy()
    log_f = float(np.log(focal_rel))
    delta2 = float(loss_scale_px) ** 2
    # Each observation's row pair of the Jacobian is nonzero in the focal column, its point's three
    # columns and (for a moving view) its camera's six: the normal equations are assembled from those
    # blocks instead of dense (O, 2, 1 + 6 V) rows (0.8x the adjustment's time), and a point has one
    # observation per view, so its camera rows of H_cp are written, not summed. Rotations are applied
    # per view (one matmul each) instead of gathering a 3x3 matrix per observation.
    moving_rows = np.flatnonzero(c_idx >= 0)
    moving_points = p_idx[moving_rows]
    moving_cols = 1 + 6 * c_idx[moving_rows]
    rows_of_camera = [np.flatnonzero(c_idx[moving_rows] == c) for c in range(len(views))]
    by_view = [(v, np.flatnonzero(v_idx == v)) for v in np.unique(v_idx)]

    def rotate(rot, pts):
        rx = np.empty((len(p_idx), 3))
        for v, rows in by_view:
            rx[rows] = pts[p_idx[rows]] @ rot[v].T
        return rx

    def evaluate(rot, trans, log_f, pts):
        rx = rotate(rot, pts)
        cam = rx + trans[v_idx]
        z = np.where(np.abs(cam[:, 2]) < 1e-9, 1e-9, cam[:, 2])
        f = np.exp(log_f) * longer
        res = cam[:, :2] / z[:, None] * f[:, None] + centre - target
        sq = (res**2).sum(axis=1)
        cost = 0.5 * delta2 * (2.0 * (np.sqrt(1.0 + sq / delta2) - 1.0)).sum()
        return res, sq, cost, rx, cam, z, f

    def point_jacobian(d_proj, rot):
        j_p = np.empty_like(d_proj)
        for v, rows in by_view:
            j_p[rows] = (d_proj[rows].reshape(-1, 3) @ rot[v]).reshape(-1, 2, 3)
        return j_p

    res, sq, cost, rx, cam, z, f = evaluate(rot, trans, log_f, pts)
    lam = 1e-3
    for _ in range(max(1, max_nfev)):
        weight = 1.0 / np.sqrt(1.0 + sq / delta2)  # soft-L1 IRLS weights
        d_proj = np.zeros((len(t_idx), 2, 3))
        d_proj[:, 0, 0] = f / z
        d_proj[:, 1, 1] = f / z
        d_proj[:, 0, 2] = -f * cam[:, 0] / z**2
        d_proj[:, 1, 2] = -f * cam[:, 1] / z**2
        j_p = point_jacobian(d_proj, rot)  # (O, 2, 3)
        wj_p = j_p * weight[:, None, None]
        j_f = cam[:, :2] / z[:, None] * f[:, None] if refine_focal else np.zeros((len(t_idx), 2))  # (O, 2)
        wj_f = j_f * weight[:, None]
        # Camera block [d(R X)/d omega | d/dt] = d_proj @ [-[R X]_x | I]; (M, 2, 6) for moving views.
        r = rx[moving_rows]
        d = d_proj[moving_rows]
        j_m = np.concatenate([
            np.stack([d[:, :, 1] * -r[:, None, 2] + d[:, :, 2] * r[:, None, 1],
                      d[:, :, 0] * r[:, None, 2] - d[:, :, 2] * r[:, None, 0],
                      d[:, :, 0] * -r[:, None, 1] + d[:, :, 1] * r[:, None, 0]], axis=2),
            d], axis=2)
        wj_m = j_m * weight[moving_rows, None, None]
        h_cc = np.zeros((n_c, n_c))
        g_c = np.zeros(n_c)
        h_cc[0, 0] = (wj_f * j_f).sum()
        g_c[0] = (wj_f * res).sum()
        g_m = np.einsum("oik,oi->ok", wj_m, res[moving_rows])  # (M, 6)
        fm = np.einsum("oi,oik->ok", wj_f[moving_rows], j_m)  # (M, 6) focal-camera cross terms
        for c, sel in enumerate(rows_of_camera):
            cols = slice(1 + 6 * c, 7 + 6 * c)
            a = wj_m[sel].reshape(-1, 6)
            h_cc[cols, cols] = a.T @ j_m[sel].reshape(-1, 6)
            h_cc[0, cols] = h_cc[cols, 0] = fm[sel].sum(axis=0)
            g_c[cols] = g_m[sel].sum(axis=0)
        h_pp = np.add.reduceat(wj_p.transpose(0, 2, 1) @ j_p, point_runs, axis=0)
        h_cp = np.zeros((n_p, n_c, 3))
        h_cp[:, 0] = np.add.reduceat(np.einsum("oi,oij->oj", wj_f, j_p), point_runs, axis=0)
        block = wj_m.transpose(0, 2, 1) @ j_p[moving_rows]  # (M, 6, 3)
        h_cp[moving_points[:, None], moving_cols[:, None] + np.arange(6)[None]] = block
        g_p = np.add.reduceat(np.einsum("ori,or->oi", wj_p, res), point_runs, axis=0)
        if not refine_focal:
            h_cc[0, 0] = 1.0
        improved = False
        for _attempt in range(8):
            a_cc = h_cc + lam * np.diag(np.diag(h_cc) + 1e-9)
            a_pp = h_pp + lam * (np.eye(3)[None] * (np.diagonal(h_pp, axis1=1, axis2=2)[:, None, :] + 1e-9))
            inv_pp = inverse_symmetric_3x3(a_pp)
            tmp = h_cp @ inv_pp  # (P, C, 3)
            schur = a_cc - tmp.transpose(1, 0, 2).reshape(n_c, -1) @ h_cp.transpose(1, 0, 2).reshape(n_c, -1).T
            rhs = g_c - np.einsum("pci,pi->c", tmp, g_p)
            try:
                step_c = -np.linalg.solve(schur, rhs)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            step_p = -np.einsum("pij,pj->pi", inv_pp, g_p + np.einsum("pci,c->pi", h_cp, step_c))
            new_rot, new_trans = rot.copy(), trans.copy()
            if views:
                turns = Rotation.from_rotvec(np.stack([step_c[1 + 6 * k : 4 + 6 * k] for k in range(len(views))])).as_matrix()
                for k, v in enumerate(views):
                    new_rot[v] = turns[k] @ rot[v]
                    new_trans[v] = trans[v] + step_c[4 + 6 * k : 7 + 6 * k]
            new_log_f = log_f + (step_c[0] if refine_focal else 0.0)
            new_pts = pts + step_p
            out = evaluate(new_rot, new_trans, new_log_f, new_pts)
            if out[2] < cost:
                rot, trans, log_f, pts = new_rot, new_trans, new_log_f, new_pts
                converged = (cost - out[2]) < 1e-7 * cost
                res, sq, cost, rx, cam, z, f = out
                lam = max(lam / 3.0, 1e-9)
                improved = True
                break
            lam *= 5.0
        if not improved or converged:
            break
    result = w2c.copy()
    result[:, :3, :3] = rot
    result[:, :3, 3] = trans
    f_rel = float(np.exp(log_f))
    return (result, f_rel, float(cost)) if return_cost else (result, f_rel)


# ------------------------------------------------------------------------------------ reconstruction


class _Builder:
    """Incremental 3-or-more-view reconstruction from one focal initialization.

    Tracks are arrays: ``track_kp (T, N)`` keypoint index per view (-1 where absent), ``uv (T, N, 2)``
    and ``use (T, N)``, the observations currently trusted.
    """

    def __init__(self, features, matches, sizes, settings: SfmSettings, focal_rel: float):
        import pycolmap

        self.features, self.sizes, self.settings = features, np.asarray(sizes), settings
        self.n = len(features)
        self.focal_rel = focal_rel
        self.longer = float(self.sizes.max())
        self.w2c = np.tile(np.eye(4), (self.n, 1, 1))
        self.registered = np.zeros(self.n, dtype=bool)
        self.fixed = 0
        self.pair_inliers: Dict[Tuple[int, int], int] = {}
        self.pair_pose: Dict[Tuple[int, int], np.ndarray] = {}
        inlier_matches = {}
        for (i, j), m in matches.items():
            self.pair_inliers[(i, j)] = 0
            if len(m) < settings.min_pair_inliers:
                continue
            opts = pycolmap.RANSACOptions(
                max_error=settings.ransac_max_error * self.longer, random_seed=settings.seed,
                max_num_trials=settings.ransac_max_trials, min_num_trials=100,
            )
            est = pycolmap.estimate_essential_matrix(
                features[i].keypoints[m[:, 0]], features[j].keypoints[m[:, 1]],
                _camera(focal_rel, sizes[i]), _camera(focal_rel, sizes[j]), opts,
            )
            if est is None or est["num_inliers"] < settings.min_pair_inliers:
                continue
            nfa = log10_nfa(len(m), est["num_inliers"], settings.ransac_max_error * self.longer, sizes[i])
            if nfa > settings.max_log_nfa:
                continue
            mask = np.asarray(est["inlier_mask"], dtype=bool)
            inlier_matches[(i, j)] = m[mask]
            self.pair_inliers[(i, j)] = int(mask.sum())
            self.pair_pose[(i, j)] = _rigid_to_w2c(est["cam2_from_cam1"])
        tracks = _tracks_from_matches(self.n, inlier_matches, [len(f.keypoints) for f in features])
        self.track_kp = -np.ones((len(tracks), self.n), dtype=np.int64)
        for t, track in enumerate(tracks):
            for v, kp in track.items():
                self.track_kp[t, v] = kp
        self.uv = np.zeros((len(tracks), self.n, 2))
        for v in range(self.n):
            has = self.track_kp[:, v] >= 0
            self.uv[has, v] = features[v].keypoints[self.track_kp[has, v]]
        self.use = self.track_kp >= 0
        self.points = np.full((len(tracks), 3), np.nan)

    def k_all(self) -> np.ndarray:
        return np.stack([_intrinsics(self.focal_rel, size) for size in self.sizes])

    def k(self, v: int) -> np.ndarray:
        return _intrinsics(self.focal_rel, self.sizes[v])

    def active(self) -> np.ndarray:
        return self.use & self.registered[None, :]

    def triangulate(self, max_error: Optional[float] = None) -> None:
        """Triangulate every track from its trusted registered observations; drop bad observations
        (reprojection error above ``max_error``, default ``settings.max_reprojection_error``, a
        fraction of the longer side)."""
        s = self.settings
        max_error = s.max_reprojection_error if max_error is None else max_error
        k = self.k_all()
        for _ in range(2):
            mask = self.active()
            points = triangulate_batch(self.w2c, k, self.uv, mask)
            proj, z = project_batch(np.nan_to_num(points), self.w2c, k)
            err = np.linalg.norm(proj - self.uv, axis=-1)
            bad = mask & ((z <= 0) | ~np.isfinite(err) | (err > max_error * self.longer))
            if not bad.any():
                break
            self.use &= ~bad
        mask = self.active()
        points = triangulate_batch(self.w2c, k, self.uv, mask)
        centres = np.linalg.inv(self.w2c)[:, :3, 3]
        rays = np.nan_to_num(points)[:, None, :] - centres[None]
        rays /= np.maximum(np.linalg.norm(rays, axis=-1, keepdims=True), 1e-12)
        cos = np.einsum("tad,tbd->tab", rays, rays)
        cos = np.where(mask[:, :, None] & mask[:, None, :], cos, 1.0)
        angle = np.degrees(np.arccos(np.clip(cos.min(axis=(1, 2)), -1.0, 1.0)))
        points[(mask.sum(axis=1) < 2) | (angle < s.min_triangulation_angle_deg)] = np.nan
        self.points = points

    def adjust(self, refine_focal: bool, iterations: int = 50, max_error: Optional[float] = None) -> None:
        mask = self.active() & np.isfinite(self.points).all(axis=1)[:, None]
        keep = mask.sum(axis=1) >= 2
        if not keep.any():
            return
        w2c, f_rel = bundle_adjust(
            self.w2c, self.focal_rel, self.sizes, self.uv[keep], mask[keep], self.fixed, self.registered, refine_focal,
            max_nfev=iterations,
        )
        # Scale gauge: unit mean distance of the registered centres from the fixed view.
        centres = np.linalg.inv(w2c)[:, :3, 3]
        dist = np.linalg.norm(centres[self.registered] - centres[self.fixed], axis=1)
        scale = 1.0 / dist[dist > 0].mean() if (dist > 0).any() else 1.0
        w2c[:, :3, 3] *= scale
        self.w2c, self.focal_rel = w2c, f_rel
        self.triangulate(max_error)

    def register_pnp(self, v: int) -> bool:
        import pycolmap

        s = self.settings
        has = self.use[:, v] & np.isfinite(self.points).all(axis=1)
        if has.sum() < s.min_pnp_inliers:
            return False
        opts = pycolmap.AbsolutePoseEstimationOptions()
        opts.ransac.max_error = s.pnp_max_error * self.longer
        opts.ransac.random_seed = s.seed
        est = pycolmap.estimate_and_refine_absolute_pose(
            self.uv[has, v], self.points[has], _camera(self.focal_rel, self.sizes[v]), opts
        )
        if est is None or est["num_inliers"] < s.min_pnp_inliers:
            return False
        self.w2c[v] = _rigid_to_w2c(est["cam_from_world"])
        self.registered[v] = True
        return True

    def relative_from(self, a: int, v: int) -> Optional[np.ndarray]:
        """``w2c`` of ``v`` relative to ``a`` (unit baseline) from the essential matrix, or None."""
        if (a, v) in self.pair_pose:
            return self.pair_pose[(a, v)]
        if (v, a) in self.pair_pose:
            return np.linalg.inv(self.pair_pose[(v, a)])
        return None

    def _pose_from_partner(self, a: int, v: int) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rotation (world-to-camera) of ``v`` and the ray ``origin + s * direction`` of its centre."""
        rel = self.relative_from(a, v)  # x_v = R_rel x_a + t_rel
        rot = rel[:3, :3] @ self.w2c[a, :3, :3]
        c2w_a = np.linalg.inv(self.w2c[a])
        direction = c2w_a[:3, :3] @ (-rel[:3, :3].T @ rel[:3, 3])
        return rot, c2w_a[:3, 3], direction / np.linalg.norm(direction)

    def register_by_rays(self, v: int) -> bool:
        """Place ``v`` where the baseline directions of its relative poses to two registered views meet."""
        from scipy.spatial.transform import Rotation

        partners = [a for a in np.flatnonzero(self.registered) if self.relative_from(a, v) is not None]
        if len(partners) < 2:
            return False
        rotations, origins, directions = zip(*(self._pose_from_partner(a, v) for a in partners))
        lhs, rhs = np.zeros((3, 3)), np.zeros(3)
        for o, d in zip(origins, directions):
            proj = np.eye(3) - np.outer(d, d)
            lhs += proj
            rhs += proj @ o
        if np.linalg.cond(lhs) > 1e8:
            return False
        centre = np.linalg.solve(lhs, rhs)
        if any((centre - o) @ d <= 0 for o, d in zip(origins, directions)):
            return False
        rot = Rotation.from_matrix(np.stack(rotations)).mean().as_matrix()
        self.w2c[v] = np.eye(4)
        self.w2c[v, :3, :3] = rot
        self.w2c[v, :3, 3] = -rot @ centre
        self.registered[v] = True
        return True

    def register_by_scale_search(self, v: int) -> bool:
        """Place ``v`` from its relative pose to one registered view, the unknown baseline length found
        by a 1-D search: the length whose pose projects the most triangulated points onto keypoints of
        ``v`` with similar descriptors (guided matching). The matches found join the tracks."""
        from scipy.spatial import cKDTree

        s = self.settings
        finite = np.flatnonzero(np.isfinite(self.points).all(axis=1) & (self.track_kp[:, v] < 0))
        if len(finite) < s.min_guided_matches:
            return False
        keypoints_v = self.features[v].keypoints
        tree = cKDTree(keypoints_v)
        desc_v = np.concatenate([self.features[v].descriptors, np.zeros((1, self.features[v].descriptors.shape[1]), np.float32)])
        centres = np.linalg.inv(self.w2c[self.registered])[:, :3, 3]
        spread = np.linalg.norm(centres - centres.mean(axis=0), axis=1).max()
        points = self.points[finite]
        # Descriptors of each track in its registered views: (P, N, D), zeros where absent.
        dim = desc_v.shape[1]
        track_desc = np.zeros((len(finite), self.n, dim), dtype=np.float32)
        for u in np.flatnonzero(self.registered):
            has = self.use[finite, u]
            track_desc[has, u] = self.features[u].descriptors[self.track_kp[finite[has], u]]
        present = np.abs(track_desc).sum(axis=-1) > 0  # (P, N)
        best: Tuple[int, Optional[np.ndarray], np.ndarray, np.ndarray] = (0, None, np.zeros(0, int), np.zeros(0, int))
        radius = s.guided_radius * self.longer
        for a in np.flatnonzero(self.registered):
            if self.relative_from(a, v) is None:
                continue
            rot, origin, direction = self._pose_from_partner(a, v)
            for length in np.geomspace(0.02, 50.0, 200) * max(spread, 1e-9):
                w2c = np.eye(4)
                w2c[:3, :3] = rot
                w2c[:3, 3] = -rot @ (origin + length * direction)
                uv, z = project_batch(points, w2c[None], self.k(v)[None])
                uv, z = uv[:, 0], z[:, 0]
                front = np.flatnonzero((z > 0) & np.isfinite(uv).all(axis=1))
                if len(front) < s.min_guided_matches:
                    continue
                _, cand = tree.query(uv[front], k=4, distance_upper_bound=radius)  # (F, 4), len = missing
                # Descriptor distance of each candidate to the track's nearest registered descriptor.
                dots = np.einsum("fkd,fnd->fkn", desc_v[cand], track_desc[front])
                dist = np.sqrt(np.clip(2.0 - 2.0 * dots, 0.0, None))
                dist = np.where(present[front][:, None, :] & (cand < len(keypoints_v))[:, :, None], dist, np.inf).min(axis=2)
                pick = dist.argmin(axis=1)
                ok = dist[np.arange(len(front)), pick] <= s.guided_max_descriptor_distance
                kp = cand[np.arange(len(front)), pick][ok]
                kp, first = np.unique(kp, return_index=True)  # one track per keypoint
                if len(kp) > best[0]:
                    best = (len(kp), w2c, front[ok][first], kp)
        if best[0] < s.min_guided_matches or best[1] is None:
            return False
        for idx, kp in zip(best[2], best[3]):
            t = finite[idx]
            self.track_kp[t, v] = kp
            self.uv[t, v] = keypoints_v[kp]
            self.use[t, v] = True
        self.w2c[v] = best[1]
        self.registered[v] = True
        return True

    def run(self) -> None:
        if not self.pair_pose:
            return
        i, j = max(self.pair_pose, key=lambda p: self.pair_inliers[p])
        self.fixed = i
        self.registered[[i, j]] = True
        self.w2c[j] = self.pair_pose[(i, j)]  # already refined by the estimator's local optimization
        self.triangulate()
        while not self.registered.all():
            pending = [v for v in range(self.n) if not self.registered[v]]
            added = False
            for v in sorted(pending, key=lambda v: -int(self.use[:, v].sum())):
                if self.register_pnp(v) or self.register_by_rays(v) or self.register_by_scale_search(v):
                    added = True
                    break
            if not added:
                break
            self.triangulate()
            self.adjust(refine_focal=False, iterations=20)

    def polish(self, refine_focal: bool, rounds: int = 1) -> None:
        """Re-admit every track observation within ``settings.polish_max_error``, re-triangulate and
        bundle-adjust, ``rounds`` times.

        Observations are dropped while the model is still coarse (after the first pair, after each
        added view); many were right, and the poses they would have corrected stay off. Measured on the
        standard 3 views (``benchmarks/results/frontend_depth_bias.md`` and ``frontend_poses.md``, against
        no polish): fern's largest pair rotation error 0.78 -> 0.52 degrees, self-calibrated focal
        1.023 -> 1.017 x the calibrated one, dense depth within 5% on 6% -> 23% of the reference
        points; DTU scan24 4.0 -> 3.7 degrees, 10% -> 20%. Re-admitting at the looser pruning
        threshold (``max_reprojection_error``) instead moved fern's focal to 1.075 x.
        """
        for _ in range(rounds):
            self.use = self.track_kp >= 0
            self.triangulate(self.settings.polish_max_error)
            self.adjust(refine_focal=refine_focal, max_error=self.settings.polish_max_error)

    def model(self) -> SparseModel:
        mask = self.active() & np.isfinite(self.points).all(axis=1)[:, None]
        keep = mask.sum(axis=1) >= 2
        remap = -np.ones(len(keep), dtype=np.int64)
        remap[keep] = np.arange(keep.sum())
        t_idx, v_idx = np.nonzero(mask & keep[:, None])
        k = self.k_all()
        proj, _ = project_batch(np.nan_to_num(self.points), self.w2c, k)
        errors = np.linalg.norm(proj[t_idx, v_idx] - self.uv[t_idx, v_idx], axis=-1)
        c2w = np.stack([np.linalg.inv(m) if r else np.eye(4) for m, r in zip(self.w2c, self.registered)])
        return SparseModel(
            intrinsics=k,
            cam_to_world=c2w,
            registered=self.registered.copy(),
            points=self.points[keep].copy(),
            obs_point=remap[t_idx],
            obs_view=v_idx,
            obs_uv=self.uv[t_idx, v_idx],
            pair_inliers=dict(self.pair_inliers),
            reprojection_error_px=float(errors.mean()) if len(errors) else float("nan"),
            focal_relative=self.focal_rel,
        )


def reconstruct_sparse(
    features: Sequence[ImageFeatures],
    matches: Dict[Tuple[int, int], np.ndarray],
    image_sizes: np.ndarray,
    settings: Optional[SfmSettings] = None,
) -> SparseModel:
    """Poses, shared intrinsics and sparse points from features + putative matches of ``N`` views.

    Incremental (each pass): the pair with most a-contrario-significant essential-matrix inliers,
    triangulation, then each other view by absolute pose, or the rays of its relative poses to two
    registered views, or a guided 1-D baseline-length search from one; bundle adjustment after each
    step. Pass 1 runs at the focal guess; every registered pair is then re-matched along the epipolar
    lines of that model (guided matching). The final pass is started from several focal lengths
    (``focal_starts``; the given one alone when a focal is given); each reconstruction is polished
    (all observations re-admitted, re-triangulated and bundle-adjusted, with a free focal unless
    ``fix_focal``) and the one explaining most observations within ``focal_select_px`` is the model.

    Args:
        features: ``N`` :class:`ImageFeatures`.
        matches: ``{(i, j): (M, 2)}`` putative matches, ``i < j``.
        image_sizes: ``(N, 2)`` (width, height).

    Convention: views that could not be registered have ``registered=False`` and identity poses;
    a model in which nothing registers has ``registered`` all False.
    """
    from threadpoolctl import threadpool_limits

    # The problems are tiny (3x3 inverses, 13-column Jacobians): multi-threaded BLAS only adds
    # synchronization, which costs 100x when another process keeps the cores busy.
    with threadpool_limits(limits=1):
        return _reconstruct_sparse(features, matches, image_sizes, settings)


def _reconstruct_sparse(features, matches, image_sizes, settings) -> SparseModel:
    from sparsepose_method.frontend.features import (
        fundamental_from_poses,
        guided_matches,
    )

    quiet_pycolmap()
    settings = settings or SfmSettings()
    sizes = np.asarray(image_sizes, dtype=np.int64)
    longer = float(sizes.max())
    known = settings.focal is not None
    focal_rel = settings.focal / longer if known else settings.focal_guess

    first = _built(features, matches, sizes, settings, focal_rel)
    if first.registered.sum() < 2:
        return first.model()
    # Guided matching along the first model's epipolar lines: its fundamental matrices fit the data
    # whatever the focal guess, so one round serves every focal start below.
    guided = dict(matches)
    k_first = first.k_all()
    placed_pairs = [(i, j) for (i, j) in matches if first.registered[i] and first.registered[j]]

    def rematch(pair):
        i, j = pair
        fmat = fundamental_from_poses(k_first[i], first.w2c[i], k_first[j], first.w2c[j])
        return guided_matches(features[i], features[j], fmat, settings.guided_epipolar * longer, settings.guided_ratio)

    for (i, j), found in zip(placed_pairs, map_forked(rematch, placed_pairs, settings.start_workers)):
        if len(found) > len(matches[(i, j)]):
            guided[(i, j)] = found
    # With two views the focal is not observable: keep the guess rather than pick among starts.
    starts = [focal_rel] if known or first.registered.sum() < 3 else list(settings.focal_starts)
    best, best_key = None, None
    scored = []
    # The starts are independent: side by side in forked processes, the same models as one after another.
    inputs = (features, matches, guided, sizes, settings, int(first.registered.sum()))
    for model in map_forked(lambda start: _model_from_start(start, inputs), starts, settings.start_workers):
        key = (model.num_registered, observations_explained(model, settings.focal_select_px))
        scored.append((key[1], model))
        if best_key is None or key > best_key:
            best, best_key = model, key
    best.focal_starts = scored
    return best


def _built(features, matches, sizes, settings: SfmSettings, focal_rel: float) -> _Builder:
    """An incremental reconstruction run at ``focal_rel``: a build holds its focal; a free focal is
    left to the final polish."""
    builder = _Builder(features, matches, sizes, settings, focal_rel)
    builder.run()
    return builder


def _model_from_start(start: float, inputs: tuple) -> SparseModel:
    """One focal start's polished reconstruction (with the guided matches; with the putative ones where
    those register fewer views than the first pass did)."""
    features, matches, guided, sizes, settings, first_registered = inputs
    builder = _built(features, guided, sizes, settings, start)
    if builder.registered.sum() < first_registered:
        builder = _built(features, matches, sizes, settings, start)
    if builder.registered.sum() >= 3:
        builder.polish(refine_focal=not settings.fix_focal)
    return builder.model()


def triangulate_with_poses(
    features, matches, intrinsics: np.ndarray, cam_to_world: np.ndarray, max_epipolar_px: float = 2.0,
    max_reprojection_px: float = 2.0,
) -> Tuple[np.ndarray, List[Tuple[np.ndarray, np.ndarray]]]:
    """Triangulate pairwise matches with known cameras (two-view points, no track merging).

    Matches farther than ``max_epipolar_px`` from their epipolar lines are dropped; points behind a
    camera or reprojecting worse than ``max_reprojection_px`` too.

    Returns:
        points ``(M, 3)`` and, per view, ``(uv (K, 2), z (K,))`` of its observations of those points.
    """
    from sparsepose_method.frontend.features import (
        epipolar_distance,
        fundamental_from_poses,
    )

    n = len(features)
    w2c = np.linalg.inv(cam_to_world)
    per_view: List[List[Tuple[np.ndarray, np.ndarray]]] = [[] for _ in range(n)]
    all_points = []
    for (i, j), m in matches.items():
        if len(m) == 0:
            continue
        x1, x2 = features[i].keypoints[m[:, 0]], features[j].keypoints[m[:, 1]]
        fmat = fundamental_from_poses(intrinsics[i], w2c[i], intrinsics[j], w2c[j])
        d = epipolar_distance(fmat, x1, x2, pairwise=True)
        keep = d <= max_epipolar_px
        if keep.sum() == 0:
            continue
        uv = np.zeros((keep.sum(), 2, 2))
        uv[:, 0], uv[:, 1] = x1[keep], x2[keep]
        pair_w2c = w2c[[i, j]]
        pair_k = intrinsics[[i, j]]
        pts = triangulate_batch(pair_w2c, pair_k, uv, np.ones((keep.sum(), 2), dtype=bool))
        proj, z = project_batch(np.nan_to_num(pts), pair_w2c, pair_k)
        err = np.linalg.norm(proj - uv, axis=-1)
        good = np.isfinite(pts).all(1) & (z > 0).all(1) & (err <= max_reprojection_px).all(1)
        all_points.append(pts[good])
        per_view[i].append((uv[good, 0], z[good, 0]))
        per_view[j].append((uv[good, 1], z[good, 1]))
    points = np.concatenate(all_points) if all_points else np.zeros((0, 3))
    obs = [
        (np.concatenate([a for a, _ in v]) if v else np.zeros((0, 2)), np.concatenate([b for _, b in v]) if v else np.zeros(0))
        for v in per_view
    ]
    return points, obs


def reprojection_errors(model: SparseModel) -> np.ndarray:
    """``(O,)`` pixel reprojection errors of a model's observations."""
    if len(model.obs_point) == 0:
        return np.zeros(0)
    proj, _ = project_batch(model.points, np.linalg.inv(model.cam_to_world), model.intrinsics)
    return np.linalg.norm(proj[model.obs_point, model.obs_view] - model.obs_uv, axis=1)


def observations_explained(model: SparseModel, max_error_px: float) -> int:
    """How many of a model's observations it reprojects within ``max_error_px`` pixels: what ranks
    reconstructions of the same matches that differ in focal length or initialization."""
    return int((reprojection_errors(model) < max_error_px).sum())
