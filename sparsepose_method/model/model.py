"""SparsePoseModel: proposal-sampled NeRF with frequency annealing and the paper's depth losses.

The nerfstudio classes here only wire the pure pieces together: schedules (``schedules.py``), losses
(``losses.py``), encodings (``encodings.py``), the field (``field.py``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Literal, Optional, Tuple, Type

import numpy as np
import torch
from nerfstudio.cameras.camera_optimizers import CameraOptimizer, CameraOptimizerConfig
from nerfstudio.cameras.rays import RayBundle
from nerfstudio.engine.callbacks import TrainingCallback, TrainingCallbackAttributes, TrainingCallbackLocation
from nerfstudio.field_components.field_heads import FieldHeadNames
from nerfstudio.field_components.spatial_distortions import SceneContraction
from nerfstudio.model_components.losses import MSELoss, distortion_loss, interlevel_loss
from nerfstudio.model_components.ray_samplers import (
    LinearDisparitySampler,
    ProposalNetworkSampler,
    UniformLinDispPiecewiseSampler,
    UniformSampler,
)
from nerfstudio.model_components.renderers import AccumulationRenderer, DepthRenderer, RGBRenderer
from nerfstudio.model_components.scene_colliders import SceneCollider
from nerfstudio.models.base_model import Model, ModelConfig
from nerfstudio.utils import colormaps
from torch.nn import Parameter

from sparsepose_method.image_metrics import LazyLPIPS, masked_image_metrics, psnr
from sparsepose_method.model.field import ProposalDensityField, SparsePoseField
from sparsepose_method.model.focal_refinement import scale_ray_focal
from sparsepose_method.model.losses import (
    axial_directions_norm,
    confidence_depth_loss,
    depth_smoothness_loss,
    free_space_loss,
    pearson_depth_loss,
    z_depth_to_ray_distance,
)
from sparsepose_method.model.schedules import (
    annealing_progress,
    confidence_loss_weight,
    low_frequency_phase,
    num_active_bands,
)


class PriorNearFarCollider(SceneCollider):
    """Near/far per ray from the scene prior's per-camera z-depth bounds.

    Rays generated from a dataset camera carry ``metadata["near_far"]`` ``(R, 2)`` (z-depths); others
    (viewer, camera paths) use ``global_near_far`` ``(2,)``. z-depths become ray distances through
    ``metadata["directions_norm"]`` when present, which is first set from ``metadata["optical_axis"]``
    when the cameras carry one (fisheye lenses: :func:`~sparsepose_method.model.losses.axial_directions_norm`);
    the depth losses read the same norms.
    """

    def __init__(self, global_near_far: torch.Tensor) -> None:
        super().__init__()
        self.register_buffer("global_near_far", global_near_far.clone().float().reshape(2))

    def set_nears_and_fars(self, ray_bundle: RayBundle) -> RayBundle:
        metadata = ray_bundle.metadata or {}
        ones = torch.ones_like(ray_bundle.origins[..., :1])
        if "near_far" in metadata:
            z_near, z_far = metadata["near_far"][..., 0:1], metadata["near_far"][..., 1:2]
        else:
            z_near, z_far = ones * self.global_near_far[0], ones * self.global_near_far[1]
        if "optical_axis" in metadata:  # fisheye cameras in the set: nerfstudio's norms are 1 for them
            metadata["directions_norm"] = axial_directions_norm(ray_bundle.directions, metadata["optical_axis"].to(ones))
        if "directions_norm" in metadata:
            z_near = z_depth_to_ray_distance(z_near, metadata["directions_norm"])
            z_far = z_depth_to_ray_distance(z_far, metadata["directions_norm"])
        ray_bundle.nears = z_near.to(ones)
        ray_bundle.fars = z_far.to(ones)
        return ray_bundle


@dataclass
class SparsePoseModelConfig(ModelConfig):
    """SparsePose-NeRF model: annealed encoding, proposal sampling, L_U and L_M depth losses."""

    _target: Type = field(default_factory=lambda: SparsePoseModel)
    # --- field
    encoding: Literal["hash", "positional"] = "hash"
    """Position encoding: hash (multi-resolution hash grid, fast) or positional (NeRF sin/cos, the paper)."""
    num_levels: int = 16
    """Hash grid levels (the annealed bands of the hash encoding)."""
    base_res: int = 16
    """Resolution of the coarsest hash level."""
    max_res: int = 1024
    """Resolution of the finest hash level (1024 beat 2048 on 3-view fern: finer levels only fit noise)."""
    log2_hashmap_size: int = 17
    """log2 of the hash table size per level (2^17 holds 3 views; 2^19 trained 1.9x slower for no gain)."""
    features_per_level: int = 2
    """Features per hash level."""
    num_frequencies: int = 10
    """Frequencies of the positional encoding (L_max)."""
    hidden_dim: int = 64
    """Width of the density MLP."""
    num_layers: int = 2
    """Depth of the density MLP."""
    hidden_dim_color: int = 64
    """Width of the colour MLP."""
    num_layers_color: int = 3
    """Depth of the colour MLP."""
    appearance_embedding: Optional[bool] = None
    """Per-image appearance embedding (helps when exposure differs between photos); None = scene plan decides."""
    appearance_embed_dim: int = 16
    """Size of the appearance embedding when it is on."""
    average_init_density: float = 0.01
    """Initial mean density (small values avoid early floaters)."""
    scene_contraction: Optional[bool] = None
    """Contract space beyond the unit box (unbounded scenes); False = clip to the scene box; None = scene plan decides."""
    implementation: Literal["tcnn", "torch"] = "torch"
    """Hash grid implementation: torch (CPU and GPU) or tcnn (CUDA, if tiny-cuda-nn is installed)."""
    # --- sampling
    num_proposal_samples_per_ray: Tuple[int, ...] = (64, 32)
    """Samples per ray for each proposal network round."""
    num_nerf_samples_per_ray: int = 24
    """Samples per ray for the radiance field."""
    num_proposal_iterations: int = 2
    """Proposal rounds."""
    proposal_net_args_list: List[Dict] = field(
        default_factory=lambda: [
            {"hidden_dim": 16, "log2_hashmap_size": 17, "num_levels": 5, "max_res": 128, "use_linear": False},
            {"hidden_dim": 16, "log2_hashmap_size": 17, "num_levels": 5, "max_res": 256, "use_linear": False},
        ]
    )
    """Arguments of the proposal density fields."""
    initial_sampler: Optional[Literal["uniform", "disparity", "piecewise"]] = None
    """First proposal round's spacing between near and far: uniform (bounded), disparity (forward-facing),
    piecewise (unbounded); None = scene plan decides."""
    proposal_update_every: int = 5
    """Update proposal networks every n steps after warmup."""
    proposal_warmup: int = 5000
    """Steps over which the proposal update interval grows from 1 to proposal_update_every."""
    proposal_weights_anneal_slope: float = 10.0
    """Slope of the proposal-weight annealing (mip-NeRF 360 eq. 18)."""
    proposal_weights_anneal_max_num_iters: int = 1000
    """Steps over which proposal weights are annealed."""
    use_single_jitter: bool = True
    """One jitter per ray (instead of per sample) for stratified sampling."""
    background_color: Optional[Literal["random", "last_sample", "black", "white"]] = None
    """Background behind the last sample (white/black for uniform backgrounds); None = scene plan decides."""
    interlevel_loss_mult: float = 1.0
    """Proposal (interlevel) loss weight."""
    distortion_loss_mult: float = 0.002
    """Distortion loss weight."""
    # --- paper components (each switchable for ablations)
    frequency_annealing: bool = True
    """Coarse-to-fine frequency annealing of the position encoding."""
    annealing_window: Literal["linear", "cosine"] = "cosine"
    """Band window: linear (FreeNeRF mask) or cosine (BARF/Nerfies window)."""
    annealing_fraction: float = 0.5
    """Fraction of training over which all bands get unmasked."""
    annealing_start_bands: float = 4.0
    """Bands active at step 0 (the coarsest levels/frequencies)."""
    low_frequency_regularization: Optional[bool] = None
    """Patch sampling from textureless regions + Pearson depth loss L_U in the first half of training;
    None = on when the scene has a depth prior and textureless regions (scene plan)."""
    pearson_loss_mult: float = 0.1
    """Weight of L_U. A fifth of it (``sparsepose-weak-lu``) fitted the training views better; on held-out
    views nothing separated the two (the beer can -3.0 / -3.6 dB in 5-minute budgets, +2.3 / +2.5 dB at
    650 fixed steps, inside that scene's spread of 5 dB between trajectories of one seed and 8 dB
    between seeds): benchmarks/results/lu_weight/notes.md, benchmarks/results/provisional_schedule/notes.md."""
    low_frequency_end_fraction: float = 0.5
    """L_U and patch sampling are on while step <= this fraction of training."""
    depth_loss_span: Literal["schedule", "run"] = "run"
    """Steps the depth losses' two phases (L_U and its patches, then the L_M ramp) are laid over: ``run``,
    the steps the run trains once a budget has measured them (the paper's two phases inside every run,
    while the annealing and learning rates keep the schedules' T, at least ``schedule_min_steps``);
    ``schedule``, the schedules' T, so that a 5-minute CPU run of 400-1000 steps under the 1500-step
    floor keeps L_U to its end and never reaches L_M. Measured with ``run`` against ``schedule`` on the
    beer can, six seeds: held-out +0.7 to +8.4 dB (29.1-30.1 against 21.6-28.8), training views +1.1
    to +2.6; against b7cf077 pose-free, 5 minutes, seeds 0 / 1: horns +0.55 / +0.49, fern +0.29 / +0.04,
    the temple +0.04 / +0.47, DTU level over four seeds (mean -0.03 dB), lego -0.06 / -0.05 (-0.03 / -0.07
    with the reference cameras; capped at b7cf077's steps it is +0.01 / +0.08: this tree trains more
    steps in 5 minutes, and lego's held-out PSNR falls once the last hash levels open)
    (benchmarks/results/depth_loss_phases/notes.md)."""
    confidence_depth_loss: Optional[bool] = None
    """Confidence-weighted depth loss L_M in the second half, weight rising linearly from 0; None = on when
    the scene has a depth prior (scene plan)."""
    confidence_loss_max_mult: float = 0.1
    """Weight of L_M at the end of training (paper: 0.1)."""
    confidence_loss_kind: Literal["l1", "l2"] = "l1"
    """Penalty of L_M on the depth error."""
    free_space_loss_mult: float = 0.0
    """Weight of the free-space loss (opacity in front of the prior's surface, FreeNeRF's occlusion
    regularization bounded by the prior; see ``losses.free_space_loss``) over the whole run; 0 = off
    (it is still logged as the metric ``free_space_opacity``)."""
    free_space_margin: float = 0.2
    """Relative depth short of the prior's surface where the free-space loss's stretch ends."""
    unseen_smoothness_loss_mult: float = 0.0
    """Weight of the depth smoothness of patches seen from virtual cameras around the training ones
    (RegNeRF's unseen-view regularization, ``losses.depth_smoothness_loss``) over the whole run; the
    datamanager then spends ``unseen_patch_ray_fraction`` of each batch on those patches; 0 = off."""
    schedule_steps: Optional[int] = None
    """Training length T for the schedules (default: the trainer's max-num-iterations)."""
    camera_refinement: Optional[bool] = None
    """Refine camera poses during training (SO3xR3); None = scene plan decides (off for dataset poses and
    accurate front-end poses)."""
    camera_optimizer: CameraOptimizerConfig = field(default_factory=lambda: CameraOptimizerConfig(mode="off"))
    """Camera optimizer settings (its mode follows camera_refinement when that is set)."""
    focal_refinement: Optional[bool] = None
    """Learn one scale of the training cameras' shared focal length (optimizer group ``focal_opt``);
    None = scene plan decides (on when the front end marked its focal length unreliable)."""


# Values of the scene-plan options when no plan resolved them (a model built outside SparsePosePipeline).
UNPLANNED_DEFAULTS = {
    "scene_contraction": True,
    "initial_sampler": "piecewise",
    "background_color": "last_sample",
    "appearance_embedding": False,
    "low_frequency_regularization": True,
    "confidence_depth_loss": True,
    "focal_refinement": False,
}


class SparsePoseModel(Model):
    """SparsePose-NeRF. See :class:`SparsePoseModelConfig` for the options."""

    config: SparsePoseModelConfig

    def option(self, name: str):
        """A scene-plan option's value: the config's, or its unplanned default when it is None (auto)."""
        value = getattr(self.config, name)
        return UNPLANNED_DEFAULTS[name] if value is None else value

    def populate_modules(self) -> None:
        super().populate_modules()
        metadata = self.kwargs.get("metadata", {}) or {}
        near_far = np.asarray(metadata.get("near_far", [[0.05, 10.0]]), dtype=np.float64).reshape(-1, 2)
        global_near_far = torch.tensor([near_far[:, 0].min(), near_far[:, 1].max()], dtype=torch.float32)
        self.collider = PriorNearFarCollider(global_near_far)

        # Schedule state lives in buffers so checkpoints carry it to ns-render / ns-eval / viewer / resume.
        total = self.config.schedule_steps if self.config.schedule_steps is not None else 0
        self.register_buffer("schedule_total_steps", torch.tensor(int(total), dtype=torch.long))
        # The steps a time budget trains (T; 0 = not a budget), fewer than the schedules' where a short
        # budget trains as the first part of a longer run: a resumed run stops where it would have.
        self.register_buffer("run_total_steps", torch.tensor(0, dtype=torch.long))
        self.register_buffer("train_step", torch.tensor(0, dtype=torch.long))

        contraction = SceneContraction(order=float("inf")) if self.option("scene_contraction") else None
        self.field = SparsePoseField(
            self.scene_box.aabb,
            encoding=self.config.encoding,
            num_levels=self.config.num_levels,
            base_res=self.config.base_res,
            max_res=self.config.max_res,
            log2_hashmap_size=self.config.log2_hashmap_size,
            features_per_level=self.config.features_per_level,
            num_frequencies=self.config.num_frequencies,
            hidden_dim=self.config.hidden_dim,
            num_layers=self.config.num_layers,
            hidden_dim_color=self.config.hidden_dim_color,
            num_layers_color=self.config.num_layers_color,
            num_images=self.num_train_data,
            appearance_embedding_dim=self.config.appearance_embed_dim if self.option("appearance_embedding") else 0,
            average_init_density=self.config.average_init_density,
            spatial_distortion=contraction,
            implementation=self.config.implementation,
        )
        if self.config.camera_refinement is not None:
            self.config.camera_optimizer.mode = "SO3xR3" if self.config.camera_refinement else "off"
        self.camera_optimizer: CameraOptimizer = self.config.camera_optimizer.setup(
            num_cameras=self.num_train_data, device="cpu"
        )
        self.log_focal_scale: Optional[Parameter] = None
        if self.option("focal_refinement"):
            rotations = metadata.get("train_rotations")
            if rotations is None:
                raise ValueError("focal refinement needs the training cameras' rotations (dataparser metadata train_rotations)")
            self.register_buffer("train_rotations", torch.as_tensor(np.asarray(rotations), dtype=torch.float32), persistent=False)
            self.log_focal_scale = Parameter(torch.zeros(()))
        self.proposal_networks = torch.nn.ModuleList()
        for i in range(self.config.num_proposal_iterations):
            args = self.config.proposal_net_args_list[min(i, len(self.config.proposal_net_args_list) - 1)]
            self.proposal_networks.append(
                ProposalDensityField(
                    self.scene_box.aabb,
                    spatial_distortion=contraction,
                    average_init_density=self.config.average_init_density,
                    implementation=self.config.implementation,
                    **args,
                )
            )
        self.density_fns = [network.density_fn for network in self.proposal_networks]

        initial_sampler = {
            "uniform": UniformSampler,
            "disparity": LinearDisparitySampler,
            "piecewise": UniformLinDispPiecewiseSampler,
        }[self.option("initial_sampler")](single_jitter=self.config.use_single_jitter)
        warmup, every = self.config.proposal_warmup, self.config.proposal_update_every

        def update_schedule(step: int) -> float:
            return float(np.clip(np.interp(step, [0, warmup], [0, every]), 1, every))

        self.proposal_sampler = ProposalNetworkSampler(
            num_nerf_samples_per_ray=self.config.num_nerf_samples_per_ray,
            num_proposal_samples_per_ray=self.config.num_proposal_samples_per_ray,
            num_proposal_network_iterations=self.config.num_proposal_iterations,
            single_jitter=self.config.use_single_jitter,
            update_sched=update_schedule,
            initial_sampler=initial_sampler,
        )

        self.renderer_rgb = RGBRenderer(background_color=self.option("background_color"))
        self.renderer_accumulation = AccumulationRenderer()
        self.renderer_depth = DepthRenderer(method="median")
        self.renderer_expected_depth = DepthRenderer(method="expected")
        self.rgb_loss = MSELoss()
        self.lpips = LazyLPIPS()
        self._apply_schedules(0)

    # ------------------------------------------------------------------------------- schedules
    @property
    def total_steps(self) -> int:
        """T of the schedules (0 = no schedule: every schedule at its end value)."""
        return int(self.schedule_total_steps.item())

    @property
    def depth_loss_steps(self) -> int:
        """T over which L_U's phase and L_M's ramp are laid (``depth_loss_span``): the schedules' T, or
        the run's own steps where ``run`` and a budget has measured them (until then the schedules')."""
        run_steps = int(self.run_total_steps.item())
        if self.config.depth_loss_span == "run" and run_steps > 0:
            return run_steps
        return self.total_steps

    def set_total_steps(self, total_steps: int, run_steps: Optional[int] = None) -> None:
        """Set T of the schedules (a time budget measures it once training has started) and the steps
        the run trains (``run_steps``, default T); an explicit ``schedule_steps`` wins over T."""
        self.run_total_steps.fill_(int(total_steps if run_steps is None else run_steps))
        if self.config.schedule_steps is not None:
            return
        self.schedule_total_steps.fill_(int(total_steps))
        self._apply_schedules(int(self.train_step.item()))

    def low_frequency_phase_active(self, step: Optional[int] = None) -> bool:
        """Whether patch sampling and L_U are on at ``step`` (default: the current training step)."""
        step = int(self.train_step.item()) if step is None else step
        return self.option("low_frequency_regularization") and low_frequency_phase(
            step, self.depth_loss_steps, self.config.low_frequency_end_fraction
        )

    def unseen_smoothness_active(self) -> bool:
        """Whether training batches should carry patches from virtual cameras."""
        return self.config.unseen_smoothness_loss_mult > 0

    def confidence_loss_weight(self, step: Optional[int] = None) -> float:
        """lambda of L_M at ``step`` (0 when L_M is disabled)."""
        if not self.option("confidence_depth_loss"):
            return 0.0
        step = int(self.train_step.item()) if step is None else step
        return confidence_loss_weight(
            step, self.depth_loss_steps, self.config.confidence_loss_max_mult, self.config.low_frequency_end_fraction
        )

    def _apply_schedules(self, step: int) -> None:
        self.train_step.fill_(int(step))
        if self.config.frequency_annealing:
            progress = annealing_progress(step, self.total_steps, self.config.annealing_fraction)
            alpha = num_active_bands(progress, self.field.num_bands, self.config.annealing_start_bands)
        else:
            alpha = float(self.field.num_bands)
        self.field.set_active_bands(alpha, self.config.annealing_window)

    def get_training_callbacks(
        self, training_callback_attributes: TrainingCallbackAttributes
    ) -> List[TrainingCallback]:
        trainer = training_callback_attributes.trainer
        resumed = trainer is not None and getattr(trainer, "_start_step", 0) > 0 and self.total_steps > 0
        # A resumed run keeps the T it was started with (restored from the checkpoint's buffer).
        if self.config.schedule_steps is None and trainer is not None and not resumed:
            self.schedule_total_steps.fill_(int(trainer.config.max_num_iterations))
        slope = self.config.proposal_weights_anneal_slope
        anneal_steps = self.config.proposal_weights_anneal_max_num_iters

        def before_step(step: int) -> None:
            self._apply_schedules(step)
            fraction = float(np.clip(step / max(anneal_steps, 1), 0.0, 1.0))
            self.proposal_sampler.set_anneal(slope * fraction / ((slope - 1.0) * fraction + 1.0))

        return [
            TrainingCallback([TrainingCallbackLocation.BEFORE_TRAIN_ITERATION], before_step, update_every_num_iters=1),
            TrainingCallback(
                [TrainingCallbackLocation.AFTER_TRAIN_ITERATION], self.proposal_sampler.step_cb, update_every_num_iters=1
            ),
        ]

    def get_param_groups(self) -> Dict[str, List[Parameter]]:
        groups = {
            "proposal_networks": list(self.proposal_networks.parameters()),
            "fields": list(self.field.parameters()),
        }
        self.camera_optimizer.get_param_groups(param_groups=groups)
        if self.log_focal_scale is not None:
            groups["focal_opt"] = [self.log_focal_scale]
        return groups

    # ------------------------------------------------------------------------------- rendering
    def get_outputs(self, ray_bundle: RayBundle) -> Dict[str, torch.Tensor]:
        unseen = (ray_bundle.metadata or {}).pop("unseen_view", None)
        outputs = self._render(ray_bundle)
        if unseen is not None:
            # The datamanager appends the virtual cameras' rays after the photos' (append_unseen_rays):
            # only their depth is used; every other output and loss sees the photos' rays alone, so every
            # per-ray output (a tensor, or a list of them, one row per ray) is cut to the photos' rows.
            num_rays, num_photo_rays = len(unseen), int((~unseen).sum())
            unseen_depth = outputs["expected_depth"][num_photo_rays:]
            for key, value in outputs.items():
                if isinstance(value, list):
                    outputs[key] = [item[:num_photo_rays] for item in value]
                elif torch.is_tensor(value) and value.shape[:1] == (num_rays,):
                    outputs[key] = value[:num_photo_rays]
            outputs["unseen_expected_depth"] = unseen_depth
        return outputs

    def apply_training_ray_corrections(self, ray_bundle: RayBundle) -> None:
        """Apply what training learns about the training cameras (the shared focal's scale, the pose
        refinement) to rays of the training views, in place. Training applies it to every batch; an
        evaluation of the training views' fit (``eval.progress``, eval mode) calls it itself."""
        if self.log_focal_scale is not None and ray_bundle.camera_indices is not None:
            cams = ray_bundle.camera_indices[..., 0].long()
            ray_bundle.directions = scale_ray_focal(ray_bundle.directions, self.train_rotations[cams], self.log_focal_scale)
        self.camera_optimizer.apply_to_raybundle(ray_bundle)

    def _render(self, ray_bundle: RayBundle) -> Dict[str, torch.Tensor]:
        if self.training:
            self.apply_training_ray_corrections(ray_bundle)
        ray_samples, weights_list, ray_samples_list = self.proposal_sampler(ray_bundle, density_fns=self.density_fns)
        field_outputs = self.field.forward(ray_samples)
        weights = ray_samples.get_weights(field_outputs[FieldHeadNames.DENSITY])
        weights_list.append(weights)
        ray_samples_list.append(ray_samples)

        outputs: Dict[str, torch.Tensor] = {
            "rgb": self.renderer_rgb(rgb=field_outputs[FieldHeadNames.RGB], weights=weights),
            "accumulation": self.renderer_accumulation(weights=weights),
            "expected_depth": self.renderer_expected_depth(weights=weights, ray_samples=ray_samples),
        }
        if not self.training:  # the median depth serves the viewer and renders, not any training loss
            outputs["depth"] = self.renderer_depth(weights=weights, ray_samples=ray_samples)
        metadata = ray_bundle.metadata or {}
        if self.training and "directions_norm" in metadata:  # for the depth losses, not a viewer output
            outputs["directions_norm"] = metadata["directions_norm"]
        if self.training:
            outputs["weights_list"] = weights_list  # type: ignore[assignment]
            outputs["ray_samples_list"] = ray_samples_list  # type: ignore[assignment]
        return outputs

    # ------------------------------------------------------------------------------- losses
    def get_metrics_dict(self, outputs, batch) -> Dict[str, torch.Tensor]:
        gt_rgb = self.renderer_rgb.blend_background(batch["image"].to(self.device))
        metrics = {"psnr": psnr(outputs["rgb"].detach(), gt_rgb)}
        if self.training:
            metrics["distortion"] = distortion_loss(outputs["weights_list"], outputs["ray_samples_list"])
            metrics["annealing_bands"] = self.field.position_encoding.band_weights.sum()
            metrics["confidence_loss_weight"] = torch.tensor(self.confidence_loss_weight())
            prior_distance = self._prior_ray_distance(outputs, batch)
            if prior_distance is not None and "confidence" in batch:
                metrics["free_space_opacity"] = free_space_loss(
                    outputs["weights_list"][-1],
                    outputs["ray_samples_list"][-1].frustums.ends,
                    prior_distance,
                    batch["confidence"].to(self.device).reshape(-1, 1),
                    self.config.free_space_margin,
                )
        self.camera_optimizer.get_metrics_dict(metrics)
        if self.log_focal_scale is not None:
            metrics["focal_scale"] = self.log_focal_scale.detach().exp()
        return metrics

    def _prior_ray_distance(self, outputs, batch) -> Optional[torch.Tensor]:
        """``(R, 1)`` prior depth as ray distance for the batch's rays, or None without a prior."""
        if "depth" not in batch:
            return None
        prior_z = batch["depth"].to(self.device).reshape(-1, 1)
        norms = outputs.get("directions_norm")
        return prior_z if norms is None else z_depth_to_ray_distance(prior_z, norms.reshape(-1, 1))

    def get_loss_dict(self, outputs, batch, metrics_dict=None) -> Dict[str, torch.Tensor]:
        image = batch["image"].to(self.device)
        pred_rgb, gt_rgb = self.renderer_rgb.blend_background_for_loss_computation(
            pred_image=outputs["rgb"], pred_accumulation=outputs["accumulation"], gt_image=image
        )
        losses = {"rgb_loss": self.rgb_loss(gt_rgb, pred_rgb)}
        if not self.training:
            return losses
        losses["interlevel_loss"] = self.config.interlevel_loss_mult * interlevel_loss(
            outputs["weights_list"], outputs["ray_samples_list"]
        )
        assert metrics_dict is not None and "distortion" in metrics_dict
        losses["distortion_loss"] = self.config.distortion_loss_mult * metrics_dict["distortion"]

        prior_distance = self._prior_ray_distance(outputs, batch)
        pred_depth = outputs["expected_depth"].reshape(-1, 1)
        if prior_distance is not None and self.low_frequency_phase_active() and "patch_index" in batch:
            patch_index = batch["patch_index"].to(self.device).reshape(-1)
            in_patch = patch_index >= 0
            num_patch_rays = int(in_patch.sum())
            if num_patch_rays > 0:
                num_patches = int(patch_index.max()) + 1
                rays_per_patch = num_patch_rays // num_patches
                # The sampler puts each patch's rays contiguously, patch after patch.
                pred_patches = pred_depth[in_patch].reshape(num_patches, rays_per_patch)
                prior_patches = prior_distance[in_patch].reshape(num_patches, rays_per_patch)
                losses["pearson_depth_loss"] = self.config.pearson_loss_mult * pearson_depth_loss(
                    pred_patches, prior_patches
                )
        weight = self.confidence_loss_weight()
        if prior_distance is not None and weight > 0 and "confidence" in batch:
            confidence = batch["confidence"].to(self.device).reshape(-1, 1)
            losses["confidence_depth_loss"] = weight * confidence_depth_loss(
                pred_depth, prior_distance, confidence, self.config.confidence_loss_kind
            )
        if self.unseen_smoothness_active() and "unseen_expected_depth" in outputs:
            side = int(batch["unseen_patch_side"])
            losses["unseen_smoothness_loss"] = self.config.unseen_smoothness_loss_mult * depth_smoothness_loss(
                outputs["unseen_expected_depth"].reshape(-1, side, side)
            )
        if self.config.free_space_loss_mult > 0 and "free_space_opacity" in metrics_dict:
            losses["free_space_loss"] = self.config.free_space_loss_mult * metrics_dict["free_space_opacity"]
        self.camera_optimizer.get_loss_dict(losses)
        return losses

    # ------------------------------------------------------------------------------- evaluation
    def get_image_metrics_and_images(
        self, outputs: Dict[str, torch.Tensor], batch: Dict[str, torch.Tensor]
    ) -> Tuple[Dict[str, float], Dict[str, torch.Tensor]]:
        gt_rgb = self.renderer_rgb.blend_background(batch["image"].to(self.device))
        predicted_rgb = outputs["rgb"].clamp(0.0, 1.0)
        acc = colormaps.apply_colormap(outputs["accumulation"])
        depth = colormaps.apply_depth_colormap(outputs["depth"], accumulation=outputs["accumulation"])
        gt_chw = torch.moveaxis(gt_rgb, -1, 0)[None]
        pred_chw = torch.moveaxis(predicted_rgb, -1, 0)[None]
        mask = batch.get("mask")  # nerfstudio's mask: its False pixels are not scored
        mask_chw = None if mask is None else torch.moveaxis(mask.to(self.device).bool(), -1, 0)[None]
        metrics: Dict[str, float] = masked_image_metrics(pred_chw, gt_chw, mask_chw, self.lpips)
        images = {"img": torch.cat([gt_rgb, predicted_rgb], dim=1), "accumulation": acc, "depth": depth}
        return metrics, images
