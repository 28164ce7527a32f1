"""End to end through nerfstudio: train, eval_setup + render, ns-render, ns-eval, resume."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from conftest import REPO, train
from sparsepose_method.eval.progress import log_spaced_steps, read_progress

pytestmark = pytest.mark.slow

BIN = Path(sys.executable).parent


def test_training_writes_checkpoints_and_learns(trained_run):
    run_dir = trained_run["config"].get_base_dir()
    checkpoints = sorted((run_dir / "nerfstudio_models").glob("step-*.ckpt"))
    assert [c.name for c in checkpoints] == ["step-000000015.ckpt", "step-000000029.ckpt"]
    model = trained_run["trainer"].pipeline.model
    assert int(model.train_step) == 29 and int(model.schedule_total_steps) == 30
    # Error against run time: a row per log-spaced evaluation point.
    rows = read_progress(run_dir / "progress.csv")
    assert [r["step"] for r in rows] == log_spaced_steps(30, 8)
    assert all(r["psnr"] > 0 and r["ssim"] is not None for r in rows)
    assert [r["train_seconds"] for r in rows] == sorted(r["train_seconds"] for r in rows)


def test_eval_setup_renders_a_test_view(trained_run):
    from nerfstudio.utils.eval_utils import eval_setup

    _, pipeline, checkpoint, step = eval_setup(trained_run["config_path"], test_mode="test")
    assert step == 29 and checkpoint.name == "step-000000029.ckpt"
    cameras = pipeline.datamanager.eval_dataset.cameras
    assert len(cameras) == 3  # fern's held-out views 0, 8, 16
    outputs = pipeline.model.get_outputs_for_camera(cameras[0:1].to(pipeline.device))
    height, width = int(cameras.height[0]), int(cameras.width[0])
    for key in ("rgb", "depth", "expected_depth", "accumulation"):
        assert outputs[key].shape[:2] == (height, width), key
        assert torch.isfinite(outputs[key]).all(), key
    # The saved annealing state is what the trainer had, not recomputed.
    trained = trained_run["trainer"].pipeline.model.field.position_encoding.band_weights
    torch.testing.assert_close(pipeline.model.field.position_encoding.band_weights, trained)


def test_ns_render_and_ns_eval(trained_run, tmp_path: Path):
    config_path = str(trained_run["config_path"])
    render_dir = tmp_path / "frames"
    subprocess.run(
        [str(BIN / "ns-render"), "dataset", "--load-config", config_path, "--split", "test",
         "--output-path", str(render_dir), "--rendered-output-names", "rgb", "depth", "--image-format", "png"],
        check=True, cwd=REPO, timeout=600, capture_output=True,
    )
    rgb_frames = sorted((render_dir / "test" / "rgb").glob("*.png"))
    depth_frames = sorted((render_dir / "test" / "depth").glob("*.png"))
    assert len(rgb_frames) == 3 and len(depth_frames) == 3
    metrics_path = tmp_path / "eval.json"
    subprocess.run(
        [str(BIN / "ns-eval"), "--load-config", config_path, "--output-path", str(metrics_path)],
        check=True, cwd=REPO, timeout=600, capture_output=True,
    )
    results = json.loads(metrics_path.read_text())["results"]
    assert math.isfinite(results["psnr"]) and math.isfinite(results["ssim"])
    assert 5.0 < results["psnr"] < 60.0 and -1.0 <= results["ssim"] <= 1.0


def test_resume_continues_at_the_saved_step(trained_run, tmp_path: Path):
    first = trained_run["config"]
    config = type(first)(**{**first.__dict__})
    config.load_dir = first.get_base_dir() / "nerfstudio_models"
    config.timestamp = "resumed"
    config.max_num_iterations = 10
    config.steps_per_save = 5
    trainer = train(config)
    assert trainer._start_step == 30
    saved = sorted((config.get_base_dir() / "nerfstudio_models").glob("step-*.ckpt"))
    assert saved[-1].name == "step-000000039.ckpt"
    model = trainer.pipeline.model
    # The schedules keep the T of the original run.
    assert int(model.schedule_total_steps) == 30 and int(model.train_step) == 39


def test_ns_export_pointcloud_works_on_a_sparsepose_run(trained_run, tmp_path: Path):
    import numpy as np
    import open3d as o3d

    subprocess.run(
        [str(BIN / "ns-export"), "pointcloud", "--load-config", str(trained_run["config_path"]), "--output-dir",
         str(tmp_path), "--num-points", "2000", "--normal-method", "open3d", "--remove-outliers", "False"],
        check=True, cwd=REPO, timeout=600, capture_output=True,
    )
    points = np.asarray(o3d.io.read_point_cloud(str(tmp_path / "point_cloud.ply")).points)
    assert len(points) >= 2000 and np.isfinite(points).all()


def test_sampled_psnr_estimates_the_full_evaluation(trained_run):
    from sparsepose_method.eval.progress import sampled_psnr

    pipeline = trained_run["trainer"].pipeline
    full = pipeline.get_average_eval_image_metrics()["psnr"]
    estimate = sampled_psnr(pipeline, 6000)
    assert abs(estimate - full) < 0.75, (estimate, full)
    assert sampled_psnr(pipeline, 300, seed=1) == sampled_psnr(pipeline, 300, seed=1)  # same pixels each time


def test_paper_config_trains(fern_dir: Path, tmp_path: Path):
    """sparsepose-paper: positional-encoding MLP with FreeNeRF's linear mask over 90% of 200k steps."""
    from sparsepose_method.method_configs import sparsepose_paper_config
    from sparsepose_method.model.encodings import AnnealedPositionalEncoding

    config = sparsepose_paper_config()
    assert config.max_num_iterations == 200_000 and config.pipeline.model.encoding == "positional"
    config.output_dir, config.vis, config.timestamp = tmp_path, "tensorboard", "paper"
    config.max_num_iterations = 3
    config.pipeline.progress_eval_points = 0
    config.pipeline.datamanager.train_num_rays_per_batch = 64
    config.pipeline.datamanager.dataparser.data = fern_dir
    config.pipeline.datamanager.dataparser.max_image_side = 32
    config.pipeline.datamanager.dataparser.depth_prior = "none"
    config.pipeline.model.num_proposal_samples_per_ray = (16, 8)
    config.pipeline.model.num_nerf_samples_per_ray = 8
    trainer = train(config)
    field = trainer.pipeline.model.field
    assert isinstance(field.position_encoding, AnnealedPositionalEncoding)
    assert int(trainer.pipeline.model.schedule_total_steps) == 3


def test_method_help_exits_zero():
    for args in (["sparsepose", "--help"], ["sparsepose", "sparsepose-data", "--help"], ["sparsepose-paper", "--help"]):
        result = subprocess.run([str(BIN / "ns-train"), *args], capture_output=True, text=True, cwd=REPO, timeout=300)
        assert result.returncode == 0, result.stderr[-2000:]
        assert "sparsepose" in result.stdout
