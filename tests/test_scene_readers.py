"""Each posed format read against the raw files of the shared scenes (poses, intrinsics, sizes)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scipy.spatial.transform import Rotation

from sparsepose_method.data.scene_readers import (
    detect_scene_format,
    read_blender,
    read_colmap,
    read_dtu,
    read_llff,
    read_middlebury,
    read_nerfstudio_transforms,
    read_posed_views,
)
from sparsepose_method.errors import SparsePoseInputError


def project(views, i: int, points: np.ndarray) -> np.ndarray:
    """Pixels of world points in view i through the reader's K and OpenCV c2w."""
    w2c = np.linalg.inv(views.cam_to_world[i])
    cam = points @ w2c[:3, :3].T + w2c[:3, 3]
    pix = cam @ views.intrinsics[i].T
    return pix[:, :2] / pix[:, 2:3]


def test_llff_matches_poses_bounds(fern_dir: Path):
    views = read_llff(fern_dir)
    raw = np.load(fern_dir / "poses_bounds.npy")
    assert len(views) == 20 and views.names[0] == "image000.png"
    assert (views.image_sizes == [504, 378]).all()
    mats = raw[:, :15].reshape(-1, 3, 5)
    # LLFF columns are (down, right, back): OpenCV x = right = column 1, y = down = column 0, z = -back.
    np.testing.assert_allclose(views.cam_to_world[:, :3, 0], mats[:, :, 1])
    np.testing.assert_allclose(views.cam_to_world[:, :3, 1], mats[:, :, 0])
    np.testing.assert_allclose(views.cam_to_world[:, :3, 2], -mats[:, :, 2])
    np.testing.assert_allclose(views.cam_to_world[:, :3, 3], mats[:, :, 3])
    np.testing.assert_allclose(views.intrinsics[:, 0, 0], mats[:, 2, 4] / 8.0)
    np.testing.assert_allclose(views.intrinsics[0, :2, 2], [252.0, 189.0])
    np.testing.assert_allclose(views.depth_bounds, raw[:, 15:])
    # Forward-facing: the scene (at the bounds' mean depth) is in front of every camera.
    center_point = views.cam_to_world[0, :3, 3] + views.cam_to_world[0, :3, 2] * raw[0, 15:].mean()
    for i in range(len(views)):
        u, v = project(views, i, center_point[None])[0]
        assert 0 <= u < 504 and 0 <= v < 378


def test_blender_matches_transforms(lego_dir: Path):
    views = read_blender(lego_dir)
    meta = json.loads((lego_dir / "transforms_train.json").read_text())
    assert len(views.splits["train"]) == 100 and len(views.splits["test"]) == 25
    assert not set(views.splits["train"]) & set(views.splits["test"])
    i = views.splits["train"][26]
    assert views.names[i] == "train/r_26.png"
    gl = np.array(meta["frames"][26]["transform_matrix"])
    np.testing.assert_allclose(views.cam_to_world[i][:, 0], gl[:, 0])
    np.testing.assert_allclose(views.cam_to_world[i][:, 1:3], -gl[:, 1:3])
    np.testing.assert_allclose(views.cam_to_world[i][:, 3], gl[:, 3])
    focal = 0.5 * 800 / np.tan(0.5 * meta["camera_angle_x"])
    np.testing.assert_allclose(views.intrinsics[i], [[focal, 0, 400], [0, focal, 400], [0, 0, 1]])
    # Every camera looks at the object at the origin.
    for j in views.splits["train"][:10]:
        u, v = project(views, j, np.zeros((1, 3)))[0]
        assert abs(u - 400) < 40 and abs(v - 400) < 40


def test_dtu_matches_world_mats(dtu_dir: Path):
    views = read_dtu(dtu_dir)
    cams = np.load(dtu_dir / "cameras.npz")
    assert len(views) == 49 and (views.image_sizes == [384, 384]).all()
    points = np.random.default_rng(0).normal(scale=50.0, size=(20, 3))
    for i in (0, 22, 25, 28):
        full = cams[f"world_mat_{i}"][:3] @ np.concatenate([points, np.ones((20, 1))], axis=1).T
        uv_full = (full[:2] / full[2]).T
        expected = (uv_full - [200.0, 0.0]) * (384 / 1200)
        np.testing.assert_allclose(project(views, i, points), expected, atol=1e-6 * 384)


