"""Whether training refines the cameras of a scene, from where its poses came and the front end's verdict.

One rule, two readers: the scene plan (:func:`sparsepose_method.data.scene_plan.make_plan`) decides
``camera_refinement`` and ``focal_refinement`` with it, and the front end's description of its verdict
(:func:`sparsepose_method.frontend.reliability.describe`) says what training will do with the same
call, so the two cannot tell a user different things. It lives at the top level because both the
front end and ``data/`` need it and imports run frontend -> data (CONTRIBUTING's layout).
"""

from __future__ import annotations

from typing import Optional, Sequence, Tuple

POSE_RESIDUAL_OK_PX = 1.0
"""A front-end model whose mean reprojection error is at most this (pixels) is not refined in training."""

RIVAL_FOCALS_REASON = (
    "the front end's only doubt is which of two focal lengths fits (its camera prior chose): refinement in "
    "training only moves the focal and poses locally and cannot choose between the two (measured on fern, "
    "5 min pose-free: 15.91 dB with pose and focal refinement, 18.44 without)"
)


def camera_refinement_rule(
    pose_source: str, pose_reliable: Optional[bool], only_rival_focals: bool,
    unreliable_reasons: Sequence[str] = (), pose_residual_px: Optional[float] = None,
) -> Tuple[bool, str]:
    """``(refine poses in training, why)``.

    Args:
        pose_source: ``dataset`` (poses read from files) or ``prior:<backend>`` (estimated).
        pose_reliable: the front end's verdict (``quality.reliable``); None when not assessed.
        only_rival_focals: the verdict's only doubt is between two focal basins (``quality.only_rival_focals``).
        unreliable_reasons: the verdict's reasons, quoted in the why.
        pose_residual_px: the front end's mean reprojection error (pixels), None when unknown.

    Convention: dataset poses are never refined; an unreliable verdict turns refinement on unless its
    only doubt is the focal basin (refinement moves poses only locally); a reliable or unassessed
    verdict refines only when the residual is unknown or above :data:`POSE_RESIDUAL_OK_PX`.
    """
    if pose_source == "dataset":
        return False, "poses come from the dataset (ground truth or calibrated)"
    if pose_reliable is False:
        if only_rival_focals:
            return False, RIVAL_FOCALS_REASON
        why = "; ".join(unreliable_reasons) or "no reason recorded"
        return True, f"the front end marked its poses unreliable ({why}): refine poses with a small learning rate"
    if pose_residual_px is not None and pose_residual_px <= POSE_RESIDUAL_OK_PX:
        return False, f"front-end reprojection error {pose_residual_px:.2f} px (<= {POSE_RESIDUAL_OK_PX} px)"
    residual = "unknown" if pose_residual_px is None else f"{pose_residual_px:.2f} px"
    return True, f"front-end reprojection error {residual}: refine poses with a small learning rate"


def focal_refinement_rule(pose_source: str, focal_reliable: Optional[bool], only_rival_focals: bool) -> Tuple[bool, str]:
    """``(learn the focal's scale in training, why)``; arguments as :func:`camera_refinement_rule`
    (``focal_reliable`` is ``quality.focal_reliable``).

    Convention: dataset intrinsics are never refined; a focal the matches did not pin is refined unless
    the only doubt is between two focal basins; a pinned, given or unassessed focal is not.
    """
    if pose_source == "dataset":
        return False, "intrinsics come from the dataset"
    if focal_reliable is False:
        if only_rival_focals:
            return False, RIVAL_FOCALS_REASON
        return True, ("the front end's matches did not pin the focal length: learn its scale in training (measured on "
                      "fern started 20% short: not recovered in 600 iterations; give the focal length if it is known)")
    return False, "the focal length is pinned (or given)" if focal_reliable else "no focal verdict from the front end"
