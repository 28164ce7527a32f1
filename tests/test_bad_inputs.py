"""The README's "What happens when..." table: one test per row not covered elsewhere.

Rows whose behaviour is tested in other modules name those tests in the README table.
"""

from __future__ import annotations

import errno
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from conftest import REPO
from sparsepose_method.image_files import load_image_uint8
from sparsepose_method.image_files import image_size, list_images
from sparsepose_method.errors import SparsePoseInputError
from sparsepose_method.frontend.images import load_rgb
from sparsepose_method.frontend.scene_prior import ScenePrior, is_prior_dir, load_prior, save_prior

FERN_TRAIN = ["image001.png", "image010.png", "image019.png"]


@pytest.fixture
def fern_photos(fern_dir: Path, tmp_path: Path) -> Path:
    folder = tmp_path / "photos"
    folder.mkdir()
    for name in FERN_TRAIN:
        shutil.copy(fern_dir / "images_8" / name, folder / name)
        (folder / name).chmod(0o644)
    return folder


def test_non_image_files_in_the_folder_are_ignored(fern_photos: Path):
    (fern_photos / "notes.txt").write_text("taken on a sunny day")
    (fern_photos / "camera.json").write_text("{}")
    (fern_photos / ".DS_Store").write_bytes(b"\x00\x01")
    assert [p.name for p in list_images(fern_photos)] == FERN_TRAIN


def test_grayscale_photos_become_rgb(fern_photos: Path):
    path = fern_photos / "gray.png"
    Image.open(fern_photos / FERN_TRAIN[0]).convert("L").save(path)
    for image in (load_image_uint8(path), load_rgb(path)):
        assert image.shape == (378, 504, 3) and image.dtype == np.uint8
        assert (image[..., 0] == image[..., 1]).all()


def test_rgba_photos_keep_alpha_for_training_and_composite_white_for_the_front_end(tmp_path: Path):
    rgba = np.zeros((8, 8, 4), np.uint8)
    rgba[..., 0] = 200
    rgba[:4, :, 3] = 255  # top half opaque red-ish, bottom half transparent
    path = tmp_path / "cutout.png"
    Image.fromarray(rgba, "RGBA").save(path)
    assert load_image_uint8(path).shape == (8, 8, 4)
    composited = load_rgb(path)
    assert (composited[:4, :, 0] == 200).all() and (composited[4:] == 255).all()


def test_16_bit_png_is_scaled_not_clipped(tmp_path: Path):
    ramp = (np.linspace(0, 65535, 64 * 48).reshape(48, 64)).astype(np.uint16)
    path = tmp_path / "deep.png"
    Image.fromarray(ramp).save(path)
    assert Image.open(path).mode.startswith("I")
    for image in (load_image_uint8(path), load_rgb(path)):
        assert image.shape == (48, 64, 3)
        assert image.min() == 0 and image.max() == 255
        assert abs(float(image[24, 32, 0]) - ramp[24, 32] / 257.0) <= 1  # 16 bits mapped linearly to 8


def test_exif_rotated_jpeg_is_used_upright(fern_photos: Path):
    path = fern_photos / "rotated.jpg"
    landscape = Image.open(fern_photos / FERN_TRAIN[0])
    exif = Image.Exif()
    exif[0x0112] = 6  # "rotate 90 CW to view": the stored pixels are landscape, the photo is portrait
    landscape.save(path, exif=exif, quality=95)
    assert image_size(path) == (378, 504)
    for image in (load_image_uint8(path), load_rgb(path)):
        assert image.shape == (504, 378, 3)


def test_huge_image_is_downscaled_with_a_message(fern_dir: Path, tmp_path: Path, capsys):
    from sparsepose_method.data.dataparser import SparsePoseDataParserConfig

    outputs = SparsePoseDataParserConfig(data=fern_dir, max_image_side=200, depth_prior="none").setup().get_dataparser_outputs("train")
    assert int(outputs.cameras.width[0]) == 200 and int(outputs.cameras.height[0]) == 150
    assert "downscaled on load" in " ".join(capsys.readouterr().out.split())


