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
        lens_models: ``N`` lens model names (:data:`~sparsepose_method.lens.LENS_MODELS`); None: all
            ``pinhole``.
        distortion: ``(N, 6)`` coefficients ``(k1, k2, k3, k4, p1, p2)`` of each view's lens
            (:mod:`sparsepose_method.lens`; unchanged by resizing); None: all zero.
        mask_paths: ``N`` mask image files or None per view (nerfstudio's convention: 0 marks a pixel
            to ignore, any other value one to use; any size, resized to the image's); None: no masks.
        depth_paths: ``N`` sensor depth files or None per view (16-bit PNG or ``.npy`` z-depth in the
            dataset's depth unit, 0 = unknown, as nerfstudio's ``depth_file_path``); None: no sensor depth.

    Convention: the intrinsics with the lens describe the photos as stored (distorted), never an
    undistorted copy of them.
    """

    names: List[str]
    image_paths: List[Path]
    intrinsics: np.ndarray
    cam_to_world: np.ndarray
    image_sizes: np.ndarray
    source_format: str
    depth_bounds: Optional[np.ndarray] = None
    splits: Dict[str, List[int]] = field(default_factory=dict)
    lens_models: Optional[List[str]] = None
    distortion: Optional[np.ndarray] = None
    mask_paths: Optional[List[Optional[Path]]] = None
    depth_paths: Optional[List[Optional[Path]]] = None

    def __post_init__(self) -> None:
        from sparsepose_method.lens import check_lens

        n = len(self.names)
        # Frozen: the defaults are filled in once here, so every reader of the views sees N entries.
        object.__setattr__(self, "lens_models", ["pinhole"] * n if self.lens_models is None else list(self.lens_models))
        distortion = np.zeros((n, 6)) if self.distortion is None else np.asarray(self.distortion, dtype=np.float64)
        object.__setattr__(self, "distortion", distortion)
        checks = {
            "image_paths": len(self.image_paths) == n,
            "intrinsics (N, 3, 3)": self.intrinsics.shape == (n, 3, 3),
            "cam_to_world (N, 4, 4)": self.cam_to_world.shape == (n, 4, 4),
            "image_sizes (N, 2)": self.image_sizes.shape == (n, 2),
            "lens_models (N)": len(self.lens_models) == n,
            "distortion (N, 6)": self.distortion.shape == (n, 6),
        }
        if self.depth_bounds is not None:
            checks["depth_bounds (N, 2)"] = self.depth_bounds.shape == (n, 2)
        for key in ("mask_paths", "depth_paths"):
            if getattr(self, key) is not None:
                checks[f"{key} (N)"] = len(getattr(self, key)) == n
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"PosedViews with {n} names has inconsistent fields: {', '.join(bad)}")
        for name, model, coefficients in zip(self.names, self.lens_models, self.distortion):
            try:
                check_lens(model, coefficients)
            except ValueError as exc:
                raise ValueError(f"PosedViews: the lens of {name}: {exc}") from exc

    @property
    def distorted(self) -> np.ndarray:
        """``(N,)`` bool: whether each view's lens differs from a pinhole's."""
        from sparsepose_method.lens import is_distorted

        return np.array([is_distorted(m, d) for m, d in zip(self.lens_models, self.distortion)], dtype=bool)

    def as_pinhole(self) -> "PosedViews":
        """The same views with every lens treated as a pinhole (distortion ignored), for comparisons."""
        return replace(self, lens_models=None, distortion=None)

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
            lens_models=[self.lens_models[i] for i in idx],
            distortion=self.distortion[idx],
            mask_paths=None if self.mask_paths is None else [self.mask_paths[i] for i in idx],
            depth_paths=None if self.depth_paths is None else [self.depth_paths[i] for i in idx],
        )

    def index_of(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError as exc:
            raise KeyError(name) from exc
