"""Numerical stability of the pure functions on stiff and extreme inputs.

Every case must give a finite, correct result or a clear error, never a silent NaN.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from conftest import camera_ring
from sparsepose_method.data.low_frequency import low_frequency_map, patch_origins
from sparsepose_method.data.normalization import normalize_scene
from sparsepose_method.eval.pose_metrics import pose_metrics
from sparsepose_method.frontend.bounds import near_far_from_points
from sparsepose_method.geometry import DegenerateAlignmentError, umeyama_sim3
from sparsepose_method.model.encodings import HashGrid
from sparsepose_method.model.losses import (
    confidence_depth_loss,
    free_space_loss,
    pearson_depth_loss,
    ray_distance_to_z_depth,
    z_depth_to_ray_distance,
)
from sparsepose_method.model.schedules import (
    annealing_progress,
    confidence_loss_weight,
    frequency_mask,
    low_frequency_phase,
    num_active_bands,
)

FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
SCALES = [1e-4, 1e-2, 1.0, 1e2, 1e4]


def finite(x) -> bool:
    return bool(torch.isfinite(torch.as_tensor(x)).all())


# ------------------------------------------------------------------------------------- Pearson L_U


@FAST
@given(
    scale=st.sampled_from(SCALES),
    shift=st.floats(-1e4, 1e4),
    seed=st.integers(0, 10_000),
)
def test_pearson_finite_and_in_range_for_any_depth_scale(scale, shift, seed):
    rng = np.random.default_rng(seed)
    pred = torch.tensor(rng.uniform(1, 2, size=(5, 36)) * scale + shift, requires_grad=True)
    prior = torch.tensor(rng.uniform(1, 2, size=(5, 36)) * scale + shift)
    loss = pearson_depth_loss(pred, prior)
    loss.backward()
    assert finite(loss) and 0.0 <= loss.item() <= 2.0 + 1e-6
    assert finite(pred.grad)


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_pearson_under_autocast_inputs(dtype):
    pred = (torch.linspace(0, 1, 64).reshape(2, 32) * 1e3).to(dtype).requires_grad_(True)
    prior = (pred.detach().float() * 3 - 7).to(dtype)
    loss = pearson_depth_loss(pred, prior)
    loss.backward()
    assert loss.dtype == torch.float32 and loss.item() < 1e-2 and finite(pred.grad)


@pytest.mark.parametrize(
    "prior",
    [
        torch.full((3, 16), 5.0),  # constant depth
        torch.full((3, 16), float("nan")),  # all invalid
        torch.full((3, 16), float("inf")),
        torch.full((3, 16), -float("inf")),
    ],
)
def test_pearson_degenerate_priors_give_zero_not_nan(prior):
    pred = torch.rand(3, 16, requires_grad=True)
    loss = pearson_depth_loss(pred, prior)
    loss.backward()
    assert loss.item() == 0.0 and finite(pred.grad)


def test_pearson_tiny_and_huge_depth_ranges():
    base = torch.linspace(0, 1, 25)[None]
    for spread in (1e-4, 1e4):
        # A depth range of 1e-4 at depth 10 is a relative variation of 1e-5, near float32 resolution.
        loss = pearson_depth_loss(10.0 + spread * base, 3.0 + spread * base)
        assert loss.item() == pytest.approx(0.0, abs=1e-2), spread
        loss = pearson_depth_loss(spread * (1.0 + base), spread * (2.0 + base))
        assert loss.item() == pytest.approx(0.0, abs=1e-5), spread


# ------------------------------------------------------------------------------------- confidence L_M


@FAST
@given(scale=st.sampled_from(SCALES), seed=st.integers(0, 10_000), holes=st.floats(0.0, 1.0))
def test_confidence_loss_finite_with_holes_at_any_scale(scale, seed, holes):
    rng = np.random.default_rng(seed)
    pred = torch.tensor(rng.uniform(1, 2, size=(50, 1)) * scale, requires_grad=True)
    prior = rng.uniform(1, 2, size=(50, 1)) * scale
    prior[rng.uniform(size=(50, 1)) < holes] = np.nan
    conf = torch.tensor(rng.uniform(0, 1, size=(50, 1)))
    loss = confidence_depth_loss(pred, torch.tensor(prior), conf)
    loss.backward()
    assert finite(loss) and loss.item() >= 0 and finite(pred.grad)


@pytest.mark.parametrize("conf_value", [0.0, float("nan"), -1.0])
def test_confidence_loss_with_unusable_confidence_is_inert(conf_value):
    pred = torch.rand(20, 1, requires_grad=True)
    loss = confidence_depth_loss(pred, torch.rand(20, 1), torch.full((20, 1), conf_value))
    loss.backward()
    assert loss.item() == 0.0 and torch.count_nonzero(pred.grad) == 0


def test_confidence_loss_inf_prior_and_half_precision():
    pred = torch.ones(4, 1, dtype=torch.float16, requires_grad=True)
    prior = torch.tensor([[1.5], [float("inf")], [2.0], [float("-inf")]], dtype=torch.float16)
    loss = confidence_depth_loss(pred, prior, torch.ones(4, 1, dtype=torch.bfloat16))
    loss.backward()
    assert loss.dtype == torch.float32 and loss.item() == pytest.approx(0.75) and finite(pred.grad)


# ------------------------------------------------------------------------------------- free space


@FAST
@given(scale=st.sampled_from(SCALES), seed=st.integers(0, 10_000), holes=st.floats(0.0, 1.0))
def test_free_space_loss_in_range_at_any_scale_with_holes(scale, seed, holes):
    rng = np.random.default_rng(seed)
    ends = torch.tensor(np.sort(rng.uniform(0.1, 3.0, size=(40, 16, 1)), axis=1) * scale)
    weights = torch.tensor(rng.dirichlet(np.ones(16), size=40)[..., None], requires_grad=True)
    prior = rng.uniform(0.5, 2.5, size=(40, 1)) * scale
    prior[rng.uniform(size=(40, 1)) < holes] = np.nan
    loss = free_space_loss(weights, ends, torch.tensor(prior), torch.tensor(rng.uniform(0, 1, size=(40, 1))))
    loss.backward()
    assert finite(loss) and 0.0 <= loss.item() <= 1.0 + 1e-6 and finite(weights.grad)


def test_free_space_loss_inf_prior_and_unusable_confidence_are_inert():
    weights = torch.full((3, 4, 1), 0.25, requires_grad=True)
    ends = torch.arange(1.0, 5.0).expand(3, 4)[..., None]
    prior = torch.tensor([[float("inf")], [-2.0], [4.0]])
    conf = torch.tensor([[1.0], [1.0], [float("nan")]])
    loss = free_space_loss(weights, ends, prior, conf)
    loss.backward()
    assert loss.item() == 0.0 and torch.count_nonzero(weights.grad) == 0


def test_depth_conversion_extremes():
    z = torch.tensor([[1e-6], [1e6], [float("nan")], [float("inf")]])
    norms = torch.tensor([[1.0], [1.7], [1.2], [1.1]])
    back = ray_distance_to_z_depth(z_depth_to_ray_distance(z, norms), norms)
    torch.testing.assert_close(back, z, equal_nan=True)


# ------------------------------------------------------------------------------------- schedules


@FAST
@given(step=st.floats(-1e9, 1e9), total=st.integers(-5, 10**7), fraction=st.floats(-1.0, 2.0))
def test_schedules_are_bounded_everywhere(step, total, fraction):
    progress = annealing_progress(step, total, fraction)
    assert 0.0 <= progress <= 1.0
    alpha = num_active_bands(progress, 16, 4)
    weights = frequency_mask(alpha, 16, "cosine")
    assert finite(weights) and (weights >= 0).all() and (weights <= 1).all()
    assert 0.0 <= confidence_loss_weight(step, total) <= 0.1 + 1e-12
    assert isinstance(low_frequency_phase(step, total), bool)


@pytest.mark.parametrize("total", [0, 1])
def test_schedules_with_zero_or_one_iteration(total):
    for step in (0, 1, 5):
        assert annealing_progress(step, total) in (0.0, 1.0)
        assert frequency_mask(num_active_bands(annealing_progress(step, total), 8), 8).shape == (8,)
    assert confidence_loss_weight(0, 0) == 0.1 and not low_frequency_phase(0, 0)
    assert low_frequency_phase(0, 1) and not low_frequency_phase(1, 1)


def test_mask_rejects_non_finite_alpha():
    for bad in (float("inf"), float("nan")):
        with pytest.raises(ValueError, match="finite"):
            frequency_mask(bad, 8)


# ------------------------------------------------------------------------------------- near / far


@pytest.mark.parametrize("scale", SCALES)
def test_near_far_scales_with_the_scene(scale):
    c2w = camera_ring(wobble=0.3)
    c2w_scaled = c2w.copy()
    c2w_scaled[:, :3, 3] *= scale
    points = np.random.default_rng(0).normal(scale=0.5, size=(500, 3))
    base = near_far_from_points(points, c2w)
    scaled = near_far_from_points(points * scale, c2w_scaled)
    np.testing.assert_allclose(scaled, base * scale, rtol=1e-9)
    assert (scaled[:, 0] > 0).all() and (scaled[:, 1] > scaled[:, 0]).all()


@pytest.mark.parametrize("depth_range", [1e-4, 1e4])
def test_near_far_with_extreme_depth_ranges(depth_range):
    c2w = np.eye(4)[None]
    points = np.array([[0, 0, 1.0], [0, 0, 1.0 + depth_range]])
    near, far = near_far_from_points(points, c2w)[0]
    assert 0 < near < 1.0 and far > 1.0 + depth_range  # the whole cloud stays inside, near stays positive
    np.testing.assert_allclose(far, 1.0 + depth_range * 1.05, rtol=1e-9)
    if depth_range < 1:  # the margin fits in front of the cloud: exactly the paper's bounds
        np.testing.assert_allclose(far - near, depth_range * 1.1, rtol=1e-6)
    else:  # it would reach behind the camera: half the nearest depth instead
        assert near == pytest.approx(0.5)


def test_near_far_constant_depth_and_zero_margin():
    points = np.array([[0.0, 0.0, 2.0]] * 5)
    near, far = near_far_from_points(points, np.eye(4)[None], margin=0.0)[0]
    assert 0 < near < far and far == pytest.approx(2.0, rel=1e-2)


def test_near_far_errors_and_unseen_cameras():
    behind = np.array([[0.0, 0.0, -3.0]])
    with pytest.raises(ValueError, match="no camera sees"):
        near_far_from_points(behind, np.eye(4)[None])
    with pytest.raises(ValueError, match="no camera sees"):
        near_far_from_points(np.full((4, 3), np.nan), np.eye(4)[None])
    turned = np.stack([np.eye(4), np.diag([1.0, -1.0, -1.0, 1.0])])  # second camera looks away
    bounds = near_far_from_points(np.array([[0.0, 0.0, 2.0], [0.1, 0.0, 4.0]]), turned)
    np.testing.assert_allclose(bounds[1], bounds[0])
    with pytest.raises(ValueError, match=r"\(M, 3\)"):
        near_far_from_points(np.zeros((4, 2)), np.eye(4)[None])


# ------------------------------------------------------------------------------------- alignment, metrics


@pytest.mark.parametrize("scale", SCALES)
def test_umeyama_recovers_sim3_at_any_scale(scale):
    rng = np.random.default_rng(3)
    source = rng.normal(size=(6, 3))
    rotation = Rotation.from_euler("xyz", [30, -60, 90], degrees=True).as_matrix()
    target = scale * source @ rotation.T + np.array([5.0, -1.0, 2.0]) * scale
    sim = umeyama_sim3(source, target)
    assert sim.scale == pytest.approx(scale, rel=1e-9)
    np.testing.assert_allclose(sim.apply(source), target, atol=1e-9 * max(scale, 1.0))


@pytest.mark.parametrize(
    "points, message",
    [
        (np.zeros((4, 3)), "coincident"),
        (np.array([[0, 0, 0], [1, 1, 1], [2, 2, 2], [3, 3, 3.0]]), "collinear"),
        (np.zeros((2, 3)), "at least 3"),
        (np.array([[0, 0, 0], [1, 0, 0], [np.nan, 0, 1.0]]), "non-finite"),
    ],
)
def test_umeyama_degenerate_sets_raise(points, message):
    with pytest.raises(DegenerateAlignmentError, match=message):
        umeyama_sim3(points, points + 1.0)


def test_pose_metrics_on_degenerate_rigs():
    # Pure rotation: every camera at one centre -> no ATE (clear reason), relative rotations still defined.
    c2w = np.tile(np.eye(4), (3, 1, 1))
    for i, angle in enumerate((0, 20, 40)):
        c2w[i, :3, :3] = Rotation.from_euler("y", angle, degrees=True).as_matrix()
    metrics = pose_metrics(c2w, c2w)
    assert metrics["ate"] is None and "coincident" in metrics["ate_error"]
    assert metrics["rra@5"] == 1.0
    assert all(v is None or math.isfinite(v) for v in metrics["pair_rotation_deg"])
    # A single view: no pairs, defined zeros, registration 1.
    single = pose_metrics(c2w[:1], c2w[:1])
    assert single["registration_rate"] == 1.0 and single["rra@5"] == 0.0 and single["ate"] is None


# ------------------------------------------------------------------------------------- normalization


@pytest.mark.parametrize("scale", SCALES)
def test_normalization_absorbs_scene_scale(scale):
    c2w = camera_ring(wobble=0.3)
    points = np.random.default_rng(1).normal(scale=0.5, size=(300, 3))
    base = normalize_scene(c2w, points)
    scaled_c2w = c2w.copy()
    scaled_c2w[:, :3, 3] *= scale
    scaled = normalize_scene(scaled_c2w, points * scale)
    np.testing.assert_allclose(scaled.apply_to_poses(scaled_c2w), base.apply_to_poses(c2w), atol=1e-9)
    assert scaled.scale == pytest.approx(base.scale / scale, rel=1e-9)


@pytest.mark.parametrize(
    "rig",
    ["single", "coincident", "collinear"],
)
def test_normalization_of_degenerate_rigs_is_finite(rig):
    if rig == "single":
        c2w = camera_ring(1, wobble=0.3)
    elif rig == "coincident":
        c2w = camera_ring(3, wobble=0.3)
        c2w[:, :3, 3] = c2w[0, :3, 3]
    else:
        c2w = np.tile(np.eye(4), (3, 1, 1))
        c2w[:, 0, 3] = [0.0, 1.0, 2.0]  # cameras on a line, parallel axes
    norm = normalize_scene(c2w)
    out = norm.apply_to_poses(c2w)
    assert np.isfinite(out).all() and np.isfinite(norm.scale) and norm.scale > 0


def test_normalization_rejects_non_finite_poses():
    c2w = camera_ring(wobble=0.3)
    c2w[1, 0, 3] = np.nan
    with pytest.raises(ValueError, match="NaN or inf"):
        normalize_scene(c2w)


# ------------------------------------------------------------------------------------- maps and encodings


def test_low_frequency_map_extremes():
    assert low_frequency_map(torch.zeros(1, 1, 3)).all()
    bright = low_frequency_map(torch.full((9, 9, 3), 1e4))
    assert bright.all()  # constant, however bright
    nan_image = low_frequency_map(torch.full((6, 6, 3), float("nan")))
    assert not nan_image.any()
    assert patch_origins(torch.ones(2, 2, dtype=torch.bool), 8).shape == (0, 2)


def test_hash_grid_boundaries_and_half_precision():
    grid = HashGrid(num_levels=4, min_res=4, max_res=64, log2_hashmap_size=10, features_per_level=2)
    corners = torch.tensor([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [1.0, 0.0, 0.5]])
    out = grid(corners)
    assert finite(out)
    half = grid(torch.rand(10, 3).half())
    assert half.dtype == torch.float32 and finite(half)
