"""ns-render videos and images of a sparsepose run, and sparsepose-export's cameras and point clouds.

ns-render runs in this process through its own command-line parser (``tyro.cli`` on nerfstudio's
``Commands``, exactly what the ``ns-render`` entry point does) to save the seconds of importing
nerfstudio again per call (``test_training_e2e.py`` runs the ``ns-render`` executable). Frames are tiny
(the run's 64 px images rendered at half size) and few.
"""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path
from typing import List

import numpy as np
import pytest

from conftest import plane_prior, tiny_trainer_config, train
from sparsepose_method.errors import SparsePoseInputError

pytestmark = pytest.mark.slow

OUTPUTS = ["rgb", "depth", "accumulation"]
DOWNSCALE = 2  # the run's 64 x 48 images -> 32 x 24 frames; ns-render puts the outputs side by side


def ns_render(*args: str) -> None:
    """``ns-render ARGS`` in this process (nerfstudio's parser and main, as its entry point runs them)."""
    import tyro
    from nerfstudio.scripts.render import Commands

    tyro.cli(Commands, args=[str(a) for a in args]).main()


def sparsepose_export(*args: str) -> None:
    from sparsepose_method.export.cli import entrypoint

    assert entrypoint([str(a) for a in args]) == 0


def probe_video(path: Path) -> dict:
    """Frame count (decoded), size and codec of an MP4 according to ffprobe."""
    result = subprocess.run(
        ["ffprobe", "-v", "error", "-count_frames", "-select_streams", "v:0", "-show_entries",
         "stream=nb_read_frames,width,height,codec_name", "-of", "json", str(path)],
        check=True, capture_output=True, text=True, timeout=60,
    )
    stream = json.loads(result.stdout)["streams"][0]
    return {"frames": int(stream["nb_read_frames"]), "width": int(stream["width"]),
            "height": int(stream["height"]), "codec": stream["codec_name"]}


def frame_size(trained_run) -> tuple:
    cameras = trained_run["trainer"].pipeline.datamanager.train_dataset.cameras
    width, height = int(cameras.width[0]), int(cameras.height[0])
    return width // DOWNSCALE, height // DOWNSCALE


def viewer_camera_path(trained_run, path: Path, width: int, height: int, seconds: float) -> int:
    """Write a camera path JSON as the viewer's Render tab exports it, through the training cameras.

    The poses are nerfstudio's (normalized frame, OpenGL axes), flattened 4x4; fov is vertical, in degrees.
    Returns the number of frames.
    """
    cameras = trained_run["trainer"].pipeline.datamanager.train_dataset.cameras
    frames: List[dict] = []
    for index in range(len(cameras)):
        c2w = np.eye(4)
        c2w[:3, :4] = cameras.camera_to_worlds[index].numpy()
        fov = math.degrees(2.0 * math.atan(0.5 * float(cameras.height[index]) / float(cameras.fy[index])))
        frames.append({"camera_to_world": c2w.flatten().tolist(), "fov": fov, "aspect": width / height})
    keyframes = [
        {"matrix": f["camera_to_world"], "fov": f["fov"], "aspect": f["aspect"],
         "override_transition_enabled": False, "override_transition_sec": None}
        for f in frames
    ]
    path.write_text(json.dumps({
        "default_fov": frames[0]["fov"], "default_transition_sec": seconds / len(frames), "keyframes": keyframes,
        "camera_type": "perspective", "render_height": height, "render_width": width, "fps": len(frames) / seconds,
        "seconds": seconds, "is_cycle": False, "smoothness_value": 0.5, "camera_path": frames,
    }))
    return len(frames)


