"""Lens distortion from the readers to nerfstudio's rays, the depth prior and the exports.

The references are independent of the code under test: OpenCV's projection (``cv2.projectPoints``,
``cv2.fisheye.projectPoints``) and COLMAP's own camera models (pycolmap), and a scene rendered here
through a known lens.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from sparsepose_method import lens

# A phone-like lens (instant-ngp's fox: k1, k2, p1, p2) and a fisheye one, on 160x120 images.
WIDTH, HEIGHT = 160, 120
K = np.array([[150.0, 0.0, 81.3], [0.0, 149.0, 58.7], [0.0, 0.0, 1.0]])
OPENCV = np.array([0.0578421, -0.0805099, 0.0, 0.0, -0.000980296, 0.00015575])
STRONG_OPENCV = np.array([-0.25, 0.08, 0.01, 0.0, 0.002, -0.003])
FISHEYE = np.array([0.05, -0.01, 0.003, -0.0005, 0.0, 0.0])
SIMPLE_RADIAL_K = 0.0578


def _write_images(folder: Path, count: int, size=(WIDTH, HEIGHT)) -> list:
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    names = []
    for i in range(count):
        name = f"{i:04d}.png"
        Image.fromarray(rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8)).save(folder / name)
        names.append(name)
    return names


def _orbit_c2w(count: int) -> np.ndarray:
    """OpenCV camera-to-world of ``count`` cameras on a 46-degree arc, looking at the origin from 4 units."""
    from conftest import camera_ring

    return camera_ring(count, radius=4.0, spread_deg=46.0, wobble=0.3)


def _write_transforms(folder: Path, camera_model: str, coefficients: np.ndarray, count: int = 4) -> np.ndarray:
    from sparsepose_method.cameras import OPENGL_TO_OPENCV

    names = _write_images(folder / "images", count)
    c2w = _orbit_c2w(count)
    k1, k2, k3, k4, p1, p2 = (float(v) for v in coefficients)
    meta = {
        "camera_model": camera_model, "fl_x": K[0, 0], "fl_y": K[1, 1], "cx": K[0, 2], "cy": K[1, 2],
        "w": WIDTH, "h": HEIGHT, "k1": k1, "k2": k2, "k3": k3, "k4": k4, "p1": p1, "p2": p2,
        "frames": [{"file_path": f"images/{n}", "transform_matrix": (c @ OPENGL_TO_OPENCV).tolist()} for n, c in zip(names, c2w)],
    }
    (folder / "transforms.json").write_text(json.dumps(meta))
    return c2w


def _write_colmap(folder: Path, model: str, params, count: int = 4, binary: bool = True) -> np.ndarray:
    import pycolmap

    names = _write_images(folder / "images", count)
    c2w = _orbit_c2w(count)
    recon = pycolmap.Reconstruction()
    camera = pycolmap.Camera(model=model, width=WIDTH, height=HEIGHT, params=list(params), camera_id=1)
    recon.add_camera_with_trivial_rig(camera)
    for i, (name, pose) in enumerate(zip(names, c2w)):
        image = pycolmap.Image(name=name, camera_id=1, image_id=i + 1)
        recon.add_image_with_trivial_frame(image, pycolmap.Rigid3d(np.linalg.inv(pose)[:3, :4]))
    for xyz in np.random.default_rng(2).uniform(-0.5, 0.5, (20, 3)):  # nerfstudio's colmap_to_json needs points
        recon.add_point3D(xyz, pycolmap.Track(), np.array([128, 128, 128], dtype=np.uint8))
    model_dir = folder / "sparse" / "0"
    model_dir.mkdir(parents=True)
    (recon.write if binary else recon.write_text)(str(model_dir))
    return c2w


def _dataparser_cameras(folder: Path, **overrides):
    from sparsepose_method.data.dataparser import SparsePoseDataParserConfig

    config = SparsePoseDataParserConfig(data=folder, train_views=("all",), test_every=0, depth_prior="none",
                                        orient_up=False, **overrides)
    outputs = config.setup().get_dataparser_outputs("train")
    return outputs


def _ray_errors_px(folder: Path, cv_project, **overrides) -> np.ndarray:
    """Angle, in pixels of focal length, between nerfstudio's ray through OpenCV's projection of random
    points and the direction of those points, for every camera the dataparser built."""
    import torch

    outputs = _dataparser_cameras(folder, **overrides)
    cameras = outputs.cameras
    rng = np.random.default_rng(1)
    errors = []
    for index in range(len(cameras)):
        # Points filling the field of view (normalized coordinates up to the corners), 2-6 units away.
        xy = rng.uniform([-0.55, -0.4], [0.55, 0.4], size=(400, 2))
        depth = rng.uniform(2.0, 6.0, size=(400, 1))
        points_cam = np.concatenate([xy * depth, depth], axis=1)
        pixels = cv_project(points_cam)
        inside = (pixels[:, 0] > 0) & (pixels[:, 0] < WIDTH) & (pixels[:, 1] > 0) & (pixels[:, 1] < HEIGHT)
        coords = torch.from_numpy(pixels[inside][:, ::-1].copy()).float()  # nerfstudio: (row, column)
        bundle = cameras.generate_rays(camera_indices=torch.full((len(coords), 1), index), coords=coords)
        directions = bundle.directions.double().numpy()
        # The same points in the dataparser's world: its transform applied to the camera's pose (OpenGL axes).
        c2w_gl = cameras.camera_to_worlds[index].double().numpy()
        expected = (points_cam[inside] * np.array([1.0, -1.0, -1.0])) @ c2w_gl[:3, :3].T
        expected /= np.linalg.norm(expected, axis=1, keepdims=True)
        # atan2 of sine and cosine: arccos alone loses the small angles to float32 rounding of the rays.
        angle = np.arctan2(np.linalg.norm(np.cross(directions, expected), axis=1), np.sum(directions * expected, axis=1))
        errors.append(angle * K[0, 0])  # angle -> pixels at this focal length
    return np.concatenate(errors)


def _cv_projector(model: str, coefficients: np.ndarray):
    import cv2

    k_cv = K.copy()
    k_cv[:2, 2] -= 0.5  # OpenCV puts pixel centres on integers, nerfstudio and COLMAP at +0.5
    zero = np.zeros(3)

    def project(points):
        if model == "fisheye":
            uv, _ = cv2.fisheye.projectPoints(points.reshape(-1, 1, 3), zero, zero, k_cv, coefficients[:4])
        else:
            k1, k2, k3, _, p1, p2 = coefficients
            uv, _ = cv2.projectPoints(points.reshape(-1, 1, 3), zero, zero, k_cv, np.array([k1, k2, p1, p2, k3]))
        return uv.reshape(-1, 2) + 0.5

    return project


@pytest.mark.parametrize(
    "camera_model, lens_model, coefficients",
    [("OPENCV", "opencv", OPENCV), ("OPENCV", "opencv", STRONG_OPENCV), ("OPENCV_FISHEYE", "fisheye", FISHEYE)],
)
def test_transforms_json_rays_follow_opencv_projection(tmp_path, camera_model, lens_model, coefficients):
    _write_transforms(tmp_path, camera_model, coefficients)
    errors = _ray_errors_px(tmp_path, _cv_projector(lens_model, coefficients))
    assert len(errors) > 1000
    assert np.percentile(errors, 99) < 0.02, f"rays off OpenCV's projection by up to {errors.max():.3f} px"
    # The same cameras as pinholes are off by pixels: the comparison above is not trivially met.
    pinhole = _ray_errors_px(tmp_path, _cv_projector(lens_model, coefficients), lens_distortion="ignore")
    assert np.percentile(pinhole, 99) > 0.5


@pytest.mark.parametrize(
    "model, params, lens_model, coefficients",
    [
        ("SIMPLE_RADIAL", [150.0, 81.3, 58.7, SIMPLE_RADIAL_K], "opencv", np.array([SIMPLE_RADIAL_K, 0, 0, 0, 0, 0.0])),
        ("RADIAL", [150.0, 81.3, 58.7, -0.2, 0.05], "opencv", np.array([-0.2, 0.05, 0, 0, 0, 0.0])),
        ("OPENCV_FISHEYE", [150.0, 149.0, 81.3, 58.7, *FISHEYE[:4]], "fisheye", FISHEYE),
        ("RADIAL_FISHEYE", [150.0, 81.3, 58.7, 0.05, -0.01], "fisheye", np.array([0.05, -0.01, 0, 0, 0, 0.0])),
    ],
)
def test_colmap_cameras_rays_follow_colmap_projection(tmp_path, model, params, lens_model, coefficients):
    """COLMAP's own projection (pycolmap) of the points is the reference for its camera models."""
    import pycolmap

    _write_colmap(tmp_path, model, params)
    camera = pycolmap.Camera(model=model, width=WIDTH, height=HEIGHT, params=list(params))

    def project(points):
        return np.asarray(camera.img_from_cam(points / points[:, 2:3]))[:, :2]

    errors = _ray_errors_px(tmp_path, project)
    assert np.percentile(errors, 99) < 0.02, f"rays off COLMAP's projection by up to {errors.max():.3f} px"
    views = _read(tmp_path)
    assert views.lens_models == [lens_model] * 4
    np.testing.assert_allclose(views.distortion, np.tile(coefficients, (4, 1)), atol=1e-12)


