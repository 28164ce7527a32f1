"""The scene plan against everything on, at equal training wall time, on two shared scenes.

"plan" is sparsepose as it runs by default (the scene plan decides contraction, sampler, background,
depth losses, appearance embedding and pose refinement from the data); "everything-on" switches every
component on whatever the scene. Same views, poses, rays per batch and time budget.

    python benchmarks/plan.py [--scenes fern,lego] [--seconds 240]

Writes benchmarks/results/plan/<scene>/ and benchmarks/results/plan/plan.md (accuracy and time per
iteration, each as a ratio plan / everything-on).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from scenes import SCENES  # noqa: E402
from sparsepose_method.eval import bench  # noqa: E402
from sparsepose_method.eval.report import provenance  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenes", default="fern,lego")
    parser.add_argument("--seconds", type=float, default=240.0)
    parser.add_argument("--rays", type=int, default=1024)
    parser.add_argument("--eval-points", type=int, default=5)
    parser.add_argument("--sampled-pixels", type=int, default=8192)
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "plan")
    args = parser.parse_args()
    command = "python benchmarks/plan.py " + " ".join(sys.argv[1:])
    lines = [
        "# Scene plan vs everything on, equal training time",
        "",
        "| scene | variant | PSNR | SSIM | iterations | s / iteration | PSNR plan - on | time / iteration plan / on |",
        "|---|---|---|---|---|---|---|---|",
    ]
    runs = []
    for name in args.scenes.split(","):
        scene = SCENES[name]
        settings = bench.BenchSettings(
            data=scene.data, out=args.out / name, train_views=scene.train_views, test_views=scene.test_views,
            max_image_side=scene.max_image_side, iterations=10**6, seconds=args.seconds, rays_per_batch=args.rays,
            eval_points=args.eval_points, sampled_pixels=args.sampled_pixels,
        )
        result = bench.run_benchmark(settings, ["sparsepose", "sparsepose-everything-on"], command=f"{command}  # {scene.note}")
        finals = {f["method"]: f for f in result["finals"]}
        plan, on = finals["sparsepose"], finals["sparsepose-everything-on"]
        per_it = {k: f["train_seconds"] / max(f["iterations"], 1) for k, f in finals.items() if f.get("status") == "ok"}
        for key, label in (("sparsepose", "plan"), ("sparsepose-everything-on", "everything on")):
            f = finals[key]
            lines.append(
                f"| {name} | {label} | {f.get('psnr', float('nan')):.2f} | {f.get('ssim', float('nan')):.3f} | "
                f"{f.get('iterations')} | {per_it.get(key, float('nan')):.3f} | "
                + (f"{plan['psnr'] - on['psnr']:+.2f} | {per_it['sparsepose'] / per_it['sparsepose-everything-on']:.2f} |" if key == "sparsepose" else " | |")
            )
        runs.append(json.loads((args.out / name / "final.json").read_text()))
    lines += ["", *provenance(runs), ""]
    (args.out / "plan.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
