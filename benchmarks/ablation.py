"""Ablations on fern (3 training views, held-out every 8th view, ground-truth poses): the full model,
without frequency annealing, without low-frequency regularization (no patches, no L_U), without L_M,
and nerfstudio's nerfacto, all for the same number of iterations.

    python benchmarks/ablation.py [--iterations 600] [--seed 0] [--out benchmarks/results/ablation_fern]

One seed ranks variants only as far apart as seeds spread (up to ~1 dB at 600 iterations);
benchmarks/seeds.py repeats this script over seeds (and scenes), one process per run.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from scenes import SCENES  # noqa: E402
from sparsepose_method.eval import bench  # noqa: E402
from sparsepose_method.eval.report import ablation_table, load_bench, provenance  # noqa: E402

VARIANTS = ["sparsepose", "sparsepose-no-annealing", "sparsepose-no-lowfreq", "sparsepose-no-lm", "nerfacto"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scene", default="fern")
    parser.add_argument("--iterations", type=int, default=600)
    parser.add_argument("--rays", type=int, default=1024)
    parser.add_argument("--eval-points", type=int, default=6)
    parser.add_argument("--sampled-pixels", type=int, default=8192)
    parser.add_argument("--methods", default=",".join(VARIANTS))
    parser.add_argument("--seed", type=int, default=0, help="seed of ray and patch sampling and initialisation")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "ablation_fern")
    args = parser.parse_args()
    scene = SCENES[args.scene]
    command = "python benchmarks/ablation.py " + " ".join(sys.argv[1:])
    settings = bench.BenchSettings(
        data=scene.data, scene_format=scene.scene_format, out=args.out, train_views=scene.train_views,
        test_views=scene.test_views,
        max_image_side=scene.max_image_side, iterations=args.iterations, rays_per_batch=args.rays,
        eval_points=args.eval_points, sampled_pixels=args.sampled_pixels, seed=args.seed,
    )
    bench.run_benchmark(settings, args.methods.split(","), command=f"{command}  # {scene.note}")
    run = load_bench(args.out)
    text = "\n".join([f"# Ablations on {scene.name}", "", ablation_table(run), "", *provenance([run]), ""])
    (args.out / "ablation.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
