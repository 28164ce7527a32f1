"""Low-frequency maps, the patch sampler, and the phases in which L_U and L_M appear."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import fern_plane_prior, set_up_trainer, tiny_trainer_config
from sparsepose_method.data.low_frequency import low_frequency_map, patch_origins
from sparsepose_method.data.ray_sampler import PixelPool


def half_textured(height: int, width: int, seed: int = 0) -> torch.Tensor:
    """Left half random noise, right half a flat grey."""
    rng = np.random.default_rng(seed)
    image = np.full((height, width, 3), 0.5, dtype=np.float32)
    image[:, : width // 2] = rng.uniform(0, 1, size=(height, width // 2, 3))
    return torch.from_numpy(image)


def test_low_frequency_map_finds_the_flat_half():
    region = low_frequency_map(half_textured(40, 60))
    assert region[:, 40:].all() and not region[:, :25].any()
    assert low_frequency_map(torch.full((5, 5, 3), 0.3)).all()
    assert low_frequency_map(torch.rand(1, 1, 3)).shape == (1, 1)
    noisy = half_textured(20, 20)
    noisy[3, 15] = float("nan")
    assert not low_frequency_map(noisy)[3, 15]


def test_patch_origins_keep_whole_patches_inside():
    region = torch.zeros(10, 12, dtype=torch.bool)
    region[2:7, 3:9] = True
    origins = patch_origins(region, 4)
    assert {tuple(o) for o in origins.tolist()} == {(y, x) for y in (2, 3) for x in (3, 4, 5)}
    assert patch_origins(region, 11).shape == (0, 2)
    assert len(patch_origins(torch.ones(3, 3, dtype=torch.bool), 1)) == 9


def _image_dict(image: torch.Tensor, idx: int) -> dict:
    h, w = image.shape[:2]
    return {
        "image_idx": idx,
        "image": image,
        "depth": torch.arange(h * w, dtype=torch.float32).reshape(h, w, 1) + 1000 * idx,
        "confidence": torch.ones(h, w, 1),
        "low_frequency": low_frequency_map(image)[..., None],
    }


def test_patches_lie_in_low_frequency_regions_of_mixed_size_images():
    images = [_image_dict(half_textured(40, 60, 0), 0), _image_dict(half_textured(30, 50, 1), 1)]
    pool = PixelPool(images, camera_indices=[0, 1], patch_size=5)
    batch = pool.sample(400, num_patches=8, generator=torch.Generator().manual_seed(0))
    assert batch["image"].shape == (400, 3) and batch["indices"].shape == (400, 3)
    patch_index = batch["patch_index"]
    assert (patch_index[:200] >= 0).all() and (patch_index[200:] == -1).all()
    for k in range(8):
        rays = batch["indices"][patch_index == k]
        assert len(rays) == 25 and len(set(rays[:, 0].tolist())) == 1
        cam, ys, xs = rays[:, 0], rays[:, 1], rays[:, 2]
        assert ys.max() - ys.min() == 4 and xs.max() - xs.min() == 4  # contiguous 5x5
        region = images[int(cam[0])]["low_frequency"][..., 0]
        assert region[ys, xs].all()
    # Every ray's values come from its own pixel (depth encodes the pixel's flat index and image).
    for i in (0, 210, 399):
        cam, y, x = batch["indices"][i].tolist()
        width = images[cam]["image"].shape[1]
        assert batch["depth"][i, 0] == y * width + x + 1000 * cam
        torch.testing.assert_close(batch["image"][i], images[cam]["image"][y, x])
    # Random rays cover both images in proportion to their pixels.
    many = pool.sample(20000, generator=torch.Generator().manual_seed(1))["indices"][:, 0].float().mean()
    assert abs(many.item() - 1500 / 3900) < 0.02


def test_single_image_and_no_low_frequency_region():
    textured = {"image": torch.rand(16, 16, 3), "low_frequency": torch.zeros(16, 16, 1, dtype=torch.bool)}
    pool = PixelPool([textured], camera_indices=[4], patch_size=4)
    batch = pool.sample(64, num_patches=3)
    assert not pool.can_sample_patches and (batch["patch_index"] == -1).all()
    assert (batch["indices"][:, 0] == 4).all()


@pytest.mark.slow
def test_loss_terms_appear_exactly_in_their_phases(fern_dir: Path, tmp_path: Path):
    """Through nerfstudio's pipeline: patches + L_U while t <= T/2, L_M (lambda > 0) after."""
    prior_dir = fern_plane_prior(fern_dir, tmp_path / "prior")
    config = tiny_trainer_config(prior_dir, tmp_path / "out", steps=20, max_image_side=96)
    config.pipeline.datamanager.low_frequency_threshold = 1.0  # everything counts as textureless here
    trainer = set_up_trainer(config)
    pipeline, model = trainer.pipeline, trainer.pipeline.model
    assert model.total_steps == 20
    seen = {}
    for step in (0, 10, 11, 15, 20, 30):
        for callback in trainer.callbacks:
            callback.run_callback_at_location(step, location=callback.where_to_run[0])
        _, losses, _ = pipeline.get_train_loss_dict(step)
        batch = pipeline.datamanager.next_train(step)[1]
        seen[step] = (set(losses), bool((batch["patch_index"] >= 0).any()))
        assert all(torch.isfinite(v) for v in losses.values())
    for step in (0, 10):
        assert "pearson_depth_loss" in seen[step][0] and "confidence_depth_loss" not in seen[step][0]
        assert seen[step][1]
    for step in (11, 15, 20, 30):
        assert "pearson_depth_loss" not in seen[step][0] and "confidence_depth_loss" in seen[step][0]
        assert not seen[step][1]
    # Switching a component off removes its term.
    model.config.confidence_depth_loss = False
    assert model.confidence_loss_weight(15) == 0.0