def _read(folder: Path):
    from sparsepose_method.data.scene_readers import read_posed_views

    return read_posed_views(folder)


def test_colmap_models_nerfstudio_cannot_represent_are_named(tmp_path):
    from sparsepose_method.errors import SparsePoseInputError

    _write_colmap(tmp_path, "FOV", [150.0, 150.0, 80.0, 60.0, 0.5])
    with pytest.raises(SparsePoseInputError, match="FOV model"):
        _read(tmp_path)


def test_full_opencv_with_zero_rational_terms_is_opencv(tmp_path):
    _write_colmap(tmp_path, "FULL_OPENCV", [150.0, 149.0, 81.3, 58.7, -0.2, 0.05, 0.001, -0.002, 0.01, 0, 0, 0])
    views = _read(tmp_path)
    np.testing.assert_allclose(views.distortion[0], [-0.2, 0.05, 0.01, 0.0, 0.001, -0.002])


def test_nerfstudio_colmap_to_json_output_loads_with_its_distortion(tmp_path):
    """What ns-process-data writes (nerfstudio's own colmap_to_json) is read with the model's lens."""
    from nerfstudio.process_data.colmap_utils import colmap_to_json

    colmap = tmp_path / "colmap"
    _write_colmap(colmap, "OPENCV", [150.0, 149.0, 81.3, 58.7, 0.0578, -0.0805, -0.00098, 0.00016])
    out = tmp_path / "processed"
    out.mkdir()
    (out / "images").symlink_to(colmap / "images")
    colmap_to_json(recon_dir=colmap / "sparse" / "0", output_dir=out)
    meta = json.loads((out / "transforms.json").read_text())
    assert meta["camera_model"] == "OPENCV"
    views = _read(out)
    assert views.lens_models == ["opencv"] * 4
    np.testing.assert_allclose(views.distortion, np.tile([0.0578, -0.0805, 0, 0, -0.00098, 0.00016], (4, 1)), atol=1e-9)
    np.testing.assert_allclose(views.intrinsics[0], [[150.0, 0, 81.3], [0, 149.0, 58.7], [0, 0, 1]], atol=1e-9)


