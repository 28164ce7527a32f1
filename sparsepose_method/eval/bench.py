"""``sparsepose-bench``: sparsepose, its ablations and nerfstudio baselines side by side on one scene.

Every method trains in this process, one after the other, on the same views, poses and normalization
(all read by ``sparsepose-data``), with the same rays per batch and the same iteration (or time)
budget. :class:`~sparsepose_method.eval.progress.TrainingProgress` records test-view metrics against
training wall time for each. Outputs in ``--out``: ``progress.csv`` (all methods), ``final.csv``,
``psnr_vs_time.png``, ``ssim_vs_time.png``, ``summary.md``. A method that fails is a row with its
error, not the end of the benchmark.
"""

from __future__ import annotations

import contextlib
import copy
import csv
import dataclasses
import datetime as _dt
import json
import math
import platform
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple, Type

import numpy as np
import torch

from sparsepose_method.data.dataparser import SparsePoseDataParser, SparsePoseDataParserConfig
from sparsepose_method.eval.nvs import refine_test_poses
from sparsepose_method.eval.progress import PROGRESS_COLUMNS, TrainingProgress, log_spaced_steps, read_progress
from sparsepose_method.image_metrics import ensure_lpips_weights
from sparsepose_method.training_budget import TrainingTimeBudget


# ------------------------------------------------------------------------------------ baselines' data


@dataclass
class BaselineDataParserConfig(SparsePoseDataParserConfig):
    """sparsepose-data plus depth files in the layout depth-nerfacto reads (NaN-free .npy)."""

    _target: Type = field(default_factory=lambda: BaselineDataParser)
    depth_npy_dir: Optional[Path] = None
    """Where to write the depth files (never next to the user's data)."""


class BaselineDataParser(SparsePoseDataParser):
    config: BaselineDataParserConfig

    def _generate_dataparser_outputs(self, split: str = "train", **kwargs):
        outputs = super()._generate_dataparser_outputs(split, **kwargs)
        if self.config.depth_npy_dir is None:
            return outputs
        folder = Path(self.config.depth_npy_dir) / split
        folder.mkdir(parents=True, exist_ok=True)
        depth_maps = outputs.metadata.get("depth_maps")
        filenames = []
        for i, (width, height) in enumerate(outputs.metadata["image_sizes"]):
            # depth-nerfacto treats depth <= 0 as missing; held-out views get no depth at all.
            depth = np.zeros((height, width), np.float32) if depth_maps is None else np.nan_to_num(depth_maps[i], nan=0.0)
            path = folder / f"{i:03d}.npy"
            np.save(path, depth.astype(np.float32))
            filenames.append(path)
        outputs.metadata["depth_filenames"] = filenames
        # The maps are already in normalized units; DepthDataset multiplies by the dataparser scale.
        outputs.metadata["depth_unit_scale_factor"] = 1.0 / outputs.dataparser_scale
        return outputs


def _camera_sized_datasets():
    """Dataset classes for the baselines that load images at the (possibly downscaled) camera size."""
    from nerfstudio.data.datasets.base_dataset import InputDataset
    from nerfstudio.data.datasets.depth_dataset import DepthDataset

    from sparsepose_method.data.dataset import load_camera_sized_image

    class CameraSizedDataset(InputDataset):
        def get_numpy_image(self, image_idx: int):
            return load_camera_sized_image(self, image_idx)

    class CameraSizedDepthDataset(DepthDataset):
        def get_numpy_image(self, image_idx: int):
            return load_camera_sized_image(self, image_idx)

    return CameraSizedDataset, CameraSizedDepthDataset


class _UnavailableLPIPS(torch.nn.Module):
    """Stand-in for torchmetrics' LPIPS when its AlexNet weights are not on disk: returns NaN."""

    def __init__(self, *args, **kwargs):
        super().__init__()

    def forward(self, *args, **kwargs):
        return torch.tensor(float("nan"))


