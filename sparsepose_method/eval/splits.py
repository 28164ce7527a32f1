"""The standard 3-view sparse splits of the shared scenes (see ``shared/data/README.md``)."""

from __future__ import annotations

from pathlib import Path
from typing import Dict, List

import numpy as np

from sparsepose_method.cameras import PosedViews
from sparsepose_method.data.scene_readers import read_posed_views

SCENE_FOLDERS: Dict[str, str] = {
    "fern": "fern_llff",
    "horns": "horns_llff",
    "lego": "lego",
    "dtu_scan24": "dtu_scan24",
    "temple": "middlebury_temple",
}
"""The five scenes of the paper's tables."""

CAPTURE_FOLDERS: Dict[str, str] = {
    "fox": "fox_ngp",
    "beer_can": "beer_can_colmap",
    "wooden_bird": "wooden_bird_colmap",
    "ethiopian_head": "ethiopian_head_llff",
    "kangaroo": "kangaroo_llff",
}
"""The captures walking around an object (the phone walks fox, beer can, wooden bird, 360 degrees, lens
distortion read from their COLMAP model or transforms.json; the EXIF captures ethiopian_head, DSLR
photos cropped to a square after capture, and kangaroo, 20:9 phone photos, with their photos' EXIF and
LLFF pose files); their reference cameras are reconstructions on all frames, not truth."""

CAPTURE_TRAIN_VIEWS: Dict[str, tuple] = {
    "fox": ("0002.jpg", "0009.jpg", "0019.jpg"),
    "beer_can": ("0017.jpg", "0020.jpg", "0023.jpg"),
    "wooden_bird": ("022.jpg", "032.jpg", "044.jpg"),
    "ethiopian_head": ("DSC_0055.JPG", "DSC_0051.JPG", "DSC_0047.JPG"),
    "kangaroo": ("202311291530521.jpg", "20231129153053.jpg", "202311291530541.jpg"),
}
"""The captures' 3-view splits: ``shared/data/README.md``'s, except the beer can's (see
:data:`REFERENCE_SEGMENTS`): its README split 0000, 0011, 0023 straddles a break in the reference;
0017, 0020, 0023 are about 25 degrees apart in the consistent part, like the other captures' steps."""

REFERENCE_SEGMENTS: Dict[str, tuple] = {
    "beer_can": ("0014.jpg", "0034.jpg"),
}
"""First and last frame of the part of a capture whose reference cameras agree with one another.
The beer can's COLMAP model turns its camera by 173.6, 170.4 and 166.8 degrees between the frames
0013/0014, 0034/0035 and 0052/0053, which are next to each other in the video and show nearly the
same view (median step 9.3 degrees; the classical front end on frames 0006-0021 finds 7.1 degrees
for 0013 -> 0014 and every other step within 0.3 degrees of the reference's): the model is four
pieces placed about 170 degrees apart, and poses compared across a break are wrong by that much.
:func:`all_views` keeps the longest consistent piece, 0014-0034 (176 degrees of the walk)."""


SHARED_SCENES = tuple(SCENE_FOLDERS) + tuple(CAPTURE_FOLDERS)
"""All ten shared scenes: the paper's five, then the five captures."""


def scene_folder(scene: str, data_root: Path) -> Path:
    """The folder of ``scene`` under the shared data root."""
    return Path(data_root) / {**SCENE_FOLDERS, **CAPTURE_FOLDERS}[scene]


def all_views(scene: str, data_root: Path) -> PosedViews:
    """Every view of ``scene`` with its reference camera (a capture's COLMAP model where it has one,
    with its lens, rather than the ``poses_bounds.npy`` beside it), within its consistent part
    (:data:`REFERENCE_SEGMENTS`) where the reference has breaks."""
    folder = scene_folder(scene, data_root)
    if scene in CAPTURE_FOLDERS and (folder / "sparse").is_dir():
        views = read_posed_views(folder, "colmap")
    else:
        views = read_posed_views(folder)
    if scene in REFERENCE_SEGMENTS:
        first, last = (views.index_of(name) for name in REFERENCE_SEGMENTS[scene])
        views = views.subset(list(range(first, last + 1)))
    return views


def llff_train_views(num_images: int, num_views: int = 3, test_every: int = 8) -> List[int]:
    """LLFF protocol: test views are every ``test_every``-th image; ``num_views`` training views are
    picked evenly (``linspace`` over the remaining list, rounded)."""
    remaining = [i for i in range(num_images) if i % test_every]
    return [remaining[int(round(k))] for k in np.linspace(0, len(remaining) - 1, num_views)]


def standard_split(scene: str, data_root: Path) -> PosedViews:
    """Ground-truth cameras of the standard 3 training views of ``scene`` (fern, horns, lego, dtu_scan24,
    temple, or one of the captures: fox, beer_can, wooden_bird, ethiopian_head, kangaroo)."""
    views = all_views(scene, data_root)
    if scene in CAPTURE_TRAIN_VIEWS:
        return views.subset([views.index_of(name) for name in CAPTURE_TRAIN_VIEWS[scene]])
    if scene in ("fern", "horns"):
        return views.subset(llff_train_views(len(views)))
    if scene == "lego":
        return views.subset([views.index_of(f"train/r_{i}.png") for i in (26, 86, 2)])
    if scene == "dtu_scan24":
        return views.subset([views.index_of(f"{i:06d}_rgb.png") for i in (25, 22, 28)])
    if scene == "temple":
        return views.subset([views.index_of(f"templeSR{i:04d}.png") for i in (1, 5, 9)])
    raise KeyError(scene)
