"""Low-frequency (textureless) region maps and the patch positions that lie inside them."""

from __future__ import annotations

from typing import Optional

import torch
import torch.nn.functional as F


def low_frequency_map(
    image: torch.Tensor,
    threshold: float = 0.035,
    blur_sigma: float = 2.5,
    window: int = 9,
    working_side: Optional[int] = 512,
) -> torch.Tensor:
    r"""Pixels whose neighbourhood carries little image detail.

    The image is converted to luminance (and, if its longer side exceeds ``working_side``, shrunk to
    it, so that the measure does not depend on the photo's resolution), smoothed with a Gaussian
    (``blur_sigma``), and its Sobel gradient magnitude :math:`\|\nabla I\|` averaged over a
    ``window`` x ``window`` box:

    .. math:: E(p) = \frac{1}{w^2}\sum_{q \in W(p)} \|\nabla (G_\sigma * I)(q)\|, \qquad
              \text{map}(p) = E(p) < \tau

    Args:
        image: ``(H, W, 3)`` or ``(H, W, 1)`` float in [0, 1] (channels last, as nerfstudio stores it).
        threshold: :math:`\tau` in intensity units per pixel (absolute, so a fully textured image has
            no low-frequency region at all).
        blur_sigma: Gaussian standard deviation in pixels (0 disables smoothing).
        window: averaging box size in pixels (odd).
        working_side: longer side at which the map is computed (None: the image's own); the result is
            brought back to the image size by nearest neighbour.

    Returns:
        ``(H, W)`` bool.

    Convention:
        A constant image is entirely low-frequency; a 1x1 image is its single pixel. Non-finite pixels
        count as high-frequency (never sampled).
    """
    import kornia

    if image.ndim != 3 or image.shape[-1] not in (1, 3, 4):
        raise ValueError(f"image must be (H, W, 1|3|4), got {tuple(image.shape)}")
    img = image[..., :3].float()
    finite = torch.isfinite(img).all(dim=-1)
    img = torch.nan_to_num(img, nan=0.0, posinf=1.0, neginf=0.0)
    gray = img.mean(dim=-1) if img.shape[-1] == 1 else kornia.color.rgb_to_grayscale(img.permute(2, 0, 1))[0]
    gray = gray[None, None]
    full_size = gray.shape[-2:]
    if working_side is not None and max(full_size) > working_side:
        scale = working_side / max(full_size)
        size = (max(1, round(full_size[0] * scale)), max(1, round(full_size[1] * scale)))
        gray = F.interpolate(gray, size=size, mode="area")
    height, width = gray.shape[-2:]
    if blur_sigma > 0 and min(height, width) >= 3:
        ksize = max(3, int(2 * round(3 * blur_sigma) + 1))
        ksize = min(ksize, (min(height, width) // 2) * 2 + 1)
        gray = kornia.filters.gaussian_blur2d(gray, (ksize, ksize), (blur_sigma, blur_sigma), border_type="replicate")
    grad = kornia.filters.spatial_gradient(gray, mode="sobel", normalized=False)  # (1, 1, 2, H, W)
    magnitude = grad.pow(2).sum(dim=2).sqrt()
    if window > 1:
        magnitude = F.avg_pool2d(F.pad(magnitude, [window // 2] * 4, mode="replicate"), window, stride=1)
    region = magnitude < threshold
    if region.shape[-2:] != full_size:
        region = F.interpolate(region.float(), size=tuple(full_size), mode="nearest") > 0.5
    return region[0, 0] & finite


def patch_origins(region: torch.Tensor, patch_size: int) -> torch.Tensor:
    """Top-left corners of the ``patch_size`` x ``patch_size`` patches lying entirely in ``region``.

    Args:
        region: ``(H, W)`` bool map.
        patch_size: ``P >= 1``.

    Returns:
        ``(K, 2)`` long ``(y, x)``; empty ``(0, 2)`` when the image is smaller than a patch or no
        patch fits.
    """
    if region.ndim != 2:
        raise ValueError(f"region must be (H, W), got {tuple(region.shape)}")
    if patch_size < 1:
        raise ValueError(f"patch_size must be >= 1, got {patch_size}")
    height, width = region.shape
    if height < patch_size or width < patch_size:
        return torch.zeros((0, 2), dtype=torch.long)
    inside = -F.max_pool2d(-region.float()[None, None], patch_size, stride=1)[0, 0] > 0.5
    return torch.nonzero(inside, as_tuple=False).long()
