"""Image quality metrics: PSNR and SSIM always; LPIPS when its AlexNet weights can be had (already in
the torch cache, or fetched once the way torchvision fetches them), else reported unavailable.

The model logs them while it trains and ``eval/`` reports them; they live at the package's top level so
that ``model/`` never imports ``eval/`` (imports run one way: frontend -> data -> model -> eval)."""

from __future__ import annotations

import os
import socket
from pathlib import Path
from typing import Callable, Dict, Optional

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
    return psnr_from_mse(torch.mean((pred.float() - target.float()) ** 2), data_range)


def psnr_from_mse(mse: torch.Tensor, data_range: float = 1.0) -> torch.Tensor:
    r""":math:`10 \log_{10}(R^2 / \mathrm{MSE})` of an already computed mean squared error (any shape, elementwise).

    Convention: an MSE of 0 gives ``inf``.
    """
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


def masked_image_metrics(
    pred: torch.Tensor, target: torch.Tensor, mask: Optional[torch.Tensor], lpips: Optional[Callable] = None
) -> Dict[str, float]:
    r"""PSNR, SSIM and (with ``lpips``) LPIPS of an image that ignore its masked pixels.

    Args:
        pred, target: ``(B, 3, H, W)`` in [0, 1].
        mask: ``(B, 1, H, W)`` bool, True where a pixel is scored (nerfstudio's masks), or None: all.
        lpips: a callable of ``(pred, target)`` returning a 0-d tensor or None (:class:`LazyLPIPS`).

    Returns:
        ``psnr`` from the mean squared error over the scored pixels; ``ssim`` the mean of SSIM's map over
        them; ``lpips`` of ``target`` with its masked pixels replaced by ``pred``'s (LPIPS has no map to
        average), when available.

    Convention: the masked pixels of ``target`` change none of the three; a mask with no scored pixel
    gives NaN for PSNR and SSIM.
    """
    from torchmetrics.functional import structural_similarity_index_measure

    if pred.ndim != 4 or pred.shape != target.shape:
        raise ValueError(f"pred and target must both be (B, C, H, W), got {tuple(pred.shape)} and {tuple(target.shape)}")
    if mask is None:
        mask = torch.ones_like(pred[:, :1], dtype=torch.bool)
    if mask.shape != (pred.shape[0], 1, *pred.shape[2:]):
        raise ValueError(f"mask must be (B, 1, H, W) = {(pred.shape[0], 1, *pred.shape[2:])}, got {tuple(mask.shape)}")
    pred, mask = pred.float(), mask.bool()
    # Masked pixels of the target take the prediction's values, so that nothing depends on them.
    target = torch.where(mask, target.float(), pred)
    scored = mask.expand_as(pred)
    squared = (pred - target) ** 2
    mse = squared[scored].mean() if scored.any() else torch.tensor(float("nan"))
    _, ssim_map = structural_similarity_index_measure(pred, target, data_range=1.0, return_full_image=True)
    metrics = {
        "psnr": float(psnr_from_mse(mse).item()),
        "ssim": float(ssim_map[scored].mean().item()) if scored.any() else float("nan"),
    }
    value = lpips(pred, target) if lpips is not None else None
    if value is not None:
        metrics["lpips"] = float(value.item())
    return metrics


def alexnet_weights_path() -> Path:
    """Where torchvision keeps the ImageNet AlexNet weights that LPIPS(alex) loads."""
    from torchvision.models import AlexNet_Weights

    file_name = AlexNet_Weights.IMAGENET1K_V1.url.rsplit("/", 1)[-1]
    return Path(torch.hub.get_dir()) / "checkpoints" / file_name


OFFLINE_ENV = "SPARSEPOSE_OFFLINE"
"""Set to 1 to never try a download (the tests set it)."""
DOWNLOAD_TIMEOUT_S = 20.0

_fetch_failure: Optional[str] = None
"""Why the one download attempt of this process failed (None: not tried, or it worked)."""
_fetch_tried = False


def lpips_available() -> bool:
    """True when LPIPS can be built without a download."""
    return alexnet_weights_path().is_file()


def ensure_lpips_weights() -> Optional[str]:
    """Make LPIPS' AlexNet weights available; returns None when they are, else why not.

    The weights are fetched at most once per process, with torchvision's URL and hash check, into the
    torch cache (where torchvision and nerfacto look), unless ``SPARSEPOSE_OFFLINE=1``. A failed or
    refused attempt is not retried.
    """
    global _fetch_failure, _fetch_tried
    path = alexnet_weights_path()
    if path.is_file():
        return None
    if os.environ.get(OFFLINE_ENV, "") not in ("", "0"):
        return f"{OFFLINE_ENV} is set, so they are not downloaded"
    if _fetch_tried:
        return _fetch_failure or "the download did not leave the file"
    _fetch_tried = True
    from torchvision.models import AlexNet_Weights

    url = AlexNet_Weights.IMAGENET1K_V1.url
    hash_prefix = path.stem.rsplit("-", 1)[-1]  # torchvision names files <name>-<sha256 prefix>.pth
    previous_timeout = socket.getdefaulttimeout()
    socket.setdefaulttimeout(DOWNLOAD_TIMEOUT_S)  # urllib has no timeout of its own: never hang offline
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.hub.download_url_to_file(url, str(path), hash_prefix=hash_prefix, progress=False)
    except Exception as exc:  # offline, refused, wrong hash: LPIPS is unavailable, training goes on
        _fetch_failure = f"fetching {url} failed ({type(exc).__name__}: {str(exc)[:120]})"
        return _fetch_failure
    finally:
        socket.setdefaulttimeout(previous_timeout)
    return None if path.is_file() else "the download did not leave the file"


class LazyLPIPS:
    """LPIPS(alex) built on first use when :func:`ensure_lpips_weights` has its weights, else ``None``
    with one log line.

    Calling it returns a 0-d tensor or ``None`` ("unavailable").
    """

    def __init__(self) -> None:
        self._metric: Optional[Callable[[torch.Tensor, torch.Tensor], torch.Tensor]] = None
        self._checked = False

    def __call__(self, pred: torch.Tensor, target: torch.Tensor) -> Optional[torch.Tensor]:
        """``pred``, ``target``: ``(B, 3, H, W)`` in [0, 1]."""
        if not self._checked:
            self._checked = True
            missing = ensure_lpips_weights()
            if missing is None:
                from torchmetrics.image.lpip import LearnedPerceptualImagePatchSimilarity

                self._metric = LearnedPerceptualImagePatchSimilarity(net_type="alex", normalize=True)
            else:
                message = (
                    f"LPIPS is unavailable: the AlexNet weights are not at {alexnet_weights_path()} and {missing}. "
                    "Put the file there (or run once with network access) to get LPIPS."
                )
                from nerfstudio.utils.rich_utils import CONSOLE

                CONSOLE.print(f"[yellow]sparsepose: {message}")
        if self._metric is None:
            return None
        metric = self._metric.to(pred.device)
        return metric(pred.clamp(0.0, 1.0), target.clamp(0.0, 1.0))
