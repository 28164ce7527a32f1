"""SparsePoseDataset: images read robustly, plus the prior's depth, confidence and low-frequency map."""

from __future__ import annotations

from typing import Dict

import numpy as np
import numpy.typing as npt
import torch
import torch.nn.functional as F
from nerfstudio.data.datasets.base_dataset import InputDataset

from sparsepose_method.image_files import load_image_uint8
from sparsepose_method.data.low_frequency import low_frequency_map


def resize_map_nearest(values: np.ndarray, height: int, width: int) -> np.ndarray:
    """``(h, w)`` map to ``(height, width)`` by nearest neighbour (NaN holes stay holes)."""
    if values.shape == (height, width):
        return values
    tensor = torch.from_numpy(np.ascontiguousarray(values, dtype=np.float32))[None, None]
    return F.interpolate(tensor, size=(height, width), mode="nearest")[0, 0].numpy()


def load_camera_sized_image(dataset: InputDataset, image_idx: int) -> npt.NDArray[np.uint8]:
    """An image of ``dataset`` decoded robustly and resized to its camera's width and height (the
    dataparser may have downscaled the cameras)."""
    width = int(dataset.cameras.width[image_idx, 0])
    height = int(dataset.cameras.height[image_idx, 0])
    return load_image_uint8(dataset._dataparser_outputs.image_filenames[image_idx], size=(width, height))


def load_mask(path, height: int, width: int) -> torch.Tensor:
    """A nerfstudio mask file as ``(height, width, 1)`` bool, True where the pixel is used: any non-zero
    value (of any channel) keeps it, 0 ignores it; resized by nearest neighbour to the image's size.

    Raises:
        SparsePoseInputError: the file cannot be decoded.
    """
    from sparsepose_method.image_files import load_image_uint8

    values = load_image_uint8(path, keep_alpha=False)
    used = (values.max(axis=-1) > 0).astype(np.float32)
    return torch.from_numpy(resize_map_nearest(used, height, width) > 0.5)[..., None]


class SparsePoseDataset(InputDataset):
    """Per image: ``image`` ``(H, W, 3)`` float; with a mask (``metadata["mask_paths"]``) ``mask``
    ``(H, W, 1)`` bool, False on pixels never trained on nor scored; with a prior also ``depth``
    ``(H, W, 1)`` (normalized z-depth, NaN where unknown), ``confidence`` ``(H, W, 1)`` (0 on masked
    pixels), ``low_frequency`` ``(H, W, 1)`` bool and ``depth_patch_region`` ``(H, W, 1)`` bool: the
    unmasked low-frequency pixels whose prior confidence is at least ``depth_patch_min_confidence``
    (where a depth patch may lie)."""

    low_frequency_threshold: float = 0.035
    depth_patch_min_confidence: float = 0.0

    def get_numpy_image(self, image_idx: int) -> npt.NDArray[np.uint8]:
        return load_camera_sized_image(self, image_idx)

    def get_metadata(self, data: Dict) -> Dict:
        idx = data["image_idx"]
        height, width = data["image"].shape[:2]
        out: Dict = {}
        mask_paths = self.metadata.get("mask_paths")
        if mask_paths is not None and mask_paths[idx] is not None:
            out["mask"] = load_mask(mask_paths[idx], height, width)
        depth_maps = self.metadata.get("depth_maps")
        if depth_maps is None:
            return out
        used = out["mask"][..., 0].numpy() if "mask" in out else np.ones((height, width), dtype=bool)
        depth = resize_map_nearest(depth_maps[idx], height, width)
        confidence = resize_map_nearest(self.metadata["confidence_maps"][idx], height, width)
        confidence = torch.from_numpy(np.where(np.isfinite(depth) & used, confidence, 0.0).astype(np.float32))
        region = low_frequency_map(data["image"], threshold=self.low_frequency_threshold) & torch.from_numpy(used)
        out.update({
            "depth": torch.from_numpy(depth.astype(np.float32))[..., None],
            "confidence": confidence[..., None],
            "low_frequency": region[..., None],
            "depth_patch_region": (region & (confidence >= self.depth_patch_min_confidence))[..., None],
        })
        return out
