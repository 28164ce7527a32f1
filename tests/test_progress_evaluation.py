"""Progress evaluations: the training views' fit beside the held-out one, and a final evaluation sized to a
share of the training time (issue 38)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from conftest import tiny_trainer_config, train


def test_evaluation_scale_fits_the_allowed_time():
    from sparsepose_method.eval.progress import evaluation_scale

    # 4 views of 540 x 960 at 5000 rays/s in 20 s: 100k of 2.07M pixels -> a linear scale of sqrt(0.048).
    scale = evaluation_scale(4 * 540 * 960, 5000.0, 20.0)
    assert scale == pytest.approx(math.sqrt(100_000 / (4 * 540 * 960)))
    assert evaluation_scale(100, 1e6, 10.0) == 1.0  # never above the views' own size
    assert evaluation_scale(100, 1000.0, 0.0) == 0.0
    assert evaluation_scale(100, 1000.0, -3.0) == 0.0  # earlier evaluations already spent the share
    assert evaluation_scale(100, 0.0, 10.0) == 0.0
    assert evaluation_scale(0, 1000.0, 10.0) == 0.0


def test_intermediate_evaluations_keep_half_the_share():
    from sparsepose_method.eval.progress import intermediate_evaluation_fits

    assert intermediate_evaluation_fits(100.0, 0.0, 10.0, 0.2)  # 10 <= 0.1 * 100
    assert not intermediate_evaluation_fits(100.0, 5.0, 10.0, 0.2)
    assert not intermediate_evaluation_fits(0.0, 0.0, 1.0, 0.2)  # nothing trained yet
    assert not intermediate_evaluation_fits(100.0, 0.0, float("nan"), 0.2)
    assert not intermediate_evaluation_fits(100.0, 0.0, 1.0, 0.0)


def test_a_budgeted_recorder_skips_points_until_training_has_earned_them(monkeypatch, tmp_path):
    """Training steps of 1 s, evaluations of 5 s, a 20% share: intermediate points are evaluated only once
    10% of the training time covers them, the last step always; all evaluations stay within the share."""
    from types import SimpleNamespace

    import sparsepose_method.eval.progress as progress_module

    clock = [0.0]
    monkeypatch.setattr(progress_module.time, "perf_counter", lambda: clock[0])

    def train_iteration(step):
        clock[0] += 1.0
        return torch.tensor(0.0), {}, {}

    trainer = SimpleNamespace(train_iteration=train_iteration,
                              pipeline=SimpleNamespace(datamanager=SimpleNamespace(config=SimpleNamespace(train_num_rays_per_batch=1000))))
    recorder = progress_module.TrainingProgress(trainer, tmp_path, progress_module.log_spaced_steps(300, 12), "test",
                                                sampled_pixels=4000, last_step=299, final_eval="budgeted",
                                                train_sampled_pixels=1000, eval_time_fraction=0.2)
    evaluated = []

    def evaluate(step, losses, kind="full"):
        clock[0] += 5.0
        recorder.eval_seconds += 5.0
        recorder.rows.append({"step": step})
        evaluated.append((step, kind))
        return {}

    recorder.evaluate = evaluate
    for step in range(300):
        trainer.train_iteration(step)
    steps = [s for s, _ in evaluated]
    assert evaluated[-1] == (299, "budgeted") and all(kind == "sampled" for _, kind in evaluated[:-1])
    # Before any evaluation the cost is estimated from the training's ray rate: 5000 rays at 1000 rays/s.
    assert steps[0] >= 49 and recorder.skipped_steps > 0
    intermediate = 5.0 * (len(evaluated) - 1)
    assert intermediate <= 0.1 * 300 and recorder.eval_seconds <= 0.2 * 300 + 5.0


def test_a_budgeted_final_evaluation_cuts_its_sampled_parts_to_their_floors(tmp_path):
    from types import SimpleNamespace

    from sparsepose_method.eval.progress import MIN_SAMPLED_RAYS, TrainingProgress

    trainer = SimpleNamespace(train_iteration=lambda step: None, pipeline=None)
    recorder = TrainingProgress(trainer, tmp_path, [], "test", depth_maps=[], sampled_pixels=8192,
                                train_sampled_pixels=4096, final_eval="budgeted")
    assert recorder._sampled_rays() == {"held_out": 8192, "training": 4096, "depth": 2048}
    assert recorder._sampled_rays(0.5) == {"held_out": 4096, "training": 2048, "depth": 1024}
    assert recorder._sampled_rays(0.0) == MIN_SAMPLED_RAYS
    off = TrainingProgress(trainer, tmp_path / "off", [], "test", sampled_pixels=8192, train_sampled_pixels=0)
    assert off._sampled_rays(0.0) == {"held_out": 1024, "training": 0, "depth": 0}


def test_image_metrics_at_full_scale_are_nerfstudios(trained_run):
    from sparsepose_method.eval.progress import image_metrics_at_scale

    pipeline = trained_run["trainer"].pipeline
    pipeline.eval()
    try:
        ours = image_metrics_at_scale(pipeline, 1.0)
        theirs = pipeline.get_average_eval_image_metrics()
        half = image_metrics_at_scale(pipeline, 0.5)
    finally:
        pipeline.train()
    assert ours["psnr"] == pytest.approx(theirs["psnr"], abs=1e-4)
    assert ours["ssim"] == pytest.approx(theirs["ssim"], abs=1e-4)
    # Half size: the same views, smaller; a blurry tiny model scores at least as well on the smoothed photos.
    assert math.isfinite(half["psnr"]) and half["psnr"] > ours["psnr"] - 0.5


def test_training_view_psnr_renders_the_cameras_as_trained(trained_run):
    """The training views are rendered with what training learned about their cameras: a ray
    correction that training applies to every batch must change the training-view errors and not the held-out ones."""
    from sparsepose_method.eval.progress import sampled_squared_errors

    pipeline = trained_run["trainer"].pipeline
    model = pipeline.model
    calls = []
    original = model.apply_training_ray_corrections

    def bent(bundle):
        calls.append(len(bundle))
        original(bundle)
        bundle.directions = bundle.directions * torch.tensor([1.3, 1.3, 1.0])

    model.apply_training_ray_corrections = bent
    try:
        training_bent = torch.cat(sampled_squared_errors(pipeline, 600, views="training"))
        held_out_bent = torch.cat(sampled_squared_errors(pipeline, 600, views="held_out"))
    finally:
        del model.apply_training_ray_corrections
    training = torch.cat(sampled_squared_errors(pipeline, 600, views="training"))
    held_out = torch.cat(sampled_squared_errors(pipeline, 600, views="held_out"))
    assert calls, "the training views were rendered without the training-time corrections"
    assert torch.equal(held_out, held_out_bent)
    assert not torch.allclose(training, training_bent)


@pytest.fixture(scope="module")
def budgeted_run(tmp_path_factory, fern_dir):
    """A tiny run with the CPU's evaluations: sampled progress rows, a budgeted final one."""
    config = tiny_trainer_config(fern_dir, tmp_path_factory.mktemp("budgeted"), steps=40)
    config.pipeline.progress_sampled_pixels = 512
    config.pipeline.progress_train_pixels = 256
    config.pipeline.progress_eval_points = 3
    config.pipeline.final_eval = "budgeted"
    config.pipeline.eval_time_fraction = 1.0  # a tiny run's evaluations cost about its training: let them run
    trainer = train(config)
    return trainer, trainer.pipeline.progress


