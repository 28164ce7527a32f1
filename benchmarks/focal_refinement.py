"""Does training recover the focal length when the prior's is wrong? (model.focal_refinement)

    python benchmarks/focal_refinement.py [--data ../shared/data] [--starts 0.8 1.0] [--iterations 600]

fern's standard 3 views; a prior is estimated with the focal held at ``start`` x the calibrated one
(``--focal --fix-focal``), then sparsepose trains pose-free on it (test cameras by the Sim(3) of the
training cameras to the ground truth, as ``sparsepose-eval-nvs``), pose refinement on, with and without
focal refinement. Reports the learned focal against the calibrated one and the held-out PSNR/SSIM.
Writes ``benchmarks/results/focal_refinement/focal_refinement.csv`` and ``.md``.
"""

from __future__ import annotations

import argparse
import csv
import json
import datetime as dt
import os
import shlex
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sparsepose_method.eval.bench import BenchSettings, machine_description, run_method  # noqa: E402
from sparsepose_method.eval.splits import SCENE_FOLDERS, standard_split  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    parser.add_argument("--starts", nargs="+", type=float, default=[0.8, 1.0])
    parser.add_argument("--iterations", type=int, default=600)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "focal_refinement")
    args = parser.parse_args()
    from sparsepose_method.frontend.api import estimate_prior
    from sparsepose_method.frontend.scene_prior import save_prior
    from sparsepose_method.frontend.settings import FrontendSettings
    from sparsepose_method.frontend.sfm import SfmSettings

    gt = standard_split("fern", args.data)
    true_focal = float(gt.intrinsics[0, 0, 0])
    runs = args.out / "runs"  # checkpoints and logs stay out of git (.gitignore)
    # Each finished run is appended to rows.jsonl and skipped when the script is started again
    # (a session may end mid-benchmark).
    done_file = args.out / "rows.jsonl"
    args.out.mkdir(parents=True, exist_ok=True)
    rows = [json.loads(line) for line in done_file.read_text().splitlines()] if done_file.exists() else []
    load_start = os.getloadavg()
    for start in args.starts:
        prior_dir = runs / f"prior_x{start:g}"
        if not prior_dir.exists():
            settings = FrontendSettings(backend="classical", sfm=SfmSettings(focal=start * true_focal, fix_focal=True))
            save_prior(estimate_prior(gt.image_paths, settings, progress=None), prior_dir)
        for refine in ([True] if start == 1.0 else [False, True]):
            if any(r["start_focal_vs_true"] == start and r["focal_refinement"] == refine for r in rows):
                continue
            bench = BenchSettings(
                data=prior_dir, out=runs / f"x{start:g}_{'refine' if refine else 'fixed'}", train_views=("all",),
                test_poses_from=args.data / SCENE_FOLDERS["fern"], max_image_side=252, iterations=args.iterations,
                eval_points=4, model_overrides={"focal_refinement": refine, "camera_refinement": True},
            )
            final = run_method("sparsepose", bench)
            scale = final.get("focal_scale", 1.0)
            row = {"start_focal_vs_true": start, "focal_refinement": refine, "status": final.get("status"),
                   "learned_scale": scale, "end_focal_vs_true": start * scale, "iterations": final.get("iterations"),
                   "psnr": final.get("psnr"), "ssim": final.get("ssim"), "train_seconds": final.get("train_seconds")}
            rows.append(row)
            with open(done_file, "a") as handle:
                handle.write(json.dumps(row) + "\n")
            print(row, flush=True)
    load_end = os.getloadavg()
    header = (f"command: python {' '.join(shlex.quote(a) for a in sys.argv)}\nmachine: {machine_description()}\n"
              f"date: {dt.datetime.now().astimezone().isoformat(timespec='seconds')}\n"
              f"load average (1 min) at start/end: {load_start[0]:.1f} / {load_end[0]:.1f}\n")
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "focal_refinement.csv", "w", newline="") as handle:
        for line in header.splitlines():
            handle.write(f"# {line}\n")
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    cols = list(rows[0])
    table = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        table.append("| " + " | ".join(f"{v:.4g}" if isinstance(v, float) else str(v) for v in r.values()) + " |")
    (args.out / "focal_refinement.md").write_text(
        "# Focal refinement in training: fern, prior focal held off by a factor\n\n```\n" + header + "```\n\n"
        + "\n".join(table) + "\n\nend_focal_vs_true = start x learned scale (1 = the calibrated focal). psnr / ssim: "
        "held-out views (fern's 0, 8, 16) at 252 px after the last iteration, pose-free protocol (test cameras "
        "by the Sim(3) of the training cameras to the ground truth), without test-time pose refinement.\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
