"""The front end's reliability verdict and its scaling pieces: pure functions alone, then real scenes
(a clear case, focal-ambiguous cases built from shared data), two input sizes, many views."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sparsepose_method.eval.pose_metrics import focal_error, pose_metrics
from sparsepose_method.eval.splits import all_views, standard_split
from sparsepose_method.frontend.classical import features_and_matches, sparse_model
from sparsepose_method.frontend.features import ImageFeatures, retrieval_pairs
from sparsepose_method.frontend.sfm import SparseModel
from sparsepose_method.frontend.images import load_rgb, scale_intrinsics, working_size
from sparsepose_method.frontend.reliability import (
    assess_feature_model,
    camera_prior_focal,
    describe,
    join_focal_notes,
    profile_half_width,
    relative_rotation_change_deg,
)
from sparsepose_method.frontend.settings import FrontendSettings

from conftest import SHARED_DATA

# ------------------------------------------------------------------------------------ pure functions


def test_profile_half_width_inverts_a_quadratic_profile():
    # chi2 = a l^2 with a = 6.635 / ln(1.05)^2 puts the 99% bound exactly at +-5%.
    a = 6.635 / math.log(1.05) ** 2
    steps = np.log([1 / 1.1, 1.1])
    assert profile_half_width(steps, a * steps**2) == pytest.approx(0.05, rel=1e-3)
    assert profile_half_width(steps, np.zeros(2)) == math.inf
    assert profile_half_width(steps, -np.ones(2)) == math.inf


def test_stated_half_width_adds_the_unseen_error_in_quadrature():
    from sparsepose_method.frontend.reliability import stated_half_width

    assert stated_half_width(0.03, 0.0) == pytest.approx(0.03)
    expected = math.expm1(math.hypot(math.log1p(0.03), math.log1p(0.02)))
    assert stated_half_width(0.03, 0.02) == pytest.approx(expected)
    assert 0.03 < stated_half_width(0.03, 0.02) < 0.05
    assert math.isinf(stated_half_width(float("inf"), 0.02))


def test_focal_notes_join_in_order_and_skip_empty_ones():
    assert join_focal_notes("from EXIF", None, "", "camera prior moved it") == "from EXIF; camera prior moved it"
    assert join_focal_notes(None, "") == ""


def test_camera_prior_focal_weighs_data_against_prior():
    assert camera_prior_focal(1000.0, math.inf, 500.0, 0.47) == 1000.0
    assert camera_prior_focal(1000.0, 0.0, 500.0, 0.47) == pytest.approx(500.0)
    # Equal weights: the geometric mean.
    assert camera_prior_focal(1000.0, 1 / 0.47**2, 500.0, 0.47) == pytest.approx(math.sqrt(1000 * 500))
    # Sharp data hardly move.
    assert camera_prior_focal(1000.0, 5000.0, 500.0, 0.47) == pytest.approx(1000.0, rel=1e-3)


def test_relative_rotation_change_ignores_a_common_rotation_and_sees_a_relative_one():
    rng = np.random.default_rng(0)
    rots = [Rotation.random(random_state=rng).as_matrix() for _ in range(3)]
    common = Rotation.from_rotvec([0.3, -0.2, 0.1]).as_matrix()
    assert np.allclose(relative_rotation_change_deg(rots, [r @ common for r in rots]), 0.0, atol=1e-4)
    turned = [rots[0], Rotation.from_rotvec([0, np.radians(2.0), 0]).as_matrix() @ rots[1], rots[2]]
    change = relative_rotation_change_deg(rots, turned)
    assert change.shape == (3,)
    assert change.max() == pytest.approx(2.0, abs=1e-4)
    assert relative_rotation_change_deg(rots[:1], rots[:1]).shape == (0,)


def test_retrieval_pairs_keep_neighbours_and_connect_the_graph():
    rng = np.random.default_rng(1)

    def feats(base, noise):
        d = base + noise * rng.normal(size=base.shape)
        return ImageFeatures(keypoints=np.zeros((len(d), 2)), descriptors=(d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32))

    # Two groups of views sharing descriptors within a group, one weak link between the groups.
    group_a, group_b = rng.normal(size=(300, 32)), rng.normal(size=(300, 32))
    views = [feats(group_a, 0.05) for _ in range(5)] + [feats(group_b, 0.05) for _ in range(5)]
    views[4] = feats(np.concatenate([group_a[:200], group_b[:100]]), 0.05)
    pairs = retrieval_pairs(views, neighbours=2, sample=300)
    assert all(i < j for i, j in pairs) and len(set(pairs)) == len(pairs)
    assert len(pairs) < 45
    # Connected: a walk from view 0 reaches every view.
    reach, frontier = {0}, [0]
    while frontier:
        v = frontier.pop()
        for i, j in pairs:
            for a, b in ((i, j), (j, i)):
                if a == v and b not in reach:
                    reach.add(b)
                    frontier.append(b)
    assert reach == set(range(10))
    assert len(retrieval_pairs(views[:4], neighbours=5)) == 6  # few views: every pair


def test_working_size_and_intrinsics_scaling():
    assert working_size(4032, 3024, 1000) == (1000, 750)
    assert working_size(504, 378, 1000) == (504, 378)
    k = np.array([[[400.0, 0, 252], [0, 400.0, 189], [0, 0, 1]]])
    big = scale_intrinsics(k, np.array([[504, 378]]), np.array([[4032, 3024]]))
    assert np.allclose(big[0], [[3200, 0, 2016], [0, 3200, 1512], [0, 0, 1]])
    assert np.allclose(scale_intrinsics(big, np.array([[4032, 3024]]), np.array([[504, 378]])), k)


def test_focal_error_compares_in_units_of_the_longer_side():
    k = lambda f, w, h: np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])  # noqa: E731
    err = focal_error(np.stack([k(440, 504, 378), k(800, 1008, 756)]), np.stack([k(400, 504, 378), k(400, 504, 378)]),
                      np.array([[504, 378], [1008, 756]]), np.array([[504, 378], [504, 378]]))
    assert np.allclose(err, [0.1, 0.0])


def test_describe_names_reasons_and_remedies():
    text = describe({"reliable": False, "reasons": ["the matches do not pin the focal length"], "remedies": ["pass --focal"]})
    assert "NOT reliable" in text and "pin the focal" in text and "--focal" in text
    assert "reliable" in describe({"reliable": True, "evidence": {"reprojection_error_px": 0.4}})
    # A reliable self-calibrated focal states the accuracy the verdict vouches for, the profile beside it.
    vouched = describe({"reliable": True, "evidence": {"focal_interval_half_width": 0.026, "focal_vouched_half_width": 0.05}})
    assert "focal +- 5% (profile +-2.6%)" in vouched


# ------------------------------------------------------------------------------------- real scenes


def _crop(images, fraction):
    out = []
    for im in images:
        h, w = im.shape[:2]
        ch, cw = int(h * fraction), int(w * fraction)
        out.append(np.ascontiguousarray(im[(h - ch) // 2:(h - ch) // 2 + ch, (w - cw) // 2:(w - cw) // 2 + cw]))
    return out


def _verdict(scene, crop=1.0):
    gt = standard_split(scene, SHARED_DATA)
    images = _crop([load_rgb(p) for p in gt.image_paths], crop)
    settings = FrontendSettings()
    features, matches = features_and_matches(images, settings, {}, None)
    sizes = np.array([(i.shape[1], i.shape[0]) for i in images])
    model = sparse_model(features, matches, sizes, settings.sfm)
    assert model.num_registered == 3
    return gt, assess_feature_model(model, sizes, focal_known=False)


def test_clear_case_is_reliable():
    """horns' standard views with the photos' EXIF focal (28 mm) held on request (--fix-focal), after its
    fit check: consistent pairs, focal within 5%."""
    from sparsepose_method.frontend.api import estimate_prior
    from sparsepose_method.frontend.dense import DenseSettings

    gt = standard_split("horns", SHARED_DATA)
    prior = estimate_prior(gt.image_paths, FrontendSettings(backend="classical", exif_focal="fix",
                                                            dense=DenseSettings(max_side=48, num_depths=8)))
    assert prior.quality["reliable"], prior.quality["reasons"]
    assert "EXIF" in prior.quality["focal_source"]
    assert abs(prior.intrinsics[0, 0, 0] / gt.intrinsics[0, 0, 0] - 1) < 0.05


def test_a_rival_focal_that_fits_as_well_is_reported_and_the_camera_prior_picks():
    """horns, self-calibrated from 3 views: the focal starts end in basins that explain observations
    within a few percent of each other (0.85 / 0.91 / 0.97 x the longer side). The pick is not reported
    reliable; the 28 mm camera prior chooses between the basins, and here it chooses the right one."""
    from sparsepose_method.frontend.reliability import ReliabilitySettings, verdict_reasons
    from sparsepose_method.refinement_rules import TRAINING_BLIND_RULES

    gt, verdict = _verdict("horns")
    assert not verdict["reliable"] and not verdict["focal_reliable"]
    assert any("fit the matches about equally" in r for r in verdict["reasons"]), verdict["reasons"]
    assert any("give the focal length" in r for r in verdict["remedies"])
    assert verdict["evidence"]["rival_focals_relative"]
    # Training leaves the cameras alone only where every doubt is one it cannot resolve.
    rules = [r["rule"] for r in verdict_reasons(verdict["evidence"], ReliabilitySettings())]
    assert "rival_focal" in rules and "rival_focal" in TRAINING_BLIND_RULES
    assert verdict["only_training_blind_doubts"] is all(rule in TRAINING_BLIND_RULES for rule in rules), rules
    assert abs(verdict["model"].intrinsics[0, 0, 0] / gt.intrinsics[0, 0, 0] - 1) < 0.05


def test_fern_barely_turning_is_doubted_and_its_second_basin_is_a_rival_only_if_it_fits_as_well():
    """fern's views turn by a median 7.7-8.5 deg: the focal is doubted whatever the matches say, a doubt
    training is as blind to, so training leaves the cameras alone. Its two focal basins (0.82 / 0.95-0.98
    x the longer side) explain 96.9-99% as many observations as each other, on either side of the rival
    rule's 97%: which side differs between machines (an AVX-512 AMD EPYC gives 1258 / 1219, 96.9%). So
    the rival doubt is checked against the rule on this machine's evidence, not assumed."""
    from sparsepose_method.frontend.reliability import ReliabilitySettings, chosen_start, rival_focals, verdict_reasons
    from sparsepose_method.refinement_rules import TRAINING_BLIND_RULES

    gt, verdict = _verdict("fern")
    assert not verdict["reliable"] and not verdict["focal_reliable"]
    assert any("give the focal length" in r for r in verdict["remedies"])
    evidence, settings = verdict["evidence"], ReliabilitySettings()
    rules = [r["rule"] for r in verdict_reasons(evidence, settings)]
    assert "translation_only" in rules and verdict["only_training_blind_doubts"], rules
    assert verdict["only_training_blind_doubts"] is all(rule in TRAINING_BLIND_RULES for rule in rules), rules
    starts = evidence["focal_starts"]
    chosen = chosen_start(starts, evidence["chosen_start_focal_relative"])
    has_rival = bool(rival_focals(starts, chosen, settings.rival_focal_ratio, settings.rival_explained_fraction))
    assert ("rival_focal" in rules) is has_rival
    assert any("fit the matches about equally" in r for r in verdict["reasons"]) is has_rival, verdict["reasons"]
    assert max(n for _, n, _ in starts) * 0.95 < sorted(n for _, n, _ in starts)[-2]  # two basins, within 5%
    assert abs(verdict["model"].intrinsics[0, 0, 0] / gt.intrinsics[0, 0, 0] - 1) < 0.05


