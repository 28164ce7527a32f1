"""Front-end time and accuracy against the number of views and against the photos' size.

    python benchmarks/frontend_scaling.py [--data ../shared/data] [--views 3 6 12 24] [--sides 504 1008 2016 4032]
                                          [--part views|sizes|all] [--repeats 3]

Views: 3, 6, 12, 24 training views of ``horns_llff`` (62 views; LLFF split, every 8th image held out,
training views spread evenly over the rest), our classical backend end to end beside plain pycolmap
(SIFT extraction, exhaustive matching, incremental mapping, all defaults). Sizes: horns' standard 3
views resampled (bicubic, JPEG quality 95, EXIF dropped so the focal is self-calibrated) to long sides
504, 1008, 2016, 4032, the same two methods; poses are compared with those of the 1008 run.
Mappers: the sparse-view builder and pycolmap's incremental mapper on the same keypoints and matches
of 3, 6, 12 horns views and of fern's and dtu_scan24's standard 3 views (what
``SfmSettings.mapper_min_views`` was chosen from; ``--part mappers`` runs this part alone).

Writes ``benchmarks/results/frontend_scaling.csv``, ``.md`` and ``.png`` (command, CPU, date, load).
Times are wall seconds on this machine; compare them with the pycolmap row of the same run.
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import os
import shlex
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from frontend_poses import cpu_model, dense_seconds, fmt, markdown_table, run_pycolmap_defaults  # noqa: E402

from sparsepose_method.cameras import PosedViews  # noqa: E402
from sparsepose_method.data.scene_readers import read_posed_views  # noqa: E402
from sparsepose_method.eval.pose_metrics import focal_error, pose_metrics  # noqa: E402
from sparsepose_method.eval.splits import llff_train_views  # noqa: E402

COLUMNS = ["part", "views", "image_side", "method", "registered", "rra@5", "rta@5", "ate_percent", "focal_error",
           "reliable", "pose_seconds", "seconds_per_view", "time_vs_pycolmap", "features_seconds", "sfm_seconds",
           "reliability_seconds", "dense_seconds", "rotation_vs_1008_deg", "pose_seconds_range", "reasons"]


def horns_views(data: Path, count: int) -> PosedViews:
    views = read_posed_views(data / "horns_llff")
    return views.subset(llff_train_views(len(views), count))


def resampled(gt: PosedViews, side: int, folder: Path) -> PosedViews:
    """``gt``'s photos resampled to ``side`` (longer side), as JPEG without EXIF, with scaled intrinsics."""
    from PIL import Image

    from sparsepose_method.frontend.images import scale_intrinsics

    folder.mkdir(parents=True, exist_ok=True)
    paths, sizes = [], []
    for src in gt.image_paths:
        with Image.open(src) as img:
            img = img.convert("RGB")
            w, h = img.size
            new = (int(round(w * side / max(w, h))), int(round(h * side / max(w, h))))
            out = folder / (Path(src).stem + ".jpg")
            img.resize(new, Image.BICUBIC).save(out, quality=95)
        paths.append(out)
        sizes.append(new)
    sizes = np.array(sizes)
    return PosedViews([p.name for p in paths], paths, scale_intrinsics(gt.intrinsics, gt.image_sizes, sizes),
                      gt.cam_to_world, sizes, "resampled")


def run_ours(gt: PosedViews, exif_focal: str):
    from sparsepose_method.frontend.api import estimate_prior
    from sparsepose_method.frontend.settings import FrontendSettings

    settings = FrontendSettings(backend="classical", allow_partial=True, exif_focal=exif_focal)
    prior = estimate_prior(gt.image_paths, settings, progress=None)
    names = [Path(p).name for p in gt.image_paths]
    est = np.tile(np.eye(4), (len(gt), 1, 1))
    reg = np.zeros(len(gt), dtype=bool)
    rows = []
    for j, name in enumerate(prior.names):
        i = names.index(name)
        est[i], reg[i] = prior.cam_to_world[j], True
        rows.append(i)
    focal = focal_error(prior.intrinsics, gt.intrinsics[rows], prior.image_sizes(), gt.image_sizes[rows])
    return est, reg, prior, float(np.median(focal))


