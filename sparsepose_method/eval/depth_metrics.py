"""Depth-map accuracy against reference points (e.g. matches triangulated with ground-truth poses)."""

from __future__ import annotations

from typing import Dict, Optional

import numpy as np


def sample_depth(depth: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear samples of an ``(H, W)`` map at ``(K, 2)`` pixel positions (pixel centres at +0.5).

    Convention: positions outside the image, or touching a NaN texel, give NaN.
    """
    depth = np.asarray(depth, dtype=np.float64)
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    h, w = depth.shape
    x, y = uv[:, 0] - 0.5, uv[:, 1] - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    out = np.full(len(uv), np.nan)
    ok = (x0 >= 0) & (y0 >= 0) & (x0 + 1 < w) & (y0 + 1 < h)
    if ok.any():
        fx, fy = x[ok] - x0[ok], y[ok] - y0[ok]
        a, b = depth[y0[ok], x0[ok]], depth[y0[ok], x0[ok] + 1]
        c, d = depth[y0[ok] + 1, x0[ok]], depth[y0[ok] + 1, x0[ok] + 1]
        out[ok] = (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy
    return out


def depth_accuracy(
    depth: np.ndarray, uv: np.ndarray, reference_z: np.ndarray, scale: float = 1.0, threshold: float = 0.05,
    confidence: Optional[np.ndarray] = None, min_confidence: float = 0.0,
) -> Dict[str, float]:
    r"""Relative error of ``scale * depth`` at reference points: :math:`|s \hat z - z| / z`.

    Args:
        depth: ``(H, W)`` z-depth map (NaN = unknown); uv ``(K, 2)``; reference_z ``(K,)`` > 0.
        scale: factor from the map's units to the reference's (e.g. the Sim(3) scale prior -> GT).
        confidence: optional ``(H, W)``; only points with confidence >= ``min_confidence`` count.

    Returns:
        ``num_points`` (reference points inside the image), ``within`` (fraction with relative error
        below ``threshold``; unknown depth counts as a miss), ``median_rel_error``.
        Convention: no reference point gives ``num_points = 0`` and NaN for the rest.
    """
    reference_z = np.asarray(reference_z, dtype=np.float64).reshape(-1)
    est = scale * sample_depth(depth, uv)
    h, w = np.asarray(depth).shape
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    inside = (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & (uv[:, 0] < w) & (uv[:, 1] < h) & (reference_z > 0)
    if confidence is not None:
        conf = sample_depth(confidence, uv)
        inside &= np.nan_to_num(conf, nan=0.0) >= min_confidence
    if not inside.any():
        return {"num_points": 0, "within": float("nan"), "median_rel_error": float("nan")}
    rel = np.abs(est[inside] - reference_z[inside]) / reference_z[inside]
    rel = np.where(np.isfinite(rel), rel, np.inf)
    return {"num_points": int(inside.sum()), "within": float((rel < threshold).mean()), "median_rel_error": float(np.median(rel))}
