"""How much of each training photo the scene plan's box can explain: the share of training rays that
never enter the box (outside it the field has no density: those pixels are only the colour of the last
sample, on the box's surface), and the share of pixels whose depth prior lies beyond where the ray leaves
the box.

    python benchmarks/box_coverage.py --scenes fox,beer_can,wooden_bird [--run sparsepose_300s] [--rays 4000]

Reads the config.yml and plan.json that ``benchmarks/nvs.py --protocol gt`` kept for ``--run`` (the
ignored ``runs/`` folder of ``benchmarks/results/nvs/gt/<scene>/<run>/``), builds the run's training data
(its cached depth prior) and draws ``--rays`` random pixels per training view; trains nothing. A run
whose plan chose contraction has no box and is reported as such.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

RESULTS = REPO / "benchmarks" / "results" / "nvs" / "gt"


def box_exits(origins: np.ndarray, directions: np.ndarray, box: np.ndarray):
    """``(t_exit, miss)`` per ray of the axis-aligned ``box`` ``(2, 3)`` (slab test): ray parameter where the
    ray leaves the box, and whether it never enters it in front of its origin."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (box[0] - origins) / directions, (box[1] - origins) / directions
    t_near = np.max(np.minimum(t1, t2), axis=-1)
    t_far = np.min(np.maximum(t1, t2), axis=-1)
    return t_far, t_far <= np.maximum(t_near, 0.0)


def coverage(scene: str, run: str, rays: int) -> str:
    import torch
    import yaml

    configs = sorted((RESULTS / scene / run / "runs").glob("**/config.yml"))
    if not configs:
        return f"| {scene} | no {run} checkpoint | | | | |"
    plan = json.loads((configs[-1].parent / "plan.json").read_text())
    if plan.get("scene_box") is None:
        return f"| {scene} | contracted (no box) | | | | |"
    box = np.asarray(plan["scene_box"])
    config = yaml.load(configs[-1].read_text(), Loader=yaml.Loader)
    outputs = config.pipeline.datamanager.dataparser.setup().get_dataparser_outputs("train")
    cameras, depths = outputs.cameras, outputs.metadata["depth_maps"]
    rng = np.random.default_rng(0)
    misses, beyond = [], []
    for i, depth in enumerate(depths):
        height, width = int(cameras.height[i]), int(cameras.width[i])  # the prior may be at the photos' size
        ys, xs = rng.integers(0, height, rays), rng.integers(0, width, rays)
        coords = torch.from_numpy(np.stack([ys, xs], -1) + 0.5).float()
        bundle = cameras[i : i + 1].generate_rays(camera_indices=0, coords=coords)
        origins, directions = bundle.origins.numpy(), bundle.directions.numpy()
        forward = -cameras.camera_to_worlds[i, :3, 2].numpy()  # OpenGL camera: looks along -z
        t_exit, miss = box_exits(origins, directions, box)
        z_exit = np.where(miss, 0.0, t_exit * (directions @ forward))
        prior = depth[((ys + 0.5) * depth.shape[0] / height).astype(int), ((xs + 0.5) * depth.shape[1] / width).astype(int)]
        valid = np.isfinite(prior) & (prior > 0)
        misses.append(miss)
        beyond.append(prior[valid] > z_exit[valid])
    miss, past = np.concatenate(misses), np.concatenate(beyond)
    sizes = np.round(box[1] - box[0], 2).tolist()
    return f"| {scene} | {sizes} | {len(depths)} | {100 * miss.mean():.0f}% | {100 * past.mean():.0f}% | {len(miss)} |"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenes", default="fox,beer_can,wooden_bird")
    parser.add_argument("--run", default="sparsepose_300s")
    parser.add_argument("--rays", type=int, default=4000, help="random pixels per training view")
    args = parser.parse_args()
    lines = ["| scene | box size | views | rays missing the box | pixels with the prior beyond the box | rays |",
             "|---|---|---|---|---|---|"]
    lines += [coverage(scene, args.run, args.rays) for scene in args.scenes.split(",")]
    print("\n".join(lines))


if __name__ == "__main__":
    main()
