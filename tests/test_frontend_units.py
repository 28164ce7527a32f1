"""Front-end building blocks in isolation: reader conventions, matching, SfM pieces, plane sweep, MASt3R conversion."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sparsepose_method.data.scene_readers import read_posed_views
from sparsepose_method.frontend.api import FrontendSettings, limit_threads, resolve_backend
from sparsepose_method.frontend.dense import DenseSettings, estimate_dense_depths
from sparsepose_method.frontend.features import (
    epipolar_distance,
    extract_sift,
    fundamental_from_poses,
    guided_matches,
    mutual_best_rows,
    mutual_nn_ratio_matches,
)
from sparsepose_method.frontend.images import load_rgb, to_gray
from sparsepose_method.frontend.mast3r import dust3r_crop_geometry, mast3r_available, prior_arrays_from_mast3r, run_mast3r
from sparsepose_method.frontend.sfm import (
    bundle_adjust,
    inverse_symmetric_3x3,
    log10_nfa,
    project_batch,
    refine_points,
    triangulate_batch,
)

from conftest import SHARED_DATA


@pytest.mark.parametrize(
    "folder, names",
    [
        ("fern_llff", ["image001.png", "image002.png"]),
        ("lego", ["train/r_2.png", "train/r_52.png"]),
        ("dtu_scan24", ["000025_rgb.png", "000024_rgb.png"]),
        ("middlebury_temple", ["templeSR0001.png", "templeSR0002.png"]),
    ],
)
def test_reader_conventions_agree_with_image_content(folder, names):
    """Matches between neighbouring views must lie on the epipolar lines of the ground-truth cameras:
    checks axes, world-to-camera vs camera-to-world and intrinsics of every reader numerically."""
    views = read_posed_views(SHARED_DATA / folder)
    idx = [views.index_of(n) for n in names]
    feats = extract_sift([to_gray(load_rgb(views.image_paths[i])) for i in idx], max_features=4000)
    matches = mutual_nn_ratio_matches(feats[0].descriptors, feats[1].descriptors, 0.8)
    w2c = np.linalg.inv(views.cam_to_world[idx])
    fmat = fundamental_from_poses(views.intrinsics[idx[0]], w2c[0], views.intrinsics[idx[1]], w2c[1])
    x1, x2 = feats[0].keypoints[matches[:, 0]], feats[1].keypoints[matches[:, 1]]
    dist = epipolar_distance(fmat, x1, x2, pairwise=True)
    np.testing.assert_allclose(dist[:20], np.diag(epipolar_distance(fmat, x1[:20], x2[:20])))
    assert len(matches) >= 50
    assert (dist < 2.0).mean() > 0.6, f"{folder}: only {(dist < 2.0).mean():.0%} of matches on GT epipolar lines"
    # A wrong convention (e.g. a transposed rotation) puts almost no match on its epipolar line.
    wrong = fundamental_from_poses(views.intrinsics[idx[0]], np.linalg.inv(w2c[0]), views.intrinsics[idx[1]], np.linalg.inv(w2c[1]))
    assert (epipolar_distance(wrong, x1, x2, pairwise=True) < 2.0).mean() < 0.3


def test_mutual_nn_ratio_matches_hand_made():
    a = np.eye(4, dtype=np.float32)
    b = np.eye(4, dtype=np.float32)[[2, 0, 1, 3]]
    m = mutual_nn_ratio_matches(a, b, 0.9)
    assert sorted(map(tuple, m)) == [(0, 1), (1, 2), (2, 0), (3, 3)]
    assert mutual_nn_ratio_matches(a[:1], b).shape == (0, 2)



def test_mutual_best_rows_is_argmax_both_ways():
    """Without ties, the column-maximum test picks exactly the rows that argmax down the columns picks."""
    gen = torch.Generator().manual_seed(0)
    for k1, k2 in [(1, 1), (1, 7), (7, 1), (50, 40), (300, 500)]:
        sim = torch.rand(k1, k2, generator=gen)
        forward = sim.argmax(dim=1)
        expected = sim.argmax(dim=0)[forward] == torch.arange(k1)
        assert torch.equal(mutual_best_rows(sim, forward), expected)


def test_mutual_best_rows_keeps_one_row_per_column_on_ties():
    # Rows 0 and 2 both have column 1 as their best, with the same similarity: only row 0 counts.
    sim = torch.tensor([[0.1, 0.9, 0.0], [0.8, 0.2, 0.1], [0.3, 0.9, 0.2], [0.0, 0.1, 0.05]])
    mutual = mutual_best_rows(sim, sim.argmax(dim=1))
    assert mutual.tolist() == [True, True, False, False]


def test_inverse_symmetric_3x3_matches_numpy_and_flags_singular_blocks():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(200, 3, 3))
    spd = a @ a.transpose(0, 2, 1) + 1e-3 * np.eye(3)
    # Ill-conditioned blocks, as a point seen by two nearly parallel rays gives: one direction 1e8
    # times weaker than the others.
    rot = np.linalg.qr(rng.normal(size=(50, 3, 3)))[0]
    weak = rot @ np.diag([1.0, 1.0, 1e-8]) @ rot.transpose(0, 2, 1)
    for blocks in (spd, weak):
        got = inverse_symmetric_3x3(blocks)
        np.testing.assert_allclose(got @ blocks, np.broadcast_to(np.eye(3), blocks.shape), atol=1e-6)
        np.testing.assert_allclose(got, np.linalg.inv(blocks), rtol=1e-6, atol=1e-12 * np.abs(got).max())
    singular = np.zeros((1, 3, 3))
    assert not np.isfinite(inverse_symmetric_3x3(singular)).all()


def test_bundle_adjustment_recovers_poses_and_focal_of_a_synthetic_scene():
    """Noise-free observations of 4 views, poses and focal perturbed: the adjustment (block-structured
    normal equations, per-point Schur complement) returns to a zero-cost solution at the true focal."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    sizes = np.array([[640, 480]] * 4)
    focal_rel = 0.9
    k = np.array([[focal_rel * 640, 0, 320], [0, focal_rel * 640, 240], [0, 0, 1]])
    w2c = np.tile(np.eye(4), (4, 1, 1))
    for v in range(1, 4):
        w2c[v, :3, :3] = Rotation.from_euler("y", 8.0 * v, degrees=True).as_matrix()
        w2c[v, :3, 3] = [-0.4 * v, 0.03 * v, 0.05]
    pts = rng.uniform([-1.5, -1, 4], [1.5, 1, 7], size=(300, 3))
    uv, z = project_batch(pts, w2c, np.stack([k] * 4))
    assert (z > 0).all()
    mask = rng.random((300, 4)) < 0.8
    mask[:, :2] = True  # every point seen at least twice
    start = w2c.copy()
    for v in range(1, 4):
        start[v, :3, :3] = Rotation.from_rotvec(rng.normal(scale=0.01, size=3)).as_matrix() @ w2c[v, :3, :3]
        start[v, :3, 3] += rng.normal(scale=0.02, size=3)
    moving = np.ones(4, dtype=bool)
    out, f_out, cost = bundle_adjust(start, focal_rel * 1.05, sizes, uv, mask, 0, moving, refine_focal=True,
                                     max_nfev=100, return_cost=True)
    assert abs(f_out / focal_rel - 1) < 1e-3
    assert cost < 1e-4
    # Up to the gauge (view 0 fixed; scale free), the relative rotations come back.
    for v in range(1, 4):
        turn = out[v, :3, :3] @ w2c[v, :3, :3].T
        assert np.degrees(np.arccos(np.clip((np.trace(turn) - 1) / 2, -1, 1))) < 0.05
    # Held focal: the focal stays where it was given.
    _, f_held = bundle_adjust(start, focal_rel * 1.05, sizes, uv, mask, 0, moving, refine_focal=False)
    assert f_held == pytest.approx(focal_rel * 1.05)

