"""The front-end interface: image files -> :class:`ScenePrior`, with backends and a cache.

Backends:
- ``classical``: SIFT + sparse-view SfM (:mod:`.sfm`) + plane-sweep depth (:mod:`.dense`); views that
  matching cannot place are placed from object silhouettes when the photos allow (:mod:`.object_centric`).
- ``mast3r``: MASt3R-SfM when the ``mast3r`` package and a checkpoint are available (:mod:`.mast3r`).
- ``given``: poses and intrinsics from a posed dataset (scene_readers); depth etc. still estimated.
- ``auto``: ``mast3r`` if available, else ``classical`` (it says which).
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Literal, Optional, Sequence, Tuple

import numpy as np

from sparsepose_method.errors import SparsePoseInputError
from sparsepose_method.frontend.bounds import near_far_from_points
from sparsepose_method.frontend.dense import DenseSettings, estimate_dense_depths, fuse_point_cloud
from sparsepose_method.frontend.features import epipolar_distance, extract_sift, fundamental_from_poses, match_all_pairs
from sparsepose_method.frontend.images import check_input_images, to_gray
from sparsepose_method.frontend.object_centric import ObjectCentricSettings, register_object_centric
from sparsepose_method.frontend.scene_prior import ScenePrior, load_prior, prior_matches, save_prior, settings_hash
from sparsepose_method.frontend.sfm import (
    SfmSettings,
    observations_explained,
    project_batch,
    reconstruct_sparse,
    triangulate_batch,
)

Backend = Literal["auto", "classical", "mast3r", "given"]
Progress = Callable[[str], None]


@dataclass
class FrontendSettings:
    """Everything that changes a prior (all of it is part of the cache key)."""

    backend: Backend = "auto"
    """auto (mast3r when installed with a checkpoint, else classical), classical, mast3r or given."""
    max_features: int = 8192
    """SIFT features per image."""
    sift_peak_threshold: float = 0.004
    """SIFT detection threshold (COLMAP default 0.0067; lower finds more on low-contrast objects)."""
    match_ratio: float = 0.85
    """Lowe ratio for mutual nearest-neighbour matching."""
    sfm: SfmSettings = field(default_factory=SfmSettings)
    """Sparse-view SfM options (classical backend)."""
    exif_focal: Literal["fix", "refine", "ignore"] = "fix"
    """classical backend, when no focal is given (sfm.focal): use the focal length the photos' EXIF
    records (all photos must agree within 1%): fix holds it in bundle adjustment, refine only starts from
    it, ignore self-calibrates. fix, because three views constrain the focal weakly (the data's own
    optimum is 0.83 x the calibrated focal on DTU scan24); fern held at its calibrated focal: depth within
    5% on 50% of the reference points, self-calibrated 23%."""
    exif_focal_min_fit: float = 0.75
    """The EXIF focal is kept only if its reconstruction reprojects at least this fraction as many
    observations within sfm.focal_select_px as the self-calibrated one; otherwise the self-calibrated
    model is used, with a message. For EXIF that no longer fits (cropped or edited photos) and for
    narrow fields of view where a fixed focal lands in a wrong solution (DTU scan24 at its calibrated focal
    as 74 mm EXIF: 166 degrees off without this check; fern passes it)."""
    dense: DenseSettings = field(default_factory=DenseSettings)
    """Plane-sweep depth options."""
    object_centric_fallback: bool = True
    """classical backend: when feature matching places at most one pair of views and every photo shows
    one whole object on a clean background, place all views from their silhouettes (orbit prior:
    upright cameras looking at the object centre), anchored by a feature-matched pair if any."""
    object_centric: ObjectCentricSettings = field(default_factory=ObjectCentricSettings)
    """Options of the object-centric fallback."""
    fusion_min_confidence: float = 0.5
    """Depth pixels below this confidence are left out of the fused cloud."""
    near_far_margin: float = 0.05
    """Margin xi of the near/far bounds (paper eqs. 9-10)."""
    allow_partial: bool = False
    """Keep going when some views cannot be registered (they are listed as unregistered) instead of failing."""
    given_poses: Optional[str] = None
    """given backend: posed dataset folder (LLFF, Blender, transforms.json, COLMAP, DTU, Middlebury) whose
    cameras are used, matched by image file name; default: the image folder or its parent."""
    mast3r_checkpoint: Optional[str] = None
    """mast3r backend: path of a local MASt3R checkpoint (.pth); nothing is ever downloaded."""
    mast3r_device: str = "cuda"
    """mast3r backend: torch device."""

    def to_dict(self) -> Dict[str, object]:
        return dataclasses.asdict(self)


def _say(progress: Optional[Progress], message: str) -> None:
    if progress is not None:
        progress(message)


def resolve_backend(settings: FrontendSettings, progress: Optional[Progress] = None) -> str:
    """The backend that will run: ``auto`` becomes ``mast3r`` when usable, else ``classical`` (printed)."""
    from sparsepose_method.frontend.mast3r import mast3r_available

    if settings.backend != "auto":
        return settings.backend
    usable, why = mast3r_available(settings.mast3r_checkpoint)
    chosen = "mast3r" if usable else "classical"
    _say(progress, f"front end: backend auto -> {chosen}" + ("" if usable else f" ({why})"))
    return chosen


# ------------------------------------------------------------------------------ shared prior assembly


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
    quality: Optional[Dict[str, object]] = None,
) -> ScenePrior:
    """Dense depth (unless given), fused cloud, normalization and near/far -> :class:`ScenePrior`."""
    sizes = np.array([(img.shape[1], img.shape[0]) for img in images])
    if depths is None:
        _say(progress, f"front end: dense depth for {len(images)} views (plane sweep)")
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
    seconds["fusion"] = time.perf_counter() - t0
    _say(progress, f"front end: fused cloud of {len(points_n)} points")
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
    )


# ---------------------------------------------------------------------------------------- backends


def _features_and_matches(images, settings: FrontendSettings, seconds: Dict[str, float], progress):
    t0 = time.perf_counter()
    grays = [to_gray(i) for i in images]
    features = extract_sift(grays, settings.max_features, settings.sift_peak_threshold)
    _say(progress, "front end: SIFT " + ", ".join(str(len(f.keypoints)) for f in features) + " keypoints")
    matches = match_all_pairs(features, settings.match_ratio)
    seconds["features"] = time.perf_counter() - t0
    return features, matches


def _focal_settings(paths, sizes: np.ndarray, settings: FrontendSettings, progress) -> Tuple[SfmSettings, str]:
    """The SfM options with the focal the photos' EXIF records (per ``settings.exif_focal``), and a
    phrase saying where the focal comes from (kept in the prior's quality record)."""
    from sparsepose_method.frontend.exif import shared_exif_focal

    if settings.sfm.focal is not None:
        return settings.sfm, f"given ({settings.sfm.focal:g} px, {'fixed' if settings.sfm.fix_focal else 'refined'})"
    if settings.exif_focal == "ignore":
        return settings.sfm, "self-calibrated (EXIF ignored)"
    found, message = shared_exif_focal(paths)
    if found is None:
        _say(progress, f"front end: {message}; self-calibrating the focal length")
        return settings.sfm, "self-calibrated"
    fixed = settings.exif_focal == "fix"
    _say(progress, f"front end: {message}, {'held fixed' if fixed else 'refined'}")
    sfm = dataclasses.replace(settings.sfm, focal=found.relative * float(sizes.max()), fix_focal=fixed)
    return sfm, f"EXIF {found.source}, {'fixed' if fixed else 'refined'}"


def _check_exif_focal(model, focal_source: str, features, matches, sizes, settings: FrontendSettings, progress):
    """The EXIF-focal model, or the self-calibrated one where the EXIF focal fits the matches clearly
    worse (``settings.exif_focal_min_fit``), with the phrase saying which focal was used."""
    free = reconstruct_sparse(features, matches, sizes, settings.sfm)
    px = settings.sfm.focal_select_px
    fit, fit_free = observations_explained(model, px), observations_explained(free, px)
    if free.num_registered <= model.num_registered and fit >= settings.exif_focal_min_fit * fit_free:
        return model, focal_source
    share = fit / max(fit_free, 1)
    _say(progress, f"front end: at the EXIF focal the reconstruction reprojects {share:.0%} as many observations "
         f"within {px:g} px as self-calibrated (focal {free.focal_relative:.3f} x longer side); cropped or edited "
         "photos? Using the self-calibrated focal")
    return free, f"self-calibrated ({focal_source} explained {share:.0%} as many observations)"


def _classical(paths, images, hashes, settings: FrontendSettings, progress, seconds: Dict[str, float]) -> ScenePrior:
    t_start = time.perf_counter() - seconds.get("load", 0.0)
    features, matches = _features_and_matches(images, settings, seconds, progress)
    sizes = np.array([(img.shape[1], img.shape[0]) for img in images])
    sfm, focal_source = _focal_settings(paths, sizes, settings, progress)
    t0 = time.perf_counter()
    model = reconstruct_sparse(features, matches, sizes, sfm)
    from_exif = settings.sfm.focal is None and sfm.focal is not None
    if from_exif and model.num_registered >= 3:
        model, focal_source = _check_exif_focal(model, focal_source, features, matches, sizes, settings, progress)
    seconds["sfm"] = time.perf_counter() - t0
    seconds["poses"] = time.perf_counter() - t_start  # image loading + checks, features, matching, SfM
    names = [Path(p).name for p in paths]
    _say(progress, f"front end: registered {model.num_registered}/{len(paths)} views, {len(model.points)} points, "
         f"reprojection {model.reprojection_error_px:.2f} px, focal {model.focal_relative:.3f} x longer side")
    # Only when matching placed at most one pair: a larger feature reconstruction is more accurate
    # than silhouettes and is kept (with its unregistered views reported as before).
    if model.num_registered < len(paths) and model.num_registered <= 2 and settings.object_centric_fallback:
        t0 = time.perf_counter()
        found, message = register_object_centric(paths, images, features, matches, settings.object_centric,
                                                 focal_px=sfm.focal)
        seconds["object_centric"] = time.perf_counter() - t0
        seconds["poses"] = time.perf_counter() - t_start
        _say(progress, f"front end: {message}")
        if found is not None:
            return assemble_prior(paths, images, hashes, found.intrinsics, found.cam_to_world, found.points, settings,
                                  "classical", seconds, (), progress, quality={"pose_method": "silhouettes", "focal_source": focal_source})
    failed = [n for n, r in zip(names, model.registered) if not r]
    if model.num_registered < 2 or (failed and not settings.allow_partial):
        overlaps = ", ".join(f"{names[i]}-{names[j]}: {k}" for (i, j), k in model.pair_inliers.items())
        raise SparsePoseInputError(
            f"The front end could not register {', '.join(failed)} ({model.num_registered} of {len(names)} views "
            f"placed; verified matches per pair: {overlaps}). These images share too little content with the others "
            "for the classical backend.",
            "Use photos that overlap more (neighbouring views at most ~30-45 degrees apart), leave the failing images "
            "out with --views, use --backend mast3r with a checkpoint, or pass --allow-partial to continue without them.",
        )
    keep = np.flatnonzero(model.registered)
    # Depth ranges from the most reliable points: tracks seen in 3+ views when there are enough, else
    # two-view points with a triangulation angle of 2 degrees or more (near-degenerate or wrong
    # short-baseline matches land at wild depths and would stretch the sweep).
    angles = model.triangulation_angles_deg()
    views_per_point = np.bincount(model.obs_point, minlength=len(model.points))
    points = model.points
    for reliable in (views_per_point >= 3, angles >= 2.0):
        if reliable.sum() >= 30:
            points = model.points[reliable]
            break
    return assemble_prior(
        [paths[i] for i in keep], [images[i] for i in keep], [hashes[i] for i in keep], model.intrinsics[keep],
        model.cam_to_world[keep], points, settings, "classical", seconds, failed, progress,
        quality={"pose_method": "features", "reprojection_error_px": float(model.reprojection_error_px),
                 "focal_source": focal_source},
    )


def _given(paths, images, hashes, settings: FrontendSettings, progress, seconds: Dict[str, float]) -> ScenePrior:
    from sparsepose_method.data.scene_readers import read_posed_views

    images_dir = Path(paths[0]).parent
    candidates = [Path(settings.given_poses)] if settings.given_poses else [images_dir, images_dir.parent]
    views, errors = None, []
    for folder in candidates:
        try:
            views = read_posed_views(folder)
            break
        except SparsePoseInputError as exc:
            errors.append(str(exc))
    if views is None:
        raise SparsePoseInputError(
            f"The given backend found no poses for {images_dir} ({' / '.join(errors)}).",
            "Pass --given-poses with the posed dataset folder (LLFF, Blender, transforms.json, COLMAP, DTU, Middlebury).",
        )
    by_path = {Path(p).resolve(): i for i, p in enumerate(views.image_paths)}
    by_name: Dict[str, List[int]] = {}
    for i, p in enumerate(views.image_paths):
        by_name.setdefault(Path(p).name, []).append(i)
    index = []
    for p in paths:
        i = by_path.get(Path(p).resolve())
        if i is None and len(by_name.get(Path(p).name, [])) == 1:
            i = by_name[Path(p).name][0]
        if i is None:
            raise SparsePoseInputError(
                f"The posed dataset ({views.source_format}) has no camera for {Path(p).name}.",
                "Use images that the pose file lists, or another --given-poses folder.",
            )
        index.append(i)
    sub = views.subset(index)
    sizes = np.array([(img.shape[1], img.shape[0]) for img in images])
    if (sub.image_sizes != sizes).any():
        raise SparsePoseInputError("The posed dataset's image sizes differ from the image files.", "Check --given-poses.")
    seconds["poses"] = 0.0
    features, matches = _features_and_matches(images, settings, seconds, progress)
    points, _ = triangulate_with_poses(features, matches, sub.intrinsics, sub.cam_to_world)
    return assemble_prior(paths, images, hashes, sub.intrinsics, sub.cam_to_world, points, settings, "given", seconds, (),
                          progress, quality={"pose_method": "dataset"})


class limit_threads:
    """Limit torch and BLAS to ``count`` threads for the duration (restored afterwards)."""

    def __init__(self, count: Optional[int]):
        self.count = count

    def __enter__(self):
        import torch
        from threadpoolctl import threadpool_limits

        if self.count is None:
            return self
        self.previous = torch.get_num_threads()
        torch.set_num_threads(self.count)
        self.blas = threadpool_limits(limits=self.count)
        return self

    def __exit__(self, *exc):
        import torch

        if self.count is not None:
            torch.set_num_threads(self.previous)
            self.blas.restore_original_limits()
        return False


def estimate_prior(
    image_paths: Sequence[Path], settings: Optional[FrontendSettings] = None, progress: Optional[Progress] = print,
    num_threads: Optional[int] = 1,
) -> ScenePrior:
    """Run the front end on ``image_paths`` (3 or more photos of one scene).

    ``num_threads`` limits torch/BLAS threads while it runs (None: leave as is). The default of 1 is
    deliberate: the work is many small operations whose multi-threaded versions spin-wait, and on a
    2-core machine shared with another busy process (e.g. training) 2 threads were measured ~18x
    slower than 1 for the dense stage (95 s vs 5 s), while on an idle machine 1 thread costs ~2x.

    Raises :class:`SparsePoseInputError` naming the images at fault for too few images, identical
    files, textureless images, and views that cannot be registered (unless ``allow_partial``).
    """
    with limit_threads(num_threads):
        return _estimate_prior(image_paths, settings, progress)


def _estimate_prior(image_paths, settings, progress) -> ScenePrior:
    settings = settings or FrontendSettings()
    paths = [Path(p) for p in image_paths]
    t0 = time.perf_counter()
    checked = check_input_images(paths)
    checked["seconds"] = {"load": time.perf_counter() - t0}
    backend = resolve_backend(settings, progress)
    _say(progress, f"front end: {backend} on {len(paths)} images from {paths[0].parent}")
    if backend == "classical":
        return _classical(paths, checked["images"], checked["sha256"], settings, progress, checked["seconds"])
    if backend == "given":
        return _given(paths, checked["images"], checked["sha256"], settings, progress, checked["seconds"])
    if backend == "mast3r":
        from sparsepose_method.frontend.mast3r import run_mast3r

        return run_mast3r(paths, checked["images"], checked["sha256"], settings, progress)
    raise SparsePoseInputError(f"Unknown front-end backend {backend!r}.", "Use auto, classical, mast3r or given.")


# --------------------------------------------------------------------------------------------- cache


def _cache_key(image_paths: Sequence[Path], settings: FrontendSettings) -> str:
    from sparsepose_method.frontend.scene_prior import sha256_of_file

    blob = settings_hash(settings.to_dict()) + "".join(f"{Path(p).name}:{sha256_of_file(Path(p))};" for p in image_paths)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def data_folder_writable(folder: Path) -> bool:
    """Whether the cache may be written inside ``folder``: not on a read-only file system, with a write
    bit set (root ignores permissions, so a folder laid out without write bits, like a read-only data
    share, counts as read-only even for root), and the ``.sparsepose`` subfolder can be created."""
    import stat

    folder = Path(folder)
    try:
        if os.statvfs(folder).f_flag & os.ST_RDONLY:
            return False
        if not folder.stat().st_mode & (stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH) or not os.access(folder, os.W_OK):
            return False
        (folder / ".sparsepose").mkdir(exist_ok=True)
    except OSError:
        return False
    return os.access(folder / ".sparsepose", os.W_OK)


def get_or_compute_prior(
    images_dir: Path, image_names: Optional[Sequence[str]] = None, settings: Optional[FrontendSettings] = None,
    cache_root: Optional[Path] = None, progress: Optional[Progress] = print,
) -> Tuple[ScenePrior, Path]:
    """The prior for these images and settings, computed once and cached.

    Cached at ``images_dir/.sparsepose/prior-<key>/`` (``key`` hashes the settings, the image names and
    bytes), or, when ``images_dir`` is read-only, at ``$XDG_CACHE_HOME/sparsepose/<folder-hash>/prior-<key>/``
    (``~/.cache`` without XDG_CACHE_HOME), with a message. A cached prior is reused only if
    :func:`prior_matches` confirms names, image hashes and settings; otherwise a new one is computed
    (old ones are left in place; nothing is overwritten).

    Returns ``(prior, prior_dir)``.
    """
    from sparsepose_method.frontend.images import resolve_views

    settings = settings or FrontendSettings()
    images_dir = Path(images_dir).resolve()
    paths = resolve_views(images_dir, list(image_names) if image_names else None)
    key = _cache_key(paths, settings)
    if cache_root is None:
        if data_folder_writable(images_dir):
            cache_root = images_dir / ".sparsepose"
        else:
            base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "sparsepose"
            cache_root = base / hashlib.sha256(str(images_dir).encode()).hexdigest()[:16]
            _say(progress, f"front end: {images_dir} is read-only; caching the prior in {cache_root}")
    prior_dir = Path(cache_root) / f"prior-{key}"
    if prior_matches(prior_dir, paths, settings.to_dict()):
        _say(progress, f"front end: reusing cached prior {prior_dir}")
        return load_prior(prior_dir, images_dir=images_dir), prior_dir
    prior = estimate_prior(paths, settings, progress)
    if prior_dir.exists():  # a stale or foreign folder with this name: keep it, write beside it
        prior_dir = prior_dir.with_name(f"{prior_dir.name}-{int(time.time())}")
    save_prior(prior, prior_dir)
    _say(progress, f"front end: prior written to {prior_dir}")
    return prior, prior_dir
