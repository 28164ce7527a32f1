"""nerfstudio method registrations: ``sparsepose`` (our defaults) and ``sparsepose-paper``."""

from __future__ import annotations

from typing import Optional

import torch
from nerfstudio.configs.base_config import MachineConfig, ViewerConfig
from nerfstudio.engine.optimizers import AdamOptimizerConfig
from nerfstudio.engine.schedulers import ExponentialDecaySchedulerConfig
from nerfstudio.engine.trainer import TrainerConfig
from nerfstudio.plugins.types import MethodSpecification

from sparsepose_method.data.datamanager import SparsePoseDataManagerConfig
from sparsepose_method.data.dataparser import SparsePoseDataParserConfig
from sparsepose_method.model.model import SparsePoseModelConfig
from sparsepose_method.pipeline import SparsePosePipelineConfig


def _optimizers(field_lr: float, field_lr_final: float, max_steps: int) -> dict:
    return {
        "proposal_networks": {
            "optimizer": AdamOptimizerConfig(lr=1e-2, eps=1e-15),
            "scheduler": ExponentialDecaySchedulerConfig(lr_final=1e-4, max_steps=max_steps),
        },
        "fields": {
            "optimizer": AdamOptimizerConfig(lr=field_lr, eps=1e-15),
            "scheduler": ExponentialDecaySchedulerConfig(lr_final=field_lr_final, max_steps=max_steps),
        },
        "camera_opt": {
            "optimizer": AdamOptimizerConfig(lr=1e-3, eps=1e-15),
            "scheduler": ExponentialDecaySchedulerConfig(lr_final=1e-4, max_steps=max_steps),
        },
        # The log scale of the shared focal (model.focal_refinement): one parameter, a step of 1e-3 is
        # a 0.1% focal change.
        "focal_opt": {
            "optimizer": AdamOptimizerConfig(lr=1e-3, eps=1e-15),
            "scheduler": ExponentialDecaySchedulerConfig(lr_final=1e-4, max_steps=max_steps),
        },
    }


# Rays per forward pass when rendering whole images: big chunks feed a GPU, small ones stay in a CPU's
# caches (1024 measured ~15% faster than 8192 on this project's 2-core CPU).
EVAL_CHUNK = 1 << 14 if torch.cuda.is_available() else 1 << 10


CPU_TIME_BUDGET_S = 540.0
"""Training seconds of ``ns-train sparsepose`` on a CPU when the user sets neither a budget nor an
iteration count: with the front end, start-up and evaluations the run takes about 10 minutes."""
CPU_MAX_ITERATIONS = 30_000
"""On a CPU the default iteration count is only the budget's cap (never reached at measured speeds)."""
CPU_RAYS_PER_BATCH = 1024
"""Measured on fern (benchmarks/results/tuning_fern): at this CPU's ~2.4k rays/s, more smaller steps
in a fixed time train better than fewer of 4096."""
CPU_PROGRESS_SAMPLED_PIXELS = 8192


def cpu_defaults_description() -> str:
    return (
        f"no CUDA device, so the CPU defaults apply: a training time budget of {CPU_TIME_BUDGET_S:g} s, "
        f"{CPU_RAYS_PER_BATCH} rays per batch, progress evaluations on {CPU_PROGRESS_SAMPLED_PIXELS} held-out "
        "pixels and a final one sized to keep all evaluations within 20% of the training time "
        "(--pipeline.final-eval full: every held-out view at full size), nerfstudio's periodic evaluations off. Any option you pass overrides its default "
        "(--max-num-iterations N alone trains exactly N iterations; --pipeline.time-budget-s S sets the budget)."
    )


