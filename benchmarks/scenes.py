"""The four shared scenes with their standard 3-view splits, as the benchmarks use them.

Indices address each scene's image list as sparsepose-data reads it (sorted by file name; Blender:
transforms_train.json, then transforms_test.json). Held-out views are the standard ones where the
protocol defines them; where evaluating all of them would take hours on a CPU, a fixed subset is used
and the benchmark says so.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Tuple

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"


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

    @property
    def data(self) -> Path:
        return SHARED / self.folder

    @property
    def photos_dir(self) -> Path:
        return self.data / self.photos


SCENES = {
    "fern": Scene("fern", "fern_llff", ("3",), (), 252, "images_8",
                  "LLFF 1/8 images (504x378) evaluated at 252x189; test views 0, 8, 16"),
    "lego": Scene("lego", "lego", ("26", "86", "2"), (100, 105, 110, 115, 120), 200, "train",
                  "training views r_26, r_86, r_2 at 200x200; 5 of the 25 test views (r_0, r_40, r_80, r_120, r_160)"),
    "dtu_scan24": Scene("dtu_scan24", "dtu_scan24", ("25", "22", "28"), (), 192, "image",
                        "views 25, 22, 28 at 192x192; test views every 8th (0, 8, ..., 48)"),
    "temple": Scene("temple", "middlebury_temple", ("0", "4", "8"), (2, 6, 10, 14), 320, "",
                    "templeSR0001/0005/0009 at 320x240; test views templeSR0003/0007/0011/0015"),
}
