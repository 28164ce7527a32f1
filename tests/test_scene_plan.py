"""The scene plan: its decisions on the shared scenes, overrides, and reuse by eval_setup."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from conftest import camera_ring, tiny_trainer_config
from sparsepose_method.data.scene_plan import classify_scene, uniform_background


def test_classify_scene_geometries():
    assert classify_scene(camera_ring(3, 4.0, 10.0))[0] == "forward-facing"
    blob = np.random.default_rng(0).normal(scale=0.5, size=(500, 3))
    assert classify_scene(camera_ring(3, 4.0, 120.0), blob)[0] == "object-centric"
    assert classify_scene(camera_ring(3, 4.0, 120.0))[0] == "object-centric"
    far_background = np.random.default_rng(1).normal(scale=20.0, size=(500, 3))
    assert classify_scene(camera_ring(3, 4.0, 120.0), far_background)[0] == "unbounded"
    outward = camera_ring(3, 4.0, 120.0)
    outward[:, :3, 2] *= -1
    outward[:, :3, 0] *= -1  # keep a right-handed frame
    assert classify_scene(outward)[0] == "unbounded"
    assert classify_scene(camera_ring(1, 4.0, 0.0))[0] == "forward-facing"


def test_uniform_background_detection():
    white = torch.ones(100, 3) - 0.01
    assert uniform_background(white)[0] == "white"
    assert uniform_background(torch.zeros(100, 3))[0] == "black"
    assert uniform_background(torch.rand(100, 3))[0] is None
    mostly = torch.cat([torch.ones(95, 3), torch.rand(5, 3) * 0.5])
    assert uniform_background(mostly)[0] == "white"


def plan_for(data: Path, tmp_path: Path, train_views, depth_prior="none", **model_overrides):
    config = tiny_trainer_config(data, tmp_path, train_views=train_views, depth_prior=depth_prior)
    for key, value in model_overrides.items():
        setattr(config.pipeline.model, key, value)
    pipeline = config.pipeline.setup(device="cpu", test_mode="val")
    return pipeline.scene_plan, pipeline


def test_fern_is_forward_facing(fern_dir: Path, tmp_path: Path):
    plan, pipeline = plan_for(fern_dir, tmp_path, ("3",))
    assert plan.facts.scene_kind == "forward-facing"
    assert plan.value("scene_contraction") is False and plan.value("initial_sampler") == "disparity"
    assert plan.value("background_color") == "last_sample"
    assert plan.value("pose_source") == "dataset" and plan.value("camera_refinement") is False
    # No depth prior was given: the depth losses are off.
    assert plan.value("low_frequency_regularization") is False and plan.value("confidence_depth_loss") is False
    assert pipeline.model.field.spatial_distortion is None
    # Without contraction the box must hold every training frustum up to its far bound.
    box, frusta = np.array(plan.scene_box), np.array(plan.facts.frustum_bounds)
    assert (box[0] <= frusta[0]).all() and (box[1] >= frusta[1]).all()


def test_lego_is_bounded_with_a_white_background(lego_dir: Path, tmp_path: Path):
    plan, pipeline = plan_for(lego_dir, tmp_path, ("26", "86", "2"))
    assert plan.facts.scene_kind == "object-centric"
    assert plan.value("scene_contraction") is False and plan.value("background_color") == "white"
    assert pipeline.model.renderer_rgb.background_color == "white"


@pytest.mark.parametrize("scene, views", [("dtu_dir", ("25", "22", "28")), ("temple_dir", ("1", "5", "9"))])
def test_dtu_and_temple_are_object_centric(scene, views, request, tmp_path: Path):
    plan, _ = plan_for(request.getfixturevalue(scene), tmp_path, views)
    assert plan.facts.scene_kind == "object-centric"
    assert plan.value("scene_contraction") is False and plan.value("initial_sampler") == "uniform"
    assert plan.value("appearance_embedding") is False  # 3 views


def test_an_override_wins_and_is_recorded(fern_dir: Path, tmp_path: Path):
    plan, pipeline = plan_for(fern_dir, tmp_path, ("3",), scene_contraction=True, background_color="white")
    contraction = next(d for d in plan.decisions if d.name == "scene_contraction")
    assert contraction.value is True and contraction.overridden and "automatic choice would be False" in contraction.reason
    assert plan.value("background_color") == "white"
    assert pipeline.model.field.spatial_distortion is not None
    assert plan.scene_box is None
    assert "override" in plan.table()


@pytest.mark.slow
def test_trained_run_saves_and_reuses_its_plan(trained_run):
    from nerfstudio.utils.eval_utils import eval_setup

    run_dir = trained_run["config"].get_base_dir()
    plan = json.loads((run_dir / "plan.json").read_text())
    assert {d["name"] for d in plan["decisions"]} >= {"scene_contraction", "background_color", "camera_refinement"}
    saved = yaml.load((run_dir / "config.yml").read_text(), Loader=yaml.Loader)
    assert saved.pipeline.scene_plan == plan
    assert saved.pipeline.model.scene_contraction is False  # resolved, not "auto", in the saved config
    _, pipeline, _, _ = eval_setup(run_dir / "config.yml", test_mode="test")
    assert pipeline.scene_plan.to_dict() == plan
    trained = trained_run["trainer"].pipeline.model
    assert (pipeline.model.field.spatial_distortion is None) == (trained.field.spatial_distortion is None)
    torch.testing.assert_close(pipeline.model.field.aabb, trained.field.aabb)


def test_pose_refinement_follows_the_front_end_residual():
    from sparsepose_method.data.scene_plan import SceneFacts, make_plan
    from sparsepose_method.model.model import SparsePoseModelConfig

    def facts(source, residual):
        return SceneFacts(
            num_views=3, scene_format="prior", pose_source=source, has_depth_prior=True,
            scene_kind="forward-facing", scene_kind_evidence="", max_axis_angle_deg=5.0,
            low_frequency_fraction=0.2, exposure_spread=0.01, pose_residual_px=residual,
        )

    config = SparsePoseModelConfig()
    assert make_plan(facts("dataset", None), config).value("camera_refinement") is False
    assert make_plan(facts("prior:classical", 0.5), config).value("camera_refinement") is False
    assert make_plan(facts("prior:classical", 2.5), config).value("camera_refinement") is True
    assert make_plan(facts("prior:classical", None), config).value("camera_refinement") is True  # e.g. silhouettes


def test_pose_refinement_turns_on_for_an_unreliable_front_end_result():
    from dataclasses import replace

    from sparsepose_method.data.scene_plan import SceneFacts, make_plan
    from sparsepose_method.model.model import SparsePoseModelConfig

    base = SceneFacts(
        num_views=3, scene_format="prior", pose_source="prior:classical", has_depth_prior=True,
        scene_kind="forward-facing", scene_kind_evidence="", max_axis_angle_deg=5.0,
        low_frequency_fraction=0.2, exposure_spread=0.01, pose_residual_px=0.4,
    )
    config = SparsePoseModelConfig()
    assert make_plan(replace(base, pose_reliable=True), config).value("camera_refinement") is False
    plan = make_plan(replace(base, pose_reliable=False, pose_unreliable_reasons=["the matches do not pin the focal length"]), config)
    assert plan.value("camera_refinement") is True
    decision = next(d for d in plan.decisions if d.name == "camera_refinement")
    assert "unreliable" in decision.reason and "pin the focal" in decision.reason
    # A verdict whose only doubts are the focal's that training is blind to (two focal basins the camera
    # prior chose between, views that barely turn): training refines neither poses nor focal; any other
    # doubt still turns them on.
    rival = ["focal lengths far apart fit the matches about equally (0.95 x the longer side explains 1259 observations, 0.82 explains 1243)"]
    only_rival = make_plan(replace(base, pose_reliable=False, focal_reliable=False, pose_unreliable_reasons=rival,
                                   only_training_blind=True), config)
    assert only_rival.value("camera_refinement") is False and only_rival.value("focal_refinement") is False
    assert all("cannot resolve" in d.reason for d in only_rival.decisions
               if d.name in ("camera_refinement", "focal_refinement"))
    with_more = make_plan(replace(base, pose_reliable=False, focal_reliable=False,
                                  pose_unreliable_reasons=rival + ["the matches do not pin the focal length"]), config)
    assert with_more.value("camera_refinement") is True and with_more.value("focal_refinement") is True


def test_depth_patches_follow_the_share_of_pixels_they_may_cover():
    """Textureless pixels count only where the prior is confident enough for a patch (when measured)."""
    from sparsepose_method.data.scene_plan import SceneFacts, make_plan
    from sparsepose_method.model.model import SparsePoseModelConfig

    def plan(low_frequency, patch_region):
        facts = SceneFacts(
            num_views=3, scene_format="llff", pose_source="dataset", has_depth_prior=True,
            scene_kind="forward-facing", scene_kind_evidence="", max_axis_angle_deg=5.0,
            low_frequency_fraction=low_frequency, patch_region_fraction=patch_region,
        )
        return make_plan(facts, SparsePoseModelConfig())

    assert plan(0.3, None).value("low_frequency_regularization") is True
    assert plan(0.3, 0.3).value("low_frequency_regularization") is True
    off = plan(0.6, 0.001)
    assert off.value("low_frequency_regularization") is False
    reason = next(d.reason for d in off.decisions if d.name == "low_frequency_regularization")
    assert "60.0% of training pixels are textureless" in reason and "0.1% with a prior confident" in reason
    assert plan(0.01, None).value("low_frequency_regularization") is False


def test_depth_patches_are_left_out_when_they_would_lie_on_plain_background():
    """Mostly white or black textureless pixels (lego's white, temple's black surround) get no L_U."""
    from sparsepose_method.data.scene_plan import background_colour_fractions, make_plan, scene_facts
    from sparsepose_method.model.model import SparsePoseModelConfig

    cameras = np.stack([np.eye(4)] * 3)
    cameras[:, 0, 3] = [0.0, 0.1, 0.2]

    def decision(colours):
        facts = scene_facts(
            cam_to_world=cameras, points=None, scene_format="blender", prior_backend=None, has_depth_prior=True,
            image_borders=[torch.full((40, 3), 0.5)], median_lumas=[0.5] * 3, low_frequency_fraction=0.6,
            patch_region_fraction=0.6, patch_region_colours=colours,
        )
        return next(d for d in make_plan(facts, SparsePoseModelConfig()).decisions if d.name == "low_frequency_regularization")

    on_black = decision({"white": 0.0, "black": 0.86})
    assert on_black.value is False and "86% of them are plain black" in on_black.reason
    assert decision({"white": 0.97, "black": 0.0}).value is False
    assert decision({"white": 0.31, "black": 0.12}).value is True  # mostly the scene's own flat parts
    assert decision(None).value is True  # not measured
    pixels = torch.tensor([[1.0, 1.0, 0.99], [0.0, 0.01, 0.0], [0.5, 0.5, 0.5], [1.0, 0.5, 1.0]])
    assert background_colour_fractions(pixels) == {"white": 0.25, "black": 0.25}
    assert background_colour_fractions(torch.zeros(0, 3)) == {"white": 0.0, "black": 0.0}


def test_prior_quality_reaches_the_plan(tmp_path):
    import numpy as np

    from sparsepose_method.frontend.scene_prior import ScenePrior, load_prior, save_prior

    prior = ScenePrior(
        names=["a.png"], images_dir=tmp_path, intrinsics=np.eye(3)[None], cam_to_world=np.eye(4)[None],
        depths=[np.ones((2, 2), np.float32)], confidences=[np.ones((2, 2), np.float32)],
        points=np.zeros((3, 3), np.float32),
        quality={"pose_method": "features", "reprojection_error_px": 0.42, "reliable": np.bool_(False),
                 "reasons": ["focal"], "evidence": {"observations_per_view": [np.int64(40)]}},
    )
    loaded = load_prior(save_prior(prior, tmp_path / "p"), verify_images=False)
    assert loaded.quality == {"pose_method": "features", "reprojection_error_px": 0.42, "reliable": False,
                              "reasons": ["focal"], "evidence": {"observations_per_view": [40]}}
    assert loaded.quality["reliable"] is False  # a bool, not 0.0


def test_the_front_end_says_what_the_plan_does_with_its_cameras():
    """One account: for every kind of verdict, the line the front end prints about training (its
    ``describe``) names the camera and focal refinement the scene plan then chooses. The bundled
    example's verdict doubts only the focal basin, where the plan turns both off."""
    from dataclasses import replace

    from sparsepose_method.data.scene_plan import SceneFacts, make_plan
    from sparsepose_method.frontend.reliability import describe
    from sparsepose_method.model.model import SparsePoseModelConfig

    rival = "focal lengths far apart fit the matches about equally (0.95 x the longer side explains 1259 observations)"
    verdicts = [
        {"reliable": False, "reasons": [rival], "only_training_blind_doubts": True, "focal_reliable": False, "reprojection_error_px": 0.4},
        {"reliable": False, "reasons": [rival, "views [2] hold fewer than 30 observations"], "only_training_blind_doubts": False,
         "focal_reliable": False, "reprojection_error_px": 0.4},
        {"reliable": False, "reasons": ["views 0 and 1 disagree with the joint model by 7.0 deg"], "focal_reliable": True,
         "reprojection_error_px": 0.4},
    ]
    base = SceneFacts(num_views=3, scene_format="prior", pose_source="prior:classical", has_depth_prior=True,
                      scene_kind="forward-facing", scene_kind_evidence="", max_axis_angle_deg=5.0,
                      low_frequency_fraction=0.2, exposure_spread=0.01)
    said = []
    for quality in verdicts:
        plan = make_plan(replace(base, pose_reliable=quality["reliable"], pose_unreliable_reasons=quality["reasons"],
                                 only_training_blind=quality.get("only_training_blind_doubts", False),
                                 focal_reliable=quality["focal_reliable"], pose_residual_px=quality["reprojection_error_px"]),
                         SparsePoseModelConfig())
        text = describe(quality)
        state = lambda name: "on" if plan.value(name) else "off"  # noqa: E731
        assert f"pose refinement {state('camera_refinement')}" in text, text
        assert f"focal refinement {state('focal_refinement')}" in text, text
        said.append((plan.value("camera_refinement"), plan.value("focal_refinement")))
    # the three verdicts do reach different decisions, so the agreement above is not one constant
    assert said == [(False, False), (True, True), (True, False)]


def test_doubts_training_cannot_resolve():
    """The rules training is blind to: two focal basins, and views that barely turn (fern's standard
    views: the verdict doubts both, and refining in training cost 2.2-2.5 dB there); any other failed
    rule is one refinement may help with."""
    from sparsepose_method.refinement_rules import only_training_blind_doubts, recorded_training_blind

    assert only_training_blind_doubts(["rival_focal"])
    assert only_training_blind_doubts(["translation_only"])
    assert only_training_blind_doubts(["rival_focal", "translation_only"])
    assert not only_training_blind_doubts(["rival_focal", "observations"])
    assert not only_training_blind_doubts(["focal_interval"])
    assert not only_training_blind_doubts([])
    # quality records of priors written before the key existed: their only_rival_focals is one case of it
    assert recorded_training_blind({"only_rival_focals": True}) is True
    assert recorded_training_blind({"only_training_blind_doubts": False, "only_rival_focals": True}) is False
    assert recorded_training_blind({}) is False
