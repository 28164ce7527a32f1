r"""Training schedules of SparsePose-NeRF as pure functions of the step.

With :math:`t` the current step and :math:`T` the number of training steps:

- frequency annealing unmasks encoding bands over the first ``fraction * T`` steps,
- the low-frequency phase (patch sampling + Pearson loss :math:`L_U`) is :math:`t \le T/2`,
- the confidence depth loss weight :math:`\lambda` rises linearly from 0 at :math:`T/2` to
  ``max_weight`` (0.1 in the paper) at :math:`T`.

Convention shared by all of them: :math:`T \le 0` means "no schedule", i.e. every schedule sits at
its end value (all bands on, low-frequency phase over, :math:`\lambda` at its maximum); steps before 0
count as 0 and steps past the end keep the end value.
"""

from __future__ import annotations

import math
from typing import Literal

import torch

AnnealingWindow = Literal["linear", "cosine"]


def _fraction_done(step: float, span: float) -> float:
    if span <= 0 or not math.isfinite(span):
        return 1.0
    return min(max(float(step) / span, 0.0), 1.0)


def annealing_progress(step: float, total_steps: float, fraction: float = 1.0) -> float:
    """Fraction of the annealing done at ``step``: ``clip(t / (fraction * T), 0, 1)``.

    ``fraction <= 0`` means annealing is instantaneous (1.0 at every step).
    """
    if fraction <= 0:
        return 1.0
    return _fraction_done(step, fraction * total_steps)


def num_active_bands(progress: float, num_bands: int, start_bands: float = 0.0) -> float:
    r"""Continuous band count :math:`\alpha = s + (L - s)\,p` for progress :math:`p \in [0, 1]`."""
    if num_bands < 0:
        raise ValueError(f"num_bands must be >= 0, got {num_bands}")
    start = min(max(float(start_bands), 0.0), float(num_bands))
    progress = min(max(float(progress), 0.0), 1.0)
    return start + (num_bands - start) * progress


def frequency_mask(
    alpha: float | torch.Tensor, num_bands: int, window: AnnealingWindow = "cosine"
) -> torch.Tensor:
    r"""Per-band weights for coarse-to-fine annealing.

    For band :math:`l = 0 .. L-1` and :math:`x_l = \mathrm{clip}(\alpha - l, 0, 1)`:

    - ``linear`` (FreeNeRF): :math:`w_l = x_l` (ones below :math:`\lfloor\alpha\rfloor`, the fractional
      part at it, zeros above),
    - ``cosine`` (BARF / Nerfies): :math:`w_l = \tfrac{1}{2}(1 - \cos(\pi x_l))`.

    Args:
        alpha: number of active bands (scalar, may be a 0-d tensor), see :func:`num_active_bands`.
        num_bands: :math:`L`.
        window: ``"linear"`` or ``"cosine"``.

    Returns:
        ``(L,)`` float32 weights in [0, 1]; all ones for :math:`\alpha \ge L`, all zeros for
        :math:`\alpha \le 0`; empty for :math:`L = 0`.

    Example:
        >>> frequency_mask(2.5, 4, "linear")
        tensor([1.0000, 1.0000, 0.5000, 0.0000])
    """
    if window not in ("linear", "cosine"):
        raise ValueError(f"window must be 'linear' or 'cosine', got {window!r}")
    alpha_t = torch.as_tensor(alpha, dtype=torch.float32)
    if not torch.isfinite(alpha_t):
        raise ValueError(f"alpha must be finite, got {float(alpha_t)}")
    bands = torch.arange(num_bands, dtype=torch.float32, device=alpha_t.device)
    x = (alpha_t - bands).clamp(0.0, 1.0)
    if window == "linear":
        return x
    return 0.5 * (1.0 - torch.cos(math.pi * x))


def low_frequency_phase(step: float, total_steps: float, end_fraction: float = 0.5) -> bool:
    r"""True while patch sampling and :math:`L_U` are on: :math:`t \le` ``end_fraction`` :math:`\cdot T`."""
    if total_steps <= 0:
        return False
    return float(step) <= end_fraction * float(total_steps)


def confidence_loss_weight(
    step: float, total_steps: float, max_weight: float = 0.1, start_fraction: float = 0.5
) -> float:
    r""":math:`\lambda(t)`: 0 until ``start_fraction * T``, then linear to ``max_weight`` at :math:`T`.

    .. math:: \lambda(t) = \lambda_{max}\,\mathrm{clip}\!\left(\frac{t - sT}{(1 - s)T}, 0, 1\right)
    """
    if total_steps <= 0:
        return float(max_weight)
    start = start_fraction * float(total_steps)
    return float(max_weight) * _fraction_done(float(step) - start, float(total_steps) - start)
