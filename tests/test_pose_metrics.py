"""Pose metrics and Sim(3) alignment against hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sparsepose_method.eval.depth_metrics import depth_accuracy, sample_depth
from sparsepose_method.eval.pose_metrics import (
    absolute_trajectory_error,
    accuracy_at,
    mean_average_accuracy,
    nearest_reference_view,
    pose_metrics,
    relative_pose_errors,
    vector_angle_deg,
)
from sparsepose_method.geometry import DegenerateAlignmentError, Sim3, camera_sim3, rotation_angle_deg, umeyama_sim3


def look_at_rig(num: int = 4, radius: float = 3.0) -> np.ndarray:
    """``num`` OpenCV cameras on a circle at height 1, all looking at the origin."""
    poses = []
    for k in range(num):
        a = 2 * np.pi * k / num
        centre = np.array([radius * np.cos(a), radius * np.sin(a), 1.0])
        forward = -centre / np.linalg.norm(centre)
        right = np.cross(forward, [0, 0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        c2w = np.eye(4)
        c2w[:3, :3] = np.stack([right, down, forward], axis=1)
        c2w[:3, 3] = centre
        poses.append(c2w)
    return np.stack(poses)


def test_umeyama_identity():
    pts = np.random.default_rng(0).normal(size=(6, 3))
    sim = umeyama_sim3(pts, pts)
    assert sim.scale == pytest.approx(1.0)
    np.testing.assert_allclose(sim.rotation, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(sim.translation, 0.0, atol=1e-12)


def test_umeyama_recovers_known_sim3():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(8, 3))
    rot = Rotation.from_euler("xyz", [30, -50, 110], degrees=True).as_matrix()
    dst = 2.5 * src @ rot.T + np.array([1.0, -2.0, 0.5])
    sim = umeyama_sim3(src, dst)
    assert sim.scale == pytest.approx(2.5)
    np.testing.assert_allclose(sim.rotation, rot, atol=1e-10)
    np.testing.assert_allclose(sim.translation, [1.0, -2.0, 0.5], atol=1e-10)
    np.testing.assert_allclose(sim.apply(src), dst, atol=1e-10)
    np.testing.assert_allclose(sim.matrix()[:3, :3], 2.5 * rot, atol=1e-10)


def test_umeyama_never_returns_a_reflection():
    src = np.random.default_rng(2).normal(size=(5, 3))
    mirrored = src * np.array([1.0, 1.0, -1.0])
    sim = umeyama_sim3(src, mirrored)
    assert np.linalg.det(sim.rotation) == pytest.approx(1.0)


@pytest.mark.parametrize(
    "points, words",
    [
        (np.zeros((4, 3)), "coincident"),
        (np.array([[0.0, 0, 0], [1, 1, 1], [2, 2, 2], [3, 3, 3]]), "collinear"),
        (np.array([[0.0, 0, 0], [1, 0, 0]]), "at least 3"),
    ],
)
def test_degenerate_sets_raise_a_clear_error(points, words):
    target = np.random.default_rng(3).normal(size=points.shape)
    with pytest.raises(DegenerateAlignmentError, match=words):
        umeyama_sim3(points, target)
    with pytest.raises(DegenerateAlignmentError, match=words):
        umeyama_sim3(target, points)


def test_degenerate_cameras_give_no_ate_and_no_nan():
    gt = look_at_rig(3)
    gt[:, :3, 3] = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])  # collinear centres
    m = pose_metrics(gt, gt)
    assert m["ate"] is None and "collinear" in m["ate_error"]
    assert m["rra@5"] == 1.0 and m["rta@5"] == 1.0
    for key in ("rra@5", "rta@5", "rra@15", "rta@15", "maa@30", "registration_rate"):
        assert np.isfinite(m[key])


def test_angles():
    assert rotation_angle_deg(np.eye(3)) == pytest.approx(0.0)
    assert rotation_angle_deg(Rotation.from_euler("z", 37, degrees=True).as_matrix()) == pytest.approx(37.0)
    assert vector_angle_deg(np.array([1.0, 0, 0]), np.array([0, 2.0, 0])) == pytest.approx(90.0)
    assert vector_angle_deg(np.array([1.0, 0, 0]), np.zeros(3)) == pytest.approx(180.0)


def test_identity_poses_are_perfect():
    gt = look_at_rig(4)
    m = pose_metrics(gt, gt)
    assert m["ate"] == pytest.approx(0.0, abs=1e-9)
    assert m["registration_rate"] == 1.0
    assert (m["rra@5"], m["rta@5"], m["rra@15"], m["rta@15"], m["maa@30"]) == (1.0, 1.0, 1.0, 1.0, 1.0)


def test_metrics_are_invariant_to_a_similarity_of_the_estimate():
    gt = look_at_rig(4)
    sim = Sim3(0.3, Rotation.from_euler("xyz", [10, 80, -30], degrees=True).as_matrix(), np.array([5.0, 1, -2]))
    m = pose_metrics(sim.apply_to_poses(gt), gt)
    assert m["ate"] == pytest.approx(0.0, abs=1e-9)
    rel = relative_pose_errors(sim.apply_to_poses(gt), gt)
    np.testing.assert_allclose(rel["rotation_deg"], 0.0, atol=1e-5)
    np.testing.assert_allclose(rel["translation_deg"], 0.0, atol=1e-5)


def test_known_rotation_error_of_one_camera():
    gt = look_at_rig(3)
    est = gt.copy()
    # Rotate camera 2 by 10 degrees about its own optical axis (its centre stays put).
    est[2, :3, :3] = gt[2, :3, :3] @ Rotation.from_euler("z", 10, degrees=True).as_matrix()
    rel = relative_pose_errors(est, gt)
    pairs = [tuple(p) for p in rel["pairs"]]
    errors = dict(zip(pairs, rel["rotation_deg"]))
    assert errors[(0, 1)] == pytest.approx(0.0, abs=1e-6)
    assert errors[(0, 2)] == pytest.approx(10.0)
    assert errors[(1, 2)] == pytest.approx(10.0)
    m = pose_metrics(est, gt)
    assert m["rra@5"] == pytest.approx(1 / 3)
    assert m["rra@15"] == pytest.approx(1.0)
    assert m["ate"] == pytest.approx(0.0, abs=1e-9)  # centres are untouched


def test_accuracy_and_maa_hand_computed():
    rot = np.array([0.5, 4.0, 10.0])
    trans = np.array([0.2, 1.0, 3.0])
    assert accuracy_at(rot, 5) == pytest.approx(2 / 3)
    assert accuracy_at(rot, 15) == pytest.approx(1.0)
    assert accuracy_at(np.array([]), 5) == 0.0
    # max errors 0.5, 4, 10 are below t for 30, 26 and 20 of the thresholds 1..30.
    assert mean_average_accuracy(rot, trans, 30) == pytest.approx((30 + 26 + 20) / 90)
    assert mean_average_accuracy(np.array([np.inf]), np.array([0.0])) == 0.0


def test_ate_hand_computed():
    # Square rig in z=0; the estimate lifts alternate corners by +-e: no rotation or shift helps, the
    # optimal scale is 8 / (8 + 4 e^2) and the residuals follow in closed form.
    e = 0.1
    gt = np.tile(np.eye(4), (4, 1, 1))
    gt[:, :3, 3] = [[1, 1, 0], [-1, 1, 0], [-1, -1, 0], [1, -1, 0]]
    est = gt.copy()
    est[:, 2, 3] = [e, -e, e, -e]
    s = 8 / (8 + 4 * e**2)
    expected = np.sqrt(2 * (s - 1) ** 2 + (s * e) ** 2)
    out = absolute_trajectory_error(est, gt)
    assert out["ate"] == pytest.approx(expected, rel=1e-9)
    assert out["rig_extent"] == pytest.approx(2 * np.sqrt(2))
    assert out["ate_percent"] == pytest.approx(100 * expected / (2 * np.sqrt(2)))


def test_unregistered_views_count_as_failures():
    gt = look_at_rig(3)
    m = pose_metrics(gt, gt, registered=[True, True, False])
    assert m["registration_rate"] == pytest.approx(2 / 3)
    assert m["num_registered"] == 2
    assert m["rra@5"] == pytest.approx(1 / 3) and m["rta@15"] == pytest.approx(1 / 3)
    assert m["ate"] is None and "at least 3" in m["ate_error"]
    assert m["pair_rotation_deg"][1] is None


def test_shape_errors_name_the_expected_shape():
    with pytest.raises(ValueError, match=r"\(N, 4, 4\)"):
        pose_metrics(np.eye(4), np.eye(4))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        umeyama_sim3(np.zeros((4, 2)), np.zeros((4, 2)))


def test_depth_accuracy_hand_computed():
    depth = np.full((10, 10), 2.0)
    depth[:, 5:] = 4.0
    depth[0, 0] = np.nan
    uv = np.array([[2.5, 2.5], [7.5, 7.5], [7.5, 2.5], [0.5, 0.5], [50.0, 5.0]])
    ref = np.array([2.0, 4.1, 2.0 * 1.2, 2.0, 3.0])
    out = depth_accuracy(depth, uv, ref, scale=1.0)
    # inside: 4 points; within 5%: 2.0 (exact) and 4.0 vs 4.1 (2.4%); 20% off and NaN are misses.
    assert out["num_points"] == 4
    assert out["within"] == pytest.approx(0.5)
    assert np.isnan(sample_depth(depth, np.array([[0.5, 0.5]])))[0]
    assert depth_accuracy(depth, uv, ref, scale=2.0)["within"] == pytest.approx(0.0)
    assert depth_accuracy(depth, np.zeros((0, 2)), np.zeros(0))["num_points"] == 0


def _cameras(centres, rng):
    c2w = np.tile(np.eye(4), (len(centres), 1, 1))
    c2w[:, :3, :3] = Rotation.random(len(centres), random_state=rng).as_matrix()
    c2w[:, :3, 3] = centres
    return c2w


def test_camera_sim3_recovers_a_known_similarity():
    rng = np.random.default_rng(7)
    source = _cameras(rng.normal(size=(4, 3)), 7)
    truth = Sim3(2.5, Rotation.from_euler("xyz", [40, -15, 100], degrees=True).as_matrix(), np.array([1.0, -3.0, 0.5]))
    sim = camera_sim3(source, truth.apply_to_poses(source))
    assert sim.scale == pytest.approx(2.5, rel=1e-9)
    np.testing.assert_allclose(sim.rotation, truth.rotation, atol=1e-9)
    np.testing.assert_allclose(sim.translation, truth.translation, atol=1e-9)
    # (N, 3, 4) works alike; two cameras are enough.
    pair = camera_sim3(source[:2, :3], truth.apply_to_poses(source[:2])[:, :3])
    np.testing.assert_allclose(pair.rotation, truth.rotation, atol=1e-9)


def test_camera_sim3_is_well_posed_where_three_centres_nearly_lie_on_a_line():
    """Three neighbouring views of a sweep: centres 1% off a line, each estimated 1% of the rig off.
    Umeyama on the centres turns the rig about the line by the noise over the small cross-line spread;
    the orientations (exact here) fix the rotation."""
    rng = np.random.default_rng(11)
    centres = np.array([[0.0, 0.0, 0.0], [1.0, 0.01, 0.0], [2.0, 0.0, 0.0]])
    truth = _cameras(centres, 11)
    estimated = truth.copy()
    estimated[:, :3, 3] += rng.normal(scale=0.02, size=(3, 3))
    by_centres = umeyama_sim3(estimated[:, :3, 3], truth[:, :3, 3])
    by_cameras = camera_sim3(estimated, truth)
    assert rotation_angle_deg(by_cameras.rotation) < 1e-6
    assert rotation_angle_deg(by_centres.rotation) > 10.0
    assert by_cameras.scale == pytest.approx(1.0, abs=0.05)


@pytest.mark.parametrize(
    "case, words",
    [("one", "at least 2"), ("coincident", "coincident"), ("mirrored", "positive scale"), ("nan", "non-finite")],
)
def test_camera_sim3_degenerate_rigs_raise_a_clear_error(case, words):
    rng = np.random.default_rng(5)
    source = _cameras(rng.normal(size=(3, 3)), 5)
    target = source.copy()
    if case == "one":
        source, target = source[:1], target[:1]
    elif case == "coincident":
        source[:, :3, 3] = 1.0
    elif case == "mirrored":  # same orientations, centres reflected through their mean
        target[:, :3, 3] = 2 * target[:, :3, 3].mean(axis=0) - target[:, :3, 3]
    else:
        target[0, 0, 3] = np.nan
    with pytest.raises(DegenerateAlignmentError, match=words):
        camera_sim3(source, target)


def test_camera_sim3_rejects_wrong_shapes():
    with pytest.raises(ValueError, match="must both be"):
        camera_sim3(np.tile(np.eye(4), (3, 1, 1)), np.tile(np.eye(4), (2, 1, 1)))


def _camera(rotvec_deg, centre):
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_rotvec(np.radians(rotvec_deg)).as_matrix()
    pose[:3, 3] = centre
    return pose


def test_nearest_reference_view_hand_computed_and_similarity_invariant():
    reference = np.stack([_camera([0, 0, 0], [0, 0, 0]), _camera([0, 10, 0], [2, 0, 0])])
    query = np.stack([_camera([0, 30, 0], [1.5, 0, 0]), _camera([0, 0, 0], [0, 0, 0])])
    near = nearest_reference_view(query, reference)
    np.testing.assert_array_equal(near["index"], [1, 0])
    np.testing.assert_allclose(near["centre_distance"], [0.25, 0.0])  # 0.5 over a spread of 2
    np.testing.assert_allclose(near["rotation_deg"], [20.0, 0.0], atol=1e-9)
    # A similarity of the frame (rotation, scale 3, shift) changes none of it; (3, 4) input is accepted.
    turn, scale, shift = Rotation.from_rotvec([0.2, -0.3, 0.1]).as_matrix(), 3.0, np.array([1.0, 2.0, 3.0])

    def similar(poses):
        out = np.empty((len(poses), 3, 4))
        out[:, :, :3] = turn @ poses[:, :3, :3]
        out[:, :, 3] = scale * poses[:, :3, 3] @ turn.T + shift
        return out

    again = nearest_reference_view(similar(query), similar(reference))
    np.testing.assert_array_equal(again["index"], near["index"])
    np.testing.assert_allclose(again["centre_distance"], near["centre_distance"], atol=1e-12)
    np.testing.assert_allclose(again["rotation_deg"], near["rotation_deg"], atol=1e-5)  # arccos near 0


def test_nearest_reference_view_edge_inputs():
    one = np.stack([_camera([0, 0, 0], [0, 0, 0])])
    query = np.stack([_camera([0, 0, 0], [1, 0, 0]), _camera([0, 0, 0], [0, 0, 0])])
    np.testing.assert_array_equal(nearest_reference_view(query, one)["centre_distance"], [np.inf, 0.0])
    with pytest.raises(ValueError, match="camera-to-world"):
        nearest_reference_view(np.zeros((2, 3, 3)), one)
    with pytest.raises(ValueError, match="N >= 1"):
        nearest_reference_view(np.zeros((0, 4, 4)), one)
