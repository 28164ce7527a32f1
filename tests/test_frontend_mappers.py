"""Four or more views: pycolmap's incremental mapper, and what happens when it fails (issue 26, item 4).

The failure is made on a shared scene through the SfM settings: an initial-pair threshold horns' views
cannot meet ends the incremental mapper with "No good initial image pair found", as a forward-facing
capture with small baselines does with COLMAP's defaults.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sparsepose_method.data.scene_readers import read_posed_views
from sparsepose_method.errors import SparsePoseInputError
from sparsepose_method.eval.pose_metrics import pose_metrics
from sparsepose_method.eval.splits import llff_train_views
from sparsepose_method.frontend.classical import features_and_matches, sparse_model, verified_pairs_text
from sparsepose_method.frontend.images import load_rgb
from sparsepose_method.frontend.settings import FrontendSettings

from conftest import SHARED_DATA


@pytest.fixture(scope="module")
def horns_six():
    """Six of horns' LLFF training views (spread over the capture) with their features and matches."""
    views = read_posed_views(SHARED_DATA / "horns_llff")
    gt = views.subset(llff_train_views(len(views), 6))
    features, matches = features_and_matches([load_rgb(p) for p in gt.image_paths], FrontendSettings(), {}, None)
    return gt, features, matches


@pytest.mark.parametrize("threshold, rescuer", [
    # 89 degrees: no pair meets it, even halved by COLMAP; divided by 4 (22, halved 11) the relaxed mapper can.
    ({"mapper_init_min_tri_angle_deg": 89.0}, "relaxed"),
    # 100,000 verified matches: neither the mapper nor its relaxed run (25,000) finds a pair; GLOMAP needs none.
    ({"mapper_init_min_num_inliers": 100_000}, "global"),
])
def test_a_failing_mapper_falls_back_and_every_view_registers(horns_six, threshold, rescuer):
    gt, features, matches = horns_six
    sizes = np.asarray(gt.image_sizes)
    # The sparse-view builder is kept out (it would be tried on up to 8 views) so that only the mappers act.
    sfm = dataclasses.replace(FrontendSettings().sfm, builder_fallback_max_views=0, **threshold)
    failed = sparse_model(features, matches, sizes, dataclasses.replace(sfm, mappers=("incremental",)))
    assert failed.num_registered == 0  # the failure is real
    assert sum(k >= 100 for k in failed.pair_inliers.values()) >= 5  # ... although many pairs verified well
    messages = []
    model = sparse_model(features, matches, sizes, sfm, messages.append)
    assert model.num_registered == 6
    metrics = pose_metrics(model.cam_to_world, gt.cam_to_world)
    assert metrics["rra@5"] == 1.0 and metrics["rta@5"] == 1.0
    assert abs(model.intrinsics[0, 0, 0] / gt.intrinsics[0, 0, 0] - 1) < 0.05
    assert any("incremental 0/6 views" in m and f"keeping the {rescuer} one" in m for m in messages), messages


def test_the_registration_error_lists_each_pairs_verified_matches(horns_six):
    """Nothing registers (the mapper alone, made to fail): the error names the views and gives the
    verified matches of their pairs, which used to be an empty list for 4+ views."""
    gt, _, _ = horns_six
    sfm = dataclasses.replace(FrontendSettings().sfm, mappers=("incremental",), builder_fallback_max_views=0,
                              mapper_init_min_tri_angle_deg=89.0)
    settings = FrontendSettings(backend="classical", sfm=sfm, object_centric_fallback=False)
    from sparsepose_method.frontend.api import estimate_prior

    with pytest.raises(SparsePoseInputError, match=r"verified matches per pair: DJI_\w+\.png-DJI_\w+\.png: \d{3}") as caught:
        estimate_prior(gt.image_paths, settings, progress=None)
    assert "(and 3 more pairs)" in str(caught.value)  # 15 pairs, 12 listed


def test_verified_pairs_text():
    names = ["a", "b", "c", "d"]
    pairs = {(0, 1): 40, (0, 2): 310, (1, 2): 0, (2, 3): 12}
    assert verified_pairs_text(names, pairs) == "a-c: 310, a-b: 40, c-d: 12, b-c: 0"
    assert verified_pairs_text(names, pairs, views=[3]) == "c-d: 12"  # only the pairs of the failing views
    assert verified_pairs_text(names, pairs, limit=2) == "a-c: 310, a-b: 40 (and 2 more pairs)"
    assert verified_pairs_text(names, {}) == "no pair was matched"


def test_unknown_mappers_and_relaxations_are_rejected(horns_six):
    from sparsepose_method.frontend.colmap_model import map_with_pycolmap

    gt, features, matches = horns_six
    with pytest.raises(ValueError, match="mappers must be"):
        map_with_pycolmap(features, matches, np.asarray(gt.image_sizes), mappers=("glomap",))
    with pytest.raises(ValueError, match="relaxation must be above 1"):
        map_with_pycolmap(features, matches, np.asarray(gt.image_sizes), relaxation=1.0)


def test_the_mapper_gives_the_same_cameras_every_run(horns_six):
    """The same photos give the same cameras: pycolmap's two-view verification is seeded (its RANSAC
    otherwise seeds itself from the clock, and horns' six views came out differently on every run)."""
    gt, features, matches = horns_six
    sizes = np.asarray(gt.image_sizes)
    models = [sparse_model(features, matches, sizes, FrontendSettings().sfm) for _ in range(3)]
    for other in models[1:]:
        assert other.pair_inliers == models[0].pair_inliers
        np.testing.assert_array_equal(other.cam_to_world, models[0].cam_to_world)
        assert other.focal_relative == models[0].focal_relative