def test_every_progress_row_reports_the_training_views_fit(trained_run):
    from sparsepose_method.eval.progress import read_progress

    progress = trained_run["trainer"].pipeline.progress
    assert len(progress.rows) >= 3
    for row in progress.rows:
        assert math.isfinite(row["psnr_train_sampled"]) and math.isfinite(row["psnr"])
    saved = read_progress(progress.csv_path)
    assert [r["psnr_train_sampled"] for r in saved] == pytest.approx([r["psnr_train_sampled"] for r in progress.rows], rel=1e-5)


def test_budgeted_final_evaluation_renders_the_size_the_share_allows(budgeted_run):
    """Only the last row has image metrics, at the scale that the measured render rate and what the
    earlier rows left of the share of the training time give (never more than full size), and says so."""
    from sparsepose_method.eval.progress import MIN_EVAL_SIDE

    trainer, progress = budgeted_run
    *earlier, last = progress.rows
    assert all(row.get("ssim") is None and row.get("eval_scale") is None for row in earlier)
    assert "at full size" not in progress.last_description
    if "eval_scale" in last:
        assert 0 < last["eval_scale"] <= 1 and "ssim" in last and "psnr" in last
        height = float(trainer.pipeline.datamanager.eval_dataset.cameras.height.min())
        assert last["eval_scale"] * height >= MIN_EVAL_SIDE
        assert f"{last['eval_scale']:.2f}x its size" in progress.last_description
    else:  # the tiny run's earlier evaluations took the whole share
        assert "no full-view metrics" in progress.last_description


def test_budgeted_scale_follows_the_measured_rate(budgeted_run):
    """The scale comes from the recorder's own measurements: twice the time left gives sqrt(2) the scale."""
    from sparsepose_method.eval.progress import evaluation_scale

    trainer, progress = budgeted_run
    cameras = trainer.pipeline.datamanager.eval_dataset.cameras
    full_pixels = int((cameras.width * cameras.height).sum())
    rate = progress.rendered_rays / progress.render_seconds
    assert progress.rendered_rays > 0 and rate > 0
    saved = progress.train_seconds, progress.eval_seconds
    try:
        progress.train_seconds, progress.eval_seconds = 1000.0, 0.0
        assert progress._budgeted_scale(trainer.pipeline) == pytest.approx(evaluation_scale(full_pixels, rate, 1000.0))
        assert progress._budgeted_scale(trainer.pipeline, spent_now=500.0) == pytest.approx(evaluation_scale(full_pixels, rate, 500.0))
        progress.eval_seconds = 1250.0  # earlier evaluations overspent the share: no image metrics
        assert progress._budgeted_scale(trainer.pipeline) == 0.0
    finally:
        progress.train_seconds, progress.eval_seconds = saved


def test_cpu_defaults_budget_the_final_evaluation():
    from sparsepose_method.method_configs import sparsepose_config

    assert sparsepose_config(cuda=False).pipeline.final_eval == "budgeted"
    assert sparsepose_config(cuda=True).pipeline.final_eval == "full"
