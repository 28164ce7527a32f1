"""The classical backend: features and matches at the working size, sparse SfM (focal from EXIF, given,
or self-calibrated), the object-centric fallback, a reliability verdict, then the shared prior assembly.

Everything up to the poses runs on the photos resized to ``settings.pose_image_side``; the cameras
are scaled back to the photos' own size before the dense stage, which has its own working size.
"""

from __future__ import annotations

import dataclasses
import time
from itertools import combinations
from pathlib import Path
from typing import Dict, List, Tuple

import numpy as np

from sparsepose_method.errors import SparsePoseInputError
from sparsepose_method.frontend.assembly import assemble_prior
from sparsepose_method.frontend.features import extract_sift, match_pairs, retrieval_pairs
from sparsepose_method.frontend.images import full_size_images, resize_rgb, scale_intrinsics, to_gray, working_size
from sparsepose_method.frontend.object_centric import register_object_centric
from sparsepose_method.frontend.reliability import assess_feature_model, join_focal_notes, silhouette_verdict
from sparsepose_method.frontend.scene_prior import ScenePrior
from sparsepose_method.frontend.settings import FrontendSettings, say
from sparsepose_method.frontend.sfm import SfmSettings, observations_explained, reconstruct_sparse


def working_images(images, own_sizes: np.ndarray, max_side: int) -> Tuple[List[np.ndarray], np.ndarray]:
    """The photos at the pose working size, from ``images`` decoded at that size or larger (any size
    between it and the photos' own ``(N, 2)`` sizes): ``(images, working sizes (N, 2))``. The working
    size follows from the own size alone, so it does not depend on how the photos were decoded."""
    work = [resize_rgb(img, working_size(w, h, max_side)) for img, (w, h) in zip(images, np.asarray(own_sizes))]
    return work, np.array([(img.shape[1], img.shape[0]) for img in work], dtype=np.int64)


def features_and_matches(images, settings: FrontendSettings, seconds: Dict[str, float], progress):
    """SIFT of ``images`` (as given: callers pass the working size) and putative matches of the pairs
    :func:`retrieval_pairs` chooses (every pair for a few views)."""
    t0 = time.perf_counter()
    grays = [to_gray(i) for i in images]
    if settings.features == "sift":
        features = extract_sift(grays, settings.max_features, settings.sift_peak_threshold)
    else:
        from sparsepose_method.frontend.learned_features import extract_learned

        features = extract_learned(grays, settings.features, settings.learned_max_keypoints)
    pairs = retrieval_pairs(features, settings.retrieval_neighbours, ratio=settings.match_ratio)
    say(progress, f"front end: {settings.features.upper()} " + ", ".join(str(len(f.keypoints)) for f in features)
        + f" keypoints; matching {len(pairs)} of {len(list(combinations(range(len(images)), 2)))} pairs")
    if settings.features == "sift":
        matches = match_pairs(features, pairs, settings.match_ratio)
    else:
        from sparsepose_method.frontend.learned_features import match_learned

        sizes = np.array([(g.shape[1], g.shape[0]) for g in grays])
        matches = match_learned(features, pairs, settings.features, sizes)
    seconds["features"] = time.perf_counter() - t0
    return features, matches


def _focal_settings(paths, work_sizes: np.ndarray, own_sizes: np.ndarray, settings: FrontendSettings,
                    progress) -> Tuple[SfmSettings, str]:
    """The SfM options, in pixels of the working size, with the focal given or recorded in the photos'
    EXIF (per ``settings.exif_focal``), and a phrase saying where the focal comes from (kept in the
    prior's quality record)."""
    from sparsepose_method.frontend.exif import shared_exif_focal

    to_work = float(work_sizes.max()) / float(own_sizes.max())
    if settings.sfm.focal is not None:
        sfm = dataclasses.replace(settings.sfm, focal=settings.sfm.focal * to_work)
        return sfm, f"given ({settings.sfm.focal:g} px, {'fixed' if settings.sfm.fix_focal else 'refined'})"
    if settings.exif_focal == "ignore":
        return settings.sfm, "self-calibrated (EXIF ignored)"
    found, message = shared_exif_focal(paths)
    if found is None:
        say(progress, f"front end: {message}; self-calibrating the focal length")
        return settings.sfm, "self-calibrated"
    fixed = settings.exif_focal == "fix"
    say(progress, f"front end: {message}, {'held fixed' if fixed else 'refined'}")
    sfm = dataclasses.replace(settings.sfm, focal=found.relative * float(work_sizes.max()), fix_focal=fixed)
    return sfm, f"EXIF {found.source}, {'fixed' if fixed else 'refined'}"


def sparse_model(features, matches, sizes: np.ndarray, sfm: SfmSettings, progress=None):
    """Poses of the views: pycolmap's incremental mapper from ``sfm.mapper_min_views`` views on (all
    photos of one size), else the sparse-view builder (:func:`~sparsepose_method.frontend.sfm.reconstruct_sparse`);
    where the mapper leaves some of up to ``sfm.builder_fallback_max_views`` views out, the builder
    too, keeping the model that registers more views."""
    from sparsepose_method.frontend.colmap_model import map_incremental

    n = len(features)
    if n < sfm.mapper_min_views or not (sizes == sizes[0]).all():
        return reconstruct_sparse(features, matches, sizes, sfm)
    model = map_incremental(features, matches, sizes, focal_px=sfm.focal, fix_focal=sfm.fix_focal,
                            focal_guess=sfm.focal_guess, seed=sfm.seed)
    if model.num_registered < n and n <= sfm.builder_fallback_max_views:
        say(progress, f"front end: the incremental mapper placed {model.num_registered}/{n} views; trying the sparse-view builder")
        built = reconstruct_sparse(features, matches, sizes, sfm)
        if built.num_registered > model.num_registered:
            return built
    return model


