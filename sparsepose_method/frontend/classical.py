"""The classical backend: features and matches at the working size, sparse SfM (focal from EXIF, given,
or self-calibrated), the object-centric fallback, a reliability verdict, then the shared prior assembly.

Everything up to the poses runs on the photos resized to ``settings.pose_image_side``; the cameras
are scaled back to the photos' own size before the dense stage, which has its own working size.
"""

from __future__ import annotations

import dataclasses
import math
import time
from itertools import combinations
from pathlib import Path
from typing import Dict, List, Tuple

import numpy as np

from sparsepose_method import lens
from sparsepose_method.errors import SparsePoseInputError
from sparsepose_method.frontend.assembly import assemble_prior
from sparsepose_method.frontend.features import extract_sift, match_pairs, retrieval_pairs
from sparsepose_method.frontend.images import full_size_images, resize_rgb, scale_intrinsics, to_gray, working_size
from sparsepose_method.frontend.object_centric import register_object_centric
from sparsepose_method.frontend.radial import estimate_radial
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
                    progress) -> Tuple[SfmSettings, str, list]:
    """The SfM options, in pixels of the working size, a phrase saying where the focal comes from (kept
    in the prior's quality record), and every shared EXIF reading (:func:`~.exif.shared_exif_readings`;
    empty when the focal is given, EXIF is ignored or none is recorded).

    A given focal (``sfm.focal``) is used as given. ``exif_focal="fix"`` (``--fix-focal`` without
    ``--focal``): the first EXIF reading, held (:func:`_exif_model` then chooses among the readings).
    ``refine`` (the default): the focal is self-calibrated with the EXIF readings added to the focal
    starts; the verdict weighs them as a prior and checks the result against them.
    """
    from sparsepose_method.frontend.exif import shared_exif_readings

    to_work = float(work_sizes.max()) / float(own_sizes.max())
    if settings.sfm.focal is not None:
        sfm = dataclasses.replace(settings.sfm, focal=settings.sfm.focal * to_work)
        return sfm, f"given ({settings.sfm.focal:g} px, {'fixed' if settings.sfm.fix_focal else 'refined'})", []
    if settings.exif_focal == "ignore":
        return settings.sfm, "self-calibrated (EXIF ignored)", []
    readings, message = shared_exif_readings(paths)
    if not readings:
        say(progress, f"front end: {message}; self-calibrating the focal length")
        return settings.sfm, "self-calibrated", []
    if settings.exif_focal == "fix":
        say(progress, f"front end: {message}" + ("; the matches decide" if len(readings) > 1 else ", held fixed (--fix-focal)"))
        sfm = dataclasses.replace(settings.sfm, focal=readings[0].relative * float(work_sizes.max()), fix_focal=True)
        return sfm, f"EXIF {readings[0].source}, fixed", readings
    starts = exif_focal_starts([r.relative for r in readings], settings.sfm.focal_starts)
    say(progress, f"front end: {message}; a start and a prior of the self-calibration, not held (--fix-focal holds it)")
    listed = " or ".join(f"{r.relative:.3f} ({r.source})" for r in readings)
    return (dataclasses.replace(settings.sfm, focal_starts=starts),
            f"self-calibrated from the EXIF focal {listed} x longer side as a start and prior", readings)


def exif_focal_starts(exif_relatives, starts) -> Tuple[float, ...]:
    """The focal starts of a self-calibration (focal / longer side): the EXIF readings first, then the
    usual ``starts`` except those within 5% of a reading (the same basin, started twice)."""
    exif = tuple(float(e) for e in exif_relatives)
    return exif + tuple(float(s) for s in starts if all(abs(math.log(s / e)) > math.log(1.05) for e in exif))


def _fit_key(model, px: float) -> Tuple[int, int]:
    """How well a model fits its matches: (views registered, observations within ``px`` pixels)."""
    return model.num_registered, observations_explained(model, px)