@contextlib.contextmanager
def baseline_lpips(policy: str):
    """``skip``: where LPIPS' weights cannot be had (:func:`ensure_lpips_weights`), nerfstudio models that
    build LPIPS get NaN (reported unavailable) instead of failing; ``require``: left alone (offline, such a
    baseline then fails)."""
    if policy != "skip" or ensure_lpips_weights() is None:
        yield
        return
    import torchmetrics.image.lpip as lpip

    original = lpip.LearnedPerceptualImagePatchSimilarity
    lpip.LearnedPerceptualImagePatchSimilarity = _UnavailableLPIPS
    try:
        yield
    finally:
        lpip.LearnedPerceptualImagePatchSimilarity = original


# ------------------------------------------------------------------------------------ method configs


def _sparsepose(
    datamanager_overrides: Optional[Dict[str, object]] = None, dataparser_overrides: Optional[Dict[str, object]] = None,
    pipeline_overrides: Optional[Dict[str, object]] = None, lr_decay_share: float = 1.0, **model_overrides,
) -> Callable:
    """``lr_decay_share``: each learning rate ends where this share of its decay would put it (1: at
    its ``lr_final``)."""

    def build():
        from sparsepose_method.method_configs import sparsepose_config

        config = sparsepose_config()
        if lr_decay_share != 1.0:
            for group in config.optimizers.values():
                start, end = group["optimizer"].lr, group["scheduler"].lr_final
                group["scheduler"].lr_final = start * (end / start) ** lr_decay_share
        for key, value in (pipeline_overrides or {}).items():
            setattr(config.pipeline, key, value)
        for key, value in (dataparser_overrides or {}).items():
            setattr(config.pipeline.datamanager.dataparser, key, value)
        for key, value in model_overrides.items():
            setattr(config.pipeline.model, key, value)
        for key, value in (datamanager_overrides or {}).items():
            setattr(config.pipeline.datamanager, key, value)
        return config

    return build


def _nerfstudio(name: str) -> Callable:
    def build():
        from nerfstudio.configs.method_configs import method_configs
        from nerfstudio.data.datamanagers.base_datamanager import VanillaDataManager, VanillaDataManagerConfig

        config = copy.deepcopy(method_configs[name])
        config.pipeline.model.implementation = "torch"
        image_dataset, depth_dataset = _camera_sized_datasets()
        dataset = depth_dataset if name == "depth-nerfacto" else image_dataset
        # Same sampling as nerfstudio's datamanagers, with images loaded at the cameras' size.
        config.pipeline.datamanager = VanillaDataManagerConfig(_target=VanillaDataManager[dataset])
        return config

    return build


