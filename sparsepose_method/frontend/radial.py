"""Radial lens distortion from the matches: COLMAP's SIMPLE_RADIAL term, kept where the views pin it.

A pinhole bundle adjustment of few views trades a lens's barrel or pincushion into the focal length.
:func:`estimate_radial` re-adjusts the feature model through a one-coefficient radial lens
(``u_d = u (1 + k1 |u|^2)`` in normalized coordinates; OpenCV's and nerfstudio's ``k1``) and keeps it
when the matches ask for it: the fit improves by more than a likelihood-ratio bound and the coefficient
is one a real lens has. The prior then carries the lens (``lens_model`` ``opencv``, ``distortion``
``[k1, 0, 0, 0, 0, 0]``), so the dense stage works on the photos' pinhole views and training and
exports use the lens (:mod:`sparsepose_method.lens`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Optional

import numpy as np

from sparsepose_method.frontend.sfm import SparseModel

CHI2_1DOF_999 = 10.83
"""99.9% quantile of the chi-square distribution with one degree of freedom."""


@dataclass
class RadialSettings:
    """When the classical backend keeps a radial term (``FrontendSettings.radial``)."""

    enabled: bool = True
    """Estimate the term at all (``--radial off`` keeps every camera a pinhole)."""
    min_chi2_gain: float = CHI2_1DOF_999
    """The fit must improve by at least this likelihood-ratio statistic, ``2 (C_pinhole - C_radial) / sigma^2``."""
    max_abs_k1: float = 0.3
    """Larger coefficients are not a phone's or a camera's lens (fox 0.06, the beer can 0.03-0.1 in
    their COLMAP models) but the term absorbing something else; such an estimate is dropped."""
    min_views: int = 3
    """Fewest registered views: two views do not separate the lens from the structure."""


def likelihood_ratio(cost_without: float, cost_with: float, num_observations: int, num_parameters: int) -> float:
    r"""Likelihood-ratio statistic :math:`2 (C_0 - C_1) / \sigma^2` of one extra parameter, with
    :math:`\sigma^2 = 2 C_1 / (2 O - P)` the noise level of the larger model's residuals
    (``O`` observations of two coordinates, ``P`` free parameters).

    Convention: a non-positive improvement gives 0; fewer residuals than parameters gives 0.
    """
    dof = 2 * int(num_observations) - int(num_parameters)
    if dof <= 0 or not cost_with > 0:
        return 0.0
    sigma2 = 2.0 * float(cost_with) / dof
    return max(2.0 * (float(cost_without) - float(cost_with)) / sigma2, 0.0)


def estimate_radial(model: SparseModel, sizes: np.ndarray, refine_focal: bool,
                    settings: Optional[RadialSettings] = None) -> Dict[str, object]:
    """The feature model re-adjusted through a radial lens, and whether to keep it.

    Args:
        model: a feature model whose registered views share one camera (``sizes`` ``(N, 2)`` equal).
        refine_focal: refine the focal together with the coefficient (False: a known focal stays).

    Returns ``{"kept": bool, "k1": coefficient (0 when not estimated), "chi2_gain": likelihood ratio,
    "model": the radial model where kept else ``model``, "why": a phrase}``.

    Convention: fewer than ``settings.min_views`` registered views, photos of several sizes or the
    setting off: not estimated, ``kept`` False, ``k1`` 0.
    """
    from sparsepose_method.frontend.colmap_model import (
        adjust, adjusted_with_radial, read_back, reprojection_errors, soft_l1_cost, to_reconstruction,
    )

    settings = settings or RadialSettings()
    sizes = np.asarray(sizes)
    out: Dict[str, object] = {"kept": False, "k1": 0.0, "chi2_gain": 0.0, "model": model}
    if not settings.enabled:
        return {**out, "why": "radial term off"}
    if model.num_registered < settings.min_views or not (sizes == sizes[0]).all():
        return {**out, "why": f"not estimated (fewer than {settings.min_views} views or photos of several sizes)"}
    rec, ids = to_reconstruction(model, sizes, float(model.intrinsics[0, 0, 0]))
    adjust(rec, refine_focal=refine_focal)
    pinhole = read_back(model, rec, ids)
    cost_pinhole = soft_l1_cost(reprojection_errors(pinhole))
    radial_model, k1, cost_radial = adjusted_with_radial(pinhole, sizes, refine_focal)
    params = 3 * len(model.points) + 6 * (model.num_registered - 1) - 1 + int(refine_focal) + 1
    gain = likelihood_ratio(cost_pinhole, cost_radial, len(model.obs_uv), params)
    out.update(k1=float(k1), chi2_gain=float(gain))
    if gain < settings.min_chi2_gain:
        return {**out, "why": f"k1 {k1:+.3f} not pinned by the matches (fit gain {gain:.1f} < {settings.min_chi2_gain:g})"}
    if abs(k1) > settings.max_abs_k1:
        return {**out, "why": f"k1 {k1:+.3f} beyond a real lens's (|k1| > {settings.max_abs_k1:g}): dropped"}
    return {**out, "kept": True, "model": radial_model,
            "why": f"k1 {k1:+.3f} (fit gain {gain:.1f}), focal {pinhole.focal_relative:.3f} -> {radial_model.focal_relative:.3f} x longer side"}
