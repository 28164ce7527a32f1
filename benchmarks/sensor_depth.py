"""Held-out PSNR with the dataset's sensor depth as the depth prior, against the plane sweep's and none.

    python benchmarks/sensor_depth.py [--iterations 500] [--seeds 0 1]

The scene is written by the tests' ``layouts.write_transforms_scene`` as ``ns-process-data`` leaves a
depth-sensor capture: 9 views of a textured ball before a textured wall on a 60-degree arc, only
``images_4/`` kept (96x72), transforms.json with the 384x288 intrinsics, and per frame a 16-bit PNG of
z-depth in millimetres at 48x36 (``depth_file_path``; a sensor's depth is coarser than its photos).
sparsepose (the tests' tiny field, 512 rays a step) trains on views 0, 4, 8 with the dataset's poses and
is scored on views 2 and 6 (in full):

- ``sensor``: the sensor depth is the depth prior (``--sensor-depth use``, the default);
- ``plane-sweep``: it is ignored, and the plane sweep on the dataset's poses makes the prior;
- ``none``: no depth prior (``--depth-prior none``).

Writes ``benchmarks/results/sensor_depth/sensor_depth.csv`` and ``.md`` (training runs and their rows stay
under ``runs/``, out of git).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "benchmarks"))

from frontend_poses import markdown_table, run_header, write_results  # noqa: E402
from layouts import write_transforms_scene  # noqa: E402
from sparsepose_method.eval.bench import BenchSettings, configure, seed_everything  # noqa: E402

VARIANTS = {
    "sensor": {"depth_prior": "auto", "sensor_depth": "use"},
    "plane-sweep": {"depth_prior": "auto", "sensor_depth": "ignore"},
    "none": {"depth_prior": "none", "sensor_depth": "use"},
}
# The tests' tiny field (tests/conftest.py's tiny_trainer_config), so that a CPU shared with other work
# trains each variant in minutes: the comparison is between priors, not capacities.
MODEL = {
    "log2_hashmap_size": 12, "num_levels": 8, "max_res": 256, "num_proposal_samples_per_ray": (32, 16),
    "num_nerf_samples_per_ray": 16,
    "proposal_net_args_list": [
        {"hidden_dim": 16, "log2_hashmap_size": 12, "num_levels": 4, "max_res": 64, "use_linear": False},
        {"hidden_dim": 16, "log2_hashmap_size": 12, "num_levels": 4, "max_res": 128, "use_linear": False},
    ],
}
TRAIN_VIEWS = ("0", "4", "8")
TEST_VIEWS = ("2", "6")


def run_variant(scene: Path, out: Path, variant: str, iterations: int, seed: int) -> dict:
    """Train one variant and score its held-out views; returns the CSV row."""
    import torch

    settings = BenchSettings(data=scene, out=out / f"{variant}-seed{seed}", train_views=TRAIN_VIEWS, test_views=TEST_VIEWS,
                             depth_prior=VARIANTS[variant]["depth_prior"], iterations=iterations, seed=seed,
                             rays_per_batch=512, model_overrides=dict(MODEL))
    seed_everything(seed)
    config = configure("sparsepose", settings)
    config.pipeline.datamanager.dataparser.sensor_depth = VARIANTS[variant]["sensor_depth"]
    started = time.perf_counter()
    trainer = config.setup(local_rank=0, world_size=1)
    trainer.setup()
    prior_backend = trainer.pipeline.datamanager.train_dataparser_outputs.metadata.get("prior_backend")
    trainer.train()
    train_seconds = time.perf_counter() - started
    trainer.pipeline.eval()
    with torch.no_grad():
        metrics = trainer.pipeline.get_average_eval_image_metrics()
    return {"variant": variant, "seed": seed, "prior_backend": prior_backend or "none", "iterations": iterations,
            "psnr": round(float(metrics["psnr"]), 2), "ssim": round(float(metrics["ssim"]), 4),
            "seconds": round(train_seconds, 1)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=500)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "sensor_depth")
    args = parser.parse_args()
    runs = args.out / "runs"
    scene = runs / "scene"
    # Each finished run is appended to runs/rows.jsonl and not trained again when the script is started
    # again with the same options (a session may end mid-benchmark); the scene is written once.
    done_file = runs / "rows.jsonl"
    rows = [json.loads(line) for line in done_file.read_text().splitlines()] if done_file.exists() else []
    if not scene.exists():
        write_transforms_scene(scene, num_views=9, full_size=(384, 288), factor=4, depth=True, depth_size=(48, 36))
    load_start = os.getloadavg()
    for seed in args.seeds:
        for variant in args.variants:
            if any(r["variant"] == variant and r["seed"] == seed and r["iterations"] == args.iterations for r in rows):
                continue
            row = run_variant(scene, runs, variant, args.iterations, seed)
            rows.append(row)
            with open(done_file, "a") as handle:
                handle.write(json.dumps(row) + "\n")
            print(row, flush=True)
    rows = [r for r in rows if r["iterations"] == args.iterations and r["seed"] in args.seeds and r["variant"] in args.variants]
    fields = list(rows[0])
    table = markdown_table(rows, fields, text=("variant", "prior_backend", "psnr", "ssim"))
    note = ("Scene: this script's docstring (test-made, 96x72 images, depth PNGs in millimetres at 48x36). psnr / "
            "ssim: the held-out views 2 and 6 in full after the last iteration, the dataset's poses. prior_backend: "
            "what made the depth prior (sensor: the depth files; given: the plane sweep on the dataset's poses). "
            "seconds: setup and training, on a CPU shared with other work.")
    write_results(args.out / "sensor_depth", "Sensor depth as the depth prior: held-out PSNR with and without it",
                  run_header(load_start), rows, fields, table + "\n\n" + note)
    return 0


if __name__ == "__main__":
    sys.exit(main())