def _two_cameras():
    k = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
    w2c1 = np.eye(4)
    w2c2 = np.eye(4)
    w2c2[:3, :3] = np.array([[np.cos(0.2), 0, np.sin(0.2)], [0, 1, 0], [-np.sin(0.2), 0, np.cos(0.2)]])
    w2c2[:3, 3] = [-0.5, 0.05, 0.1]
    return k, w2c1, w2c2


def test_triangulation_and_refinement_recover_points():
    k, w2c1, w2c2 = _two_cameras()
    rng = np.random.default_rng(0)
    pts = rng.uniform([-1, -1, 4], [1, 1, 6], size=(50, 3))
    w2c = np.stack([w2c1, w2c2])
    ks = np.stack([k, k])
    uv, z = project_batch(pts, w2c, ks)
    assert (z > 0).all()
    mask = np.ones((50, 2), bool)
    np.testing.assert_allclose(triangulate_batch(w2c, ks, uv, mask), pts, atol=1e-8)
    noisy = uv + rng.normal(scale=0.5, size=uv.shape)
    dlt = triangulate_batch(w2c, ks, noisy, mask)
    refined = refine_points(dlt, w2c, ks, noisy, mask)
    err = lambda p: np.linalg.norm(project_batch(p, w2c, ks)[0] - noisy, axis=-1).sum()  # noqa: E731
    assert err(refined) <= err(dlt) + 1e-9
    one_view = mask.copy()
    one_view[:, 1] = False
    assert np.isnan(triangulate_batch(w2c, ks, uv, one_view)).all()


