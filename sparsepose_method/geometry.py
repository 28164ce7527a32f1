"""Camera geometry shared by the data pipeline and evaluation: Sim(3) alignment and rotation angles.

The dataparser places held-out ground-truth cameras with these (``--test-poses-from``) and ``eval/``
scores poses with them; they live at the package's top level, like :mod:`sparsepose_method.cameras`,
so that imports run one way (frontend -> data -> model -> eval) and ``data/`` never imports ``eval/``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def rotation_angle_deg(rotation: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` rotations -> ``(...)`` rotation angles in degrees, in [0, 180].

    Convention: the trace is clipped to [-1, 3], so slightly non-orthonormal input gives a finite angle.
    """
    rotation = np.asarray(rotation, dtype=np.float64)
    cos = (np.trace(rotation, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


class DegenerateAlignmentError(ValueError):
    """The point sets do not determine a unique similarity transform (too few, coincident or collinear)."""


@dataclass(frozen=True)
class Sim3:
    """``x -> scale * rotation @ x + translation``.

    Attributes:
        scale: positive float.
        rotation: ``(3, 3)`` proper rotation (det = +1).
        translation: ``(3,)``.
    """

    scale: float
    rotation: np.ndarray
    translation: np.ndarray

    def apply(self, points: np.ndarray) -> np.ndarray:
        """``(..., 3)`` points -> ``(..., 3)`` transformed points."""
        return self.scale * np.asarray(points, dtype=np.float64) @ self.rotation.T + self.translation

    def apply_to_poses(self, cam_to_world: np.ndarray) -> np.ndarray:
        """``(N, 4, 4)`` camera-to-world -> ``(N, 4, 4)`` in the target frame (rotations stay orthonormal)."""
        out = np.array(cam_to_world, dtype=np.float64, copy=True)
        out[:, :3, :3] = self.rotation @ out[:, :3, :3]
        out[:, :3, 3] = self.apply(out[:, :3, 3])
        return out

    def matrix(self) -> np.ndarray:
        """``(4, 4)`` homogeneous matrix."""
        mat = np.eye(4)
        mat[:3, :3] = self.scale * self.rotation
        mat[:3, 3] = self.translation
        return mat


def umeyama_sim3(source: np.ndarray, target: np.ndarray, rank_tolerance: float = 1e-6) -> Sim3:
    r"""Least-squares similarity that maps ``source`` onto ``target`` (Umeyama 1991).

    Minimizes :math:`\sum_i \| t_i - (s R x_i + \tau) \|^2` over :math:`s > 0`, :math:`R \in SO(3)`,
    :math:`\tau`. With :math:`\Sigma = \frac{1}{n} \sum (t_i - \bar t)(x_i - \bar x)^T = U D V^T`:
    :math:`R = U S V^T` (:math:`S = diag(1, 1, \pm 1)` keeps :math:`\det R = 1`),
    :math:`s = tr(D S) / \sigma_x^2`, :math:`\tau = \bar t - s R \bar x`.

    Args:
        source: ``(N, 3)`` points (e.g. estimated camera centres).
        target: ``(N, 3)`` corresponding points (e.g. ground-truth camera centres).
        rank_tolerance: a set whose second singular value of the centred points is below this
            fraction of the first is treated as collinear.

    Returns:
        :class:`Sim3` with ``target ≈ result.apply(source)``.

    Convention:
        Never returns NaN: fewer than 3 points, non-finite values, coincident points (zero spread)
        or collinear points (rotation about the line undetermined), in either set, raise
        :class:`DegenerateAlignmentError` saying which.
    """
    source = np.asarray(source, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    if source.ndim != 2 or source.shape[1] != 3 or source.shape != target.shape:
        raise ValueError(f"source and target must both be (N, 3), got {source.shape} and {target.shape}")
    n = source.shape[0]
    if n < 3:
        raise DegenerateAlignmentError(f"Sim(3) alignment needs at least 3 point pairs, got {n}")
    if not (np.isfinite(source).all() and np.isfinite(target).all()):
        raise DegenerateAlignmentError("Sim(3) alignment got non-finite coordinates")
    for label, pts in (("source", source), ("target", target)):
        centred = pts - pts.mean(axis=0)
        sv = np.linalg.svd(centred, compute_uv=False)
        scale_ref = max(np.abs(pts).max(), 1.0)
        if sv[0] <= 1e-12 * scale_ref:
            raise DegenerateAlignmentError(f"the {label} points are coincident: their spread is zero")
        if sv[1] <= rank_tolerance * sv[0]:
            raise DegenerateAlignmentError(
                f"the {label} points are collinear, so the rotation about their line is undetermined"
            )
    mu_s, mu_t = source.mean(axis=0), target.mean(axis=0)
    xs, xt = source - mu_s, target - mu_t
    var_s = (xs**2).sum() / n
    cov = xt.T @ xs / n
    u, d, vt = np.linalg.svd(cov)
    sign = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2, 2] = -1.0
    rotation = u @ sign @ vt
    scale = float(np.trace(np.diag(d) @ sign) / var_s)
    translation = mu_t - scale * rotation @ mu_s
    return Sim3(scale=scale, rotation=rotation, translation=translation)


def camera_sim3(source_c2w: np.ndarray, target_c2w: np.ndarray) -> Sim3:
    r"""Similarity that maps the ``source`` cameras onto the ``target`` cameras, rotation from their orientations.

    The rotation is the chordal mean :math:`R = \arg\min_R \sum_i \| R^t_i - R R^s_i \|_F^2` (the polar
    factor of :math:`\sum_i R^t_i {R^s_i}^T`); scale and translation then fit the centres in least squares:
    :math:`s = \sum_i (t_i - \bar t)^T R (x_i - \bar x) / \sum_i \| x_i - \bar x \|^2`,
    :math:`\tau = \bar t - s R \bar x`. Why not :func:`umeyama_sim3` on the centres alone: a sparse rig's
    three or so centres are often nearly collinear (a forward-facing sweep, three neighbouring views on
    an arc), and the rotation about their line is then set by the small spread across it; each camera's
    orientation fixes the rotation however the centres lie, and orientation errors are what move a
    rendered view most.

    Args:
        source_c2w: ``(N, 4, 4)`` (or ``(N, 3, 4)``) camera-to-world, e.g. the estimated training cameras.
        target_c2w: ``(N, 4, 4)`` (or ``(N, 3, 4)``) the same cameras' ground truth, same axis convention.

    Returns:
        :class:`Sim3` with ``target ≈ result.apply_to_poses(source)``.

    Convention:
        Never returns NaN: fewer than 2 cameras, non-finite values, coincident centres (no scale) in
        either set, or centres whose best scale under the orientations' rotation is not positive (the
        orientations and the centres disagree about the rig, e.g. a mirrored set) raise
        :class:`DegenerateAlignmentError` saying which.
    """
    source = np.asarray(source_c2w, dtype=np.float64)
    target = np.asarray(target_c2w, dtype=np.float64)
    if source.ndim != 3 or source.shape[1:] not in ((4, 4), (3, 4)) or source.shape != target.shape:
        raise ValueError(f"source and target must both be (N, 4, 4) or (N, 3, 4), got {source.shape} and {target.shape}")
    n = source.shape[0]
    if n < 2:
        raise DegenerateAlignmentError(f"camera alignment needs at least 2 cameras, got {n}")
    if not (np.isfinite(source).all() and np.isfinite(target).all()):
        raise DegenerateAlignmentError("camera alignment got non-finite poses")
    u, _, vt = np.linalg.svd(np.einsum("nij,nkj->ik", target[:, :3, :3], source[:, :3, :3]))
    sign = np.eye(3)
    sign[2, 2] = np.sign(np.linalg.det(u @ vt)) or 1.0
    rotation = u @ sign @ vt
    xs = source[:, :3, 3] - source[:, :3, 3].mean(axis=0)
    xt = target[:, :3, 3] - target[:, :3, 3].mean(axis=0)
    for label, centred, pts in (("source", xs, source[:, :3, 3]), ("target", xt, target[:, :3, 3])):
        if np.sqrt((centred**2).sum(axis=1).max()) <= 1e-12 * max(np.abs(pts).max(), 1.0):
            raise DegenerateAlignmentError(f"the {label} camera centres are coincident: their spread gives no scale")
    scale = float(np.sum(xt * (xs @ rotation.T)) / np.sum(xs**2))
    if scale <= 0:
        raise DegenerateAlignmentError(
            "the camera centres do not fit the orientations' rotation with a positive scale "
            "(the two rigs disagree, e.g. one is mirrored)"
        )
    translation = target[:, :3, 3].mean(axis=0) - scale * rotation @ source[:, :3, 3].mean(axis=0)
    return Sim3(scale=scale, rotation=rotation, translation=translation)
