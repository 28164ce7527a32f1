"""Does training's pose refinement move the whole rig away from the held-out cameras?

    python benchmarks/posefree_realign.py [--scenes dtu_scan24,temple,fern]

For pose-free runs of ``benchmarks/nvs.py`` (sparsepose 5 min; their checkpoints stay in the ignored
``runs/`` folders), the held-out cameras were aligned to the front end's training cameras before
training. Where the camera optimizer then refined the training poses, the rig as a whole may have
drifted (a similarity the photometric loss does not see). This fits that similarity (Umeyama, from the
training camera centres before to after refinement), applies it to the held-out cameras, and compares
the PSNR on the same 8192 sampled held-out pixels before and after. Writes
``benchmarks/results/nvs/posefree/realign.md``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from sparsepose_method.eval.bench import machine_description  # noqa: E402
from sparsepose_method.eval.progress import sampled_psnr  # noqa: E402
from sparsepose_method.geometry import umeyama_sim3  # noqa: E402

RESULTS = REPO / "benchmarks" / "results" / "nvs" / "posefree"


def realigned_psnr(config: Path) -> dict:
    from nerfstudio.utils.eval_utils import eval_setup

    _, pipeline, _, _ = eval_setup(config, test_mode="test")
    model = pipeline.model
    train = pipeline.datamanager.train_dataset.cameras
    with torch.no_grad():
        adj = model.camera_optimizer(torch.arange(len(train))).cpu()
    before_centres = train.camera_to_worlds[:, :3, 3].cpu().double().numpy()
    after_centres = before_centres + adj[:, :3, 3].double().numpy()
    sim = umeyama_sim3(before_centres, after_centres)
    psnr_before = sampled_psnr(pipeline, 8192)
    cameras = pipeline.datamanager.eval_dataset.cameras
    c2w = np.tile(np.eye(4), (len(cameras), 1, 1))
    c2w[:, :3, :4] = cameras.camera_to_worlds.cpu().double().numpy()
    moved = torch.from_numpy(sim.apply_to_poses(c2w)[:, :3, :4]).to(cameras.camera_to_worlds)
    cameras.camera_to_worlds = moved
    angle = float(np.degrees(np.arccos(np.clip((np.trace(sim.rotation) - 1) / 2, -1, 1))))
    return {"camera_optimizer": model.config.camera_optimizer.mode, "rig_rotation_deg": angle, "rig_scale": sim.scale,
            "psnr_sampled": psnr_before, "psnr_sampled_realigned": sampled_psnr(pipeline, 8192)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenes", default="dtu_scan24,temple,fern")
    args = parser.parse_args()
    lines = ["| scene | camera optimizer | rig rotation (deg) | rig scale | sampled PSNR | re-aligned |", "|---|---|---|---|---|---|"]
    for scene in args.scenes.split(","):
        configs = sorted((RESULTS / scene / "sparsepose_300s" / "runs").glob("**/config.yml"))
        if not configs:
            lines.append(f"| {scene} | not run | | | | |")
            continue
        r = realigned_psnr(configs[0])
        lines.append(f"| {scene} | {r['camera_optimizer']} | {r['rig_rotation_deg']:.2f} | {r['rig_scale']:.4f} | "
                     f"{r['psnr_sampled']:.2f} | {r['psnr_sampled_realigned']:.2f} |")
        print(lines[-1], flush=True)
    text = ("# Pose-free: held-out cameras re-aligned after training's pose refinement\n\n" + "\n".join(lines)
            + f"\n\nCommand: `python benchmarks/posefree_realign.py --scenes {args.scenes}`\nMachine: {machine_description()}\n")
    (RESULTS / "realign.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