@pytest.fixture(scope="module")
def depth_flags(trained_run) -> List[str]:
    """The readable-depth flags the README gives: turbo, and a fixed range from ``sparsepose-export depth-range``."""
    import contextlib
    import io

    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        sparsepose_export("depth-range", "--load-config", trained_run["config_path"], "--min-accumulation", "0")
    flags = printed.getvalue().strip().splitlines()[-1].split()
    assert flags[0] == "--depth-near-plane" and flags[2] == "--depth-far-plane", flags
    near, far = float(flags[1]), float(flags[3])
    bounds = np.asarray(trained_run["trainer"].pipeline.datamanager.train_dataparser_outputs.metadata["near_far"])
    assert bounds[:, 0].min() - 1e-3 <= near < far <= bounds[:, 1].max() + 1e-3
    return ["--colormap-options.colormap", "turbo", *flags]


def trajectory_args(kind: str, trained_run, tmp_path: Path) -> tuple:
    """(ns-render subcommand + its options, expected frame count) for one trajectory."""
    width, height = frame_size(trained_run)
    if kind == "interpolate":  # 3 test views, 2 steps per transition -> 2 * (3 - 1) frames
        return ["interpolate", "--pose-source", "eval", "--interpolation-steps", "2", "--frame-rate", "8"], 4
    if kind == "spiral":  # frame_rate * seconds frames around the first test view
        return ["spiral", "--seconds", "0.5", "--frame-rate", "8", "--radius", "0.05"], 4
    path = tmp_path / "camera_path.json"
    frames = viewer_camera_path(trained_run, path, width * DOWNSCALE, height * DOWNSCALE, seconds=0.5)
    return ["camera-path", "--camera-path-filename", path], frames


@pytest.mark.parametrize("kind", ["interpolate", "spiral", "camera-path"])
def test_ns_render_video(kind: str, trained_run, depth_flags, tmp_path: Path):
    args, frames = trajectory_args(kind, trained_run, tmp_path)
    video = tmp_path / f"{kind}.mp4"
    ns_render(*args, "--load-config", trained_run["config_path"], "--output-path", video,
              "--rendered-output-names", *OUTPUTS, *depth_flags, "--downscale-factor", DOWNSCALE,
              "--output-format", "video")
    width, height = frame_size(trained_run)
    assert probe_video(video) == {"frames": frames, "width": width * len(OUTPUTS), "height": height, "codec": "h264"}


@pytest.mark.parametrize("kind", ["interpolate", "spiral", "camera-path"])
def test_ns_render_images(kind: str, trained_run, depth_flags, tmp_path: Path):
    from PIL import Image

    args, frames = trajectory_args(kind, trained_run, tmp_path)
    ns_render(*args, "--load-config", trained_run["config_path"], "--output-path", tmp_path / kind,
              "--rendered-output-names", *OUTPUTS, *depth_flags, "--downscale-factor", DOWNSCALE,
              "--output-format", "images", "--image-format", "png")
    pngs = sorted((tmp_path / kind).glob("*.png"))
    assert [p.name for p in pngs] == [f"{i:05d}.png" for i in range(frames)]
    width, height = frame_size(trained_run)
    for png in pngs:
        image = np.asarray(Image.open(png).convert("RGB"))
        assert image.shape == (height, width * len(OUTPUTS), 3)
        rgb, depth, accumulation = np.split(image.astype(np.float64), len(OUTPUTS), axis=1)
        assert np.abs(depth - rgb).mean() > 1.0 and np.abs(accumulation - rgb).mean() > 1.0  # three different outputs


# ----------------------------------------------------------------------------------------------- exports


def test_backproject_keeps_opaque_rays_at_their_distance():
    from sparsepose_method.export.pointcloud import backproject

    origins = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [2, 2, 2]])
    directions = np.tile([[0.0, 0.0, 1.0]], (5, 1))
    distance = np.array([1.0, 2.0, np.nan, 3.0, -1.0])
    accumulation = np.array([1.0, 0.2, 1.0, 0.9, 1.0])
    points, keep = backproject(origins, directions, distance, accumulation, min_accumulation=0.5)
    np.testing.assert_array_equal(keep, [True, False, False, True, False])
    np.testing.assert_allclose(points, [[0, 0, 1], [0, 0, 4]])
    with pytest.raises(ValueError, match="directions"):
        backproject(origins, directions[:2], distance, accumulation, 0.5)


