"""Every nerfstudio dataparser's format, one test each on a small dataset the test writes: read (with the
same cameras as nerfstudio's parser where it can run here) or refused with a reason and a remedy. The
table of docs/dataparsers.md names these tests; ``test_the_table_covers_every_nerfstudio_dataparser``
keeps it complete."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from conftest import REPO
from layouts import OPENGL_TO_OPENCV, arc_cameras, render, write_colmap_text_model, write_transforms_scene
from sparsepose_method.data.scene_readers import detect_scene_format, read_posed_views
from sparsepose_method.errors import SparsePoseInputError

TABLE = REPO / "docs" / "dataparsers.md"
K = np.array([[60.0, 0.0, 32.0], [0.0, 60.0, 24.0], [0.0, 0.0, 1.0]])


def write_images(folder: Path, count: int, names=None, size=(64, 48)) -> list:
    """Render ``count`` views of the layouts' scene into ``folder``; returns their OpenCV c2w."""
    folder.mkdir(parents=True, exist_ok=True)
    c2w = arc_cameras(count)
    for i, pose in enumerate(c2w):
        Image.fromarray(render(pose, K, size)[0]).save(folder / (names[i] if names else f"{i:04d}.png"))
    return list(c2w)


def table_rows() -> dict:
    """docs/dataparsers.md's table: nerfstudio subcommand -> the test named in its last column."""
    rows = {}
    for line in TABLE.read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) >= 4 and cells[0].startswith("`") and cells[0] != "`subcommand`":
            rows[cells[0].strip("`")] = re.sub(r"[`\s]", "", cells[-1])
    return rows


def test_the_table_covers_every_nerfstudio_dataparser():
    from nerfstudio.configs.dataparser_configs import dataparsers

    rows = table_rows()
    assert sorted(rows) == sorted(dataparsers)
    for parser, test in rows.items():
        module, _, name = test.partition("::")
        source = (REPO / "tests" / module).read_text() if (REPO / "tests" / module).is_file() else ""
        assert f"def {name}(" in source, f"{parser}: the table names {test}, which is not a test"


# ------------------------------------------------------------------------------------------------ read


def test_instant_ngp_transforms_are_read_as_nerfstudio_reads_them(tmp_path: Path):
    from nerfstudio.data.dataparsers.instant_ngp_dataparser import InstantNGPDataParserConfig

    c2w = write_images(tmp_path / "images", 4)
    angle = 2 * np.arctan(32 / 60.0)
    frames = [{"file_path": f"images/{i:04d}", "transform_matrix": (p @ OPENGL_TO_OPENCV).tolist()} for i, p in enumerate(c2w)]
    meta = {"camera_angle_x": angle, "aabb_scale": 4, "is_fisheye": False, "frames": frames}
    (tmp_path / "transforms.json").write_text(json.dumps(meta))
    theirs = InstantNGPDataParserConfig(data=tmp_path, eval_mode="all").setup().get_dataparser_outputs("train")
    views = read_posed_views(tmp_path)
    np.testing.assert_allclose(views.intrinsics[:, 0, 0], theirs.cameras.fx[:, 0].numpy(), atol=1e-3)
    np.testing.assert_allclose(views.intrinsics[:, 1, 2], theirs.cameras.cy[:, 0].numpy(), atol=1e-3)
    np.testing.assert_allclose(views.cam_to_world, np.stack(c2w), atol=1e-9)


def test_blender_transforms_are_read_as_nerfstudio_reads_them(tmp_path: Path):
    from nerfstudio.data.dataparsers.blender_dataparser import BlenderDataParserConfig

    angle = 2 * np.arctan(32 / 60.0)
    for split, count in (("train", 3), ("test", 2)):
        c2w = write_images(tmp_path / split, count, [f"r_{i}.png" for i in range(count)])
        frames = [{"file_path": f"./{split}/r_{i}", "transform_matrix": (p @ OPENGL_TO_OPENCV).tolist()} for i, p in enumerate(c2w)]
        (tmp_path / f"transforms_{split}.json").write_text(json.dumps({"camera_angle_x": angle, "frames": frames}))
    theirs = BlenderDataParserConfig(data=tmp_path).setup().get_dataparser_outputs("train")
    views = read_posed_views(tmp_path)
    assert views.splits["train"] == [0, 1, 2] and views.splits["test"] == [3, 4]
    np.testing.assert_allclose(views.intrinsics[:3, 0, 0], theirs.cameras.fx[:, 0].numpy(), atol=1e-3)


def test_colmap_model_is_read_with_its_images_n_folder(tmp_path: Path):
    names = [f"{i:04d}.png" for i in range(4)]
    c2w = write_images(tmp_path / "images_2", 4, names)
    write_colmap_text_model(tmp_path / "sparse" / "0", f"1 PINHOLE 128 96 {2 * K[0, 0]} {2 * K[1, 1]} {2 * K[0, 2]} {2 * K[1, 2]}",
                            names, c2w)
    views = read_posed_views(tmp_path)
    np.testing.assert_allclose(views.intrinsics, np.stack([K] * 4), atol=1e-6)
    np.testing.assert_allclose(views.cam_to_world, np.stack(c2w), atol=1e-6)


