"""nerfstudio's masks (``mask_path`` in transforms.json, a ``masks/`` folder beside COLMAP or LLFF images;
0 = ignore): masked pixels are not trained on, not used by the depth prior's losses and not scored.
Each test alters the masked pixels and checks that nothing changes."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from conftest import set_up_trainer, tiny_trainer_config
from layouts import write_transforms_scene
from sparsepose_method.data.dataparser import SparsePoseDataParserConfig
from sparsepose_method.data.dataset import SparsePoseDataset
from sparsepose_method.data.ray_sampler import PixelPool
from sparsepose_method.data.scene_readers import read_posed_views
from sparsepose_method.errors import SparsePoseInputError
from sparsepose_method.eval.progress import image_metrics_at_scale, sampled_psnr
from sparsepose_method.image_metrics import masked_image_metrics, psnr, ssim


def scramble_masked_pixels(scene: Path, seed: int = 0) -> None:
    """Overwrite every masked pixel (mask 0) of every image of a written transforms scene with noise."""
    rng = np.random.default_rng(seed)
    for image_path in sorted((scene / "images_4").iterdir()):
        mask = np.asarray(Image.open(scene / "masks_4" / image_path.name)) > 0
        pixels = np.asarray(Image.open(image_path)).copy()
        pixels[~mask] = rng.integers(0, 256, size=pixels[~mask].shape, dtype=np.uint8)
        Image.fromarray(pixels).save(image_path)


def test_masked_metrics_ignore_the_masked_pixels_and_equal_the_plain_ones_without_a_mask():
    generator = torch.Generator().manual_seed(0)
    pred = torch.rand(1, 3, 24, 32, generator=generator)
    target = torch.rand(1, 3, 24, 32, generator=generator)
    mask = torch.ones(1, 1, 24, 32, dtype=torch.bool)
    mask[..., :8] = False
    altered = target.clone()
    altered[..., :8] = torch.rand(1, 3, 24, 8, generator=generator)
    first = masked_image_metrics(pred, target, mask, lpips=lambda a, b: (a - b).abs().mean())
    second = masked_image_metrics(pred, altered, mask, lpips=lambda a, b: (a - b).abs().mean())
    assert first == second
    np.testing.assert_allclose(first["psnr"], psnr(pred[..., 8:], target[..., 8:]).item(), rtol=1e-6)
    unmasked = masked_image_metrics(pred, target, None)
    np.testing.assert_allclose(unmasked["psnr"], psnr(pred, target).item(), rtol=1e-6)
    np.testing.assert_allclose(unmasked["ssim"], ssim(pred, target).item(), rtol=1e-6)
    assert unmasked != masked_image_metrics(pred, altered, None)


def test_transforms_masks_are_read_from_masks_n_and_sampled_around(tmp_path: Path):
    write_transforms_scene(tmp_path, num_views=4, masks=True)
    views = read_posed_views(tmp_path)
    assert [p.parent.name for p in views.mask_paths] == ["masks_4"] * 4
    outputs = SparsePoseDataParserConfig(data=tmp_path, depth_prior="none", train_views=("all",), test_every=0).setup() \
        .get_dataparser_outputs("train")
    item = SparsePoseDataset(outputs)[0]
    assert item["mask"].shape == (48, 64, 1) and not item["mask"][:, :16].any() and item["mask"][:, 16:].all()
    pool = PixelPool([item], camera_indices=[0])
    batch = pool.sample(4096, generator=torch.Generator().manual_seed(0))
    assert (batch["indices"][:, 2] >= 16).all()
    empty = dict(item, mask=torch.zeros_like(item["mask"]))
    with pytest.raises(SparsePoseInputError, match="masked out"):
        PixelPool([empty], camera_indices=[0])


def test_the_depth_prior_has_no_confidence_on_masked_pixels(tmp_path: Path):
    write_transforms_scene(tmp_path, num_views=4, masks=True, depth=True)
    outputs = SparsePoseDataParserConfig(data=tmp_path, train_views=("all",), test_every=0).setup().get_dataparser_outputs("train")
    item = SparsePoseDataset(outputs)[1]
    assert (item["confidence"][:, :16] == 0).all() and (item["confidence"][:, 16:] > 0).all()
    assert not item["depth_patch_region"][:, :16].any()


def test_a_masks_folder_beside_llff_images_is_read(fern_dir: Path, tmp_path: Path):
    shutil.copytree(fern_dir / "images_8", tmp_path / "images_8")
    shutil.copy(fern_dir / "poses_bounds.npy", tmp_path)
    (tmp_path / "masks").mkdir()
    for p in sorted((tmp_path / "images_8").iterdir())[:-1]:
        Image.new("L", (504, 378), 255).save(tmp_path / "masks" / p.name)
    with pytest.raises(SparsePoseInputError, match="no mask for image019.png"):
        read_posed_views(tmp_path)
    Image.new("L", (504, 378), 255).save(tmp_path / "masks" / "image019.png")
    assert [p.name for p in read_posed_views(tmp_path).mask_paths][:2] == ["image000.png", "image001.png"]


@pytest.mark.slow
def test_masked_pixels_change_neither_the_loss_nor_the_metrics(tmp_path: Path):
    """Two copies of one masked scene, the second with every masked pixel replaced by noise: the same
    training loss at the first steps and the same held-out metrics."""
    results = []
    for copy in ("clean", "scrambled"):
        scene = tmp_path / copy
        write_transforms_scene(scene, num_views=6, masks=True)
        if copy == "scrambled":
            scramble_masked_pixels(scene)
        config = tiny_trainer_config(scene, tmp_path / f"runs-{copy}", steps=3, depth_prior="none",
                                     train_views=("0", "2", "4"), test_views=("1", "5"))
        trainer = set_up_trainer(config)
        pipeline = trainer.pipeline
        losses = []
        for step in range(2):
            _, loss_dict, _ = pipeline.get_train_loss_dict(step=step)
            losses.append({key: value.detach().clone() for key, value in loss_dict.items()})
        pipeline.eval()
        with torch.no_grad():
            metrics = pipeline.get_average_eval_image_metrics()
        # The budgeted final evaluation (CPU default) renders the held-out views smaller: masks still apply.
        halved = image_metrics_at_scale(pipeline, 0.5)
        # The progress rows' sampled PSNRs, held-out and of the training views, draw unmasked pixels only.
        sampled = {"psnr_sampled": sampled_psnr(pipeline, 600), "psnr_train_sampled": sampled_psnr(pipeline, 600, views="training")}
        results.append((losses, {key: metrics[key] for key in ("psnr", "ssim")} | {f"{k}_half": halved[k] for k in ("psnr", "ssim")} | sampled))
    (clean_losses, clean_metrics), (scrambled_losses, scrambled_metrics) = results
    for clean, scrambled in zip(clean_losses, scrambled_losses):
        assert clean.keys() == scrambled.keys() and all(torch.equal(clean[k], scrambled[k]) for k in clean)
    assert clean_metrics == scrambled_metrics