METHODS: Dict[str, Callable] = {
    "sparsepose": _sparsepose(),
    "sparsepose-no-annealing": _sparsepose(frequency_annealing=False),
    "sparsepose-no-lowfreq": _sparsepose(low_frequency_regularization=False),
    "sparsepose-lowfreq-on": _sparsepose(low_frequency_regularization=True),
    "sparsepose-no-lm": _sparsepose(confidence_depth_loss=False),
    "sparsepose-free-space": _sparsepose(free_space_loss_mult=0.05),
    # The same with the stretch ending at half the prior's depth: only floaters well in front of it.
    "sparsepose-free-space-near": _sparsepose(free_space_loss_mult=0.05, free_space_margin=0.5),
    # Training keeps the front end's poses and focal even where the plan would refine them (unreliable prior).
    "sparsepose-no-pose-refinement": _sparsepose(camera_refinement=False, focal_refinement=False),
    # L_M ramping to a third of the paper's weight: less pull toward the prior where it is wrong.
    "sparsepose-weak-lm": _sparsepose(confidence_loss_max_mult=0.03),
    # All levels unmasked only at 90% of training (FreeNeRF's schedule) instead of half-way.
    "sparsepose-long-annealing": _sparsepose(annealing_fraction=0.9),
    # A hash grid that stops at half the resolution: less capacity to fit three views' noise.
    "sparsepose-coarse-grid": _sparsepose(max_res=512),
    # Five times the distortion loss (mip-NeRF 360's): weights pulled into one compact interval per ray.
    "sparsepose-strong-distortion": _sparsepose(distortion_loss_mult=0.01),
    # RegNeRF's depth smoothness on patches from virtual cameras around the rig (a quarter of each batch):
    # the held-out error grows with the distance from the training cameras.
    "sparsepose-unseen-smoothness": _sparsepose(unseen_smoothness_loss_mult=1.0),
    # The same at a tenth of the weight.
    "sparsepose-unseen-smoothness-weak": _sparsepose(unseen_smoothness_loss_mult=0.1),
    # The same with a fifth of the batch for the virtual views: run with --rays 1280, the photos keep
    # their 1024 rays and the virtual views' 256 come on top (25% more rays per step).
    "sparsepose-unseen-smoothness-weak-added": _sparsepose({"unseen_patch_ray_fraction": 0.2}, unseen_smoothness_loss_mult=0.1),
    # Depth patches only where the prior's depth came from matching, not from hole filling (L_U kept on
    # even where the plan would leave it out for lack of such patches).
    "sparsepose-confident-patches": _sparsepose({"depth_patch_min_confidence": 0.3}, low_frequency_regularization=True),
    # Every component on whatever the scene (the scene plan's opposite), for the plan benchmark.
    "sparsepose-everything-on": _sparsepose(
        scene_contraction=True,
        initial_sampler="piecewise",
        low_frequency_regularization=True,
        confidence_depth_loss=True,
        appearance_embedding=True,
        camera_refinement=True,
    ),
    # Contracted space and piecewise sampling where the plan chose a box (object-centric): an object in a
    # room, whose room lies outside the box around the prior's cloud.
    "sparsepose-contracted": _sparsepose(scene_contraction=True, initial_sampler="piecewise"),
    # Every camera treated as a pinhole, lens distortion ignored (rays and depth prior alike).
    "sparsepose-pinhole": _sparsepose(dataparser_overrides={"lens_distortion": "ignore"}),
    # Every schedule ending with the budget however few steps it allows (before SCHEDULE_MIN_STEPS).
    "sparsepose-no-schedule-floor": _sparsepose(pipeline_overrides={"schedule_min_steps": 0}),
    # Schedules (learning rates, annealing, L_U/L_M) spanning 4x the budget's steps: a 5-minute run
    # trains as the first quarter of a 20-minute one (the study behind SCHEDULE_MIN_STEPS; its depth
    # losses' halves stretched too, as they were then).
    "sparsepose-stretched": _sparsepose(pipeline_overrides={"schedule_stretch": 4.0, "schedule_min_steps": 0},
                                        depth_loss_span="schedule"),
    # Its parts, each alone: the learning rates ending where a quarter of their decay puts them, and the
    # frequency annealing half done at the end (stretched, L_U also stays on and L_M never starts).
    "sparsepose-slow-lr": _sparsepose(pipeline_overrides={"schedule_min_steps": 0}, lr_decay_share=0.25),
    "sparsepose-slow-annealing": _sparsepose(pipeline_overrides={"schedule_min_steps": 0}, annealing_fraction=2.0),
    # Issue 38: the weighted L_U term was 7-40x the colour loss late in the phone captures' runs; a fifth of its weight.
    "sparsepose-weak-lu": _sparsepose(pearson_loss_mult=0.02),
    # Issue 38: L_U's half and L_M's ramp over the steps the run trains (the default since the study of
    # benchmarks/results/depth_loss_phases, whose commands name it), or over the schedules' 1500-step
    # floor, where a 5-minute run never reaches L_M (the default before).
    "sparsepose-run-depth-phases": _sparsepose(depth_loss_span="run"),
    "sparsepose-floor-depth-phases": _sparsepose(depth_loss_span="schedule"),
    # L_U stopping at half the run with L_M never starting: which of the two the run-phases' gain is.
    "sparsepose-lu-half-without-lm": _sparsepose(depth_loss_span="run", confidence_loss_max_mult=0.0),
    "nerfacto": _nerfstudio("nerfacto"),
    "depth-nerfacto": _nerfstudio("depth-nerfacto"),
}
"""Methods ``sparsepose-bench --methods`` accepts."""