def _exif_model(readings, features, matches, sizes: np.ndarray, settings: FrontendSettings, progress):
    """For ``exif_focal="fix"`` (``--fix-focal`` without ``--focal``): the model at the EXIF focal that
    fits the matches, ``(model, focal source phrase, focal known, self-calibrated model or None)``: known
    where a confirmed EXIF focal was held, so the verdict checks it as a held focal; not where the
    self-calibrated model or an unconfirmed reading won.

    Every reading is reconstructed at its focal, held, and the one that fits the matches best wins
    (:func:`_fit_key`). It is held only when confirmed: the one reading the tags allow, or one that
    explains clearly more than every rival reading (a rival explaining less than
    ``settings.exif_focal_min_fit`` of it). An unconfirmed winner only starts a free-focal
    reconstruction. Then the self-calibrated model replaces it where the EXIF focal fits the matches
    clearly worse (:func:`_check_exif_focal`).

    Convention: with fewer than 3 views registered at the winning reading no check is made (the focal
    of two views is not observable) and the winner is returned as it is.
    """
    px = settings.sfm.focal_select_px
    longer = float(np.max(sizes))
    tried = []
    for reading in readings:
        sfm = dataclasses.replace(settings.sfm, focal=reading.relative * longer, fix_focal=True)
        model = sparse_model(features, matches, sizes, sfm, progress)
        tried.append((_fit_key(model, px), reading, model))
    tried.sort(key=lambda t: t[0], reverse=True)
    (key, reading, model), rivals = tried[0], tried[1:]
    confirmed = all(r_key[0] < key[0] or r_key[1] < settings.exif_focal_min_fit * key[1] for r_key, _, _ in rivals)
    source = f"EXIF {reading.source}, fixed"
    if rivals:
        scores = ", ".join(f"{r.relative:.3f} explains {k[1]}" for k, r, _ in rivals)
        say(progress, f"front end: EXIF reading {reading.relative:.3f} x longer side explains {key[1]} observations "
            f"within {px:g} px ({scores})")
        source = f"EXIF {reading.source} (best of {len(tried)} readings: {key[1]} observations; {scores}), fixed"
        if not confirmed:
            say(progress, "front end: the EXIF readings fit the matches about equally: the best one is not held "
                "fixed but refined")
            sfm = dataclasses.replace(settings.sfm, focal=reading.relative * longer, fix_focal=False)
            model = sparse_model(features, matches, sizes, sfm, progress)
            source = (f"EXIF {reading.source} (best of {len(tried)} readings, not confirmed: {key[1]} observations; "
                      f"{scores}), refined")
    if model.num_registered < 3:
        return model, source, confirmed, None
    model, source, free = _check_exif_focal(model, source, features, matches, sizes, settings, progress)
    return model, source, confirmed and source.startswith("EXIF"), free


def sparse_model(features, matches, sizes: np.ndarray, sfm: SfmSettings, progress=None):
    """Poses of the views: pycolmap's mappers from ``sfm.mapper_min_views`` views on (all photos of one
    size; ``sfm.mappers`` in turn until one registers every view), else the sparse-view builder
    (:func:`~sparsepose_method.frontend.sfm.reconstruct_sparse`); where the mappers leave some of up to
    ``sfm.builder_fallback_max_views`` views out, the builder too, keeping the model that registers more
    views. The model's ``pair_inliers`` are the verified matches of every matched pair."""
    from sparsepose_method.frontend.colmap_model import map_with_pycolmap

    n = len(features)
    if n < sfm.mapper_min_views or not (sizes == sizes[0]).all():
        return reconstruct_sparse(features, matches, sizes, sfm)
    model, mapper, tried = map_with_pycolmap(
        features, matches, sizes, focal_px=sfm.focal, fix_focal=sfm.fix_focal, focal_guess=sfm.focal_guess, seed=sfm.seed,
        mappers=tuple(sfm.mappers), init_min_tri_angle_deg=sfm.mapper_init_min_tri_angle_deg,
        init_min_num_inliers=sfm.mapper_init_min_num_inliers, relaxation=sfm.mapper_relaxation)
    if len(tried) > 1:
        say(progress, "front end: pycolmap mappers tried: " + ", ".join(f"{name} {k}/{n} views" for name, k in tried)
            + f"; keeping the {mapper} one")
    if model.num_registered < n and n <= sfm.builder_fallback_max_views:
        say(progress, f"front end: the {mapper} mapper placed {model.num_registered}/{n} views; trying the sparse-view builder")
        built = reconstruct_sparse(features, matches, sizes, sfm)
        if built.num_registered > model.num_registered:
            return built
    return model


