"""PSNR against hand-computed values, SSIM against kornia, LPIPS reported unavailable without weights."""

from __future__ import annotations

import math

import kornia
import pytest
import torch

from sparsepose_method.eval import image_metrics
from sparsepose_method.eval.image_metrics import LazyLPIPS, psnr, ssim


def test_psnr_hand_computed():
    target = torch.zeros(2, 2, 3)
    pred = target.clone()
    pred[0, 0] = 0.1  # MSE = 3 * 0.01 / 12 = 0.0025
    assert psnr(pred, target).item() == pytest.approx(10 * math.log10(1 / 0.0025), rel=1e-6)
    assert psnr(pred * 255, target, data_range=255.0).item() == pytest.approx(10 * math.log10(1 / 0.0025), rel=1e-5)
    assert math.isinf(psnr(target, target).item())
    with pytest.raises(ValueError, match="same shape"):
        psnr(torch.zeros(3), torch.zeros(4))


def test_ssim_matches_kornia():
    torch.manual_seed(0)
    target = torch.rand(1, 3, 40, 48)
    pred = (target + 0.1 * torch.randn_like(target)).clamp(0, 1)
    ours = ssim(pred, target).item()
    reference = kornia.metrics.ssim(pred, target, window_size=11, max_val=1.0, padding="valid").mean().item()
    assert ours == pytest.approx(reference, abs=2e-3)
    assert ssim(target, target).item() == pytest.approx(1.0, abs=1e-6)


def test_lpips_is_reported_unavailable_once_and_never_downloads(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(image_metrics, "alexnet_weights_path", lambda: tmp_path / "missing.pth")

    def no_network(*args, **kwargs):
        raise AssertionError("LPIPS tried to build (and download) its network")

    import torchmetrics.image.lpip as lpip

    monkeypatch.setattr(lpip, "LearnedPerceptualImagePatchSimilarity", no_network)
    metric = LazyLPIPS()
    images = torch.rand(1, 3, 16, 16)
    assert metric(images, images) is None and metric(images, images) is None
    assert capsys.readouterr().out.count("LPIPS is unavailable") == 1