def test_clean_point_cloud_thins_and_drops_outliers():
    from sparsepose_method.export.pointcloud import clean_point_cloud

    rng = np.random.default_rng(0)
    surface = np.c_[rng.uniform(-1, 1, (2000, 2)), np.zeros(2000)]  # a plane, sampled twice as densely as kept
    cloud = clean_point_cloud(np.r_[surface, [[0.0, 0.0, 50.0]]], None, voxel_size=0.05)
    points = np.asarray(cloud.points)
    assert np.abs(points[:, 2]).max() < 1e-9  # the far outlier is gone
    assert 500 < len(points) < 2000  # voxels merged neighbours
    few = clean_point_cloud(np.zeros((3, 3)), np.zeros((3, 3), np.uint8), voxel_size=0.0)
    assert len(few.points) == 3  # too few points for outlier statistics: kept as they are


def assert_same_views(read_back, expected, names=None, atol=1e-4):
    """Poses and intrinsics of ``read_back`` equal ``expected``'s for the same image names."""
    names = names or read_back.names
    assert sorted(read_back.names) == sorted(names)
    for name in names:
        i, j = read_back.names.index(name), expected.names.index(name)
        np.testing.assert_allclose(read_back.cam_to_world[i], expected.cam_to_world[j], atol=atol, err_msg=name)
        np.testing.assert_allclose(read_back.intrinsics[i], expected.intrinsics[j], rtol=1e-5, err_msg=name)
        np.testing.assert_array_equal(read_back.image_sizes[i], expected.image_sizes[j], err_msg=name)


def read_both(export_dir: Path, images_dir: Path):
    from sparsepose_method.data.scene_readers import read_colmap, read_nerfstudio_transforms

    colmap = read_colmap(export_dir, model_dir=export_dir / "colmap" / "sparse" / "0", images_dir=images_dir)
    return colmap, read_nerfstudio_transforms(export_dir)


def test_export_run_cameras_read_back_to_the_dataset_poses(trained_run, fern_dir: Path, tmp_path: Path):
    """Original frame: the poses come back as fern's own (LLFF) poses, for train and test views."""
    from sparsepose_method.data.scene_readers import read_posed_views

    out = tmp_path / "cameras"
    sparsepose_export("cameras", "--load-config", trained_run["config_path"], "--output-dir", out)
    dataset = read_posed_views(fern_dir)
    pipeline = trained_run["trainer"].pipeline
    names = [Path(p).name for p in pipeline.datamanager.train_dataset.image_filenames]
    names += [Path(p).name for p in pipeline.datamanager.eval_dataset.image_filenames]
    assert len(names) == 6
    for views in read_both(out, Path(dataset.image_paths[0]).parent):
        assert_same_views(views, dataset, names)
    # The run's depth prior (dense depth on fern's own poses) comes with its fused cloud, in fern's frame.
    import open3d as o3d

    cloud = np.asarray(o3d.io.read_point_cloud(str(out / "points.ply")).points)
    assert len(cloud) > 100 and np.isfinite(cloud).all()
    w2c = np.linalg.inv(dataset.cam_to_world[1])
    depth = cloud @ w2c[2, :3] + w2c[2, 3]
    bounds = dataset.depth_bounds[1]
    assert bounds[0] * 0.5 < np.median(depth) < bounds[1] * 1.5  # in front of view 1 within LLFF's bounds
    with pytest.raises(SparsePoseInputError, match="already exists"):  # never overwrites
        sparsepose_export("cameras", "--load-config", trained_run["config_path"], "--output-dir", out)