def _check_exif_focal(model, focal_source: str, features, matches, sizes, settings: FrontendSettings, progress):
    """The EXIF-focal model, or the self-calibrated one where the EXIF focal fits the matches clearly
    worse (``settings.exif_focal_min_fit``), with the phrase saying which focal was used, and the
    self-calibrated model where the EXIF one was kept (for the verdict's :func:`held_focal_check`), else None."""
    free = sparse_model(features, matches, sizes, settings.sfm)
    px = settings.sfm.focal_select_px
    fit, fit_free = observations_explained(model, px), observations_explained(free, px)
    if free.num_registered <= model.num_registered and fit >= settings.exif_focal_min_fit * fit_free:
        return model, focal_source, free
    share = fit / max(fit_free, 1)
    say(progress, f"front end: at the EXIF focal the reconstruction reprojects {share:.0%} as many observations "
         f"within {px:g} px as self-calibrated (focal {free.focal_relative:.3f} x longer side); cropped or edited "
         "photos? Using the self-calibrated focal")
    return free, f"self-calibrated ({focal_source} explained {share:.0%} as many observations)", None


def verified_pairs_text(names, pair_inliers: Dict[Tuple[int, int], int], views=(), limit: int = 12) -> str:
    """The verified matches of the pairs that touch ``views`` (every pair when ``views`` is empty), most
    first, as ``a-b: 310, a-c: 0 (and 4 more pairs)``, for the registration error.

    Convention: no pair at all gives ``"no pair was matched"``; pairs beyond ``limit`` are counted, not listed.
    """
    chosen = set(views)
    rows = sorted(((k, i, j) for (i, j), k in pair_inliers.items() if not chosen or i in chosen or j in chosen),
                  key=lambda row: (-row[0], row[1], row[2]))
    if not rows:
        return "no pair was matched"
    text = ", ".join(f"{names[i]}-{names[j]}: {k}" for k, i, j in rows[:limit])
    return text + (f" (and {len(rows) - limit} more pairs)" if len(rows) > limit else "")


def _full_size(paths, images, own_sizes: np.ndarray, seconds: Dict[str, float]) -> List[np.ndarray]:
    """The photos at their own size for the dense stage (``seconds["full_decode"]``: decoding again
    those read at a reduced size for the poses; counted with the dense stage, not the poses)."""
    t0 = time.perf_counter()
    full = full_size_images(paths, images, own_sizes)
    seconds["full_decode"] = time.perf_counter() - t0
    return full


@dataclasses.dataclass
class ClassicalPoses:
    """The cameras the classical backend placed, before the dense stage.

    ``placed``: indices into the input photos of the views placed, in order; ``intrinsics`` ``(P, 3, 3)``
    (pixels of the photos' own size) and ``cam_to_world`` ``(P, 4, 4)`` of those views; ``points``
    ``(M, 3)`` the sparse points that set the depth ranges; ``unregistered``: names of the views left
    out; ``quality``: the verdict record written to the prior (``reliable``, ``reasons``, ``focal_source``...);
    ``seconds``: the stages' wall time, filled by :func:`~sparsepose_method.frontend.api.estimate_poses`;
    ``lens_models`` ``(P,)`` and ``distortion`` ``(P, 6)``: the lens of each placed view
    (:mod:`sparsepose_method.lens`; ``opencv`` with ``k1`` where :mod:`.radial` kept a radial term, else pinhole).
    """

    placed: np.ndarray
    intrinsics: np.ndarray
    cam_to_world: np.ndarray
    points: np.ndarray
    unregistered: List[str]
    quality: Dict[str, object]
    seconds: Dict[str, float] = dataclasses.field(default_factory=dict)
    lens_models: List[str] = dataclasses.field(default_factory=list)
    distortion: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 6)))


