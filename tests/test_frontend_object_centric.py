"""Object-centric pose fallback: silhouettes, orbit cameras, tangency/coherence scores, search, real scenes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sparsepose_method.eval.pose_metrics import pose_metrics, relative_pose_errors
from sparsepose_method.data.scene_readers import read_posed_views
from sparsepose_method.eval.splits import SCENE_FOLDERS, standard_split
from sparsepose_method.frontend.object_centric import (
    FeatureConstraint,
    ObjectCentricSettings,
    OrbitHypotheses,
    SilhouetteSet,
    camera_orbit_parameters,
    estimate_orbit_poses,
    foreground_silhouette,
    fundamental_tangency_error,
    orbit_cameras,
    otsu_threshold,
    relative_pose_at_focal,
    sampson_errors,
    silhouette_coherence,
    tangency_errors,
    visual_hull_points,
)

from conftest import SHARED_DATA


@pytest.fixture(scope="module")
def fern_split():
    return standard_split("fern", SHARED_DATA)

# A toy made of three ellipsoids (body, raised arm, head): no symmetry an orbit could hide behind.
ELLIPSOIDS = [
    (np.array([0.0, 0.0, 0.0]), np.array([0.45, 0.25, 0.2])),
    (np.array([0.35, 0.1, 0.3]), np.array([0.1, 0.1, 0.35])),
    (np.array([-0.3, -0.05, 0.25]), np.array([0.15, 0.15, 0.15])),
]
SIZE = (160, 120)
FOCAL = 1.6 * 160


def render_silhouettes(cam_to_world: np.ndarray, focal: float = FOCAL, size=SIZE) -> list:
    """Exact silhouettes of :data:`ELLIPSOIDS` (ray-ellipsoid intersection per pixel)."""
    width, height = size
    xs, ys = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    rays_cam = np.stack([(xs - width / 2) / focal, (ys - height / 2) / focal, np.ones_like(xs)], -1)
    masks = []
    for c2w in cam_to_world:
        d = rays_cam @ c2w[:3, :3].T
        o = c2w[:3, 3]
        hit = np.zeros((height, width), dtype=bool)
        for centre, axes in ELLIPSOIDS:
            oo, dd = (o - centre) / axes, d / axes
            a = (dd * dd).sum(-1)
            b = 2 * (dd * oo).sum(-1)
            c = (oo * oo).sum() - 1
            hit |= b * b - 4 * a * c >= 0
        masks.append(hit)
    return masks


def toy_cameras(azimuth_deg, elevation_deg, distance=3.0) -> np.ndarray:
    return orbit_cameras(torch.tensor(np.radians(azimuth_deg)), torch.tensor(np.radians(elevation_deg)), 0.0, distance).numpy()


# ---------------------------------------------------------------------------------------- silhouettes


def test_otsu_threshold_splits_two_modes_and_handles_constants():
    rng = np.random.default_rng(0)
    values = np.concatenate([rng.normal(10, 1, 500), rng.normal(50, 2, 300)])
    t = otsu_threshold(values)
    assert values[:500].max() < t < values[500:].min()
    assert 20 < t < 40  # the middle of the empty gap, not its edge
    assert otsu_threshold(np.full(10, 3.0)) == 3.0


def test_foreground_silhouette_of_an_object_on_a_plain_background():
    img = np.full((120, 160, 3), 12, np.uint8)
    yy, xx = np.mgrid[:120, :160]
    disc = (yy - 60) ** 2 + (xx - 80) ** 2 < 30**2
    img[disc] = (200, 180, 90)
    img[58:62, 78:82] = 12  # a dark fleck inside the object is a hole that gets filled
    sil = foreground_silhouette(img)
    assert sil.usable and sil.border_fraction == 0.0
    assert (sil.mask == disc).mean() > 0.99
    # The alpha channel wins over colours (white objects on white renders).
    alpha = np.where(disc, 255, 0).astype(np.uint8)
    assert (foreground_silhouette(np.full_like(img, 255), alpha).mask == disc).mean() > 0.99


def test_cluttered_or_empty_images_are_not_usable_silhouettes(fern_dir):
    from sparsepose_method.frontend.images import load_rgb

    assert not foreground_silhouette(load_rgb(fern_dir / "images_8" / "image001.png")).usable
    empty = foreground_silhouette(np.full((40, 50, 3), 7, np.uint8))
    assert not empty.usable and not empty.mask.any()
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        foreground_silhouette(np.zeros((4, 4)))


# ------------------------------------------------------------------------------------------- cameras


def test_silhouette_hull_is_the_hull_of_every_pixel_square():
    """Built from the first and last pixel of each row, the hull is the one of all pixels' corners."""
    from scipy.spatial import ConvexHull

    rng = np.random.default_rng(5)
    yy, xx = np.mgrid[:90, :120]
    mask = ((xx - 50) ** 2 / 900 + (yy - 40) ** 2 / 400 < 1) | ((xx - 85) ** 2 + (yy - 65) ** 2 < 120)  # two blobs
    mask &= rng.random(mask.shape) > 0.2  # ragged, with holes
    mask[40:45, 10:12] = True
    masks = [mask, mask[::-1], mask[:, ::-1]]
    sils = SilhouetteSet.from_masks(masks)
    for hull, m in zip(sils.hulls, masks):
        ys, xs = np.nonzero(m)
        corners = np.concatenate([np.stack([xs + dx, ys + dy], 1) for dx in (0.0, 1.0) for dy in (0.0, 1.0)])
        expected = corners[ConvexHull(corners).vertices]
        assert sorted(map(tuple, hull)) == sorted(map(tuple, expected))


