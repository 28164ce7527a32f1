"""The shared scenes with their standard 3-view splits and evaluation sizes, as the benchmarks use them.

Indices address each scene's image list as sparsepose-data reads it (sorted by file name; Blender:
transforms_train.json, then transforms_test.json). LLFF: every 8th image held out, 3 training views
spread evenly over the rest (``sparsepose_method.eval.splits.llff_train_views``), 504x378; Blender: the
25 shared test views at 400x400; DTU and temple at their shared size. The temple has no standard
sparse split: its held-out views are the four between the training views.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Tuple

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
POSEFREE_RESULTS = Path(__file__).resolve().parent / "results" / "nvs" / "posefree"
"""Where ``benchmarks/nvs.py --protocol posefree`` keeps each scene's runs (checkpoints in ignored ``runs/``)."""


@dataclass(frozen=True)
class Scene:
    name: str
    folder: str
    train_views: Tuple[str, ...]
    test_views: Tuple[int, ...] = ()
    """Empty: the format's convention (LLFF/DTU: every 8th image)."""
    max_image_side: int = 1600
    photos: str = ""
    """Sub-folder with the photos, for the pose-free protocol."""
    note: str = ""
    scene_format: str = "auto"
    """How sparsepose-data reads ``folder`` for the ground-truth protocol (auto: detected)."""

    @property
    def data(self) -> Path:
        return SHARED / self.folder

    @property
    def photos_dir(self) -> Path:
        return self.data / self.photos


SCENES = {
    "fern": Scene("fern", "fern_llff", ("3",), (), 504, "images_8",
                  "LLFF 1/8 images at 504x378; training views 1, 10, 19 (LLFF split: 3 spread over the rest); test views 0, 8, 16"),
    "horns": Scene("horns", "horns_llff", ("3",), (), 504, "images_8",
                   "LLFF 1/8 images at 504x378; training views 1, 30, 61 (LLFF split); test views 0, 8, ..., 56"),
    "lego": Scene("lego", "lego", ("26", "86", "2"), tuple(range(100, 125)), 400, "train",
                  "training views r_26, r_86, r_2 at 400x400; all 25 test views"),
    "dtu_scan24": Scene("dtu_scan24", "dtu_scan24", ("25", "22", "28"), (), 384, "image",
                        "views 25, 22, 28 at the shared 384x384; test views every 8th (0, 8, ..., 48)"),
    "temple": Scene("temple", "middlebury_temple", ("0", "4", "8"), (2, 6, 10, 14), 640, "",
                    "templeSR0001/0005/0009 at the shared 640x480; test views templeSR0003/0007/0011/0015"),
    # The phone captures with lens distortion (shared/data README splits). Held out: between the training
    # views and just beyond them on either side. 480 px on the longer side, so that a CPU renders them.
    "fox": Scene("fox", "fox_ngp", ("0002.jpg", "0009.jpg", "0019.jpg"), (0, 4, 10, 16), 480, "images",
                 "instant-ngp fox (transforms.json, OPENCV lens) at 270x480; training 0002, 0009, 0019; "
                 "test 0001, 0005, 0014, 0022"),
    # Train and test inside frames 0014-0034, where the reference cameras are consistent
    # (sparsepose_method.eval.splits.REFERENCE_SEGMENTS): steps of about 25 degrees; held out 8 degrees
    # before 0017, in each gap (6.5 degrees after 0017, 9.4 before 0023), 10 degrees beyond 0023.
    "beer_can": Scene("beer_can", "beer_can_colmap", ("0017.jpg", "0020.jpg", "0023.jpg"), (16, 18, 22, 24), 480, "images",
                      "beer can (COLMAP sparse/0, SIMPLE_RADIAL lens) at 270x480; training 0017, 0020, 0023; "
                      "test 0016, 0018, 0022, 0024 (inside 0014-0034, where the reference is consistent)",
                      scene_format="colmap"),
    # 544x960 photos halved; steps of about 25 degrees; held out 6.5 degrees before 022, about midway in
    # each gap (10.6 / 14 and 11 / 14 degrees), 7.3 degrees beyond 044 (viewing directions, COLMAP poses).
    "wooden_bird": Scene("wooden_bird", "wooden_bird_colmap", ("022.jpg", "032.jpg", "044.jpg"), (15, 26, 38, 47), 480,
                         "images",
                         "wooden bird (COLMAP sparse/0, SIMPLE_PINHOLE) at 272x480; training 022, 032, 044; "
                         "test 016, 027, 039, 048", scene_format="colmap"),
}


def posefree_checkpoints(scenes: str, run: str) -> Iterator[Tuple[str, Path]]:
    """``(scene, config.yml)`` of the newest checkpoint of each scene's pose-free ``run`` folder, for the
    comma-separated ``scenes`` in their order. A scene without one is reported and skipped; an unknown
    scene stops the command with the known ones."""
    for scene in scenes.split(","):
        if scene not in SCENES:
            raise SystemExit(f"--scenes: unknown scene {scene!r}; expected some of {', '.join(SCENES)}")
        configs = sorted((POSEFREE_RESULTS / scene / run / "runs").glob("**/config.yml"))
        if not configs:
            print(f"{scene}: no {run} checkpoint (run benchmarks/nvs.py --protocol posefree first); skipped")
            continue
        yield scene, configs[-1]
