"""nerfstudio's dataset conventions, read as nerfstudio reads them: downscaled image folders (also without
``images/``), view names in --train-views and --test-views, and image sizes checked before anything
expensive runs. Every dataset is small and written by the test (``layouts.py``)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from conftest import plane_prior, tiny_trainer_config, train
from layouts import write_colmap_text_model, write_transforms_scene
from sparsepose_method.data.dataparser import SparsePoseDataParserConfig
from sparsepose_method.data.scene_readers import (
    aspect_mismatches,
    choose_downscale_factor,
    minority_sizes,
    read_colmap,
    read_llff,
    read_posed_views,
)
from sparsepose_method.errors import SparsePoseInputError

DISTORTION = {"k1": 0.02, "k2": -0.01, "p1": 0.001, "p2": 0.0005}


def outputs(data: Path, split: str = "train", **kwargs):
    kwargs.setdefault("depth_prior", "none")
    return SparsePoseDataParserConfig(data=data, **kwargs).setup().get_dataparser_outputs(split=split)


# ------------------------------------------------------------------------------ downscaled folders


def test_downscale_factor_rule_matches_nerfstudios_and_needs_no_full_size_folder():
    full = {1: (1920, 1080), 2: (960, 540), 4: (480, 270)}
    assert choose_downscale_factor(full) == 2  # nerfstudio: 1920 > 1600, images_2 fits
    assert choose_downscale_factor({1: (1600, 900), 2: (800, 450)}) == 1  # nerfstudio's <= 1600
    assert choose_downscale_factor({1: (1000, 750)}) == 1
    assert choose_downscale_factor({4: (480, 270)}) == 4  # images/ not kept: nerfstudio cannot measure
    assert choose_downscale_factor({1: (4000, 3000), 8: (500, 375)}) == 8
    assert choose_downscale_factor({2: (3000, 2000), 4: (1500, 1000)}, max_side=1000) == 4  # none fits: the smallest
    assert choose_downscale_factor(full, requested=4) == 4
    assert choose_downscale_factor(full, requested=8) is None


def test_transforms_with_images_4_only_agree_with_nerfstudios_parser(tmp_path: Path):
    """ns-process-data's layout with images/ gone: nerfstudio reads it with --downscale-factor 4; ours
    reads it without being told, and both have the same cameras."""
    from nerfstudio.data.dataparsers.nerfstudio_dataparser import NerfstudioDataParserConfig

    write_transforms_scene(tmp_path, num_views=5, full_size=(1920, 1080), factor=4, distortion=DISTORTION)
    assert not (tmp_path / "images").exists()
    theirs = NerfstudioDataParserConfig(data=tmp_path, downscale_factor=4, eval_mode="all").setup().get_dataparser_outputs("train")
    views = read_posed_views(tmp_path)
    ours = outputs(tmp_path, train_views=("all",), test_every=0)
    assert [p.name for p in theirs.image_filenames] == views.names == [p.name for p in ours.image_filenames]
    assert all(p.parent.name == "images_4" for p in views.image_paths)
    for cameras in (theirs.cameras, ours.cameras):
        for key, index in (("fx", (0, 0)), ("fy", (1, 1)), ("cx", (0, 2)), ("cy", (1, 2))):
            np.testing.assert_allclose(getattr(cameras, key)[:, 0].numpy(), views.intrinsics[:, index[0], index[1]], atol=1e-3)
        assert cameras.width[:, 0].tolist() == [480] * 5 and cameras.height[:, 0].tolist() == [270] * 5
    np.testing.assert_allclose(ours.cameras.distortion_params.numpy(), theirs.cameras.distortion_params.numpy(), atol=1e-7)
    np.testing.assert_allclose(views.intrinsics[0, 0, 0], 0.9 * 1920 / 4)


def test_requested_factor_without_its_folder_names_the_folders_present(tmp_path: Path):
    write_transforms_scene(tmp_path, num_views=3, factor=4)
    with pytest.raises(SparsePoseInputError, match="images_2/.* images in images_4/ only"):
        read_posed_views(tmp_path, downscale_factor=2)
    assert read_posed_views(tmp_path, downscale_factor=4).image_sizes.tolist() == [[64, 48]] * 3


def test_full_size_folder_is_read_when_it_fits_and_images_n_when_asked(tmp_path: Path):
    info = write_transforms_scene(tmp_path, num_views=3, full_size=(256, 192), factor=4)
    (tmp_path / "images").mkdir()
    for p in sorted((tmp_path / "images_4").iterdir()):
        Image.open(p).resize((256, 192)).save(tmp_path / "images" / p.name)
    assert read_posed_views(tmp_path).image_sizes.tolist() == [[256, 192]] * 3
    small = read_posed_views(tmp_path, max_side=100)
    assert small.image_sizes.tolist() == [[64, 48]] * 3
    np.testing.assert_allclose(small.intrinsics[0], info["intrinsics_small"], atol=1e-9)


def _fern_colmap(fern_dir: Path, folder: Path) -> None:
    """A COLMAP text model of fern's first 4 views for the 4032x3024 originals, with only images_8/."""
    llff = read_llff(fern_dir)
    (folder / "images_8").mkdir(parents=True)
    for i in range(4):
        shutil.copy(llff.image_paths[i], folder / "images_8" / llff.names[i])
    k = llff.intrinsics[0] * np.array([[8.0], [8.0], [1.0]])
    write_colmap_text_model(folder / "sparse" / "0", f"1 PINHOLE 4032 3024 {k[0, 0]} {k[1, 1]} {k[0, 2]} {k[1, 2]}",
                            llff.names[:4], llff.cam_to_world[:4])


