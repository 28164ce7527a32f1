"""PSNR against hand-computed values, SSIM against kornia, LPIPS: computed with weights in the torch cache,
fetched at most once, unavailable (one message) without them."""

from __future__ import annotations

import math

import kornia
import pytest
import torch

from sparsepose_method import image_metrics
from sparsepose_method.image_metrics import LazyLPIPS, psnr, psnr_from_mse, ssim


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


@pytest.fixture
def fresh_lpips_state(monkeypatch):
    """No download attempted yet in this process (the module remembers one attempt)."""
    monkeypatch.setattr(image_metrics, "_fetch_tried", False)
    monkeypatch.setattr(image_metrics, "_fetch_failure", None)


def test_lpips_offline_is_unavailable_once_and_never_downloads(tmp_path, monkeypatch, capsys, fresh_lpips_state):
    monkeypatch.setattr(image_metrics, "alexnet_weights_path", lambda: tmp_path / "missing.pth")
    monkeypatch.setenv("SPARSEPOSE_OFFLINE", "1")

    def no_network(*args, **kwargs):
        raise AssertionError("LPIPS tried to build (and download) its network")

    import torchmetrics.image.lpip as lpip

    monkeypatch.setattr(lpip, "LearnedPerceptualImagePatchSimilarity", no_network)
    monkeypatch.setattr(torch.hub, "download_url_to_file", no_network)
    metric = LazyLPIPS()
    images = torch.rand(1, 3, 16, 16)
    assert metric(images, images) is None and metric(images, images) is None
    out = capsys.readouterr().out
    assert out.count("LPIPS is unavailable") == 1 and "SPARSEPOSE_OFFLINE" in out


def test_lpips_fetch_is_tried_once_and_a_failure_leaves_it_unavailable(tmp_path, monkeypatch, capsys, fresh_lpips_state):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    monkeypatch.delenv("SPARSEPOSE_OFFLINE", raising=False)
    calls = []

    def unreachable(url, dst, hash_prefix=None, progress=True):
        calls.append((url, hash_prefix))
        raise OSError("Could not resolve host")

    monkeypatch.setattr(torch.hub, "download_url_to_file", unreachable)
    images = torch.rand(1, 3, 16, 16)
    assert LazyLPIPS()(images, images) is None
    assert LazyLPIPS()(images, images) is None  # a second metric in the same process does not retry
    assert len(calls) == 1
    url, hash_prefix = calls[0]
    assert url.endswith(image_metrics.alexnet_weights_path().name) and url.startswith("https://")
    assert hash_prefix and hash_prefix in url  # torchvision's integrity check is kept
    out = capsys.readouterr().out
    assert out.count("LPIPS is unavailable") == 2 and "Could not resolve host" in out


def _stand_in_alexnet_weights(path):
    """AlexNet-shaped weights, small on disk: random half-precision convolutions, the classifier a
    zero expanded to its shape (stored as one number)."""
    import torchvision

    generator = torch.Generator().manual_seed(0)
    state = {}
    for name, tensor in torchvision.models.alexnet().state_dict().items():
        if name.startswith("features"):
            state[name] = (0.05 * torch.randn(tensor.shape, generator=generator)).half()
        else:
            state[name] = torch.zeros(1).expand(tensor.shape)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(state, path)


def test_lpips_is_computed_with_weights_in_the_torch_cache(tmp_path, monkeypatch, fresh_lpips_state):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    monkeypatch.setenv("SPARSEPOSE_OFFLINE", "1")  # the file is found, nothing is fetched
    path = image_metrics.alexnet_weights_path()
    assert str(path).startswith(str(tmp_path))
    _stand_in_alexnet_weights(path)
    assert path.stat().st_size < 8_000_000
    metric = LazyLPIPS()
    torch.manual_seed(0)
    image = torch.rand(1, 3, 64, 64)
    other = (image + 0.3 * torch.randn_like(image)).clamp(0, 1)
    same = metric(image, image)
    different = metric(image, other)
    assert same is not None and different is not None
    assert same.item() == pytest.approx(0.0, abs=1e-6)
    assert math.isfinite(different.item()) and different.item() > 1e-4


def test_psnr_from_mse_matches_psnr_and_gives_inf_at_zero():
    assert float(psnr_from_mse(torch.tensor(0.01))) == pytest.approx(20.0)
    assert float(psnr_from_mse(torch.tensor(0.04), data_range=2.0)) == pytest.approx(20.0)
    assert float(psnr_from_mse(torch.tensor(0.0))) == float("inf")
    pred, target = torch.rand(8, 8, 3), torch.rand(8, 8, 3)
    assert float(psnr_from_mse(((pred - target) ** 2).mean())) == pytest.approx(float(psnr(pred, target)))