def test_transforms_json_shared_distortion_params_and_camera_angle(tmp_path):
    """instant-ngp's layout: the lens as nerfstudio's 6-vector, the focal as an angle, no w/h."""
    _write_images(tmp_path / "images", 2)
    meta = {
        "camera_angle_x": 2 * np.arctan(0.5 * WIDTH / 150.0),
        "distortion_params": [-0.1, 0.01, 0, 0, 0.001, 0],
        "frames": [{"file_path": f"images/{i:04d}.png", "transform_matrix": np.eye(4).tolist()} for i in range(2)],
    }
    (tmp_path / "transforms.json").write_text(json.dumps(meta))
    views = _read(tmp_path)
    np.testing.assert_allclose(views.intrinsics[0, 0, 0], 150.0)
    np.testing.assert_allclose(views.intrinsics[0, :2, 2], [WIDTH / 2, HEIGHT / 2])
    assert views.lens_models == ["opencv", "opencv"]


def test_transforms_json_unknown_camera_model_says_which(tmp_path):
    from sparsepose_method.errors import SparsePoseInputError

    _write_transforms(tmp_path, "EQUIRECTANGULAR", np.zeros(6))
    with pytest.raises(SparsePoseInputError, match="EQUIRECTANGULAR"):
        _read(tmp_path)


