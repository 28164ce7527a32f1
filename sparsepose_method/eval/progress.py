"""Error against run time: a row per evaluation point, written while any nerfstudio model trains.

:class:`TrainingProgress` wraps a nerfstudio ``Trainer``'s ``train_iteration`` (so it works for
sparsepose and for baselines such as nerfacto alike). It accumulates the wall time spent inside
training iterations only, and at log-spaced steps evaluates the held-out views (PSNR, SSIM, LPIPS when
available) and the rendered depth against the prior on training rays, outside the timed region.
Rows go to ``progress.csv`` (fixed columns, :data:`PROGRESS_COLUMNS`) and ``progress.jsonl`` (every
loss term) in the run folder.
"""

from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np
import torch

from sparsepose_method.image_metrics import psnr_from_mse

PROGRESS_COLUMNS = (
    "method",
    "step",
    "train_seconds",
    "eval_seconds",
    "loss_total",
    "rgb_loss",
    "interlevel_loss",
    "distortion_loss",
    "pearson_depth_loss",
    "confidence_depth_loss",
    "depth_loss",
    "psnr",
    "ssim",
    "lpips",
    "psnr_sampled",
    "depth_abs_rel_vs_prior",
)
"""Columns of ``progress.csv``; a value a method does not have is left empty. ``psnr_sampled`` is the
PSNR over a fixed random set of held-out pixels (the same set for every method of a benchmark), a cheap
estimate used between full evaluations on a CPU."""


def log_spaced_steps(total_steps: int, count: int) -> List[int]:
    """About ``count`` distinct steps in ``[0, total_steps - 1]``, log-spaced, always ending at the last.

    ``count <= 0`` or ``total_steps <= 0`` gives ``[]``.

    Example:
        >>> log_spaced_steps(1000, 4)
        [0, 9, 99, 999]
    """
    if count <= 0 or total_steps <= 0:
        return []
    if count == 1 or total_steps == 1:
        return [total_steps - 1]
    steps = np.unique(np.round(np.geomspace(1, total_steps, count)).astype(int) - 1)
    return [int(s) for s in steps]