@dataclass
class BenchSettings:
    """What every method of one benchmark shares."""

    data: Path
    out: Path
    train_views: Tuple[str, ...] = ("3",)
    test_views: Tuple[int, ...] = ()
    test_every: int = 8
    depth_prior: str = "auto"
    scene_format: str = "auto"
    test_poses_from: Optional[Path] = None
    """Pose-free protocol: ground truth for the held-out views (data = photos or a prior)."""
    max_image_side: int = 1600
    iterations: int = 1000
    seconds: Optional[float] = None
    """Training-time budget per method (``--pipeline.time-budget-s``; then ``iterations`` is only its
    cap): the iteration count comes from the measured time per step and the schedules span it."""
    rays_per_batch: int = 1024
    eval_points: int = 8
    baseline_lpips: str = "skip"
    sampled_pixels: Optional[int] = None
    """Intermediate evaluations compute PSNR on this many fixed held-out pixels only (the final one is
    full); None: every evaluation is full."""
    final_eval: str = "full"
    """With sampled_pixels, the last evaluation (``eval.progress.FinalEval``): ``full`` every held-out
    image at full size, ``budgeted`` at the size that keeps evaluations within 20% of training,
    ``sampled`` the sampled pixels only."""
    time_render: bool = False
    """Also time the rendering of the first held-out view at full resolution."""
    refine_test_steps: int = 0
    """Pose-free protocol: after training, refine the held-out cameras photometrically for this many
    steps (``sparsepose-eval-nvs``'s refinement) and evaluate again (``psnr_refined``, ...); methods
    without sparsepose's datamanager get no refined row."""
    seed: int = 0
    """Seeds Python's, NumPy's and torch's generators before each method, and sparsepose's ray sampler."""
    frontend_focal: Optional[float] = None
    """Pose-free protocol: the front end is given this focal length (pixels of the photos) and holds it
    (``--focal F --fix-focal``): poses with known intrinsics. None: EXIF or self-calibration."""
    frontend_fix_focal: bool = False
    """Pose-free protocol: the front end holds the photos' EXIF focal (``--fix-focal`` alone) instead of
    taking it as a prior of the self-calibration; no effect where ``frontend_focal`` is given."""
    frontend_features: str = "sift"
    """Pose-free protocol: the front end's local features (``sift``, ``aliked`` or ``disk``)."""
    model_overrides: Dict[str, object] = field(default_factory=dict)
    """Applied to every sparsepose variant (e.g. a smaller hash table on a CPU)."""


def configure(method: str, settings: BenchSettings):
    """The TrainerConfig of ``method`` with the shared settings applied."""
    from nerfstudio.configs.base_config import MachineConfig

    config = METHODS[method]()
    config.method_name = method
    config.experiment_name = "bench"
    config.timestamp = method
    config.output_dir = settings.out / "runs"
    config.vis = "tensorboard"
    config.max_num_iterations = settings.iterations
    config.steps_per_eval_batch = 10**9
    config.steps_per_eval_image = 10**9
    config.steps_per_eval_all_images = 10**9
    config.steps_per_save = 10**9
    config.save_only_latest_checkpoint = True
    config.machine = MachineConfig(device_type="cuda" if torch.cuda.is_available() else "cpu", seed=settings.seed)
    datamanager = config.pipeline.datamanager
    datamanager.train_num_rays_per_batch = settings.rays_per_batch
    datamanager.eval_num_rays_per_batch = settings.rays_per_batch
    depth_dir = settings.out / "runs" / "depth" / method if method == "depth-nerfacto" else None
    # A variant's own dataparser options (e.g. sparsepose-pinhole's lens) stay; the shared ones are set here.
    own = datamanager.dataparser if isinstance(datamanager.dataparser, SparsePoseDataParserConfig) else None
    options = {f.name: getattr(own, f.name) for f in dataclasses.fields(SparsePoseDataParserConfig)
               if own is not None and f.init and f.name != "_target"}
    options.update(
        data=settings.data,
        train_views=settings.train_views,
        test_views=settings.test_views,
        test_every=settings.test_every,
        depth_prior=settings.depth_prior,
        scene_format=settings.scene_format,
        test_poses_from=settings.test_poses_from,
        max_image_side=settings.max_image_side,
    )
    if settings.frontend_focal is not None:
        options.update(focal=settings.frontend_focal, fix_focal=True)
    elif settings.frontend_fix_focal:
        options.update(fix_focal=True)
    options.update(features=settings.frontend_features)
    datamanager.dataparser = BaselineDataParserConfig(**options, depth_npy_dir=depth_dir)
    if hasattr(datamanager, "data"):
        datamanager.data = None
    if method.startswith("sparsepose"):
        config.pipeline.progress_eval_points = 0  # the benchmark attaches its own recorder
        # Everything here is explicit: no machine defaults to tell apart, the budget is the benchmark's.
        config.pipeline.machine_defaults = {}
        config.pipeline.time_budget_s = settings.seconds
        datamanager.seed = settings.seed
        for key, value in settings.model_overrides.items():
            setattr(config.pipeline.model, key, value)
    for group in config.optimizers.values():
        scheduler = group.get("scheduler")
        if scheduler is not None and hasattr(scheduler, "max_steps") and method.startswith("sparsepose"):
            scheduler.max_steps = settings.iterations
    return config


