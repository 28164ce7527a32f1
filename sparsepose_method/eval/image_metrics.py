"""Image quality metrics: PSNR and SSIM always, LPIPS only when its weights are already on disk."""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Optional

import torch


def psnr(pred: torch.Tensor, target: torch.Tensor, data_range: float = 1.0) -> torch.Tensor:
    r"""Peak signal-to-noise ratio :math:`10 \log_{10}(R^2 / \mathrm{MSE})` over all elements.

    Args:
        pred, target: same shape, values in ``[0, data_range]``.

    Returns:
        0-d float32 tensor in dB; ``inf`` for identical images.
    """
    if pred.shape != target.shape:
        raise ValueError(f"pred {tuple(pred.shape)} and target {tuple(target.shape)} must have the same shape")
    mse = torch.mean((pred.float() - target.float()) ** 2)
    return 10.0 * torch.log10(data_range**2 / mse)


def ssim(pred: torch.Tensor, target: torch.Tensor, data_range: float = 1.0) -> torch.Tensor:
    """Structural similarity (Gaussian window 11, sigma 1.5), torchmetrics' implementation.

    Args:
        pred, target: ``(B, 3, H, W)``.

    Returns:
        0-d tensor, mean SSIM.
    """
    from torchmetrics.functional import structural_similarity_index_measure

    if pred.ndim != 4 or pred.shape != target.shape:
        raise ValueError(f"pred and target must both be (B, C, H, W), got {tuple(pred.shape)} and {tuple(target.shape)}")
    return structural_similarity_index_measure(pred.float(), target.float(), data_range=data_range)


def alexnet_weights_path() -> Path:
    """Where torchvision keeps the ImageNet AlexNet weights that LPIPS(alex) loads."""
    from torchvision.models import AlexNet_Weights

    file_name = AlexNet_Weights.IMAGENET1K_V1.url.rsplit("/", 1)[-1]
    return Path(torch.hub.get_dir()) / "checkpoints" / file_name


def lpips_available() -> bool:
    """True when LPIPS can be built without a download."""
    return alexnet_weights_path().is_file()


class LazyLPIPS:
    """LPIPS(alex) built on first use when its weights are on disk, else ``None`` with one log line.

    Calling it returns a 0-d tensor or ``None`` ("unavailable"); it never downloads anything.
    """

    def __init__(self) -> None:
        self._metric: Optional[Callable[[torch.Tensor, torch.Tensor], torch.Tensor]] = None
        self._checked = False

    def __call__(self, pred: torch.Tensor, target: torch.Tensor) -> Optional[torch.Tensor]:
        """``pred``, ``target``: ``(B, 3, H, W)`` in [0, 1]."""
        if not self._checked:
            self._checked = True
            if lpips_available():
                from torchmetrics.image.lpip import LearnedPerceptualImagePatchSimilarity

                self._metric = LearnedPerceptualImagePatchSimilarity(net_type="alex", normalize=True)
            else:
                message = (
                    f"LPIPS is unavailable: the AlexNet weights are not at {alexnet_weights_path()} and sparsepose "
                    "never downloads them. Put the file there to get LPIPS."
                )
                from nerfstudio.utils.rich_utils import CONSOLE

                CONSOLE.print(f"[yellow]sparsepose: {message}")
        if self._metric is None:
            return None
        metric = self._metric.to(pred.device)
        return metric(pred.clamp(0.0, 1.0), target.clamp(0.0, 1.0))
