"""The classical front end's radial lens term (:mod:`sparsepose_method.frontend.radial`): the
likelihood-ratio rule alone, then bundle adjustment on synthetic views seen through a known lens."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sparsepose_method.frontend.colmap_model import radial_reprojection_errors
from sparsepose_method.frontend.radial import RadialSettings, estimate_radial, likelihood_ratio
from sparsepose_method.frontend.sfm import SparseModel

SIZE = (640, 480)
FOCAL = 520.0


def test_likelihood_ratio_scales_the_cost_drop_by_the_noise():
    # 1000 observations (2000 residuals), 100 parameters: sigma^2 = 2 * 950 / 1900 = 1.
    assert likelihood_ratio(960.0, 950.0, 1000, 100) == pytest.approx(20.0)
    assert likelihood_ratio(950.0, 960.0, 1000, 100) == 0.0  # no improvement
    assert likelihood_ratio(10.0, 5.0, 10, 30) == 0.0  # fewer residuals than parameters


def _views_through_lens(k1: float, noise_px: float = 0.3, seed: int = 0) -> SparseModel:
    """Three cameras 12 degrees apart around 400 points at depth 4-6, observed through ``k1``."""
    rng = np.random.default_rng(seed)
    points = np.c_[rng.uniform(-2.2, 2.2, (400, 2)), rng.uniform(4.0, 6.0, 400)]
    intrinsics = np.tile(np.array([[FOCAL, 0, SIZE[0] / 2], [0, FOCAL, SIZE[1] / 2], [0, 0, 1.0]]), (3, 1, 1))
    cam_to_world, observed = [], []
    for angle in (-12.0, 0.0, 12.0):
        rot = Rotation.from_euler("y", angle, degrees=True).as_matrix()
        centre = np.array([0.0, 0.0, 5.0]) - rot @ np.array([0.0, 0.0, 5.0])
        c2w = np.eye(4)
        c2w[:3, :3], c2w[:3, 3] = rot, centre
        cam_to_world.append(c2w)
        cam = (points - centre) @ rot  # world -> camera: R^T (X - C)
        u = cam[:, :2] / cam[:, 2:3]
        u = u * (1 + k1 * (u**2).sum(axis=1, keepdims=True))
        observed.append(u * FOCAL + np.array(SIZE) / 2 + rng.normal(0, noise_px, (len(points), 2)))
    # Points every view sees (bundle adjustment needs tracks of two or more).
    seen = np.all([((px >= 0) & (px < np.array(SIZE))).all(axis=1) for px in observed], axis=0)
    points = points[seen]
    n = len(points)
    obs_point = np.tile(np.arange(n), 3)
    obs_view = np.repeat(np.arange(3), n)
    obs_uv = np.concatenate([px[seen] for px in observed])
    return SparseModel(intrinsics, np.array(cam_to_world), np.ones(3, dtype=bool), points.copy(),
                       obs_point, obs_view, obs_uv, focal_relative=FOCAL / SIZE[0])


def test_radial_errors_vanish_through_the_true_lens():
    model = _views_through_lens(0.08, noise_px=0.0)
    assert radial_reprojection_errors(model, 0.08).max() < 1e-6
    assert radial_reprojection_errors(model, 0.0).max() > 5.0  # a pinhole misses the corners by pixels


def test_a_lens_the_views_pin_is_kept_with_its_coefficient():
    model = _views_through_lens(0.08)
    sizes = np.tile(SIZE, (3, 1))
    result = estimate_radial(model, sizes, refine_focal=False)
    assert result["kept"], result["why"]
    assert result["k1"] == pytest.approx(0.08, abs=0.02)  # three views at 0.3 px noise: 0.068
    assert result["model"].reprojection_error_px < 0.6


def test_a_pinhole_gets_no_lens_term_and_the_setting_turns_it_off():
    sizes = np.tile(SIZE, (3, 1))
    model = _views_through_lens(0.0)
    result = estimate_radial(model, sizes, refine_focal=True)
    assert not result["kept"] and result["model"] is model
    assert "not pinned" in result["why"]
    off = estimate_radial(_views_through_lens(0.08), sizes, refine_focal=False, settings=RadialSettings(enabled=False))
    assert not off["kept"] and off["k1"] == 0.0


def test_a_coefficient_no_lens_has_is_dropped():
    sizes = np.tile(SIZE, (3, 1))
    result = estimate_radial(_views_through_lens(0.08), sizes, refine_focal=False, settings=RadialSettings(max_abs_k1=0.02))
    assert not result["kept"] and "beyond a real lens" in result["why"]


def test_two_views_are_not_estimated():
    model = _views_through_lens(0.08)
    model.registered[2] = False
    result = estimate_radial(model, np.tile(SIZE, (3, 1)), refine_focal=False)
    assert not result["kept"] and "not estimated" in result["why"]


def test_a_kept_radial_term_goes_into_the_prior_and_back(tmp_path):
    """fox's six views spread over the calibration set's span (instant-ngp's fox: an OpenCV lens): the
    matches pin a radial term, and the prior carries it per view (lens ``opencv``, ``k1`` first in
    nerfstudio's order), through save and load, with depth on the photos' own pixels."""
    from sparsepose_method.eval.splits import all_views
    from sparsepose_method.frontend.api import FrontendSettings, estimate_prior
    from sparsepose_method.frontend.dense import DenseSettings
    from sparsepose_method.frontend.scene_prior import load_prior, save_prior

    from conftest import SHARED_DATA

    views = all_views("fox", SHARED_DATA)
    names = ["0001.jpg", "0004.jpg", "0007.jpg", "0012.jpg", "0017.jpg", "0021.jpg"]  # the calibration set's fox/six
    paths = [views.image_paths[views.index_of(n)] for n in names]
    settings = FrontendSettings(backend="classical", dense=DenseSettings(max_side=64, num_depths=8))
    prior = estimate_prior(paths, settings, progress=None)
    radial = prior.quality["radial"]
    assert radial["kept"], radial["why"]
    assert prior.lens_models == ["opencv"] * 6
    np.testing.assert_allclose(prior.distortion[:, 0], radial["k1"], atol=1e-5)  # quality rounds to 5 decimals
    assert not prior.distortion[:, 1:].any()
    assert prior.depths[0].shape[:2] == tuple(prior.image_sizes()[0][::-1])  # on the photos' own pixels
    save_prior(prior, tmp_path / "prior")
    again = load_prior(tmp_path / "prior")
    assert again.lens_models == prior.lens_models
    np.testing.assert_allclose(again.distortion, prior.distortion)
