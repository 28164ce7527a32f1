"""Camera-pose accuracy metrics against ground truth (pure numpy).

All poses are ``(N, 4, 4)`` camera-to-world matrices in OpenCV axes. "Pairs" are the unordered pairs
``(i, j), i < j`` of the ground-truth views; a view the estimate did not register makes every pair it
belongs to count as a failure (error = +inf), so the relative metrics are over all views asked for.
"""

from __future__ import annotations

from itertools import combinations
from typing import Dict, Optional, Sequence

import numpy as np

from sparsepose_method.geometry import DegenerateAlignmentError, rotation_angle_deg, umeyama_sim3


def _check_poses(poses: np.ndarray, name: str) -> np.ndarray:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"{name} must be (N, 4, 4) camera-to-world matrices, got {poses.shape}")
    return poses


def vector_angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(..., 3)`` x ``(..., 3)`` -> ``(...)`` angle between directions in degrees, in [0, 180].

    Convention: if either vector has zero length the angle is 180 (a total failure), not NaN.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    na, nb = np.linalg.norm(a, axis=-1), np.linalg.norm(b, axis=-1)
    ok = (na > 0) & (nb > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.where(ok, (a * b).sum(-1) / np.where(ok, na * nb, 1.0), -1.0)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def relative_pose_errors(
    est_cam_to_world: np.ndarray, gt_cam_to_world: np.ndarray, registered: Optional[np.ndarray] = None
) -> Dict[str, np.ndarray]:
    r"""Relative rotation and translation-direction errors over all view pairs.

    With world-to-camera :math:`(R_i, t_i)`, the relative pose of pair :math:`(i, j)` is
    :math:`R_{ij} = R_j R_i^T`, :math:`t_{ij} = t_j - R_{ij} t_i`. The rotation error is the angle
    of :math:`\hat R_{ij}^T R_{ij}`, the translation error the angle between :math:`\hat t_{ij}` and
    :math:`t_{ij}` (no sign ambiguity is forgiven; both are gauge-invariant, so no alignment is needed).

    Args:
        est_cam_to_world: ``(N, 4, 4)`` estimate, rows in the order of ``gt_cam_to_world``.
        gt_cam_to_world: ``(N, 4, 4)`` ground truth.
        registered: ``(N,)`` bool; rows of the estimate that are False are ignored (their pairs get +inf).

    Returns:
        ``{"pairs": (P, 2) int, "rotation_deg": (P,), "translation_deg": (P,)}`` with ``P = N(N-1)/2``.
    """
    est = _check_poses(est_cam_to_world, "est_cam_to_world")
    gt = _check_poses(gt_cam_to_world, "gt_cam_to_world")
    if est.shape != gt.shape:
        raise ValueError(f"estimate {est.shape} and ground truth {gt.shape} must have the same shape")
    n = gt.shape[0]
    registered = np.ones(n, dtype=bool) if registered is None else np.asarray(registered, dtype=bool)
    if registered.shape != (n,):
        raise ValueError(f"registered must be ({n},), got {registered.shape}")
    pairs = np.array(list(combinations(range(n), 2)), dtype=np.int64).reshape(-1, 2)
    rot_err = np.full(len(pairs), np.inf)
    trans_err = np.full(len(pairs), np.inf)
    ok = registered[pairs[:, 0]] & registered[pairs[:, 1]]
    if ok.any():
        safe_est = np.where(registered[:, None, None], est, np.eye(4))
        w2c_est, w2c_gt = np.linalg.inv(safe_est), np.linalg.inv(gt)
        i, j = pairs[ok, 0], pairs[ok, 1]

        def relative(w2c):
            rel_r = w2c[j, :3, :3] @ np.swapaxes(w2c[i, :3, :3], -1, -2)
            rel_t = w2c[j, :3, 3] - np.einsum("pab,pb->pa", rel_r, w2c[i, :3, 3])
            return rel_r, rel_t

        r_est, t_est = relative(w2c_est)
        r_gt, t_gt = relative(w2c_gt)
        rot_err[ok] = rotation_angle_deg(np.swapaxes(r_est, -1, -2) @ r_gt)
        trans_err[ok] = vector_angle_deg(t_est, t_gt)
    return {"pairs": pairs, "rotation_deg": rot_err, "translation_deg": trans_err}


def accuracy_at(errors_deg: np.ndarray, threshold_deg: float) -> float:
    """Fraction of ``(P,)`` errors strictly below ``threshold_deg``; 0.0 for no pairs."""
    errors_deg = np.asarray(errors_deg, dtype=np.float64)
    return float((errors_deg < threshold_deg).mean()) if errors_deg.size else 0.0


def mean_average_accuracy(rotation_deg: np.ndarray, translation_deg: np.ndarray, max_threshold: int = 30) -> float:
    r"""mAA(τ): :math:`\frac{1}{τ} \sum_{t=1}^{τ} \text{frac}(\max(e_R, e_t) < t)` (PoseDiffusion's AUC@τ).

    Convention: 0.0 for no pairs.
    """
    worst = np.maximum(np.asarray(rotation_deg, dtype=np.float64), np.asarray(translation_deg, dtype=np.float64))
    if worst.size == 0:
        return 0.0
    thresholds = np.arange(1, max_threshold + 1, dtype=np.float64)
    return float((worst[None, :] < thresholds[:, None]).mean())


def absolute_trajectory_error(
    est_cam_to_world: np.ndarray, gt_cam_to_world: np.ndarray
) -> Dict[str, float]:
    r"""ATE: RMSE of camera centres after the least-squares Sim(3) alignment of estimate onto GT.

    :math:`\text{ATE} = \sqrt{\frac{1}{N}\sum_i \|c_i - (s R \hat c_i + \tau)\|^2}` in ground-truth
    units; ``ate_percent`` is 100 ATE / (rig extent), the rig extent being the largest distance
    between two ground-truth camera centres.

    Args:
        est_cam_to_world: ``(N, 4, 4)`` registered views only, rows matching ``gt_cam_to_world``.
        gt_cam_to_world: ``(N, 4, 4)``.

    Returns:
        ``{"ate", "ate_percent", "rig_extent", "scale"}``.

    Raises:
        DegenerateAlignmentError: fewer than 3 views, or coincident/collinear centres.
    """
    est = _check_poses(est_cam_to_world, "est_cam_to_world")
    gt = _check_poses(gt_cam_to_world, "gt_cam_to_world")
    if est.shape != gt.shape:
        raise ValueError(f"estimate {est.shape} and ground truth {gt.shape} must have the same shape")
    sim = umeyama_sim3(est[:, :3, 3], gt[:, :3, 3])
    residual = sim.apply(est[:, :3, 3]) - gt[:, :3, 3]
    ate = float(np.sqrt((residual**2).sum(axis=1).mean()))
    centres = gt[:, :3, 3]
    extent = float(np.linalg.norm(centres[:, None] - centres[None], axis=-1).max())
    return {"ate": ate, "ate_percent": 100.0 * ate / extent, "rig_extent": extent, "scale": sim.scale}


def pose_metrics(
    est_cam_to_world: np.ndarray,
    gt_cam_to_world: np.ndarray,
    registered: Optional[Sequence[bool]] = None,
) -> Dict[str, object]:
    """Every pose metric of the evaluation JSON for ``N`` ground-truth views.

    Args:
        est_cam_to_world: ``(N, 4, 4)``; rows of unregistered views are ignored (any values).
        gt_cam_to_world: ``(N, 4, 4)``.
        registered: ``(N,)`` bool (default all True).

    Returns:
        ``registration_rate``, ``ate``, ``ate_percent`` (None with a reason in ``ate_error`` when the
        registered views cannot be aligned: fewer than 3, or collinear), ``rra@5``, ``rta@5``,
        ``rra@15``, ``rta@15``, ``maa@30`` (fractions in [0, 1]), ``num_views``, ``num_registered``,
        ``pair_rotation_deg`` and ``pair_translation_deg`` (lists, inf as None).
    """
    gt = _check_poses(gt_cam_to_world, "gt_cam_to_world")
    n = gt.shape[0]
    reg = np.ones(n, dtype=bool) if registered is None else np.asarray(registered, dtype=bool)
    rel = relative_pose_errors(est_cam_to_world, gt, reg)
    out: Dict[str, object] = {
        "num_views": int(n),
        "num_registered": int(reg.sum()),
        "registration_rate": float(reg.mean()) if n else 0.0,
        "ate": None,
        "ate_percent": None,
    }
    try:
        ate = absolute_trajectory_error(np.asarray(est_cam_to_world)[reg], gt[reg])
        out["ate"], out["ate_percent"] = ate["ate"], ate["ate_percent"]
    except DegenerateAlignmentError as exc:
        out["ate_error"] = str(exc)
    for tau in (5, 15):
        out[f"rra@{tau}"] = accuracy_at(rel["rotation_deg"], tau)
        out[f"rta@{tau}"] = accuracy_at(rel["translation_deg"], tau)
    out["maa@30"] = mean_average_accuracy(rel["rotation_deg"], rel["translation_deg"], 30)
    finite = lambda v: [None if not np.isfinite(x) else float(x) for x in v]  # noqa: E731
    out["pair_rotation_deg"] = finite(rel["rotation_deg"])
    out["pair_translation_deg"] = finite(rel["translation_deg"])
    return out


def focal_error(
    est_intrinsics: np.ndarray, gt_intrinsics: np.ndarray, est_sizes: np.ndarray, gt_sizes: np.ndarray
) -> np.ndarray:
    """Relative focal error of each view, ``estimated / true - 1``.

    Args:
        est_intrinsics, gt_intrinsics: ``(N, 3, 3)`` pinhole matrices; est_sizes, gt_sizes: ``(N, 2)``
            ``(width, height)`` of the images each is for.

    Returns:
        ``(N,)``: the focal length (mean of fx, fy) in units of the image's longer side, estimated over
        true, minus 1. Convention: comparing in units of the longer side makes priors at a different
        image size than the ground truth comparable; a non-positive true focal gives NaN.
    """
    def relative(k, sizes):
        k = np.asarray(k, dtype=np.float64)
        return 0.5 * (k[:, 0, 0] + k[:, 1, 1]) / np.asarray(sizes, dtype=np.float64).max(axis=1)

    true = relative(gt_intrinsics, gt_sizes)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(true > 0, relative(est_intrinsics, est_sizes) / true - 1.0, np.nan)


def nearest_reference_view(query_cam_to_world: np.ndarray, reference_cam_to_world: np.ndarray) -> Dict[str, np.ndarray]:
    """How far each query camera (a held-out view) is from the closest reference camera (the training views).

    Args:
        query_cam_to_world: ``(N, 3, 4)`` or ``(N, 4, 4)``; reference_cam_to_world: ``(M, 3, 4)`` or
            ``(M, 4, 4)``, both in the same frame and axis convention (the relative rotation angle does not
            depend on which one, as long as it is shared).

    Returns:
        ``index`` ``(N,)``: the reference camera whose centre is closest; ``centre_distance`` ``(N,)``: that
        distance over the reference rig's spread (the largest distance between two reference centres), so it
        is the same under any similarity of the frame; ``rotation_deg`` ``(N,)``: the rotation angle between
        the query camera and that reference camera.

    Convention: with fewer than two reference cameras, or all at one centre, the spread is 0 and
    ``centre_distance`` is inf (0 where the query sits on the reference centre).
    """
    query = np.asarray(query_cam_to_world, dtype=np.float64)
    reference = np.asarray(reference_cam_to_world, dtype=np.float64)
    for poses, name in ((query, "query_cam_to_world"), (reference, "reference_cam_to_world")):
        if poses.ndim != 3 or poses.shape[1:] not in ((3, 4), (4, 4)) or len(poses) == 0:
            raise ValueError(f"{name} must be (N, 3, 4) or (N, 4, 4) camera-to-world matrices, N >= 1; got {poses.shape}")
    centres_q, centres_r = query[:, :3, 3], reference[:, :3, 3]
    distances = np.linalg.norm(centres_q[:, None] - centres_r[None], axis=-1)
    index = distances.argmin(axis=1)
    spread = float(np.linalg.norm(centres_r[:, None] - centres_r[None], axis=-1).max())
    nearest = distances[np.arange(len(query)), index]
    relative = nearest / spread if spread > 0 else np.where(nearest > 0, np.inf, 0.0)
    relative_rotation = np.swapaxes(reference[index, :3, :3], -1, -2) @ query[:, :3, :3]
    return {"index": index, "centre_distance": relative, "rotation_deg": rotation_angle_deg(relative_rotation)}