def _tiny_prior(folder: Path) -> ScenePrior:
    return ScenePrior(
        names=["a.png"],
        images_dir=folder,
        intrinsics=np.eye(3)[None],
        cam_to_world=np.eye(4)[None],
        depths=[np.ones((4, 4), np.float32)],
        confidences=[np.ones((4, 4), np.float32)],
        points=np.zeros((5, 3), np.float32),
    )


def test_disk_full_while_writing_a_prior_leaves_nothing_readable(tmp_path: Path, monkeypatch):
    real_save = np.save
    calls = {"n": 0}

    def failing_save(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_save(*args, **kwargs)

    monkeypatch.setattr(np, "save", failing_save)
    out = tmp_path / "prior"
    with pytest.raises(OSError, match="No space left"):
        save_prior(_tiny_prior(tmp_path), out)
    assert not out.exists() and not is_prior_dir(out)
    assert list(tmp_path.iterdir()) == []  # the staging folder is removed too
    monkeypatch.setattr(np, "save", real_save)
    save_prior(_tiny_prior(tmp_path), out)  # and a later attempt succeeds
    assert is_prior_dir(out)


def test_front_end_killed_while_writing_leaves_no_complete_prior(tmp_path: Path):
    """A process killed (SIGKILL) in the middle of writing a prior leaves only a hidden partial folder,
    which is never read as a prior; the next run writes the prior normally."""
    out = tmp_path / "prior"
    script = textwrap.dedent(
        f"""
        import os, signal, sys, numpy as np
        sys.path.insert(0, {str(REPO / 'tests')!r})
        from test_bad_inputs import _tiny_prior
        from sparsepose_method.frontend import scene_prior
        real_save, calls = np.save, []
        def save_then_die(*args, **kwargs):
            calls.append(1)
            real_save(*args, **kwargs)
            if len(calls) == 2:
                os.kill(os.getpid(), signal.SIGKILL)
        np.save = save_then_die
        scene_prior.save_prior(_tiny_prior(__import__("pathlib").Path({str(tmp_path)!r})), __import__("pathlib").Path({str(out)!r}))
        """
    )
    result = subprocess.run([sys.executable, "-c", script], cwd=REPO, timeout=120)
    assert result.returncode == -signal.SIGKILL
    assert not out.exists()
    leftovers = [p for p in tmp_path.iterdir() if p.name.startswith(".prior.partial-")]
    assert leftovers and not any(is_prior_dir(p) for p in leftovers)
    with pytest.raises(SparsePoseInputError, match="no manifest.json|does not exist|not a complete prior"):
        load_prior(leftovers[0])
    save_prior(_tiny_prior(tmp_path), out)
    assert is_prior_dir(out)


def test_training_killed_while_saving_resumes_from_a_complete_checkpoint(fern_dir: Path, tmp_path: Path):
    """SIGKILL in the middle of writing the third checkpoint: nerfstudio_models/ holds only complete
    checkpoints and --load-dir resumes from the last of them."""
    script = textwrap.dedent(
        f"""
        import os, signal, sys
        from pathlib import Path
        sys.path.insert(0, {str(REPO / 'tests')!r})
        import torch
        from conftest import tiny_trainer_config
        config = tiny_trainer_config(Path({str(fern_dir)!r}), Path({str(tmp_path)!r}), steps=100, depth_prior="none")
        config.steps_per_save = 4
        config.pipeline.progress_eval_points = 0
        real_save, saves = torch.save, []
        def save_then_die(obj, path, *args, **kwargs):
            saves.append(path)
            if len(saves) == 3:  # half a file, then the process dies
                with open(path, "wb") as handle:
                    handle.write(b"PK\\x03\\x04 truncated")
                os.kill(os.getpid(), signal.SIGKILL)
            return real_save(obj, path, *args, **kwargs)
        torch.save = save_then_die
        trainer = config.setup(local_rank=0, world_size=1)
        trainer.setup()
        trainer.train()
        """
    )
    result = subprocess.run([sys.executable, "-c", script], cwd=REPO, timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert result.returncode == -signal.SIGKILL
    models = tmp_path / "tiny" / "sparsepose" / "run" / "nerfstudio_models"
    saved = sorted(p.name for p in models.iterdir())
    assert saved == ["step-000000004.ckpt", "step-000000008.ckpt"]  # the step-12 save was killed
    for path in models.iterdir():
        torch.load(path, map_location="cpu")  # every file there is complete

    from conftest import tiny_trainer_config, train

    config = tiny_trainer_config(fern_dir, tmp_path / "resumed", steps=3, depth_prior="none")
    config.load_dir = models
    config.pipeline.progress_eval_points = 0
    trainer = train(config)
    assert trainer._start_step == 9


def test_mixed_size_photos_are_registered_with_per_view_intrinsics(fern_photos: Path):
    """Photos of different sizes from one camera: one shared relative focal, scaled per image."""
    from sparsepose_method.frontend.api import FrontendSettings, estimate_prior
    from sparsepose_method.frontend.dense import DenseSettings
    from sparsepose_method.frontend.images import resolve_views

    small = fern_photos / FERN_TRAIN[2]
    Image.open(small).resize((378, 284)).save(small)
    settings = FrontendSettings(backend="classical", dense=DenseSettings(max_side=128, num_depths=24))
    prior = estimate_prior(resolve_views(fern_photos), settings, progress=None)
    assert prior.image_sizes().tolist() == [[504, 378], [504, 378], [378, 284]]
    focal = prior.intrinsics[:, 0, 0]
    assert focal[2] == pytest.approx(focal[0] * 378 / 504, rel=1e-6)
    assert [d.shape for d in prior.depths] == [(378, 504), (378, 504), (284, 378)]


def test_large_jpegs_decode_reduced_for_the_poses_and_in_full_for_the_dense_stage(fern_photos: Path, tmp_path: Path):
    """A photo larger than the pose working size is decoded by DCT scaling to a size whose longer side
    is still at least the requested one (EXIF rotation applied); ``sizes`` are the photos' own; PNGs
    decode in full; :func:`full_size_images` gives every photo at its own size, reusing full decodes."""
    from sparsepose_method.frontend.images import check_input_images, full_size_images

    paths = []
    for k, name in enumerate(FERN_TRAIN):
        image = Image.open(fern_photos / name).convert("RGB").resize((2520, 1890), Image.BICUBIC)
        path = tmp_path / (Path(name).stem + (".png" if k == 2 else ".jpg"))
        if k == 1:  # stored landscape, shown portrait: EXIF orientation 6 (rotate 90 degrees clockwise)
            exif = Image.Exif()
            exif[0x0112] = 6
            image.save(path, quality=95, exif=exif)
        else:
            image.save(path, quality=95)
        paths.append(path)
    checked = check_input_images(paths, decode_side=1000)
    assert checked["sizes"].tolist() == [[2520, 1890], [1890, 2520], [2520, 1890]]
    assert [img.shape for img in checked["images"]] == [(945, 1260, 3), (1260, 945, 3), (1890, 2520, 3)]
    full = full_size_images(paths, checked["images"], checked["sizes"])
    assert [img.shape[:2] for img in full] == [(1890, 2520), (2520, 1890), (1890, 2520)]
    assert full[2] is checked["images"][2]
    np.testing.assert_array_equal(full[1], load_rgb(paths[1]))
    # The reduced decode is the photo, smaller: within JPEG noise of the full decode shrunk the same way.
    shrunk = np.asarray(Image.fromarray(full[0]).resize((1260, 945), Image.BOX), dtype=np.float64)
    assert np.abs(shrunk - checked["images"][0]).mean() < 3.0
    # Without a decode size (other backends) every photo is decoded in full.
    assert [img.shape[:2] for img in check_input_images(paths)["images"]] == [(1890, 2520), (2520, 1890), (1890, 2520)]