def test_transforms_json_coefficients_the_model_lacks_are_refused(tmp_path):
    from sparsepose_method.errors import SparsePoseInputError

    _write_transforms(tmp_path, "OPENCV", np.array([0.05, 0.0, 0.0, 0.01, 0.0, 0.0]))
    with pytest.raises(SparsePoseInputError, match="no k4 term"):
        _read(tmp_path)


def test_shared_fox_and_beer_can_read_with_their_lenses():
    from conftest import shared_scene
    from sparsepose_method.data.scene_readers import read_colmap

    fox = _read(shared_scene("fox_ngp"))
    np.testing.assert_allclose(fox.distortion[0], [0.0578421, -0.0805099, 0, 0, -0.000980296, 0.00015575])
    beer = read_colmap(shared_scene("beer_can_colmap"))
    assert set(beer.lens_models) == {"opencv"} and np.median(beer.distortion[:, 0]) > 0.01  # one SIMPLE_RADIAL k per image


# ------------------------------------------------------------------------------------------- lens.py


@pytest.mark.parametrize("model, coefficients", [("opencv", OPENCV), ("opencv", STRONG_OPENCV), ("fisheye", FISHEYE)])
def test_undistort_and_distort_pixels_are_inverse_and_match_opencv(model, coefficients):
    grid = lens.pixel_centres((WIDTH, HEIGHT)).reshape(-1, 2)
    pinhole = lens.undistort_pixels(grid, K, model, coefficients)
    np.testing.assert_allclose(lens.distort_pixels(pinhole, K, model, coefficients), grid, atol=1e-6)
    # OpenCV's projection of the undistorted rays lands back on the photo pixels.
    rays = np.concatenate([(pinhole - K[:2, 2]) / np.diag(K)[:2], np.ones((len(pinhole), 1))], axis=1)
    np.testing.assert_allclose(_cv_projector(model, coefficients)(rays), grid, atol=1e-6)


def test_lens_checks_coefficients_the_model_lacks():
    with pytest.raises(ValueError, match="k4"):
        lens.check_lens("opencv", [0.1, 0, 0, 0.2, 0, 0])
    with pytest.raises(ValueError, match="p1"):
        lens.check_lens("fisheye", [0.1, 0, 0, 0, 0.01, 0])
    with pytest.raises(ValueError, match="unknown lens model"):
        lens.check_lens("equirectangular", np.zeros(6))
    assert not lens.is_distorted("pinhole", np.zeros(6)) and lens.is_distorted("fisheye", np.zeros(6))


# ----------------------------------------------------------------------------------- depth prior