def test_export_run_cameras_in_normalized_frame(trained_run, fern_dir: Path, tmp_path: Path):
    """Normalized frame: the poses are the run's nerfstudio cameras (as the viewer shows them), in OpenCV axes."""
    from sparsepose_method.cameras import OPENGL_TO_OPENCV
    from sparsepose_method.data.scene_readers import read_nerfstudio_transforms

    out = tmp_path / "cameras"
    sparsepose_export("cameras", "--load-config", trained_run["config_path"], "--output-dir", out,
                      "--frame", "normalized", "--views", "train")
    views = read_nerfstudio_transforms(out)
    dataset = trained_run["trainer"].pipeline.datamanager.train_dataset
    assert views.names == [Path(p).name for p in dataset.image_filenames]
    c2w = np.tile(np.eye(4), (len(views), 1, 1))
    c2w[:, :3, :4] = dataset.cameras.camera_to_worlds.numpy()
    np.testing.assert_allclose(views.cam_to_world, c2w @ OPENGL_TO_OPENCV, atol=1e-6)


def test_export_model_point_cloud(trained_run, fern_dir: Path, tmp_path: Path):
    import open3d as o3d

    from sparsepose_method.data.scene_readers import read_posed_views

    ply = tmp_path / "model.ply"
    # The 30-step test model is still mostly transparent, so every pixel is kept here (default 0.5).
    sparsepose_export("pointcloud", "--load-config", trained_run["config_path"], "--output-path", ply,
                      "--min-accumulation", "0", "--downscale-factor", DOWNSCALE)
    cloud = o3d.io.read_point_cloud(str(ply))
    points = np.asarray(cloud.points)
    assert len(points) > 0 and np.isfinite(points).all() and cloud.has_colors()
    # Original frame: the points lie in front of fern's training cameras (their own LLFF poses).
    dataset = read_posed_views(fern_dir)
    for path in trained_run["trainer"].pipeline.datamanager.train_dataset.image_filenames:
        c2w = dataset.cam_to_world[dataset.names.index(Path(path).name)]
        z = (points - c2w[:3, 3]) @ c2w[:3, 2]
        assert (z > 0).mean() > 0.99


@pytest.fixture(scope="module")
def prior_run(tmp_path_factory, fern_dir: Path):
    """A prior folder (a tilted plane's exact depth, in a frame scaled and shifted from fern's) and a 2-step
    run trained on it: the path of sparsepose-estimate output."""
    from sparsepose_method.data.scene_readers import read_posed_views

    root = tmp_path_factory.mktemp("prior_run")
    views = read_posed_views(fern_dir)
    names = ["image001.png", "image010.png", "image019.png"]
    point = views.cam_to_world[1, :3, 3] + 20.0 * views.cam_to_world[1, :3, 2]
    normal = views.cam_to_world[1, :3, 2] + np.array([0.1, 0.0, 0.0])
    prior_dir = plane_prior(views, root / "prior", point, normal, names=names, scale=0.25, center=(1.0, -2.0, 3.0))
    config = tiny_trainer_config(prior_dir, root / "runs", steps=2, depth_prior="auto")  # use the prior
    config.pipeline.model.camera_refinement = True  # estimated poses get refined; the export must carry that
    train(config)
    return {"prior_dir": prior_dir, "config_path": config.get_base_dir() / "config.yml"}


def test_prior_folder_cloud_and_cameras(prior_run, tmp_path: Path):
    import open3d as o3d

    from sparsepose_method.frontend.scene_prior import load_prior

    prior = load_prior(prior_run["prior_dir"])
    cloud = o3d.io.read_point_cloud(str(prior_run["prior_dir"] / "points.ply"))  # the fused cloud, as written
    assert len(cloud.points) > 0 and np.isfinite(np.asarray(cloud.points)).all()
    out = tmp_path / "cameras"
    sparsepose_export("cameras", "--prior", prior_run["prior_dir"], "--output-dir", out)
    for views in read_both(out, prior.images_dir):
        assert_same_views(views, prior.as_posed_views())
    exported = o3d.io.read_point_cloud(str(out / "points.ply"))
    np.testing.assert_allclose(np.asarray(exported.points), prior.points, atol=1e-5)
    transforms = json.loads((out / "transforms.json").read_text())
    assert transforms["ply_file_path"] == "points.ply"
    # Other tools: nerfstudio's own readers (splatfacto's data path and its COLMAP parser) take the export.
    from nerfstudio.data.dataparsers.nerfstudio_dataparser import NerfstudioDataParserConfig
    from nerfstudio.data.utils.colmap_parsing_utils import read_model

    parsed = NerfstudioDataParserConfig(data=out, eval_mode="all", load_3D_points=True).setup().get_dataparser_outputs()
    assert len(parsed.image_filenames) == len(prior) and len(parsed.metadata["points3D_xyz"]) == len(prior.points)
    cameras, images, points3d = read_model(str(out / "colmap" / "sparse" / "0"), ext=".txt")
    assert (len(cameras), len(images), len(points3d)) == (len(prior), len(prior), len(prior.points))