def seed_everything(seed: int) -> None:
    """Python's, NumPy's and torch's global generators (what nerfstudio's ``train.py`` seeds)."""
    import random

    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def run_method(method: str, settings: BenchSettings) -> Dict:
    """Train one method with a progress recorder; returns its final row (status ``ok`` or ``failed``)."""
    from nerfstudio.utils import writer

    started = time.perf_counter()
    try:
        # ns-train seeds these in its launcher, which the benchmark bypasses.
        seed_everything(settings.seed)
        config = configure(method, settings)
        with baseline_lpips(settings.baseline_lpips):
            trainer = config.setup(local_rank=0, world_size=1)
            trainer.setup()
        depth_maps = trainer.pipeline.datamanager.train_dataparser_outputs.metadata.get("depth_maps")
        # sparsepose's pipeline attached its budget (the option users set); the baselines get the same
        # class, so their learning-rate schedules span the budget too.
        budget = getattr(trainer.pipeline, "time_budget", None)
        if budget is None and settings.seconds is not None:
            budget = TrainingTimeBudget(trainer, settings.seconds, settings.iterations)
        progress = TrainingProgress(
            trainer,
            config.get_base_dir(),
            log_spaced_steps(settings.iterations, settings.eval_points),
            method=method,
            depth_maps=depth_maps,
            sampled_pixels=settings.sampled_pixels,
            last_step=settings.iterations - 1,
            final_eval=settings.final_eval,
        )
        if budget is not None:
            budget.listeners.append(lambda total: progress.reschedule(total, settings.eval_points))
        trainer.train()
        final = dict(progress.rows[-1]) if progress.rows else {"method": method}
        log_focal_scale = getattr(trainer.pipeline.model, "log_focal_scale", None)
        if log_focal_scale is not None:  # focal refinement: the learned scale of the training focal
            final["focal_scale"] = float(log_focal_scale.detach().exp())
        final.update(status="ok", iterations=int(final.get("step", -1)) + 1, run_dir=str(config.get_base_dir()))
        if budget is not None:
            final["budget_seconds"] = settings.seconds
            final["seconds_per_step_measured"] = budget.seconds_per_step
        final["rays_per_second"] = final["iterations"] * settings.rays_per_batch / max(final.get("train_seconds", 0.0), 1e-9)
        eval_dataset = getattr(trainer.pipeline.datamanager, "eval_dataset", None)
        alignment = getattr(eval_dataset, "metadata", {}).get("test_pose_alignment")
        if alignment is not None:  # pose-free: how the held-out cameras were placed (which protocol)
            final["test_pose_alignment"] = alignment
        if settings.time_render:
            final["render_seconds"] = time_first_test_view(trainer.pipeline)
        if settings.refine_test_steps > 0 and hasattr(trainer.pipeline.datamanager, "eval_pool"):
            # The unrefined metrics are the recorder's last row; only the refined ones are new.
            refine_start = time.perf_counter()
            refine_test_poses(trainer.pipeline, steps=settings.refine_test_steps, seed=settings.seed)
            final["refine_seconds"] = time.perf_counter() - refine_start
            trainer.pipeline.eval()
            refined = trainer.pipeline.get_average_eval_image_metrics()
            final.update({f"{key}_refined": float(refined[key]) for key in ("psnr", "ssim", "lpips") if key in refined})
    except Exception as exc:  # a failing method is a result, not the end of the benchmark
        final = {
            "method": method,
            "status": f"failed: {type(exc).__name__}: {str(exc).splitlines()[0][:200] if str(exc) else ''}",
            "traceback": traceback.format_exc(limit=6),
        }
    finally:
        writer.EVENT_WRITERS.clear()
        writer.EVENT_STORAGE.clear()
    final["total_seconds"] = time.perf_counter() - started
    return final


