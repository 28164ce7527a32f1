"""sparsepose-data: splits, normalization, depth scale, near/far and bad inputs."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from conftest import REPO, plane_prior
from sparsepose_method.data.dataparser import SparsePoseDataParserConfig
from sparsepose_method.data.dataset import SparsePoseDataset
from sparsepose_method.data.scene_readers import read_posed_views
from sparsepose_method.errors import SparsePoseInputError


def outputs(data: Path, split: str = "train", **kwargs):
    kwargs.setdefault("depth_prior", "none")  # these tests are about cameras and splits, not the front end
    return SparsePoseDataParserConfig(data=data, **kwargs).setup().get_dataparser_outputs(split=split)


def opencv_c2w(cameras) -> np.ndarray:
    c2w = np.tile(np.eye(4), (len(cameras), 1, 1))
    c2w[:, :3, :4] = cameras.camera_to_worlds.numpy()
    return c2w @ np.diag([1.0, -1.0, -1.0, 1.0])


def plane_in_front(views):
    """A slightly tilted plane 20 units in front of view 1 (inside fern's depth bounds)."""
    point = views.cam_to_world[1, :3, 3] + 20.0 * views.cam_to_world[1, :3, 2]
    return point, views.cam_to_world[1, :3, 2] + np.array([0.1, 0.0, 0.0])


def test_llff_standard_split(fern_dir: Path):
    train = outputs(fern_dir, "train")
    test = outputs(fern_dir, "test")
    assert [p.name for p in train.image_filenames] == ["image001.png", "image010.png", "image019.png"]
    assert [p.name for p in test.image_filenames] == ["image000.png", "image008.png", "image016.png"]
    assert [p.name for p in outputs(fern_dir, "val").image_filenames] == [p.name for p in test.image_filenames]
    assert train.cameras.width[0].item() == 504 and train.cameras.height[0].item() == 378


def test_explicit_views_by_index_and_name(fern_dir: Path, lego_dir: Path):
    names = [p.name for p in outputs(fern_dir, train_views=("2", "5", "11")).image_filenames]
    assert names == ["image002.png", "image005.png", "image011.png"]
    names = [p.name for p in outputs(fern_dir, train_views=("7,",)).image_filenames]
    assert names == ["image007.png"]
    names = [p.name for p in outputs(fern_dir, train_views=("image003.png", "image004.png")).image_filenames]
    assert names == ["image003.png", "image004.png"]
    # Blender: indices address transforms_train.json; test views are transforms_test.json.
    lego = outputs(lego_dir, train_views=("26", "86", "2"))
    assert [p.name for p in lego.image_filenames] == ["r_26.png", "r_86.png", "r_2.png"]
    assert all(p.parent.name == "train" for p in lego.image_filenames)
    assert len(outputs(lego_dir, "test", train_views=("26", "86", "2")).image_filenames) == 25


def test_splits_are_disjoint_on_every_scene(fern_dir, lego_dir, dtu_dir, temple_dir):
    for data, views in ((fern_dir, ("3",)), (lego_dir, ("26", "86", "2")), (dtu_dir, ("25", "22", "28")), (temple_dir, ("1", "5", "9"))):
        train = {str(p) for p in outputs(data, "train", train_views=views).image_filenames}
        test = {str(p) for p in outputs(data, "test", train_views=views).image_filenames}
        assert train and test and not train & test, data


def test_normalization_is_a_similarity_of_the_input(dtu_dir: Path):
    """Normalized cameras are the input cameras under one rotation, translation and scale."""
    views = read_posed_views(dtu_dir)
    out = outputs(dtu_dir, "train", train_views=("25", "22", "28"))
    src = views.cam_to_world[[25, 22, 28]]
    dst = opencv_c2w(out.cameras)
    scale = out.dataparser_scale
    rot, trans = out.dataparser_transform.numpy()[:, :3], out.dataparser_transform.numpy()[:, 3]
    np.testing.assert_allclose(dst[:, :3, :3], rot @ src[:, :3, :3], atol=1e-5)
    np.testing.assert_allclose(dst[:, :3, 3], scale * (src[:, :3, 3] @ rot.T + trans), atol=1e-4)
    # Test cameras share the transform.
    test = outputs(dtu_dir, "test", train_views=("25", "22", "28"))
    src_test = views.cam_to_world[[int(p.name[:6]) for p in test.image_filenames]]
    np.testing.assert_allclose(opencv_c2w(test.cameras)[:, :3, 3], scale * (src_test[:, :3, 3] @ rot.T + trans), atol=1e-4)


@pytest.mark.parametrize("prior_scale", [1.0, 0.01])
def test_prior_depth_scale_matches_the_normalized_cameras(fern_dir: Path, tmp_path: Path, prior_scale: float):
    """Depth back-projected through the normalized cameras lands on the normalized prior plane, both when
    the prior is the data folder and when it comes beside a posed scene in its own frame."""
    views = read_posed_views(fern_dir)
    names = ["image001.png", "image010.png", "image019.png"]
    prior_dir = plane_prior(views, tmp_path / "prior", *plane_in_front(views), names, scale=prior_scale, center=(1, 2, 3))
    for kwargs in ({"data": prior_dir}, {"data": fern_dir, "depth_prior": str(prior_dir)}):
        out = SparsePoseDataParserConfig(**kwargs).setup().get_dataparser_outputs("train")
        c2w = opencv_c2w(out.cameras)
        plane_pts = []
        for i in range(3):
            depth = out.metadata["depth_maps"][i]
            k = np.array([[out.cameras.fx[i, 0], 0, out.cameras.cx[i, 0]], [0, out.cameras.fy[i, 0], out.cameras.cy[i, 0]], [0, 0, 1]])
            for v, u in ((50, 60), (300, 400), (189, 252)):
                ray = np.linalg.inv(k) @ [u + 0.5, v + 0.5, 1.0]
                plane_pts.append(c2w[i, :3, 3] + c2w[i, :3, :3] @ ray * depth[v, u])
        plane_pts = np.array(plane_pts)
        # All back-projected points and the normalized cloud lie on one plane.
        cloud = out.metadata["prior_points"]
        centroid = cloud.mean(0)
        normal_n = np.linalg.svd(cloud - centroid)[2][-1]
        assert np.abs((plane_pts - centroid) @ normal_n).max() < 1e-3 * np.abs(cloud - centroid).max()
        # The normalized cloud fills the unit cube (largest robust half-extent ~ 1).
        assert 0.5 < np.abs(cloud).max() < 3.0
        # Near/far bracket the depth actually seen by each camera.
        near_far = out.metadata["near_far"]
        for i in range(3):
            depth = out.metadata["depth_maps"][i]
            assert near_far[i, 0] <= np.nanmin(depth) * 1.001 and near_far[i, 1] >= np.nanmax(depth) * 0.999


def test_prior_mismatched_images_are_refused(fern_dir: Path, tmp_path: Path):
    views = read_posed_views(fern_dir)
    images = tmp_path / "images"
    images.mkdir()
    for n in ("image001.png", "image010.png", "image019.png"):
        shutil.copy(fern_dir / "images_8" / n, images / n)
    local = views.subset([1, 10, 19])
    local = type(local)(**{**local.__dict__, "image_paths": [images / n for n in local.names]})
    prior_dir = plane_prior(local, tmp_path / "prior", *plane_in_front(views))
    Image.open(images / "image010.png").rotate(3).save(images / "image010.png")
    with pytest.raises(SparsePoseInputError, match="different images.*image010.png"):
        outputs(prior_dir)


def test_dataset_resizes_large_images_and_depth(fern_dir: Path, tmp_path: Path):
    views = read_posed_views(fern_dir)
    prior_dir = plane_prior(views, tmp_path / "prior", *plane_in_front(views), ["image001.png", "image010.png", "image019.png"])
    out = SparsePoseDataParserConfig(data=prior_dir, max_image_side=252).setup().get_dataparser_outputs("train")
    assert out.cameras.width[0].item() == 252 and out.cameras.height[0].item() == 189
    np.testing.assert_allclose(out.cameras.fx[0].item(), views.intrinsics[1, 0, 0] / 2, rtol=1e-6)
    item = SparsePoseDataset(out)[0]
    assert item["image"].shape == (189, 252, 3)
    assert item["depth"].shape == (189, 252, 1) and item["confidence"].shape == (189, 252, 1)
    assert item["low_frequency"].dtype == torch.bool


# ----------------------------------------------------------------------------------------- bad input


def test_missing_folder(tmp_path: Path):
    with pytest.raises(SparsePoseInputError, match="does not exist"):
        outputs(tmp_path / "nope")


def test_folder_without_images(tmp_path: Path):
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(SparsePoseInputError, match="holds no images"):
        outputs(tmp_path)


def test_more_training_views_than_available(fern_dir: Path):
    with pytest.raises(SparsePoseInputError, match="30 training views were requested but .* only 17"):
        outputs(fern_dir, train_views=("30",))


def test_training_view_that_is_a_test_view(fern_dir: Path):
    with pytest.raises(SparsePoseInputError, match="held-out test view"):
        outputs(fern_dir, train_views=("0", "3", "5"))


def _llff_copy(fern_dir: Path, tmp_path: Path) -> Path:
    shutil.copytree(fern_dir / "images_8", tmp_path / "images_8")
    shutil.copy(fern_dir / "poses_bounds.npy", tmp_path)
    for p in (tmp_path / "images_8").iterdir():
        p.chmod(0o644)
    return tmp_path


def test_corrupt_image(fern_dir: Path, tmp_path: Path):
    scene = _llff_copy(fern_dir, tmp_path)
    (scene / "images_8" / "image010.png").write_bytes(b"this is not a png")
    with pytest.raises(SparsePoseInputError, match="image010.png cannot be read"):
        outputs(scene)


def test_truncated_png_is_found_by_the_reader(fern_dir: Path, tmp_path: Path):
    scene = _llff_copy(fern_dir, tmp_path)
    path = scene / "images_8" / "image010.png"
    path.write_bytes(path.read_bytes()[: int(0.9 * path.stat().st_size)])
    with pytest.raises(SparsePoseInputError, match="image010.png cannot be read"):
        outputs(scene)


def test_truncated_jpeg_is_found_when_decoded(tmp_path: Path, fern_dir: Path):
    """A JPEG's header survives truncation, so the error comes when the pixels are decoded."""
    from sparsepose_method.image_files import load_image_uint8
    from sparsepose_method.image_files import image_size

    path = tmp_path / "photo.jpg"
    Image.open(fern_dir / "images_8" / "image001.png").save(path, quality=95)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    assert image_size(path) == (504, 378)
    with pytest.raises(SparsePoseInputError, match="photo.jpg cannot be decoded"):
        load_image_uint8(path)


def test_mixed_sizes_under_one_calibration(fern_dir: Path, tmp_path: Path):
    scene = _llff_copy(fern_dir, tmp_path)
    Image.open(scene / "images_8" / "image019.png").resize((252, 189)).save(scene / "images_8" / "image019.png")
    with pytest.raises(SparsePoseInputError, match=r"19 of 20 are 504x378, but image019\.png \(252x189\) is not"):
        outputs(scene)


def test_pose_file_not_matching_image_count(fern_dir: Path, tmp_path: Path):
    scene = _llff_copy(fern_dir, tmp_path)
    (scene / "images_8" / "image019.png").unlink()
    with pytest.raises(SparsePoseInputError, match="20 poses but .* 19 images"):
        outputs(scene)


def test_ns_train_prints_one_paragraph_not_a_traceback(tmp_path: Path):
    result = subprocess.run(
        [str(Path(sys.executable).parent / "ns-train"), "sparsepose", "--output-dir", str(tmp_path / "out"),
         "--vis", "tensorboard", "sparsepose-data", "--data", str(tmp_path / "missing")],
        capture_output=True, text=True, cwd=REPO, timeout=300,
    )
    assert result.returncode != 0
    assert "Traceback" not in result.stderr
    message = " ".join(result.stderr.split())
    assert "sparsepose: The data folder" in message and "does not exist" in message
