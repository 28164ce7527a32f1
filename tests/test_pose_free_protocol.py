"""Pose-free protocol: test cameras from Sim(3)-aligned training cameras, and test-time refinement."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from conftest import plane_prior, tiny_trainer_config, train
from sparsepose_method.data.dataparser import SparsePoseDataParserConfig
from sparsepose_method.cameras import PosedViews
from sparsepose_method.data.scene_readers import read_posed_views
from sparsepose_method.errors import SparsePoseInputError

TRAIN = ["image001.png", "image010.png", "image019.png"]
SIM_ROTATION = Rotation.from_euler("xyz", [20, -35, 10], degrees=True).as_matrix()
SIM_SCALE, SIM_TRANSLATION = 0.3, np.array([1.0, -2.0, 0.5])


def estimated_frame_views(views: PosedViews) -> PosedViews:
    """The training views as a front end might return them: the true cameras in another similarity frame."""
    sub = views.subset([views.names.index(n) for n in TRAIN])
    c2w = sub.cam_to_world.copy()
    c2w[:, :3, :3] = SIM_ROTATION @ c2w[:, :3, :3]
    c2w[:, :3, 3] = SIM_SCALE * c2w[:, :3, 3] @ SIM_ROTATION.T + SIM_TRANSLATION
    return PosedViews(sub.names, sub.image_paths, sub.intrinsics, c2w, sub.image_sizes, "prior")


@pytest.fixture(scope="module")
def estimated_prior(fern_dir, tmp_path_factory):
    views = estimated_frame_views(read_posed_views(fern_dir))
    point = views.cam_to_world[0, :3, 3] + 6.0 * views.cam_to_world[0, :3, 2]
    return plane_prior(views, tmp_path_factory.mktemp("prior") / "prior", point, views.cam_to_world[0, :3, 2])


def test_test_cameras_are_mapped_into_the_prior_frame(estimated_prior, fern_dir):
    parser = SparsePoseDataParserConfig(data=estimated_prior, test_poses_from=fern_dir, train_views=("all",)).setup()
    test = parser.get_dataparser_outputs("test")
    train = parser.get_dataparser_outputs("train")
    assert [p.name for p in test.image_filenames] == ["image000.png", "image008.png", "image016.png"]
    assert [p.name for p in train.image_filenames] == TRAIN
    alignment = test.metadata["test_pose_alignment"]
    assert alignment["residual"] < 1e-6 and alignment["scale"] == pytest.approx(1 / SIM_SCALE, rel=1e-6)
    # Held-out cameras relative to the training cameras are exactly the ground truth's relations.
    gt = read_posed_views(fern_dir)

    def gl_c2w(outputs):
        c2w = np.tile(np.eye(4), (len(outputs.cameras), 1, 1))
        c2w[:, :3, :4] = outputs.cameras.camera_to_worlds.numpy()
        return c2w

    train_c2w, test_c2w = gl_c2w(train), gl_c2w(test)
    est = np.linalg.inv(train_c2w[0]) @ test_c2w[1]
    truth = np.linalg.inv(gt.cam_to_world[1] @ np.diag([1, -1, -1, 1.0])) @ (gt.cam_to_world[8] @ np.diag([1, -1, -1, 1.0]))
    np.testing.assert_allclose(est[:3, :3], truth[:3, :3], atol=1e-5)
    scale = train.dataparser_scale / alignment["scale"]
    np.testing.assert_allclose(est[:3, 3], truth[:3, 3] * scale, atol=1e-4)


def test_test_views_used_by_the_prior_are_refused(fern_dir, tmp_path):
    views = read_posed_views(fern_dir).subset([0, 5, 12])  # view 0 is a held-out test view
    prior = plane_prior(views, tmp_path / "p", views.cam_to_world[0, :3, 3] + 20 * views.cam_to_world[0, :3, 2], views.cam_to_world[0, :3, 2])
    with pytest.raises(SparsePoseInputError, match="image000.png were used to compute the prior"):
        SparsePoseDataParserConfig(data=prior, test_poses_from=fern_dir, train_views=("all",)).setup().get_dataparser_outputs("test")


def test_training_views_address_the_ground_truth_list(lego_dir, tmp_path):
    """Pose-free with explicit indices (the benchmarks' standard splits): they address the ground-truth
    dataset's list, as in the ground-truth-pose protocol, not the photo folder's sorted names
    (``r_0, r_1, r_10, ...``)."""
    from sparsepose_method.image_files import list_images

    photos = list_images(lego_dir / "train")
    gt = read_posed_views(lego_dir)
    parser = SparsePoseDataParserConfig(
        data=lego_dir / "train", scene_format="images", test_poses_from=lego_dir,
        train_views=("26", "86", "2"), test_views=tuple(range(100, 125)),
    ).setup()
    assert parser._training_photos_of_ground_truth(photos, gt) == ["r_26.png", "r_86.png", "r_2.png"]
    with pytest.raises(SparsePoseInputError, match="into transforms_train.json"):
        SparsePoseDataParserConfig(
            data=lego_dir / "train", scene_format="images", test_poses_from=lego_dir, train_views=("26", "110", "2")
        ).setup()._training_photos_of_ground_truth(photos, gt)


def test_training_views_missing_from_the_photos_are_named(fern_dir, tmp_path):
    from sparsepose_method.image_files import list_images

    gt = read_posed_views(fern_dir)
    for name in TRAIN[:2]:
        (tmp_path / name).write_bytes((fern_dir / "images_8" / name).read_bytes())
    parser = SparsePoseDataParserConfig(
        data=tmp_path, scene_format="images", test_poses_from=fern_dir, train_views=("1", "10", "19")
    ).setup()
    with pytest.raises(SparsePoseInputError, match="image019.png .* are not among the photos"):
        parser._training_photos_of_ground_truth(list_images(tmp_path), gt)


def test_ground_truth_matching_by_file_then_unique_name(lego_dir, tmp_path):
    from sparsepose_method.data.dataparser import match_to_ground_truth

    gt = read_posed_views(lego_dir)
    assert gt.names.index("test/r_0.png") > 0  # Blender's train and test folders share file names
    copy = tmp_path / "r_0.png"
    copy.write_bytes((lego_dir / "train" / "r_0.png").read_bytes())
    unique = tmp_path / "r_26.png"
    unique.write_bytes((lego_dir / "train" / "r_26.png").read_bytes())
    matched = match_to_ground_truth([lego_dir / "train" / "r_0.png", lego_dir / "test" / "r_0.png", copy, unique], gt)
    assert matched == [gt.names.index("train/r_0.png"), gt.names.index("test/r_0.png"), None, gt.names.index("train/r_26.png")]


def test_a_training_view_sharing_a_test_views_name_is_not_refused(lego_dir, tmp_path):
    """train/r_0.png in the prior is not the held-out test/r_0.png."""
    views = read_posed_views(lego_dir)
    sub = views.subset([views.names.index(n) for n in ("train/r_0.png", "train/r_26.png", "train/r_86.png")])
    prior = plane_prior(sub, tmp_path / "p", [0.0, 0.0, 0.0], [0.0, 0.0, 1.0])
    parser = SparsePoseDataParserConfig(
        data=prior, test_poses_from=lego_dir, train_views=("all",), test_views=tuple(range(100, 125))
    ).setup()
    test = parser.get_dataparser_outputs("test")
    assert len(test.image_filenames) == 25 and all(p.parent.name == "test" for p in test.image_filenames)
    assert [p.parent.name + "/" + p.name for p in parser.get_dataparser_outputs("train").image_filenames] == [
        "train/r_0.png", "train/r_26.png", "train/r_86.png"]


@pytest.mark.slow
def test_refinement_recovers_a_perturbed_test_pose(fern_dir, tmp_path):
    """Train a small model on GT poses, knock one test camera off by 2 degrees and a small shift, and
    check that photometric refinement brings it back closer to the truth."""
    from nerfstudio.utils.eval_utils import eval_setup

    from sparsepose_method.eval.nvs import refine_test_poses

    config = tiny_trainer_config(fern_dir, tmp_path, steps=150, max_image_side=64, depth_prior="none")
    config.pipeline.datamanager.train_num_rays_per_batch = 512
    config.pipeline.progress_eval_points = 0
    train(config)
    _, pipeline, _, _ = eval_setup(config.get_base_dir() / "config.yml", test_mode="test")
    cameras = pipeline.datamanager.eval_dataset.cameras
    truth = cameras.camera_to_worlds.clone()
    perturbation = torch.eye(4)
    perturbation[:3, :3] = torch.from_numpy(Rotation.from_euler("xy", [1.5, -1.5], degrees=True).as_matrix()).float()
    perturbation[:3, 3] = torch.tensor([0.01, -0.01, 0.0])
    start = truth.clone()
    start[0] = (torch.cat([truth[0], torch.tensor([[0, 0, 0, 1.0]])]) @ perturbation)[:3]
    cameras.camera_to_worlds.copy_(start)

    # Pose error as the refinement sees it: the pixel offset of scene points (rendered depth at the
    # true pose) between the true camera and the current one.
    with torch.no_grad():
        cameras.camera_to_worlds.copy_(truth)
        depth = pipeline.model.get_outputs_for_camera(cameras[0:1])["expected_depth"][..., 0]
        ray_bundle = cameras[0:1].generate_rays(0, keep_shape=True)
        cameras.camera_to_worlds.copy_(start)
    height, width = depth.shape
    ys, xs = torch.meshgrid(torch.arange(4, height, 8), torch.arange(4, width, 8), indexing="ij")
    origins, directions = ray_bundle.origins[ys, xs].reshape(-1, 3), ray_bundle.directions[ys, xs].reshape(-1, 3)
    points = origins + directions * depth[ys, xs].reshape(-1, 1)
    pixels_true = torch.stack([xs, ys], -1).reshape(-1, 2).float() + 0.5

    def pixel_error(c2w_gl):
        rot, center = c2w_gl[:3, :3], c2w_gl[:3, 3]
        cam = (points - center) @ rot  # OpenGL camera coordinates (x right, y up, z back)
        fx, fy, cx, cy = (float(getattr(cameras, k)[0]) for k in ("fx", "fy", "cx", "cy"))
        u = fx * cam[:, 0] / -cam[:, 2] + cx
        v = -fy * cam[:, 1] / -cam[:, 2] + cy
        return float((torch.stack([u, v], -1) - pixels_true).norm(dim=-1).mean())

    assert pixel_error(truth[0]) < 0.05  # the projection model above is right
    error0 = pixel_error(cameras.camera_to_worlds[0])
    refine_test_poses(pipeline, steps=60, learning_rate=4e-3, num_rays=512)
    error1 = pixel_error(cameras.camera_to_worlds[0])
    assert error0 > 1.0 and error1 < 0.5 * error0, (error0, error1)


def test_held_out_views_get_the_estimated_focal_and_the_orientation_alignment(fern_dir):
    """The model is fitted with the prior's calibration: a held-out photo of the same camera is rendered
    with the prior's focal (its ratio to the truth, in units of the image size), unless the dataset's
    intrinsics are asked for. Centres off a near-line leave the Umeyama rotation loose; the cameras'
    orientations (exact here) place the held-out views exactly."""
    from sparsepose_method.data.dataparser import views_with_aligned_test_poses

    gt = read_posed_views(fern_dir)
    prior = estimated_frame_views(gt)
    prior.intrinsics[:, 0, 0] *= 1.2
    prior.intrinsics[:, 1, 1] *= 1.2
    prior.cam_to_world[:, :3, 3] += np.random.default_rng(0).normal(scale=0.02 * SIM_SCALE, size=(3, 3))
    test_gt = [gt.names.index(n) for n in ("image000.png", "image008.png", "image016.png")]

    def held_out(**options):
        merged, alignment = views_with_aligned_test_poses(prior, gt, 8, (), **options)
        return merged.subset(merged.splits["test"]), alignment

    estimated, alignment = held_out()
    assert alignment["alignment"] == "cameras" and alignment["focal_ratio_x"] == pytest.approx(1.2)
    np.testing.assert_allclose(estimated.intrinsics[:, 0, 0], 1.2 * gt.intrinsics[test_gt, 0, 0])
    np.testing.assert_allclose(estimated.intrinsics[:, :2, 2], gt.intrinsics[test_gt, :2, 2])
    assert alignment["orientation_rms_deg"] < 1e-6
    # Relative to a training camera, each held-out camera turns exactly as in the ground truth.
    relative = np.swapaxes(prior.cam_to_world[0, :3, :3], -1, -2) @ estimated.cam_to_world[:, :3, :3]
    truth = np.swapaxes(gt.cam_to_world[1, :3, :3], -1, -2) @ gt.cam_to_world[test_gt, :3, :3]
    np.testing.assert_allclose(relative, truth, atol=1e-9)

    dataset, centres = held_out(alignment="centres", focal="dataset")
    np.testing.assert_allclose(dataset.intrinsics, gt.intrinsics[test_gt])
    assert centres["alignment"] == "centres" and centres["orientation_rms_deg"] > 0.1
    with pytest.raises(ValueError, match="alignment must be"):
        held_out(alignment="rotations")
