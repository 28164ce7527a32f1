"""Focal length from EXIF: the tag arithmetic, the shared-focal rule, and the classical backend using it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from sparsepose_method.errors import SparsePoseInputError
from sparsepose_method.eval.pose_metrics import pose_metrics
from sparsepose_method.eval.splits import standard_split
from sparsepose_method.frontend.api import FrontendSettings, estimate_prior
from sparsepose_method.frontend.dense import DenseSettings
from sparsepose_method.frontend.exif import focal_relative_from_35mm, read_exif_focal, shared_exif_focal

from conftest import SHARED_DATA

EXIF_IFD = 0x8769


def write_photo(path: Path, size=(64, 48), tags=None, orientation=None, source: Path = None) -> Path:
    """A photo (``source``'s pixels or noise) whose EXIF sub-IFD holds ``tags``."""
    img = Image.open(source) if source is not None else Image.fromarray(
        np.random.default_rng(0).integers(0, 255, (size[1], size[0], 3), dtype=np.uint8))
    exif = Image.Exif()
    for tag, value in (tags or {}).items():
        exif.get_ifd(EXIF_IFD)[tag] = value
    if orientation is not None:
        exif[0x0112] = orientation
    img.save(path, exif=exif.tobytes())
    return path


def test_35mm_equivalent_matches_the_diagonal_field_of_view():
    # 4:3 and 3:2 frames: the diagonal is 1.25 and 1.2019 x the longer side.
    assert focal_relative_from_35mm(26, 4032, 3024) == pytest.approx(26 / (43.2666 / 1.25), rel=1e-4)
    assert focal_relative_from_35mm(50, 6000, 4000) == pytest.approx(50 / 36.0, rel=1e-9)
    # portrait or landscape, any resolution: the same relative focal
    assert focal_relative_from_35mm(26, 3024, 4032) == pytest.approx(focal_relative_from_35mm(26, 504, 378))
    # the photo's diagonal field of view is that of a 26 mm lens on the 36 x 24 mm frame (79.5 degrees)
    f_rel = focal_relative_from_35mm(26, 4, 3)
    full_frame = 2 * math.atan(math.hypot(36, 24) / (2 * 26))
    assert 2 * math.atan(1.25 / (2 * f_rel)) == pytest.approx(full_frame, rel=1e-9)
    assert math.degrees(full_frame) == pytest.approx(79.5, abs=0.1)
    with pytest.raises(ValueError, match="positive"):
        focal_relative_from_35mm(0, 4, 3)


def test_focal_read_from_35mm_tag_then_from_focal_plane_resolution(tmp_path):
    jpeg = read_exif_focal(write_photo(tmp_path / "a.jpg", tags={0xA405: 28}))
    assert jpeg.relative == pytest.approx(focal_relative_from_35mm(28, 64, 48))
    assert "FocalLengthIn35mmFilm 28 mm" in jpeg.source
    # 4.2 mm lens, 1000 px/mm on a sensor read out at 4000 x 3000: 4200 px / 4000
    sensor = {0x920A: 4.2, 0xA20E: 10000.0, 0xA210: 3, 0xA002: 4000, 0xA003: 3000}
    png = read_exif_focal(write_photo(tmp_path / "b.png", tags=sensor))
    assert png.relative == pytest.approx(4200 / 4000)
    # without the sensor size the stored image is the reference: 4200 px / 64 px
    del sensor[0xA002], sensor[0xA003]
    assert read_exif_focal(write_photo(tmp_path / "c.png", tags=sensor)).relative == pytest.approx(4200 / 64)


def test_missing_zero_or_unusable_tags_give_none(tmp_path):
    assert read_exif_focal(write_photo(tmp_path / "none.png")) is None
    assert read_exif_focal(write_photo(tmp_path / "zero.jpg", tags={0xA405: 0})) is None
    assert read_exif_focal(write_photo(tmp_path / "mm_only.jpg", tags={0x920A: 4.2})) is None  # no sensor scale
    assert read_exif_focal(write_photo(tmp_path / "bad_unit.jpg", tags={0x920A: 4.2, 0xA20E: 100.0, 0xA210: 9})) is None
    (tmp_path / "broken.jpg").write_bytes(b"not an image")
    assert read_exif_focal(tmp_path / "broken.jpg") is None


def test_shared_focal_needs_every_photo_and_agreement(tmp_path):
    same = [write_photo(tmp_path / f"s{i}.jpg", tags={0xA405: 28}) for i in range(3)]
    focal, message = shared_exif_focal(same)
    assert focal.relative == pytest.approx(focal_relative_from_35mm(28, 64, 48)) and "EXIF focal" in message
    # a portrait shot (EXIF orientation 6) of the same camera shares the relative focal
    rotated = write_photo(tmp_path / "rot.jpg", tags={0xA405: 28}, orientation=6)
    assert shared_exif_focal(same[:2] + [rotated])[0].relative == pytest.approx(focal.relative)
    missing = write_photo(tmp_path / "plain.jpg")
    focal, message = shared_exif_focal(same[:2] + [missing])
    assert focal is None and "plain.jpg" in message
    zoomed = write_photo(tmp_path / "zoom.jpg", tags={0xA405: 52})
    focal, message = shared_exif_focal(same[:2] + [zoomed])
    assert focal is None and "differ" in message
    assert shared_exif_focal([])[0] is None


@pytest.fixture(scope="module")
def fern_with_exif(tmp_path_factory):
    """The standard fern views with the calibrated focal as EXIF FocalLengthIn35mmFilm (28 mm)."""
    split = standard_split("fern", SHARED_DATA)
    folder = tmp_path_factory.mktemp("fern_exif")
    w, h = (int(x) for x in split.image_sizes[0])
    f35 = round(float(split.intrinsics[0, 0, 0]) / math.hypot(w, h) * math.hypot(36, 24))
    paths = [write_photo(folder / p.name, tags={0xA405: f35}, source=p) for p in split.image_paths]
    return split, paths, f35


def test_classical_backend_holds_the_exif_focal_only_when_asked(fern_with_exif):
    """By default the EXIF focal is a start and a prior of the self-calibration, not held (issue 37); with
    --fix-focal (``exif_focal="fix"``) it is held fixed."""
    split, paths, f35 = fern_with_exif
    fast = DenseSettings(max_side=96, num_depths=16)
    messages = []
    prior = estimate_prior(paths, FrontendSettings(backend="classical", dense=fast, exif_focal="fix"), progress=messages.append)
    w, h = (int(x) for x in split.image_sizes[0])
    np.testing.assert_allclose(prior.intrinsics[:, 0, 0], focal_relative_from_35mm(f35, w, h) * w, rtol=1e-9)
    assert prior.quality["focal_source"] == f"EXIF FocalLengthIn35mmFilm {f35} mm, fixed"
    assert any("held fixed" in m for m in messages)
    metrics = pose_metrics(prior.cam_to_world, split.cam_to_world)
    assert metrics["rra@5"] == 1.0 and metrics["rta@5"] == 1.0
    as_prior = estimate_prior(paths, FrontendSettings(backend="classical", dense=fast), progress=None)
    assert as_prior.quality["focal_source"].startswith("self-calibrated from the EXIF focal")
    assert as_prior.quality["evidence"]["exif_focals_relative"] == [pytest.approx(focal_relative_from_35mm(f35, w, h), abs=1e-4)]
    assert as_prior.quality["evidence"]["focal_mode"] == "self-calibrated"
    ignored = estimate_prior(paths, FrontendSettings(backend="classical", dense=fast, exif_focal="ignore"), progress=None)
    # Where the focal came from first; then what the verdict did with it (fern: a rival basin, see
    # test_frontend_reliability).
    assert ignored.quality["focal_source"].split("; ")[0] == "self-calibrated (EXIF ignored)"
    assert "exif_focals_relative" not in ignored.quality["evidence"]  # neither a start nor the prior


def test_fix_focal_without_a_focal_holds_the_exif_focal():
    from sparsepose_method.frontend.settings import set_known_focal

    settings = FrontendSettings()
    assert settings.exif_focal == "refine"
    set_known_focal(settings, None, True)
    assert settings.exif_focal == "fix" and settings.sfm.focal is None
    ignoring = FrontendSettings(exif_focal="ignore")
    with pytest.raises(SparsePoseInputError, match="--fix-focal needs --focal, or the photos' EXIF focal"):
        set_known_focal(ignoring, None, True)


def test_estimate_cli_rejects_bad_focal_options(tmp_path, fern_dir):
    from sparsepose_method.frontend.cli import estimate_entrypoint

    base = [str(fern_dir / "images_8"), "-o", str(tmp_path / "prior"), "--views", "1", "10", "19"]
    with pytest.raises(SparsePoseInputError, match="--fix-focal needs --focal"):
        estimate_entrypoint(base + ["--fix-focal", "--exif-focal", "ignore"])
    for bad in ("-3", "0"):
        with pytest.raises(SparsePoseInputError, match="positive"):
            estimate_entrypoint(base + ["--focal", bad])
    with pytest.raises(SparsePoseInputError, match="--pose-image-side must be at least 64"):
        estimate_entrypoint(base + ["--pose-image-side", "10"])
    assert not (tmp_path / "prior").exists()


def test_an_exif_focal_that_fits_the_matches_worse_falls_back_to_self_calibration(tmp_path):
    """DTU scan24's standard views (a 74 mm-equivalent field of view): reconstructed at their calibrated
    focal they explain about half the matches that self-calibration explains, and end 6-10 degrees off."""
    split = standard_split("dtu_scan24", SHARED_DATA)
    folder = tmp_path
    w, h = (int(x) for x in split.image_sizes[0])
    f35 = round(float(split.intrinsics[0, 0, 0]) / math.hypot(w, h) * math.hypot(36, 24))
    paths = [write_photo(folder / p.name, tags={0xA405: f35}, source=p) for p in split.image_paths]
    messages = []
    settings = FrontendSettings(backend="classical", dense=DenseSettings(max_side=96, num_depths=16), exif_focal="fix")
    prior = estimate_prior(paths, settings, progress=messages.append)
    assert prior.quality["focal_source"].startswith("self-calibrated (EXIF FocalLengthIn35mmFilm 74 mm, fixed explained")
    assert any("Using the self-calibrated focal" in m for m in messages)
    metrics = pose_metrics(prior.cam_to_world, split.cam_to_world)
    assert metrics["rra@5"] == 1.0 and metrics["rta@5"] == 1.0
    # the check can be switched off: the EXIF focal is then kept, whatever it explains
    kept = estimate_prior(paths, FrontendSettings(backend="classical", dense=settings.dense, exif_focal="fix", exif_focal_min_fit=0.0),
                          progress=None)
    assert kept.quality["focal_source"] == "EXIF FocalLengthIn35mmFilm 74 mm, fixed"


def test_estimate_cli_fix_focal_holds_the_given_focal(tmp_path, fern_dir):
    from sparsepose_method.frontend.cli import estimate_entrypoint
    from sparsepose_method.frontend.scene_prior import load_prior

    base = [str(fern_dir / "images_8"), "--views", "1", "10", "19", "--focal", "420"]
    assert estimate_entrypoint(base + ["-o", str(tmp_path / "fixed"), "--fix-focal"]) == 0
    np.testing.assert_allclose(load_prior(tmp_path / "fixed").intrinsics[:, 0, 0], 420.0)
    assert estimate_entrypoint(base + ["-o", str(tmp_path / "refined")]) == 0
    assert not np.allclose(load_prior(tmp_path / "refined").intrinsics[:, 0, 0], 420.0)


def test_dataparser_passes_exif_focal_to_the_front_end():
    from sparsepose_method.data.dataparser import SparsePoseDataParserConfig

    for mode in ("fix", "refine", "ignore"):
        parser = SparsePoseDataParserConfig(data=SHARED_DATA / "fern_llff", exif_focal=mode).setup()
        assert parser._frontend_settings().exif_focal == mode
    # ns-train's default is the front end's: the EXIF focal as a prior, not held (issue 37)
    assert SparsePoseDataParserConfig(data=SHARED_DATA / "fern_llff").setup()._frontend_settings().exif_focal == "refine"


def test_dataparser_passes_a_known_focal_to_the_front_end():
    from sparsepose_method.data.dataparser import SparsePoseDataParserConfig

    held = SparsePoseDataParserConfig(data=SHARED_DATA / "fern_llff", focal=420.0, fix_focal=True).setup()._frontend_settings()
    assert (held.sfm.focal, held.sfm.fix_focal) == (420.0, True)
    started = SparsePoseDataParserConfig(data=SHARED_DATA / "fern_llff", focal=420.0).setup()._frontend_settings()
    assert (started.sfm.focal, started.sfm.fix_focal) == (420.0, False)
    assert SparsePoseDataParserConfig(data=SHARED_DATA / "fern_llff").setup()._frontend_settings().sfm.focal is None
    exif_held = SparsePoseDataParserConfig(data=SHARED_DATA / "fern_llff", fix_focal=True, exif_focal="refine").setup()._frontend_settings()
    assert (exif_held.sfm.focal, exif_held.exif_focal) == (None, "fix")  # --fix-focal alone holds the EXIF focal
    with pytest.raises(SparsePoseInputError, match="positive number of pixels"):
        SparsePoseDataParserConfig(data=SHARED_DATA / "fern_llff", focal=-3.0).setup()._frontend_settings()


# ------------------------------------------------------------------------ EXIF against the file's size


def test_frame_relation_tells_a_resize_from_a_crop():
    from sparsepose_method.frontend.exif import crop_scales, frame_relation

    assert frame_relation((4032, 3024), (4032, 3024)) == ("as recorded", 1.0)
    assert frame_relation((504, 378), (4032, 3024)) == ("resized", 0.125)
    assert frame_relation((378, 504), (4032, 3024)) == ("resized", 0.125)  # rotated by an editor: the same frame
    assert frame_relation((378, 378), (4032, 3024))[0] == "cropped"
    assert frame_relation((4032, 2268), (4032, 3024))[0] == "cropped"  # 16:9 from 4:3
    assert frame_relation((504, 378), None)[0] == "unknown"
    assert frame_relation((504, 378), (0, 3024))[0] == "unknown"
    with pytest.raises(ValueError, match="positive"):
        frame_relation((0, 378), (4032, 3024))
    # A square crop of a photo resized 8x can only have kept the shorter side or been cut at full size;
    # keeping the longer side would not fit the frame.
    assert [rule for _, rule in crop_scales((378, 378), (4032, 3024))] == ["at the recorded resolution", "keeping the shorter side"]
    assert crop_scales((378, 378), (4032, 3024))[1][0] == pytest.approx(0.125)


def test_readings_follow_the_frame(tmp_path):
    from sparsepose_method.frontend.exif import read_exif_readings

    sensor = {0x920A: 4.2, 0xA20E: 10000.0, 0xA210: 3, 0xA002: 4000, 0xA003: 3000}  # 4200 px at 4000 x 3000
    # resized to 64 x 48: both tags hold, the focal-plane focal scaled by 64 / 4000; they agree, so one reading
    resized = read_exif_readings(write_photo(tmp_path / "r.png", size=(64, 48), tags={**sensor, 0xA405: 4200 / 4000 * 43.2666 / 1.25}))
    assert len(resized) == 1 and resized[0].relative == pytest.approx(4200 / 4000, rel=1e-3)
    # cropped to a square at the recorded resolution: the focal-plane focal in pixels holds (4200 px on
    # 3000), not relative to the uncropped 4000 px width (what was used before: 34% short)
    square = read_exif_readings(write_photo(tmp_path / "c.png", size=(3000, 3000), tags=sensor))
    assert square[0].relative == pytest.approx(4200 / 3000) and "cropped to 3000x3000 at the recorded resolution" in square[0].source
    # the 35 mm tag on a crop: the full frame's field of view at each possible scale, and the crop's own
    crop35 = read_exif_readings(write_photo(tmp_path / "c35.png", size=(48, 48), tags={0xA405: 28, 0xA002: 4032, 0xA003: 3024}))
    full_frame_px = focal_relative_from_35mm(28, 4032, 3024) * 4032
    assert [r.relative for r in crop35] == pytest.approx([full_frame_px / 48, full_frame_px * 48 / 3024 / 48,
                                                          focal_relative_from_35mm(28, 48, 48)])


def _horns_copies(folder: Path, edit, rewrite_frame: bool = False) -> tuple:
    """horns' standard views, each edited by ``edit`` (a PIL image -> PIL image) and saved with its own
    EXIF as it came from the camera (28 mm equivalent, 4032 x 3024 recorded), or with
    ``PixelX/YDimension`` rewritten to the edited size (``rewrite_frame``, as some editors do)."""
    split = standard_split("horns", SHARED_DATA)
    paths = []
    for source in split.image_paths:
        with Image.open(source) as img:
            exif = img.getexif()
            assert exif.get_ifd(EXIF_IFD).get(0xA002) == 4032, "horns' photos are expected to carry their EXIF"
            edited = edit(img)
            if rewrite_frame:
                exif.get_ifd(EXIF_IFD)[0xA002], exif.get_ifd(EXIF_IFD)[0xA003] = edited.size
            edited.save(folder / source.name, exif=exif.tobytes())
        paths.append(folder / source.name)
    return split, paths


def test_a_cropped_set_with_stale_exif_is_not_held_at_the_stale_focal(tmp_path):
    """horns cropped to a square after capture, EXIF unchanged: FocalLengthIn35mmFilm 28 mm describes
    the 4:3 frame, so read on the square it gives 0.915 x the side, 18% short; it used to be held fixed
    there and reported reliable. The readings are tried and the matches decide."""
    split, paths = _horns_copies(tmp_path, lambda img: img.crop((63, 0, 441, 378)))
    stale_px = focal_relative_from_35mm(28, 378, 378) * 378
    messages = []
    prior = estimate_prior(paths, FrontendSettings(backend="classical", dense=DenseSettings(max_side=48, num_depths=8),
                                                   exif_focal="fix"), progress=messages.append)
    focal = float(prior.intrinsics[0, 0, 0])
    assert abs(focal / stale_px - 1) > 0.1, prior.quality["focal_source"]
    assert abs(focal / float(split.intrinsics[0, 0, 0]) - 1) < 0.05  # a crop keeps the focal in pixels
    assert "cropped to 378x378" in prior.quality["focal_source"] and "readings" in prior.quality["focal_source"]
    assert not prior.quality["focal_source"].split("; ")[0].endswith("fixed")
    assert any("ambiguous" in m for m in messages)


def test_a_resized_set_has_its_exif_focal_scaled(tmp_path):
    """horns at 3/4 of the stored size, EXIF as it came: the same 4:3 aspect as the recorded frame, so
    a resize; the 35 mm focal holds and is held fixed, and the focal-plane focal (written here: 4 mm at
    840 px/mm, the iPhone X's 3360 px at 4032) is scaled to the file's pixels."""
    def resize(img):
        return img.resize((378, 283), Image.LANCZOS)

    split, paths = _horns_copies(tmp_path, resize)
    settings = FrontendSettings(backend="classical", dense=DenseSettings(max_side=48, num_depths=8), exif_focal="fix")
    prior = estimate_prior(paths, settings, progress=None)
    np.testing.assert_allclose(prior.intrinsics[:, 0, 0], focal_relative_from_35mm(28, 378, 283) * 378, rtol=1e-9)
    assert prior.quality["focal_source"] == "EXIF FocalLengthIn35mmFilm 28 mm, photo resized from 4032x3024, fixed"
    # Only the focal plane: 3360 px at 4032, so 3360 x 378 / 4032 = 315 px in this file.
    plane_only = tmp_path / "plane"
    plane_only.mkdir()
    plane_paths = []
    for p in paths:
        with Image.open(p) as img:
            exif = img.getexif()
            sub = exif.get_ifd(EXIF_IFD)
            del sub[0xA405]
            sub[0xA20E], sub[0xA210] = 840.0, 4
            img.save(plane_only / p.name, exif=exif.tobytes())
        plane_paths.append(plane_only / p.name)
    plane = estimate_prior(plane_paths, settings, progress=None)
    np.testing.assert_allclose(plane.intrinsics[:, 0, 0], 3360 * 378 / 4032, rtol=1e-6)
    assert plane.quality["focal_source"] == "EXIF FocalLength 4 mm at 840 px/mm, scaled x0.09375, photo resized from 4032x3024, fixed"
    assert pose_metrics(plane.cam_to_world, split.cam_to_world)["rra@5"] == 1.0


def test_a_crop_whose_editor_rewrote_the_frame_size_is_not_reliable(tmp_path):
    """horns cropped to a square, and PixelX/YDimension rewritten to the crop: the EXIF now reads as an
    uncropped 28 mm frame (0.915 x the side, 18% short) and nothing in the tags says otherwise. Held
    fixed (--fix-focal), that focal reprojects 89% of the observations a self-calibrated one does (right
    focals: 99-109% on the calibration set): the verdict must not call it reliable. By default the EXIF is
    only a prior: the matches' focal is used, and where it disagrees with the EXIF the verdict says so."""
    from sparsepose_method.frontend.api import estimate_poses

    split, paths = _horns_copies(tmp_path, lambda img: img.crop((63, 0, 441, 378)), rewrite_frame=True)
    poses = estimate_poses(paths, FrontendSettings(backend="classical", exif_focal="fix"), progress=None)
    focal = float(poses.intrinsics[0, 0, 0])
    assert abs(focal / float(split.intrinsics[0, 0, 0]) - 1) > 0.1  # the case is indeed wrong
    assert not poses.quality["reliable"] and not poses.quality["focal_reliable"]
    assert any("explains" in r and "self-calibrated" in r for r in poses.quality["reasons"]), poses.quality["reasons"]
    as_prior = estimate_poses(paths, FrontendSettings(backend="classical"), progress=None)
    error = abs(float(as_prior.intrinsics[0, 0, 0]) / float(split.intrinsics[0, 0, 0]) - 1)
    named = [r for r in as_prior.quality["reasons"] if "the EXIF focal (0.915" in r and "used" in r]
    assert error <= 0.05 or (not as_prior.quality["reliable"] and named), (error, as_prior.quality["reasons"])


def _exif_capture(scene: str):
    split = standard_split(scene, SHARED_DATA)
    from sparsepose_method.frontend.api import estimate_poses

    return split, estimate_poses(split.image_paths, FrontendSettings(backend="classical"), progress=None)


@pytest.mark.parametrize("scene", ["kangaroo", "ethiopian_head"])
def test_exif_captures_are_accurate_or_name_the_exif(scene):
    """The two shared EXIF captures (issue 37): kangaroo's 20:9 phone photos read 17% short from their
    FocalLengthIn35mmFilm, ethiopian_head's DSLR frames cropped to a square 20% short. Held fixed, both
    were called reliable (the head's rotations 24-50 degrees off). Now the EXIF is a prior: the standard
    split is accurate (every rotation within 5 degrees, focal within 5%), or not reliable with a reason
    that names the EXIF focal and the focal used."""
    split, poses = _exif_capture(scene)
    metrics = pose_metrics(poses.cam_to_world, split.cam_to_world)
    error = abs(float(poses.intrinsics[0, 0, 0]) / float(split.intrinsics[0, 0, 0]) - 1)
    accurate = metrics["rra@5"] == 1.0 and metrics["rta@5"] == 1.0 and error <= 0.05
    quality = poses.quality
    assert "FocalLengthIn35mmFilm" in quality["focal_source"]
    assert not quality["focal_source"].split("; ")[0].endswith("fixed")
    # The verdict is its rules applied to the evidence it records (what the calibration replays).
    from sparsepose_method.frontend.reliability import ReliabilitySettings, verdict_reasons

    assert [r["reason"] for r in verdict_reasons(quality["evidence"], ReliabilitySettings())] == [
        r.split("; used ")[0] for r in quality["reasons"]]
    if not accurate:
        assert not quality["reliable"]
        assert any("the EXIF focal" in r and "used" in r for r in quality["reasons"]), quality["reasons"]