def test_rival_focal_models_rule():
    from sparsepose_method.frontend.reliability import rival_focal_models

    def model(focal, registered=3):
        return SparseModel(np.zeros((3, 3, 3)), np.tile(np.eye(4), (3, 1, 1)), np.arange(3) < registered, np.zeros((0, 3)),
                           np.zeros(0, int), np.zeros(0, int), np.zeros((0, 2)), focal_relative=focal)

    best, near, far, weak, partial = model(0.95), model(0.90), model(0.82), model(1.6), model(0.7, registered=2)
    best.focal_starts = [(1259, best), (1250, near), (1243, far), (1000, weak), (1300, partial)]
    # near is within 10% of the focal, weak explains < 97%, partial registers fewer views: only far is a rival.
    assert [m for _, m in rival_focal_models(best, 1.1, 0.97)] == [far]
    assert rival_focal_models(model(0.9), 1.1, 0.97) == []  # no starts recorded (a given focal)


@pytest.mark.parametrize("scene, crop, reason", [
    ("fern", 0.5, "do not pin the focal"),  # a narrower field of view, no EXIF: focal 22% off
    ("dtu_scan24", 1.0, "trades off against the poses"),  # narrow field of view: focal 17% off
])
def test_focal_ambiguous_cases_are_unreliable(scene, crop, reason):
    gt, verdict = _verdict(scene, crop)
    focal = verdict["model"].intrinsics[0, 0, 0] / gt.intrinsics[0, 0, 0]  # a crop keeps the focal in pixels
    assert not verdict["reliable"]
    assert not verdict["focal_reliable"]
    assert any(reason in r for r in verdict["reasons"]), verdict["reasons"]
    assert verdict["remedies"]
    # These are cases where the focal is indeed wrong: the verdict is not over-cautious here.
    assert abs(focal - 1) > 0.05