def time_first_test_view(pipeline) -> float:
    """Wall seconds to render the first held-out view at its full resolution (eval mode, no gradients)."""
    pipeline.eval()
    model = getattr(pipeline.model, "module", pipeline.model)
    camera = pipeline.datamanager.eval_dataset.cameras[0:1].to(model.device)
    start = time.perf_counter()
    model.get_outputs_for_camera(camera)
    if torch.cuda.is_available():
        torch.cuda.synchronize()
    return time.perf_counter() - start


def machine_description() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import os

    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"
    return f"{cpu}, {os.cpu_count()} CPU cores (torch uses {torch.get_num_threads()} threads), {gpu}, torch {torch.__version__}"


FINAL_COLUMNS = (
    "method", "status", "iterations", "train_seconds", "rays_per_second", "render_seconds", "psnr", "ssim", "lpips",
    "psnr_refined", "ssim_refined", "lpips_refined", "psnr_sampled", "psnr_train_sampled", "eval_scale",
    "depth_abs_rel_vs_prior", "time_ratio_vs_first",
)


def write_outputs(settings: BenchSettings, finals: List[Dict], command: str) -> Dict[str, Path]:
    """Collect per-method progress into one CSV, plot it, and write the final table."""
    out = settings.out
    rows = []
    for final in finals:
        run_dir = final.get("run_dir")
        if run_dir and (Path(run_dir) / "progress.csv").exists():
            rows.extend(read_progress(Path(run_dir) / "progress.csv"))
    progress_csv = out / "progress.csv"
    with open(progress_csv, "w", newline="") as handle:
        writer_ = csv.writer(handle)
        writer_.writerow(PROGRESS_COLUMNS)
        for row in rows:
            writer_.writerow(["" if row.get(c) is None else row.get(c) for c in PROGRESS_COLUMNS])
    # A table can gather runs of several commands (nvs.py's scene folders); a time ratio is only
    # meaningful against a run that shared the machine's state, so each divides by its own command's first.
    baselines: Dict[Optional[str], Dict] = {}
    for final in finals:
        if final.get("status") == "ok":
            baselines.setdefault(final.get("command"), final)
    for final in finals:
        baseline = baselines.get(final.get("command"))
        if baseline is not None and final.get("status") == "ok" and baseline.get("train_seconds"):
            final["time_ratio_vs_first"] = final["train_seconds"] / baseline["train_seconds"]
    final_csv = out / "final.csv"
    with open(final_csv, "w", newline="") as handle:
        writer_ = csv.writer(handle)
        writer_.writerow(FINAL_COLUMNS)
        for final in finals:
            writer_.writerow([_cell(final.get(c)) for c in FINAL_COLUMNS])
    plots = plot_progress(rows, out, title=f"{settings.data.name}, {len(settings.train_views) if len(settings.train_views) > 1 else settings.train_views[0]} training views")
    summary = out / "summary.md"
    lines = [
        f"# Benchmark: {settings.data.name}",
        "",
        "| " + " | ".join(FINAL_COLUMNS) + " |",
        "|" + "---|" * len(FINAL_COLUMNS),
    ]
    for final in finals:
        lines.append("| " + " | ".join(_cell(final.get(c)) for c in FINAL_COLUMNS) + " |")
    lines += [
        "",
        f"Command: `{command}`",
        f"Machine: {machine_description()}",
        f"Date: {_dt.date.today().isoformat()}",
        "Times are training wall time only (evaluation excluded); `time_ratio_vs_first` divides by the first "
        "method that ran in the same command. LPIPS is empty where its AlexNet weights were not available.",
    ]
    summary.write_text("\n".join(lines) + "\n")
    (out / "final.json").write_text(
        json.dumps(
            {"command": command, "machine": machine_description(), "date": _dt.date.today().isoformat(), "finals": finals},
            indent=1,
            default=str,
        )
    )
    return {"progress": progress_csv, "final": final_csv, "summary": summary, **plots}


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return "" if math.isnan(value) else f"{value:.4g}"
    return str(value)


