"""Error against run time: a row per evaluation point, written while any nerfstudio model trains.

:class:`TrainingProgress` wraps a nerfstudio ``Trainer``'s ``train_iteration`` (so it works for
sparsepose and for baselines such as nerfacto alike). It accumulates the wall time spent inside
training iterations only, and at log-spaced steps evaluates the held-out views (PSNR, SSIM, LPIPS when
available), the fit of the training views on sampled pixels (underfit or overfit: both PSNRs side by
side) and the rendered depth against the prior on training rays, outside the timed region.
Rows go to ``progress.csv`` (fixed columns, :data:`PROGRESS_COLUMNS`) and ``progress.jsonl`` (every
loss term) in the run folder.

Map: :func:`log_spaced_steps` (when), :func:`depth_error_against_prior`, :func:`sampled_squared_errors`
/ :func:`sampled_psnr` (held-out or training pixels), :func:`evaluation_scale` and
:func:`image_metrics_at_scale` (a final evaluation sized to a share of the training time, for a CPU),
:class:`TrainingProgress` (the recorder), :func:`read_progress`.
"""

from __future__ import annotations

import copy
import csv
import json
import math
import time
from pathlib import Path
from typing import Dict, List, Literal, Optional, Sequence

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
    "psnr_train_sampled",
    "eval_scale",
    "depth_abs_rel_vs_prior",
)
"""Columns of ``progress.csv``; a value a method does not have is left empty. ``psnr_sampled`` is the
PSNR over a fixed random set of held-out pixels (the same set for every method of a benchmark), a cheap
estimate used between full evaluations on a CPU. ``psnr_train_sampled`` is the same on the training
views' pixels: far above ``psnr_sampled`` means the held-out views limit the result (overfit), low
means the model has not fitted its own photos (underfit). ``eval_scale`` is the image size of the row's
``psnr`` / ``ssim`` / ``lpips`` as a fraction of the held-out views' own (1 = full size; empty where the
row has no image metrics)."""

DEPTH_ERROR_RAYS = 2048
"""Training rays of each evaluation's rendered depth against the prior (:func:`depth_error_against_prior`)."""

MIN_SAMPLED_RAYS = {"held_out": 1024, "training": 512, "depth": 512}
"""Floors of a budgeted final evaluation's sampled parts (a PSNR over 1024 pixels varies by about 0.1 dB
with the draw)."""

MIN_EVAL_SIDE = 32
"""A budgeted final evaluation whose held-out views would be smaller than this (shorter side, px) reports
the sampled PSNRs only: SSIM's 11-px window and LPIPS see little in a smaller image."""

FinalEval = Literal["full", "budgeted", "sampled"]
"""What the last evaluation of a run renders: every held-out view at full size (``full``, nerfstudio's
``get_average_eval_image_metrics``); the held-out views at the largest size whose predicted render time
fits what is left of the evaluation share of the training time (``budgeted``, see
:func:`evaluation_scale`); or only the sampled pixels (``sampled``)."""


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


def _training_rays_as_trained(model, bundle) -> None:
    """Apply the corrections the model trains into its training cameras (pose refinement, a learned focal)
    to ``bundle`` in place, as its training forward pass does: renders of the training views then show
    what training fitted. sparsepose's model names them in ``apply_training_ray_corrections``; nerfstudio
    models carry a ``camera_optimizer`` that only acts in training mode."""
    correct = getattr(model, "apply_training_ray_corrections", None)
    if correct is not None:
        correct(bundle)
    elif getattr(model, "camera_optimizer", None) is not None:
        model.camera_optimizer.apply_to_raybundle(bundle)


