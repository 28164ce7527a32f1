"""SparsePosePipeline: nerfstudio's VanillaPipeline with the scene plan between data and model."""

from __future__ import annotations

import typing
from dataclasses import dataclass, field
from typing import Any, Dict, List, Literal, Optional, Type

import numpy as np
import torch
import tyro
import torch.distributed as dist
from nerfstudio.data.scene_box import SceneBox
from nerfstudio.engine.callbacks import TrainingCallback, TrainingCallbackAttributes
from nerfstudio.models.base_model import Model
from nerfstudio.pipelines.base_pipeline import Pipeline, VanillaPipeline, VanillaPipelineConfig
from nerfstudio.utils.rich_utils import CONSOLE
from torch.cuda.amp.grad_scaler import GradScaler
from torch.nn.parallel import DistributedDataParallel as DDP

from sparsepose_method.nerfstudio_compat import make_checkpoint_saving_atomic
from sparsepose_method.eval.progress import FinalEval, TrainingProgress, log_spaced_steps
from sparsepose_method.data.scene_plan import ScenePlan, apply_plan, frustum_corners, make_plan, scene_facts
from sparsepose_method.training_budget import (
    SCHEDULE_MIN_STEPS,
    UNMEASURED_SCHEDULE_STEPS,
    TrainingTimeBudget,
    resolve_budget,
)

PLAN_FILE = "plan.json"


@dataclass
class SparsePosePipelineConfig(VanillaPipelineConfig):
    """Pipeline that analyses the scene and leaves out what it does not need (see plan.json)."""

    _target: Type = field(default_factory=lambda: SparsePosePipeline)
    progress_eval_points: int = 8
    """Evaluate the held-out views at this many log-spaced steps and write progress.csv / progress.jsonl
    (PSNR, SSIM, LPIPS, depth error vs the prior, against training wall time); 0 turns it off."""
    progress_sampled_pixels: Optional[int] = None
    """Intermediate progress evaluations compute PSNR on this many fixed held-out pixels only; the last
    one is as ``final_eval`` says. None: every evaluation renders every held-out view in full."""
    progress_train_pixels: int = 4096
    """Every progress evaluation also computes PSNR on this many fixed pixels of the training views
    (``psnr_train_sampled``: a low value means the model has not fitted its own photos); 0: off."""
    final_eval: FinalEval = "full"
    """With progress_sampled_pixels, the last progress evaluation: ``full`` renders every held-out view at
    full size; ``budgeted`` at the largest size that keeps all evaluations within ``eval_time_fraction``
    of the training time (the CPU default: a full-size render of a few 540x960 views takes longer than
    training); ``sampled`` only the sampled pixels. ``ns-eval`` always evaluates in full."""
    eval_time_fraction: float = 0.2
    """``final_eval budgeted``: the share of the training time all progress evaluations may take."""
    time_budget_s: Optional[float] = None
    """Train for this many seconds instead of a fixed count: the time per step is measured over the first
    steps and the iteration count (at most --max-num-iterations) set so that every schedule spans the
    budget (or ``schedule_min_steps``, where the budget allows fewer). Held-out evaluations and the front
    end come on top. On a CPU the default is a budget (see README, "CPU defaults"); None: exactly
    --max-num-iterations."""
    schedule_stretch: float = 1.0
    """With a time budget: the schedules (learning rates, frequency annealing; the L_U/L_M halves too
    where ``model.depth_loss_span`` is ``schedule``) span this many times the iterations the budget
    allows, and training stops after those iterations, as the first part of a longer run would."""
    schedule_min_steps: int = SCHEDULE_MIN_STEPS
    """With a time budget: the schedules span at least this many steps; a budget that allows fewer stops
    partway through them (see ``training_budget.SCHEDULE_MIN_STEPS`` for why; 0: every schedule ends
    with the budget)."""
    machine_defaults: tyro.conf.Suppress[Dict[str, Any]] = field(default_factory=dict)
    """The registered defaults this config started from ({"time_budget_s", "max_num_iterations",
    "description"}), so that start-up can tell the options a user set from the defaults."""
    scene_plan: tyro.conf.Suppress[Optional[Dict[str, Any]]] = None
    """The plan of a trained run (filled in and saved to config.yml by training; reused by ns-render,
    ns-eval and the viewer). Leave unset: options are overridden on the model, e.g.
    --pipeline.model.scene-contraction True."""


