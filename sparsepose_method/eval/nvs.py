"""Novel-view evaluation under the pose-free protocol, with optional test-time pose refinement.

Held-out cameras come from aligning the estimated training cameras to ground truth (see the
dataparser's ``--test-poses-from``). Residual misalignment makes renders shift against the test image,
so, following BARF, each test camera's pose can be refined photometrically with the radiance field
frozen before the metrics are computed. Both sets of metrics are reported.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional

import torch
from nerfstudio.cameras.lie_groups import exp_map_SO3xR3
from nerfstudio.utils import poses as pose_utils


def refine_test_poses(
    pipeline,
    steps: int = 200,
    learning_rate: float = 2e-3,
    num_rays: int = 1024,
    seed: int = 0,
) -> torch.Tensor:
    r"""Refine the eval cameras' poses by photometric error with the model frozen (in place).

    Each camera gets an :math:`\mathfrak{so}(3) \times \mathbb{R}^3` correction :math:`\delta_i`
    applied on the right of its camera-to-world (nerfstudio's camera-optimizer convention); Adam
    minimizes the mean squared colour error of ``num_rays`` random test pixels per step.

    Args:
        pipeline: a loaded nerfstudio pipeline whose datamanager has ``eval_pool`` (SparsePoseDataManager).
        steps: optimization steps (0 changes nothing).

    Returns:
        ``(N, 6)`` the corrections applied.
    """
    datamanager = pipeline.datamanager
    cameras = datamanager.eval_dataset.cameras
    model = pipeline.model
    device = model.device
    deltas = torch.zeros(len(cameras), 6, device=device, requires_grad=True)
    if steps <= 0:
        return deltas.detach()
    optimizer = torch.optim.Adam([deltas], lr=learning_rate)
    generator = torch.Generator().manual_seed(seed)
    frozen = [p for p in model.parameters() if p.requires_grad]
    for p in frozen:
        p.requires_grad_(False)
    was_training = model.training
    model.eval()
    try:
        for _ in range(steps):
            batch = datamanager.eval_pool.sample(num_rays, 0, generator)
            indices = batch["indices"].to(device)
            adjustment = exp_map_SO3xR3(deltas)[indices[:, 0]]
            bundle = cameras.to(device).generate_rays(
                camera_indices=indices[:, :1], coords=indices[:, 1:].float() + 0.5, camera_opt_to_camera=adjustment
            )
            outputs = model(bundle)
            target = model.renderer_rgb.blend_background(batch["image"].to(device))
            loss = torch.nn.functional.mse_loss(outputs["rgb"], target)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    finally:
        for p in frozen:
            p.requires_grad_(True)
        model.train(was_training)
    with torch.no_grad():
        refined = pose_utils.multiply(cameras.camera_to_worlds.to(device), exp_map_SO3xR3(deltas))
        cameras.camera_to_worlds.copy_(refined.to(cameras.camera_to_worlds))
    return deltas.detach()


def evaluate_novel_views(pipeline, refine_steps: int = 0, **refine_kwargs) -> Dict[str, object]:
    """Test-view metrics as loaded, and after :func:`refine_test_poses` when ``refine_steps > 0``."""
    result: Dict[str, object] = {}
    alignment = pipeline.datamanager.eval_dataset.metadata.get("test_pose_alignment")
    if alignment is not None:
        result["alignment"] = alignment
    pipeline.eval()
    result["unrefined"] = pipeline.get_average_eval_image_metrics()
    if refine_steps > 0:
        start = time.perf_counter()
        deltas = refine_test_poses(pipeline, steps=refine_steps, **refine_kwargs)
        result["refine_seconds"] = time.perf_counter() - start
        result["refine_rotation_deg"] = [float(torch.rad2deg(d[3:].norm())) for d in deltas]
        result["refine_translation"] = [float(d[:3].norm()) for d in deltas]
        pipeline.eval()
        result["refined"] = pipeline.get_average_eval_image_metrics()
    return result


def eval_nvs_entrypoint(argv: Optional[List[str]] = None) -> int:
    """Console script ``sparsepose-eval-nvs``."""
    import argparse

    from nerfstudio.utils.eval_utils import eval_setup

    parser = argparse.ArgumentParser(prog="sparsepose-eval-nvs", description=__doc__.split("\n\n")[0])
    parser.add_argument("--load-config", type=Path, required=True, help="config.yml of a trained run")
    parser.add_argument("--refine-steps", type=int, default=200, help="test-time pose refinement steps (0: none)")
    parser.add_argument("--refine-lr", type=float, default=2e-3)
    parser.add_argument("--refine-rays", type=int, default=1024)
    parser.add_argument("--json", type=Path, required=True, help="output metrics JSON")
    args = parser.parse_args(argv)
    _, pipeline, checkpoint, step = eval_setup(args.load_config, test_mode="test")
    result = evaluate_novel_views(
        pipeline, refine_steps=args.refine_steps, learning_rate=args.refine_lr, num_rays=args.refine_rays
    )
    result.update(checkpoint=str(checkpoint), step=step, config=str(args.load_config))
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=1, default=float))
    print(json.dumps({k: result[k] for k in ("unrefined", "refined", "alignment") if k in result}, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(eval_nvs_entrypoint())