def test_orbit_cameras_look_at_the_origin_upright():
    c2w = orbit_cameras(torch.tensor([0.3, 2.0, -1.0]), torch.tensor([0.1, 0.7, -0.4]), 0.0, 2.5).numpy()
    for m in c2w:
        r = m[:3, :3]
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)
        origin_cam = np.linalg.inv(m) @ np.array([0, 0, 0, 1.0])
        np.testing.assert_allclose(origin_cam[:3], [0, 0, 2.5], atol=1e-12)  # on the optical axis
        up_cam = r.T @ np.array([0, 0, 1.0])
        assert abs(up_cam[0]) < 1e-12 and up_cam[1] < 0  # world up is image up (y down), no roll


def test_orbit_parameters_invert_orbit_cameras_including_tilt():
    az, el, roll = torch.tensor([[0.0, 2.1, -2.5]]), torch.tensor([[0.2, 0.9, -0.3]]), torch.tensor([[0.05, -0.02, 1.5]])
    tilt = torch.tensor([[[0.01, -0.02], [0.0, 0.03], [-0.01, 0.0]]], dtype=torch.float64)
    log_d = torch.tensor([[0.0, 0.1, -0.05]], dtype=torch.float64)
    hyp = OrbitHypotheses(az, el, roll, tilt, log_d, torch.zeros(1, dtype=torch.float64))
    cams = hyp.cameras().numpy()[0]
    params, frame = camera_orbit_parameters(cams, np.array([0, 0, 1.0]))
    np.testing.assert_allclose(frame @ frame.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(params[:, 1], el[0].numpy(), atol=1e-9)
    np.testing.assert_allclose(params[:, 2], roll[0].numpy(), atol=1e-9)
    np.testing.assert_allclose(params[:, 3:5], tilt[0].numpy(), atol=1e-9)
    np.testing.assert_allclose(params[:, 5], log_d[0].numpy(), atol=1e-9)
    azimuth_steps = np.diff(params[:, 0])  # the frame's x axis is arbitrary, azimuth differences are not
    np.testing.assert_allclose(np.angle(np.exp(1j * (azimuth_steps - np.diff(az[0].numpy())))), 0.0, atol=1e-9)


# ------------------------------------------------------------------------------------------- scores


@pytest.fixture(scope="module")
def toy_views():
    c2w = toy_cameras([0.0, 125.0, -110.0], [15.0, 50.0, 5.0])
    return c2w, SilhouetteSet.from_masks(render_silhouettes(c2w), long_side=128)


def test_tangency_and_coherence_prefer_the_true_cameras(toy_views):
    c2w, sils = toy_views
    truth = torch.as_tensor(c2w)[None]
    wrong = torch.as_tensor(toy_cameras([0.0, 135.0, -110.0], [15.0, 40.0, 5.0]))[None]
    focal = torch.tensor([FOCAL], dtype=torch.float64)
    tan_true, tan_wrong = tangency_errors(sils, truth, focal), tangency_errors(sils, wrong, focal)
    assert tan_true.shape == (1, 3)
    assert tan_true.max() < 0.01  # within 1.6 px of the exact frontier points at 160 px
    assert tan_wrong.mean() > 2 * tan_true.mean()
    coh_true = silhouette_coherence(sils, truth, focal, radius=1.0)
    coh_wrong = silhouette_coherence(sils, wrong, focal, radius=1.0)
    assert coh_true.shape == (1, 3) and coh_true.min() > 0.97
    assert coh_wrong.mean() < coh_true.mean() - 0.01


def test_fundamental_tangency_rejects_a_pair_geometry_that_contradicts_the_outlines(toy_views):
    from sparsepose_method.frontend.features import fundamental_from_poses

    c2w, sils = toy_views
    k = np.array([[FOCAL, 0, SIZE[0] / 2], [0, FOCAL, SIZE[1] / 2], [0, 0, 1.0]])
    w2c = np.linalg.inv(c2w)
    right = fundamental_from_poses(k, w2c[0], k, w2c[1])
    wrong_w2c = np.linalg.inv(toy_cameras([0.0, 100.0], [15.0, 30.0]))
    wrong = fundamental_from_poses(k, wrong_w2c[0], k, wrong_w2c[1])
    assert fundamental_tangency_error(right, sils, 0, 1) < 0.01
    assert fundamental_tangency_error(5.0 * right, sils, 0, 1) == pytest.approx(fundamental_tangency_error(right, sils, 0, 1))
    assert fundamental_tangency_error(wrong, sils, 0, 1) > 3 * fundamental_tangency_error(right, sils, 0, 1)


def test_tangency_from_cameras_equals_tangency_under_their_pixel_fundamental_matrix(toy_views):
    """tangency_errors works in normalized camera coordinates with the pixel focal as homogeneous weight;
    fundamental_tangency_error in pixels under F = K^-T E K^-1: the two must agree, at any focal."""
    from sparsepose_method.frontend.features import fundamental_from_poses

    _, sils = toy_views
    c2w = toy_cameras([0.0, 70.0, -60.0], [10.0, 35.0, -5.0])
    w2c = np.linalg.inv(c2w)
    for focal in (0.8 * FOCAL, FOCAL, 2.5 * FOCAL):
        k = np.array([[focal, 0, SIZE[0] / 2], [0, focal, SIZE[1] / 2], [0, 0, 1.0]])
        errors = tangency_errors(sils, torch.as_tensor(c2w)[None], torch.tensor([focal], dtype=torch.float64))[0]
        for p, (i, j) in enumerate([(0, 1), (0, 2), (1, 2)]):
            fmat = fundamental_from_poses(k, w2c[i], k, w2c[j])
            assert float(errors[p]) == pytest.approx(fundamental_tangency_error(fmat, sils, i, j), rel=1e-9, abs=1e-12)


def test_grid_keeps_the_cells_an_exhaustive_ranking_keeps(toy_views):
    """The grid takes each chunk's best cells from its rows of smallest minimum (a bound, not a
    heuristic): the same cells as ranking every cell of every chunk."""
    from sparsepose_method.frontend.object_centric import _grid_triple, _tangency_of, _pair_geometry

    _, sils = toy_views
    settings = ObjectCentricSettings(grid_step_deg=20.0, focal_starts=(1.2,), grid_keep=40, workers=0)
    found = _grid_triple(sils, settings, None)
    step, (lo, hi) = np.radians(settings.grid_step_deg), np.radians(settings.elevation_range_deg)
    els = torch.arange(lo, hi + 1e-9, step, dtype=torch.float64)
    azs = torch.arange(0.0, 2 * np.pi - 1e-9, step, dtype=torch.float64)
    n_el, n_az, longer = len(els), len(azs), float(max(SIZE))
    hulls = [torch.as_tensor(h - np.asarray(SIZE) / 2.0, dtype=torch.float32) for h in sils.hulls]
    per_chunk = settings.grid_keep // n_el
    kept = []  # (cost, roll, e0, e1, e2, a1, a2) of every chunk's best cells, every cell scored
    for roll in (0.0, np.pi / 2, np.pi, -np.pi / 2):
        e = torch.cartesian_prod(torch.arange(n_el), torch.arange(n_el), torch.arange(n_el), torch.arange(n_az), torch.arange(n_az))
        az = torch.stack([torch.zeros(len(e), dtype=torch.float64), azs[e[:, 3]], azs[e[:, 4]]], 1)
        cams = orbit_cameras(az, els[e[:, :3]], roll, 1.0)
        geometry = tuple(g.float() if g.is_floating_point() else g for g in _pair_geometry(cams, [0, 0, 1], [1, 2, 2]))
        focal = torch.full((len(e),), 1.2 * longer, dtype=torch.float32)
        total = _tangency_of(geometry, focal, hulls, [(0, 1), (0, 2), (1, 2)], longer, 0.05).sum(dim=1)
        for e0 in range(n_el):
            rows = torch.nonzero(e[:, 0] == e0)[:, 0]
            best = rows[torch.topk(total[rows], per_chunk, largest=False).indices]
            kept += [(float(total[k]), round(roll, 6), *e[k].tolist()) for k in best]
    kept.sort()
    expected = {r[1:] for r in kept[: settings.grid_keep]}
    boundary = kept[settings.grid_keep - 1][0]
    cost_of = {r[1:]: r[0] for r in kept}
    got = set()
    for b in range(len(found.log_focal)):
        idx = [int(torch.argmin((els - found.elevation[b, v]).abs())) for v in range(3)]
        a1, a2 = (int(torch.argmin(((azs - found.azimuth[b, v] + np.pi) % (2 * np.pi) - np.pi).abs())) for v in (1, 2))
        got.add((round(float(found.roll[b, 0]), 6), *idx, a1, a2))
    assert len(got) == settings.grid_keep
    # The same cells, but for ties at the last place (the sums are float32, added in another order).
    assert all(abs(cost_of.get(cell, np.inf) - boundary) < 1e-6 for cell in got ^ expected), got ^ expected


def test_the_coherence_screen_keeps_cameras_a_grid_step_off_the_truth(toy_views):
    """Near the truth tangency is sharp: cameras 1.5 degrees off in every angle rank 244th of the grid's
    300 best cells by tangency alone on the toy, 86th with the coarse coherence (measured). The screen
    keeps them among 150 only thanks to the coherence; with no more hypotheses than it keeps, it keeps
    them all in order."""
    import dataclasses

    from sparsepose_method.frontend.object_centric import _grid_triple, _screen_by_coherence

    c2w, sils = toy_views
    params, _ = camera_orbit_parameters(c2w, np.array([0, 0, 1.0]))
    # Against the grid's best cells by tangency (which three outlines cannot tell apart from the truth).
    settings = ObjectCentricSettings(workers=0)
    grid = _grid_triple(sils, dataclasses.replace(settings, grid_keep=300), None)
    off = np.radians(1.5)
    near = OrbitHypotheses(torch.tensor(params[None, :, 0] - params[0, 0] + off), torch.tensor(params[None, :, 1] - off),
                           torch.zeros(1, 3, dtype=torch.float64), torch.zeros(1, 3, 2, dtype=torch.float64),
                           torch.zeros(1, 3, dtype=torch.float64), torch.tensor([np.log(FOCAL / max(SIZE))]))
    near.azimuth[:, 0] = 0.0
    hyp = OrbitHypotheses.cat([grid, near])
    def kept_near(weight: float) -> bool:
        kept = _screen_by_coherence(hyp, sils, (), dataclasses.replace(settings, screen_weight=weight), 150)
        assert len(kept.log_focal) == 150
        return any(torch.equal(a, near.azimuth[0]) for a in kept.azimuth)

    assert kept_near(settings.screen_weight)
    assert not kept_near(0.0)
    few = hyp.select(slice(0, 5))
    assert torch.equal(_screen_by_coherence(few, sils, (), settings, 10).azimuth, few.azimuth)


def test_tangency_is_neutral_for_coincident_cameras(toy_views):
    _, sils = toy_views
    same = torch.as_tensor(toy_cameras([0.0, 0.0, 0.0], [15.0, 15.0, 15.0]))[None]
    err = tangency_errors(sils, same, torch.tensor([FOCAL], dtype=torch.float64), cap=0.05)
    np.testing.assert_allclose(err.numpy(), 0.025)


def test_visual_hull_contains_the_object(toy_views):
    c2w, sils = toy_views
    pts = visual_hull_points(sils, c2w, FOCAL, radius=0.8, resolution=32)
    assert len(pts) > 50
    for centre, _ in ELLIPSOIDS:  # the ellipsoid centres are inside the hull's extent
        assert (np.abs(pts - centre).max(axis=1) < 0.06).any()


def test_sampson_error_is_zero_for_exact_correspondences_and_pose_from_matches():
    rng = np.random.default_rng(1)
    c2w = toy_cameras([0.0, 40.0], [10.0, 20.0])
    pts = rng.uniform(-0.4, 0.4, (60, 3))
    w2c = np.linalg.inv(c2w)
    k = np.array([[FOCAL, 0, SIZE[0] / 2], [0, FOCAL, SIZE[1] / 2], [0, 0, 1.0]])
    uv = []
    for m in w2c:
        cam = pts @ m[:3, :3].T + m[:3, 3]
        uv.append(cam[:, :2] / cam[:, 2:] * FOCAL + k[:2, 2])
    fc = FeatureConstraint(0, 1, uv[0], uv[1])
    err = sampson_errors(fc, torch.as_tensor(c2w)[None], torch.tensor([FOCAL], dtype=torch.float64), SIZE, cap=0.02)
    assert float(err) < 1e-9
    rel = relative_pose_at_focal(uv[0], uv[1], FOCAL, SIZE)
    truth = w2c[1] @ c2w[0]
    angle = np.degrees(np.arccos(np.clip((np.trace(rel[:3, :3].T @ truth[:3, :3]) - 1) / 2, -1, 1)))
    assert angle < 0.1
    t_true = truth[:3, 3] / np.linalg.norm(truth[:3, 3])
    assert rel[:3, 3] @ t_true > 0.999


def test_search_finds_a_hypothesis_at_least_as_consistent_as_the_truth(toy_views):
    """The optimizer's job: reach a score no worse than the true cameras'. (Smooth blobs seen from
    three views are genuinely ambiguous -- wrong cameras can explain them as well -- so pose
    accuracy is tested on the real scenes below, not here.)"""
    c2w, sils = toy_views
    settings = ObjectCentricSettings(grid_keep=300)
    est = estimate_orbit_poses(sils, settings)
    params, _ = camera_orbit_parameters(c2w, np.array([0, 0, 1.0]))
    truth = OrbitHypotheses(
        torch.tensor(params[None, :, 0] - params[0, 0]), torch.tensor(params[None, :, 1]), torch.tensor(params[None, :, 2]),
        torch.tensor(params[None, :, 3:5]), torch.tensor(params[None, :, 5] - params[0, 5]),
        torch.tensor([np.log(FOCAL / max(SIZE))]),
    )
    from sparsepose_method.frontend.object_centric import _fast_cost, _hypotheses_radius

    radius = _hypotheses_radius(sils, truth)
    coh = silhouette_coherence(sils, truth.cameras(), truth.focal_px(max(SIZE)), radius).mean()
    truth_score = float(_fast_cost(truth, sils, max(SIZE), [], settings)[0] + settings.coherence_weight * (1 - coh))
    assert min(est.details["final_scores"]) <= truth_score
    assert est.coherence.min() > 0.97 and est.tangency < 0.005
    assert est.cam_to_world.shape == (3, 4, 4) and np.isfinite(est.cam_to_world).all()
    assert 0.5 * FOCAL < est.focal_px < 2.0 * FOCAL


def test_four_silhouettes_pin_the_toy_cameras_down():
    """A fourth view (placed around the best triples by its own grid) removes the ambiguity: with every
    seed the cameras are those of the true basin (measured, seeds 0-2: worst pair rotation error
    3.3-7.0 degrees, against 20 degrees and more for the wrong camera sets three views allow; the
    previous, longer search gave 4.4-6.4)."""
    c2w = toy_cameras([0.0, 125.0, -110.0, 40.0], [15.0, 50.0, 5.0, 30.0])
    sils = SilhouetteSet.from_masks(render_silhouettes(c2w), long_side=128)
    for seed in (0, 1, 2):
        est = estimate_orbit_poses(sils, ObjectCentricSettings(grid_keep=300, seed=seed))
        m = pose_metrics(est.cam_to_world, c2w)
        assert max(m["pair_rotation_deg"]) < 10.0 and max(m["pair_translation_deg"]) < 6.0, (seed, m["pair_rotation_deg"])


def test_the_search_gives_the_same_cameras_with_and_without_forked_workers(toy_views):
    """The batched costs split between processes; each hypothesis' cost depends on it alone."""
    _, sils = toy_views
    alone = estimate_orbit_poses(sils, ObjectCentricSettings(grid_keep=120, climb_iterations=30, refine_iterations=20, workers=0))
    shared = estimate_orbit_poses(sils, ObjectCentricSettings(grid_keep=120, climb_iterations=30, refine_iterations=20, workers=2))
    assert np.array_equal(alone.cam_to_world, shared.cam_to_world) and alone.focal_px == shared.focal_px
    assert np.array_equal(alone.coherence, shared.coherence) and alone.details["final_scores"] == shared.details["final_scores"]


def test_fallback_skips_photos_without_a_clean_object_silhouette(fern_split):
    from sparsepose_method.frontend.features import extract_sift, match_all_pairs
    from sparsepose_method.frontend.images import load_rgb, to_gray
    from sparsepose_method.frontend.object_centric import register_object_centric

    images = [load_rgb(p) for p in fern_split.image_paths]
    feats = extract_sift([to_gray(i) for i in images], 2000)
    result, message = register_object_centric(fern_split.image_paths, images, feats, match_all_pairs(feats))
    assert result is None
    assert "no clean object silhouette" in message and fern_split.image_paths[0].name in message


def test_search_needs_three_views(toy_views):
    _, sils = toy_views
    with pytest.raises(ValueError, match="at least 3"):
        estimate_orbit_poses(sils.subset([0, 1]))


def test_ranking_by_coherence_scores_few_hypotheses_and_keeps_what_scoring_all_keeps():
    """The coherence ranking scores hypotheses lazily, in order of their tangency cost, and stops when no
    unscored one can enter the best distinct ones: the same kept indices as scoring every hypothesis."""
    from scipy.spatial.transform import Rotation

    from sparsepose_method.frontend.object_centric import _distinct_best, _rank_by_coherence

    rng = np.random.default_rng(0)
    for trial in range(20):
        b = int(rng.integers(8, 300))
        cams = torch.eye(4).repeat(b, 3, 1, 1)
        cams[:, 1, :3, :3] = torch.as_tensor(Rotation.random(b, random_state=trial).as_matrix(), dtype=torch.float32)
        fast = torch.as_tensor(rng.uniform(0.0, 0.01, b), dtype=torch.float32)
        coherence = torch.as_tensor(rng.uniform(0.0, 1.0, b), dtype=torch.float32)
        weight = [0.0, 0.002, 0.05][trial % 3]
        scored = []

        def score(idx):
            scored.append(len(idx))
            return fast[idx] + weight * (1 - coherence[idx])

        everything = _distinct_best(fast + weight * (1 - coherence), cams, 6)
        assert _rank_by_coherence(fast, score, cams, 6, chunk=16) == everything
        if weight <= 0.002 and b > 64:
            assert sum(scored) < b  # a small coherence weight leaves most hypotheses unscored


def test_a_negative_coherence_weight_is_refused(toy_views):
    _, sils = toy_views
    with pytest.raises(ValueError, match="coherence_weight"):
        estimate_orbit_poses(sils, ObjectCentricSettings(coherence_weight=-0.1))


# --------------------------------------------------------------------------------------- real scenes


def _max_errors(prior, split):
    rel = relative_pose_errors(prior.cam_to_world, split.cam_to_world)
    return rel["rotation_deg"].max(), rel["translation_deg"].max()


@pytest.mark.slow
def test_classical_registers_lego_from_silhouettes():
    """r_5, r_50, r_95 (45-90 degrees apart): no feature pair verifies; the orbit search places all
    three (measured with seeds 0-3: worst pair rotation error 0.6-2.2 degrees, focal within 1%).

    Not the standard split r_26/86/2: its silhouettes fit a wrong camera set better than the true one
    (search score 0.0005 against the true cameras' 0.0011), so any search places it right or wrong by
    chance (the previous, longer one: right with seed 0 only, 20-123 degrees off with seeds 1-3); see
    :func:`test_silhouette_placed_cameras_are_never_reliable`."""
    from sparsepose_method.frontend.api import FrontendSettings, estimate_prior
    from sparsepose_method.frontend.dense import DenseSettings

    views = read_posed_views(SHARED_DATA / SCENE_FOLDERS["lego"])
    split = views.subset([views.index_of(f"train/r_{i}.png") for i in (5, 50, 95)])
    messages = []
    prior = estimate_prior(split.image_paths, FrontendSettings(backend="classical", dense=DenseSettings(max_side=96, num_depths=16)),
                           progress=messages.append)
    assert any("object-centric fallback: 3 views placed" in m for m in messages)
    assert prior.names == [p.name for p in split.image_paths] and prior.unregistered == []
    m = pose_metrics(prior.cam_to_world, split.cam_to_world)
    assert m["registration_rate"] == 1.0 and m["rra@5"] == 1.0 and m["rta@5"] == 1.0
    assert prior.intrinsics[0, 0, 0] == pytest.approx(split.intrinsics[0, 0, 0], rel=0.05)
    assert "object_centric" in prior.seconds


@pytest.mark.slow
def test_silhouette_placed_cameras_are_never_reliable():
    """Lego's standard views are placed from silhouettes that a wrong camera set fits best: the prior
    must say so rather than present them as reliable."""
    from sparsepose_method.frontend.api import FrontendSettings, estimate_prior
    from sparsepose_method.frontend.dense import DenseSettings

    split = standard_split("lego", SHARED_DATA)
    prior = estimate_prior(split.image_paths, FrontendSettings(backend="classical", dense=DenseSettings(max_side=64, num_depths=8)),
                           progress=None)
    assert prior.unregistered == [] and prior.quality["pose_method"] == "silhouettes"
    assert prior.quality["reliable"] is False
    assert any("object silhouettes" in r for r in prior.quality["reasons"])


@pytest.mark.slow
def test_classical_registers_temple_with_a_feature_anchored_pair():
    """templeSR0001/5/9: features verify only 0001-0009; 0005 (124 and 172 degrees away) is placed from
    the silhouettes. The focal is weakly constrained, so the accuracy is ~10-17 degrees (measured)."""
    from sparsepose_method.frontend.api import FrontendSettings, estimate_prior
    from sparsepose_method.frontend.dense import DenseSettings

    split = standard_split("temple", SHARED_DATA)
    prior = estimate_prior(split.image_paths, FrontendSettings(backend="classical", dense=DenseSettings(max_side=96, num_depths=16)),
                           progress=None)
    m = pose_metrics(prior.cam_to_world, split.cam_to_world)
    assert m["registration_rate"] == 1.0
    rot, trans = _max_errors(prior, split)
    assert rot < 20.0 and trans < 12.0