def plan_from_datamanager(datamanager, model_config) -> ScenePlan:
    """Measure the training data held by a SparsePoseDataManager and decide the plan."""
    outputs = datamanager.train_dataparser_outputs
    meta = outputs.metadata
    c2w = torch.eye(4).repeat(len(outputs.cameras), 1, 1)
    c2w[:, :3, :4] = outputs.cameras.camera_to_worlds
    c2w_cv = (c2w @ torch.diag(torch.tensor([1.0, -1.0, -1.0, 1.0]))).numpy()
    cameras = outputs.cameras
    intrinsics = torch.zeros(len(cameras), 3, 3)
    intrinsics[:, 0, 0], intrinsics[:, 1, 1] = cameras.fx[:, 0], cameras.fy[:, 0]
    intrinsics[:, 0, 2], intrinsics[:, 1, 2], intrinsics[:, 2, 2] = cameras.cx[:, 0], cameras.cy[:, 0], 1.0
    sizes = torch.cat([cameras.width, cameras.height], dim=1).numpy()
    corners = frustum_corners(c2w_cv, intrinsics.numpy(), sizes, np.asarray(meta["near_far"]))
    stats = datamanager.train_image_stats
    facts = scene_facts(
        cam_to_world=c2w_cv,
        points=meta.get("prior_points"),
        scene_format=meta.get("scene_format", "unknown"),
        prior_backend=meta.get("prior_backend"),
        has_depth_prior=meta.get("depth_maps") is not None,
        image_borders=stats["border_pixels"],
        median_lumas=stats["median_luminance"],
        low_frequency_fraction=stats["low_frequency_fraction"],
        patch_region_fraction=stats.get("patch_region_fraction"),
        patch_region_colours=stats.get("patch_region_colours"),
        pose_residual_px=meta.get("pose_residual_px"),
        pose_reliable=meta.get("pose_reliable"),
        focal_reliable=meta.get("focal_reliable"),
        pose_unreliable_reasons=meta.get("pose_unreliable_reasons"),
        only_training_blind=bool(meta.get("only_training_blind_doubts", False)),
        frustum_points=corners,
    )
    return make_plan(facts, model_config)