def test_colmap_and_llff_read_images_n_without_images(fern_dir: Path, tmp_path: Path):
    _fern_colmap(fern_dir, tmp_path / "colmap")
    llff = read_llff(fern_dir)
    colmap = read_colmap(tmp_path / "colmap")
    assert all(p.parent.name == "images_8" for p in colmap.image_paths)
    np.testing.assert_allclose(colmap.intrinsics, llff.intrinsics[:4], atol=1e-6)
    with pytest.raises(SparsePoseInputError, match="--downscale-factor 4 .* images_8/ only"):
        read_colmap(tmp_path / "colmap", downscale_factor=4)
    with pytest.raises(SparsePoseInputError, match="--downscale-factor 2 .* images_8/ only"):
        read_llff(fern_dir, downscale_factor=2)
    assert read_llff(fern_dir, downscale_factor=8).image_sizes[0].tolist() == [504, 378]


def test_eval_poses_reads_a_ground_truth_with_images_4_only(tmp_path: Path):
    from sparsepose_method.eval.cli import eval_poses_entrypoint

    write_transforms_scene(tmp_path / "scene", num_views=4, factor=4, distortion=DISTORTION)
    views = read_posed_views(tmp_path / "scene")
    prior = plane_prior(views, tmp_path / "prior", [0.0, 0.0, 1.5], [0.0, 0.0, 1.0])
    assert eval_poses_entrypoint(["--prior", str(prior), "--gt", str(tmp_path / "scene"), "--json", str(tmp_path / "m.json")]) == 0
    metrics = json.loads((tmp_path / "m.json").read_text())
    assert metrics["registration_rate"] == 1.0 and metrics["ate"] < 1e-6 and metrics["focal_error"] < 1e-9
    assert eval_poses_entrypoint(["--prior", str(prior), "--gt", str(tmp_path / "scene"), "--json", str(tmp_path / "n.json"),
                                  "--downscale-factor", "4"]) == 0


@pytest.mark.slow
def test_images_4_only_dataset_trains_through_the_trainer(tmp_path: Path):
    write_transforms_scene(tmp_path / "scene", num_views=6, factor=4, distortion=DISTORTION)
    config = tiny_trainer_config(tmp_path / "scene", tmp_path / "runs", steps=4, depth_prior="none",
                                 train_views=("frame_00001.png", "frame_00003.png", "frame_00005.png"),
                                 test_views=("frame_00002.png", "5"))
    trainer = train(config)
    dataset = trainer.pipeline.datamanager.train_dataset
    assert [p.name for p in dataset.image_filenames] == ["frame_00001.png", "frame_00003.png", "frame_00005.png"]
    assert all(p.parent.name == "images_4" for p in dataset.image_filenames)
    assert [p.name for p in trainer.pipeline.datamanager.eval_dataset.image_filenames] == ["frame_00002.png", "frame_00006.png"]
    assert sorted(p.name for p in (config.get_base_dir() / "nerfstudio_models").iterdir())[-1] == "step-000000003.ckpt"