def _render_tilted_plane(folder: Path, model: str, coefficients: np.ndarray, size=(320, 240), focal=300.0, count=3):
    """``count`` photos of a textured plane through the lens, written as a transforms.json scene; returns
    the cameras and, per photo, the true z-depth of the ray through each pixel (NaN off the plane)."""
    from PIL import Image

    from sparsepose_method.cameras import OPENGL_TO_OPENCV

    width, height = size
    k = np.array([[focal, 0, width / 2 + 1.3], [0, focal, height / 2 - 0.8], [0, 0, 1.0]])
    c2w = _orbit_c2w(count)
    normal = np.array([np.sin(np.radians(40)), 0.0, -np.cos(np.radians(40))])  # tilted 40 degrees towards x
    u_axis = np.cross(normal, [0.0, 1.0, 0.0])
    u_axis /= np.linalg.norm(u_axis)
    v_axis = np.cross(normal, u_axis)
    rng = np.random.default_rng(3)
    freqs = rng.uniform(4, 30, size=(12, 2)) * rng.choice([-1, 1], size=(12, 2))
    phases = rng.uniform(0, 2 * np.pi, size=(12, 3))
    grid = lens.pixel_centres(size).reshape(-1, 2)
    rays_cam = np.concatenate([(lens.undistort_pixels(grid, k, model, coefficients) - k[:2, 2]) / focal,
                               np.ones((len(grid), 1))], axis=1)
    (folder / "images").mkdir(parents=True)
    truths, frames = [], []
    for index, pose in enumerate(c2w):
        directions = rays_cam @ pose[:3, :3].T
        t = (normal @ (-pose[:3, 3])) / (directions @ normal)  # the plane passes through the origin
        hit = pose[:3, 3] + t[:, None] * directions
        plane_uv = np.stack([hit @ u_axis, hit @ v_axis], axis=1)
        texture = np.zeros((len(grid), 3))
        for f, p in zip(freqs, phases):
            texture += np.sin((plane_uv @ f)[:, None] + p[None]) / len(freqs)
        image = np.clip(0.5 + 1.2 * texture, 0, 1).reshape(height, width, 3)
        Image.fromarray((image * 255).round().astype(np.uint8)).save(folder / "images" / f"{index:04d}.png")
        truths.append(np.where(t > 0, t, np.nan).reshape(height, width))  # rays have z = 1: t is the z-depth
        frames.append({"file_path": f"images/{index:04d}.png", "transform_matrix": (pose @ OPENGL_TO_OPENCV).tolist()})
    k1, k2, k3, k4, p1, p2 = (float(v) for v in coefficients)
    meta = {"camera_model": "OPENCV_FISHEYE" if model == "fisheye" else "OPENCV", "fl_x": focal, "fl_y": focal,
            "cx": k[0, 2], "cy": k[1, 2], "w": width, "h": height,
            "k1": k1, "k2": k2, "k3": k3, "k4": k4, "p1": p1, "p2": p2, "frames": frames}
    (folder / "transforms.json").write_text(json.dumps(meta))
    return truths


def _given_prior_depth_errors(folder: Path, truths, given_lens: str):
    from sparsepose_method.frontend.api import FrontendSettings, estimate_prior

    paths = sorted((folder / "images").glob("*.png"))
    settings = FrontendSettings(backend="given", given_poses=str(folder), given_lens=given_lens)
    prior = estimate_prior(paths, settings, progress=None)
    scale = prior.normalization["scale"]
    errors, edges = [], []
    for depth, conf, truth in zip(prior.depths, prior.confidences, truths):
        good = (conf >= 0.5) & np.isfinite(depth) & np.isfinite(truth)
        relative = np.abs(depth / scale - truth) / truth
        errors.append(relative[good])
        h, w = truth.shape
        ys, xs = np.mgrid[0:h, 0:w]
        outer = np.hypot((xs - w / 2) / (w / 2), (ys - h / 2) / (h / 2)) > 0.7  # where the lens bends most
        edges.append(relative[good & outer])
    return prior, np.concatenate(errors), np.concatenate(edges)


def test_depth_prior_on_a_distorted_camera_is_the_depth_of_the_ray_through_each_pixel(tmp_path):
    """The given backend's depth at photo pixel (u, v), on a tilted plane seen through a strong lens,
    matches the true z-depth of the ray through (u, v) as well in the corners as in the centre; the same
    photos treated as pinholes do not."""
    truths = _render_tilted_plane(tmp_path / "scene", "opencv", STRONG_OPENCV)
    prior, errors, edges = _given_prior_depth_errors(tmp_path / "scene", truths, "use")
    assert prior.lens_models == ["opencv"] * 3
    np.testing.assert_allclose(prior.distortion, np.tile(STRONG_OPENCV, (3, 1)))
    assert len(edges) > 2000
    assert np.median(errors) < 0.01 and np.median(edges) < 0.015, (np.median(errors), np.median(edges))
    _, _, pinhole_edges = _given_prior_depth_errors(tmp_path / "scene", truths, "ignore")
    assert np.median(pinhole_edges) > 2 * np.median(edges)