def plot_progress(rows: Sequence[Dict], out: Path, title: str) -> Dict[str, Path]:
    """PSNR and SSIM against training time (log x), one line per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = {}
    methods = list(dict.fromkeys(r["method"] for r in rows))
    sampled = any(r.get("psnr_sampled") is not None for r in rows)
    for metric in ("psnr", "ssim"):
        # With sampled evaluation the PSNR curve is the sampled estimate (full evaluations only at the end).
        column = "psnr_sampled" if metric == "psnr" and sampled else metric
        fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
        for method in methods:
            series = [(r["train_seconds"], r[column]) for r in rows if r["method"] == method and r.get(column) is not None]
            if series:
                xs, ys = zip(*series)
                ax.plot(xs, ys, marker="o", label=method)
        ax.set_xscale("log")
        ax.set_xlabel("training wall time [s] (log)")
        ax.set_ylabel("PSNR on sampled held-out pixels" if column == "psnr_sampled" else metric.upper())
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
        fig.tight_layout()
        path = out / f"{metric}_vs_time.png"
        fig.savefig(path)
        plt.close(fig)
        paths[f"{metric}_plot"] = path
    return paths


def run_benchmark(settings: BenchSettings, methods: Sequence[str], command: str = "") -> Dict:
    """Run ``methods`` on ``settings`` and write the outputs; returns the final rows and paths."""
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ValueError(f"unknown method(s) {unknown}; choose from {sorted(METHODS)}")
    settings.out.mkdir(parents=True, exist_ok=True)
    finals = [run_method(method, settings) for method in methods]
    paths = write_outputs(settings, finals, command)
    return {"finals": finals, "paths": paths}


def bench_entrypoint() -> None:
    """Console script ``sparsepose-bench``."""
    import argparse
    import sys

    parser = argparse.ArgumentParser(prog="sparsepose-bench", description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, required=True, help="scene folder (anything sparsepose-data reads)")
    parser.add_argument("--out", type=Path, required=True, help="output folder (created)")
    parser.add_argument("--methods", default="sparsepose,nerfacto,depth-nerfacto", help=f"comma-separated, from {sorted(METHODS)}")
    parser.add_argument("--train-views", nargs="+", default=["3"])
    parser.add_argument("--test-views", nargs="*", type=int, default=[])
    parser.add_argument("--test-every", type=int, default=8)
    parser.add_argument("--depth-prior", default="auto")
    parser.add_argument("--max-image-side", type=int, default=1600)
    parser.add_argument("--iterations", type=int, default=1000)
    parser.add_argument("--seconds", type=float, default=None, help="training-time budget per method")
    parser.add_argument("--rays", type=int, default=1024, help="rays per batch, all methods")
    parser.add_argument("--eval-points", type=int, default=8)
    parser.add_argument("--baseline-lpips", choices=["skip", "require"], default="skip")
    parser.add_argument("--sampled-pixels", type=int, default=None,
                        help="intermediate evaluations: PSNR on this many fixed held-out pixels (final one full)")
    parser.add_argument("--time-render", action="store_true", help="time one full-resolution held-out render")
    parser.add_argument("--seed", type=int, default=0, help="seed of initialisation and ray sampling, every method")
    parser.add_argument("--model-override", action="append", default=[], metavar="KEY=VALUE",
                        help="sparsepose model option for every sparsepose variant (Python literal value)")
    args = parser.parse_args()
    import ast

    overrides = {}
    for item in args.model_override:
        key, _, value = item.partition("=")
        overrides[key.replace("-", "_")] = ast.literal_eval(value)
    settings = BenchSettings(
        data=args.data, out=args.out, train_views=tuple(args.train_views), test_views=tuple(args.test_views),
        test_every=args.test_every, depth_prior=args.depth_prior, max_image_side=args.max_image_side,
        iterations=args.iterations, seconds=args.seconds, rays_per_batch=args.rays, eval_points=args.eval_points,
        baseline_lpips=args.baseline_lpips, model_overrides=overrides, sampled_pixels=args.sampled_pixels,
        time_render=args.time_render, seed=args.seed,
    )
    result = run_benchmark(settings, [m.strip() for m in args.methods.split(",") if m.strip()], " ".join(sys.argv))
    print(Path(result["paths"]["summary"]).read_text())