def row_for(part, gt, method, est, reg, seconds, focal=None, prior=None, baseline=None, reference=None):
    m = pose_metrics(est, gt.cam_to_world, reg)
    row = {c: None for c in COLUMNS}
    row.update({
        "part": part, "views": len(gt), "image_side": int(gt.image_sizes.max()), "method": method,
        "registered": f"{int(reg.sum())}/{len(reg)}", "rra@5": m["rra@5"], "rta@5": m["rta@5"],
        "ate_percent": m["ate_percent"], "focal_error": focal, "pose_seconds": seconds.get("poses"),
        "seconds_per_view": seconds.get("poses") / len(gt) if seconds.get("poses") else None,
    })
    if baseline:
        row["time_vs_pycolmap"] = row["pose_seconds"] / baseline
    if prior is not None:
        row.update({"features_seconds": seconds.get("features"), "sfm_seconds": seconds.get("sfm"),
                    "reliability_seconds": seconds.get("reliability"), "dense_seconds": dense_seconds(seconds),
                    "reliable": prior.quality.get("reliable"), "reasons": "; ".join(prior.quality.get("reasons", []))})
    if reference is not None and reg.all():
        from sparsepose_method.frontend.reliability import relative_rotation_change_deg

        rot = lambda c2w: [np.linalg.inv(m)[:3, :3] for m in c2w]  # noqa: E731
        row["rotation_vs_1008_deg"] = float(relative_rotation_change_deg(rot(est), rot(reference)).max())
    return row


def compare_mappers(data: Path, counts) -> list:
    """The sparse-view builder and pycolmap's incremental mapper on the same keypoints and matches of
    ``count`` horns views (EXIF ignored: both self-calibrate), for choosing between them."""
    from sparsepose_method.frontend.classical import features_and_matches
    from sparsepose_method.frontend.colmap_model import map_incremental
    from sparsepose_method.frontend.images import load_rgb
    from sparsepose_method.frontend.settings import FrontendSettings
    from sparsepose_method.frontend.sfm import reconstruct_sparse

    from sparsepose_method.eval.splits import standard_split

    rows = []
    settings = FrontendSettings()
    cases = [(f"horns, {count} views", horns_views(data, count)) for count in counts]
    cases += [(f"{scene}, standard 3 views", standard_split(scene, data)) for scene in ("fern", "dtu_scan24")]
    for label, gt in cases:
        count = len(gt)
        features, matches = features_and_matches([load_rgb(p) for p in gt.image_paths], settings, {}, None)
        for name, run in (("builder (numpy LM, 5 focal starts)", lambda: reconstruct_sparse(features, matches, gt.image_sizes, settings.sfm)),
                          ("pycolmap incremental mapper", lambda: map_incremental(features, matches, gt.image_sizes))):
            t0 = time.perf_counter()
            model = run()
            seconds = time.perf_counter() - t0
            m = pose_metrics(model.cam_to_world, gt.cam_to_world, model.registered)
            focal = float(model.intrinsics[model.registered][0, 0, 0] / gt.intrinsics[0, 0, 0] - 1) if model.registered.any() else None
            rows.append({"views": label, "mapper": name, "registered": f"{model.num_registered}/{count}", "rra@5": m["rra@5"],
                         "rta@5": m["rta@5"], "ate_percent": m["ate_percent"], "focal_error": focal, "sfm_seconds": seconds})
            print("  " + ", ".join(f"{k}={fmt(v)}" for k, v in rows[-1].items()), flush=True)
    return rows


