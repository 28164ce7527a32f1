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

    focal_guesses: Tuple[float, ...] = (0.8, 1.4, 2.4)
    """Initial focal lengths tried, in units of the longer image side; the best-supported model wins."""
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


def bundle_adjust(
    w2c: np.ndarray,
    focal_rel: float,
    sizes: np.ndarray,
    points: np.ndarray,
    obs_point: np.ndarray,
    obs_view: np.ndarray,
    obs_uv: np.ndarray,
    fixed_view: int,
    refine_focal: bool,
    loss_scale_px: float = 1.0,
    max_nfev: int = 60,
) -> Tuple[np.ndarray, float, np.ndarray]:
    r"""Robust (Cauchy) bundle adjustment of poses, points and optionally the shared focal.

    Minimizes :math:`\sum_o \rho(\| \pi(K_v, R_v X_p + t_v) - u_o \|^2)` with scipy's sparse
    trust-region solver. The pose of ``fixed_view`` is held (gauge); the scale gauge is left to the
    solver's damping, the result is rescaled by the caller.

    Args:
        w2c: ``(N, 4, 4)``; only views with observations move.
        sizes: ``(N, 2)`` (width, height); focal ``= focal_rel * max(width, height)``.
        points: ``(M, 3)``; obs_point/obs_view ``(O,)``; obs_uv ``(O, 2)``.

    Returns:
        ``(w2c (N, 4, 4), focal_rel, points (M, 3))``.
    """
    from scipy.optimize import least_squares
    from scipy.sparse import lil_matrix
    from scipy.spatial.transform import Rotation

    views = sorted(set(obs_view.tolist()) - {fixed_view})
    slot = {v: i for i, v in enumerate(views)}
    n_cam, n_pts = len(views), len(points)
    longer = sizes.max(axis=1).astype(np.float64)
    centres = sizes / 2.0
    x0 = np.concatenate(
        [
            [np.log(focal_rel)],
            np.concatenate(
                [np.r_[Rotation.from_matrix(w2c[v, :3, :3]).as_rotvec(), w2c[v, :3, 3]] for v in views]
            )
            if views
            else np.zeros(0),
            points.ravel(),
        ]
    )
    cam_of_obs = np.array([slot.get(v, -1) for v in obs_view])

    def unpack(x):
        f_rel = np.exp(x[0]) if refine_focal else focal_rel
        cams = x[1 : 1 + 6 * n_cam].reshape(n_cam, 6)
        pts = x[1 + 6 * n_cam :].reshape(n_pts, 3)
        return f_rel, cams, pts

    def residuals(x):
        f_rel, cams, pts = unpack(x)
        rot = np.tile(w2c[fixed_view, :3, :3], (len(obs_view), 1, 1))
        trans = np.tile(w2c[fixed_view, :3, 3], (len(obs_view), 1))
        moving = cam_of_obs >= 0
        if moving.any():
            rot[moving] = Rotation.from_rotvec(cams[cam_of_obs[moving], :3]).as_matrix()
            trans[moving] = cams[cam_of_obs[moving], 3:]
        pc = np.einsum("oab,ob->oa", rot, pts[obs_point]) + trans
        z = np.where(np.abs(pc[:, 2]) < 1e-9, 1e-9, pc[:, 2])
        f = f_rel * longer[obs_view]
        uv = pc[:, :2] / z[:, None] * f[:, None] + centres[obs_view]
        return (uv - obs_uv).ravel()

    sparsity = lil_matrix((2 * len(obs_view), len(x0)), dtype=np.int8)
    rows = np.arange(len(obs_view))
    for r in (0, 1):
        if refine_focal:
            sparsity[2 * rows + r, 0] = 1
        for c in range(6):
            m = cam_of_obs >= 0
            sparsity[2 * rows[m] + r, 1 + 6 * cam_of_obs[m] + c] = 1
        for c in range(3):
            sparsity[2 * rows + r, 1 + 6 * n_cam + 3 * obs_point + c] = 1
    result = least_squares(
        residuals, x0, jac_sparsity=sparsity, loss="cauchy", f_scale=loss_scale_px, method="trf",
        x_scale="jac", max_nfev=max_nfev, xtol=1e-10, ftol=1e-8,
    )
    f_rel, cams, pts = unpack(result.x)
    out = w2c.copy()
    for v, i in slot.items():
        out[v, :3, :3] = Rotation.from_rotvec(cams[i, :3]).as_matrix()
        out[v, :3, 3] = cams[i, 3:]
    return out, float(f_rel), pts


# ------------------------------------------------------------------------------------ reconstruction


