"""Training-level stability: real short runs with NaN/inf detection on losses and gradients."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import fern_plane_prior, set_up_trainer, shared_scene, tiny_trainer_config
from sparsepose_method.frontend.scene_prior import ScenePrior, load_prior, save_prior

pytestmark = pytest.mark.slow

SCENE_VIEWS = {  # (training views, held-out views) of the standard 3-view splits
    "fern_llff": (("3",), ()),
    "lego": (("26", "86", "2"), (100, 110, 120)),
    "dtu_scan24": (("25", "22", "28"), ()),
    "middlebury_temple": (("0", "4", "8"), (2, 6, 10, 14)),
}


def fast_given_prior(scene_dir: Path, train_views, test_views, out: Path) -> Path:
    """The real front end (given backend: the dataset's poses) at a small dense resolution."""
    from sparsepose_method.data.dataparser import SparsePoseDataParserConfig
    from sparsepose_method.frontend.api import FrontendSettings, estimate_prior
    from sparsepose_method.frontend.dense import DenseSettings

    parser = SparsePoseDataParserConfig(data=scene_dir, train_views=train_views, test_views=test_views, depth_prior="none")
    paths = parser.setup().get_dataparser_outputs("train").image_filenames
    settings = FrontendSettings(backend="given", given_poses=str(scene_dir), dense=DenseSettings(max_side=128, num_depths=24))
    return save_prior(estimate_prior(paths, settings, progress=None), out)


def train_checking_finiteness(config):
    """Train (seeded) with every loss term and every parameter gradient checked after each iteration."""
    trainer = set_up_trainer(config)
    original = trainer.train_iteration
    seen = {"iterations": 0, "terms": set()}

    def checked(step):
        loss, loss_dict, metrics = original(step)
        for name, value in loss_dict.items():
            assert torch.isfinite(value).all(), f"loss {name} is {value} at step {step}"
        for name, param in trainer.pipeline.model.named_parameters():
            if param.grad is not None:
                assert torch.isfinite(param.grad).all(), f"gradient of {name} not finite at step {step}"
        seen["iterations"] += 1
        seen["terms"] |= set(loss_dict)
        return loss, loss_dict, metrics

    trainer.train_iteration = checked
    trainer.train()
    return trainer, seen


@pytest.mark.parametrize("scene", list(SCENE_VIEWS))
def test_short_run_is_finite_on_each_shared_scene(scene: str, tmp_path: Path):
    """Ground-truth poses with the real estimated depth prior (given backend), both depth phases."""
    train_views, test_views = SCENE_VIEWS[scene]
    prior = fast_given_prior(shared_scene(scene), train_views, test_views, tmp_path / "prior")
    config = tiny_trainer_config(
        shared_scene(scene), tmp_path, steps=16, train_views=train_views, test_views=test_views,
        max_image_side=48, depth_prior=str(prior),
    )
    config.pipeline.progress_eval_points = 2
    config.pipeline.datamanager.low_frequency_threshold = 1.0  # force patches, so L_U runs too
    config.pipeline.model.low_frequency_regularization = True  # even where the plan would leave it out
    trainer, seen = train_checking_finiteness(config)
    assert seen["iterations"] == 16
    assert {"rgb_loss", "pearson_depth_loss", "confidence_depth_loss"} <= seen["terms"]
    psnr = trainer.pipeline.get_average_eval_image_metrics()["psnr"]
    assert math.isfinite(psnr)


def scaled_llff(fern_dir: Path, out: Path, scale: float) -> Path:
    out.mkdir()
    os.symlink(fern_dir / "images_8", out / "images_8")
    raw = np.load(fern_dir / "poses_bounds.npy").copy()
    mats = raw[:, :15].reshape(-1, 3, 5)
    mats[:, :, 3] *= scale  # camera centres
    raw[:, :15] = mats.reshape(-1, 15)
    raw[:, 15:] *= scale  # near/far bounds
    np.save(out / "poses_bounds.npy", raw)
    return out


def test_scene_scale_is_absorbed_by_the_normalization(fern_dir: Path, tmp_path: Path):
    """The same scene at 1e-3 and 1e3 times its size gives the same normalized cameras and, from the same
    seed, trains to the same held-out PSNR up to float rounding (the scale enters only the poses and
    bounds, which the normalization divides out, so rounding is all that may tell the runs apart)."""
    results, cameras = {}, {}
    for scale in (1e-3, 1.0, 1e3):
        data = scaled_llff(fern_dir, tmp_path / f"fern_x{scale:g}", scale)
        config = tiny_trainer_config(data, tmp_path / f"run_x{scale:g}", steps=60, depth_prior="none")
        config.pipeline.progress_eval_points = 0
        trainer, _ = train_checking_finiteness(config)
        results[scale] = trainer.pipeline.get_average_eval_image_metrics()["psnr"]
        cameras[scale] = trainer.pipeline.datamanager.train_dataset.cameras.camera_to_worlds
    for scale in (1e-3, 1e3):
        torch.testing.assert_close(cameras[scale], cameras[1.0], atol=1e-5, rtol=1e-5)
        # Seeded, the three runs came out bit-identical here; 0.05 dB leaves room for rounding only.
        assert abs(results[scale] - results[1.0]) < 0.05, results


def _edited_prior(fern_dir: Path, tmp_path: Path, edit) -> Path:
    original = load_prior(fern_plane_prior(fern_dir, tmp_path / "plane"))
    depths, confidences = edit(original.depths, original.confidences)
    edited = ScenePrior(**{**original.__dict__, "depths": depths, "confidences": confidences})
    return save_prior(edited, tmp_path / "edited")


def test_prior_with_half_its_depth_missing(fern_dir: Path, tmp_path: Path):
    rng = np.random.default_rng(0)

    def holes(depths, confidences):
        out_d, out_c = [], []
        for d, c in zip(depths, confidences):
            missing = rng.uniform(size=d.shape) < 0.5
            out_d.append(np.where(missing, np.nan, d).astype(np.float32))
            out_c.append(np.where(missing, 0.0, c).astype(np.float32))
        return out_d, out_c

    prior = _edited_prior(fern_dir, tmp_path, holes)
    config = tiny_trainer_config(prior, tmp_path / "run", steps=16, max_image_side=64)
    config.pipeline.datamanager.low_frequency_threshold = 1.0
    config.pipeline.progress_eval_points = 0
    _, seen = train_checking_finiteness(config)
    assert {"pearson_depth_loss", "confidence_depth_loss"} <= seen["terms"]


def test_all_zero_confidence_leaves_l_m_inert(fern_dir: Path, tmp_path: Path):
    prior = _edited_prior(fern_dir, tmp_path, lambda d, c: (d, [np.zeros_like(x) for x in c]))
    config = tiny_trainer_config(prior, tmp_path / "run", steps=12, max_image_side=64)
    config.pipeline.progress_eval_points = 0
    trainer = set_up_trainer(config)
    values = []
    original = trainer.train_iteration

    def record(step):
        loss, loss_dict, metrics = original(step)
        if "confidence_depth_loss" in loss_dict:
            values.append(float(loss_dict["confidence_depth_loss"]))
        return loss, loss_dict, metrics

    trainer.train_iteration = record
    trainer.train()
    assert values and all(v == 0.0 for v in values)


def test_a_single_training_view_trains(fern_dir: Path, tmp_path: Path):
    config = tiny_trainer_config(fern_dir, tmp_path, steps=10, train_views=("5,",), depth_prior="none")
    config.pipeline.progress_eval_points = 0
    trainer, seen = train_checking_finiteness(config)
    assert seen["iterations"] == 10 and len(trainer.pipeline.datamanager.train_dataset) == 1
