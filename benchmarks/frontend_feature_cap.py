"""Pose time and accuracy against the SIFT keypoint cap (``FrontendSettings.max_features``).

    python benchmarks/frontend_feature_cap.py [--data ../shared/data] [--caps 8192 2000] [--scenes fern horns]

For each scene: its standard 3 views at their own 504 px, the same 3 views resampled to 706 x 529
(bicubic: a densely textured 700-px set, SIFT finding 3.7-4.6k keypoints per photo where the 504 px
photos give 1.6-1.8k), and 6 LLFF training views at 504 px. The classical backend end to end (a tiny
dense stage: only the poses are compared), once per cap, in this one process. Accuracy against the
datasets' poses (RRA/RTA@5 over all pairs, focal error in units of the longer side); times are wall
seconds of the pose stage on this machine, so compare the caps within one run.

Writes ``benchmarks/results/frontend_feature_cap.csv`` and ``.md`` (command, CPU, date, load).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from frontend_poses import fmt, markdown_table, run_header, write_results  # noqa: E402

from sparsepose_method.cameras import PosedViews  # noqa: E402
from sparsepose_method.data.scene_readers import read_posed_views  # noqa: E402
from sparsepose_method.eval.pose_metrics import focal_error, pose_metrics  # noqa: E402
from sparsepose_method.eval.splits import SCENE_FOLDERS, llff_train_views, standard_split  # noqa: E402

COLUMNS = ["scene", "case", "cap", "keypoints_per_photo", "registered", "rra@5", "rta@5", "focal_error", "reliable",
           "pose_seconds", "features_seconds", "sfm_seconds", "reliability_seconds", "time_vs_first_cap"]


def resampled(gt: PosedViews, size, folder: Path) -> PosedViews:
    """``gt``'s photos resampled to ``size`` (width, height) as PNG, with their intrinsics scaled."""
    from PIL import Image

    from sparsepose_method.frontend.images import scale_intrinsics

    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for p in gt.image_paths:
        with Image.open(p) as img:
            img.convert("RGB").resize(tuple(size), Image.BICUBIC).save(folder / (Path(p).stem + ".png"))
        paths.append(folder / (Path(p).stem + ".png"))
    sizes = np.tile(np.asarray(size, dtype=np.int64), (len(gt), 1))
    return PosedViews(gt.names, paths, scale_intrinsics(gt.intrinsics, np.asarray(gt.image_sizes), sizes),
                      gt.cam_to_world, sizes, gt.source_format)


def cases(data: Path, scene: str, tmp: Path):
    """``(case name, views)``: the standard 3 views, the same at 706 x 529, 6 LLFF training views."""
    gt = standard_split(scene, data)
    yield "3 views 504 px", gt
    yield "3 views 706 px", resampled(gt, (706, 529), tmp / f"{scene}_706")
    views = read_posed_views(data / SCENE_FOLDERS[scene])
    yield "6 views 504 px", views.subset(llff_train_views(len(views), 6))


def run(views: PosedViews, cap: int):
    from sparsepose_method.frontend.api import FrontendSettings, estimate_prior
    from sparsepose_method.frontend.dense import DenseSettings

    messages = []
    settings = FrontendSettings(backend="classical", max_features=cap, dense=DenseSettings(max_side=48, num_depths=8),
                                allow_partial=True)
    prior = estimate_prior(views.image_paths, settings, progress=messages.append)
    keypoints = next((m.split("SIFT ", 1)[1].split(" keypoints")[0] for m in messages if " keypoints; matching" in m), "")
    order = [[Path(p).name for p in views.image_paths].index(name) for name in prior.names]
    registered = np.zeros(len(views), dtype=bool)
    registered[order] = True
    est = np.tile(np.eye(4), (len(views), 1, 1))
    est[order] = prior.cam_to_world
    metrics = pose_metrics(est, views.cam_to_world, registered)
    sizes = np.asarray(views.image_sizes)[order]  # the prior's intrinsics are for the photos as given
    err = focal_error(prior.intrinsics, views.intrinsics[order], sizes, sizes)
    return {"keypoints_per_photo": keypoints, "registered": f"{int(registered.sum())}/{len(views)}",
            "rra@5": metrics["rra@5"], "rta@5": metrics["rta@5"], "focal_error": float(np.median(err)),
            "reliable": prior.quality.get("reliable"), "pose_seconds": prior.seconds.get("poses"),
            "features_seconds": prior.seconds.get("features"), "sfm_seconds": prior.seconds.get("sfm"),
            "reliability_seconds": prior.seconds.get("reliability")}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    parser.add_argument("--scenes", nargs="+", default=["fern", "horns"])
    parser.add_argument("--caps", nargs="+", type=int, default=[8192, 2000])
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "frontend_feature_cap")
    args = parser.parse_args()
    load_start = os.getloadavg()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for scene in args.scenes:
            for case, views in cases(args.data, scene, Path(tmp)):
                first = None
                for cap in args.caps:
                    t0 = time.perf_counter()
                    row = {"scene": scene, "case": case, "cap": cap, **run(views, cap)}
                    first = first or row["pose_seconds"]
                    row["time_vs_first_cap"] = row["pose_seconds"] / first if first else None
                    rows.append(row)
                    print(f"{scene} {case} cap {cap}: " + ", ".join(f"{k}={fmt(row[k])}" for k in COLUMNS[3:])
                          + f" ({time.perf_counter() - t0:.0f} s)", flush=True)
    header = run_header(load_start)
    table = markdown_table(rows, COLUMNS, {"rra@5", "rta@5"}, text=("scene", "case", "registered", "keypoints_per_photo"))
    write_results(args.out, "Pose time and accuracy against the SIFT keypoint cap", header, rows, COLUMNS, table)
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
