"""How the CPU defaults of `sparsepose` were chosen: variants of the hash grid, sample counts and loss
weights on fern (3 training views, held-out every 8th view, ground-truth poses), equal iterations.

    python benchmarks/tuning.py [--variants previous-default,fast,fast-res1024,...] [--iterations 600]

Every variant spells out the values it tests, so its meaning does not change with the defaults.
Writes tuning.csv and tuning.md in --out (default benchmarks/results/tuning_fern).
"""

import argparse
import csv
import json
import sys
from datetime import date
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from scenes import SCENES  # noqa: E402
from sparsepose_method.eval import bench  # noqa: E402

SMALL = {"log2_hashmap_size": 17, "num_proposal_samples_per_ray": (64, 32), "num_nerf_samples_per_ray": 24,
         "max_res": 2048}
VARIANTS = {
    "previous-default": {"log2_hashmap_size": 19, "num_proposal_samples_per_ray": (128, 64),
                         "num_nerf_samples_per_ray": 32, "max_res": 2048},
    "fast": SMALL,
    "fast-res1024": {**SMALL, "max_res": 1024},
    "fast-pearson0.3": {**SMALL, "pearson_loss_mult": 0.3},
    "fast-res1024-pearson0.3": {**SMALL, "max_res": 1024, "pearson_loss_mult": 0.3},
    "fast-distortion0.01": {**SMALL, "distortion_loss_mult": 0.01},
    "fast-no-annealing": {**SMALL, "frequency_annealing": False},
    "fast-no-depth-losses": {**SMALL, "low_frequency_regularization": False, "confidence_depth_loss": False},
}
COLUMNS = ["variant", "overrides", "status", "psnr", "ssim", "train_seconds", "depth_abs_rel_vs_prior"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--iterations", type=int, default=600)
    parser.add_argument("--rays", type=int, default=1024)
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "tuning_fern")
    args = parser.parse_args()
    scene = SCENES["fern"]
    rows = []
    for name in args.variants.split(","):
        settings = bench.BenchSettings(
            data=scene.data, out=args.out / "runs" / name, train_views=scene.train_views,
            max_image_side=scene.max_image_side, iterations=args.iterations, rays_per_batch=args.rays,
            eval_points=4, model_overrides=VARIANTS[name],
        )
        row = bench.run_method("sparsepose", settings)
        rows.append({"variant": name, "overrides": json.dumps(VARIANTS[name]), **{k: row.get(k) for k in COLUMNS[2:]}})
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "tuning.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    lines = ["| variant | PSNR | SSIM | train s | depth abs rel vs prior |", "|---|---|---|---|---|"]
    for row in rows:
        lines.append(f"| {row['variant']} | {row['psnr']:.2f} | {row['ssim']:.3f} | {row['train_seconds']:.0f} | "
                     f"{row['depth_abs_rel_vs_prior']:.3f} |")
    command = "python benchmarks/tuning.py " + " ".join(sys.argv[1:])
    text = "\n".join(["# Default tuning on fern", "", *lines, "",
                      f"Command: `{command}`; machine: {bench.machine_description()}; {date.today().isoformat()}.", ""])
    (args.out / "tuning.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
