"""The classical backend: features, matches, sparse SfM (focal from EXIF, given, or self-calibrated),
the object-centric fallback, then the shared prior assembly."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Dict, Tuple

import numpy as np

from sparsepose_method.errors import SparsePoseInputError
from sparsepose_method.frontend.assembly import assemble_prior
from sparsepose_method.frontend.features import extract_sift, match_all_pairs
from sparsepose_method.frontend.images import to_gray
from sparsepose_method.frontend.object_centric import register_object_centric
from sparsepose_method.frontend.scene_prior import ScenePrior
from sparsepose_method.frontend.settings import FrontendSettings, say
from sparsepose_method.frontend.sfm import (
    SfmSettings,
    observations_explained,
    reconstruct_sparse,
)


def features_and_matches(images, settings: FrontendSettings, seconds: Dict[str, float], progress):
    t0 = time.perf_counter()
    grays = [to_gray(i) for i in images]
    features = extract_sift(grays, settings.max_features, settings.sift_peak_threshold)
    say(progress, "front end: SIFT " + ", ".join(str(len(f.keypoints)) for f in features) + " keypoints")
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
        say(progress, f"front end: {message}; self-calibrating the focal length")
        return settings.sfm, "self-calibrated"
    fixed = settings.exif_focal == "fix"
    say(progress, f"front end: {message}, {'held fixed' if fixed else 'refined'}")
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
    say(progress, f"front end: at the EXIF focal the reconstruction reprojects {share:.0%} as many observations "
         f"within {px:g} px as self-calibrated (focal {free.focal_relative:.3f} x longer side); cropped or edited "
         "photos? Using the self-calibrated focal")
    return free, f"self-calibrated ({focal_source} explained {share:.0%} as many observations)"


def run_classical(paths, images, hashes, settings: FrontendSettings, progress, seconds: Dict[str, float]) -> ScenePrior:
    t_start = time.perf_counter() - seconds.get("load", 0.0)
    features, matches = features_and_matches(images, settings, seconds, progress)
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
    say(progress, f"front end: registered {model.num_registered}/{len(paths)} views, {len(model.points)} points, "
         f"reprojection {model.reprojection_error_px:.2f} px, focal {model.focal_relative:.3f} x longer side")
    # Only when matching placed at most one pair: a larger feature reconstruction is more accurate
    # than silhouettes and is kept (with its unregistered views reported as before).
    if model.num_registered < len(paths) and model.num_registered <= 2 and settings.object_centric_fallback:
        t0 = time.perf_counter()
        found, message = register_object_centric(paths, images, features, matches, settings.object_centric,
                                                 focal_px=sfm.focal)
        seconds["object_centric"] = time.perf_counter() - t0
        seconds["poses"] = time.perf_counter() - t_start
        say(progress, f"front end: {message}")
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