# ----------------------------------------------------------------------------------------- export


@pytest.mark.parametrize("model, coefficients", [("opencv", OPENCV), ("opencv", STRONG_OPENCV), ("fisheye", FISHEYE)])
def test_distortion_survives_export_and_reimport(tmp_path, model, coefficients):
    """sparsepose-export's COLMAP model and transforms.json read back (here and by nerfstudio's own
    colmap parser) to the lens that went in."""
    from nerfstudio.data.utils.colmap_parsing_utils import read_cameras_text

    from sparsepose_method.cameras import PosedViews
    from sparsepose_method.data.scene_readers import read_colmap, read_nerfstudio_transforms
    from sparsepose_method.export.cameras import write_colmap_text, write_transforms_json

    names = _write_images(tmp_path / "images", 3)
    views = PosedViews.from_lists(
        names, [tmp_path / "images" / n for n in names], [K] * 3, list(_orbit_c2w(3)), [(WIDTH, HEIGHT)] * 3,
        "test", lens_models=[model] * 3, distortion=np.tile(coefficients, (3, 1)),
    )
    model_dir = tmp_path / "export" / "colmap" / "sparse" / "0"
    model_dir.mkdir(parents=True)
    write_colmap_text(views, model_dir)
    write_transforms_json(views, tmp_path / "export" / "transforms.json", tmp_path / "export")
    for back in (read_colmap(tmp_path, model_dir=model_dir, images_dir=tmp_path / "images"),
                 read_nerfstudio_transforms(tmp_path / "export")):
        assert back.lens_models == [model] * 3
        np.testing.assert_allclose(back.distortion, views.distortion, atol=1e-12)
        np.testing.assert_allclose(back.intrinsics, views.intrinsics, atol=1e-9)
        np.testing.assert_allclose(back.cam_to_world, views.cam_to_world, atol=1e-9)
    expected = {"opencv": "FULL_OPENCV" if coefficients[2] else "OPENCV", "fisheye": "OPENCV_FISHEYE"}[model]
    assert {c.model for c in read_cameras_text(model_dir / "cameras.txt").values()} == {expected}


def test_run_cameras_keep_their_lens_for_export():
    """What a trained run's cameras hold (nerfstudio distortion_params and camera types) maps back to lenses."""
    import torch
    from nerfstudio.cameras.cameras import Cameras, CameraType

    from sparsepose_method.export.run import lenses_of

    cameras = Cameras(
        camera_to_worlds=torch.eye(4)[:3].expand(3, 3, 4), fx=150.0, fy=150.0, cx=80.0, cy=60.0, width=WIDTH,
        height=HEIGHT, distortion_params=torch.from_numpy(np.stack([OPENCV, FISHEYE, np.zeros(6)])).float(),
        camera_type=torch.tensor([[CameraType.PERSPECTIVE.value], [CameraType.FISHEYE.value], [CameraType.PERSPECTIVE.value]]),
    )
    models, coefficients = lenses_of(cameras)
    assert models == ["opencv", "fisheye", "pinhole"]
    np.testing.assert_allclose(coefficients[:2], [OPENCV, FISHEYE], atol=1e-7)


# ------------------------------------------------------------------------------ z-depth along rays


def test_fisheye_rays_turn_z_depth_into_the_right_ray_distance(tmp_path):
    """Near/far bounds and depth priors are z-depths: through a fisheye ray the model must walk
    z / cos(theta), not z (nerfstudio's fisheye rays carry a norm of 1)."""
    import torch

    from sparsepose_method.model.model import PriorNearFarCollider

    _write_transforms(tmp_path, "OPENCV_FISHEYE", FISHEYE)
    cameras = _dataparser_cameras(tmp_path).cameras
    assert "optical_axis" in cameras.metadata
    coords = torch.tensor([[0.5, 0.5], [60.0, 80.0], [119.5, 159.5], [5.0, 150.0]])
    bundle = cameras.generate_rays(camera_indices=torch.full((4, 1), 2), coords=coords)
    bundle = PriorNearFarCollider(torch.tensor([0.1, 10.0])).set_nears_and_fars(bundle)
    c2w = cameras.camera_to_worlds[2]
    for distance, z_bound in ((bundle.nears, bundle.metadata["near_far"][:, :1]), (bundle.fars, bundle.metadata["near_far"][:, 1:])):
        points = bundle.origins + bundle.directions * distance
        z = ((points - c2w[:, 3]) @ -c2w[:, 2])[:, None]  # OpenGL: the camera looks along -z
        torch.testing.assert_close(z, z_bound, rtol=1e-4, atol=1e-6)