def test_middlebury_matches_par_file(temple_dir: Path):
    views = read_middlebury(temple_dir)
    lines = (temple_dir / "templeSR_par.txt").read_text().split("\n")[1:]
    row = lines[4].split()
    assert views.names[4] == row[0] == "templeSR0005.png"
    values = np.array(row[1:], dtype=float)
    k, r, t = values[:9].reshape(3, 3), values[9:18].reshape(3, 3), values[18:]
    points = np.random.default_rng(1).uniform(-0.05, 0.15, size=(10, 3))
    proj = (k @ (points @ r.T + t).T).T
    np.testing.assert_allclose(project(views, 4, points), proj[:, :2] / proj[:, 2:], rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(views.image_sizes[4], [640, 480])


def test_nerfstudio_transforms_roundtrip(lego_dir: Path, tmp_path: Path):
    """A transforms.json written from lego (OpenGL, per-frame intrinsics, one half-size image)."""
    blender = read_blender(lego_dir)
    (tmp_path / "images").mkdir()
    frames = []
    for k, i in enumerate(blender.splits["train"][:3]):
        src = blender.image_paths[i]
        dst = tmp_path / "images" / src.name
        if k == 2:
            Image.open(src).resize((400, 400)).save(dst)
        else:
            shutil.copy(src, dst)
        gl = blender.cam_to_world[i] @ np.diag([1.0, -1.0, -1.0, 1.0])
        frames.append({"file_path": f"images/{src.name}", "transform_matrix": gl.tolist(), "w": 800, "h": 800})
    f = float(blender.intrinsics[0, 0, 0])
    (tmp_path / "transforms.json").write_text(json.dumps({"fl_x": f, "fl_y": f, "cx": 400, "cy": 400, "frames": frames}))
    assert detect_scene_format(tmp_path) == "nerfstudio"
    views = read_nerfstudio_transforms(tmp_path)
    np.testing.assert_allclose(views.cam_to_world, blender.cam_to_world[blender.splits["train"][:3]], atol=1e-9)
    assert views.image_sizes.tolist() == [[800, 800], [800, 800], [400, 400]]
    np.testing.assert_allclose(views.intrinsics[2, 0], [f / 2, 0, 200])


def test_colmap_text_model(fern_dir: Path, tmp_path: Path):
    """A COLMAP text model written from fern's poses reads back to the same cameras."""
    llff = read_llff(fern_dir)
    model = tmp_path / "sparse" / "0"
    model.mkdir(parents=True)
    (tmp_path / "images").mkdir()
    k = llff.intrinsics[0]
    (model / "cameras.txt").write_text(f"1 PINHOLE 504 378 {k[0,0]} {k[1,1]} {k[0,2]} {k[1,2]}\n")
    lines = []
    for i in range(4):
        shutil.copy(llff.image_paths[i], tmp_path / "images" / llff.names[i])
        w2c = np.linalg.inv(llff.cam_to_world[i])
        qx, qy, qz, qw = Rotation.from_matrix(w2c[:3, :3]).as_quat()
        tx, ty, tz = w2c[:3, 3]
        lines += [f"{i + 1} {qw} {qx} {qy} {qz} {tx} {ty} {tz} 1 {llff.names[i]}", ""]
    (model / "images.txt").write_text("\n".join(lines) + "\n")
    (model / "points3D.txt").write_text("")
    assert detect_scene_format(tmp_path) == "colmap"
    views = read_colmap(tmp_path)
    assert views.names == llff.names[:4]
    np.testing.assert_allclose(views.cam_to_world, llff.cam_to_world[:4], atol=1e-6)
    np.testing.assert_allclose(views.intrinsics, llff.intrinsics[:4], atol=1e-6)


def test_detects_every_shared_format(fern_dir, lego_dir, dtu_dir, temple_dir):
    assert [detect_scene_format(p) for p in (fern_dir, lego_dir, dtu_dir, temple_dir)] == [
        "llff",
        "blender",
        "dtu",
        "middlebury",
    ]


def test_llff_pose_count_mismatch_is_a_clear_error(fern_dir: Path, tmp_path: Path):
    shutil.copytree(fern_dir / "images_8", tmp_path / "images_8")
    np.save(tmp_path / "poses_bounds.npy", np.load(fern_dir / "poses_bounds.npy")[:19])
    with pytest.raises(SparsePoseInputError, match="19 poses but .* 20 images"):
        read_posed_views(tmp_path)


def test_photos_without_poses_point_to_the_front_end(tmp_path: Path):
    Image.new("RGB", (8, 8)).save(tmp_path / "a.png")
    assert detect_scene_format(tmp_path) == "images"
    with pytest.raises(SparsePoseInputError, match="sparsepose-estimate"):
        read_posed_views(tmp_path)
