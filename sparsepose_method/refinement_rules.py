"""Whether training refines the cameras of a scene, from where its poses came and the front end's verdict.

One rule, two readers: the scene plan (:func:`sparsepose_method.data.scene_plan.make_plan`) decides
``camera_refinement`` and ``focal_refinement`` with it, and the front end's description of its verdict
(:func:`sparsepose_method.frontend.reliability.describe`) says what training will do with the same
call, so the two cannot tell a user different things. It lives at the top level because both the
front end and ``data/`` need it and imports run frontend -> data (CONTRIBUTING's layout).
"""

from __future__ import annotations

from typing import Mapping, Optional, Sequence, Tuple

POSE_RESIDUAL_OK_PX = 1.0
"""A front-end model whose mean reprojection error is at most this (pixels) is not refined in training."""

TRAINING_BLIND_RULES = ("rival_focal", "translation_only")
"""The verdict's rules (:func:`~sparsepose_method.frontend.reliability.verdict_reasons`) whose doubt
refinement in training cannot resolve: two focal basins that fit about equally (refinement moves the
focal and poses only locally), and views that barely turn against each other (a focal ``k f`` with the
scene's lateral extent scaled by ``1/k`` gives every pixel the same colour, so the photometric loss is as
blind to the focal as the matches are)."""

TRAINING_BLIND_REASON = (
    "the front end's only doubts are about the focal length in ways refinement in training cannot resolve (two "
    "focal basins that fit about equally, or views that barely turn: the photometric loss sees the same focal-depth "
    "trade-off as the matches); refining moves the focal and poses only locally (measured on fern, 5 min pose-free: "
    "15.91 dB with pose and focal refinement, 18.44 without; again 16.00 and 18.18 on seed 0 of "
    "benchmarks/results/nvs_ab)"
)


def only_training_blind_doubts(rules: Sequence[str]) -> bool:
    """Whether a verdict's failed ``rules`` (rule names, e.g. ``["rival_focal", "translation_only"]``) are
    all in :data:`TRAINING_BLIND_RULES`.

    Convention: no rule (a reliable verdict) gives False: there is no doubt to leave alone.
    """
    return bool(rules) and all(rule in TRAINING_BLIND_RULES for rule in rules)


def recorded_training_blind(quality: Mapping[str, object]) -> bool:
    """``quality["only_training_blind_doubts"]`` of a prior's quality record.

    Convention: a record written before that key existed is read from ``only_rival_focals`` (a verdict
    whose only doubt was two focal basins, one case of it); a record with neither reads False.
    """
    if "only_training_blind_doubts" in quality:
        return bool(quality["only_training_blind_doubts"])
    return bool(quality.get("only_rival_focals", False))


def camera_refinement_rule(
    pose_source: str, pose_reliable: Optional[bool], only_training_blind: bool,
    unreliable_reasons: Sequence[str] = (), pose_residual_px: Optional[float] = None,
) -> Tuple[bool, str]:
    """``(refine poses in training, why)``.

    Args:
        pose_source: ``dataset`` (poses read from files) or ``prior:<backend>`` (estimated).
        pose_reliable: the front end's verdict (``quality.reliable``); None when not assessed.
        only_training_blind: the verdict's only doubts are ones training cannot resolve
            (:func:`only_training_blind_doubts`; ``quality.only_training_blind_doubts``).
        unreliable_reasons: the verdict's reasons, quoted in the why.
        pose_residual_px: the front end's mean reprojection error (pixels), None when unknown.

    Convention: dataset poses are never refined; an unreliable verdict turns refinement on unless its
    only doubts are the focal's that training is blind to (:data:`TRAINING_BLIND_RULES`); a reliable or unassessed
    verdict refines only when the residual is unknown or above :data:`POSE_RESIDUAL_OK_PX`.
    """
    if pose_source == "dataset":
        return False, "poses come from the dataset (ground truth or calibrated)"
    if pose_reliable is False:
        if only_training_blind:
            return False, TRAINING_BLIND_REASON
        why = "; ".join(unreliable_reasons) or "no reason recorded"
        return True, f"the front end marked its poses unreliable ({why}): refine poses with a small learning rate"
    if pose_residual_px is not None and pose_residual_px <= POSE_RESIDUAL_OK_PX:
        return False, f"front-end reprojection error {pose_residual_px:.2f} px (<= {POSE_RESIDUAL_OK_PX} px)"
    residual = "unknown" if pose_residual_px is None else f"{pose_residual_px:.2f} px"
    return True, f"front-end reprojection error {residual}: refine poses with a small learning rate"


def focal_refinement_rule(pose_source: str, focal_reliable: Optional[bool], only_training_blind: bool) -> Tuple[bool, str]:
    """``(learn the focal's scale in training, why)``; arguments as :func:`camera_refinement_rule`
    (``focal_reliable`` is ``quality.focal_reliable``).

    Convention: dataset intrinsics are never refined; a focal the matches did not pin is refined unless
    the only doubts are ones training is blind to; a pinned, given or unassessed focal is not.
    """
    if pose_source == "dataset":
        return False, "intrinsics come from the dataset"
    if focal_reliable is False:
        if only_training_blind:
            return False, TRAINING_BLIND_REASON
        return True, ("the front end's matches did not pin the focal length: learn its scale in training (measured on "
                      "fern started 20% short: not recovered in 600 iterations; give the focal length if it is known)")
    return False, "the focal length is pinned (or given)" if focal_reliable else "no focal verdict from the front end"
