"""Training-time focal refinement: the ray arithmetic alone, and the model option end to end."""

from __future__ import annotations

import math

import pytest
import torch
from scipy.spatial.transform import Rotation

from sparsepose_method.model.focal_refinement import scale_ray_focal


def _pinhole_rays(focal: float, rotation: torch.Tensor) -> torch.Tensor:
    """World directions of a few pixels of an OpenGL-axes pinhole camera (optical axis -z)."""
    uv = torch.tensor([[0.0, 0.0], [30.0, -20.0], [-45.0, 10.0], [5.0, 40.0]])  # offsets from the principal point
    cam = torch.cat([uv / focal, -torch.ones(len(uv), 1)], dim=1)
    cam = cam / cam.norm(dim=1, keepdim=True)
    return cam @ rotation.T


def test_scaling_the_focal_gives_the_rays_of_the_longer_lens():
    rotation = torch.tensor(Rotation.from_rotvec([0.2, -0.4, 0.1]).as_matrix(), dtype=torch.float32)
    rays = _pinhole_rays(100.0, rotation)
    rotations = rotation.expand(len(rays), 3, 3)
    scaled = scale_ray_focal(rays, rotations, torch.tensor(math.log(1.25)))
    torch.testing.assert_close(scaled, _pinhole_rays(125.0, rotation), atol=1e-6, rtol=0)
    torch.testing.assert_close(scale_ray_focal(rays, rotations, torch.tensor(0.0)), rays, atol=1e-6, rtol=0)
    torch.testing.assert_close(scaled[0], rays[0])  # the optical axis does not move


def test_the_scale_receives_a_gradient():
    rotation = torch.eye(3)
    rays = _pinhole_rays(100.0, rotation)
    log_scale = torch.zeros((), requires_grad=True)
    target = _pinhole_rays(110.0, rotation)
    loss = (scale_ray_focal(rays, rotation.expand(len(rays), 3, 3), log_scale) - target).pow(2).sum()
    loss.backward()
    assert log_scale.grad is not None and log_scale.grad < 0  # a longer focal lowers the loss


@pytest.mark.slow
def test_focal_refinement_trains_and_reports_its_scale(fern_dir, tmp_path):
    """The option end to end: a few steps on fern, the focal scale logged and moved from 1."""
    from conftest import tiny_trainer_config, train

    config = tiny_trainer_config(fern_dir, tmp_path, steps=20)
    config.pipeline.model.focal_refinement = True
    trainer = train(config)
    model = trainer.pipeline.model
    assert model.log_focal_scale is not None
    assert "focal_opt" in model.get_param_groups()
    assert model.log_focal_scale.detach().abs() > 0  # it was optimized