def _check_exif_focal(model, focal_source: str, features, matches, sizes, settings: FrontendSettings, progress):
    """The EXIF-focal model, or the self-calibrated one where the EXIF focal fits the matches clearly
    worse (``settings.exif_focal_min_fit``), with the phrase saying which focal was used."""
    free = sparse_model(features, matches, sizes, settings.sfm)
    px = settings.sfm.focal_select_px
    fit, fit_free = observations_explained(model, px), observations_explained(free, px)
    if free.num_registered <= model.num_registered and fit >= settings.exif_focal_min_fit * fit_free:
        return model, focal_source
    share = fit / max(fit_free, 1)
    say(progress, f"front end: at the EXIF focal the reconstruction reprojects {share:.0%} as many observations "
         f"within {px:g} px as self-calibrated (focal {free.focal_relative:.3f} x longer side); cropped or edited "
         "photos? Using the self-calibrated focal")
    return free, f"self-calibrated ({focal_source} explained {share:.0%} as many observations)"


def _full_size(paths, images, own_sizes: np.ndarray, seconds: Dict[str, float]) -> List[np.ndarray]:
    """The photos at their own size for the dense stage (``seconds["full_decode"]``: decoding again
    those read at a reduced size for the poses; counted with the dense stage, not the poses)."""
    t0 = time.perf_counter()
    full = full_size_images(paths, images, own_sizes)
    seconds["full_decode"] = time.perf_counter() - t0
    return full


def run_classical(paths, images, own_sizes: np.ndarray, hashes, settings: FrontendSettings, progress,
                  seconds: Dict[str, float]) -> ScenePrior:
    """Poses from ``images`` (decoded at the pose working size or larger; ``own_sizes`` ``(N, 2)`` are the
    photos' own), then the dense prior on the photos at their own size."""
    t_start = time.perf_counter() - seconds.get("load", 0.0)
    own_sizes = np.asarray(own_sizes, dtype=np.int64)
    work, work_sizes = working_images(images, own_sizes, settings.pose_image_side)
    if (work_sizes != own_sizes).any():
        say(progress, f"front end: poses at {work_sizes[0][0]}x{work_sizes[0][1]} (photos {own_sizes[0][0]}x{own_sizes[0][1]}; "
            f"--pose-image-side {settings.pose_image_side})")
    features, matches = features_and_matches(work, settings, seconds, progress)
    sfm, focal_source = _focal_settings(paths, work_sizes, own_sizes, settings, progress)
    t0 = time.perf_counter()
    model = sparse_model(features, matches, work_sizes, sfm, progress)
    from_exif = settings.sfm.focal is None and sfm.focal is not None
    if from_exif and model.num_registered >= 3:
        model, focal_source = _check_exif_focal(model, focal_source, features, matches, work_sizes, settings, progress)
    seconds["sfm"] = time.perf_counter() - t0
    names = [Path(p).name for p in paths]
    say(progress, f"front end: registered {model.num_registered}/{len(paths)} views, {len(model.points)} points, "
        f"reprojection {model.reprojection_error_px:.2f} px, focal {model.focal_relative:.3f} x longer side")
    # Only when matching placed at most one pair: a larger feature reconstruction is more accurate
    # than silhouettes and is kept (with its unregistered views reported as before).
    if model.num_registered < len(paths) and model.num_registered <= 2 and settings.object_centric_fallback:
        t0 = time.perf_counter()
        found, message = register_object_centric(paths, work, features, matches, settings.object_centric,
                                                 focal_px=sfm.focal)
        seconds["object_centric"] = time.perf_counter() - t0
        seconds["poses"] = time.perf_counter() - t_start
        say(progress, f"front end: {message}")
        if found is not None:
            quality = {"pose_method": "silhouettes", "focal_source": focal_source, **silhouette_verdict(focal_source)}
            return assemble_prior(paths, _full_size(paths, images, own_sizes, seconds), hashes,
                                  scale_intrinsics(found.intrinsics, work_sizes, own_sizes),
                                  found.cam_to_world, found.points, settings, "classical", seconds, (), progress,
                                  quality=quality)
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
    t0 = time.perf_counter()
    focal_known = sfm.focal is not None and (sfm.fix_focal or from_exif)
    verdict = assess_feature_model(model, work_sizes, focal_known=focal_known, settings=settings.reliability)
    model = verdict.pop("model")
    # Where the focal came from, then what the verdict did with it (a rival basin, the camera prior).
    focal_source = join_focal_notes(focal_source, verdict.pop("focal_source", None))
    seconds["reliability"] = time.perf_counter() - t0
    seconds["poses"] = time.perf_counter() - t_start  # image loading + checks, features, matching, SfM, verdict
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
    intrinsics = scale_intrinsics(model.intrinsics, work_sizes, own_sizes)
    quality = {"pose_method": "features", "reprojection_error_px": float(model.reprojection_error_px),
               "pose_image_size": [int(x) for x in work_sizes[0]], "focal_source": focal_source, **verdict}
    return assemble_prior(
        [paths[i] for i in keep], _full_size([paths[i] for i in keep], [images[i] for i in keep], own_sizes[keep], seconds),
        [hashes[i] for i in keep], intrinsics[keep],
        model.cam_to_world[keep], points, settings, "classical", seconds, failed, progress, quality=quality,
    )