class SparsePosePipeline(VanillaPipeline):
    """Builds the datamanager, then the scene plan (or the saved one), then the model the plan asks for."""

    config: SparsePosePipelineConfig

    def __init__(
        self,
        config: SparsePosePipelineConfig,
        device: str,
        test_mode: Literal["test", "val", "inference"] = "val",
        world_size: int = 1,
        local_rank: int = 0,
        grad_scaler: Optional[GradScaler] = None,
    ):
        Pipeline.__init__(self)
        self.config = config
        self.test_mode = test_mode
        self.datamanager = config.datamanager.setup(
            device=device, test_mode=test_mode, world_size=world_size, local_rank=local_rank
        )
        self.datamanager.to(device)
        assert self.datamanager.train_dataset is not None, "Missing input dataset"
        if config.scene_plan is not None:
            self.scene_plan = ScenePlan.from_dict(config.scene_plan)
        else:
            self.scene_plan = plan_from_datamanager(self.datamanager, config.model)
            if local_rank == 0:
                CONSOLE.rule("sparsepose scene plan")
                CONSOLE.print(self.scene_plan.table(), markup=False, highlight=False)
        apply_plan(self.scene_plan, config.model)
        config.scene_plan = self.scene_plan.to_dict()
        scene_box = self.datamanager.train_dataset.scene_box
        if self.scene_plan.scene_box is not None:
            scene_box = SceneBox(aabb=torch.tensor(self.scene_plan.scene_box, dtype=torch.float32))
        self._model = config.model.setup(
            scene_box=scene_box,
            num_train_data=len(self.datamanager.train_dataset),
            metadata=self.datamanager.train_dataset.metadata,
            device=device,
            grad_scaler=grad_scaler,
        )
        self.model.to(device)
        self.world_size = world_size
        if world_size > 1:
            on_cuda = str(device).startswith("cuda")
            # device_ids are for CUDA modules only; on the CPU (gloo) DDP takes None.
            self._model = typing.cast(
                Model, DDP(self._model, device_ids=[local_rank] if on_cuda else None, find_unused_parameters=True)
            )
            dist.barrier(device_ids=[local_rank]) if on_cuda else dist.barrier()

    def get_training_callbacks(self, training_callback_attributes: TrainingCallbackAttributes) -> List[TrainingCallback]:
        trainer = training_callback_attributes.trainer
        if trainer is not None:
            make_checkpoint_saving_atomic(trainer)
        if trainer is not None and trainer.local_rank == 0:
            # The resolved plan goes next to the run and into config.yml, so ns-render/ns-eval/viewer rebuild
            # exactly this model.
            base_dir = trainer.config.get_base_dir()
            base_dir.mkdir(parents=True, exist_ok=True)
            (base_dir / PLAN_FILE).write_text(self.scene_plan.to_json())
            trainer.config.save_config()
        callbacks = super().get_training_callbacks(training_callback_attributes)
        if trainer is not None:
            # After the model's callbacks (they take T from max_num_iterations), before the progress
            # recorder (whose evaluations must not count as training time).
            self.time_budget = self._attach_time_budget(trainer)
        if trainer is not None and trainer.local_rank == 0 and self.config.progress_eval_points > 0:
            start = trainer._start_step
            count = self.config.progress_eval_points
            steps = log_spaced_steps(start + trainer.config.max_num_iterations, count)
            self.progress = TrainingProgress(
                trainer,
                trainer.config.get_base_dir(),
                [s for s in steps if s >= start],
                method=trainer.config.method_name,
                depth_maps=self.datamanager.train_dataparser_outputs.metadata.get("depth_maps"),
                sampled_pixels=self.config.progress_sampled_pixels,
                last_step=start + trainer.config.max_num_iterations - 1,
                final_eval=self.config.final_eval,
                train_sampled_pixels=self.config.progress_train_pixels,
                eval_time_fraction=self.config.eval_time_fraction,
                announce=lambda line: CONSOLE.print(f"sparsepose: {line}", markup=False, highlight=False),
            )
            if self.time_budget is not None:
                progress = self.progress
                self.time_budget.listeners.append(lambda total: progress.reschedule(total, count, first_step=start))
                if self.time_budget.total_steps is not None:  # resumed
                    progress.reschedule(self.time_budget.total_steps, count, first_step=start)
        if trainer is not None and trainer.local_rank == 0 and self.time_budget is not None:
            self.time_budget.listeners.append(lambda total: trainer.config.save_config())  # config.yml records T
        return callbacks

    def _attach_time_budget(self, trainer) -> Optional[TrainingTimeBudget]:
        """Resolve budget vs fixed count (explicit options win over the machine's defaults), say what was
        chosen, and wrap the trainer's iterations when it is a budget."""
        defaults = self.config.machine_defaults or {}
        choice = resolve_budget(
            self.config.time_budget_s,
            trainer.config.max_num_iterations,
            defaults.get("time_budget_s"),
            defaults.get("max_num_iterations", trainer.config.max_num_iterations),
        )
        if trainer.local_rank == 0:
            if defaults.get("description"):
                CONSOLE.print(f"sparsepose: {defaults['description']}", markup=False, highlight=False)
            CONSOLE.print(f"sparsepose: {choice.reason}", markup=False, highlight=False)
        if choice.budget_s is None:
            return None
        announce = (lambda line: CONSOLE.print(f"sparsepose: {line}", markup=False, highlight=False)) if trainer.local_rank == 0 else None
        budget = TrainingTimeBudget(trainer, choice.budget_s, choice.max_iterations, announce=announce,
                                    schedule_stretch=self.config.schedule_stretch,
                                    schedule_min_steps=self.config.schedule_min_steps)
        model = getattr(self.model, "module", self.model)
        if trainer._start_step > 0 and getattr(model, "total_steps", 0) not in (0, UNMEASURED_SCHEDULE_STEPS):
            # A resumed budgeted run keeps the T it measured (in the checkpoint) instead of measuring
            # again (one saved before T was measured measures it); a checkpoint from before
            # run_total_steps existed scheduled over T itself.
            run_steps = int(model.run_total_steps.item())
            budget.resume(run_steps if run_steps > 0 else model.total_steps)
        return budget