def test_prior_run_exports_prior_cloud_and_cameras_in_the_prior_frame(prior_run, tmp_path: Path):
    """For a run on a prior folder, the original frame is the prior's: clouds and cameras come back as written."""
    import open3d as o3d

    from sparsepose_method.frontend.scene_prior import load_prior

    prior = load_prior(prior_run["prior_dir"])
    ply = tmp_path / "prior_cloud.ply"
    sparsepose_export("pointcloud", "--load-config", prior_run["config_path"], "--source", "prior", "--output-path", ply)
    exported = o3d.io.read_point_cloud(str(ply))
    np.testing.assert_allclose(np.asarray(exported.points), prior.points, atol=1e-4)
    assert exported.has_colors() == (prior.colors is not None)
    out = tmp_path / "cameras"
    sparsepose_export("cameras", "--load-config", prior_run["config_path"], "--output-dir", out)
    for views in read_both(out, prior.images_dir):
        # The training poses carry the (small, 2-step) learnt refinement: close to the prior's, not equal.
        assert_same_views(views, prior.as_posed_views(), atol=5e-3)
        assert np.abs(views.cam_to_world - prior.as_posed_views().cam_to_world).max() > 1e-6
    assert len(o3d.io.read_point_cloud(str(out / "points.ply")).points) == len(prior.points)


def test_refined_training_cameras_give_the_rays_training_used(prior_run):
    """The exported training poses are those whose rays equal the refined rays the model was trained on."""
    import torch

    from sparsepose_method.export.run import load_run, split_cameras

    pipeline = load_run(prior_run["config_path"])
    optimizer = pipeline.model.camera_optimizer
    assert optimizer.config.mode != "off"
    stored = pipeline.datamanager.train_dataset.cameras
    refined, _ = split_cameras(pipeline, "train")
    for index in range(len(stored)):
        trained_rays = stored.generate_rays(camera_indices=index).flatten()
        with torch.no_grad():
            optimizer.apply_to_raybundle(trained_rays)  # what the model does to training rays
        exported_rays = refined.generate_rays(camera_indices=index).flatten()
        torch.testing.assert_close(exported_rays.origins, trained_rays.origins, atol=1e-5, rtol=0)
        torch.testing.assert_close(exported_rays.directions, trained_rays.directions, atol=1e-5, rtol=0)


def test_export_refuses_bad_requests(prior_run, fern_dir, tmp_path_factory, tmp_path: Path):
    with pytest.raises(SparsePoseInputError, match="exactly one source"):
        sparsepose_export("cameras", "--output-dir", tmp_path / "a")
    with pytest.raises(SparsePoseInputError, match="only its own frame"):
        sparsepose_export("cameras", "--prior", prior_run["prior_dir"], "--output-dir", tmp_path / "b",
                          "--frame", "normalized")
    # A posed scene gets a prior by default (depth_prior "auto"), so the run without one is trained here.
    run_without_prior = tiny_trainer_config(fern_dir, tmp_path_factory.mktemp("no_prior"), steps=2, depth_prior="none")
    train(run_without_prior)
    with pytest.raises(SparsePoseInputError, match="without a prior cloud"):
        sparsepose_export("pointcloud", "--load-config", run_without_prior.get_base_dir() / "config.yml", "--source", "prior",
                          "--output-path", tmp_path / "c.ply")
    assert not any(tmp_path.iterdir())  # nothing half-written is left behind