def plot(rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, part, key, label in ((axes[0], "views", "views", "number of views (horns, 504x378)"),
                                 (axes[1], "sizes", "image_side", "longer image side (px; horns' 3 standard views)")):
        for method, style in (("ours_classical", "o-"), ("pycolmap_defaults", "s--")):
            sel = [r for r in rows if r["part"] == part and r["method"] == method and r["pose_seconds"] is not None]
            if not sel:
                continue
            ax.plot([r[key] for r in sel], [r["pose_seconds"] for r in sel], style, label=method)
            for r in sel:
                ax.annotate(f"{r['registered']}, RRA@5 {fmt(r['rra@5'], True)}", (r[key], r["pose_seconds"]), fontsize=7,
                            textcoords="offset points", xytext=(3, 4))
        ax.set_xlabel(label)
        ax.set_ylabel("pose seconds (load + features + matching + SfM + verdict)")
        if part == "sizes":
            ax.set_xscale("log", base=2)
        ax.grid(alpha=0.3)
        ax.legend()
    axes[0].set_title("time against the number of views")
    axes[1].set_title("time against the photo size")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    parser.add_argument("--views", nargs="+", type=int, default=[3, 6, 12, 24])
    parser.add_argument("--sides", nargs="+", type=int, default=[504, 1008, 2016, 4032])
    parser.add_argument("--part", choices=["views", "sizes", "mappers", "all"], default="all")
    parser.add_argument("--repeats", type=int, default=3,
                        help="sizes part: runs of ours per size; the row is the median run by pose time")
    parser.add_argument("--mapper-views", nargs="+", type=int, default=[3, 6, 12])
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "frontend_scaling")
    args = parser.parse_args()
    load_start = os.getloadavg()
    rows = []
    if args.part in ("views", "all"):
        for count in args.views:
            gt = horns_views(args.data, count)
            est, reg, secs = run_pycolmap_defaults(gt)
            rows.append(row_for("views", gt, "pycolmap_defaults", est, reg, {"poses": secs}, baseline=secs))
            print("  " + ", ".join(f"{k}={fmt(v)}" for k, v in rows[-1].items()), flush=True)
            est, reg, prior, focal = run_ours(gt, "fix")
            rows.append(row_for("views", gt, "ours_classical", est, reg, prior.seconds, focal, prior, baseline=secs))
            print("  " + ", ".join(f"{k}={fmt(v)}" for k, v in rows[-1].items()), flush=True)
    if args.part in ("sizes", "all"):
        base = horns_views(args.data, 3)
        spread = {}
        with tempfile.TemporaryDirectory() as tmp:
            sets = {side: resampled(base, side, Path(tmp) / str(side)) for side in args.sides}
            results = {}
            for side in args.sides:
                # Median run by pose time (a shared VM's timings vary by ~30% between runs); the spread is reported.
                repeats = sorted((run_ours(sets[side], "ignore") for _ in range(args.repeats)),
                                 key=lambda r: r[2].seconds["poses"])
                results[side] = repeats[len(repeats) // 2]
                spread[side] = f"{repeats[0][2].seconds['poses']:.2f}-{repeats[-1][2].seconds['poses']:.2f}"
            reference = results.get(1008, results[args.sides[0]])[0]
            for side in args.sides:
                gt = sets[side]
                est, reg, secs = run_pycolmap_defaults(gt)
                rows.append(row_for("sizes", gt, "pycolmap_defaults", est, reg, {"poses": secs}, baseline=secs))
                print("  " + ", ".join(f"{k}={fmt(v)}" for k, v in rows[-1].items()), flush=True)
                est, reg, prior, focal = results[side]
                rows.append(row_for("sizes", gt, "ours_classical", est, reg, prior.seconds, focal, prior, baseline=secs,
                                    reference=reference))
                rows[-1]["pose_seconds_range"] = spread[side]
                print("  " + ", ".join(f"{k}={fmt(v)}" for k, v in rows[-1].items()), flush=True)
    mapper_rows = compare_mappers(args.data, args.mapper_views) if args.part in ("mappers", "all") else []
    command = "python " + " ".join(shlex.quote(a) for a in sys.argv)
    load_end = os.getloadavg()
    header = (f"command: {command}\nmachine: {cpu_model()}\ndate: {dt.datetime.now().astimezone().isoformat(timespec='seconds')}\n"
              f"load average (1 min) at start/end: {load_start[0]:.1f} / {load_end[0]:.1f} (other processes share the cores)\n")
    out = args.out
    if args.part != "all":
        out = out.with_name(f"{out.name}_{args.part}")
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out.with_suffix(".csv"), "w", newline="") as handle:
        for line in header.splitlines():
            handle.write(f"# {line}\n")
        writer = csv.DictWriter(handle, fieldnames=COLUMNS + ["mapper"], extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
        writer.writerows({**r, "part": "mappers", "method": r["mapper"]} for r in mapper_rows)
    table = markdown_table(rows, COLUMNS, {"rra@5", "rta@5"}, text=("reasons", "registered", "part", "method", "pose_seconds_range")) if rows else ""
    if mapper_rows:
        table += ("\n\n## Mappers on the same keypoints and matches (EXIF ignored: both self-calibrate)\n\n"
                  + markdown_table(mapper_rows, list(mapper_rows[0]), {"rra@5", "rta@5"}, text=("views", "mapper", "registered")))
    print(table)
    if rows:
        plot(rows, out.with_suffix(".png"))
    out.with_suffix(".md").write_text(
        "# Front end: time and accuracy against the number of views and the photo size\n\n```\n" + header + "```\n\n"
        + table + "\n\n" + NOTES + "\n")
    return 0


NOTES = """pose_seconds = image loading and checks + features + pair choice and matching + SfM + the reliability
verdict (ours; JPEG photos larger than the pose working size are decoded at a reduced size there),
extraction + exhaustive matching + incremental mapping (pycolmap); dense_seconds is the full-size decode
of those photos and the plane sweep, reported separately. The focal starts of the sparse-view builder
run in one forked process per CPU (2 here). focal_error = estimated / true focal - 1 (median over views).
rotation_vs_1008_deg: largest difference of a relative rotation from the 1008-px run of the same views.
Sizes part: ours ran --repeats times per size; its row is the median run by pose time and
pose_seconds_range the fastest-slowest of those runs (timings on this shared VM vary by up to ~30%).
The views part uses the photos as stored (horns' PNGs carry an EXIF focal, which ours uses and holds);
the sizes part drops EXIF, so ours self-calibrates there. ![plot](frontend_scaling.png)"""


if __name__ == "__main__":
    sys.exit(main())
