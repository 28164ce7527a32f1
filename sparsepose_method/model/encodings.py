"""Position encodings whose frequency bands are unmasked coarse-to-fine during training.

Both encodings keep their band weights in a persistent buffer, so a checkpoint carries the exact
annealing state: ``ns-render``, ``ns-eval``, the viewer and resumed training see the encoding the
trainer had, not one recomputed from a step counter.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from nerfstudio.field_components.encodings import HashEncoding
from torch import nn

from sparsepose_method.model.schedules import AnnealingWindow, frequency_mask


class _AnnealedBands(nn.Module):
    """Holds ``band_weights`` ``(L,)``, a persistent buffer (all ones = no annealing)."""

    def __init__(self, num_bands: int):
        super().__init__()
        self.num_bands = num_bands
        self.register_buffer("band_weights", torch.ones(num_bands), persistent=True)

    def set_active_bands(self, alpha: float, window: AnnealingWindow) -> None:
        """Set the weights to :func:`frequency_mask` of ``alpha`` active bands."""
        self.band_weights.copy_(frequency_mask(alpha, self.num_bands, window).to(self.band_weights))


class AnnealedPositionalEncoding(_AnnealedBands):
    r"""NeRF's sin/cos encoding with per-frequency weights (FreeNeRF / BARF annealing).

    .. math::
        \gamma(x) = \big[x,\; w_l \sin(2^l \pi x),\; w_l \cos(2^l \pi x)\big]_{l=0}^{L-1}

    Args:
        in_dim: input dimension ``D``.
        num_frequencies: ``L``.
        include_input: prepend ``x`` itself (always unmasked, so the field is never input-free).

    Shapes:
        input ``(..., D)`` in [0, 1], output ``(..., D * (2 L + include_input))``.
    """

    def __init__(self, in_dim: int = 3, num_frequencies: int = 10, include_input: bool = True):
        super().__init__(num_frequencies)
        self.in_dim = in_dim
        self.include_input = include_input
        self.register_buffer("frequencies", 2.0 ** torch.arange(num_frequencies, dtype=torch.float32), persistent=False)

    def get_out_dim(self) -> int:
        return self.in_dim * (2 * self.num_bands + int(self.include_input))

    def forward(self, positions: torch.Tensor) -> torch.Tensor:
        # [0, 1] -> [-pi, pi] so the lowest band spans the box once.
        scaled = (2.0 * positions - 1.0)[..., None] * math.pi * self.frequencies  # (..., D, L)
        weights = self.band_weights.to(scaled.dtype)
        encoded = torch.cat([torch.sin(scaled) * weights, torch.cos(scaled) * weights], dim=-1)
        encoded = encoded.flatten(start_dim=-2)
        return torch.cat([positions, encoded], dim=-1) if self.include_input else encoded


class AnnealedHashEncoding(_AnnealedBands):
    """Multi-resolution hash grid (Instant-NGP) whose levels are weighted coarse-to-fine.

    Level ``l`` plays the role of frequency band ``l``: its ``F`` features are multiplied by
    ``band_weights[l]``.

    Shapes:
        input ``(..., 3)`` in [0, 1], output ``(..., L * F)``.
    """

    def __init__(
        self,
        num_levels: int = 16,
        min_res: int = 16,
        max_res: int = 2048,
        log2_hashmap_size: int = 19,
        features_per_level: int = 2,
        implementation: Literal["tcnn", "torch"] = "torch",
    ):
        super().__init__(num_levels)
        self.features_per_level = features_per_level
        self.grid = HashEncoding(
            num_levels=num_levels,
            min_res=min_res,
            max_res=max_res,
            log2_hashmap_size=log2_hashmap_size,
            features_per_level=features_per_level,
            implementation=implementation,
        )

    def get_out_dim(self) -> int:
        return self.num_bands * self.features_per_level

    def forward(self, positions: torch.Tensor) -> torch.Tensor:
        features = self.grid(positions)
        weights = self.band_weights.to(features.dtype).repeat_interleave(self.features_per_level)
        return features * weights
