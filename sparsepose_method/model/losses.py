"""Depth losses of SparsePose-NeRF: patch Pearson loss L_U, confidence-weighted loss L_M, the
prior-bounded free-space (occlusion) loss, and the depth smoothness of patches from unseen views."""

from __future__ import annotations

from typing import Literal, Optional

import torch
from torch import nn


def z_depth_to_ray_distance(z_depth: torch.Tensor, directions_norm: torch.Tensor) -> torch.Tensor:
    r"""Distance along a unit ray direction of the point at camera z-depth ``z_depth``.

    nerfstudio normalizes ray directions; ``directions_norm`` is the length the direction had when
    its camera-axis component was 1, so :math:`t = z \cdot \|d\|`.

    Args:
        z_depth: ``(..., 1)`` depth along the camera axis.
        directions_norm: ``(..., 1)`` from ``ray_bundle.metadata["directions_norm"]`` (>= 1).

    Returns:
        ``(..., 1)`` ray distance (NaN stays NaN).
    """
    if z_depth.shape != directions_norm.shape:
        raise ValueError(
            f"z_depth {tuple(z_depth.shape)} and directions_norm {tuple(directions_norm.shape)} must have the same shape"
        )
    return z_depth * directions_norm


def axial_directions_norm(directions: torch.Tensor, optical_axis: torch.Tensor, min_cosine: float = 0.05) -> torch.Tensor:
    r"""Ray distance per unit z-depth, :math:`1 / \cos\theta`, from the ray and its camera's optical axis.

    nerfstudio's ``directions_norm`` is this for perspective cameras (distorted or not), but 1 for its
    fisheye cameras, whose directions are generated unit length: taken as is, z-depth bounds and depth
    priors would be read as ray distances, short by :math:`\cos\theta` towards the edge of the view.

    Args:
        directions: ``(..., 3)`` unit ray directions.
        optical_axis: ``(..., 3)`` unit forward axis of each ray's camera, same frame.
        min_cosine: smallest cosine used (rays 87 degrees or more off the axis, which a fisheye can have,
            get ``1 / min_cosine`` instead of an unbounded or negative factor).

    Returns:
        ``(..., 1)``. Convention: for a pinhole ray it equals nerfstudio's ``directions_norm``.
    """
    if directions.shape != optical_axis.shape or directions.shape[-1] != 3:
        raise ValueError(f"directions {tuple(directions.shape)} and optical_axis {tuple(optical_axis.shape)} must be equal (..., 3)")
    cosine = (directions * optical_axis).sum(dim=-1, keepdim=True)
    return 1.0 / cosine.clamp(min=min_cosine)


