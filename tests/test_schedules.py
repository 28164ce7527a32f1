"""Annealing masks/windows, phases and the lambda ramp against their formulas."""

from __future__ import annotations

import math
from typing import Optional

import pytest
import torch

from sparsepose_method.model.encodings import AnnealedHashEncoding, AnnealedPositionalEncoding
from sparsepose_method.model.schedules import (
    annealing_progress,
    confidence_loss_weight,
    frequency_mask,
    low_frequency_phase,
    num_active_bands,
)


@pytest.mark.parametrize(
    "alpha, expected",
    [
        (0.0, [0, 0, 0, 0]),
        (1.0, [1, 0, 0, 0]),
        (2.5, [1, 1, 0.5, 0]),
        (4.0, [1, 1, 1, 1]),
        (7.0, [1, 1, 1, 1]),
        (-3.0, [0, 0, 0, 0]),
    ],
)
def test_linear_mask_is_freenerf(alpha, expected):
    torch.testing.assert_close(frequency_mask(alpha, 4, "linear"), torch.tensor(expected, dtype=torch.float32))


def test_cosine_window_is_barf():
    alpha = 1.3
    weights = frequency_mask(alpha, 4, "cosine")
    expected = [0.5 * (1 - math.cos(math.pi * min(max(alpha - l, 0), 1))) for l in range(4)]
    torch.testing.assert_close(weights, torch.tensor(expected, dtype=torch.float32))
    assert weights[0] == 1.0 and weights[2] == 0.0 and 0.0 < weights[1] < 0.3


def test_mask_edge_cases():
    assert frequency_mask(3.0, 0).shape == (0,)
    with pytest.raises(ValueError, match="window"):
        frequency_mask(1.0, 4, "gaussian")
    with pytest.raises(ValueError, match="finite"):
        frequency_mask(float("nan"), 4)


@pytest.mark.parametrize(
    "step, total, fraction, expected",
    [(0, 100, 0.5, 0.0), (25, 100, 0.5, 0.5), (50, 100, 0.5, 1.0), (500, 100, 0.5, 1.0), (-5, 100, 1.0, 0.0),
     (10, 0, 0.5, 1.0), (0, 1, 1.0, 0.0), (1, 1, 1.0, 1.0), (3, 100, 0.0, 1.0)],
)
def test_annealing_progress(step, total, fraction, expected):
    assert annealing_progress(step, total, fraction) == pytest.approx(expected)


def test_active_bands_interpolate_from_the_start_bands():
    assert num_active_bands(0.0, 16, 4) == 4
    assert num_active_bands(0.5, 16, 4) == 10
    assert num_active_bands(1.0, 16, 4) == 16
    assert num_active_bands(2.0, 16, 40) == 16
    assert num_active_bands(0.25, 10) == 2.5


@pytest.mark.parametrize(
    "step, total, expected", [(0, 100, True), (50, 100, True), (51, 100, False), (1000, 100, False), (0, 0, False), (0, 1, True), (1, 1, False)]
)
def test_low_frequency_phase_is_the_first_half(step, total, expected):
    assert low_frequency_phase(step, total) is expected


@pytest.mark.parametrize(
    "step, total, expected",
    [(0, 100, 0.0), (50, 100, 0.0), (75, 100, 0.05), (100, 100, 0.1), (250, 100, 0.1), (0, 0, 0.1), (1, 1, 0.1)],
)
def test_confidence_weight_ramps_to_0_1(step, total, expected):
    assert confidence_loss_weight(step, total) == pytest.approx(expected)


def test_encodings_apply_their_band_weights():
    pe = AnnealedPositionalEncoding(in_dim=3, num_frequencies=4)
    x = torch.rand(5, 3)
    full = pe(x)
    assert full.shape == (5, 3 * 9)
    pe.set_active_bands(1.0, "linear")
    masked = pe(x)
    torch.testing.assert_close(masked[:, :3], x)  # the raw input is never masked
    sines = masked[:, 3:].reshape(5, 3, 2, 4)[..., 1:]
    assert torch.count_nonzero(sines) == 0
    torch.testing.assert_close(masked[:, 3:].reshape(5, 3, 2, 4)[..., 0], full[:, 3:].reshape(5, 3, 2, 4)[..., 0])

    grid = AnnealedHashEncoding(num_levels=4, min_res=4, max_res=32, log2_hashmap_size=8, features_per_level=2)
    grid.set_active_bands(2.0, "linear")
    out = grid(torch.rand(7, 3)).reshape(7, 4, 2)
    assert torch.count_nonzero(out[:, 2:]) == 0 and torch.count_nonzero(out[:, :2]) > 0
    assert "band_weights" in grid.state_dict()


def _planned_model(depth_loss_span: Optional[str]):
    """A small model with L_U and L_M on; ``depth_loss_span`` None keeps the config's default."""
    from nerfstudio.data.scene_box import SceneBox

    from sparsepose_method.model.model import SparsePoseModelConfig

    spans = {} if depth_loss_span is None else {"depth_loss_span": depth_loss_span}
    config = SparsePoseModelConfig(
        low_frequency_regularization=True, confidence_depth_loss=True, num_levels=4, log2_hashmap_size=10,
        max_res=64, **spans,
    )
    return config.setup(scene_box=SceneBox(aabb=torch.tensor([[-1.0] * 3, [1.0] * 3])), num_train_data=3, metadata={})


@pytest.mark.parametrize("depth_loss_span", ["schedule", None])
def test_the_depth_losses_phases_span_the_schedules_or_by_default_the_run(depth_loss_span):
    """A budget of 600 steps under the 1500-step floor: over the schedules L_U stays on to the end and L_M
    never starts; over the run (the default) L_U ends at step 300 and L_M ramps to 0.1 at T. Until a
    budget has measured T (no run length yet) both follow the schedules."""
    model = _planned_model(depth_loss_span)
    model.set_total_steps(10**6, run_steps=0)
    assert model.depth_loss_steps == 10**6 and model.low_frequency_phase_active(599) and model.confidence_loss_weight(599) == 0.0
    model.set_total_steps(1500, run_steps=600)
    if depth_loss_span == "schedule":
        assert model.depth_loss_steps == 1500
        assert model.low_frequency_phase_active(599) and model.confidence_loss_weight(599) == 0.0
    else:
        assert model.depth_loss_steps == 600
        assert model.low_frequency_phase_active(300) and not model.low_frequency_phase_active(301)
        assert model.confidence_loss_weight(300) == 0.0
        assert model.confidence_loss_weight(599) == pytest.approx(0.1 * (299 / 300))
    assert model.total_steps == 1500  # the annealing and learning rates keep the schedules' T either way
