"""SparsePoseDataManager: all training pixels in memory, rays mixed with low-frequency depth patches."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Dict, List, Literal, Optional, Tuple, Type, Union

import torch
from nerfstudio.cameras.rays import RayBundle
from nerfstudio.data.datamanagers.base_datamanager import VanillaDataManager, VanillaDataManagerConfig
from nerfstudio.data.utils.dataloaders import FixedIndicesEvalDataloader, RandIndicesEvalDataloader
from nerfstudio.configs.dataparser_configs import AnnotatedDataParserUnion
from nerfstudio.engine.callbacks import TrainingCallback, TrainingCallbackAttributes
from nerfstudio.model_components.ray_generators import RayGenerator
from nerfstudio.utils.rich_utils import CONSOLE

from sparsepose_method.data.dataparser import SparsePoseDataParserConfig
from sparsepose_method.data.dataset import SparsePoseDataset
from sparsepose_method.data.ray_sampler import PixelPool
from sparsepose_method.data.scene_plan import background_colour_fractions, border_pixels, median_luminance


@dataclass
class SparsePoseDataManagerConfig(VanillaDataManagerConfig):
    """Ray batches for sparsepose: random rays plus contiguous patches from textureless regions."""

    _target: Type = field(default_factory=lambda: SparsePoseDataManager)
    dataparser: AnnotatedDataParserUnion = field(default_factory=SparsePoseDataParserConfig)
    """Scene reader (sparsepose-data by default; any nerfstudio dataparser subcommand works)."""
    train_num_rays_per_batch: int = 4096
    """Rays per training step (patch rays included)."""
    eval_num_rays_per_batch: int = 4096
    """Rays per evaluation batch."""
    depth_patch_size: int = 8
    """Side P of the P x P patches used by the Pearson depth loss."""
    depth_patch_ray_fraction: float = 0.25
    """Share of each training batch drawn as depth patches while the low-frequency phase is on; the rest
    are random rays, so the colour loss keeps seeing the whole images."""
    low_frequency_threshold: float = 0.035
    """Smoothed gradient magnitude (intensity per pixel at 512 px on the longer side) below which a pixel
    counts as low-frequency (textureless)."""
    depth_patch_min_confidence: float = 0.0
    """Depth patches only cover low-frequency pixels whose prior confidence is at least this (0: every
    low-frequency pixel, as in the paper, whose learned prior is informative there too)."""
    seed: int = 0
    """Seed of the ray sampler (offset by the process rank, so each rank draws its own rays)."""


@dataclass
class RayBatchSize:
    """Rays per batch, where nerfstudio looks for its pixel sampler's ``num_rays_per_batch``."""

    num_rays_per_batch: int


def image_statistics(images: List[Dict]) -> Dict:
    """What the scene plan needs from the training images: border pixels ``(K_i, 3)``, median luminance and
    the fractions of pixels in low-frequency regions and in depth-patch regions, and the shares of the
    latter that are white or black (None without such maps)."""
    total = sum(d["image"].shape[0] * d["image"].shape[1] for d in images)

    def fraction(key: str) -> Optional[float]:
        counts = [float(d[key].sum()) for d in images if key in d]
        return float(sum(counts) / total) if len(counts) == len(images) else None

    return {
        "border_pixels": [border_pixels(d["image"]) for d in images],
        "median_luminance": [median_luminance(d["image"]) for d in images],
        "low_frequency_fraction": fraction("low_frequency"),
        "patch_region_fraction": fraction("depth_patch_region"),
        "patch_region_colours": background_colour_fractions(
            torch.cat([d["image"][..., :3][d["depth_patch_region"][..., 0]] for d in images])
        ) if all("depth_patch_region" in d for d in images) else None,
    }