def ray_distance_to_z_depth(distance: torch.Tensor, directions_norm: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`z_depth_to_ray_distance` (shapes ``(..., 1)``)."""
    if distance.shape != directions_norm.shape:
        raise ValueError(
            f"distance {tuple(distance.shape)} and directions_norm {tuple(directions_norm.shape)} must have the same shape"
        )
    return distance / directions_norm


def pearson_depth_loss(
    pred_depth: torch.Tensor,
    prior_depth: torch.Tensor,
    valid: Optional[torch.Tensor] = None,
    min_valid: int = 4,
    relative_eps: float = 1e-7,
) -> torch.Tensor:
    r"""Scale- and shift-invariant patch depth loss :math:`L_U = \frac{1}{|V|}\sum_{p \in V} (1 - \rho_p)`.

    For patch :math:`p` with rendered depths :math:`x` and prior depths :math:`y` over its valid pixels,

    .. math::
        \rho_p = \frac{\sum_i (x_i - \bar x)(y_i - \bar y)}
                      {\sqrt{\sum_i (x_i - \bar x)^2 + \epsilon_x}\,\sqrt{\sum_i (y_i - \bar y)^2}},
        \qquad \epsilon_x = n\,(\epsilon\,\bar x)^2

    so :math:`L_U \in [0, 2]`; :math:`\epsilon_x` (relative to the patch's own depth, at about float32
    resolution) keeps the gradient finite when the rendered patch is flat, and biases :math:`\rho` only
    for patches whose relative depth variation is near :math:`\epsilon`. Computed in float32 whatever
    the input precision.

    Args:
        pred_depth: ``(P, K)`` rendered depth of ``P`` patches of ``K`` pixels.
        prior_depth: ``(P, K)`` prior depth; non-finite values are invalid.
        valid: optional ``(P, K)`` bool mask of pixels to use (ANDed with finiteness of both inputs).
        min_valid: patches with fewer valid pixels are skipped.
        relative_eps: :math:`\epsilon`.

    Returns:
        0-d float32 tensor.

    Convention:
        A patch is skipped (not counted in :math:`|V|`) when it has fewer than ``min_valid`` valid
        pixels or its prior depth is constant (zero variance up to ``relative_eps``). With no patch
        left the loss is an exact 0 that still depends on ``pred_depth`` (zero gradient, never NaN).
        ``P = 0`` gives 0.

    Example:
        >>> x = torch.tensor([[1.0, 2.0, 3.0, 4.0]])
        >>> pearson_depth_loss(x, 10 * x + 5)
        tensor(0.)
    """
    if pred_depth.ndim != 2 or pred_depth.shape != prior_depth.shape:
        raise ValueError(
            f"pred_depth and prior_depth must both be (P, K), got {tuple(pred_depth.shape)} and {tuple(prior_depth.shape)}"
        )
    if valid is not None and valid.shape != pred_depth.shape:
        raise ValueError(f"valid must be (P, K) like the depths, got {tuple(valid.shape)}")
    with torch.autocast(device_type=pred_depth.device.type, enabled=False):
        x = pred_depth.float()
        y = prior_depth.float()
        mask = torch.isfinite(x) & torch.isfinite(y)
        if valid is not None:
            mask &= valid.bool()
        weights = mask.float()
        count = weights.sum(dim=1)
        safe_count = count.clamp(min=1.0)
        x0 = torch.where(mask, x, torch.zeros_like(x))
        y0 = torch.where(mask, y, torch.zeros_like(y))
        x_mean = x0.sum(dim=1) / safe_count
        y_mean = y0.sum(dim=1) / safe_count
        xc = (x0 - x_mean[:, None]) * weights
        yc = (y0 - y_mean[:, None]) * weights
        cov = (xc * yc).sum(dim=1)
        var_x = (xc * xc).sum(dim=1) + count * (relative_eps * x_mean.detach()) ** 2 + torch.finfo(torch.float32).tiny
        var_y = (yc * yc).sum(dim=1)
        informative = (count >= min_valid) & (var_y > count * (relative_eps * y_mean) ** 2) & (var_y > 0)
        safe_var_y = torch.where(informative, var_y, torch.ones_like(var_y))
        rho = cov / (var_x.sqrt() * safe_var_y.sqrt())
        per_patch = torch.where(informative, 1.0 - rho.clamp(-1.0, 1.0), torch.zeros_like(rho))
        num_used = informative.float().sum()
        total = per_patch.sum() + 0.0 * x0.sum()
        return total / num_used.clamp(min=1.0)


def confidence_depth_loss(
    pred_depth: torch.Tensor,
    prior_depth: torch.Tensor,
    confidence: torch.Tensor,
    kind: Literal["l1", "l2"] = "l1",
) -> torch.Tensor:
    r"""Confidence-weighted depth loss :math:`L_M = \sum_i c_i\,\ell(d_i - \hat d_i) / \sum_i c_i`.

    Args:
        pred_depth: ``(R, 1)`` or ``(R,)`` rendered depth (same units and kind as the prior: both ray
            distances or both z-depths, see :func:`z_depth_to_ray_distance`).
        prior_depth: same shape, prior depth; non-finite entries get weight 0.
        confidence: same shape, weights :math:`c_i \in [0, 1]` (non-finite or negative -> 0).
        kind: :math:`\ell(e) = |e|` (``"l1"``) or :math:`e^2` (``"l2"``).

    Returns:
        0-d float32 tensor, computed in float32.

    Convention:
        All-zero confidence (or no finite prior) gives an exact 0 that depends on ``pred_depth`` (zero
        gradient, never NaN); ``R = 0`` gives 0.
    """
    if not (pred_depth.shape == prior_depth.shape == confidence.shape):
        raise ValueError(
            "pred_depth, prior_depth and confidence must have the same shape (R, 1) or (R,), got "
            f"{tuple(pred_depth.shape)}, {tuple(prior_depth.shape)}, {tuple(confidence.shape)}"
        )
    if kind not in ("l1", "l2"):
        raise ValueError(f"kind must be 'l1' or 'l2', got {kind!r}")
    with torch.autocast(device_type=pred_depth.device.type, enabled=False):
        pred = pred_depth.float()
        prior = prior_depth.float()
        conf = confidence.float()
        usable = torch.isfinite(prior) & torch.isfinite(conf) & (conf > 0) & torch.isfinite(pred)
        weight = torch.where(usable, conf, torch.zeros_like(conf))
        error = torch.where(usable, pred - torch.where(usable, prior, torch.zeros_like(prior)), torch.zeros_like(pred))
        penalty = error.abs() if kind == "l1" else error * error
        return (weight * penalty).sum() / weight.sum().clamp(min=torch.finfo(torch.float32).tiny) + 0.0 * pred.sum()


def free_space_loss(
    weights: torch.Tensor,
    sample_ends: torch.Tensor,
    prior_depth: torch.Tensor,
    confidence: torch.Tensor,
    margin: float = 0.2,
) -> torch.Tensor:
    r"""Opacity a ray renders well in front of the prior's surface, confidence-weighted.

    FreeNeRF's occlusion regularization penalizes density in a fixed stretch of every ray next to
    the camera, which works with loose near bounds; near bounds taken from the prior's cloud are
    tight, so here the stretch ends, per ray, a ``margin`` short of the prior's depth:

    .. math::
        L_F = \frac{\sum_r c_r \sum_k w_{rk}\,[t^{end}_{rk} < (1 - m)\,\hat d_r]}{\sum_r c_r}

    (the weights of the samples that end before :math:`(1-m)\hat d_r`). :math:`L_F \in [0, 1]`. Unlike
    L_M, which sees only the expected depth, it catches a floater whose mass, averaged with a far
    surface behind it, still gives the prior's depth.

    Args:
        weights: ``(R, K, 1)`` rendering weights of the radiance field's samples.
        sample_ends: ``(R, K, 1)`` ray distance at which each sample ends.
        prior_depth: ``(R, 1)`` prior depth as ray distance (same units as ``sample_ends``); non-finite
            or non-positive entries get weight 0.
        confidence: ``(R, 1)`` prior confidence :math:`c_r \in [0, 1]` (non-finite or negative -> 0).
        margin: :math:`m \in [0, 1)`, the relative depth error of the prior the loss tolerates.

    Returns:
        0-d float32 tensor, computed in float32.

    Convention:
        All-zero confidence (or no usable prior) gives an exact 0 that depends on ``weights`` (zero
        gradient, never NaN); ``R = 0`` gives 0.
    """
    if weights.ndim != 3 or weights.shape[-1] != 1 or sample_ends.shape != weights.shape:
        raise ValueError(
            "weights and sample_ends must both have shape (R, K, 1), got "
            f"{tuple(weights.shape)} and {tuple(sample_ends.shape)}"
        )
    expected = (weights.shape[0], 1)
    if tuple(prior_depth.shape) != expected or tuple(confidence.shape) != expected:
        raise ValueError(
            f"prior_depth and confidence must have shape (R, 1) = {expected}, got "
            f"{tuple(prior_depth.shape)} and {tuple(confidence.shape)}"
        )
    if not 0.0 <= margin < 1.0:
        raise ValueError(f"margin must be in [0, 1), got {margin}")
    with torch.autocast(device_type=weights.device.type, enabled=False):
        prior = prior_depth.float()
        conf = confidence.float()
        usable = torch.isfinite(prior) & (prior > 0) & torch.isfinite(conf) & (conf > 0)
        ray_weight = torch.where(usable, conf, torch.zeros_like(conf))
        limit = torch.where(usable, (1.0 - margin) * prior, torch.zeros_like(prior))
        in_front = sample_ends.float() < limit[:, None, :]
        opacity_in_front = torch.where(in_front, weights.float(), torch.zeros_like(weights, dtype=torch.float32)).sum(dim=(1, 2))
        total = (ray_weight[:, 0] * opacity_in_front).sum()
        return total / ray_weight.sum().clamp(min=torch.finfo(torch.float32).tiny) + 0.0 * weights.sum()


def depth_smoothness_loss(depth_patches: torch.Tensor) -> torch.Tensor:
    r"""RegNeRF's depth smoothness, on each patch's depth relative to its own mean.

    For patch :math:`p` with depths :math:`d` and mean :math:`\bar d_p` (held constant),

    .. math::
        L_S = \frac{1}{|V|}\sum_{p \in V} \frac{1}{|E|}\sum_{(i, j) \in E}
              \left(\frac{d_i - d_j}{\bar d_p}\right)^2

    over the horizontally and vertically adjacent pixel pairs :math:`E`. Dividing by the patch's depth
    makes it a relative roughness, the same for a near and a far patch of one shape (RegNeRF's
    absolute form would let far patches dominate a forward-facing scene).

    Args:
        depth_patches: ``(P, S, S)`` rendered depths of ``P`` square patches of side ``S``.

    Returns:
        0-d float32 tensor, computed in float32.

    Convention:
        Patches with a non-finite or non-positive mean depth are skipped (not in :math:`V`); with none
        left, or ``P = 0``, or ``S = 1`` (no adjacent pairs), the loss is an exact 0 that depends on
        ``depth_patches`` (zero gradient, never NaN).
    """
    if depth_patches.ndim != 3 or depth_patches.shape[1] != depth_patches.shape[2]:
        raise ValueError(f"depth_patches must be (P, S, S), got {tuple(depth_patches.shape)}")
    with torch.autocast(device_type=depth_patches.device.type, enabled=False):
        depth = depth_patches.float()
        mean = depth.detach().mean(dim=(1, 2))
        usable = torch.isfinite(mean) & (mean > 0) & torch.isfinite(depth).all(dim=2).all(dim=1)
        safe = torch.where(usable[:, None, None], depth, torch.ones_like(depth))
        relative = safe / torch.where(usable, mean, torch.ones_like(mean))[:, None, None]
        across = (relative[:, :, 1:] - relative[:, :, :-1]).pow(2)
        down = (relative[:, 1:, :] - relative[:, :-1, :]).pow(2)
        pairs = across.shape[1] * across.shape[2] + down.shape[1] * down.shape[2]
        if pairs == 0:
            return 0.0 * depth_patches.float().nan_to_num().sum()
        per_patch = (across.sum(dim=(1, 2)) + down.sum(dim=(1, 2))) / pairs
        total = torch.where(usable, per_patch, torch.zeros_like(per_patch)).sum()
        return total / usable.float().sum().clamp(min=1.0) + 0.0 * safe.sum()


class PearsonDepthLoss(nn.Module):
    """Module form of :func:`pearson_depth_loss`."""

    def __init__(self, min_valid: int = 4, relative_eps: float = 1e-7):
        super().__init__()
        self.min_valid = min_valid
        self.relative_eps = relative_eps

    def forward(self, pred_depth: torch.Tensor, prior_depth: torch.Tensor, valid: Optional[torch.Tensor] = None):
        return pearson_depth_loss(pred_depth, prior_depth, valid, self.min_valid, self.relative_eps)


class ConfidenceDepthLoss(nn.Module):
    """Module form of :func:`confidence_depth_loss`."""

    def __init__(self, kind: Literal["l1", "l2"] = "l1"):
        super().__init__()
        self.kind = kind

    def forward(self, pred_depth: torch.Tensor, prior_depth: torch.Tensor, confidence: torch.Tensor):
        return confidence_depth_loss(pred_depth, prior_depth, confidence, self.kind)
