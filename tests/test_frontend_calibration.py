"""The calibration benchmark's leave-one-scene-out selection (``benchmarks/frontend_calibration.py``):
thresholds chosen without the scene they score, on recorded evidence, with the verdict's own rules."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _calibration():
    spec = importlib.util.spec_from_file_location("frontend_calibration", ROOT / "benchmarks" / "frontend_calibration.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def _row(scene: str, rotation: float, accurate: bool, profile: float = 0.02) -> dict:
    evidence = {
        "reprojection_error_px": 0.4, "median_triangulation_angle_deg": 5.0, "observations_per_view": [300, 300, 300],
        "registered_views": [0, 1, 2], "missing_views": [], "points_in_3_views": 120, "median_view_rotation_deg": rotation,
        "focal_mode": "self-calibrated", "focal_starts": [[0.8, 500, 3]], "chosen_start_focal_relative": 0.8,
        "focal_profile_half_width": profile, "focal_matches_relative": 0.8, "focal_step": 1.1,
        "rotation_change_per_focal_step_deg": {"median": [0.5, 0.5], "max": [0.6, 0.6]},
        "pair_rotation_disagreement_deg": {"0-1": 0.2},
    }
    error = 0.01 if accurate else 0.2
    return {"case": f"{scene}/{rotation}", "scene": scene, "verdict": "unreliable", "accurate": str(accurate),
            "focal_error": str(error), "focal_reliable": "False", "rotations_accurate": "True",
            "reference_focal_relative": str(0.8 / (1 + error)), "evidence": json.dumps(evidence)}


def test_a_threshold_fitted_on_the_other_scenes_is_scored_on_the_left_out_one():
    """Three scenes: an accurate case at 4 degrees of rotation (a), a wrong one at 4 degrees (b), an
    accurate one at 20 (c). On all three together the rotation threshold that calls nothing wrong
    reliable keeps b out; chosen without b, the most permissive threshold calls b reliable: leave one
    scene out counts what a threshold tuned on the scored scene would hide."""
    calibration = _calibration()
    rows = [_row("a", 4.0, True), _row("b", 4.0, False), _row("c", 20.0, True)]
    table = calibration.rule_table(rows)
    in_sample = calibration.choose_thresholds(table, np.ones(3, dtype=bool))
    reliable, accurate, _, _, _ = calibration.replayed_outcome(table, in_sample)
    assert not (reliable & ~accurate).any() and reliable[2]
    result = calibration.leave_one_scene_out(rows)
    assert result["choices"]["b"]["min_view_rotation_for_focal_deg"] == 0.0
    assert result["reliable"][1] and not result["accurate"][1]  # b: wrong and reliable, counted
    assert result["choices"]["a"]["min_view_rotation_for_focal_deg"] > 4.0  # b in training keeps a out
    assert not result["reliable"][0] and result["reliable"][2]
    counts = calibration.scene_counts(rows, result["reliable"], result["accurate"])
    assert counts["total"]["wrong_rel"] == 1 and counts["b"]["wrong_rel"] == 1 and counts["c"]["acc_rel"] == 1


def test_a_trusted_focal_is_scored_with_the_matches_own_focal():
    """Where the replayed verdict trusts a focal the run doubted (and moved by a prior), the case is
    scored with the focal the matches found (``focal_matches_relative`` against the reference)."""
    calibration = _calibration()
    row = _row("a", 4.0, False)
    row["reference_focal_relative"] = "0.81"  # the matches' 0.8 is 1.2% short: accurate once trusted
    table = calibration.rule_table([row])
    default = {k: v.index(getattr(calibration._defaults(), k)) for k, v in calibration.TUNED.items()}
    doubting = calibration.replayed_outcome(table, default)
    assert not doubting[0][0] and not doubting[1][0]
    trusting = calibration.replayed_outcome(table, {**default, "min_view_rotation_for_focal_deg": 3})
    assert trusting[0][0] and trusting[1][0] and trusting[2][0] and trusting[3][0] and trusting[4][0]
