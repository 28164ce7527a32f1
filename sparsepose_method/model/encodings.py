"""Position encodings whose frequency bands are unmasked coarse-to-fine during training.

Both encodings keep their band weights in a persistent buffer, so a checkpoint carries the exact
annealing state: ``ns-render``, ``ns-eval``, the viewer and resumed training see the encoding the
trainer had, not one recomputed from a step counter.
"""

from __future__ import annotations

import math
from typing import Literal, Optional

import numpy as np
import torch
from nerfstudio.field_components.encodings import HashEncoding
from torch import nn

from sparsepose_method.model.schedules import AnnealingWindow, frequency_mask


class _GatherRows(torch.autograd.Function):
    """``table[index]`` whose backward scatters with ``index_add_`` (several times faster on the CPU than
    the sort-based backward of ``embedding`` or advanced indexing)."""

    @staticmethod
    def forward(ctx, table: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(index)
        ctx.num_rows = table.shape[0]
        return table.index_select(0, index.reshape(-1)).reshape(*index.shape, table.shape[1])

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        (index,) = ctx.saved_tensors
        grad_table = torch.zeros(ctx.num_rows, grad.shape[-1], dtype=grad.dtype, device=grad.device)
        grad_table.index_add_(0, index.reshape(-1), grad.reshape(-1, grad.shape[-1]))
        return grad_table, None


class HashGrid(nn.Module):
    r"""Multi-resolution hash grid (Instant-NGP), vectorized for the CPU.

    Level :math:`l` has resolution :math:`N_l = \lfloor N_{min} b^l \rfloor`. Levels whose
    :math:`(N_l + 1)^3` vertices fit in the table are indexed densely (no collisions), finer ones by the
    Instant-NGP spatial hash :math:`(x \cdot 1) \oplus (y \cdot 2654435761) \oplus (z \cdot 805459861)
    \bmod T`. The 8 corner indices and trilinear weights are built per axis and combined by
    broadcasting, and the feature gather scatters its gradient with ``index_add_``.

    Args:
        num_levels: ``L``; min_res / max_res: :math:`N_0` / :math:`N_{L-1}`; log2_hashmap_size:
            :math:`\log_2 T`; features_per_level: ``F``; init_scale: table values start in
            :math:`\pm` this.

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
        init_scale: float = 1e-3,
    ):
        super().__init__()
        self.num_levels = num_levels
        self.features_per_level = features_per_level
        self.table_size = 2**log2_hashmap_size
        growth = np.exp((np.log(max_res) - np.log(min_res)) / (num_levels - 1)) if num_levels > 1 else 1.0
        # The tiny epsilon keeps exact powers (e.g. 64 = 16 * 2^2) from flooring to one less.
        resolutions = np.floor(min_res * growth ** np.arange(num_levels) * (1 + 1e-9)).astype(np.int64)
        vertices = resolutions + 1
        dense = vertices**3 <= self.table_size
        strides = np.stack([np.ones_like(vertices), vertices, vertices * vertices], axis=-1)
        primes = np.array([1, 2654435761, 805459861], dtype=np.int64)
        num_dense = int(dense.sum())
        if not dense[:num_dense].all():  # resolutions grow, so dense levels come first
            raise ValueError("hash grid levels must have non-decreasing resolutions")
        self.num_dense_levels = num_dense
        multipliers = np.where(dense[:, None], strides, primes)
        # int32 arithmetic that wraps around keeps exactly the low bits of the 64-bit products, and the
        # table size is a power of two, so the hash is unchanged; dense indices are < table size.
        multipliers = ((multipliers + 2**31) % 2**32 - 2**31).astype(np.int32)
        self.register_buffer("resolutions", torch.from_numpy(resolutions).float(), persistent=False)
        self.register_buffer("dense_levels", torch.from_numpy(dense), persistent=False)
        self.register_buffer("axis_multipliers", torch.from_numpy(multipliers), persistent=False)
        offsets = np.arange(num_levels, dtype=np.int64) * self.table_size
        if offsets[-1] + self.table_size > 2**31 - 1:
            raise ValueError("hash grid too large for int32 indices: lower num_levels or log2_hashmap_size")
        self.register_buffer("level_offsets", torch.from_numpy(offsets.astype(np.int32)), persistent=False)
        table = (torch.rand(self.table_size * num_levels, features_per_level) * 2 - 1) * init_scale
        self.hash_table = nn.Parameter(table)

    def get_out_dim(self) -> int:
        return self.num_levels * self.features_per_level

    def corner_indices(self, lower: torch.Tensor) -> torch.Tensor:
        """Table rows ``(P, K, 8)`` (int64) of the 8 cell corners above ``lower`` ``(P, K, 3)`` int32, for
        the first ``K <= L`` levels."""
        count, levels = lower.shape[0], lower.shape[1]
        dense = min(self.num_dense_levels, levels)
        low = lower * self.axis_multipliers[:levels]  # per-axis term of the lower corner, (P, K, 3)
        high = low + self.axis_multipliers[:levels]  # ... and of the upper corner
        parts = []
        if dense > 0:
            lo, hi = low[:, :dense], high[:, :dense]
            x = torch.stack([lo[..., 0], hi[..., 0]], -1) + self.level_offsets[:dense, None]
            y, z = torch.stack([lo[..., 1], hi[..., 1]], -1), torch.stack([lo[..., 2], hi[..., 2]], -1)
            parts.append((x[..., :, None, None] + y[..., None, :, None] + z[..., None, None, :]).reshape(count, dense, 8))
        if dense < levels:
            lo, hi = low[:, dense:], high[:, dense:]
            x, y, z = (torch.stack([lo[..., a], hi[..., a]], -1) for a in range(3))
            hashed = (x[..., :, None, None] ^ y[..., None, :, None] ^ z[..., None, None, :]) & (self.table_size - 1)
            hashed = hashed + self.level_offsets[dense:levels, None, None, None]
            parts.append(hashed.reshape(count, levels - dense, 8))
        # index_add_ (the gather's backward) is much faster with int64 indices.
        return (torch.cat(parts, dim=1) if len(parts) > 1 else parts[0]).long()

    def forward(self, positions: torch.Tensor, num_levels: Optional[int] = None) -> torch.Tensor:
        """Encode ``positions`` ``(..., 3)``; ``num_levels`` ``K``: only the first K levels are looked up
        and the others are 0 (what a coarse-to-fine mask would leave of them, at a fraction of the cost).

        Convention: ``num_levels`` None or above ``L`` looks up every level; 0 gives all zeros.
        """
        batch_shape = positions.shape[:-1]
        points = positions.reshape(-1, 3).float()
        count = points.shape[0]
        levels = self.num_levels if num_levels is None else max(0, min(int(num_levels), self.num_levels))
        encoded = points.new_zeros(count, 0, self.features_per_level)
        if levels > 0:
            scaled = points[:, None, :] * self.resolutions[:levels, None]  # (P, K, 3)
            lower = torch.floor(scaled)
            frac = scaled - lower
            features = _GatherRows.apply(self.hash_table, self.corner_indices(lower.to(torch.int32)))  # (P, K, 8, F)
            axis_weights = torch.stack([1.0 - frac, frac], dim=-1)  # (P, K, 3, 2)
            weights = (
                axis_weights[:, :, 0, :, None, None] * axis_weights[:, :, 1, None, :, None] * axis_weights[:, :, 2, None, None, :]
            ).reshape(count, levels, 1, 8)
            encoded = torch.matmul(weights, features.to(weights.dtype)).squeeze(-2)  # (P, K, F)
        if levels < self.num_levels:  # the levels not looked up are 0 (allocated only when there are any)
            encoded = torch.cat([encoded, points.new_zeros(count, self.num_levels - levels, self.features_per_level)], dim=1)
        return encoded.reshape(*batch_shape, self.num_levels * self.features_per_level)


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
        self.grid: nn.Module = make_hash_grid(num_levels, min_res, max_res, log2_hashmap_size, features_per_level, implementation)

    def get_out_dim(self) -> int:
        return self.num_bands * self.features_per_level

    def active_levels(self) -> int:
        """Levels up to the last with a non-zero weight (the mask is coarse-to-fine, so the rest are 0)."""
        nonzero = torch.nonzero(self.band_weights > 0)
        return int(nonzero.max()) + 1 if len(nonzero) else 0

    def forward(self, positions: torch.Tensor) -> torch.Tensor:
        if isinstance(self.grid, HashGrid):
            # Levels the mask zeroes are not looked up: the same output and gradients, and a training step
            # 1.1-1.6x faster while the annealing opens (benchmarks/results/speed/throughput.md).
            features = self.grid(positions, num_levels=self.active_levels())
        else:
            features = self.grid(positions)
        weights = self.band_weights.to(features.dtype).repeat_interleave(self.features_per_level)
        return features * weights


def make_hash_grid(
    num_levels: int,
    min_res: int,
    max_res: int,
    log2_hashmap_size: int,
    features_per_level: int,
    implementation: Literal["tcnn", "torch"] = "torch",
) -> nn.Module:
    """tiny-cuda-nn's fused grid (through nerfstudio) when asked for and installed, else :class:`HashGrid`."""
    if implementation == "tcnn":
        from nerfstudio.field_components.encodings import TCNN_EXISTS

        if TCNN_EXISTS:
            return HashEncoding(num_levels, min_res, max_res, log2_hashmap_size, features_per_level, implementation="tcnn")
    return HashGrid(num_levels, min_res, max_res, log2_hashmap_size, features_per_level)
