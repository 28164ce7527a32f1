"""``sparsepose-eval-poses --prior PRIOR_DIR --gt GT_PATH --json OUT``: pose accuracy against ground truth."""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np

from sparsepose_method.errors import SparsePoseInputError, install_excepthook


def match_views_by_name(prior_names: List[str], prior_paths: List[Path], gt_names: List[str], gt_paths: List[Path]) -> List[Optional[int]]:
    """For each ground-truth view, the index of the prior view of the same image (by resolved path,
    else by file name when that name is unique in both), or None."""
    by_path = {Path(p).resolve(): i for i, p in enumerate(prior_paths)}
    counts: Dict[str, int] = {}
    for n in prior_names:
        counts[Path(n).name] = counts.get(Path(n).name, 0) + 1
    by_name = {Path(n).name: i for i, n in enumerate(prior_names) if counts[Path(n).name] == 1}
    gt_counts: Dict[str, int] = {}
    for n in gt_names:
        gt_counts[Path(n).name] = gt_counts.get(Path(n).name, 0) + 1
    out: List[Optional[int]] = []
    for name, path in zip(gt_names, gt_paths):
        idx = by_path.get(Path(path).resolve())
        if idx is None and gt_counts[Path(name).name] == 1:
            idx = by_name.get(Path(name).name)
        out.append(idx)
    return out


def evaluate_prior_poses(prior_dir: Path, gt_path: Path, downscale_factor: Optional[int] = None,
                         max_image_side: int = 1600) -> Dict[str, object]:
    """Pose metrics of a prior against a posed dataset, over the views the prior was asked for
    (its registered views plus those listed as unregistered). ``downscale_factor`` / ``max_image_side``
    pick the dataset's ``images_N/`` folder as the dataparser does (focal errors are relative to the
    image size, so any of its folders gives the same metrics)."""
    from sparsepose_method.data.scene_readers import read_posed_views
    from sparsepose_method.eval.pose_metrics import focal_error, pose_metrics
    from sparsepose_method.frontend.scene_prior import load_prior

    start = time.perf_counter()
    prior = load_prior(prior_dir, verify_images=False)
    gt = read_posed_views(Path(gt_path), downscale_factor=downscale_factor, max_side=max_image_side)
    wanted = list(prior.names) + list(prior.unregistered)
    wanted_paths = [Path(prior.images_dir) / n for n in wanted]
    match = match_views_by_name(wanted, wanted_paths, gt.names, gt.image_paths)
    gt_index = [g for g, m in enumerate(match) if m is not None]
    missing = [n for n in wanted if n not in {wanted[match[g]] for g in gt_index}]
    if missing:
        raise SparsePoseInputError(
            f"The ground truth {gt_path} has no camera for {', '.join(missing)}.",
            "Pass --gt with the posed dataset the images come from (matched by file name).",
        )
    order = sorted(gt_index, key=lambda g: match[g])
    gt_sub = gt.subset(order)
    est = np.tile(np.eye(4), (len(order), 1, 1))
    registered = np.zeros(len(order), dtype=bool)
    for row, g in enumerate(order):
        if match[g] < len(prior.names):
            est[row] = prior.cam_to_world[match[g]]
            registered[row] = True
    metrics = pose_metrics(est, gt_sub.cam_to_world, registered)
    rows = [match[g] for g in order if match[g] < len(prior.names)]
    errors = focal_error(prior.intrinsics[rows], gt_sub.intrinsics[registered], prior.image_sizes()[rows],
                         gt_sub.image_sizes[registered])
    metrics["focal_error"] = float(np.median(errors)) if len(errors) else None
    metrics["focal_error_per_view"] = [float(e) for e in errors]
    metrics["reliable"] = prior.quality.get("reliable")
    metrics["reasons"] = list(prior.quality.get("reasons", []))
    metrics["names"] = [wanted[match[g]] for g in order]
    metrics["backend"] = prior.backend
    metrics["prior_seconds"] = prior.seconds
    metrics["seconds"] = time.perf_counter() - start
    return metrics


def eval_poses_entrypoint(argv: Optional[List[str]] = None) -> int:
    install_excepthook()
    parser = argparse.ArgumentParser(prog="sparsepose-eval-poses", description="Pose accuracy of a prior against ground truth.")
    parser.add_argument("--prior", type=Path, required=True, help="prior folder written by sparsepose-estimate")
    parser.add_argument("--gt", type=Path, required=True, help="posed dataset (LLFF, Blender, transforms.json, COLMAP, DTU, Middlebury)")
    parser.add_argument("--json", type=Path, required=True, help="output JSON file (never overwritten)")
    parser.add_argument("--downscale-factor", type=int, default=None,
                        help="read the ground truth's images from images_N/ (default: the largest images/ or "
                             "images_N/ folder within --max-image-side), as ns-train's --downscale-factor")
    parser.add_argument("--max-image-side", type=int, default=1600, help="see --downscale-factor")
    args = parser.parse_args(argv)
    if args.json.exists():
        raise SparsePoseInputError(f"{args.json} already exists.", "Choose a new file name; existing files are never overwritten.")
    metrics = evaluate_prior_poses(args.prior, args.gt, args.downscale_factor, args.max_image_side)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{args.json.name}.", dir=args.json.parent)
    with os.fdopen(fd, "w") as handle:
        json.dump(metrics, handle, indent=1)
    os.link(tmp, args.json)  # fails rather than replacing a file created meanwhile
    os.unlink(tmp)
    keys = ["registration_rate", "ate", "ate_percent", "rra@5", "rta@5", "rra@15", "rta@15", "maa@30", "focal_error", "reliable"]
    print(" ".join(f"{k}={metrics[k]:.4g}" if isinstance(metrics[k], float) else f"{k}={metrics[k]}" for k in keys))
    if metrics["reasons"]:
        print("unreliable: " + "; ".join(metrics["reasons"]))
    return 0


if __name__ == "__main__":
    sys.exit(eval_poses_entrypoint())