def test_guided_matching_respects_the_epipolar_constraint():
    from sparsepose_method.frontend.features import ImageFeatures

    k, w2c1, w2c2 = _two_cameras()
    rng = np.random.default_rng(1)
    pts = rng.uniform([-1, -1, 4], [1, 1, 6], size=(40, 3))
    uv, _ = project_batch(pts, np.stack([w2c1, w2c2]), np.stack([k, k]))
    desc = rng.normal(size=(40, 8)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    # Image 2's descriptors are shuffled among near-duplicates so plain NN would often fail; the true
    # partner is the only candidate on the epipolar line.
    noisy = desc + 0.3 * rng.normal(size=desc.shape).astype(np.float32)
    noisy /= np.linalg.norm(noisy, axis=1, keepdims=True)
    fmat = fundamental_from_poses(k, w2c1, k, w2c2)
    m = guided_matches(ImageFeatures(uv[:, 0], desc), ImageFeatures(uv[:, 1], noisy), fmat, 1.0)
    assert len(m) >= 30
    assert (m[:, 0] == m[:, 1]).all()


def test_nfa_separates_chance_from_structure():
    # 16 of 75 matches agreeing by chance is not significant; 40 of 70 is overwhelmingly.
    assert log10_nfa(75, 16, 3.2, (800, 800)) > -5
    assert log10_nfa(70, 40, 2.0, (504, 378)) < -20
    assert log10_nfa(5, 5, 2.0, (504, 378)) == float("inf")


def test_plane_sweep_recovers_a_textured_plane():
    """Three cameras see a random-textured plane at z = 5; the confident depth must be within 2%."""
    height, width = 96, 128
    k = np.array([[120.0, 0, width / 2], [0, 120.0, height / 2], [0, 0, 1]])
    rng = np.random.default_rng(0)
    texture = torch.from_numpy(rng.random((1, 1, 64, 64)).astype(np.float32))
    texture = torch.nn.functional.interpolate(texture, size=(512, 512), mode="bilinear", align_corners=False)
    c2ws = []
    for x in (-0.4, 0.0, 0.4):
        c2w = np.eye(4)
        c2w[0, 3] = x
        c2ws.append(c2w)
    c2ws = np.stack(c2ws)
    grays = []
    ys, xs = np.mgrid[0:height, 0:width] + 0.5
    for c2w in c2ws:
        # Ray through each pixel hits z = 5 at X = c + 5 * (u - cx) / f; texture spans [-4, 4]^2.
        wx = c2w[0, 3] + 5.0 * (xs - k[0, 2]) / k[0, 0]
        wy = 5.0 * (ys - k[1, 2]) / k[1, 1]
        grid = torch.from_numpy(np.stack([wx / 4.0, wy / 4.0], axis=-1)[None].astype(np.float32))
        img = torch.nn.functional.grid_sample(texture, grid, align_corners=False)[0, 0].numpy()
        grays.append(img)
    with limit_threads(1):
        depths, confs = estimate_dense_depths(grays, np.stack([k] * 3), c2ws, np.array([[3.0, 8.0]] * 3),
                                              DenseSettings(max_side=128, num_depths=48))
    for depth, conf in zip(depths, confs):
        good = conf >= 0.3
        assert good.mean() > 0.5
        assert np.median(np.abs(depth[good] - 5.0) / 5.0) < 0.02
        assert conf.min() >= 0 and conf.max() <= 1 and np.isfinite(depth).all()
    # The sweep runs without autograd but must not switch it off for the rest of the process.
    assert torch.is_grad_enabled()


# ------------------------------------------------------------------------------------------- MASt3R


def test_dust3r_crop_geometry():
    assert dust3r_crop_geometry(640, 480) == (0.8, (0.0, 0.0), (512, 384))
    scale, offset, size = dust3r_crop_geometry(800, 800)
    assert scale == pytest.approx(0.64) and size == (512, 384) and offset == (0.0, 64.0)


def test_prior_arrays_from_mast3r_synthetic_outputs():
    """Arrays shaped like SparseGA's outputs (flattened maps at 512x384 for an 800x800 square image)."""
    f_orig, cx, cy = 1000.0, 400.0, 410.0
    scale, (ox, oy), (cw, ch) = dust3r_crop_geometry(800, 800)
    focals = np.array([[f_orig * scale]] * 2)
    pps = np.array([[cx * scale - ox, cy * scale - oy]] * 2)
    rows = np.arange(ch, dtype=np.float32)[:, None].repeat(cw, axis=1)
    depth = (2.0 + 0.01 * rows).reshape(-1)
    conf = np.full(cw * ch, 2.0, dtype=np.float32)
    c2w = np.stack([np.eye(4), np.eye(4)])
    c2w[1, 0, 3] = 0.3
    out = prior_arrays_from_mast3r(focals, pps, c2w, [depth, depth], [conf, conf], np.array([[800, 800]] * 2))
    np.testing.assert_allclose(out["intrinsics"][0], [[f_orig, 0, cx], [0, f_orig, cy], [0, 0, 1]], atol=1e-9)
    np.testing.assert_allclose(out["cam_to_world"], c2w)
    d, c = out["depths"][0], out["confidences"][0]
    assert d.shape == (800, 800) and c.shape == (800, 800)
    # Rows above/below the crop (y * 0.64 < 64, i.e. y < 100, and y >= 700) are unknown.
    assert np.isnan(d[:100]).all() and (c[:100] == 0).all() and np.isnan(d[700:]).all()
    # Original row 400 -> processed row round(400.5 * 0.64 - 64 - 0.5) = 192.
    assert d[400, 123] == pytest.approx(2.0 + 0.01 * 192)
    assert c[400, 123] == pytest.approx(0.5)  # 1 - 1/c for c = 2


def test_mast3r_unavailable_is_reported_and_auto_falls_back(tmp_path, capsys):
    usable, why = mast3r_available(None)
    assert not usable and why
    messages = []
    assert resolve_backend(FrontendSettings(backend="auto"), messages.append) == "classical"
    assert "auto -> classical" in messages[0]
    from sparsepose_method.errors import SparsePoseInputError

    with pytest.raises(SparsePoseInputError, match="mast3r backend cannot run"):
        run_mast3r([], [], [], FrontendSettings(backend="mast3r", mast3r_checkpoint=str(tmp_path / "none.pth")), None)


def test_polish_readmits_dropped_observations_within_its_threshold():
    """Observations dropped while a model was coarse come back if they fit the polished model within
    ``polish_max_error``; none beyond it is kept."""
    from sparsepose_method.eval.splits import standard_split
    from sparsepose_method.frontend.classical import features_and_matches
    from sparsepose_method.frontend.images import check_input_images
    from sparsepose_method.frontend.sfm import SfmSettings, _Builder

    split = standard_split("fern", SHARED_DATA)
    images = check_input_images(split.image_paths)["images"]
    features, matches = features_and_matches(images, FrontendSettings(backend="classical"), {}, None)
    sizes = np.array([(i.shape[1], i.shape[0]) for i in images])
    builder = _Builder(features, matches, sizes, SfmSettings(), 0.8)
    builder.run()
    assert builder.registered.all()
    dropped = (builder.track_kp >= 0) & ~builder.use
    assert dropped.sum() > 0
    before = int(builder.active().sum())
    builder.polish(refine_focal=False)
    assert int(builder.active().sum()) > before
    assert (builder.use & dropped).any()  # some of the dropped observations are back
    mask = builder.active() & np.isfinite(builder.points).all(axis=1)[:, None]
    proj, _ = project_batch(builder.points, builder.w2c, builder.k_all())
    err = np.linalg.norm(proj - builder.uv, axis=-1)[mask]
    assert err.max() <= builder.settings.polish_max_error * sizes.max() + 1e-6


def test_map_forked_keeps_order_runs_closures_and_falls_back_in_process():
    import os

    from sparsepose_method.frontend.parallel import map_forked

    offset = 10  # a closure: the workers inherit it by fork

    def job(x):
        return x + offset, os.getpid()

    forked = map_forked(job, list(range(7)), workers=2)
    assert [value for value, _ in forked] == list(range(10, 17))
    assert os.getpid() not in {pid for _, pid in forked}
    assert {pid for _, pid in map_forked(job, [1, 2, 3], workers=1)} == {os.getpid()}
    assert map_forked(job, [], workers=2) == []
    # Inside a worker a further call runs there, in order, rather than forking again.
    nested = map_forked(lambda x: [pid for _, pid in map_forked(job, [x, x])], [1, 2], workers=2)
    assert all(len(set(pids)) == 1 for pids in nested)


def test_forked_workers_do_not_hang_after_torch_ran_on_several_threads():
    """A parent that used torch's OpenMP threads before forking left its workers waiting forever for
    threads they do not have (the fork copies no threads); workers now run torch on one thread."""
    import subprocess
    import sys
    from pathlib import Path

    code = (
        "import torch\n"
        "torch.set_num_threads(2)\n"
        "x = torch.rand(1000, 1000); float((x @ x).sum())\n"
        "from sparsepose_method.frontend.parallel import ForkedSlices, map_forked\n"
        "job = lambda n: float((torch.rand(1000, 1000) * 2).sum() > 0) + n\n"
        "assert map_forked(job, [1, 2], workers=2) == [2.0, 3.0]\n"
        "with ForkedSlices(job, workers=1) as slices:\n"
        "    assert slices.map([1, 2]) == [2.0, 3.0]\n"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[1], timeout=120, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def test_map_forked_reraises_a_failing_job():
    from sparsepose_method.frontend.parallel import map_forked

    def job(x):
        if x == 2:
            raise ValueError("bad item 2")
        return x

    with pytest.raises(ValueError, match="bad item 2"):
        map_forked(job, [1, 2, 3], workers=2)


def test_forked_slices_evaluate_parts_in_workers_in_order_and_survive_failures():
    import os

    from sparsepose_method.frontend.parallel import ForkedSlices

    parent = os.getpid()

    def job(part):
        if part[0] < 0:
            raise ValueError(f"bad part {part[0]}")
        if part[0] == 99 and os.getpid() != parent:
            os._exit(3)  # a worker dies
        return np.sqrt(part), os.getpid()

    parts = [np.arange(4.0), np.arange(4.0, 8.0), np.arange(8.0, 12.0)]
    with ForkedSlices(job, workers=2) as slices:
        assert slices.parts == 3
        results = slices.map(parts)
        assert all(np.array_equal(value, np.sqrt(part)) for (value, _), part in zip(results, parts))
        assert results[0][1] == parent and len({pid for _, pid in results}) == 3
        # A failing part is raised here; the pipes stay in step for the next batch.
        with pytest.raises(ValueError, match="bad part -1"):
            slices.map([parts[0], np.array([-1.0]), parts[2]])
        assert np.array_equal(slices.map(parts[:2])[1][0], np.sqrt(parts[1]))
        # A worker that dies has its part evaluated here, and is not used again.
        died = slices.map([parts[0], np.array([99.0]), parts[2]])
        assert died[1] == (np.sqrt(99.0), parent) and slices.parts == 2
    with ForkedSlices(job, workers=0) as serial:
        assert serial.parts == 1 and serial.map(parts[:1])[0][1] == parent
        with pytest.raises(ValueError, match="2 parts for 0 workers"):
            serial.map(parts[:2])


def test_pool_size_fills_an_idle_cpu_only_for_a_short_uneven_batch():
    from sparsepose_method.frontend.parallel import pool_size

    assert pool_size(3, 2) == 3  # two rounds with an idle CPU in the second: all at once
    assert [pool_size(n, 2) for n in (0, 1, 2, 4, 5, 12, 24)] == [0, 1, 2, 2, 2, 2, 2]
    assert [pool_size(n, 4) for n in (3, 4, 5, 6, 7, 8, 9)] == [3, 4, 5, 6, 7, 4, 4]
    assert pool_size(3, 1) == 1 and pool_size(3, 0) == 1


def test_sift_in_forked_processes_equals_one_process():
    rng = np.random.default_rng(3)
    grays = [np.clip(rng.random((120, 160)) * 0.5 + np.linspace(0, 0.5, 160)[None], 0, 1).astype(np.float32) for _ in range(3)]
    serial = extract_sift(grays, workers=1)
    assert all(len(f.keypoints) > 20 for f in serial)
    for forked in (extract_sift(grays, workers=2), extract_sift(grays, workers=3)):
        for a, b in zip(serial, forked):
            np.testing.assert_array_equal(a.keypoints, b.keypoints)
            np.testing.assert_array_equal(a.descriptors, b.descriptors)


def test_sift_is_capped_so_a_densely_textured_photo_costs_about_what_an_ordinary_one_does():
    """Two of horns' views resampled to 706 x 529: SIFT (2x upsampled first octave) finds 4,400-4,600
    features uncapped (1,700-1,800 at 504 px); the default cap keeps the pose stage's near 2,000."""
    from sparsepose_method.frontend.classical import features_and_matches
    from sparsepose_method.frontend.images import resize_rgb
    from sparsepose_method.frontend.settings import FrontendSettings
    from sparsepose_method.eval.splits import standard_split

    gt = standard_split("horns", SHARED_DATA)
    dense = [resize_rgb(load_rgb(p), (706, 529)) for p in gt.image_paths[:2]]
    capped, matches = features_and_matches(dense, FrontendSettings(), {}, None)
    uncapped, uncapped_matches = features_and_matches(dense, FrontendSettings(max_features=8192), {}, None)
    assert all(len(f.keypoints) > 4000 for f in uncapped)
    # pycolmap caps detections; a detection with two orientations is two features (measured 2,730-2,880)
    assert all(len(f.keypoints) < 1.5 * FrontendSettings().max_features for f in capped)
    # the largest scales are kept: two thirds of the matches of this wide pair remain (223 of 340)
    assert len(matches[(0, 1)]) > 0.5 * len(uncapped_matches[(0, 1)])
