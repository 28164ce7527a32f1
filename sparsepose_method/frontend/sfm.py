"""Sparse-view structure from motion for the classical front end.

Built from pycolmap's robust estimators (essential matrix, absolute pose) and a scipy bundle
adjustment, for the few-view case incremental mappers handle badly: one shared pinhole camera
(focal length in units of the longer image side, principal point at the centre), several focal
initializations tried and the best-supported model kept, relaxed thresholds, and a rays-
intersection fallback that places a view from its relative poses to two registered views when it
shares too few tracks for absolute pose.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import combinations
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from sparsepose_method.frontend.features import ImageFeatures, quiet_pycolmap


@dataclass
class SfmSettings:
    """Options of :func:`reconstruct_sparse`."""

    focal_guess: float = 1.2
    """Initial focal length in units of the longer image side (COLMAP's default prior); bundle
    adjustment refines it once 3 views are registered and the reconstruction is redone from the
    refined value while it moves by more than 5%."""
    focal_search_range: Tuple[float, float] = (0.4, 4.0)
    """Focal lengths (relative to the longer side) searched by the focal profile."""
    focal_search_steps: int = 11
    """Log-spaced steps of the focal profile."""
    profile_max_tracks: int = 300
    """Tracks used by the focal profile (a random subset beyond this)."""
    focal_local_steps: int = 7
    """Steps of the local focal profile (x0.67 to x1.5 around the previous estimate) after guided matching."""
    guided_rounds: int = 2
    """Rounds of guided re-matching + local focal profile."""
    profile_max_nfev: int = 40
    """Cost evaluations of each fixed-focal bundle adjustment of the focal profile."""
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
    seed: int = 0
    """RANSAC random seed (results are reproducible)."""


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

    @property
    def num_registered(self) -> int:
        return int(self.registered.sum())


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
    from scipy.special import gammaln

    n, k = int(num_matches), int(num_inliers)
    if n <= 5 or k <= 5:
        return float("inf")
    width, height = size
    p = min(1.0, 2.0 * threshold_px * float(np.hypot(width, height)) / float(width * height))
    log_binom = lambda a, b: (gammaln(a + 1) - gammaln(b + 1) - gammaln(a - b + 1)) / np.log(10)  # noqa: E731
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


def triangulate_track(w2c: np.ndarray, k_inv: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Linear (DLT) triangulation of one point from ``V`` views.

    Args:
        w2c: ``(V, 4, 4)`` world-to-camera; k_inv: ``(V, 3, 3)``; uv: ``(V, 2)`` pixels.

    Returns:
        ``(3,)`` world point (may be behind a camera; callers check cheirality).
    """
    rays = np.einsum("vab,vb->va", k_inv, np.c_[uv, np.ones(len(uv))])
    rows = []
    for v in range(len(uv)):
        p = w2c[v, :3]
        x, y = rays[v, 0] / rays[v, 2], rays[v, 1] / rays[v, 2]
        rows.append(x * p[2] - p[0])
        rows.append(y * p[2] - p[1])
    _, _, vt = np.linalg.svd(np.asarray(rows))
    h = vt[-1]
    return h[:3] / h[3] if abs(h[3]) > 1e-12 else np.full(3, np.nan)


def _project(points: np.ndarray, w2c: np.ndarray, k: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    cam = points @ w2c[:3, :3].T + w2c[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = cam[:, :2] / cam[:, 2:3] * k[[0, 1], [0, 1]] + k[:2, 2]
    return uv, cam[:, 2]


# ------------------------------------------------------------------------------- bundle adjustment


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
    rays = np.einsum("nab,tnb->tna", kinv, homo)
    x = rays[..., 0:1] / rays[..., 2:3]
    y = rays[..., 1:2] / rays[..., 2:3]
    proj = w2c[:, :3, :]  # (N, 3, 4)
    rows = np.stack([x * proj[None, :, 2] - proj[None, :, 0], y * proj[None, :, 2] - proj[None, :, 1]], axis=2)
    rows = rows * mask[:, :, None, None]
    a = rows.reshape(t_count, 2 * n, 4)
    # Inhomogeneous DLT (X_w = 1) via the 3x3 normal equations: a batched solve is ~10x faster than
    # a batched SVD; points at infinity (singular systems) are rejected by the callers anyway.
    lhs = np.einsum("tra,trb->tab", a[..., :3], a[..., :3])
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
    max_nfev: int = 200,
    return_cost: bool = False,
):
    r"""Structure-less robust bundle adjustment of poses and the shared focal length.

    The points are eliminated: for the current cameras each track is re-triangulated linearly and
    the residuals are its reprojection errors, so only :math:`6 (V - 1) + 1` parameters are solved
    for (scipy trust-region, soft-L1 loss on pixels). Minimizes
    :math:`\sum_{t, v} \rho(\| \pi(K, R_v X_t(R, t, K) + t_v) - u_{tv} \|^2)`.

    Args:
        w2c: ``(N, 4, 4)`` world-to-camera.
        focal_rel: focal / longer side; sizes ``(N, 2)`` (width, height).
        uv: ``(T, N, 2)``; mask ``(T, N)`` observations used.
        fixed_view: pose held fixed (gauge); moving: ``(N,)`` bool poses that are optimized.

    Returns:
        ``(w2c, focal_rel)``, plus the final robust cost when ``return_cost``.
    """
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    views = [v for v in np.flatnonzero(moving) if v != fixed_view]
    longer = sizes.max(axis=1).astype(np.float64)

    def cams_from(x):
        f_rel = float(np.exp(x[0])) if refine_focal else focal_rel
        out = w2c.copy()
        for i, v in enumerate(views):
            out[v, :3, :3] = Rotation.from_rotvec(x[1 + 6 * i : 4 + 6 * i]).as_matrix()
            out[v, :3, 3] = x[4 + 6 * i : 7 + 6 * i]
        k = np.stack([_intrinsics(f_rel, size) for size in sizes])
        return out, f_rel, k

    obs = np.nonzero(mask)

    def residuals(x):
        cams, _, k = cams_from(x)
        points = refine_points(triangulate_batch(cams, k, uv, mask), cams, k, uv, mask)
        proj, z = project_batch(np.nan_to_num(points), cams, k)
        res = proj[obs] - uv[obs]
        res[~np.isfinite(res)] = 1e3
        res[z[obs] <= 0] = 1e3
        return res.ravel()

    x0 = np.concatenate(
        [[np.log(focal_rel)]] + [np.r_[Rotation.from_matrix(w2c[v, :3, :3]).as_rotvec(), w2c[v, :3, 3]] for v in views]
    )
    if len(obs[0]) == 0:
        return (w2c, focal_rel, 0.0) if return_cost else (w2c, focal_rel)
    result = least_squares(residuals, x0, loss="soft_l1", f_scale=loss_scale_px, method="trf", max_nfev=max_nfev)
    cams, f_rel, _ = cams_from(result.x)
    return (cams, f_rel, float(result.cost)) if return_cost else (cams, f_rel)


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
            opts = pycolmap.RANSACOptions(max_error=settings.ransac_max_error * self.longer, random_seed=settings.seed)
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

    def triangulate(self) -> None:
        """Triangulate every track from its trusted registered observations; drop bad observations."""
        s = self.settings
        k = self.k_all()
        for _ in range(2):
            mask = self.active()
            points = triangulate_batch(self.w2c, k, self.uv, mask)
            proj, z = project_batch(np.nan_to_num(points), self.w2c, k)
            err = np.linalg.norm(proj - self.uv, axis=-1)
            bad = mask & ((z <= 0) | ~np.isfinite(err) | (err > s.max_reprojection_error * self.longer))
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

    def adjust(self, refine_focal: bool) -> None:
        mask = self.active() & np.isfinite(self.points).all(axis=1)[:, None]
        keep = mask.sum(axis=1) >= 2
        if not keep.any():
            return
        w2c, f_rel = bundle_adjust(
            self.w2c, self.focal_rel, self.sizes, self.uv[keep], mask[keep], self.fixed, self.registered, refine_focal
        )
        # Scale gauge: unit mean distance of the registered centres from the fixed view.
        centres = np.linalg.inv(w2c)[:, :3, 3]
        dist = np.linalg.norm(centres[self.registered] - centres[self.fixed], axis=1)
        scale = 1.0 / dist[dist > 0].mean() if (dist > 0).any() else 1.0
        w2c[:, :3, 3] *= scale
        self.w2c, self.focal_rel = w2c, f_rel
        self.triangulate()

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
        tree = cKDTree(self.features[v].keypoints)
        desc_v = self.features[v].descriptors
        centres = np.linalg.inv(self.w2c[self.registered])[:, :3, 3]
        spread = np.linalg.norm(centres - centres.mean(axis=0), axis=1).max()
        points = self.points[finite]
        track_desc = [
            np.stack([self.features[u].descriptors[self.track_kp[t, u]] for u in np.flatnonzero(self.use[t] & self.registered)])
            for t in finite
        ]
        best: Tuple[int, Optional[np.ndarray], Dict[int, int]] = (0, None, {})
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
                front = np.flatnonzero(z > 0)
                if len(front) < s.min_guided_matches:
                    continue
                found: Dict[int, int] = {}
                taken = set()
                for idx, near in zip(front, tree.query_ball_point(uv[front], s.guided_radius * self.longer)):
                    if not near:
                        continue
                    dist = np.linalg.norm(desc_v[near][:, None, :] - track_desc[idx][None], axis=-1).min(axis=1)
                    j = int(np.argmin(dist))
                    if dist[j] <= s.guided_max_descriptor_distance and near[j] not in taken:
                        found[idx] = near[j]
                        taken.add(near[j])
                if len(found) > best[0]:
                    best = (len(found), w2c, found)
        if best[0] < s.min_guided_matches or best[1] is None:
            return False
        for idx, kp in best[2].items():
            t = finite[idx]
            self.track_kp[t, v] = kp
            self.uv[t, v] = self.features[v].keypoints[kp]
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
        self.w2c[j] = self.pair_pose[(i, j)]
        self.triangulate()
        self.adjust(refine_focal=False)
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
            self.adjust(refine_focal=False)
        if not self.settings.fix_focal and self.registered.sum() >= 3:
            self.adjust(refine_focal=True)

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
    lines of that model (guided matching), the shared focal is found by a 1-D profile of the
    reprojection cost (when not given and >= 3 views registered), and a final pass at that focal,
    with free-focal bundle adjustment, gives the model.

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
    import dataclasses

    from sparsepose_method.frontend.features import fundamental_from_poses, guided_matches

    quiet_pycolmap()
    settings = settings or SfmSettings()
    sizes = np.asarray(image_sizes, dtype=np.int64)
    longer = float(sizes.max())
    known = settings.focal is not None
    focal_rel = settings.focal / longer if known else settings.focal_guess
    fixed = dataclasses.replace(settings, fix_focal=True)

    def build(match_set, f_rel, cfg) -> _Builder:
        builder = _Builder(features, match_set, sizes, cfg, f_rel)
        builder.run()
        return builder

    first = build(matches, focal_rel, fixed)
    if first.registered.sum() < 2:
        return first.model()

    def rematch(builder: _Builder) -> Dict[Tuple[int, int], np.ndarray]:
        """Guided re-matching of every registered pair along the epipolar lines of ``builder``."""
        out = dict(matches)
        k = builder.k_all()
        for (i, j) in matches:
            if builder.registered[i] and builder.registered[j]:
                fmat = fundamental_from_poses(k[i], builder.w2c[i], k[j], builder.w2c[j])
                found = guided_matches(features[i], features[j], fmat, settings.guided_epipolar * longer, settings.guided_ratio)
                if len(found) > len(matches[(i, j)]):
                    out[(i, j)] = found
        return out

    current = first
    if not known and first.registered.sum() >= 3:
        focal_rel = _focal_profile(first, settings)
        current = build(matches, focal_rel, fixed)
    for _ in range(max(1, settings.guided_rounds)):
        guided = rematch(current)
        candidate = build(guided, focal_rel, fixed)
        if candidate.registered.sum() < current.registered.sum():
            break
        current = candidate
        if known or current.registered.sum() < 3:
            break
        new_focal = _focal_profile(current, settings, around=focal_rel)
        moved = abs(np.log(new_focal / focal_rel))
        focal_rel = new_focal
        if moved < np.log(1.02):
            break
    final = build(guided if current is not first else matches, focal_rel, settings)
    if (final.registered.sum(), final.active().sum()) < (current.registered.sum(), 0):
        final = current
    return final.model()


def _focal_profile(builder: "_Builder", settings: SfmSettings, around: Optional[float] = None) -> float:
    """Focal (relative) minimizing the robust reprojection cost of a fixed set of observations over
    a log grid, each point of the profile a fixed-focal structure-less BA warm-started from the
    previous one; the minimum is refined by a parabola in log focal.

    Free-focal bundle adjustment from a wrong initial focal stalls in the long, curved valley that
    focal and poses form for few views, so the 1-D profile is searched explicitly.
    """
    mask = builder.active() & np.isfinite(builder.points).all(axis=1)[:, None]
    keep = mask.sum(axis=1) >= 2
    if keep.sum() < 8:
        return builder.focal_rel
    uv, mask = builder.uv[keep], mask[keep]
    if len(uv) > settings.profile_max_tracks:
        pick = np.random.default_rng(settings.seed).choice(len(uv), settings.profile_max_tracks, replace=False)
        uv, mask = uv[pick], mask[pick]
    if around is None:
        grid = np.geomspace(settings.focal_search_range[0], settings.focal_search_range[1], settings.focal_search_steps)
    else:  # a local profile around an earlier estimate
        grid = around * np.geomspace(1 / 1.5, 1.5, settings.focal_local_steps)
    start = int(np.argmin(np.abs(np.log(grid / builder.focal_rel))))
    costs = np.full(len(grid), np.inf)
    for order in (range(start, len(grid)), range(start - 1, -1, -1)):
        w2c = builder.w2c.copy()
        for g in order:
            w2c, _, cost = bundle_adjust(
                w2c, grid[g], builder.sizes, uv, mask, builder.fixed, builder.registered, False,
                loss_scale_px=1.0, max_nfev=settings.profile_max_nfev, return_cost=True,
            )
            costs[g] = cost
    best = int(np.argmin(costs))
    log_grid = np.log(grid)
    if 0 < best < len(grid) - 1 and np.isfinite(costs[best - 1 : best + 2]).all():
        c0, c1, c2 = costs[best - 1 : best + 2]
        denom = c0 - 2 * c1 + c2
        if denom > 0:
            step = log_grid[best + 1] - log_grid[best]
            return float(np.exp(log_grid[best] + np.clip(0.5 * (c0 - c2) / denom, -0.5, 0.5) * step))
    return float(grid[best])
