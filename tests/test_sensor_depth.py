"""Sensor depth (``depth_file_path`` in transforms.json, 16-bit PNGs in millimetres, nerfstudio's depth unit
scale): the depth prior instead of the plane sweep, with its own confidence, and the plan says so."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from conftest import set_up_trainer, tiny_trainer_config
from layouts import write_transforms_scene
from sparsepose_method.data.dataparser import SparsePoseDataParserConfig
from sparsepose_method.data.sensor_depth import read_depth_file
from sparsepose_method.errors import SparsePoseInputError


def no_plane_sweep(monkeypatch) -> None:
    import sparsepose_method.frontend.api as api

    def refuse(*args, **kwargs):
        raise AssertionError("the plane sweep ran although the dataset has sensor depth")

    monkeypatch.setattr(api, "get_or_compute_prior", refuse)


def train_outputs(scene: Path, **kwargs):
    config = SparsePoseDataParserConfig(data=scene, train_views=("0", "2", "4"), test_views=("1",), **kwargs)
    return config.setup().get_dataparser_outputs("train")


def test_sensor_depth_is_the_depth_prior_in_the_normalized_units(tmp_path: Path, monkeypatch):
    info = write_transforms_scene(tmp_path, num_views=6, depth=True)
    no_plane_sweep(monkeypatch)
    outputs = train_outputs(tmp_path)
    assert outputs.metadata["prior_backend"] == "sensor"
    for depth_map, confidence, view in zip(outputs.metadata["depth_maps"], outputs.metadata["confidence_maps"], (0, 2, 4)):
        exact = info["depths"][view]
        finite = np.isfinite(exact)
        # Millimetre PNGs: within half a millimetre of the exact z-depth, in the scene's normalized units.
        np.testing.assert_allclose(depth_map[finite] / outputs.dataparser_scale, exact[finite], atol=5e-4 + 1e-6)
        assert np.all(confidence[finite] == np.float32(0.9))
    tenfold = train_outputs(tmp_path, depth_unit_scale_factor=1e-2)
    # The cloud, so the normalization, scales with the depth: depth over the cameras' spread is 10x.
    ratio = (tenfold.metadata["depth_maps"][0] / tenfold.dataparser_scale) / (outputs.metadata["depth_maps"][0] / outputs.dataparser_scale)
    np.testing.assert_allclose(ratio[np.isfinite(ratio)], 10.0, rtol=1e-5)


def test_low_resolution_depth_is_resized_and_zero_means_unknown(tmp_path: Path):
    write_transforms_scene(tmp_path, num_views=3, depth=True, depth_size=(32, 24))
    path = tmp_path / "depth" / "frame_00001.png"
    depth = read_depth_file(path, 1e-3, (64, 48))
    assert depth.shape == (48, 64) and np.isfinite(depth).all()
    from PIL import Image

    raw = np.asarray(Image.open(path)).copy()
    raw[:4] = 0
    Image.fromarray(raw).save(path)
    assert np.isnan(read_depth_file(path, 1e-3, (64, 48))[:8]).all()


def test_sensor_depth_ignore_and_missing_frames(tmp_path: Path, monkeypatch):
    write_transforms_scene(tmp_path, num_views=6, depth=True)
    import sparsepose_method.frontend.api as api

    calls = []

    def record(*args, **kwargs):
        calls.append(args)
        raise SparsePoseInputError("plane sweep reached", "-")

    monkeypatch.setattr(api, "get_or_compute_prior", record)
    with pytest.raises(SparsePoseInputError, match="plane sweep reached"):
        train_outputs(tmp_path, sensor_depth="ignore")
    assert len(calls) == 1
    meta = json.loads((tmp_path / "transforms.json").read_text())
    del meta["frames"][2]["depth_file_path"]
    (tmp_path / "transforms.json").write_text(json.dumps(meta))
    with pytest.raises(SparsePoseInputError, match="frame_00003.png have no depth_file_path"):
        train_outputs(tmp_path)


@pytest.mark.slow
def test_a_sensor_depth_scene_trains_with_it_and_the_plan_says_so(tmp_path: Path, monkeypatch):
    write_transforms_scene(tmp_path / "scene", num_views=6, depth=True)
    no_plane_sweep(monkeypatch)
    config = tiny_trainer_config(tmp_path / "scene", tmp_path / "runs", steps=4, depth_prior="auto",
                                 train_views=("0", "2", "4"), test_views=("1", "5"))
    trainer = set_up_trainer(config)
    decision = next(d for d in trainer.pipeline.scene_plan.decisions if d.name == "depth_prior")
    assert decision.value == "sensor" and "depth_file_path" in decision.reason
    assert trainer.pipeline.scene_plan.value("confidence_depth_loss") is True
    trainer.train()
    _, loss_dict, _ = trainer.pipeline.get_train_loss_dict(step=4)
    depth_losses = [key for key in loss_dict if "depth" in key]
    assert depth_losses and all(np.isfinite(float(loss_dict[k])) for k in depth_losses)