def depth_error_against_prior(
    model, cameras, depth_maps: Sequence[np.ndarray], num_rays: int = 2048, seed: int = 0
) -> Optional[float]:
    """Median absolute relative error of the rendered z-depth against the prior on random training pixels.

    Args:
        model: a nerfstudio model whose outputs include ``expected_depth`` (or ``depth``) ray distances.
        cameras: the training ``Cameras`` (``N``), in the same frame as ``depth_maps``.
        depth_maps: ``N`` float ``(H_i, W_i)`` prior z-depths, NaN where unknown; a map at another size
            than its camera (the prior at the photos' size, training downscaled) is read at the camera's
            pixels scaled to the map.

    Returns:
        ``median(|z_rendered - z_prior| / z_prior)`` over valid pixels, or None when none is valid. The
        median, because the prior's completed (low-confidence) regions make the mean an outlier average.
    """
    generator = np.random.default_rng(seed)
    coords, cams, priors = [], [], []
    per_image = max(1, num_rays // max(1, len(depth_maps)))
    for i, depth in enumerate(depth_maps):
        valid = np.argwhere(np.isfinite(depth) & (depth > 0))
        if len(valid) == 0:
            continue
        pick = valid[generator.integers(0, len(valid), size=min(per_image, len(valid)))]
        # Map pixel centres to the camera's pixels (the prior may be at the photos' full size).
        scale = np.array([float(cameras.height[i]) / depth.shape[0], float(cameras.width[i]) / depth.shape[1]])
        coords.append((pick + 0.5) * scale)
        cams.append(np.full(len(pick), i))
        priors.append(depth[pick[:, 0], pick[:, 1]])
    if not coords:
        return None
    device = model.device
    coords_t = torch.from_numpy(np.concatenate(coords)).float().to(device)
    cams_t = torch.from_numpy(np.concatenate(cams)).long().to(device)[:, None]
    prior_t = torch.from_numpy(np.concatenate(priors)).float().to(device)
    bundle = cameras.to(device).generate_rays(camera_indices=cams_t, coords=coords_t)
    with torch.no_grad():
        outputs = model(bundle)
    distance = outputs.get("expected_depth", outputs.get("depth")).reshape(-1)
    norms = bundle.metadata.get("directions_norm") if bundle.metadata else None
    z = distance / norms.reshape(-1) if norms is not None else distance
    return float(((z - prior_t).abs() / prior_t).median().item())


def sampled_squared_errors(pipeline, num_pixels: int, seed: int = 0, chunk: int = 4096) -> List[torch.Tensor]:
    """Per held-out image, the ``(P,)`` squared colour errors (mean over RGB) of the model at ``P =
    num_pixels // images`` pixels drawn with ``seed`` (same pixels for any model on the same eval images),
    rendered in eval mode without gradients."""
    model = getattr(pipeline.model, "module", pipeline.model)
    dataset = pipeline.datamanager.eval_dataset
    generator = np.random.default_rng(seed)
    per_image = max(1, num_pixels // len(dataset))
    errors = []
    was_training = model.training
    model.eval()  # no sampling jitter, no training-only outputs
    for i in range(len(dataset)):
        image = dataset[i]["image"][..., :3]
        height, width = image.shape[:2]
        ys = generator.integers(0, height, per_image)
        xs = generator.integers(0, width, per_image)
        coords = torch.from_numpy(np.stack([ys, xs], -1) + 0.5).float()
        cams = torch.full((per_image, 1), i, dtype=torch.long)
        bundle = dataset.cameras.to(model.device).generate_rays(camera_indices=cams.to(model.device), coords=coords.to(model.device))
        with torch.no_grad():
            rgb = torch.cat([model(bundle[k : k + chunk])["rgb"] for k in range(0, per_image, chunk)])
        errors.append(((rgb.cpu().clamp(0, 1) - image[torch.from_numpy(ys), torch.from_numpy(xs)]) ** 2).mean(dim=-1))
    model.train(was_training)
    return errors


def sampled_psnr(pipeline, num_pixels: int, seed: int = 0, chunk: int = 4096) -> float:
    """PSNR of the model over the held-out pixels of :func:`sampled_squared_errors`, all images together."""
    return float(psnr_from_mse(torch.cat(sampled_squared_errors(pipeline, num_pixels, seed, chunk)).mean()))


class TrainingProgress:
    """Evaluate at ``eval_steps`` while ``trainer`` trains, writing rows to ``out_dir``.

    Args:
        trainer: a set-up nerfstudio ``Trainer`` (``trainer.setup()`` done).
        out_dir: folder for ``progress.csv`` / ``progress.jsonl`` (created).
        eval_steps: steps after which to evaluate (see :func:`log_spaced_steps`).
        method: the method's name written in every row.
        depth_maps: prior depth of the training views (normalized), for ``depth_abs_rel_vs_prior``.
        sampled_pixels: when set, intermediate evaluations compute only ``psnr_sampled`` on this many
            held-out pixels; the last one (the last step) is a full evaluation too.
        last_step: the final step of the run (for ``sampled_pixels``).
        final_full_eval: with ``sampled_pixels``, evaluate the last point in full as well.
    """

    def __init__(
        self,
        trainer,
        out_dir: Path,
        eval_steps: Sequence[int],
        method: str,
        depth_maps: Optional[Sequence[np.ndarray]] = None,
        sampled_pixels: Optional[int] = None,
        last_step: Optional[int] = None,
        final_full_eval: bool = True,
    ):
        self.sampled_pixels = sampled_pixels
        self.final_full_eval = final_full_eval
        self.last_step = last_step
        self.trainer = trainer
        self.out_dir = Path(out_dir)
        self.eval_steps = set(int(s) for s in eval_steps)
        self.method = method
        self.depth_maps = depth_maps
        self.train_seconds = 0.0
        self.eval_seconds = 0.0
        self.rows: List[Dict] = []
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.csv_path = self.out_dir / "progress.csv"
        self.jsonl_path = self.out_dir / "progress.jsonl"
        if not self.csv_path.exists():
            with open(self.csv_path, "w", newline="") as handle:
                csv.writer(handle).writerow(PROGRESS_COLUMNS)
        self._wrapped = trainer.train_iteration
        trainer.train_iteration = self._train_iteration

    def _train_iteration(self, step: int):
        start = time.perf_counter()
        loss, loss_dict, metrics_dict = self._wrapped(step)
        if torch.cuda.is_available():
            torch.cuda.synchronize()
        self.train_seconds += time.perf_counter() - start
        due = step in self.eval_steps
        final = step == self.last_step
        if due or final:
            full = self.sampled_pixels is None or (final and self.final_full_eval)
            self.evaluate(step, {"loss_total": loss, **loss_dict}, full=full)
        return loss, loss_dict, metrics_dict

    def reschedule(self, total_steps: int, count: int, first_step: int = 0) -> None:
        """Evaluate at ``count`` log-spaced steps of a run of ``total_steps`` (those from ``first_step``
        on) and treat its last step as the final one (a time budget sets the run's length after it
        started)."""
        self.eval_steps = set(s for s in log_spaced_steps(total_steps, count) if s >= first_step)
        self.last_step = int(total_steps) - 1

    def evaluate(self, step: int, losses: Dict[str, torch.Tensor], full: bool = True) -> Dict:
        """Evaluate now and append a row (not counted as training time)."""
        start = time.perf_counter()
        pipeline = self.trainer.pipeline
        pipeline.eval()
        try:
            metrics = pipeline.get_average_eval_image_metrics(step=step) if full else {}
            if self.sampled_pixels:
                metrics["psnr_sampled"] = sampled_psnr(pipeline, self.sampled_pixels)
            model = getattr(pipeline.model, "module", pipeline.model)
            if self.depth_maps is not None:
                error = depth_error_against_prior(model, pipeline.datamanager.train_dataset.cameras, self.depth_maps)
                if error is not None:
                    metrics["depth_abs_rel_vs_prior"] = error
        finally:
            pipeline.train()
        self.eval_seconds += time.perf_counter() - start
        row = {
            "method": self.method,
            "step": step,
            "train_seconds": self.train_seconds,
            "eval_seconds": self.eval_seconds,
            **{key: float(value.detach()) if torch.is_tensor(value) else float(value) for key, value in losses.items()},
            **{key: float(value) for key, value in metrics.items() if isinstance(value, (int, float))},
        }
        self.rows.append(row)
        with open(self.csv_path, "a", newline="") as handle:
            csv.writer(handle).writerow(["" if row.get(c) is None else _fmt(row.get(c, "")) for c in PROGRESS_COLUMNS])
        with open(self.jsonl_path, "a") as handle:
            handle.write(json.dumps(row) + "\n")
        return row


def _fmt(value) -> str:
    if isinstance(value, float):
        return "" if math.isnan(value) else f"{value:.6g}"
    return str(value)


def read_progress(path: Path) -> List[Dict]:
    """Rows of a ``progress.csv`` with numbers parsed (empty cells become None)."""
    rows = []
    with open(path, newline="") as handle:
        for raw in csv.DictReader(handle):
            row: Dict = {}
            for key, value in raw.items():
                if value in ("", None):
                    row[key] = None
                elif key == "method":
                    row[key] = value
                elif key == "step":
                    row[key] = int(float(value))
                else:
                    row[key] = float(value)
            rows.append(row)
    return rows
