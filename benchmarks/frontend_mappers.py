"""pycolmap's mappers on 4+ views, and what to fall back to where the incremental one fails.

    python benchmarks/frontend_mappers.py [--data ../shared/data] [--views 6 12 16 24]

Subsets of fern and horns of several sizes, both spread over the capture (LLFF training views) and
consecutive (the first non-test images in order), on the classical backend's keypoints and matches.
Each subset runs: the incremental mapper at COLMAP's defaults; the same made to fail (initial-pair
triangulation angle 89 degrees, which no pair meets: "No good initial image pair found"); and the two
fallbacks of ``SfmSettings.mappers`` alone, the incremental mapper with its initial-pair thresholds
divided by 4 and GLOMAP's global mapper. Accuracy against the datasets' poses (RRA/RTA@5 of the
registered views, focal error in units of the longer side); times are wall seconds on this machine.

Writes ``benchmarks/results/frontend_mappers.csv`` and ``.md`` (command, CPU, date, load).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from frontend_poses import markdown_table, run_header, write_results  # noqa: E402

from sparsepose_method.data.scene_readers import read_posed_views  # noqa: E402
from sparsepose_method.eval.pose_metrics import focal_error, pose_metrics  # noqa: E402
from sparsepose_method.eval.splits import SCENE_FOLDERS, llff_train_views  # noqa: E402

COLUMNS = ["scene", "subset", "views", "mapper", "registered", "rra@5", "rta@5", "focal_error", "points", "seconds"]

RUNS = {
    "incremental (defaults)": {"mappers": ("incremental",)},
    "incremental, made to fail": {"mappers": ("incremental",), "init_min_tri_angle_deg": 89.0},
    "relaxed (thresholds / 4)": {"mappers": ("relaxed",)},
    "global (GLOMAP)": {"mappers": ("global",)},
}
"""What each row runs (arguments of :func:`~sparsepose_method.frontend.colmap_model.map_with_pycolmap`)."""


def subset_indices(num_images: int, count: int, kind: str):
    """LLFF training views: ``spread`` evenly over the capture, or the first ``count`` ``consecutive`` ones."""
    if kind == "spread":
        return llff_train_views(num_images, count)
    return [i for i in range(num_images) if i % 8][:count]


def main() -> int:
    from sparsepose_method.frontend.classical import features_and_matches
    from sparsepose_method.frontend.colmap_model import map_with_pycolmap
    from sparsepose_method.frontend.images import load_rgb
    from sparsepose_method.frontend.settings import FrontendSettings

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    parser.add_argument("--scenes", nargs="+", default=["fern", "horns"])
    parser.add_argument("--views", nargs="+", type=int, default=[6, 12, 16, 24])
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "frontend_mappers")
    args = parser.parse_args()
    load_start = os.getloadavg()
    rows = []
    for scene in args.scenes:
        views = read_posed_views(args.data / SCENE_FOLDERS[scene])
        for count in args.views:
            for kind in ("spread", "consecutive"):
                idx = subset_indices(len(views), count, kind)
                if len(idx) < count:
                    continue  # fern has 17 non-test images
                gt = views.subset(idx)
                features, matches = features_and_matches([load_rgb(p) for p in gt.image_paths], FrontendSettings(), {}, None)
                sizes = np.asarray(gt.image_sizes)
                for label, options in RUNS.items():
                    t0 = time.perf_counter()
                    model, _, _ = map_with_pycolmap(features, matches, sizes, **options)
                    seconds = time.perf_counter() - t0
                    reg = model.registered
                    row = {"scene": scene, "subset": kind, "views": count, "mapper": label,
                           "registered": f"{int(reg.sum())}/{count}", "rra@5": None, "rta@5": None, "focal_error": None,
                           "points": len(model.points), "seconds": seconds}
                    if reg.sum() >= 2:
                        metrics = pose_metrics(model.cam_to_world[reg], gt.cam_to_world[reg])
                        row.update({"rra@5": metrics["rra@5"], "rta@5": metrics["rta@5"], "focal_error": float(
                            np.median(focal_error(model.intrinsics[reg], gt.intrinsics[reg], sizes[reg], sizes[reg])))})
                    rows.append(row)
                    print(" ".join(f"{k}={row[k]}" for k in COLUMNS), flush=True)
    header = run_header(load_start)
    table = markdown_table(rows, COLUMNS, {"rra@5", "rta@5"}, text=("scene", "subset", "views", "mapper", "registered"))
    write_results(args.out, "pycolmap's mappers on 4+ views, and their fallbacks", header, rows, COLUMNS, table)
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