def test_same_views_at_two_sizes_give_the_same_poses(tmp_path):
    """fern's 3 views as stored (504 px) and enlarged to 2016 px (worked at 1000 px): relative
    rotations within 1 degree, the focal scaled with the photos, the prior's intrinsics at each
    photo size, the verdict recorded in the manifest."""
    from PIL import Image

    from sparsepose_method.frontend.api import estimate_prior
    from sparsepose_method.frontend.dense import DenseSettings
    from sparsepose_method.frontend.reliability import relative_rotation_change_deg
    from sparsepose_method.frontend.scene_prior import save_prior

    gt = standard_split("fern", SHARED_DATA)
    big = []
    for p in gt.image_paths:
        with Image.open(p) as img:
            out = tmp_path / (p.stem + ".jpg")
            img.convert("RGB").resize((2016, 1512), Image.BICUBIC).save(out, quality=95)
        big.append(out)
    settings = FrontendSettings(backend="classical", exif_focal="ignore", dense=DenseSettings(max_side=48, num_depths=8))
    small_prior = estimate_prior(gt.image_paths, settings, progress=None)
    messages = []
    big_prior = estimate_prior(big, settings, progress=messages.append)
    assert any("poses at 1000x750" in m for m in messages)
    assert big_prior.image_sizes().tolist() == [[2016, 1512]] * 3
    rot = lambda prior: [np.linalg.inv(m)[:3, :3] for m in prior.cam_to_world]  # noqa: E731
    assert relative_rotation_change_deg(rot(small_prior), rot(big_prior)).max() < 1.0
    ratio = big_prior.intrinsics[:, 0, 0] / small_prior.intrinsics[:, 0, 0]
    assert np.allclose(ratio, 4.0, rtol=0.03)
    assert np.allclose(big_prior.intrinsics[:, :2, 2], [1008, 756])
    assert big_prior.quality["pose_image_size"] == [1000, 750]
    save_prior(big_prior, tmp_path / "prior")
    quality = json.loads((tmp_path / "prior" / "manifest.json").read_text())["quality"]
    # The verdict is recorded as it was given (a bool, with its reasons).
    assert quality["reliable"] is big_prior.quality["reliable"] and quality["reasons"] == big_prior.quality["reasons"]