def test_axial_norm_is_nerfstudios_norm_for_perspective_rays(tmp_path):
    import torch

    from sparsepose_method.model.losses import axial_directions_norm

    _write_transforms(tmp_path, "OPENCV", STRONG_OPENCV)
    cameras = _dataparser_cameras(tmp_path).cameras
    assert "optical_axis" not in cameras.metadata  # perspective sets keep nerfstudio's own norms
    coords = torch.tensor([[0.5, 0.5], [60.0, 80.0], [119.5, 159.5]])
    bundle = cameras.generate_rays(camera_indices=torch.full((3, 1), 1), coords=coords)
    axis = -cameras.camera_to_worlds[1, :, 2].expand(3, 3)
    torch.testing.assert_close(axial_directions_norm(bundle.directions, axis), bundle.metadata["directions_norm"], rtol=1e-5, atol=1e-6)


def test_distorted_run_trains_renders_and_exports_its_lens(tmp_path):
    """A run on a distorted dataset: trains, ns-render renders it, and sparsepose-export's cameras carry
    the lens into files that nerfstudio's own dataparser reads (what ns-train nerfacto --data EXPORT uses)."""
    from conftest import tiny_trainer_config, train
    from nerfstudio.data.dataparsers.nerfstudio_dataparser import NerfstudioDataParserConfig
    from test_render_exports import ns_render, sparsepose_export

    scene = tmp_path / "scene"
    _render_tilted_plane(scene, "opencv", STRONG_OPENCV, count=5)
    config = tiny_trainer_config(scene, tmp_path / "runs", steps=10, train_views=("0", "2", "4"), test_views=(1, 3))
    trainer = train(config)
    cameras = trainer.pipeline.datamanager.train_dataset.cameras
    np.testing.assert_allclose(cameras.distortion_params.numpy(), np.tile(STRONG_OPENCV, (3, 1)), atol=1e-7)
    config_path = config.get_base_dir() / "config.yml"
    ns_render("interpolate", "--load-config", config_path, "--pose-source", "eval", "--interpolation-steps", "1",
              "--output-path", tmp_path / "frames", "--output-format", "images", "--downscale-factor", 2)
    assert len(list((tmp_path / "frames").glob("*.jpg")) + list((tmp_path / "frames").glob("*.png"))) >= 1
    # ns-eval evaluates the held-out views through the same cameras.
    from nerfstudio.scripts.eval import ComputePSNR

    ComputePSNR(load_config=config_path, output_path=tmp_path / "eval.json").main()
    assert np.isfinite(json.loads((tmp_path / "eval.json").read_text())["results"]["psnr"])
    export = tmp_path / "export"
    sparsepose_export("cameras", "--load-config", config_path, "--output-dir", export)
    for views in (_read(export), _read_colmap_export(export, scene)):
        assert views.lens_models == ["opencv"] * 5
        np.testing.assert_allclose(views.distortion, np.tile(STRONG_OPENCV, (5, 1)), atol=1e-6)
    outputs = NerfstudioDataParserConfig(data=export, eval_mode="all", load_3D_points=False).setup().get_dataparser_outputs("train")
    np.testing.assert_allclose(outputs.cameras.distortion_params.numpy(), np.tile(STRONG_OPENCV, (5, 1)), atol=1e-6)


def _read_colmap_export(export: Path, scene: Path):
    from sparsepose_method.data.scene_readers import read_colmap

    return read_colmap(export, model_dir=export / "colmap" / "sparse" / "0", images_dir=scene / "images")
