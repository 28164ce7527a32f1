"""L_U (patch Pearson), L_M (confidence-weighted) and free-space depth losses."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import fern_plane_prior, tiny_trainer_config
from sparsepose_method.model.losses import (
    PearsonDepthLoss,
    confidence_depth_loss,
    free_space_loss,
    pearson_depth_loss,
    ray_distance_to_z_depth,
    z_depth_to_ray_distance,
)


def test_pearson_matches_numpy_corrcoef():
    rng = np.random.default_rng(0)
    pred = rng.uniform(1, 5, size=(6, 64))
    prior = pred * rng.uniform(0.5, 2.0, size=(6, 1)) + rng.normal(scale=0.7, size=(6, 64))
    expected = np.mean([1 - np.corrcoef(pred[i], prior[i])[0, 1] for i in range(6)])
    loss = pearson_depth_loss(torch.tensor(pred), torch.tensor(prior))
    assert loss.dtype == torch.float32
    assert loss.item() == pytest.approx(expected, abs=1e-5)


def test_pearson_is_invariant_to_depth_scale_and_shift():
    rng = np.random.default_rng(1)
    pred = torch.tensor(rng.uniform(1, 2, size=(4, 49)))
    prior = torch.tensor(rng.uniform(1, 2, size=(4, 49)))
    base = pearson_depth_loss(pred, prior)
    for a, b in ((1e-4, 0.0), (1e4, 3.0), (2.0, -1.0)):
        assert pearson_depth_loss(a * pred + b, prior).item() == pytest.approx(base.item(), abs=1e-4)
        assert pearson_depth_loss(pred, a * prior + b).item() == pytest.approx(base.item(), abs=1e-4)
    assert pearson_depth_loss(pred, 3 * pred + 1).item() == pytest.approx(0.0, abs=1e-6)
    assert pearson_depth_loss(pred, -pred).item() == pytest.approx(2.0, abs=1e-6)


def test_constant_nan_and_empty_patches_are_skipped():
    good_pred = torch.linspace(1, 2, 16)[None]
    good_prior = torch.linspace(3, 5, 16)[None]
    constant_prior = torch.full((1, 16), 4.0)
    nan_prior = torch.full((1, 16), float("nan"))
    pred = torch.cat([good_pred, good_pred, good_pred]).requires_grad_(True)
    prior = torch.cat([good_prior, constant_prior, nan_prior])
    loss = pearson_depth_loss(pred, prior)
    assert loss.item() == pytest.approx(0.0, abs=1e-6)  # only the good patch counts
    loss.backward()
    assert torch.isfinite(pred.grad).all()
    # Nothing usable at all: an exact, differentiable zero.
    pred2 = torch.ones(2, 16, requires_grad=True)
    zero = pearson_depth_loss(pred2, torch.cat([constant_prior, nan_prior]))
    zero.backward()
    assert zero.item() == 0.0 and torch.count_nonzero(pred2.grad) == 0
    assert pearson_depth_loss(torch.zeros(0, 16), torch.zeros(0, 16)).item() == 0.0
    # Too few valid pixels.
    sparse_prior = torch.full((1, 16), float("nan"))
    sparse_prior[0, :3] = torch.tensor([1.0, 2.0, 3.0])
    assert pearson_depth_loss(good_pred, sparse_prior, min_valid=4).item() == 0.0


def test_flat_rendered_patch_has_finite_gradient():
    pred = torch.full((1, 25), 2.0, requires_grad=True)
    prior = torch.linspace(1, 3, 25)[None]
    loss = pearson_depth_loss(pred, prior)
    loss.backward()
    assert torch.isfinite(loss) and torch.isfinite(pred.grad).all() and loss.item() == pytest.approx(1.0)


def test_pearson_half_precision_inputs_compute_in_fp32():
    pred = torch.linspace(1, 2, 32, dtype=torch.float16)[None]
    prior = (pred.float() * 2 + 1).to(torch.bfloat16)
    loss = PearsonDepthLoss()(pred, prior)
    assert loss.dtype == torch.float32 and loss.item() == pytest.approx(0.0, abs=1e-3)


def test_pearson_shape_errors_name_the_expected_shape():
    with pytest.raises(ValueError, match=r"\(P, K\)"):
        pearson_depth_loss(torch.zeros(16), torch.zeros(16))


def test_confidence_loss_weighted_mean():
    pred = torch.tensor([[1.0], [2.0], [3.0], [4.0]])
    prior = torch.tensor([[1.5], [2.0], [float("nan")], [5.0]])
    conf = torch.tensor([[1.0], [0.5], [1.0], [0.25]])
    expected_l1 = (1.0 * 0.5 + 0.5 * 0.0 + 0.25 * 1.0) / (1.0 + 0.5 + 0.25)
    assert confidence_depth_loss(pred, prior, conf).item() == pytest.approx(expected_l1)
    expected_l2 = (1.0 * 0.25 + 0.25 * 1.0) / 1.75
    assert confidence_depth_loss(pred, prior, conf, kind="l2").item() == pytest.approx(expected_l2)


def test_confidence_loss_zero_confidence_is_inert():
    pred = torch.rand(10, 1, requires_grad=True)
    loss = confidence_depth_loss(pred, torch.rand(10, 1), torch.zeros(10, 1))
    loss.backward()
    assert loss.item() == 0.0 and torch.count_nonzero(pred.grad) == 0
    one_hot = torch.zeros(10, 1)
    one_hot[3] = 1.0
    prior = torch.full((10, 1), 2.0)
    assert confidence_depth_loss(torch.ones(10, 1), prior, one_hot).item() == pytest.approx(1.0)


def test_depth_conversions_roundtrip():
    z = torch.tensor([[1.0], [2.0], [float("nan")]])
    norms = torch.tensor([[1.0], [1.5], [1.2]])
    distance = z_depth_to_ray_distance(z, norms)
    torch.testing.assert_close(distance[:2], torch.tensor([[1.0], [3.0]]))
    torch.testing.assert_close(ray_distance_to_z_depth(distance, norms), z, equal_nan=True)
    with pytest.raises(ValueError, match="same shape"):
        z_depth_to_ray_distance(torch.zeros(3, 1), torch.zeros(3))


def _two_rays():
    # Ray 0: samples ending at 1, 2, 3, 4 with weights 0.1, 0.2, 0.3, 0.4; ray 1: all weight on the last sample.
    ends = torch.tensor([[1.0, 2.0, 3.0, 4.0], [1.0, 2.0, 3.0, 4.0]])[..., None]
    weights = torch.tensor([[0.1, 0.2, 0.3, 0.4], [0.0, 0.0, 0.0, 1.0]])[..., None]
    return weights, ends


def test_free_space_loss_counts_opacity_in_front_of_the_prior():
    weights, ends = _two_rays()
    prior = torch.tensor([[4.0], [4.0]])
    # margin 0.2: the stretch ends at 3.2, so ray 0's first three samples (0.6) and nothing of ray 1.
    conf = torch.tensor([[1.0], [1.0]])
    assert free_space_loss(weights, ends, prior, conf, margin=0.2).item() == pytest.approx(0.6 / 2)
    # Confidence weights the rays; a larger margin shortens the stretch (ends at 2.0 exclusive -> 0.1).
    conf = torch.tensor([[0.5], [1.5]])
    assert free_space_loss(weights, ends, prior, conf, margin=0.2).item() == pytest.approx(0.5 * 0.6 / 2.0)
    assert free_space_loss(weights, ends, prior, torch.ones(2, 1), margin=0.5).item() == pytest.approx(0.1 / 2)


def test_free_space_loss_ignores_unusable_priors_and_has_finite_gradients():
    weights, ends = _two_rays()
    weights = weights.clone().requires_grad_(True)
    prior = torch.tensor([[float("nan")], [0.0]])
    loss = free_space_loss(weights, ends, prior, torch.ones(2, 1))
    loss.backward()
    assert loss.item() == 0.0 and torch.count_nonzero(weights.grad) == 0
    empty = free_space_loss(torch.zeros(0, 4, 1), torch.zeros(0, 4, 1), torch.zeros(0, 1), torch.zeros(0, 1))
    assert empty.item() == 0.0
    half = free_space_loss(weights.detach().half(), ends.half(), torch.full((2, 1), 4.0).half(), torch.ones(2, 1).half())
    assert half.dtype == torch.float32 and half.item() == pytest.approx(0.3, abs=1e-3)


def test_free_space_loss_shape_and_margin_errors_say_what_is_expected():
    weights, ends = _two_rays()
    with pytest.raises(ValueError, match=r"\(R, K, 1\)"):
        free_space_loss(weights[..., 0], ends[..., 0], torch.ones(2, 1), torch.ones(2, 1))
    with pytest.raises(ValueError, match=r"\(R, 1\)"):
        free_space_loss(weights, ends, torch.ones(2), torch.ones(2, 1))
    with pytest.raises(ValueError, match="margin"):
        free_space_loss(weights, ends, torch.ones(2, 1), torch.ones(2, 1), margin=1.0)


def test_free_space_loss_is_logged_always_and_trained_only_when_weighted(fern_dir: Path, tmp_path: Path):
    prior_dir = fern_plane_prior(fern_dir, tmp_path / "prior")
    config = tiny_trainer_config(prior_dir, tmp_path / "out", steps=10, max_image_side=64)
    pipeline = config.pipeline.setup(device="cpu", test_mode="val")
    pipeline.train()
    _, losses, metrics = pipeline.get_train_loss_dict(0)
    assert "free_space_loss" not in losses and 0.0 <= metrics["free_space_opacity"].item() <= 1.0
    pipeline.model.config.free_space_loss_mult = 0.05
    _, losses, metrics = pipeline.get_train_loss_dict(1)
    torch.testing.assert_close(losses["free_space_loss"], 0.05 * metrics["free_space_opacity"])
    assert losses["free_space_loss"].requires_grad
