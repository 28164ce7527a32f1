"""SparsePoseDataManager: all training pixels in memory, rays mixed with low-frequency depth patches and,
when the model asks for them, patches seen from virtual cameras (``unseen_views``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Dict, List, Literal, Optional, Tuple, Type, Union

import torch
from nerfstudio.cameras.cameras import Cameras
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
from sparsepose_method.data.unseen_views import sample_unseen_poses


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
    unseen_patch_ray_fraction: float = 0.25
    """Share of each training batch rendered as depth patches from virtual cameras around the training
    ones, when the model's unseen-view smoothness is on (``--pipeline.model.unseen-smoothness-loss-mult``);
    the total number of rays per step stays ``train_num_rays_per_batch``."""
    unseen_view_spread: float = 0.5
    """How far virtual cameras stray from the training cameras' hull: the standard deviation of their
    offset, in units of the RMS distance of the training centres from their mean (``unseen_views``)."""
    seed: int = 0
    """Seed of the ray sampler (offset by the process rank, so each rank draws its own rays)."""


@dataclass
class RayBatchSize:
    """Rays per batch, where nerfstudio looks for its pixel sampler's ``num_rays_per_batch``."""

    num_rays_per_batch: int


def image_statistics(images: List[Dict]) -> Dict:
    """What the scene plan needs from the training images (their unmasked pixels): border pixels ``(K_i, 3)``, median luminance and
    the fractions of pixels in low-frequency regions and in depth-patch regions, and the shares of the
    latter that are white or black (None without such maps)."""
    total = sum(float(d["mask"].sum()) if "mask" in d else d["image"].shape[0] * d["image"].shape[1] for d in images)

    def fraction(key: str) -> Optional[float]:
        counts = [float(d[key].sum()) for d in images if key in d]
        return float(sum(counts) / total) if len(counts) == len(images) else None

    return {  # masked pixels (nerfstudio's masks) are no evidence of the scene
        "border_pixels": [border_pixels(d["image"], used=d.get("mask")) for d in images],
        "median_luminance": [median_luminance(d["image"], used=d.get("mask")) for d in images],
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
        self._unseen_fn: Optional[Callable[[], bool]] = None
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
        self.train_focus_distances = self._focus_distances()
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
        self._unseen_fn = getattr(model, "unseen_smoothness_active", None)
        return []

    def _focus_distances(self) -> torch.Tensor:
        """``(N,)`` how far ahead of each training camera its subject is: the median of its prior's depth,
        else the geometric mean of its near/far bounds, else its distance from the scene's origin."""
        cameras = self.train_dataset.cameras
        distances = cameras.camera_to_worlds[:, :, 3].norm(dim=-1)
        near_far = (cameras.metadata or {}).get("near_far")
        if near_far is not None:
            distances = near_far.reshape(-1, 2).clamp(min=1e-6).prod(dim=-1).sqrt()
        depth = self.train_pool.values.get("depth")
        if depth is not None:
            for i in range(len(cameras)):
                values = depth[self.train_pool.offsets[i] : self.train_pool.offsets[i + 1], 0]
                values = values[torch.isfinite(values) & (values > 0)]
                if len(values) > 0:
                    distances[i] = values.median()
        return distances.float()

    def unseen_view_rays(self, num_patches: int) -> RayBundle:
        """Rays of ``num_patches`` square patches (side ``depth_patch_size``, rays patch after patch), each
        at a random place in the image of a virtual camera drawn by ``unseen_views.sample_unseen_poses``.
        A virtual camera takes the intrinsics, distortion and camera index of its nearest training camera
        (so appearance and camera refinement treat it as that camera) and the rig's widest near/far."""
        cameras = self.train_dataset.cameras
        poses, nearest = sample_unseen_poses(
            cameras.camera_to_worlds, self.train_focus_distances, num_patches, self._generator, self.config.unseen_view_spread
        )
        metadata = {key: value[nearest] for key, value in (cameras.metadata or {}).items()}
        if "optical_axis" in metadata:  # the virtual camera's own axis (OpenGL: it looks along -z)
            metadata["optical_axis"] = -poses[:, :3, 2].to(metadata["optical_axis"])
        if "near_far" in metadata:
            near_far = cameras.metadata["near_far"].reshape(-1, 2)
            metadata["near_far"] = torch.stack([near_far[:, 0].min(), near_far[:, 1].max()]).expand(num_patches, 2).clone()
        virtual = Cameras(
            camera_to_worlds=poses, fx=cameras.fx[nearest], fy=cameras.fy[nearest], cx=cameras.cx[nearest],
            cy=cameras.cy[nearest], width=cameras.width[nearest], height=cameras.height[nearest],
            distortion_params=None if cameras.distortion_params is None else cameras.distortion_params[nearest],
            camera_type=cameras.camera_type[nearest], metadata=metadata,
        )
        side = self.config.depth_patch_size
        corner = torch.rand(num_patches, 2, generator=self._generator)
        free = torch.cat([virtual.height, virtual.width], dim=1).float() - side
        corner = (corner * (free.clamp(min=0) + 1)).floor()
        dy, dx = torch.meshgrid(torch.arange(side), torch.arange(side), indexing="ij")
        offsets = torch.stack([dy, dx], dim=-1).reshape(1, -1, 2).float()
        coords = (corner[:, None, :] + offsets + 0.5).reshape(-1, 2)
        virtual_index = torch.arange(num_patches).repeat_interleave(side * side)[:, None]
        bundle = virtual.to(self.device).generate_rays(camera_indices=virtual_index.to(self.device), coords=coords.to(self.device))
        bundle.camera_indices = nearest.to(self.device).repeat_interleave(side * side)[:, None]
        return bundle

    def _to_device(self, batch: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
        return {key: value.to(self.device) for key, value in batch.items()}

    def next_train(self, step: int) -> Tuple[RayBundle, Dict]:
        self.train_count += 1
        num_rays = self.train_pixel_sampler.num_rays_per_batch
        side = self.config.depth_patch_size
        patches = 0
        if self._phase_fn is not None and self._phase_fn(step):
            patches = int(self.config.depth_patch_ray_fraction * num_rays) // side**2
        unseen = 0
        if self._unseen_fn is not None and self._unseen_fn():
            unseen = int(self.config.unseen_patch_ray_fraction * num_rays) // side**2
        batch = self.train_pool.sample(num_rays - unseen * side**2, patches, self._generator)
        batch = self._to_device(batch)
        ray_bundle = self.train_ray_generator(batch["indices"])
        if unseen > 0:
            ray_bundle = append_unseen_rays(ray_bundle, self.unseen_view_rays(unseen))
            batch["unseen_patch_side"] = torch.tensor(side)
        return ray_bundle, batch

    def next_eval(self, step: int) -> Tuple[RayBundle, Dict]:
        self.eval_count += 1
        batch = self._to_device(self.eval_pool.sample(self.config.eval_num_rays_per_batch, 0, self._generator))
        return self.eval_ray_generator(batch["indices"]), batch


def append_unseen_rays(photo_rays: RayBundle, unseen_rays: RayBundle) -> RayBundle:
    """One bundle: the photos' rays, then the virtual cameras' rays, with ``metadata["unseen_view"]``
    ``(R, 1)`` bool marking the latter (the model splits the outputs there). Both bundles must carry
    the same metadata keys (rays from the same cameras' metadata do)."""
    photo_meta, unseen_meta = photo_rays.metadata or {}, unseen_rays.metadata or {}
    if set(photo_meta) != set(unseen_meta):
        raise ValueError(f"ray metadata differ: {sorted(photo_meta)} vs {sorted(unseen_meta)}")
    metadata = {key: torch.cat([photo_meta[key], unseen_meta[key].to(photo_meta[key])]) for key in photo_meta}
    flags = torch.zeros(len(photo_rays) + len(unseen_rays), 1, dtype=torch.bool, device=photo_rays.origins.device)
    flags[len(photo_rays):] = True
    metadata["unseen_view"] = flags
    return RayBundle(
        origins=torch.cat([photo_rays.origins, unseen_rays.origins]),
        directions=torch.cat([photo_rays.directions, unseen_rays.directions]),
        pixel_area=torch.cat([photo_rays.pixel_area, unseen_rays.pixel_area]),
        camera_indices=torch.cat([photo_rays.camera_indices, unseen_rays.camera_indices.to(photo_rays.camera_indices)]),
        metadata=metadata,
    )