class SparsePoseDataManager(VanillaDataManager[SparsePoseDataset]):
    """Keeps every training pixel in a :class:`PixelPool` (any image sizes) and asks the model whether
    the low-frequency phase is on to decide if a batch carries depth patches."""

    config: SparsePoseDataManagerConfig

    def __init__(
        self,
        config: SparsePoseDataManagerConfig,
        device: Union[torch.device, str] = "cpu",
        test_mode: Literal["test", "val", "inference"] = "val",
        world_size: int = 1,
        local_rank: int = 0,
        **kwargs,
    ):
        self._phase_fn: Optional[Callable[[int], bool]] = None
        # Each process of a distributed run draws its own rays and patches.
        rank = torch.distributed.get_rank() if torch.distributed.is_initialized() else local_rank
        self._generator = torch.Generator().manual_seed(config.seed + rank)
        super().__init__(config, device, test_mode, world_size, local_rank, **kwargs)

    def create_train_dataset(self) -> SparsePoseDataset:
        dataset = super().create_train_dataset()
        dataset.low_frequency_threshold = self.config.low_frequency_threshold
        dataset.depth_patch_min_confidence = self.config.depth_patch_min_confidence
        return dataset

    def setup_train(self) -> None:
        CONSOLE.print("Setting up training dataset...")
        # nerfstudio tools (e.g. ns-export pointcloud) size batches through train_pixel_sampler.
        self.train_pixel_sampler = RayBatchSize(self.config.train_num_rays_per_batch)
        images = [self.train_dataset[i] for i in range(len(self.train_dataset))]
        self.train_image_stats = image_statistics(images)
        self.train_pool = PixelPool(images, camera_indices=range(len(images)), patch_size=self.config.depth_patch_size)
        del images
        self.train_ray_generator = RayGenerator(self.train_dataset.cameras.to(self.device))
        if "depth" in self.train_pool.values and not self.train_pool.can_sample_patches:
            CONSOLE.print(
                "[yellow]sparsepose: no textureless region fits a depth patch in the training images; "
                "the Pearson depth loss has nothing to sample."
            )

    def setup_eval(self) -> None:
        CONSOLE.print("Setting up evaluation dataset...")
        images = [self.eval_dataset[i] for i in range(len(self.eval_dataset))]
        self.eval_pool = PixelPool(images, camera_indices=range(len(images)), patch_size=self.config.depth_patch_size)
        self.eval_ray_generator = RayGenerator(self.eval_dataset.cameras.to(self.device))
        self.fixed_indices_eval_dataloader = FixedIndicesEvalDataloader(input_dataset=self.eval_dataset, device=self.device)
        self.eval_dataloader = RandIndicesEvalDataloader(input_dataset=self.eval_dataset, device=self.device)

    def get_training_callbacks(self, training_callback_attributes: TrainingCallbackAttributes) -> List[TrainingCallback]:
        pipeline = training_callback_attributes.pipeline
        model = getattr(pipeline, "model", None) if pipeline is not None else None
        model = getattr(model, "module", model)  # unwrap DistributedDataParallel
        self._phase_fn = getattr(model, "low_frequency_phase_active", None)
        return []

    def _to_device(self, batch: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
        return {key: value.to(self.device) for key, value in batch.items()}

    def next_train(self, step: int) -> Tuple[RayBundle, Dict]:
        self.train_count += 1
        num_rays = self.train_pixel_sampler.num_rays_per_batch
        patches = 0
        if self._phase_fn is not None and self._phase_fn(step):
            patches = int(self.config.depth_patch_ray_fraction * num_rays) // self.config.depth_patch_size**2
        batch = self.train_pool.sample(num_rays, patches, self._generator)
        batch = self._to_device(batch)
        return self.train_ray_generator(batch["indices"]), batch

    def next_eval(self, step: int) -> Tuple[RayBundle, Dict]:
        self.eval_count += 1
        batch = self._to_device(self.eval_pool.sample(self.config.eval_num_rays_per_batch, 0, self._generator))
        return self.eval_ray_generator(batch["indices"]), batch