def test_many_views_register_with_chosen_pairs():
    """12 horns views: pairs chosen by retrieval (not all 66), pycolmap's mapper places all of them."""
    from sparsepose_method.data.scene_readers import read_posed_views
    from sparsepose_method.eval.splits import llff_train_views

    views = read_posed_views(SHARED_DATA / "horns_llff")
    gt = views.subset(llff_train_views(len(views), 12))
    images = [load_rgb(p) for p in gt.image_paths]
    settings = FrontendSettings()
    features, matches = features_and_matches(images, settings, {}, None)
    assert len(matches) < 66
    model = sparse_model(features, matches, gt.image_sizes, settings.sfm)
    assert model.num_registered == 12
    metrics = pose_metrics(model.cam_to_world, gt.cam_to_world)
    assert metrics["rra@5"] == 1.0 and metrics["rta@5"] >= 0.9
    assert abs(model.intrinsics[0, 0, 0] / gt.intrinsics[0, 0, 0] - 1) < 0.05


@pytest.mark.parametrize("factor", [0.8, 1.25])
def test_a_focal_held_wrong_is_not_reliable(factor):
    """horns' standard views with a focal 20% short or 25% long given and held (--focal F --fix-focal):
    the poses fit it (every pair's own rotation agrees), but it explains 79% / 94% of the observations
    a self-calibrated focal explains, so the verdict says the held focal is contradicted."""
    import dataclasses

    from sparsepose_method.frontend.api import estimate_poses

    gt = standard_split("horns", SHARED_DATA)
    settings = FrontendSettings(backend="classical")
    settings.sfm = dataclasses.replace(settings.sfm, focal=float(gt.intrinsics[0, 0, 0]) * factor, fix_focal=True)
    poses = estimate_poses(gt.image_paths, settings, progress=None)
    assert poses.intrinsics[0, 0, 0] == pytest.approx(gt.intrinsics[0, 0, 0] * factor)  # held as asked
    assert not poses.quality["reliable"] and not poses.quality["focal_reliable"]
    assert any("explains" in r and "held fixed" in r for r in poses.quality["reasons"]), poses.quality["reasons"]
    assert poses.quality["evidence"]["held_focal_fit_ratio"] < 0.97