def sampled_squared_errors(
    pipeline, num_pixels: int, seed: int = 0, chunk: int = 4096, views: Literal["held_out", "training"] = "held_out"
) -> List[torch.Tensor]:
    """Per image of ``views``, the ``(P,)`` squared colour errors (mean over RGB) of the model at ``P =
    num_pixels // images`` pixels drawn with ``seed`` (same pixels for any model on the same images),
    rendered in eval mode without gradients.

    ``views="held_out"`` reads the datamanager's eval dataset; ``"training"`` its train dataset, with the
    training-time ray corrections applied (:func:`_training_rays_as_trained`), so the error is the fit of
    the photos the model was trained on.

    A view with a nerfstudio mask (``item["mask"]`` ``(H, W, 1)``, False = not scored) draws its pixels
    from the unmasked ones only, as uniformly as an unmasked view draws from all.

    Convention: ``num_pixels`` below the number of images still draws one pixel per image; a view
    masked whole contributes no pixel (an empty ``(0,)`` tensor).
    """
    model = getattr(pipeline.model, "module", pipeline.model)
    dataset = pipeline.datamanager.eval_dataset if views == "held_out" else pipeline.datamanager.train_dataset
    generator = np.random.default_rng(seed)
    per_image = max(1, num_pixels // len(dataset))
    errors = []
    was_training = model.training
    model.eval()  # no sampling jitter, no training-only outputs
    for i in range(len(dataset)):
        item = dataset[i]
        image = item["image"][..., :3]
        height, width = image.shape[:2]
        if "mask" in item:
            scored = torch.nonzero(item["mask"].reshape(height, width).bool()).numpy()
            if len(scored) == 0:
                errors.append(torch.zeros(0))
                continue
            ys, xs = scored[generator.integers(0, len(scored), per_image)].T
        else:
            ys = generator.integers(0, height, per_image)
            xs = generator.integers(0, width, per_image)
        coords = torch.from_numpy(np.stack([ys, xs], -1) + 0.5).float()
        cams = torch.full((per_image, 1), i, dtype=torch.long)
        bundle = dataset.cameras.to(model.device).generate_rays(camera_indices=cams.to(model.device), coords=coords.to(model.device))
        with torch.no_grad():
            if views == "training":
                _training_rays_as_trained(model, bundle)
            rgb = torch.cat([model(bundle[k : k + chunk])["rgb"] for k in range(0, per_image, chunk)])
        errors.append(((rgb.cpu().clamp(0, 1) - image[torch.from_numpy(ys), torch.from_numpy(xs)]) ** 2).mean(dim=-1))
    model.train(was_training)
    return errors


def sampled_psnr(
    pipeline, num_pixels: int, seed: int = 0, chunk: int = 4096, views: Literal["held_out", "training"] = "held_out"
) -> float:
    """PSNR of the model over the pixels of :func:`sampled_squared_errors`, all images together."""
    return float(psnr_from_mse(torch.cat(sampled_squared_errors(pipeline, num_pixels, seed, chunk, views)).mean()))


def evaluation_scale(full_pixels: int, rays_per_second: float, seconds_allowed: float) -> float:
    """Linear image scale at which rendering ``full_pixels`` pixels (all held-out views at full size)
    takes about ``seconds_allowed`` at ``rays_per_second``: ``min(1, sqrt(rate * seconds / pixels))``.

    Convention: no time allowed, a rate of 0 or no pixels give 0 (nothing fits); never above 1 (a final
    evaluation is never rendered above the views' own size).
    """
    if full_pixels <= 0 or not rays_per_second > 0 or not seconds_allowed > 0:
        return 0.0
    return float(min(1.0, math.sqrt(rays_per_second * seconds_allowed / full_pixels)))


def intermediate_evaluation_fits(train_seconds: float, eval_seconds: float, cost_seconds: float, fraction: float) -> bool:
    """Whether an intermediate evaluation costing ``cost_seconds`` keeps the intermediate evaluations
    within half of ``fraction`` of the training time so far: ``eval_seconds + cost <= fraction / 2 *
    train_seconds`` (the other half is the final evaluation's).

    The share accrues with training, so a short run skips its early points instead of spending its
    evaluation time before it has trained: with a 20% share and 5-s evaluations the first comes after
    50 s of training.

    Convention: an unknown cost (NaN) or a share of 0 never fits.
    """
    return bool(eval_seconds + cost_seconds <= 0.5 * fraction * train_seconds)


def image_metrics_at_scale(pipeline, scale: float) -> Dict[str, float]:
    """PSNR / SSIM / LPIPS of every held-out view rendered at ``scale`` times its size, against the photo
    resized to the same size by area averaging (what a camera of that size would record), averaged over
    the views like nerfstudio's ``get_average_eval_image_metrics``.

    The cameras are copied and rescaled (``Cameras.rescale_output_resolution``: focal, principal point
    and size; the lens distortion is in normalized coordinates and stays); ``scale = 1`` renders full size.
    """
    model = getattr(pipeline.model, "module", pipeline.model)
    dataset = pipeline.datamanager.eval_dataset
    cameras = copy.deepcopy(dataset.cameras)
    cameras.rescale_output_resolution(scale)
    totals: Dict[str, List[float]] = {}
    was_training = model.training
    model.eval()
    for i in range(len(dataset)):
        item = dataset[i]
        image = item["image"]
        batch = {"image": image} if "mask" not in item else {"image": image, "mask": item["mask"]}
        size = (int(cameras.height[i]), int(cameras.width[i]))
        if size != tuple(image.shape[:2]):
            batch["image"] = torch.nn.functional.interpolate(image.permute(2, 0, 1)[None].float(), size=size, mode="area")[0].permute(1, 2, 0)
            if "mask" in batch:  # nerfstudio's mask: its False pixels are not scored at any size
                batch["mask"] = torch.nn.functional.interpolate(item["mask"].permute(2, 0, 1)[None].float(), size=size)[0].permute(1, 2, 0) > 0.5
        with torch.no_grad():
            outputs = model.get_outputs_for_camera(cameras[i : i + 1].to(model.device))
            metrics, _ = model.get_image_metrics_and_images(outputs, batch)
        for key, value in metrics.items():
            totals.setdefault(key, []).append(float(value))
    model.train(was_training)
    return {key: float(np.mean(values)) for key, values in totals.items()}


class TrainingProgress:
    """Evaluate at ``eval_steps`` while ``trainer`` trains, writing rows to ``out_dir``.

    Args:
        trainer: a set-up nerfstudio ``Trainer`` (``trainer.setup()`` done).
        out_dir: folder for ``progress.csv`` / ``progress.jsonl`` (created).
        eval_steps: steps after which to evaluate (see :func:`log_spaced_steps`).
        method: the method's name written in every row.
        depth_maps: prior depth of the training views (normalized), for ``depth_abs_rel_vs_prior``.
        sampled_pixels: when set, intermediate evaluations compute only ``psnr_sampled`` on this many
            held-out pixels; the last evaluation (the last step) is then as ``final_eval`` says.
        last_step: the final step of the run (for ``sampled_pixels``).
        final_eval: with ``sampled_pixels``, what the last evaluation renders (:data:`FinalEval`).
        train_sampled_pixels: every evaluation also computes ``psnr_train_sampled`` on this many pixels
            of the training views; 0 turns it off.
        eval_time_fraction: ``budgeted``: all evaluations of the run together take about this share of
            its training time (the final one gets what the earlier ones left, its size from their
            measured render rate).
        announce: called with one line saying what the final evaluation measured and how long it took.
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
        final_eval: FinalEval = "full",
        train_sampled_pixels: int = 4096,
        eval_time_fraction: float = 0.2,
        announce=None,
    ):
        if final_eval not in ("full", "budgeted", "sampled"):
            raise ValueError(f"final_eval must be 'full', 'budgeted' or 'sampled', got {final_eval!r}")
        self.sampled_pixels = sampled_pixels
        self.final_eval = final_eval
        self.train_sampled_pixels = int(train_sampled_pixels)
        self.eval_time_fraction = float(eval_time_fraction)
        self.last_step = last_step
        self.trainer = trainer
        self.announce = announce
        self.out_dir = Path(out_dir)
        self.eval_steps = set(int(s) for s in eval_steps)
        self.method = method
        self.depth_maps = depth_maps
        self.train_seconds = 0.0
        self.eval_seconds = 0.0
        self.steps_trained = 0
        self.skipped_steps = 0
        """Due evaluations a ``budgeted`` run left out to keep within its share (see
        :func:`intermediate_evaluation_fits`)."""
        self.rendered_rays = 0
        """Rays the evaluations rendered so far (with ``render_seconds``: the measured render rate)."""
        self.render_seconds = 0.0
        self.last_description = ""
        """What the last evaluation measured, in words (printed at the end of a run)."""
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
        self.steps_trained += 1
        due = step in self.eval_steps
        final = step == self.last_step
        if due and not final and self.final_eval == "budgeted" and self.sampled_pixels:
            fits = intermediate_evaluation_fits(self.train_seconds, self.eval_seconds, self._evaluation_cost_s(), self.eval_time_fraction)
            self.skipped_steps += 0 if fits else 1
            due = fits
        if due or final:
            kind = "full" if self.sampled_pixels is None else (self.final_eval if final else "sampled")
            row = self.evaluate(step, {"loss_total": loss, **loss_dict}, kind=kind)
            if final and self.announce is not None:
                self.announce(
                    f"final evaluation at step {step}: {self.last_description}; evaluations took "
                    f"{self.eval_seconds:.0f} s in all against {self.train_seconds:.0f} s of training "
                    f"(progress.csv in {self.out_dir})"
                    + (f"; held-out PSNR {row['psnr']:.2f}" if row.get("psnr") is not None else "")
                    + (f", sampled {row['psnr_sampled']:.2f}" if row.get("psnr_sampled") is not None else "")
                    + (f", training views {row['psnr_train_sampled']:.2f} (sampled)" if row.get("psnr_train_sampled") is not None else "")
                )
        return loss, loss_dict, metrics_dict

    def reschedule(self, total_steps: int, count: int, first_step: int = 0) -> None:
        """Evaluate at ``count`` log-spaced steps of a run of ``total_steps`` (those from ``first_step``
        on) and treat its last step as the final one (a time budget sets the run's length after it
        started)."""
        self.eval_steps = set(s for s in log_spaced_steps(total_steps, count) if s >= first_step)
        self.last_step = int(total_steps) - 1

    def _count_render(self, rays: int, since: float) -> None:
        """Count ``rays`` rendered since ``since`` (``time.perf_counter``) into the measured render rate."""
        self.render_seconds += time.perf_counter() - since
        self.rendered_rays += int(rays)

    def _render_rate(self) -> float:
        """Rays per second the evaluations render: measured once one has run; before, the training's own
        ray rate (rendering without gradients measured 1-1.2x as fast here). 0 when neither is known."""
        if self.render_seconds > 0:
            return self.rendered_rays / self.render_seconds
        rays_per_batch = getattr(self.trainer.pipeline.datamanager.config, "train_num_rays_per_batch", 0)
        return self.steps_trained * rays_per_batch / self.train_seconds if self.train_seconds > 0 else 0.0

    def _sampled_rays(self, factor: float = 1.0) -> Dict[str, int]:
        """Rays of one evaluation's sampled parts, each cut by ``factor`` down to its floor
        (:data:`MIN_SAMPLED_RAYS`); a part that is off stays 0."""
        full = {"held_out": self.sampled_pixels or 0, "training": self.train_sampled_pixels,
                "depth": DEPTH_ERROR_RAYS if self.depth_maps is not None else 0}
        return {key: 0 if count == 0 else min(count, max(MIN_SAMPLED_RAYS[key], round(count * factor))) for key, count in full.items()}

    def _evaluation_cost_s(self) -> float:
        """Seconds one sampled evaluation takes: the mean of those that ran, else its rays at
        :meth:`_render_rate` (NaN when no rate is known yet)."""
        if self.rows:
            return self.eval_seconds / len(self.rows)
        rate = self._render_rate()
        return sum(self._sampled_rays().values()) / rate if rate > 0 else float("nan")

    def _budgeted_scale(self, pipeline, spent_now: float = 0.0) -> float:
        """The image scale of a ``budgeted`` final evaluation (:func:`evaluation_scale`) from the render
        rate the evaluations measured and the share of the training time that the earlier ones and the
        ``spent_now`` seconds of this one left."""
        cameras = pipeline.datamanager.eval_dataset.cameras
        full_pixels = int((cameras.width * cameras.height).sum())
        allowed = self.eval_time_fraction * self.train_seconds - self.eval_seconds - spent_now
        return evaluation_scale(full_pixels, self._render_rate(), allowed)

    def evaluate(self, step: int, losses: Dict[str, torch.Tensor], kind: FinalEval = "full") -> Dict:
        """Evaluate now and append a row (not counted as training time). ``kind``: ``full`` renders every
        held-out view at full size, ``budgeted`` at the size :meth:`_budgeted_scale` allows, ``sampled``
        only the sampled pixels (``psnr_sampled`` when ``sampled_pixels`` is set)."""
        start = time.perf_counter()
        pipeline = self.trainer.pipeline
        pipeline.eval()
        said: List[str] = []
        try:
            factor = 1.0
            if kind == "budgeted":  # the sampled parts too are cut to what the share leaves
                allowed = self.eval_time_fraction * self.train_seconds - self.eval_seconds
                factor = min(1.0, max(0.0, allowed) * self._render_rate() / max(1, sum(self._sampled_rays().values())))
            counts = self._sampled_rays(factor)
            metrics: Dict[str, float] = {}
            for views, column, words in (("held_out", "psnr_sampled", "PSNR on {} sampled held-out pixels"),
                                         ("training", "psnr_train_sampled", "on {} sampled training pixels")):
                if counts[views] > 0:
                    started = time.perf_counter()
                    errors = torch.cat(sampled_squared_errors(pipeline, counts[views], views=views))
                    self._count_render(len(errors), started)
                    metrics[column] = float(psnr_from_mse(errors.mean()))
                    said.append(words.format(counts[views]))
            model = getattr(pipeline.model, "module", pipeline.model)
            if counts["depth"] > 0:
                started = time.perf_counter()
                error = depth_error_against_prior(model, pipeline.datamanager.train_dataset.cameras, self.depth_maps,
                                                  num_rays=counts["depth"])
                self._count_render(counts["depth"], started)
                if error is not None:
                    metrics["depth_abs_rel_vs_prior"] = error
            scale = 0.0
            if kind == "full":
                scale = 1.0
                metrics.update(pipeline.get_average_eval_image_metrics(step=step))
                said.append("PSNR/SSIM/LPIPS of every held-out view at full size")
            elif kind == "budgeted":
                scale = self._budgeted_scale(pipeline, spent_now=time.perf_counter() - start)
                if scale * float(pipeline.datamanager.eval_dataset.cameras.height.min()) >= MIN_EVAL_SIDE:
                    metrics.update(image_metrics_at_scale(pipeline, scale))
                    said.append(f"PSNR/SSIM/LPIPS of every held-out view at {scale:.2f}x its size (the size whose "
                                f"render fits {self.eval_time_fraction:.0%} of the training time with the other evaluations)")
                else:
                    scale = 0.0
                    said.append(f"no full-view metrics: held-out views small enough to fit {self.eval_time_fraction:.0%} "
                                f"of the training time would be under {MIN_EVAL_SIDE} px")
                if self.skipped_steps:
                    said.append(f"{self.skipped_steps} earlier evaluation points left out to stay within that share")
            if scale > 0:
                metrics["eval_scale"] = scale
        finally:
            pipeline.train()
        self.eval_seconds += time.perf_counter() - start
        self.last_description = "; ".join(said)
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
            handle.write(json.dumps({**row, "evaluated": self.last_description}) + "\n")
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
