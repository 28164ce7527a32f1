"""Pixel sampling over images of any sizes: random rays mixed with low-frequency depth patches."""

from __future__ import annotations

from typing import Dict, List, Optional, Sequence

import torch

from sparsepose_method.data.low_frequency import patch_origins
from sparsepose_method.errors import SparsePoseInputError

# Per-pixel entries copied from the image dicts into ray batches (when present).
PIXEL_KEYS = ("image", "depth", "confidence")


class PixelPool:
    """All pixels of a set of images, flattened, so that rays can be drawn uniformly across images of
    different sizes and patches addressed by offset arithmetic.

    Args:
        images: per-image dicts with ``image`` ``(H_i, W_i, C)`` and optionally ``depth``,
            ``confidence`` ``(H_i, W_i, 1)``, a patch region ``(H_i, W_i, 1)`` bool:
            ``depth_patch_region`` or, without it, ``low_frequency``, and ``mask`` ``(H_i, W_i, 1)`` bool
            (nerfstudio's: random rays are drawn from its True pixels only, as nerfstudio's pixel
            sampler does, and patches lie inside them).
        camera_indices: dataset index of each image (written into ``indices[:, 0]``).
        patch_size: ``P``; patch origins are precomputed inside each image's patch region.
    """

    def __init__(self, images: Sequence[Dict], camera_indices: Sequence[int], patch_size: int = 8):
        if len(images) == 0:
            raise ValueError("PixelPool needs at least one image")
        self.patch_size = patch_size
        self.heights = torch.tensor([int(d["image"].shape[0]) for d in images], dtype=torch.long)
        self.widths = torch.tensor([int(d["image"].shape[1]) for d in images], dtype=torch.long)
        counts = self.heights * self.widths
        self.offsets = torch.cat([torch.zeros(1, dtype=torch.long), counts.cumsum(0)])
        self.camera_indices = torch.tensor(list(camera_indices), dtype=torch.long)
        self.values: Dict[str, torch.Tensor] = {}
        for key in PIXEL_KEYS:
            if all(key in d for d in images):
                self.values[key] = torch.cat([d[key].reshape(-1, d[key].shape[-1]) for d in images])
        # Flat indices of the pixels random rays may hit: all of them unless an image has a mask.
        self.usable_pixels: Optional[torch.Tensor] = None
        if any("mask" in d for d in images):
            self.usable_pixels = torch.cat([
                self.offsets[i] + (torch.flatten(d["mask"][..., 0].bool()).nonzero()[:, 0] if "mask" in d
                                   else torch.arange(int(counts[i])))
                for i, d in enumerate(images)
            ])
            if len(self.usable_pixels) == 0:
                raise SparsePoseInputError(
                    "Every pixel of these images is masked out (0 everywhere in their masks).",
                    "Check the masks: nerfstudio's convention is 0 for a pixel to ignore, any other value for one to use.",
                )
        origins: List[torch.Tensor] = []
        for i, d in enumerate(images):
            region = d.get("depth_patch_region", d.get("low_frequency"))
            if region is None:
                continue
            if "mask" in d:
                region = region & d["mask"]
            yx = patch_origins(region[..., 0].bool(), patch_size)
            origins.append(torch.cat([torch.full((len(yx), 1), i, dtype=torch.long), yx], dim=1))
        self.patch_origins = torch.cat(origins) if origins else torch.zeros((0, 3), dtype=torch.long)
        dy, dx = torch.meshgrid(torch.arange(patch_size), torch.arange(patch_size), indexing="ij")
        self._patch_dy, self._patch_dx = dy.reshape(-1), dx.reshape(-1)

    @property
    def num_pixels(self) -> int:
        return int(self.offsets[-1])

    @property
    def can_sample_patches(self) -> bool:
        return len(self.patch_origins) > 0

    def _gather(self, image: torch.Tensor, y: torch.Tensor, x: torch.Tensor) -> Dict[str, torch.Tensor]:
        flat = self.offsets[image] + y * self.widths[image] + x
        batch = {key: values[flat] for key, values in self.values.items()}
        batch["indices"] = torch.stack([self.camera_indices[image], y, x], dim=-1)
        return batch

    def sample(
        self, num_rays: int, num_patches: int = 0, generator: Optional[torch.Generator] = None
    ) -> Dict[str, torch.Tensor]:
        """Draw a ray batch.

        Args:
            num_rays: total rays ``R``.
            num_patches: patches of ``P x P`` rays drawn uniformly among the precomputed patch origins
                (0 when there are none); ``num_patches * P * P`` must not exceed ``R``.

        Returns:
            ``image`` ``(R, C)``, ``indices`` ``(R, 3)`` long (camera, y, x), ``depth``/``confidence``
            ``(R, 1)`` when present, and ``patch_index`` ``(R,)`` long: ``k`` for the rays of patch ``k``
            (each patch contiguous, row-major, patches first), ``-1`` for random rays.
        """
        patch_rays = self.patch_size * self.patch_size
        if not self.can_sample_patches:
            num_patches = 0
        if num_patches * patch_rays > num_rays:
            raise ValueError(f"{num_patches} patches of {patch_rays} rays do not fit in {num_rays} rays")
        parts_image, parts_y, parts_x = [], [], []
        if num_patches > 0:
            pick = torch.randint(len(self.patch_origins), (num_patches,), generator=generator)
            origin = self.patch_origins[pick]  # (num_patches, 3)
            parts_image.append(origin[:, 0:1].expand(-1, patch_rays).reshape(-1))
            parts_y.append((origin[:, 1:2] + self._patch_dy).reshape(-1))
            parts_x.append((origin[:, 2:3] + self._patch_dx).reshape(-1))
        num_random = num_rays - num_patches * patch_rays
        if self.usable_pixels is None:
            flat = torch.randint(self.num_pixels, (num_random,), generator=generator)
        else:
            flat = self.usable_pixels[torch.randint(len(self.usable_pixels), (num_random,), generator=generator)]
        image = torch.searchsorted(self.offsets, flat, right=True) - 1
        local = flat - self.offsets[image]
        parts_image.append(image)
        parts_y.append(local // self.widths[image])
        parts_x.append(local % self.widths[image])
        batch = self._gather(torch.cat(parts_image), torch.cat(parts_y), torch.cat(parts_x))
        patch_index = torch.full((num_rays,), -1, dtype=torch.long)
        if num_patches > 0:
            patch_index[: num_patches * patch_rays] = torch.arange(num_patches).repeat_interleave(patch_rays)
        batch["patch_index"] = patch_index
        return batch