class _Builder:
    """Incremental 3-or-more-view reconstruction at one focal initialization."""

    def __init__(self, features, matches, sizes, settings: SfmSettings, focal_rel: float):
        self.features, self.sizes, self.settings = features, np.asarray(sizes), settings
        self.n = len(features)
        self.focal_rel = focal_rel
        self.longer = float(self.sizes.max())
        self.w2c = np.tile(np.eye(4), (self.n, 1, 1))
        self.registered = np.zeros(self.n, dtype=bool)
        self.pair_inliers: Dict[Tuple[int, int], int] = {}
        self.pair_pose: Dict[Tuple[int, int], np.ndarray] = {}
        inlier_matches = {}
        import pycolmap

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
            mask = np.asarray(est["inlier_mask"], dtype=bool)
            inlier_matches[(i, j)] = m[mask]
            self.pair_inliers[(i, j)] = int(mask.sum())
            self.pair_pose[(i, j)] = _rigid_to_w2c(est["cam2_from_cam1"])
        self.tracks = _tracks_from_matches(self.n, inlier_matches, [len(f.keypoints) for f in features])
        self.track_point = np.full((len(self.tracks), 3), np.nan)

    def k(self, v: int) -> np.ndarray:
        return _intrinsics(self.focal_rel, self.sizes[v])

    def uv(self, v: int, kp: int) -> np.ndarray:
        return self.features[v].keypoints[kp]

    def triangulate(self) -> None:
        s = self.settings
        for t, track in enumerate(self.tracks):
            views = [v for v in track if self.registered[v]]
            if len(views) < 2:
                self.track_point[t] = np.nan
                continue
            uv = np.array([self.uv(v, track[v]) for v in views])
            kinv = np.stack([np.linalg.inv(self.k(v)) for v in views])
            x = triangulate_track(self.w2c[views], kinv, uv)
            ok = np.isfinite(x).all()
            if ok:
                centres = np.stack([np.linalg.inv(self.w2c[v])[:3, 3] for v in views])
                rays = x - centres
                rays /= np.linalg.norm(rays, axis=1, keepdims=True)
                cos = np.clip(rays @ rays.T, -1, 1)
                angle = np.degrees(np.arccos(cos.min()))
                ok = angle >= s.min_triangulation_angle_deg
                for v, u in zip(views, uv):
                    proj, z = _project(x[None], self.w2c[v], self.k(v))
                    ok = ok and z[0] > 0 and np.linalg.norm(proj[0] - u) <= s.max_reprojection_error * self.longer * 2
            self.track_point[t] = x if ok else np.nan

    def observations(self):
        pts, pid, vid, uv = [], [], [], []
        for t, track in enumerate(self.tracks):
            if not np.isfinite(self.track_point[t]).all():
                continue
            for v, kp in track.items():
                if self.registered[v]:
                    pid.append(t)
                    vid.append(v)
                    uv.append(self.uv(v, kp))
        return np.array(pid, dtype=np.int64), np.array(vid, dtype=np.int64), np.array(uv, dtype=np.float64).reshape(-1, 2)

    def adjust(self, fixed_view: int, refine_focal: bool) -> None:
        pid, vid, uv = self.observations()
        if len(pid) == 0:
            return
        used = np.unique(pid)
        remap = -np.ones(len(self.tracks), dtype=np.int64)
        remap[used] = np.arange(len(used))
        w2c, f_rel, pts = bundle_adjust(
            self.w2c, self.focal_rel, self.sizes, self.track_point[used], remap[pid], vid, uv, fixed_view, refine_focal
        )
        # Fix the scale gauge: unit mean distance of registered centres from the fixed view.
        centres = np.stack([np.linalg.inv(m)[:3, 3] for m in w2c])
        ref = centres[fixed_view]
        dist = np.linalg.norm(centres[self.registered] - ref, axis=1)
        scale = 1.0 / dist[dist > 0].mean() if (dist > 0).any() else 1.0
        self.w2c = w2c
        self.w2c[:, :3, 3] *= scale
        self.track_point[used] = pts * scale
        self.focal_rel = f_rel
        # Drop observations that still disagree (whole points if fewer than 2 good views remain).
        limit = self.settings.max_reprojection_error * self.longer
        for t in used:
            x = self.track_point[t]
            good = {}
            for v, kp in self.tracks[t].items():
                if not self.registered[v]:
                    good[v] = kp
                    continue
                proj, z = _project(x[None], self.w2c[v], self.k(v))
                if z[0] > 0 and np.linalg.norm(proj[0] - self.uv(v, kp)) <= limit:
                    good[v] = kp
            self.tracks[t] = good
            if sum(self.registered[v] for v in good) < 2:
                self.track_point[t] = np.nan

    def register_pnp(self, v: int) -> bool:
        import pycolmap

        s = self.settings
        uv, xyz = [], []
        for t, track in enumerate(self.tracks):
            if v in track and np.isfinite(self.track_point[t]).all():
                uv.append(self.uv(v, track[v]))
                xyz.append(self.track_point[t])
        if len(uv) < s.min_pnp_inliers:
            return False
        opts = pycolmap.AbsolutePoseEstimationOptions()
        opts.ransac.max_error = s.pnp_max_error * self.longer
        opts.ransac.random_seed = s.seed
        est = pycolmap.estimate_and_refine_absolute_pose(
            np.asarray(uv), np.asarray(xyz), _camera(self.focal_rel, self.sizes[v]), opts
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

    def register_by_rays(self, v: int) -> bool:
        """Place ``v`` where the baseline directions of its relative poses to two registered views meet."""
        partners = [a for a in np.flatnonzero(self.registered) if self.relative_from(a, v) is not None]
        if len(partners) < 2:
            return False
        from scipy.spatial.transform import Rotation

        rotations, origins, directions = [], [], []
        for a in partners:
            rel = self.relative_from(a, v)  # x_v = R_rel x_a + t_rel
            r_v = rel[:3, :3] @ self.w2c[a, :3, :3]
            rotations.append(r_v)
            c2w_a = np.linalg.inv(self.w2c[a])
            centre_in_a = -rel[:3, :3].T @ rel[:3, 3]
            origins.append(c2w_a[:3, 3])
            directions.append(c2w_a[:3, :3] @ centre_in_a / np.linalg.norm(centre_in_a))
        # Least-squares point closest to all rays.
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

    def run(self) -> None:
        s = self.settings
        if not self.pair_pose:
            return
        i, j = max(self.pair_pose, key=lambda p: self.pair_inliers[p])
        self.fixed = i
        self.registered[[i, j]] = True
        self.w2c[j] = self.pair_pose[(i, j)]
        self.triangulate()
        self.adjust(fixed_view=i, refine_focal=False)
        self.triangulate()
        while not self.registered.all():
            pending = [v for v in range(self.n) if not self.registered[v]]
            added = False
            for v in sorted(pending, key=lambda v: -sum(v in t for t in self.tracks)):
                if self.register_pnp(v) or self.register_by_rays(v):
                    added = True
                    break
            if not added:
                break
            self.triangulate()
            self.adjust(fixed_view=i, refine_focal=False)
            self.triangulate()
        refine = not s.fix_focal and self.registered.sum() >= 3
        for _ in range(2):
            self.adjust(fixed_view=i, refine_focal=refine)
            self.triangulate()

    def model(self) -> SparseModel:
        pid, vid, uv = self.observations()
        used = np.unique(pid)
        remap = -np.ones(len(self.tracks), dtype=np.int64)
        remap[used] = np.arange(len(used))
        errors = []
        for p, v, u in zip(pid, vid, uv):
            proj, _ = _project(self.track_point[p][None], self.w2c[v], self.k(v))
            errors.append(np.linalg.norm(proj[0] - u))
        c2w = np.stack([np.linalg.inv(m) if r else np.eye(4) for m, r in zip(self.w2c, self.registered)])
        return SparseModel(
            intrinsics=np.stack([self.k(v) for v in range(self.n)]),
            cam_to_world=c2w,
            registered=self.registered.copy(),
            points=self.track_point[used].copy(),
            obs_point=remap[pid],
            obs_view=vid,
            obs_uv=uv,
            pair_inliers=dict(self.pair_inliers),
            reprojection_error_px=float(np.mean(errors)) if errors else float("nan"),
            focal_relative=self.focal_rel,
        )


def reconstruct_sparse(
    features: Sequence[ImageFeatures],
    matches: Dict[Tuple[int, int], np.ndarray],
    image_sizes: np.ndarray,
    settings: Optional[SfmSettings] = None,
) -> SparseModel:
    """Poses, shared intrinsics and sparse points from features + putative matches of ``N`` views.

    Each focal initialization is reconstructed incrementally (best essential-matrix pair, triangulate,
    absolute pose or rays fallback for the rest, bundle adjustment, focal refined once >= 3 views);
    the model with most registered views, then most supported observations, is returned.

    Args:
        features: ``N`` :class:`ImageFeatures`.
        matches: ``{(i, j): (M, 2)}`` putative matches, ``i < j``.
        image_sizes: ``(N, 2)`` (width, height).

    Convention: views that could not be registered have ``registered=False`` and identity poses;
    a model in which nothing registers has ``registered`` all False.
    """
    quiet_pycolmap()
    settings = settings or SfmSettings()
    sizes = np.asarray(image_sizes, dtype=np.int64)
    longer = float(sizes.max())
    guesses = [settings.focal / longer] if settings.focal else list(settings.focal_guesses)
    best: Optional[SparseModel] = None
    for guess in guesses:
        builder = _Builder(features, matches, sizes, settings, guess)
        builder.run()
        model = builder.model()
        key = (model.num_registered, len(model.obs_point), -model.reprojection_error_px)
        if best is None or key > (best.num_registered, len(best.obs_point), -best.reprojection_error_px):
            best = model
    assert best is not None
    return best
