"""Novel-view synthesis on the four shared scenes (3 training views each): sparsepose and nerfstudio's
nerfacto and depth-nerfacto side by side, error against training time, and the paper-style tables.

    python benchmarks/nvs.py [--scenes fern,lego,dtu_scan24,temple] [--seconds 300] [--protocol gt|posefree]

gt: training poses from the dataset (depth prior estimated on them); posefree: the front end estimates
the training poses from the photos and held-out cameras come from Sim(3) alignment to ground truth.
Each method gets the same training-time budget. Writes benchmarks/results/nvs_<protocol>/<scene>/ (CSV,
PSNR/SSIM-vs-time PNGs, summary.md) and benchmarks/results/nvs_<protocol>/report.md.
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
from sparsepose_method.eval.report import build_report  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenes", default="fern,lego,dtu_scan24,temple")
    parser.add_argument("--methods", default="sparsepose,nerfacto,depth-nerfacto")
    parser.add_argument("--protocol", choices=["gt", "posefree"], default="gt")
    parser.add_argument("--seconds", type=float, default=300.0, help="training-time budget per method")
    parser.add_argument("--rays", type=int, default=1024)
    parser.add_argument("--eval-points", type=int, default=6)
    parser.add_argument("--sampled-pixels", type=int, default=8192)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    out = args.out or REPO / "benchmarks" / "results" / f"nvs_{args.protocol}"
    command = "python benchmarks/nvs.py " + " ".join(sys.argv[1:])
    folders = []
    for name in args.scenes.split(","):
        scene = SCENES[name]
        posefree = args.protocol == "posefree"
        settings = bench.BenchSettings(
            data=scene.photos_dir if posefree else scene.data,
            scene_format="images" if posefree else "auto",
            test_poses_from=scene.data if posefree else None,
            out=out / name,
            train_views=scene.train_views,
            test_views=scene.test_views,
            max_image_side=scene.max_image_side,
            iterations=10**6,
            seconds=args.seconds,
            rays_per_batch=args.rays,
            eval_points=args.eval_points,
            sampled_pixels=args.sampled_pixels,
        )
        bench.run_benchmark(settings, args.methods.split(","), command=f"{command}  # scene {name}: {scene.note}")
        folders.append(out / name)
    report = build_report(folders)
    (out / "report.md").write_text(report)
    print(report)


if __name__ == "__main__":
    main()
