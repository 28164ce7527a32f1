"""Front end on real scenes: registration, accuracy after alignment, prior format, cache, bad inputs."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from sparsepose_method.errors import SparsePoseInputError
from sparsepose_method.eval.pose_metrics import pose_metrics
from sparsepose_method.eval.splits import llff_train_views, standard_split
from sparsepose_method.frontend import api
from sparsepose_method.frontend.api import FrontendSettings, estimate_prior, get_or_compute_prior
from sparsepose_method.frontend.dense import DenseSettings
from sparsepose_method.frontend.images import check_input_images, resolve_views
from sparsepose_method.frontend.scene_prior import load_prior, read_manifest, save_prior

from conftest import SHARED_DATA

FAST_DENSE = DenseSettings(max_side=128, num_depths=24)


def fast_settings(**kw) -> FrontendSettings:
    return FrontendSettings(backend="classical", dense=FAST_DENSE, **kw)


@pytest.fixture(scope="module")
def fern_split():
    return standard_split("fern", SHARED_DATA)


@pytest.fixture(scope="module")
def fern_prior(fern_split):
    return estimate_prior(fern_split.image_paths, FrontendSettings(backend="classical"), progress=None)


@pytest.fixture()
def fern_copy(tmp_path: Path, fern_split) -> Path:
    folder = tmp_path / "photos"
    folder.mkdir()
    for p in fern_split.image_paths:
        shutil.copy(p, folder / p.name)
    return folder


def test_llff_split_is_evenly_spaced_without_test_views():
    assert llff_train_views(20) == [1, 10, 19]


def test_classical_registers_fern_and_matches_ground_truth(fern_prior, fern_split):
    assert fern_prior.backend == "classical"
    assert fern_prior.names == [p.name for p in fern_split.image_paths]
    m = pose_metrics(fern_prior.cam_to_world, fern_split.cam_to_world)
    assert m["registration_rate"] == 1.0
    assert m["rra@5"] == 1.0 and m["rta@5"] == 1.0
    assert m["ate_percent"] < 5.0
    # Focal within 15% of the calibrated one (self-calibrated from 3 views, no EXIF).
    focal_ratio = fern_prior.intrinsics[:, 0, 0] / fern_split.intrinsics[:, 0, 0]
    np.testing.assert_allclose(focal_ratio, 1.0, atol=0.15)


def test_prior_has_dense_depth_confidence_cloud_and_bounds(fern_prior, fern_split):
    for depth, conf, (w, h) in zip(fern_prior.depths, fern_prior.confidences, fern_split.image_sizes):
        assert depth.shape == (h, w) and conf.shape == (h, w)
        assert np.isfinite(depth).all() and (depth > 0).all()
        assert conf.min() >= 0 and conf.max() <= 1
        assert 0.1 < (conf >= 0.3).mean() < 1.0  # some pixels trusted, completed ones marked low
    assert len(fern_prior.points) > 1000
    # Normalized: the cloud's 95th-percentile radius is 1.
    radius = np.percentile(np.linalg.norm(fern_prior.points - np.median(fern_prior.points, axis=0), axis=1), 95)
    assert radius == pytest.approx(1.0, rel=0.15)
    nf = fern_prior.near_far
    assert nf.shape == (3, 2) and (nf[:, 0] > 0).all() and (nf[:, 1] > nf[:, 0]).all()


def test_prior_round_trip_and_pose_evaluation_cli(fern_prior, tmp_path):
    from sparsepose_method.eval.cli import eval_poses_entrypoint

    out = save_prior(fern_prior, tmp_path / "prior")
    manifest = read_manifest(out)
    assert all({"near", "far"} <= set(v) for v in manifest["views"])
    loaded = load_prior(out)
    np.testing.assert_allclose(loaded.near_far, fern_prior.near_far)
    np.testing.assert_allclose(loaded.cam_to_world, fern_prior.cam_to_world)
    assert eval_poses_entrypoint(["--prior", str(out), "--gt", str(SHARED_DATA / "fern_llff"), "--json", str(tmp_path / "m.json")]) == 0
    metrics = json.loads((tmp_path / "m.json").read_text())
    for key in ("registration_rate", "ate", "ate_percent", "rra@5", "rta@5", "rra@15", "rta@15", "maa@30", "num_views", "seconds"):
        assert key in metrics
    assert metrics["num_views"] == 3 and metrics["registration_rate"] == 1.0 and metrics["rra@5"] == 1.0
    # The focal error beside the pose metrics (fern self-calibrates within a few percent), and the verdict.
    assert abs(metrics["focal_error"]) < 0.05 and len(metrics["focal_error_per_view"]) == 3
    assert metrics["reliable"] == fern_prior.quality["reliable"] and metrics["reasons"] == fern_prior.quality["reasons"]
    with pytest.raises(SparsePoseInputError, match="already exists"):
        eval_poses_entrypoint(["--prior", str(out), "--gt", str(SHARED_DATA / "fern_llff"), "--json", str(tmp_path / "m.json")])


@pytest.mark.slow
def test_classical_registers_dtu_where_pycolmap_defaults_fail():
    split = standard_split("dtu_scan24", SHARED_DATA)
    prior = estimate_prior(split.image_paths, fast_settings(), progress=None)
    m = pose_metrics(prior.cam_to_world, split.cam_to_world)
    assert m["registration_rate"] == 1.0
    assert m["rra@15"] == 1.0 and m["rta@15"] == 1.0


def test_given_backend_uses_dataset_poses(fern_split):
    settings = FrontendSettings(backend="given", given_poses=str(SHARED_DATA / "fern_llff"), dense=FAST_DENSE)
    prior = estimate_prior(fern_split.image_paths, settings, progress=None)
    assert prior.backend == "given"
    m = pose_metrics(prior.cam_to_world, fern_split.cam_to_world)
    assert m["ate"] == pytest.approx(0.0, abs=1e-6) and m["rra@5"] == 1.0
    np.testing.assert_allclose(prior.intrinsics, fern_split.intrinsics)
    s, c = prior.normalization["scale"], np.asarray(prior.normalization["center"])
    np.testing.assert_allclose(prior.cam_to_world[:, :3, 3], s * (fern_split.cam_to_world[:, :3, 3] - c), atol=1e-6)


def test_cache_reuse_and_invalidation(fern_copy, monkeypatch):
    calls = []
    real = api.estimate_prior

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(api, "estimate_prior", counting)
    settings = fast_settings()
    prior, where = get_or_compute_prior(fern_copy, settings=settings, progress=None)
    assert where.parent == fern_copy / ".sparsepose" and len(calls) == 1
    again, where_again = get_or_compute_prior(fern_copy, settings=settings, progress=None)
    assert where_again == where and len(calls) == 1
    np.testing.assert_allclose(again.cam_to_world, prior.cam_to_world, atol=1e-6)
    # Changed settings -> a new prior next to the old one (the old one is left alone).
    other, where_other = get_or_compute_prior(fern_copy, settings=fast_settings(match_ratio=0.8), progress=None)
    assert where_other != where and where.is_dir() and len(calls) == 2
    # Changed image bytes -> recomputed.
    first = sorted(fern_copy.glob("*.png"))[0]
    img = np.asarray(Image.open(first)).copy()
    img[:8, :8] = 0
    Image.fromarray(img).save(first)
    _, where_new = get_or_compute_prior(fern_copy, settings=settings, progress=None)
    assert where_new not in (where, where_other) and len(calls) == 3


def test_cache_goes_to_xdg_when_the_data_folder_is_read_only(fern_copy, tmp_path, monkeypatch, fern_prior):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.setattr(api, "estimate_prior", lambda paths, settings, progress: fern_prior)
    messages = []
    fern_copy.chmod(0o555)
    try:
        _, where = get_or_compute_prior(fern_copy, settings=fast_settings(), progress=messages.append)
    finally:
        fern_copy.chmod(0o755)
    assert str(where).startswith(str(tmp_path / "xdg" / "sparsepose"))
    assert not (fern_copy / ".sparsepose").exists()
    assert any("read-only" in m for m in messages)


def test_views_by_name_and_index(fern_dir):
    images = fern_dir / "images_8"
    by_index = resolve_views(images, ["1", "10", 19])
    by_name = resolve_views(images, ["image001.png", "image010.png", "image019.png"])
    assert by_index == by_name
    with pytest.raises(SparsePoseInputError, match="out of range"):
        resolve_views(images, ["99"])
    with pytest.raises(SparsePoseInputError, match="nope.png"):
        resolve_views(images, ["nope.png"])


def test_estimate_cli_writes_a_prior_and_never_overwrites(tmp_path, capsys, fern_dir):
    from sparsepose_method.frontend.cli import estimate_entrypoint

    out = tmp_path / "prior"
    args = [str(fern_dir / "images_8"), "-o", str(out), "--views", "1", "10", "19", "--backend", "auto"]
    assert estimate_entrypoint(args) == 0
    printed = capsys.readouterr().out
    assert "backend auto -> classical" in printed and "registered 3/3" in printed
    assert load_prior(out).names == ["image001.png", "image010.png", "image019.png"]
    with pytest.raises(SparsePoseInputError, match="already exists"):
        estimate_entrypoint(args)


# ------------------------------------------------------------------------------------------ bad inputs


def test_one_or_two_images_are_rejected_by_name(fern_split):
    for count in (1, 2):
        paths = fern_split.image_paths[:count]
        with pytest.raises(SparsePoseInputError, match="at least 3") as info:
            check_input_images(paths)
        for p in paths:
            assert p.name in str(info.value)


def test_identical_duplicates_are_rejected_by_name(fern_copy):
    paths = sorted(fern_copy.glob("*.png"))
    dup = fern_copy / "copy_of_first.png"
    shutil.copy(paths[0], dup)
    with pytest.raises(SparsePoseInputError, match="identical") as info:
        estimate_prior(paths + [dup], fast_settings(), progress=None)
    assert dup.name in str(info.value) and paths[0].name in str(info.value)


def test_textureless_image_is_rejected_by_name(fern_copy):
    flat = fern_copy / "flat_wall.png"
    Image.fromarray(np.full((378, 504, 3), 128, np.uint8)).save(flat)
    paths = sorted(fern_copy.glob("image*.png"))[:2] + [flat]
    with pytest.raises(SparsePoseInputError, match="no texture") as info:
        estimate_prior(paths, fast_settings(), progress=None)
    assert "flat_wall.png" in str(info.value)


def test_image_sharing_no_content_is_named(fern_copy, temple_dir):
    stranger = fern_copy / "templeSR0001.png"
    shutil.copy(temple_dir / "templeSR0001.png", stranger)
    paths = sorted(fern_copy.glob("image*.png"))[:2] + [stranger]
    with pytest.raises(SparsePoseInputError, match="could not register") as info:
        estimate_prior(paths, fast_settings(), progress=None)
    assert "templeSR0001.png" in str(info.value)
    assert "image001.png" not in str(info.value).split("could not register")[1].split("(")[0]


def test_images_of_three_different_scenes_fail_clearly(tmp_path, fern_split, lego_dir, temple_dir):
    paths = [fern_split.image_paths[0], lego_dir / "train" / "r_0.png", temple_dir / "templeSR0001.png"]
    with pytest.raises(SparsePoseInputError, match="could not register") as info:
        estimate_prior(paths, fast_settings(), progress=None)
    for p in paths:
        assert p.name in str(info.value)


def test_partial_prior_is_reused_from_the_cache(tmp_path, fern_split, temple_dir, monkeypatch):
    folder = tmp_path / "mixed"
    folder.mkdir()
    for p in fern_split.image_paths:
        shutil.copy(p, folder / p.name)
    shutil.copy(temple_dir / "templeSR0001.png", folder / "templeSR0001.png")
    settings = fast_settings(allow_partial=True)
    prior, where = get_or_compute_prior(folder, settings=settings, progress=None)
    assert prior.unregistered == ["templeSR0001.png"] and len(prior) == 3
    monkeypatch.setattr(api, "estimate_prior", lambda *a, **k: pytest.fail("cached prior not reused"))
    again, where_again = get_or_compute_prior(folder, settings=settings, progress=None)
    assert where_again == where and again.unregistered == ["templeSR0001.png"]


def test_focal_starts_in_forked_processes_give_the_same_model(fern_split):
    """The focal starts are independent reconstructions: run side by side in two forked processes they
    give exactly the model one process gives (same poses, focal, points)."""
    import dataclasses

    from sparsepose_method.frontend.features import extract_sift, match_pairs
    from sparsepose_method.frontend.images import load_rgb, to_gray
    from sparsepose_method.frontend.sfm import SfmSettings, reconstruct_sparse

    grays = [to_gray(load_rgb(p)) for p in fern_split.image_paths]
    sizes = np.array([(g.shape[1], g.shape[0]) for g in grays])
    features = extract_sift(grays)
    matches = match_pairs(features, [(0, 1), (0, 2), (1, 2)])
    serial = reconstruct_sparse(features, matches, sizes, dataclasses.replace(SfmSettings(), start_workers=1))
    forked = reconstruct_sparse(features, matches, sizes, dataclasses.replace(SfmSettings(), start_workers=2))
    assert serial.num_registered == 3
    np.testing.assert_array_equal(forked.cam_to_world, serial.cam_to_world)
    np.testing.assert_array_equal(forked.points, serial.points)
    assert forked.focal_relative == serial.focal_relative
