"""Pose time of the classical front end against the number of views, forward-facing and around an object.

    python benchmarks/frontend_timing.py [--data ../shared/data] [--views 3 12 24] [--scenes horns fox wooden_bird]
        [--silhouette-scenes lego temple] [--repeats 3]

For each scene and view count, that many views spread evenly over the scene's frames (horns: its
LLFF training views, every 8th held out; the captures: their frames in order over the first half of
the walk, so neighbours overlap), poses only (:func:`~sparsepose_method.frontend.api.estimate_poses`:
loading, SIFT, matching, SfM, verdict, lens term; no dense stage), one thread, with the
registration, RRA/RTA@5 and focal error against the reference. Also horns' standard 3 views resampled
to 706 px on the longer side (more texture per photo: 4,300+ SIFT features uncapped) to check that time
does not follow the texture, and to 800 px, the largest size SIFT still upsamples (the costliest
working size: above it SIFT starts at the photo's own resolution, and photos above
``pose_image_side`` are shrunk to it); and fox's standard 3 views cropped to their centre square and
resampled to 800 x 800, the largest area SIFT doubles. And the standard 3 views of lego and the temple,
which no feature matches join (the temple's one verified pair places two of them): the object-centric
silhouette search places them (``silhouette_seconds``: that stage alone).

Each case runs ``--repeats`` times in this process; the table gives the median pose time and the
range, so one slow run on a shared machine does not decide a target.

Targets (issue 26): 3 views <= 4 s, 12 views <= 30 s, 24 views <= 90 s of poses on this CPU.
Writes ``benchmarks/results/frontend_timing.csv`` and ``.md``.
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import shlex
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from frontend_poses import cpu_model  # noqa: E402
from frontend_scaling import resampled  # noqa: E402
from sparsepose_method.eval.pose_metrics import pose_metrics  # noqa: E402
from sparsepose_method.eval.splits import all_views, llff_train_views, standard_split  # noqa: E402

TARGETS = {3: 4.0, 12: 30.0, 24: 90.0}


def spread_views(scene: str, data: Path, count: int):
    views = all_views(scene, data)
    if scene in ("fern", "horns"):
        return views.subset(llff_train_views(len(views), count))
    span = len(views) // 2 if scene in ("fox", "beer_can", "wooden_bird") else len(views)
    return views.subset(sorted({int(round(x)) for x in np.linspace(0, span - 1, count)}))


def square_resampled(gt, side: int, folder: Path):
    """The photos cropped to their centre square and resampled to ``side`` x ``side`` (the reference
    intrinsics moved and scaled with them): the working size SIFT spends most on, as a square photo
    of at most 800 px is doubled whole."""
    from PIL import Image

    paths, intrinsics = [], []
    for path, k in zip(gt.image_paths, gt.intrinsics):
        image = Image.open(path).convert("RGB")
        w, h = image.size
        s = min(w, h)
        left, top = (w - s) // 2, (h - s) // 2
        out = folder / (Path(path).stem + ".jpg")
        image.crop((left, top, left + s, top + s)).resize((side, side), Image.BICUBIC).save(out, quality=95)
        paths.append(out)
        k = k.copy()
        k[0, 2] -= left
        k[1, 2] -= top
        k[:2] *= side / s
        intrinsics.append(k)
    return paths, np.array(intrinsics)


def run_repeated(label: str, scene: str, gt, paths, ref_k, repeats: int) -> dict:
    """:func:`run` ``repeats`` times: the median run's row, with the fastest and slowest pose time."""
    rows = [run(label, scene, gt, paths, ref_k) for _ in range(max(1, repeats))]
    rows.sort(key=lambda r: r["pose_seconds"])
    row = dict(rows[len(rows) // 2])
    row["runs"] = len(rows)
    row["pose_seconds_range"] = f"{rows[0]['pose_seconds']}-{rows[-1]['pose_seconds']}"
    return row


def run(label: str, scene: str, gt, paths, ref_k) -> dict:
    from sparsepose_method.frontend.api import FrontendSettings, estimate_poses

    t0 = time.perf_counter()
    try:
        poses = estimate_poses(paths, FrontendSettings(backend="classical", allow_partial=True), progress=None)
    except Exception as exc:  # noqa: BLE001 - a refusal is a result here
        return {"case": label, "scene": scene, "views": len(paths), "registered": f"0/{len(paths)}",
                "pose_seconds": round(time.perf_counter() - t0, 2), "note": str(exc).splitlines()[0][:120]}
    n = len(paths)
    est, reg = np.tile(np.eye(4), (n, 1, 1)), np.zeros(n, dtype=bool)
    est[poses.placed], reg[poses.placed] = poses.cam_to_world, True
    m = pose_metrics(est, gt.cam_to_world, reg)
    focal = np.median(poses.intrinsics[:, 0, 0] / ref_k[poses.placed, 0, 0] - 1)
    s = poses.seconds
    return {"case": label, "scene": scene, "views": n, "registered": f"{int(reg.sum())}/{n}", "rra5": round(m["rra@5"], 3),
            "rta5": round(m["rta@5"], 3), "focal_error": round(float(focal), 4), "reliable": poses.quality.get("reliable"),
            "pose_seconds": round(s["poses"], 2), "features_seconds": round(s.get("features", 0), 2),
            "sfm_seconds": round(s.get("sfm", 0), 2), "reliability_seconds": round(s.get("reliability", 0), 2),
            "radial_seconds": round(s.get("radial", 0), 2), "silhouette_seconds": round(s.get("object_centric", 0), 2),
            "target_seconds": TARGETS.get(n), "met": None if n not in TARGETS else bool(s["poses"] <= TARGETS[n]), "note": ""}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    parser.add_argument("--views", type=int, nargs="+", default=[3, 12, 24])
    parser.add_argument("--scenes", nargs="*", default=["horns", "fox", "wooden_bird"])
    parser.add_argument("--silhouette-scenes", nargs="*", default=["lego", "temple"],
                        help="scenes whose standard 3 views the silhouette search places (no feature matches join them)")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "frontend_timing")
    parser.add_argument("--repeats", type=int, default=3, help="runs per case (the median is reported)")
    args = parser.parse_args()
    started = dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")
    rows = []
    for scene in args.scenes:
        for count in args.views:
            gt = spread_views(scene, args.data, count)
            rows.append(run_repeated(f"{scene}/{count}", scene, gt, list(gt.image_paths), gt.intrinsics, args.repeats))
            print(rows[-1], flush=True)
    if "horns" in args.scenes:
        gt = standard_split("horns", args.data)
        for side, what in ((706, "dense texture"), (800, "largest upsampled size")):
            with tempfile.TemporaryDirectory() as tmp:
                photos = resampled(gt, side, Path(tmp))
                rows.append(run_repeated(f"horns/3 at {side} px ({what})", "horns", gt, list(photos.image_paths),
                                         photos.intrinsics, args.repeats))
            print(rows[-1], flush=True)
    if "fox" in args.scenes:
        gt = standard_split("fox", args.data)
        with tempfile.TemporaryDirectory() as tmp:
            paths, k = square_resampled(gt, 800, Path(tmp))
            rows.append(run_repeated("fox/3 cropped square at 800 px (largest upsampled area)", "fox", gt, paths, k, args.repeats))
        print(rows[-1], flush=True)
    for scene in args.silhouette_scenes:
        gt = standard_split(scene, args.data)
        rows.append(run_repeated(f"{scene}/3 standard (placed from silhouettes)", scene, gt, list(gt.image_paths), gt.intrinsics, args.repeats))
        print(rows[-1], flush=True)
    cols = ["case", "views", "registered", "rra5", "rta5", "focal_error", "reliable", "pose_seconds", "pose_seconds_range", "runs",
            "target_seconds", "met",
            "features_seconds", "sfm_seconds", "reliability_seconds", "radial_seconds", "silhouette_seconds", "note"]
    with open(args.out.with_suffix(".csv"), "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=cols, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    command = "python benchmarks/frontend_timing.py" + "".join(f" {shlex.quote(a)}" for a in sys.argv[1:])
    lines = ["# Front-end pose time against the number of views (issue 26)", "", "```", f"command: {command}",
             f"machine: {cpu_model()}", f"date: {started}", "```", "",
             "Poses only (no dense stage), one thread; targets 3 views <= 4 s, 12 <= 30 s, 24 <= 90 s. "
             "`pose_seconds` is the median of `runs` runs (the other stages' seconds are that run's), "
             "`pose_seconds_range` the fastest and slowest; `met` reads the median.", "",
             "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join("" if r.get(c) is None else str(r.get(c)) for c in cols) + " |" for r in rows]
    text = "\n".join(lines) + "\n"
    args.out.with_suffix(".md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