def test_depth_patches_are_a_share_of_the_batch(fern_dir: Path, tmp_path: Path):
    """Most rays stay random, so the colour loss sees whole images (not only textureless patches)."""
    prior_dir = fern_plane_prior(fern_dir, tmp_path / "prior")
    config = tiny_trainer_config(prior_dir, tmp_path / "out", steps=20, max_image_side=96)
    config.pipeline.datamanager.low_frequency_threshold = 1.0
    config.pipeline.datamanager.train_num_rays_per_batch = 1024
    config.pipeline.datamanager.depth_patch_ray_fraction = 0.25
    pipeline = config.pipeline.setup(device="cpu", test_mode="val")
    datamanager = pipeline.datamanager
    datamanager._phase_fn = lambda step: True
    batch = datamanager.next_train(0)[1]
    in_patches = int((batch["patch_index"] >= 0).sum())
    assert in_patches == 256 and len(batch["patch_index"]) == 1024


def test_patch_region_takes_precedence_over_the_low_frequency_map():
    image = {"image": torch.rand(12, 12, 3), "low_frequency": torch.ones(12, 12, 1, dtype=torch.bool)}
    region = torch.zeros(12, 12, 1, dtype=torch.bool)
    region[6:, 6:] = True
    image["depth_patch_region"] = region
    pool = PixelPool([image], camera_indices=[0], patch_size=3)
    batch = pool.sample(90, num_patches=10, generator=torch.Generator().manual_seed(0))
    patch_rays = batch["indices"][batch["patch_index"] >= 0]
    assert len(patch_rays) == 90 and (patch_rays[:, 1] >= 6).all() and (patch_rays[:, 2] >= 6).all()


def test_patches_skip_pixels_whose_prior_confidence_is_too_low(fern_dir: Path, tmp_path: Path):
    """The plane prior's confidence is 0.8 wherever it has depth: a 0.5 minimum keeps its patches, 0.9 none."""
    prior_dir = fern_plane_prior(fern_dir, tmp_path / "prior")
    counts = {}
    for minimum in (0.5, 0.9):
        config = tiny_trainer_config(prior_dir, tmp_path / f"out{minimum}", steps=20, max_image_side=64)
        config.pipeline.datamanager.low_frequency_threshold = 1.0
        config.pipeline.datamanager.depth_patch_min_confidence = minimum
        datamanager = config.pipeline.setup(device="cpu", test_mode="val").datamanager
        item = datamanager.train_dataset[0]
        assert item["depth_patch_region"].dtype == torch.bool
        assert torch.equal(item["depth_patch_region"], item["low_frequency"] & (item["confidence"] >= minimum))
        counts[minimum] = len(datamanager.train_pool.patch_origins)
    assert counts[0.5] > 0 and counts[0.9] == 0