def apply_cpu_defaults(config: TrainerConfig) -> TrainerConfig:
    """CPU-sized defaults (README "CPU defaults"): a time budget instead of 5000 GPU-sized iterations."""
    config.max_num_iterations = CPU_MAX_ITERATIONS
    config.pipeline.time_budget_s = CPU_TIME_BUDGET_S
    config.pipeline.datamanager.train_num_rays_per_batch = CPU_RAYS_PER_BATCH
    config.pipeline.progress_sampled_pixels = CPU_PROGRESS_SAMPLED_PIXELS
    config.pipeline.final_eval = "budgeted"
    # A full-image render costs tens of seconds on a CPU; the progress recorder evaluates instead.
    config.steps_per_eval_batch = config.steps_per_eval_image = config.steps_per_eval_all_images = 10**9
    for group in config.optimizers.values():
        group["scheduler"].max_steps = CPU_MAX_ITERATIONS  # the budget sets the real length at run time
    config.pipeline.machine_defaults = {
        "time_budget_s": CPU_TIME_BUDGET_S,
        "max_num_iterations": CPU_MAX_ITERATIONS,
        "description": cpu_defaults_description(),
    }
    return config


def sparsepose_config(cuda: Optional[bool] = None) -> TrainerConfig:
    """Our defaults: hash-grid field with annealed levels, proposal sampling inside the prior's near/far.

    ``cuda``: whether to register the GPU defaults (5000 iterations of 4096 rays) or, without a CUDA
    device, :func:`apply_cpu_defaults`; None asks torch.
    """
    cuda = torch.cuda.is_available() if cuda is None else cuda
    max_steps = 5000
    config = TrainerConfig(
        method_name="sparsepose",
        steps_per_eval_batch=500,
        steps_per_eval_image=500,
        steps_per_eval_all_images=5000,
        steps_per_save=1000,
        max_num_iterations=max_steps,
        mixed_precision=False,
        pipeline=SparsePosePipelineConfig(
            datamanager=SparsePoseDataManagerConfig(dataparser=SparsePoseDataParserConfig()),
            model=SparsePoseModelConfig(eval_num_rays_per_chunk=EVAL_CHUNK),
        ),
        optimizers=_optimizers(field_lr=1e-2, field_lr_final=1e-4, max_steps=max_steps),
        viewer=ViewerConfig(num_rays_per_chunk=EVAL_CHUNK),
        vis="viewer",
        # nerfstudio assumes CUDA; fall back to the CPU so the method runs anywhere.
        machine=MachineConfig(device_type="cuda" if cuda else "cpu"),
    )
    config.pipeline.machine_defaults = {"time_budget_s": None, "max_num_iterations": max_steps}
    return config if cuda else apply_cpu_defaults(config)


def sparsepose_paper_config() -> TrainerConfig:
    """The paper's setup: positional-encoding MLP, 200k iterations, lambda of L_M rising 0 -> 0.1."""
    max_steps = 200_000
    config = sparsepose_config(cuda=True)  # the paper's iteration count, on any device
    config.machine = MachineConfig(device_type="cuda" if torch.cuda.is_available() else "cpu")
    config.method_name = "sparsepose-paper"
    config.max_num_iterations = max_steps
    config.steps_per_save = 10_000
    config.steps_per_eval_all_images = 50_000
    config.pipeline.datamanager.train_num_rays_per_batch = 1024
    config.pipeline.model = SparsePoseModelConfig(
        eval_num_rays_per_chunk=EVAL_CHUNK,
        encoding="positional",
        num_frequencies=10,
        hidden_dim=256,
        num_layers=8,
        hidden_dim_color=128,
        num_layers_color=2,
        annealing_window="linear",
        annealing_fraction=0.9,
        annealing_start_bands=0.0,
        confidence_loss_max_mult=0.1,
    )
    config.optimizers = _optimizers(field_lr=5e-4, field_lr_final=5e-5, max_steps=max_steps)
    config.pipeline.machine_defaults = {"time_budget_s": None, "max_num_iterations": max_steps}
    return config


sparsepose_method = MethodSpecification(
    config=sparsepose_config(),
    description="SparsePose-NeRF: 3+ unposed photos -> radiance field (annealed hash grid, depth-prior losses).",
)

sparsepose_paper_method = MethodSpecification(
    config=sparsepose_paper_config(),
    description="SparsePose-NeRF as in the paper (positional-encoding MLP, 200k iterations).",
)