def test_the_right_focal_held_stays_reliable():
    import dataclasses

    from sparsepose_method.frontend.api import estimate_poses

    gt = standard_split("horns", SHARED_DATA)
    settings = FrontendSettings(backend="classical")
    settings.sfm = dataclasses.replace(settings.sfm, focal=float(gt.intrinsics[0, 0, 0]), fix_focal=True)
    poses = estimate_poses(gt.image_paths, settings, progress=None)
    assert poses.quality["reliable"], poses.quality["reasons"]
    assert poses.quality["evidence"]["held_focal_fit_ratio"] >= 0.97


def test_views_chained_pair_by_pair_are_not_reliable(tmp_path):
    """Frames 0000, 0011 and 0023 of the beer can (the README's split, 48-84 degrees apart around a
    rotationally symmetric can) cropped to a square, with a camera's EXIF (33 mm equivalent, the
    uncropped 720 x 1280 frame): each pair is placed on its own matches and only 2 points are seen by
    all three views, so no view checks the other two. It used to be called reliable. (The reference
    cannot say whether these poses are right: its cameras break between 0013 and 0014, between these
    frames, ``splits.REFERENCE_SEGMENTS``.)"""
    from PIL import Image

    from sparsepose_method.eval.splits import scene_folder
    from sparsepose_method.frontend.api import estimate_poses

    paths = []
    for name in ("0000.jpg", "0011.jpg", "0023.jpg"):
        with Image.open(scene_folder("beer_can", SHARED_DATA) / "images" / name) as img:
            w, h = img.size
            exif = Image.Exif()
            exif.get_ifd(0x8769).update({0xA405: 33, 0xA002: w, 0xA003: h})
            side = min(w, h)
            img.crop(((w - side) // 2, (h - side) // 2, (w - side) // 2 + side, (h - side) // 2 + side)).save(
                tmp_path / name, quality=95, exif=exif.tobytes())
        paths.append(tmp_path / name)
    poses = estimate_poses(paths, FrontendSettings(backend="classical", allow_partial=True), progress=None)
    assert len(poses.placed) == 3
    assert not poses.quality["reliable"]
    assert poses.quality["evidence"]["points_in_3_views"] < 30
    assert any("seen by three or more views" in r for r in poses.quality["reasons"]), poses.quality["reasons"]


def test_the_beer_can_reference_is_read_only_where_it_is_consistent():
    """The beer can's COLMAP cameras turn by about 170 degrees between neighbouring video frames at
    three places (0013/0014 first); all_views keeps the consistent part, so no benchmark compares poses
    across a break: no step between neighbouring frames there exceeds 15 degrees (median 9)."""
    from sparsepose_method.geometry import rotation_angle_deg

    views = all_views("beer_can", SHARED_DATA)
    assert views.names[0] == "0014.jpg" and views.names[-1] == "0034.jpg"
    c2w = views.cam_to_world
    steps = [float(rotation_angle_deg(c2w[i][:3, :3].T @ c2w[i + 1][:3, :3])) for i in range(len(views) - 1)]
    assert max(steps) < 15.0, steps
    assert set(standard_split("beer_can", SHARED_DATA).names) <= set(views.names)


def test_views_of_two_scenes_are_not_reliable():
    """Two of fern's views and one of horns': whatever the matcher joins, the result is not reliable."""
    from sparsepose_method.frontend.api import estimate_poses

    fern, horns = standard_split("fern", SHARED_DATA), standard_split("horns", SHARED_DATA)
    paths = list(fern.image_paths[:2]) + [horns.image_paths[0]]
    try:
        poses = estimate_poses(paths, FrontendSettings(backend="classical", allow_partial=True), progress=None)
    except Exception as exc:  # a refusal with a message is an acceptable answer too
        assert "could not register" in str(exc)
        return
    assert not poses.quality["reliable"], poses.quality


def test_held_focal_check_compares_observations_explained():
    import dataclasses

    from sparsepose_method.frontend.reliability import held_focal_check
    from test_frontend_radial import _views_through_lens

    free = _views_through_lens(0.0)
    same = held_focal_check(free, free)
    assert same["fit_ratio"] == pytest.approx(1.0) and not same["contradicted"]
    wrong = dataclasses.replace(free, intrinsics=free.intrinsics * np.array([0.8, 0.8, 1.0])[:, None], focal_relative=free.focal_relative * 0.8)
    check = held_focal_check(wrong, free)
    assert check["contradicted"] and check["fit_ratio"] < 0.5
    assert check["held_relative"] == pytest.approx(free.focal_relative * 0.8)
    two = dataclasses.replace(wrong, registered=np.array([True, True, False]))
    assert held_focal_check(two, free) == {**check, "contradicted": False, "fit_ratio": None}


# ------------------------------------------------------- the verdict as rules on recorded evidence (issue 37)


def _clear_evidence(**changes):
    """Evidence of a clear self-calibrated case (every rule passes), with ``changes``."""
    evidence = {
        "reprojection_error_px": 0.4, "median_triangulation_angle_deg": 5.0, "observations_per_view": [300, 300, 300],
        "registered_views": [0, 1, 2], "missing_views": [], "points_in_3_views": 120, "median_view_rotation_deg": 25.0,
        "focal_mode": "self-calibrated", "focal_starts": [[0.8, 500, 3], [1.2, 300, 3]], "chosen_start_focal_relative": 0.8,
        "focal_profile_half_width": 0.02, "focal_matches_relative": 0.8, "focal_step": 1.1,
        "rotation_change_per_focal_step_deg": {"median": [0.5, 0.5], "max": [0.6, 0.6]},
        "pair_rotation_disagreement_deg": {"0-1": 0.2, "0-2": 0.3, "1-2": 0.1},
    }
    evidence.update(changes)
    return evidence


def test_median_view_rotation_sees_turns_not_translation():
    from sparsepose_method.frontend.reliability import median_view_rotation_deg

    turn = lambda deg: Rotation.from_euler("y", deg, degrees=True).as_matrix()  # noqa: E731
    assert median_view_rotation_deg([turn(0), turn(10), turn(30)]) == pytest.approx(20.0)
    assert median_view_rotation_deg([np.eye(3)] * 3) == pytest.approx(0.0, abs=1e-6)  # pure translation
    assert median_view_rotation_deg([turn(5)]) == 0.0


def test_verdict_rules_on_recorded_evidence():
    from sparsepose_method.frontend.reliability import ReliabilitySettings, verdict_reasons

    settings = ReliabilitySettings()
    assert verdict_reasons(_clear_evidence(), settings) == []
    # Near-pure translation: a sharp profile is no evidence for the focal.
    found = verdict_reasons(_clear_evidence(median_view_rotation_deg=4.0), settings)
    assert [r["rule"] for r in found] == ["translation_only"] and found[0]["focal"]
    assert verdict_reasons(_clear_evidence(median_view_rotation_deg=4.0), ReliabilitySettings(min_view_rotation_for_focal_deg=3.0)) == []
    # A rival start: the same rule as on models (rival_focal_models).
    rival = verdict_reasons(_clear_evidence(focal_starts=[[0.8, 500, 3], [0.95, 495, 3]]), settings)
    assert [r["rule"] for r in rival] == ["rival_focal"] and "0.95 explains 495" in rival[0]["reason"]
    assert verdict_reasons(_clear_evidence(focal_starts=[[0.8, 500, 3], [0.95, 495, 2]]), settings) == []  # fewer views
    # A held focal: the fit-ratio rule instead of the profile's.
    held = _clear_evidence(focal_mode="held", held_focal_relative=0.63, free_focal_relative=0.74, held_focal_fit_ratio=0.9)
    assert [r["rule"] for r in verdict_reasons(held, settings)] == ["held_focal"]
    # The pose rules read the same evidence.
    assert [r["rule"] for r in verdict_reasons(_clear_evidence(points_in_3_views=5, missing_views=[3]), settings)] == ["loop", "missing"]


def test_exif_that_disagrees_with_the_matches_is_named():
    """kangaroo's numbers: EXIF 25 mm read on the 20:9 frame is 0.634 x the longer side, the matches'
    focal 0.745 (the reference 0.766): 18% apart, so not reliable, and the reason names the EXIF."""
    from sparsepose_method.frontend.reliability import ReliabilitySettings, exif_disagreement, verdict_reasons

    assert exif_disagreement(0.745, [0.634]) == pytest.approx(0.745 / 0.634 - 1)
    assert exif_disagreement(0.7, [1.0, 0.72]) == pytest.approx(0.72 / 0.7 - 1)  # the nearest reading
    assert exif_disagreement(0.7, []) == 0.0
    settings = ReliabilitySettings()
    apart = _clear_evidence(focal_matches_relative=0.745, exif_focals_relative=[0.634], exif_source="FocalLengthIn35mmFilm 25 mm")
    found = verdict_reasons(apart, settings)
    assert [r["rule"] for r in found] == ["exif_disagrees"] and found[0]["focal"]
    assert "EXIF focal (0.634" in found[0]["reason"] and "FocalLengthIn35mmFilm 25 mm" in found[0]["reason"]
    assert "--fix-focal" in found[0]["remedy"]
    assert verdict_reasons(_clear_evidence(focal_matches_relative=0.745, exif_focals_relative=[0.73]), settings) == []
    # A focal held on request is not second-guessed by its own EXIF: the fit-ratio rule decides.
    held = _clear_evidence(focal_mode="held", held_focal_relative=0.634, free_focal_relative=0.745, held_focal_fit_ratio=0.99,
                           exif_focals_relative=[0.634])
    assert verdict_reasons(held, settings) == []


def test_focal_prior_is_the_exif_where_there_is_one():
    from sparsepose_method.frontend.reliability import ReliabilitySettings, focal_prior

    settings = ReliabilitySettings()
    sizes = np.array([[450, 1000]] * 3)
    px, sigma, name = focal_prior(sizes, [0.634], settings)
    assert px == pytest.approx(634.0) and sigma == settings.exif_prior_sigma and "EXIF" in name
    px, sigma, name = focal_prior(sizes, [], settings)
    assert px == pytest.approx(28.0 / math.hypot(36, 24) * math.hypot(450, 1000)) and sigma == settings.camera_prior_sigma
