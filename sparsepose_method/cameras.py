"""Camera types shared by the front end, the data pipeline, evaluation and export.

A type both sides of the data path need lives here, so that imports run one way: ``frontend/``
(images -> scene prior) and ``data/`` (dataparser, readers) both import this module, neither the other
for it.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np

# OpenGL/Blender/nerfstudio camera axes (x right, y up, z back) -> OpenCV (x right, y down, z forward).
OPENGL_TO_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass(frozen=True)
class PosedViews:
    """Views of one scene with known cameras.

    Attributes:
        names: ``N`` image file names (basenames), used to match views across sources.
        image_paths: ``N`` absolute image paths.
        intrinsics: ``(N, 3, 3)`` pinhole matrices in pixels of the stored image files.
        cam_to_world: ``(N, 4, 4)`` camera-to-world, OpenCV axes, in the source's world units.
        image_sizes: ``(N, 2)`` integer ``(width, height)`` of the stored image files.
        source_format: which reader produced this.
        depth_bounds: ``(N, 2)`` near/far z-depths per view when the source gives them (LLFF).
        splits: predefined view indices per split name (e.g. Blender's ``train``/``val``/``test``).
    """

    names: List[str]
    image_paths: List[Path]
    intrinsics: np.ndarray
    cam_to_world: np.ndarray
    image_sizes: np.ndarray
    source_format: str
    depth_bounds: Optional[np.ndarray] = None
    splits: Dict[str, List[int]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.names)
        checks = {
            "image_paths": len(self.image_paths) == n,
            "intrinsics (N, 3, 3)": self.intrinsics.shape == (n, 3, 3),
            "cam_to_world (N, 4, 4)": self.cam_to_world.shape == (n, 4, 4),
            "image_sizes (N, 2)": self.image_sizes.shape == (n, 2),
        }
        if self.depth_bounds is not None:
            checks["depth_bounds (N, 2)"] = self.depth_bounds.shape == (n, 2)
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"PosedViews with {n} names has inconsistent fields: {', '.join(bad)}")

    def __len__(self) -> int:
        return len(self.names)

    @classmethod
    def from_lists(
        cls,
        names: Sequence[str],
        image_paths: Sequence[Path],
        intrinsics: Sequence[np.ndarray],
        cam_to_world: Sequence[np.ndarray],
        image_sizes: Sequence[Sequence[int]],
        source_format: str,
        **kwargs,
    ) -> "PosedViews":
        """Build from per-view lists, as the readers collect them."""
        return cls(
            names=list(names),
            image_paths=list(image_paths),
            intrinsics=np.stack(intrinsics),
            cam_to_world=np.stack(cam_to_world),
            image_sizes=np.array(image_sizes, dtype=np.int64).reshape(-1, 2),
            source_format=source_format,
            **kwargs,
        )

    def subset(self, indices: Sequence[int]) -> "PosedViews":
        """The views at ``indices`` (in that order); predefined splits are dropped."""
        idx = list(indices)
        return replace(
            self,
            names=[self.names[i] for i in idx],
            image_paths=[self.image_paths[i] for i in idx],
            intrinsics=self.intrinsics[idx],
            cam_to_world=self.cam_to_world[idx],
            image_sizes=self.image_sizes[idx],
            depth_bounds=None if self.depth_bounds is None else self.depth_bounds[idx],
            splits={},
        )

    def index_of(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError as exc:
            raise KeyError(name) from exc