def classical_poses(paths, images, own_sizes: np.ndarray, settings: FrontendSettings, progress,
                    seconds: Dict[str, float]) -> ClassicalPoses:
    """Poses, intrinsics and the reliability verdict from ``images`` (decoded at the pose working size or
    larger; ``own_sizes`` ``(N, 2)`` are the photos' own): everything of the backend but the dense stage.
    ``seconds`` gets ``features``, ``sfm``, ``reliability`` (or ``object_centric``) and ``poses`` (the
    whole, counted from the load time already in ``seconds``).

    Raises :class:`SparsePoseInputError` where fewer than two views are placed, or some are not and
    ``settings.allow_partial`` is off.
    """
    t_start = time.perf_counter() - seconds.get("load", 0.0)
    own_sizes = np.asarray(own_sizes, dtype=np.int64)
    work, work_sizes = working_images(images, own_sizes, settings.pose_image_side)
    if (work_sizes != own_sizes).any():
        say(progress, f"front end: poses at {work_sizes[0][0]}x{work_sizes[0][1]} (photos {own_sizes[0][0]}x{own_sizes[0][1]}; "
            f"--pose-image-side {settings.pose_image_side})")
    features, matches = features_and_matches(work, settings, seconds, progress)
    sfm, focal_source, readings = _focal_settings(paths, work_sizes, own_sizes, settings, progress)
    t0 = time.perf_counter()
    # A given focal is known when held; an EXIF focal where the matches confirmed it (_exif_model).
    focal_known = sfm.focal is not None and sfm.fix_focal
    free = None  # the self-calibrated model a held focal is checked against
    exif_prior = [] if settings.exif_focal == "fix" else [r.relative for r in readings]
    if readings and not exif_prior:
        model, focal_source, focal_known, free = _exif_model(readings, features, matches, work_sizes, settings, progress)
    else:
        model = sparse_model(features, matches, work_sizes, sfm, progress)
    seconds["sfm"] = time.perf_counter() - t0
    names = [Path(p).name for p in paths]
    say(progress, f"front end: registered {model.num_registered}/{len(paths)} views, {len(model.points)} points, "
        f"reprojection {model.reprojection_error_px:.2f} px, focal {model.focal_relative:.3f} x longer side")
    # Only when matching placed at most one pair: a larger feature reconstruction is more accurate
    # than silhouettes and is kept (with its unregistered views reported as before).
    if model.num_registered < len(paths) and model.num_registered <= 2 and settings.object_centric_fallback:
        t0 = time.perf_counter()
        # An EXIF focal the tags left ambiguous was not confirmed by matches here: silhouettes estimate their own.
        exif_px = readings[0].relative * float(work_sizes.max()) if len(readings) == 1 else None
        found, message = register_object_centric(paths, work, features, matches, settings.object_centric,
                                                 focal_px=sfm.focal if sfm.focal is not None else exif_px)
        seconds["object_centric"] = time.perf_counter() - t0
        seconds["poses"] = time.perf_counter() - t_start
        say(progress, f"front end: {message}")
        if found is not None:
            quality = {"pose_method": "silhouettes", "focal_source": focal_source, **silhouette_verdict(focal_source)}
            return ClassicalPoses(np.arange(len(paths)), scale_intrinsics(found.intrinsics, work_sizes, own_sizes),
                                  found.cam_to_world, found.points, [], quality)
    failed = [n for n, r in zip(names, model.registered) if not r]
    if model.num_registered < 2 or (failed and not settings.allow_partial):
        overlaps = verified_pairs_text(names, model.pair_inliers, [i for i, r in enumerate(model.registered) if not r])
        raise SparsePoseInputError(
            f"The front end could not register {', '.join(failed)} ({model.num_registered} of {len(names)} views "
            f"placed; verified matches per pair: {overlaps}). These images share too little content with the others "
            "for the classical backend.",
            "Use photos that overlap more (neighbouring views at most ~30-45 degrees apart), leave the failing images "
            "out with --views, use --backend mast3r with a checkpoint, or pass --allow-partial to continue without them.",
        )
    t0 = time.perf_counter()
    # A held focal (given, or EXIF) is checked against the matches' own.
    if focal_known and free is None and model.num_registered >= 3:
        free = sparse_model(features, matches, work_sizes, dataclasses.replace(sfm, focal=None, fix_focal=False))
    verdict = assess_feature_model(model, work_sizes, focal_known=focal_known, settings=settings.reliability, free_model=free,
                                   exif_focals=exif_prior, exif_source="; ".join(r.source for r in readings))
    model = verdict.pop("model")
    # Where the focal came from, then what the verdict did with it (a rival basin, the camera prior).
    focal_source = join_focal_notes(focal_source, verdict.pop("focal_source", None))
    seconds["reliability"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    radial = estimate_radial(model, work_sizes, refine_focal=not focal_known, settings=settings.radial)
    model = radial.pop("model")
    say(progress, f"front end: radial lens term: {radial['why']}")
    if radial["kept"]:
        focal_source = join_focal_notes(focal_source, f"with a radial lens term ({radial['why']})")
    seconds["radial"] = time.perf_counter() - t0
    seconds["poses"] = time.perf_counter() - t_start  # image loading + checks, features, matching, SfM, verdict, lens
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
               "pose_image_size": [int(x) for x in work_sizes[0]], "focal_source": focal_source, **verdict,
               "radial": {"kept": radial["kept"], "k1": round(radial["k1"], 5), "chi2_gain": round(radial["chi2_gain"], 2),
                          "why": radial["why"]}}
    distortion = np.zeros((len(keep), 6))
    distortion[:, 0] = radial["k1"] if radial["kept"] else 0.0
    lens_models = ["opencv" if radial["kept"] else "pinhole"] * len(keep)
    return ClassicalPoses(keep, intrinsics[keep], model.cam_to_world[keep], points, failed, quality,
                          lens_models=lens_models, distortion=distortion)


