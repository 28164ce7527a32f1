"""Is a front-end result reliable? Measured evidence and the verdict written to ``quality``.

Map of this module:
- :class:`ReliabilitySettings`: the thresholds, each with the measurement it comes from.
- :func:`relative_rotation_change_deg`, :func:`profile_half_width`, :func:`camera_prior_focal`, :func:`rival_focal_models`: pure
  functions (tested alone).
- :func:`focal_profile`: the model re-adjusted with its focal held at other values (pycolmap Ceres).
- :func:`pair_rotation_disagreement_deg`: each pair's own two-view rotation against the joint model's.
- :func:`held_focal_check`: whether the matches contradict a focal that was held (EXIF, or given).
- :func:`assess_feature_model`: the evidence and verdict for a feature-matched model (may replace the
  focal by the camera prior when the matches do not pin it); :func:`silhouette_verdict` for poses placed
  from silhouettes.

Why the focal needs its own evidence: RRA/RTA compare rotations and translation directions, which a
wrong focal hardly changes on a wide field of view, while training on a focal 20-30% off costs several
dB. Three views constrain the focal weakly, and where the field of view is narrow the focal trades off
against the poses: on ``dtu_scan24`` a 10% focal change turns the relative rotations by 3.4-4.5 degrees
(fern 0.6, horns 0.85), and the self-calibrated focal there is 17% short of the calibrated one while
the reprojection profile is as sharp as fern's. A sharp profile alone is therefore not trusted: the
verdict also asks that a focal error would barely move the poses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from sparsepose_method.frontend.exif import FULL_FRAME_DIAGONAL_MM
from sparsepose_method.frontend.sfm import SparseModel

CHI2_1DOF_99 = 6.635
"""99% quantile of the chi-square distribution with one degree of freedom (profile-likelihood bound)."""


@dataclass
class ReliabilitySettings:
    """Thresholds of the verdict (``FrontendSettings.reliability``)."""

    focal_step: float = 1.1
    """The focal profile holds the focal at the estimate divided and multiplied by this."""
    max_focal_half_width: float = 0.05
    """The focal is pinned when its stated interval (:func:`stated_half_width`) is within this relative
    half width (the accuracy the verdict vouches for)."""
    focal_model_error: float = 0.02
    """Relative error of the focal that the profile cannot see, added in quadrature to its half width
    (:func:`stated_half_width`): the profile assumes a pinhole with the principal point at the centre
    and independent pixel noise, and a real lens breaks all three. On the calibration set
    (``benchmarks/results/frontend_calibration.md``) the bare 99% profile interval contained the
    reference on about half of the cases; on the cases the verdict otherwise marked reliable it fell
    short by up to 1.9% (fox's 6 views: +2.0% against +-0.7%; its OpenCV lens bends the pinhole focal)."""
    max_rotation_per_focal_step_deg: float = 1.5
    """...and when a focal error of ``focal_step`` turns the median pair's relative rotation by at most
    this (standard 3 views: fern 0.6, horns 0.85, dtu_scan24 3.4-4.5 degrees, where the focal is 17%
    off; the median, because with many views the widest pairs turn most)."""
    max_pair_disagreement_deg: float = 5.0
    """A pair's own two-view rotation (essential matrix from the model's shared observations at the
    model's focal) may differ from the joint model's relative rotation by at most this."""
    min_pair_observations: int = 15
    """Fewest shared observations for a pair's own rotation to be measured."""
    max_reprojection_px: float = 1.0
    """Mean reprojection error (pixels at the pose working size) of a trusted model."""
    min_median_triangulation_deg: float = 1.0
    """Median triangulation angle below this: the baseline is too short for depth and focal."""
    min_views_per_observation: int = 30
    """A registered view with fewer observations than this is weakly placed."""
    min_points_in_3_views: int = 30
    """Fewest points tracked in three or more views. Without them each pair of views is placed on its
    own matches and a wrong pair (a symmetric object, a wide step) fits as well as a right one, with no
    third view to contradict it: the beer can's frames 0000, 0011, 0023 cropped to a square, 48-84
    degrees apart around the can, had 2 with every other check passed (its reference cannot tell
    whether they were right: it breaks between those frames); the accurate cases of the calibration
    set had 42 or more."""
    camera_prior_f35_mm: float = 28.0
    """Camera prior used when the matches do not pin the focal: 28 mm full-frame equivalent (diagonal
    field of view 75 degrees), the main camera of most phones (24-28 mm) and the wide end of kit
    zooms (18 mm on APS-C is 27-29 mm)."""
    camera_prior_sigma: float = 0.47
    """Standard deviation of the prior in log focal (ln 1.6: 17-45 mm at one sigma)."""
    held_focal_min_fit: float = 0.97
    """A held focal (EXIF, given) that explains fewer than this fraction of the observations a
    self-calibrated reconstruction explains is contradicted (:func:`held_focal_check`; calibration set:
    right focals 0.99-1.09, wrong ones 0.77-0.95)."""
    rival_focal_ratio: float = 1.05
    """A focal start that converged at least this factor away from the chosen focal is a rival... (5%,
    the accuracy the verdict vouches for: fern cropped to a square chose 1.197 x the side, 8% long, with
    a start at 1.107, near the reference, explaining 99.5% as many observations; at 1.1 that start was
    not a rival and the result was called reliable)"""
    rival_explained_fraction: float = 0.97
    """...when it explains at least this fraction of the chosen model's observations (fern: two starts
    at 0.82 and 0.95 x the longer side explain 1243 and 1259, 98.7%; which one wins has flipped between
    machines). The data then do not decide between the two focals: the verdict says so and the camera
    prior picks between them."""


# ----------------------------------------------------------------------------------- pure functions


def relative_rotation_change_deg(rot_a: Sequence[np.ndarray], rot_b: Sequence[np.ndarray]) -> np.ndarray:
    """Change of every pairwise relative rotation between two camera sets.

    Args:
        rot_a, rot_b: ``N`` world-to-camera rotations ``(3, 3)`` each, of the same views.

    Returns:
        ``(N (N - 1) / 2,)`` degrees, ``angle((R_j R_i^T)_a, (R_j R_i^T)_b)`` for ``i < j``.
        Convention: fewer than two views gives an empty array.
    """
    return np.array([_angle_between_deg(rot_a[j] @ rot_a[i].T, rot_b[j] @ rot_b[i].T)
                     for i in range(len(rot_a)) for j in range(i + 1, len(rot_a))])


def _angle_between_deg(rot_a: np.ndarray, rot_b: np.ndarray) -> float:
    """Angle of the rotation taking ``(3, 3)`` ``rot_b`` to ``rot_a``, in degrees."""
    cos = (np.trace(rot_a @ rot_b.T) - 1.0) / 2.0
    return math.degrees(math.acos(float(np.clip(cos, -1.0, 1.0))))


def profile_curvature(log_steps: np.ndarray, chi2: np.ndarray) -> float:
    r"""``a`` of the least-squares fit :math:`\chi^2(\ell) = a \ell^2` through the origin
    (``(K,)`` log focal offsets and the profile statistic at them, as :func:`profile_half_width`)."""
    x2 = np.asarray(log_steps, dtype=np.float64) ** 2
    return float((x2 * np.asarray(chi2, dtype=np.float64)).sum() / max((x2**2).sum(), 1e-300))


def profile_half_width(log_steps: np.ndarray, chi2: np.ndarray, bound: float = CHI2_1DOF_99) -> float:
    r"""Relative half width of the focal's profile-likelihood interval from a few profile points.

    Fits :math:`\chi^2(\ell) = a \ell^2` (``\ell`` = log focal offset from the estimate) by least
    squares through the origin and returns :math:`e^{\sqrt{bound / a}} - 1`.

    Args:
        log_steps: ``(K,)`` log focal offsets (nonzero); chi2: ``(K,)`` profile statistic
            :math:`2 \Delta C / \sigma^2` at them.

    Convention: a flat or falling profile (``a <= 0``) gives ``inf``.
    """
    a = profile_curvature(log_steps, chi2)
    if not a > 0:
        return float("inf")
    return float(math.expm1(math.sqrt(bound / a)))


def stated_half_width(profile_half_width: float, model_error: float) -> float:
    r"""The focal interval the verdict states: the profile's relative half width and the error it cannot
    see combined in quadrature in log space, :math:`e^{\sqrt{\ln(1+h)^2 + \ln(1+m)^2}} - 1`.

    Convention: an unbounded profile (``inf``) stays unbounded; ``model_error`` 0 returns the profile's.
    """
    if not math.isfinite(profile_half_width):
        return float("inf")
    return float(math.expm1(math.hypot(math.log1p(profile_half_width), math.log1p(model_error))))


def camera_prior_focal(
    estimate_px: float, curvature: float, prior_px: float, prior_sigma: float
) -> float:
    r"""Maximum a-posteriori focal from a quadratic data term and a log-normal camera prior.

    Minimizes :math:`a (\ell - \hat\ell)^2 + ((\ell - \ell_0) / \sigma)^2` over :math:`\ell = \ln f`:
    :math:`\ell^* = (a \hat\ell + \ell_0 / \sigma^2) / (a + 1 / \sigma^2)`.

    Args:
        estimate_px: the data's optimum; curvature: ``a`` (chi-square units per squared log focal,
            ``>= 0``); prior_px and prior_sigma: the prior's centre and log-space deviation.

    Convention: ``curvature`` of 0 (no information) returns the prior; inf returns the estimate.
    """
    if math.isinf(curvature):
        return float(estimate_px)
    a = max(float(curvature), 0.0)
    w = 1.0 / prior_sigma**2
    log_f = (a * math.log(estimate_px) + w * math.log(prior_px)) / (a + w)
    return float(math.exp(log_f))


# ------------------------------------------------------------------------------------------ evidence


def chosen_start_explained(model: SparseModel) -> Optional[int]:
    """Observations ``model`` explained when it was chosen among focal starts (None without starts)."""
    return next((n for n, m in model.focal_starts if m is model), None)


def rival_focal_models(model: SparseModel, min_ratio: float, min_fraction: float) -> List[Tuple[int, SparseModel]]:
    """The other focal starts' models that fit the matches about as well as ``model`` at a focal far from it.

    Args:
        model: the model chosen among focal starts, with ``focal_starts`` ``[(observations explained,
            model), ...]`` (itself included); min_ratio: a rival's focal differs from ``model``'s by at
            least this factor either way; min_fraction: and it explains at least this fraction of
            ``model``'s observations, with as many views registered.

    Returns:
        ``[(observations explained, rival model), ...]``, most explained first.

    Convention: a model without ``focal_starts`` (a given focal, a single start) has no rivals.
    """
    explained = chosen_start_explained(model)
    if explained is None:
        return []
    rivals = [
        (n, m) for n, m in model.focal_starts
        if m is not model and m.num_registered == model.num_registered and n >= min_fraction * explained
        and abs(math.log(m.focal_relative / model.focal_relative)) >= math.log(min_ratio)
    ]
    return sorted(rivals, key=lambda item: -item[0])


def _rotations(model: SparseModel) -> List[np.ndarray]:
    w2c = np.linalg.inv(model.cam_to_world[model.registered])
    return [m[:3, :3] for m in w2c]


def focal_profile(model: SparseModel, sizes: np.ndarray, step: float) -> Dict[str, object]:
    """The model re-adjusted with its focal held at ``f / step`` and ``f * step`` (and at ``f`` itself).

    Returns ``{"model": the free-focal re-adjusted model, "chi2": [2 dC / sigma^2 at f/step, f*step],
    "rotation_change_deg": [(P,) per pair at f/step, (P,) at f*step], "half_width": relative 99%
    interval, "curvature": a}``; sigma^2 is the noise level of the free model's residuals (cost per
    degree of freedom).
    """
    from sparsepose_method.frontend.colmap_model import (
        adjust, read_back, reprojection_errors, soft_l1_cost, to_reconstruction, adjusted_at_focal,
    )
    from sparsepose_method.frontend.parallel import map_forked

    focal = float(model.intrinsics[0, 0, 0])
    rec, ids = to_reconstruction(model, sizes, focal)
    adjust(rec, refine_focal=True)
    free = read_back(model, rec, ids)
    cost = soft_l1_cost(reprojection_errors(free))
    dof = max(2 * len(free.obs_uv) - 3 * len(free.points) - 6 * (free.num_registered - 1) - 1, 1)
    sigma2 = max(2.0 * cost / dof, 1e-12)
    base_rot = _rotations(free)
    chi2, turn, logs = [], [], []
    factors = (1.0 / step, step)
    # The two held-focal adjustments are independent: side by side in forked processes.
    held_models = map_forked(lambda factor: adjusted_at_focal(free, sizes, float(free.intrinsics[0, 0, 0]) * factor), factors)
    for factor, (held, held_cost) in zip(factors, held_models):
        chi2.append(max(2.0 * (held_cost - cost) / sigma2, 0.0))
        turn.append(relative_rotation_change_deg(base_rot, _rotations(held)))
        logs.append(math.log(factor))
    half = profile_half_width(np.array(logs), np.array(chi2))
    curvature = profile_curvature(np.array(logs), np.array(chi2))
    return {"model": free, "chi2": chi2, "rotation_change_deg": turn, "half_width": half, "curvature": curvature}


def held_focal_check(
    held_model: SparseModel, free_model: SparseModel, settings: Optional["ReliabilitySettings"] = None, px: float = 0.5,
) -> Dict[str, object]:
    """Do the matches contradict the focal ``held_model`` was adjusted with held fixed (EXIF, or given)?

    ``free_model`` is an independent reconstruction of the same matches with the focal self-calibrated.
    The held focal is contradicted where it explains (reprojects within ``px`` pixels) fewer than
    ``settings.held_focal_min_fit`` of the observations the free model explains.

    Why observations and not the free focal's interval: three views' self-calibrated focal often sits
    in the wrong one of several basins with a sharp curvature (horns' 3-view subsets: 0.93-0.96 x the
    longer side, +-2-5%, against the calibrated 0.835), so a held focal outside that interval is not
    wrong; and a free adjustment started at a wrong held focal stays near it (horns held 20% short moved
    from 0.668 to 0.717). The count separates them on the calibration set
    (``benchmarks/results/frontend_calibration.md``): held focals within 5% of the reference explained
    0.99-1.09 of the free model's observations, focals 20-25% off or read from a crop's rewritten EXIF
    0.77-0.95.

    Returns ``{"contradicted": bool, "fit_ratio": held / free explained or None, "held_relative",
    "free_relative": focal / longer side}``.

    Convention: fewer than 3 views registered in either model, or fewer in the free model than in the
    held one, is never a contradiction (``fit_ratio`` None).
    """
    from sparsepose_method.frontend.sfm import observations_explained

    settings = settings or ReliabilitySettings()
    out: Dict[str, object] = {"contradicted": False, "fit_ratio": None, "held_relative": float(held_model.focal_relative),
                              "free_relative": float(free_model.focal_relative)}
    if min(held_model.num_registered, free_model.num_registered) < 3 or free_model.num_registered < held_model.num_registered:
        return out
    ratio = observations_explained(held_model, px) / max(observations_explained(free_model, px), 1)
    out.update(contradicted=bool(ratio < settings.held_focal_min_fit), fit_ratio=float(ratio))
    return out


def pair_rotation_disagreement_deg(
    model: SparseModel, sizes: np.ndarray, min_observations: int = 15, seed: int = 0
) -> Dict[Tuple[int, int], float]:
    """``{(i, j): degrees}``: for each pair of registered views sharing at least ``min_observations``
    model observations, the angle between the pair's own relative rotation (pycolmap's essential
    matrix of those observations at the model's focal) and the joint model's relative rotation.

    A view placed wrongly by the incremental steps (e.g. along a wrong baseline direction) that still
    reprojects its few observations shows here; a consistent model gives fractions of a degree.
    """
    import pycolmap

    from sparsepose_method.frontend.sfm import _camera

    w2c = np.linalg.inv(model.cam_to_world)
    sizes = np.asarray(sizes)
    longer = float(sizes.max())
    opts = pycolmap.RANSACOptions(max_error=0.004 * longer, random_seed=seed, max_num_trials=2000, min_num_trials=100)
    by_view = {}
    for v in np.flatnonzero(model.registered):
        obs = np.flatnonzero(model.obs_view == v)
        by_view[int(v)] = dict(zip(model.obs_point[obs].tolist(), model.obs_uv[obs]))
    out = {}
    views = sorted(by_view)
    for a_i, i in enumerate(views):
        for j in views[a_i + 1:]:
            common = sorted(set(by_view[i]) & set(by_view[j]))
            if len(common) < min_observations:
                continue
            x1 = np.array([by_view[i][p] for p in common])
            x2 = np.array([by_view[j][p] for p in common])
            est = pycolmap.estimate_essential_matrix(
                x1, x2, _camera(model.focal_relative, sizes[i]), _camera(model.focal_relative, sizes[j]), opts)
            if est is None:
                out[(i, j)] = 180.0
                continue
            pair = np.asarray(est["cam2_from_cam1"].rotation.matrix())
            out[(i, j)] = _angle_between_deg(pair, w2c[j, :3, :3] @ w2c[i, :3, :3].T)
    return out


# -------------------------------------------------------------------------------------------- verdict


REMEDY_FOCAL = ("give the focal length: keep the photos' EXIF (or --exif-focal fix), or pass --focal F "
                "(pixels of the photos) with --fix-focal")
REMEDY_OVERLAP = "add photos between these views (neighbouring views at most ~30 degrees apart, overlapping by half or more)"


def assess_feature_model(
    model: SparseModel, sizes: np.ndarray, focal_known: bool, settings: Optional[ReliabilitySettings] = None,
    free_model: Optional[SparseModel] = None,
) -> Dict[str, object]:
    """Evidence and verdict for a feature-matched model (``sizes`` ``(N, 2)`` at the pose working size).

    ``free_model``: for a known (held) focal, the same matches reconstructed with the focal
    self-calibrated, against which the held focal is checked (:func:`held_focal_check`); without it the
    held focal is not checked.

    Returns ``{"model": the model to use, "reliable": bool, "reasons": [...], "remedies": [...],
    "focal_reliable": bool, "evidence": {...}}`` plus ``"focal_source"`` when the camera prior replaced
    an unpinned focal. The model is the input one, or, when the focal is not known and the profile
    can be measured, the same model re-adjusted by Ceres (free focal), or re-adjusted at the camera
    prior's focal when the matches do not pin it.
    """
    settings = settings or ReliabilitySettings()
    focal_source: Optional[str] = None
    reasons: List[str] = []
    remedies: List[str] = []
    evidence: Dict[str, object] = {}
    reg = np.flatnonzero(model.registered)
    names = [int(v) for v in reg]

    evidence["reprojection_error_px"] = round(float(model.reprojection_error_px), 3)
    if not model.reprojection_error_px <= settings.max_reprojection_px:
        reasons.append(f"mean reprojection error {model.reprojection_error_px:.2f} px (> {settings.max_reprojection_px:g} px)")
        remedies.append(REMEDY_OVERLAP)
    angles = model.triangulation_angles_deg()
    median_angle = float(np.median(angles)) if len(angles) else 0.0
    evidence["median_triangulation_angle_deg"] = round(median_angle, 2)
    if median_angle < settings.min_median_triangulation_deg:
        reasons.append(f"median triangulation angle {median_angle:.2f} deg (< {settings.min_median_triangulation_deg:g}): "
                       "the views are too close together for depth")
        remedies.append("take the photos further apart (a step of a few percent of the distance to the scene)")
    per_view = np.bincount(model.obs_view, minlength=len(model.registered))[reg]
    evidence["observations_per_view"] = [int(x) for x in per_view]
    weak = [names[k] for k, c in enumerate(per_view) if c < settings.min_views_per_observation]
    if weak:
        reasons.append(f"views {weak} hold fewer than {settings.min_views_per_observation} observations")
        remedies.append(REMEDY_OVERLAP)
    loop_points = int((np.bincount(model.obs_point, minlength=len(model.points)) >= 3).sum())
    evidence["points_in_3_views"] = loop_points
    if model.num_registered >= 3 and loop_points < settings.min_points_in_3_views:
        reasons.append(f"only {loop_points} points are seen by three or more views (< {settings.min_points_in_3_views}): "
                       "the views are chained pair by pair, so no view checks the others' poses")
        remedies.append(REMEDY_OVERLAP)
    missing = [int(v) for v in np.flatnonzero(~model.registered)]
    if missing:
        reasons.append(f"views {missing} could not be placed ({model.num_registered} of {len(model.registered)})")
        remedies.append(REMEDY_OVERLAP)
    if model.num_registered < 3:
        # Two views are one relative pose: no third view, no loop, nothing to check it against.
        reasons.append("only two views placed: their relative pose cannot be checked against a third view")

    focal_reliable = True
    same_size = bool((np.asarray(sizes) == np.asarray(sizes)[0]).all())
    diag = float(np.hypot(*np.asarray(sizes)[0]))
    prior_px = settings.camera_prior_f35_mm / FULL_FRAME_DIAGONAL_MM * diag
    rival_note: Optional[str] = None
    if model.focal_starts:
        # Where each focal start ended and how much it explained: whether the starts agree on one focal.
        evidence["focal_starts"] = sorted([round(float(m.focal_relative), 4), int(n)] for n, m in model.focal_starts)
        evidence["chosen_start_focal_relative"] = round(float(model.focal_relative), 4)
    rivals = [] if focal_known else rival_focal_models(model, settings.rival_focal_ratio, settings.rival_explained_fraction)
    if rivals:
        focal_reliable = False
        explained = chosen_start_explained(model)  # rivals exist only where there were starts
        described = ", ".join(f"{m.focal_relative:.2f} explains {n}" for n, m in rivals)
        chosen = min([model] + [m for _, m in rivals], key=lambda m: abs(math.log(m.intrinsics[0, 0, 0] / prior_px)))
        reasons.append(f"focal lengths more than {100 * (settings.rival_focal_ratio - 1):.0f}% apart fit the matches about equally ({model.focal_relative:.2f} x the longer side "
                       f"explains {explained} observations, {described})")
        evidence["rival_focals_relative"] = [round(float(m.focal_relative), 4) for _, m in rivals]
        remedies.append(REMEDY_FOCAL)
        if chosen is not model:
            rival_note = (f"the matches fit focals {model.focal_relative:.3f} and {chosen.focal_relative:.3f} x the longer "
                          f"side about equally; the {settings.camera_prior_f35_mm:g} mm camera prior chose {chosen.focal_relative:.3f}")
            model = chosen
    if not focal_known and model.num_registered >= 3 and same_size:
        profile = focal_profile(model, np.asarray(sizes), settings.focal_step)
        model = profile["model"]
        stated = stated_half_width(profile["half_width"], settings.focal_model_error)
        evidence["focal_profile_half_width"] = round(profile["half_width"], 4) if math.isfinite(profile["half_width"]) else None
        evidence["focal_interval_half_width"] = round(stated, 4) if math.isfinite(stated) else None
        evidence["focal_profile_chi2"] = [round(float(x), 2) for x in profile["chi2"]]
        # The typical pair (median), not the widest: with many views the widest pairs turn most.
        turns = [float(np.median(x)) if len(x) else 0.0 for x in profile["rotation_change_deg"]]
        evidence["rotation_change_per_focal_step_deg"] = {
            "median": [round(x, 3) for x in turns],
            "max": [round(float(x.max()) if len(x) else 0.0, 3) for x in profile["rotation_change_deg"]]}
        evidence["focal_step"] = settings.focal_step
        turn = max(turns)
        step_pct = 100 * (settings.focal_step - 1)
        if stated > settings.max_focal_half_width:
            focal_reliable = False
            width = "unbounded" if not stated <= 10.0 else f"+-{100 * stated:.0f}%"  # beyond 1000%: no bound to speak of
            reasons.append(f"the matches do not pin the focal length (99% interval {width}, > +-{100 * settings.max_focal_half_width:.0f}%)")
        if turn > settings.max_rotation_per_focal_step_deg:
            focal_reliable = False
            reasons.append(f"the focal length trades off against the poses: a {step_pct:.0f}% focal change turns a typical pair of views "
                           f"by {turn:.1f} deg (> {settings.max_rotation_per_focal_step_deg:g}); narrow field of view or few views")
        if not focal_reliable:
            remedies.append(REMEDY_FOCAL)
            longer = float(np.max(sizes))
            estimate = float(model.intrinsics[0, 0, 0])
            chosen = camera_prior_focal(estimate, profile["curvature"], prior_px, settings.camera_prior_sigma)
            evidence["focal_self_calibrated_relative"] = round(estimate / longer, 4)
            if abs(math.log(chosen / estimate)) > 0.01:
                from sparsepose_method.frontend.colmap_model import adjusted_at_focal

                model, _ = adjusted_at_focal(model, np.asarray(sizes), chosen)
                focal_source = (f"self-calibrated focal not pinned by the matches; camera prior "
                                f"({settings.camera_prior_f35_mm:g} mm equivalent, sigma ln {math.exp(settings.camera_prior_sigma):.2g}) "
                                f"moved it from {estimate / longer:.3f} to {chosen / longer:.3f} x longer side")
            else:
                focal_source = (f"self-calibrated, not pinned by the matches (the {settings.camera_prior_f35_mm:g} mm camera "
                                "prior does not move it: the data outweigh it)")
    elif focal_known and free_model is not None:
        check = held_focal_check(model, free_model, settings)
        evidence["held_focal_relative"] = round(check["held_relative"], 4)
        evidence["free_focal_relative"] = round(check["free_relative"], 4)
        evidence["held_focal_fit_ratio"] = None if check["fit_ratio"] is None else round(check["fit_ratio"], 4)
        if check["contradicted"]:
            focal_reliable = False
            reasons.append(f"the focal length held fixed ({check['held_relative']:.3f} x the longer side) explains "
                           f"{100 * check['fit_ratio']:.0f}% of the observations a self-calibrated focal "
                           f"({check['free_relative']:.3f}) explains (< {100 * settings.held_focal_min_fit:.0f}%): "
                           "a wrong --focal, or EXIF of photos cropped after capture")
            remedies.append("check the focal: --focal F (pixels of the photos) if you know it, or --exif-focal ignore "
                            "if the photos were cropped")
    elif not focal_known:
        evidence["focal_interval_half_width"] = None
        focal_reliable = model.num_registered >= 3 and same_size
        if not focal_reliable:
            reasons.append("the focal length could not be profiled (fewer than 3 views registered or photos of different sizes)")
            remedies.append(REMEDY_FOCAL)

    disagreement = pair_rotation_disagreement_deg(model, sizes, settings.min_pair_observations)
    evidence["pair_rotation_disagreement_deg"] = {f"{i}-{j}": round(d, 3) for (i, j), d in disagreement.items()}
    bad = {k: d for k, d in disagreement.items() if d > settings.max_pair_disagreement_deg}
    if bad:
        worst = max(bad, key=bad.get)
        reasons.append(f"views {worst[0]} and {worst[1]} disagree with the joint model by {bad[worst]:.1f} deg "
                       f"(their own two-view rotation; > {settings.max_pair_disagreement_deg:g})")
        remedies.append(REMEDY_OVERLAP)
    verdict: Dict[str, object] = {
        "model": model, "reliable": not reasons, "reasons": reasons,
        "remedies": list(dict.fromkeys(remedies)), "focal_reliable": focal_reliable, "evidence": evidence,
        # The camera prior already chose between the basins; nothing else was doubted.
        "only_rival_focals": bool(rivals) and len(reasons) == 1,
    }
    focal_source = join_focal_notes(rival_note, focal_source) or None
    if focal_source is not None:
        verdict["focal_source"] = focal_source
    return verdict


def join_focal_notes(*notes: Optional[str]) -> str:
    """The non-empty notes on where a focal length came from, in order, as one "; "-separated line
    ("" when there are none)."""
    return "; ".join(note for note in notes if note)


def silhouette_verdict(focal_source: str) -> Dict[str, object]:
    """Poses placed from silhouettes are never reported reliable: few outlines fit more than one camera
    set (middlebury_temple's standard views: all registered, largest pair error 16.8 degrees)."""
    return {
        "reliable": False,
        "reasons": ["poses placed from object silhouettes (no verified feature matches between these views); "
                    "the outlines of few views can fit more than one camera set"],
        "remedies": [REMEDY_OVERLAP, "or --backend mast3r with a checkpoint"],
        "focal_reliable": not focal_source.startswith("self-calibrated"),
        "evidence": {},
    }


def describe(quality: Dict[str, object]) -> str:
    """One paragraph for the terminal: the verdict, its reasons and what would fix them."""
    if "reliable" not in quality:
        return "front end: reliability not assessed for this prior"
    if quality["reliable"]:
        return "front end: result reliable (" + ", ".join(f"{k} {v}" for k, v in _headline(quality).items()) + ")"
    lines = ["front end: result NOT reliable:"]
    lines += [f"  - {r}" for r in quality.get("reasons", [])]
    if quality.get("remedies"):
        lines.append("  what would help: " + "; ".join(quality["remedies"]))
    lines.append("  " + training_refinement(quality))
    return "\n".join(lines)


def training_refinement(quality: Dict[str, object]) -> str:
    """What training's scene plan will do with the cameras of a prior whose verdict is ``quality``, in
    one line, from the very rules the plan decides with (:mod:`sparsepose_method.refinement_rules`), so
    the front end never promises what the plan then does not do.

    Convention: a quality record without a verdict is read as unassessed (the rules' ``None``); options
    set on the command line still win in training, as the plan's table says.
    """
    from sparsepose_method.refinement_rules import camera_refinement_rule, focal_refinement_rule

    only_rival = bool(quality.get("only_rival_focals", False))
    poses, poses_why = camera_refinement_rule("prior", quality.get("reliable"), only_rival, list(quality.get("reasons", [])),
                                              quality.get("reprojection_error_px"))
    focal, focal_why = focal_refinement_rule("prior", quality.get("focal_reliable"), only_rival)
    state = lambda on: "on" if on else "off"  # noqa: E731
    why = poses_why if poses_why == focal_why else f"poses: {poses_why}; focal: {focal_why}"
    return f"training (scene plan, unless set on the command line): pose refinement {state(poses)}, focal refinement {state(focal)}: {why}"


def _headline(quality: Dict[str, object]) -> Dict[str, object]:
    ev = quality.get("evidence", {}) or {}
    out = {}
    if ev.get("focal_interval_half_width") is not None:
        out["focal +-"] = f"{100 * ev['focal_interval_half_width']:.1f}%"
    if ev.get("reprojection_error_px") is not None:
        out["reprojection"] = f"{ev['reprojection_error_px']:.2f} px"
    if ev.get("pair_rotation_disagreement_deg"):
        out["pair disagreement"] = f"{max(ev['pair_rotation_disagreement_deg'].values()):.2f} deg"
    return out
