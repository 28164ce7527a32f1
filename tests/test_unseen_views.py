"""Virtual cameras around the training rig and the depth smoothness of their patches (RegNeRF)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from conftest import camera_ring, fern_plane_prior, set_up_trainer, tiny_trainer_config
from sparsepose_method.data.unseen_views import focus_points, look_at, sample_unseen_poses
from sparsepose_method.model.losses import depth_smoothness_loss

OPENCV_TO_OPENGL = torch.diag(torch.tensor([1.0, -1.0, -1.0, 1.0], dtype=torch.float64))


def opengl(c2w_opencv) -> torch.Tensor:
    return (torch.as_tensor(c2w_opencv) @ OPENCV_TO_OPENGL)[:, :3, :4]


def forward_facing_rig() -> torch.Tensor:
    """Three cameras a little apart on a plane, all looking down -z."""
    c2w = torch.eye(4, dtype=torch.float64)[:3].repeat(3, 1, 1)
    c2w[:, :, 3] = torch.tensor([[0.0, 0.0, 0.0], [0.3, 0.1, 0.0], [-0.2, 0.25, 0.0]], dtype=torch.float64)
    return c2w


def test_focus_points_lie_ahead_along_the_optical_axis():
    c2w = forward_facing_rig()
    points = focus_points(c2w, torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64))
    torch.testing.assert_close(points[:, 2], torch.tensor([-1.0, -2.0, -3.0], dtype=torch.float64))
    torch.testing.assert_close(points[:, :2], c2w[:, :2, 3])
    with pytest.raises(ValueError, match=r"\(N,\)"):
        focus_points(c2w, torch.ones(2))


def test_look_at_is_a_rotation_that_faces_the_target():
    generator = torch.Generator().manual_seed(0)
    centres = torch.randn(50, 3, generator=generator, dtype=torch.float64)
    targets = torch.randn(50, 3, generator=generator, dtype=torch.float64)
    up = torch.tensor([[0.0, 1.0, 0.0]], dtype=torch.float64).expand(50, 3)
    rotation = look_at(centres, targets, up, torch.eye(3, dtype=torch.float64).expand(50, 3, 3))
    torch.testing.assert_close(rotation.transpose(1, 2) @ rotation, torch.eye(3, dtype=torch.float64).expand(50, 3, 3))
    torch.testing.assert_close(torch.linalg.det(rotation), torch.ones(50, dtype=torch.float64))
    view = torch.nn.functional.normalize(targets - centres, dim=-1)
    torch.testing.assert_close(-rotation[:, :, 2], view)
    assert (rotation[:, 1, 1] >= 0).all()  # the camera's y axis leans towards up


def test_look_at_falls_back_where_it_is_undefined():
    fallback = torch.linalg.qr(torch.randn(3, 3, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64))[0]
    centres = torch.tensor([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]], dtype=torch.float64)
    targets = torch.tensor([[1.0, 2.0, 3.0], [0.0, 5.0, 0.0], [0.0, 0.0, -1.0]], dtype=torch.float64)
    up = torch.tensor([[0.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]], dtype=torch.float64)
    torch.testing.assert_close(look_at(centres, targets, up, fallback), fallback)  # same point, up parallel, no up


def test_forward_facing_rig_gives_cameras_that_keep_its_direction():
    c2w = forward_facing_rig()
    poses, nearest = sample_unseen_poses(c2w, torch.full((3,), 4.0, dtype=torch.float64), 200, torch.Generator().manual_seed(0))
    assert poses.shape == (200, 3, 4) and nearest.shape == (200,) and nearest.dtype == torch.long
    angle = torch.rad2deg(torch.arccos((-poses[:, :, 2] @ torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64)).clamp(-1, 1)))
    assert angle.max() < 10.0  # they look where the rig looks, from nearby
    centres = c2w[:, :, 3]
    torch.testing.assert_close(nearest, torch.cdist(poses[:, :, 3], centres).argmin(dim=1))
    spread = (centres - centres.mean(0)).norm(dim=1).pow(2).mean().sqrt()
    outside = (poses[:, :, 3] - centres.mean(0)).norm(dim=1) > (centres - centres.mean(0)).norm(dim=1).max()
    assert 0.1 < outside.float().mean() < 0.9  # both between the cameras and beyond them
    assert (poses[:, :, 3] - centres.mean(0)).norm(dim=1).max() < centres.norm(dim=1).max() + 5 * spread


def test_cameras_around_an_object_look_at_the_object():
    c2w = opengl(camera_ring(num=3, radius=3.0, spread_deg=120.0, wobble=0.2))
    poses, _ = sample_unseen_poses(c2w, torch.full((3,), 3.0, dtype=torch.float64), 100, torch.Generator().manual_seed(2))
    to_origin = torch.nn.functional.normalize(-poses[:, :, 3], dim=-1)
    cosine = (to_origin * -poses[:, :, 2]).sum(dim=-1)
    # They look at the mixed focus point, which lies near the ring's centre (the wobble moves it a little).
    assert cosine.min() > math.cos(math.radians(15))


def test_sampling_is_seeded_and_its_edge_cases_hold():
    c2w = forward_facing_rig()
    focus = torch.full((3,), 2.0, dtype=torch.float64)
    a = sample_unseen_poses(c2w, focus, 5, torch.Generator().manual_seed(3))
    b = sample_unseen_poses(c2w, focus, 5, torch.Generator().manual_seed(3))
    torch.testing.assert_close(a[0], b[0])
    single, nearest = sample_unseen_poses(c2w[:1], focus[:1], 4, torch.Generator().manual_seed(0))
    torch.testing.assert_close(single, c2w[:1].expand(4, 3, 4))  # zero spread: copies
    assert (nearest == 0).all()
    empty, none = sample_unseen_poses(c2w, focus, 0, torch.Generator())
    assert empty.shape == (0, 3, 4) and none.shape == (0,)
    with pytest.raises(ValueError, match="spread"):
        sample_unseen_poses(c2w, focus, 1, torch.Generator(), spread=-1.0)
    with pytest.raises(ValueError, match="num"):
        sample_unseen_poses(c2w, focus, -1, torch.Generator())


def test_depth_smoothness_by_hand_and_relative_to_the_patch_depth():
    patch = torch.tensor([[[1.0, 2.0], [1.0, 4.0]]])  # mean 2
    # Across: (2-1)^2 + (4-1)^2 = 10; down: (1-1)^2 + (4-2)^2 = 4; 4 pairs; relative: / 2^2.
    assert depth_smoothness_loss(patch).item() == pytest.approx(14 / 4 / 4)
    assert depth_smoothness_loss(1e3 * patch).item() == pytest.approx(14 / 16, rel=1e-5)
    assert depth_smoothness_loss(torch.full((3, 8, 8), 7.0)).item() == 0.0
    two = torch.cat([patch, torch.full((1, 2, 2), 5.0)])
    assert depth_smoothness_loss(two).item() == pytest.approx(14 / 16 / 2)  # mean over patches


def test_depth_smoothness_edge_inputs_give_zero_or_skip_without_nan():
    rough = torch.tensor([[[1.0, 3.0], [2.0, 1.0]]], requires_grad=True)
    bad = torch.tensor([[[float("nan"), 1.0], [1.0, 1.0]], [[0.0, 0.0], [0.0, 0.0]]], requires_grad=True)
    loss = depth_smoothness_loss(torch.cat([rough, bad]))
    assert loss.item() == pytest.approx(depth_smoothness_loss(rough.detach()).item())  # bad patches skipped
    loss.backward()
    assert torch.isfinite(rough.grad).all() and torch.isfinite(bad.grad).all() and (bad.grad == 0).all()
    for empty in (torch.zeros(0, 8, 8, requires_grad=True), torch.ones(4, 1, 1, requires_grad=True), bad):
        value = depth_smoothness_loss(empty)
        assert value.item() == 0.0 and value.requires_grad
    with pytest.raises(ValueError, match=r"\(P, S, S\)"):
        depth_smoothness_loss(torch.ones(2, 3, 4))
    assert depth_smoothness_loss(torch.tensor([[[1.0, 2.0], [1.0, 4.0]]], dtype=torch.float16)).dtype == torch.float32


@pytest.mark.slow
def test_unseen_patches_take_their_share_of_the_batch_and_train(fern_dir: Path, tmp_path: Path):
    prior_dir = fern_plane_prior(fern_dir, tmp_path / "prior")
    config = tiny_trainer_config(prior_dir, tmp_path / "out", steps=6, max_image_side=64)
    config.pipeline.progress_eval_points = 0
    config.pipeline.datamanager.unseen_patch_ray_fraction = 0.25
    trainer = set_up_trainer(config)
    pipeline = trainer.pipeline
    _, batch = pipeline.datamanager.next_train(0)
    assert "unseen_patch_side" not in batch and len(batch["image"]) == 256  # off by default: all rays are photos'

    pipeline.model.config.unseen_smoothness_loss_mult = 1.0
    rays, batch = pipeline.datamanager.next_train(1)
    assert len(rays) == 256 and len(batch["image"]) == 192 and int(batch["unseen_patch_side"]) == 8
    unseen = rays.metadata["unseen_view"][:, 0]
    assert unseen[192:].all() and not unseen[:192].any()
    assert rays.camera_indices[unseen].max() < len(pipeline.datamanager.train_dataset)
    near_far = pipeline.datamanager.train_dataset.cameras.metadata["near_far"]
    torch.testing.assert_close(rays.metadata["near_far"][unseen][0], torch.stack([near_far[:, 0].min(), near_far[:, 1].max()]))

    outputs = pipeline.model(rays)
    assert outputs["rgb"].shape == (192, 3) and outputs["unseen_expected_depth"].shape == (64, 1)
    losses = pipeline.model.get_loss_dict(outputs, batch, pipeline.model.get_metrics_dict(outputs, batch))
    assert losses["unseen_smoothness_loss"].requires_grad and torch.isfinite(losses["unseen_smoothness_loss"])
    trainer.train()  # and the term trains with every other one, finitely
    assert all(torch.isfinite(p).all() for p in pipeline.model.parameters())