# ------------------------------------------------------------------------------------ view names


def test_test_views_take_names_and_indices_as_train_views_do(fern_dir: Path):
    names = [p.name for p in outputs(fern_dir, "test", test_views=("image002.png", "9")).image_filenames]
    assert names == ["image002.png", "image009.png"]
    names = [p.name for p in outputs(fern_dir, "test", test_views=(3, 4)).image_filenames]
    assert names == ["image003.png", "image004.png"]
    train = outputs(fern_dir, test_views=("image002.png", "9"), train_views=("image000.png", "1")).image_filenames
    assert [p.name for p in train] == ["image000.png", "image001.png"]


@pytest.mark.parametrize("option", ["train_views", "test_views"])
def test_an_unknown_view_name_lists_the_nearest_names(fern_dir: Path, option: str):
    with pytest.raises(SparsePoseInputError, match=r"names 'imag019\.png', which is not an image .* nearest names are image019\.png"):
        outputs(fern_dir, **{option: ("imag019.png", "image003.png")})


# ------------------------------------------------------------------------------------------- sizes


def test_size_rules():
    assert minority_sizes(np.array([[8, 4], [4, 8], [8, 4]])) == ((8, 4), [1])
    assert aspect_mismatches(np.array([[480, 270], [270, 480], [481, 270]]), np.array([1920, 1080])) == [1]


def test_an_odd_sized_first_photo_is_named_before_the_depth_prior_runs(fern_dir: Path, tmp_path: Path, monkeypatch):
    """One photo of 20 turned on its side (the first one, which sizes used to be compared with): it is
    named, with the size the others have, and no prior is estimated first."""
    import sparsepose_method.frontend.api as api

    shutil.copytree(fern_dir / "images_8", tmp_path / "images_8")
    shutil.copy(fern_dir / "poses_bounds.npy", tmp_path)
    Image.open(fern_dir / "images_8" / "image000.png").transpose(Image.Transpose.ROTATE_90).save(tmp_path / "images_8" / "image000.png")

    def no_prior(*args, **kwargs):
        raise AssertionError("the depth prior ran before the sizes were checked")

    monkeypatch.setattr(api, "get_or_compute_prior", no_prior)
    with pytest.raises(SparsePoseInputError, match=r"describes 4032x3024 images .* but image000\.png \(378x504\) has another shape") as error:
        outputs(tmp_path, depth_prior="auto")
    assert "image001.png" not in str(error.value)


def test_a_transforms_frame_of_another_shape_is_named(tmp_path: Path):
    write_transforms_scene(tmp_path, num_views=4, factor=4)
    Image.open(tmp_path / "images_4" / "frame_00003.png").resize((48, 64)).save(tmp_path / "images_4" / "frame_00003.png")
    with pytest.raises(SparsePoseInputError, match=r"describes 256x192 images .* but frame_00003\.png \(48x64\) has another shape"):
        read_posed_views(tmp_path)


def test_mixed_sizes_of_one_shape_name_the_minority(fern_dir: Path, tmp_path: Path):
    shutil.copytree(fern_dir / "images_8", tmp_path / "images_8")
    shutil.copy(fern_dir / "poses_bounds.npy", tmp_path)
    for name in ("image004.png", "image011.png"):
        Image.open(tmp_path / "images_8" / name).resize((252, 189)).save(tmp_path / "images_8" / name)
    with pytest.raises(SparsePoseInputError, match=r"18 of 20 are 504x378, but image004\.png \(252x189\), image011\.png \(252x189\) are not"):
        read_posed_views(tmp_path)