# --------------------------------------------------------------------------------------------- refused


def refused(folder: Path, parser: str, remedy: str) -> None:
    with pytest.raises(SparsePoseInputError, match=rf"nerfstudio reads it with {parser}\)\. .*{remedy}"):
        detect_scene_format(folder)


def test_minimal_parser_npz_is_refused(tmp_path: Path):
    np.savez(tmp_path / "minimal.npz", image_filenames=np.array(["a.png"]))
    with pytest.raises(SparsePoseInputError, match="minimal-parser.*Pass the dataset the .npz was made from"):
        detect_scene_format(tmp_path / "minimal.npz")


def test_dnerf_dynamic_scene_is_refused(tmp_path: Path):
    c2w = write_images(tmp_path / "train", 3, [f"r_{i}.png" for i in range(3)])
    frames = [{"file_path": f"./train/r_{i}", "time": i / 2, "transform_matrix": (p @ OPENGL_TO_OPENCV).tolist()}
              for i, p in enumerate(c2w)]
    (tmp_path / "transforms_train.json").write_text(json.dumps({"camera_angle_x": 0.9, "frames": frames}))
    refused(tmp_path, "dnerf-data", "keep only frames of one time")


def test_dycheck_dynamic_capture_is_refused(tmp_path: Path):
    for name in ("dataset.json", "scene.json", "metadata.json"):
        (tmp_path / name).write_text("{}")
    write_images(tmp_path / "rgb" / "1x", 3)
    refused(tmp_path, "dycheck-data", "still photos of a still scene")


def test_nuscenes_log_is_refused(tmp_path: Path):
    (tmp_path / "v1.0-mini").mkdir()
    (tmp_path / "v1.0-mini" / "sample_data.json").write_text("[]")
    write_images(tmp_path / "samples" / "CAM_FRONT", 3)
    refused(tmp_path, "nuscenes-data", "a few photos of one still scene")


def test_phototourism_scene_is_refused_at_the_top_and_read_from_dense(tmp_path: Path):
    write_transforms_scene(tmp_path / "scratch", num_views=3, factor=1)
    views = read_posed_views(tmp_path / "scratch")
    (tmp_path / "dense" / "images").mkdir(parents=True)
    (tmp_path / "scene.tsv").write_text("filename\tid\tsplit\tdataset\n")
    for path in views.image_paths:
        Image.open(path).save(tmp_path / "dense" / "images" / path.name)
    k = views.intrinsics[0]
    write_colmap_text_model(tmp_path / "dense" / "sparse", f"1 PINHOLE 256 192 {k[0, 0]} {k[1, 1]} {k[0, 2]} {k[1, 2]}",
                            views.names, views.cam_to_world)
    refused(tmp_path, "phototourism-data", "Pass --data FOLDER/dense")
    dense = read_posed_views(tmp_path / "dense")
    np.testing.assert_allclose(dense.cam_to_world, views.cam_to_world, atol=1e-6)


def test_scannet_scan_is_refused(tmp_path: Path):
    write_images(tmp_path / "color", 3)
    for name in ("depth", "pose", "intrinsic"):
        (tmp_path / name).mkdir()
    refused(tmp_path, "scannet-data", "point --data at color/ alone")


def test_scannetpp_scene_is_refused(tmp_path: Path):
    write_images(tmp_path / "dslr" / "resized_images", 3)
    (tmp_path / "dslr" / "nerfstudio").mkdir(parents=True)
    (tmp_path / "dslr" / "nerfstudio" / "transforms.json").write_text(json.dumps({"frames": []}))
    refused(tmp_path, "scannetpp-data", "Copy dslr/nerfstudio/transforms.json next to the images")


def test_sdfstudio_dataset_is_refused(tmp_path: Path):
    write_images(tmp_path, 3)
    (tmp_path / "meta_data.json").write_text(json.dumps({"frames": []}))
    refused(tmp_path, "sdfstudio-data", "Write its cameras as a transforms.json")


def test_sitcoms3d_scene_is_refused(tmp_path: Path):
    write_images(tmp_path / "images", 3)
    (tmp_path / "cameras.json").write_text(json.dumps({"frames": []}))
    refused(tmp_path, "sitcoms3d-data", "point --data at its images/")


def test_nerfosr_scene_is_refused(tmp_path: Path):
    write_images(tmp_path / "final" / "train" / "rgb", 3)
    (tmp_path / "final" / "train" / "pose").mkdir()
    refused(tmp_path, "nerfosr-data", "Write its cameras as a transforms.json")


def test_arkitscenes_capture_is_refused(tmp_path: Path):
    write_images(tmp_path / "41069025_frames" / "lowres_wide", 3)
    (tmp_path / "41069025_frames" / "lowres_wide.traj").write_text("")
    refused(tmp_path, "arkit-data", "lowres_wide for the front end")
