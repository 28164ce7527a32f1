"""Is a front-end result reliable? Measured evidence and the verdict written to ``quality``.

Map of this module:
- :class:`ReliabilitySettings`: the thresholds, each with the measurement it comes from.
- :func:`relative_rotation_change_deg`, :func:`profile_half_width`, :func:`camera_prior_focal`, :func:`rival_focal_models`: pure
  functions (tested alone).
- :func:`focal_profile`: the model re-adjusted with its focal held at other values (pycolmap Ceres).
- :func:`pair_rotation_disagreement_deg`: each pair's own two-view rotation against the joint model's.
- :func:`held_focal_check`: whether the matches contradict a focal that was held (EXIF, or given).
- :func:`model_evidence`, :func:`median_view_rotation_deg`, :func:`rival_focals`, :func:`exif_disagreement`,
  :func:`focal_prior`: what is measured on a model, and the prior an unpinned focal is weighed against
  (the photos' EXIF where they have one, else the 28 mm camera prior).
- :func:`verdict_reasons`: every rule of the verdict applied to the recorded evidence alone (pure), so
  ``benchmarks/frontend_calibration.py`` can replay it with thresholds chosen leave one scene out.
- :func:`assess_feature_model`: the evidence and verdict for a feature-matched model (may replace the
  focal by the prior when the matches do not pin it); :func:`silhouette_verdict` for poses placed
  from silhouettes.

Why the focal needs its own evidence: RRA/RTA compare rotations and translation directions, which a
wrong focal hardly changes on a wide field of view, while training on a focal 20-30% off costs several
dB. Three views constrain the focal weakly, and where the field of view is narrow the focal trades off
against the poses: on ``dtu_scan24`` a 10% focal change turns the relative rotations by 3.4-4.5 degrees
(fern 0.6, horns 0.85), and the self-calibrated focal there is 17% short of the calibrated one while
the reprojection profile is as sharp as fern's. A sharp profile alone is therefore not trusted: the
verdict also asks that a focal error would barely move the poses, and that the views turn against each
other enough for the focal to be observable at all (under pure translation it is not).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from sparsepose_method.frontend.exif import FULL_FRAME_DIAGONAL_MM
from sparsepose_method.frontend.sfm import SparseModel
from sparsepose_method.refinement_rules import only_training_blind_doubts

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
    exif_prior_sigma: float = 0.1
    """Standard deviation, in log focal, of the EXIF focal taken as a prior (``--exif-focal refine``, the
    default): ``FocalLengthIn35mmFilm`` and the focal-plane resolution describe the camera's recorded frame,
    and the conventions (diagonal, width, the sensor's native aspect) differ by up to ~20% for frames that
    are not 3:2 (16:9 and 20:9 phone frames, square exports, video frames), so about 10% at one sigma."""
    max_exif_disagreement: float = 0.10
    """The matches' self-calibrated focal and the nearest EXIF reading may differ by at most this
    (relative); beyond it the result is not reliable and the reason names both focals and the one used.
    The shared EXIF captures: kangaroo's 20:9 frame reads 17% short, ethiopian_head's square crop 20%;
    synthetic EXIF (the reference rounded to a whole millimetre) within about 2%."""
    min_view_rotation_for_focal_deg: float = 10.0
    """A self-calibrated focal is trusted only where the views turn against each other by at least this
    (median over pairs): under pure translation the focal is not observable at all (a focal ``k f`` with
    the scene's lateral extent scaled by ``1/k`` reprojects every point to the same pixels), so a sharp
    profile there reflects the lens and the principal point, not the focal. An unseen forward-facing set
    of 706x529 photos self-calibrated 28% short with a stated +-4.6% (issue 37); the shared forward-facing
    scenes turn 5-10 degrees (fern) and 10-18 (horns) between their 3-view sets, the object walks 17-140."""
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
    """The other focal starts' models that fit the matches about as well as ``model`` at a focal far from
    it (:func:`rival_focals` on ``model.focal_starts``, ``[(observations explained, model), ...]``, itself
    included): ``[(observations explained, rival model), ...]``, most explained first.

    Convention: a model without ``focal_starts`` (a given focal, a single start) has no rivals.
    """
    explained = chosen_start_explained(model)
    if explained is None:
        return []
    others = [(n, m) for n, m in model.focal_starts if m is not model]
    starts = [(m.focal_relative, n, m.num_registered) for n, m in others]
    return [others[k] for k in rival_focals(starts, (model.focal_relative, explained, model.num_registered), min_ratio, min_fraction)]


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


REMEDY_FOCAL = ("give the focal length: pass --focal F (pixels of the photos) with --fix-focal, or, where the photos' "
                "EXIF focal is right for them (not cropped, not a 16:9 or 20:9 or video frame), --fix-focal alone to hold it")
REMEDY_OVERLAP = "add photos between these views (neighbouring views at most ~30 degrees apart, overlapping by half or more)"
REMEDY_EXIF = ("if the EXIF focal is right for these photos (uncropped, the camera's own 3:2 or 4:3 frame), hold it with "
               "--fix-focal; if you know the focal, --focal F --fix-focal; --exif-focal ignore leaves EXIF out")


def model_evidence(model: SparseModel) -> Dict[str, object]:
    """What the verdict measures on any feature-matched model, as plain numbers (JSON-ready): the
    reprojection error, the median triangulation angle, observations per registered view, points seen by
    three or more views, the views placed and left out, and the median relative rotation between the
    placed views (:func:`median_view_rotation_deg`)."""
    reg = np.flatnonzero(model.registered)
    angles = model.triangulation_angles_deg()
    per_view = np.bincount(model.obs_view, minlength=len(model.registered))[reg]
    return {
        "reprojection_error_px": round(float(model.reprojection_error_px), 3),
        "median_triangulation_angle_deg": round(float(np.median(angles)) if len(angles) else 0.0, 2),
        "observations_per_view": [int(x) for x in per_view],
        "registered_views": [int(v) for v in reg],
        "missing_views": [int(v) for v in np.flatnonzero(~model.registered)],
        "points_in_3_views": int((np.bincount(model.obs_point, minlength=len(model.points)) >= 3).sum()),
        "median_view_rotation_deg": round(median_view_rotation_deg(_rotations(model)), 3),
    }


def median_view_rotation_deg(rotations: Sequence[np.ndarray]) -> float:
    """Median over pairs of views of their relative rotation angle (degrees), from ``N`` world-to-camera
    rotations ``(3, 3)``: how much the views turn against each other, which is what lets matches see the
    focal at all (under pure translation a focal ``k f`` with the scene's lateral extent scaled by ``1/k``
    projects every point to the same pixels).

    Convention: fewer than two views give 0.
    """
    if len(rotations) < 2:
        return 0.0
    eye = [np.eye(3)] * len(rotations)
    return float(np.median(relative_rotation_change_deg(list(rotations), eye)))


def rival_focals(starts: Sequence[Sequence[float]], chosen: Sequence[float], min_ratio: float,
                 min_fraction: float) -> List[int]:
    """Which focal starts fit the matches about as well as the chosen one at a focal far from it.

    Args:
        starts: ``[(focal / longer side, observations explained, views registered), ...]`` of every focal
            start's polished model (the chosen one may be among them);
        chosen: the chosen start's ``(focal, observations explained, views registered)``;
        min_ratio: a rival's focal differs from the chosen one by at least this factor either way (> 1);
        min_fraction: and it explains at least this fraction of the chosen start's observations, with as
            many views registered.

    Returns:
        Indices into ``starts`` of the rivals, most explained first.

    Convention: no starts give no rivals; the chosen start itself is never its own rival (ratio 1).
    """
    focal, explained, registered = float(chosen[0]), float(chosen[1]), int(chosen[2])
    rivals = [k for k, (f, n, reg) in enumerate(starts)
              if int(reg) == registered and n >= min_fraction * explained and abs(math.log(float(f) / focal)) >= math.log(min_ratio)]
    return sorted(rivals, key=lambda k: -starts[k][1])


def chosen_start(starts: Sequence[Sequence[float]], chosen_focal: float) -> Optional[Tuple[float, int, int]]:
    """The recorded start at ``chosen_focal`` (within 1e-4; the one explaining most where several ended
    there): ``(focal, explained, registered)`` from evidence's ``focal_starts``; None where none did."""
    at = [tuple(s) for s in starts if abs(float(s[0]) - chosen_focal) <= 1e-4]
    return max(at, key=lambda s: s[1]) if at else None


def exif_disagreement(focal_relative: float, exif_relatives: Sequence[float]) -> float:
    """Relative distance ``e^{|ln(f / f_exif)|} - 1`` from a focal to the nearest EXIF reading (all
    focal / longer side). Convention: no readings give 0 (nothing to disagree with)."""
    if not len(exif_relatives):
        return 0.0
    return float(math.expm1(min(abs(math.log(focal_relative / float(e))) for e in exif_relatives)))


def verdict_reasons(evidence: Dict[str, object], settings: "ReliabilitySettings") -> List[Dict[str, object]]:
    """Every rule of the verdict applied to recorded evidence: ``[{"rule", "reason", "remedy", "focal"}, ...]``
    (``focal``: the reason doubts the focal length). The result is reliable when the list is empty.

    A pure function of the evidence (:func:`assess_feature_model` records it in ``quality["evidence"]``)
    and the thresholds, so a benchmark can apply other thresholds to recorded cases without running the
    front end again (``benchmarks/frontend_calibration.py``'s leave-one-scene-out table).

    ``evidence["focal_mode"]``: ``held`` (a focal held fixed: ``held_focal_fit_ratio`` is checked),
    ``self-calibrated`` (profiled: ``focal_profile_half_width``, ``rotation_change_per_focal_step_deg``,
    ``focal_starts``; ``exif_focals_relative`` where the EXIF focal was a start and prior) or absent
    (a model that could not be profiled).

    Convention: evidence without a key skips that rule (an older record); thresholds are
    :class:`ReliabilitySettings`.
    """
    out: List[Dict[str, object]] = []

    def add(rule: str, reason: str, remedy: Optional[str], focal: bool = False) -> None:
        out.append({"rule": rule, "reason": reason, "remedy": remedy, "focal": focal})

    ev = evidence
    error = ev.get("reprojection_error_px")
    if error is not None and not error <= settings.max_reprojection_px:
        add("reprojection", f"mean reprojection error {error:.2f} px (> {settings.max_reprojection_px:g} px)", REMEDY_OVERLAP)
    angle = ev.get("median_triangulation_angle_deg")
    if angle is not None and angle < settings.min_median_triangulation_deg:
        add("triangulation", f"median triangulation angle {angle:.2f} deg (< {settings.min_median_triangulation_deg:g}): "
            "the views are too close together for depth",
            "take the photos further apart (a step of a few percent of the distance to the scene)")
    names = ev.get("registered_views", [])
    weak = [names[k] for k, c in enumerate(ev.get("observations_per_view", [])) if c < settings.min_views_per_observation]
    if weak:
        add("observations", f"views {weak} hold fewer than {settings.min_views_per_observation} observations", REMEDY_OVERLAP)
    registered = len(names)
    loop = ev.get("points_in_3_views")
    if loop is not None and registered >= 3 and loop < settings.min_points_in_3_views:
        add("loop", f"only {loop} points are seen by three or more views (< {settings.min_points_in_3_views}): "
            "the views are chained pair by pair, so no view checks the others' poses", REMEDY_OVERLAP)
    missing = ev.get("missing_views", [])
    if missing:
        add("missing", f"views {missing} could not be placed ({registered} of {registered + len(missing)})", REMEDY_OVERLAP)
    if names and registered < 3:
        add("two_views", "only two views placed: their relative pose cannot be checked against a third view", None)

    mode = ev.get("focal_mode")
    if mode == "held":
        ratio = ev.get("held_focal_fit_ratio")
        if ratio is not None and ratio < settings.held_focal_min_fit:
            add("held_focal", f"the focal length held fixed ({ev['held_focal_relative']:.3f} x the longer side) explains "
                f"{100 * ratio:.0f}% of the observations a self-calibrated focal ({ev['free_focal_relative']:.3f}) explains "
                f"(< {100 * settings.held_focal_min_fit:.0f}%): a wrong --focal, or EXIF of photos cropped after capture",
                "check the focal: --focal F (pixels of the photos) if you know it, or drop --fix-focal to let the matches decide",
                focal=True)
    elif mode == "self-calibrated":
        starts = ev.get("focal_starts") or []
        chosen = chosen_start(starts, ev["chosen_start_focal_relative"]) if "chosen_start_focal_relative" in ev else None
        rivals = [starts[k] for k in rival_focals(starts, chosen, settings.rival_focal_ratio,
                                                   settings.rival_explained_fraction)] if chosen is not None else []
        if rivals:
            described = ", ".join(f"{f:.2f} explains {n}" for f, n, _ in rivals)
            add("rival_focal", f"focal lengths more than {100 * (settings.rival_focal_ratio - 1):.0f}% apart fit the matches "
                f"about equally ({chosen[0]:.2f} x the longer side explains {chosen[1]} observations, {described})",
                REMEDY_FOCAL, focal=True)
        profile = ev.get("focal_profile_half_width")
        stated = stated_half_width(float("inf") if profile is None else profile, settings.focal_model_error)
        if "focal_profile_half_width" in ev and stated > settings.max_focal_half_width:
            width = "unbounded" if not stated <= 10.0 else f"+-{100 * stated:.0f}%"  # beyond 1000%: no bound to speak of
            add("focal_interval", f"the matches do not pin the focal length (99% interval {width}, "
                f"> +-{100 * settings.max_focal_half_width:.0f}%)", REMEDY_FOCAL, focal=True)
        turns = (ev.get("rotation_change_per_focal_step_deg") or {}).get("median")
        if turns and max(turns) > settings.max_rotation_per_focal_step_deg:
            step_pct = 100 * (float(ev.get("focal_step", settings.focal_step)) - 1)
            add("focal_tradeoff", f"the focal length trades off against the poses: a {step_pct:.0f}% focal change turns a "
                f"typical pair of views by {max(turns):.1f} deg (> {settings.max_rotation_per_focal_step_deg:g}); "
                "narrow field of view or few views", REMEDY_FOCAL, focal=True)
        rotation = ev.get("median_view_rotation_deg")
        if rotation is not None and rotation < settings.min_view_rotation_for_focal_deg:
            add("translation_only", f"the views barely turn against each other (median {rotation:.1f} deg between views, "
                f"< {settings.min_view_rotation_for_focal_deg:g}): under near-pure translation the focal trades off against "
                "the depth, and the matches' focal profile is no evidence", REMEDY_FOCAL, focal=True)
        exif = ev.get("exif_focals_relative") or []
        matches_focal = ev.get("focal_matches_relative")
        if exif and matches_focal is not None:
            apart = exif_disagreement(matches_focal, exif)
            if apart > settings.max_exif_disagreement:
                nearest = min(exif, key=lambda e: abs(math.log(matches_focal / e)))
                add("exif_disagrees", f"the EXIF focal ({nearest:.3f} x the longer side, {ev.get('exif_source', 'EXIF')}) and "
                    f"the matches' self-calibrated focal ({matches_focal:.3f}) differ by {100 * apart:.0f}% "
                    f"(> {100 * settings.max_exif_disagreement:.0f}%): EXIF describes the camera's recorded frame, which "
                    "a crop, a 16:9 or 20:9 frame or a video frame changes", REMEDY_EXIF, focal=True)
    elif "focal_mode" in ev:
        add("unprofiled", "the focal length could not be profiled (fewer than 3 views registered or photos of different sizes)",
            REMEDY_FOCAL, focal=True)

    disagreement = ev.get("pair_rotation_disagreement_deg") or {}
    bad = {k: d for k, d in disagreement.items() if d > settings.max_pair_disagreement_deg}
    if bad:
        worst = max(bad, key=bad.get)
        i, j = worst.split("-")
        add("pair_disagreement", f"views {i} and {j} disagree with the joint model by {bad[worst]:.1f} deg "
            f"(their own two-view rotation; > {settings.max_pair_disagreement_deg:g})", REMEDY_OVERLAP)
    return out


def focal_prior(sizes: np.ndarray, exif_focals: Sequence[float], settings: "ReliabilitySettings") -> Tuple[float, float, str]:
    """The prior a focal the matches do not pin is weighed against: ``(focal in pixels, sigma of ln focal,
    what it is)``. The first EXIF reading (focal / longer side) with ``settings.exif_prior_sigma`` where the
    photos have one, else the camera prior (``camera_prior_f35_mm`` on the photo's diagonal, ``camera_prior_sigma``).

    Convention: ``sizes`` ``(N, 2)``; the first photo's size is used.
    """
    size = np.asarray(sizes)[0]
    if len(exif_focals):
        return (float(exif_focals[0]) * float(np.max(sizes)), settings.exif_prior_sigma,
                f"EXIF prior ({float(exif_focals[0]):.3f} x longer side, sigma ln {math.exp(settings.exif_prior_sigma):.2g})")
    return (settings.camera_prior_f35_mm / FULL_FRAME_DIAGONAL_MM * float(np.hypot(*size)), settings.camera_prior_sigma,
            f"camera prior ({settings.camera_prior_f35_mm:g} mm equivalent, sigma ln {math.exp(settings.camera_prior_sigma):.2g})")


def assess_feature_model(
    model: SparseModel, sizes: np.ndarray, focal_known: bool, settings: Optional[ReliabilitySettings] = None,
    free_model: Optional[SparseModel] = None, exif_focals: Sequence[float] = (), exif_source: str = "",
) -> Dict[str, object]:
    """Evidence and verdict for a feature-matched model (``sizes`` ``(N, 2)`` at the pose working size).

    ``free_model``: for a known (held) focal, the same matches reconstructed with the focal
    self-calibrated, against which the held focal is checked (:func:`held_focal_check`); without it the
    held focal is not checked. ``exif_focals``: the photos' EXIF readings (focal / longer side) where
    they were a start of the self-calibration, not held: the prior a focal the matches do not pin is
    weighed against (:func:`focal_prior`), and a focal the matches pin is checked against them
    (``exif_disagrees``); ``exif_source`` names the tags.

    Returns ``{"model": the model to use, "reliable": bool, "reasons": [...], "remedies": [...],
    "focal_reliable": bool, "evidence": {...}}`` plus ``"focal_source"`` when a prior replaced or
    weighed an unpinned focal. The model is the input one, or, when the focal is not known and the
    profile can be measured, the same model re-adjusted by Ceres (free focal), or re-adjusted at the
    prior's focal when the matches do not pin it. The reasons come from :func:`verdict_reasons` on
    ``evidence`` alone.
    """
    settings = settings or ReliabilitySettings()
    focal_source: Optional[str] = None
    evidence: Dict[str, object] = model_evidence(model)
    same_size = bool((np.asarray(sizes) == np.asarray(sizes)[0]).all())
    prior_px, prior_sigma, prior_name = focal_prior(sizes, exif_focals, settings)
    if len(exif_focals):
        evidence["exif_focals_relative"] = [round(float(e), 4) for e in exif_focals]
        evidence["exif_source"] = exif_source
    rival_note: Optional[str] = None
    if model.focal_starts:
        # Where each focal start ended, how much it explained and how many views it placed.
        evidence["focal_starts"] = sorted([round(float(m.focal_relative), 4), int(n), int(m.num_registered)]
                                          for n, m in model.focal_starts)
        evidence["chosen_start_focal_relative"] = round(float(model.focal_relative), 4)
    rivals = [] if focal_known else rival_focal_models(model, settings.rival_focal_ratio, settings.rival_explained_fraction)
    if rivals:
        evidence["rival_focals_relative"] = [round(float(m.focal_relative), 4) for _, m in rivals]
        chosen = min([model] + [m for _, m in rivals], key=lambda m: abs(math.log(m.intrinsics[0, 0, 0] / prior_px)))
        if chosen is not model:
            rival_note = (f"the matches fit focals {model.focal_relative:.3f} and {chosen.focal_relative:.3f} x the longer "
                          f"side about equally; the {prior_name} chose {chosen.focal_relative:.3f}")
            model = chosen
    if focal_known:
        evidence["focal_mode"] = "held"
        if free_model is not None:
            check = held_focal_check(model, free_model, settings)
            evidence["held_focal_relative"] = round(check["held_relative"], 4)
            evidence["free_focal_relative"] = round(check["free_relative"], 4)
            evidence["held_focal_fit_ratio"] = None if check["fit_ratio"] is None else round(check["fit_ratio"], 4)
    elif model.num_registered >= 3 and same_size:
        evidence["focal_mode"] = "self-calibrated"
        profile = focal_profile(model, np.asarray(sizes), settings.focal_step)
        model = profile["model"]
        stated = stated_half_width(profile["half_width"], settings.focal_model_error)
        evidence["focal_profile_half_width"] = round(profile["half_width"], 4) if math.isfinite(profile["half_width"]) else None
        evidence["focal_interval_half_width"] = round(stated, 4) if math.isfinite(stated) else None
        # What a reliable verdict states: the accuracy it vouches for, not the profile's interval, which
        # missed the reference on reliable cases scored leave one scene out (frontend_calibration.md).
        evidence["focal_vouched_half_width"] = settings.max_focal_half_width
        evidence["focal_profile_chi2"] = [round(float(x), 2) for x in profile["chi2"]]
        evidence["focal_matches_relative"] = round(float(model.focal_relative), 4)
        # The typical pair (median), not the widest: with many views the widest pairs turn most.
        evidence["rotation_change_per_focal_step_deg"] = {
            "median": [round(float(np.median(x)) if len(x) else 0.0, 3) for x in profile["rotation_change_deg"]],
            "max": [round(float(x.max()) if len(x) else 0.0, 3) for x in profile["rotation_change_deg"]]}
        evidence["focal_step"] = settings.focal_step
        doubts = [r for r in verdict_reasons(evidence, settings) if r["focal"]]
        if doubts:
            longer = float(np.max(sizes))
            estimate = float(model.intrinsics[0, 0, 0])
            chosen = camera_prior_focal(estimate, profile["curvature"], prior_px, prior_sigma)
            evidence["focal_self_calibrated_relative"] = round(estimate / longer, 4)
            if abs(math.log(chosen / estimate)) > 0.01:
                from sparsepose_method.frontend.colmap_model import adjusted_at_focal

                model, _ = adjusted_at_focal(model, np.asarray(sizes), chosen)
                focal_source = (f"self-calibrated focal not pinned by the matches or doubted ({doubts[0]['rule']}); the {prior_name} "
                                f"moved it from {estimate / longer:.3f} to {chosen / longer:.3f} x longer side")
            else:
                focal_source = (f"self-calibrated, doubted ({doubts[0]['rule']}); the {prior_name} does not move it: "
                                "the data outweigh it")
    else:
        evidence["focal_mode"] = "unprofiled"
        evidence["focal_interval_half_width"] = None

    evidence["pair_rotation_disagreement_deg"] = {
        f"{i}-{j}": round(d, 3) for (i, j), d in pair_rotation_disagreement_deg(model, sizes, settings.min_pair_observations).items()}
    found = verdict_reasons(evidence, settings)
    reasons = [r["reason"] for r in found]
    for k, r in enumerate(found):
        if r["rule"] == "exif_disagrees":  # which focal is used, and why
            reasons[k] += (f"; used {float(model.focal_relative):.3f} x the longer side: "
                           + (focal_source or "the matches' focal, weighed against the EXIF as a prior"))
    verdict: Dict[str, object] = {
        "model": model, "reliable": not found, "reasons": reasons,
        "remedies": list(dict.fromkeys(r["remedy"] for r in found if r["remedy"])),
        "focal_reliable": not any(r["focal"] for r in found), "evidence": evidence,
        # Nothing was doubted that training could resolve (the prior already weighed the focal).
        "only_training_blind_doubts": only_training_blind_doubts([r["rule"] for r in found]),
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
    from sparsepose_method.refinement_rules import camera_refinement_rule, focal_refinement_rule, recorded_training_blind

    blind = recorded_training_blind(quality)
    poses, poses_why = camera_refinement_rule("prior", quality.get("reliable"), blind, list(quality.get("reasons", [])),
                                              quality.get("reprojection_error_px"))
    focal, focal_why = focal_refinement_rule("prior", quality.get("focal_reliable"), blind)
    state = lambda on: "on" if on else "off"  # noqa: E731
    why = poses_why if poses_why == focal_why else f"poses: {poses_why}; focal: {focal_why}"
    return f"training (scene plan, unless set on the command line): pose refinement {state(poses)}, focal refinement {state(focal)}: {why}"


def _headline(quality: Dict[str, object]) -> Dict[str, object]:
    ev = quality.get("evidence", {}) or {}
    out = {}
    if ev.get("focal_vouched_half_width") is not None and ev.get("focal_interval_half_width") is not None:
        out["focal +-"] = (f"{100 * max(ev['focal_vouched_half_width'], ev['focal_interval_half_width']):.0f}% "
                           f"(profile +-{100 * ev['focal_interval_half_width']:.1f}%)")
    if ev.get("reprojection_error_px") is not None:
        out["reprojection"] = f"{ev['reprojection_error_px']:.2f} px"
    if ev.get("pair_rotation_disagreement_deg"):
        out["pair disagreement"] = f"{max(ev['pair_rotation_disagreement_deg'].values()):.2f} deg"
    return out