def run_classical(paths, images, own_sizes: np.ndarray, hashes, settings: FrontendSettings, progress,
                  seconds: Dict[str, float]) -> ScenePrior:
    """:func:`classical_poses`, then the dense prior on the placed photos at their own size."""
    own_sizes = np.asarray(own_sizes, dtype=np.int64)
    poses = classical_poses(paths, images, own_sizes, settings, progress, seconds)
    keep = poses.placed
    photos = _full_size([paths[i] for i in keep], [images[i] for i in keep], own_sizes[keep], seconds)
    lens_models = poses.lens_models or ["pinhole"] * len(keep)
    distortion = poses.distortion if len(poses.distortion) == len(keep) else np.zeros((len(keep), 6))
    # The dense stage sweeps the photos' pinhole views; assemble_prior puts depth back on the photos' pixels.
    photos = [lens.pinhole_view(img, k, m, d) if lens.is_distorted(m, d) else img
              for img, k, m, d in zip(photos, poses.intrinsics, lens_models, distortion)]
    return assemble_prior(
        [paths[i] for i in keep], photos, [hashes[i] for i in keep], poses.intrinsics, poses.cam_to_world, poses.points,
        settings, "classical", seconds, poses.unregistered, progress, quality=poses.quality, lens_models=lens_models,
        distortion=distortion,
    )
