"""Front-end benchmark: our classical backend vs plain pycolmap defaults on the 3-view standard splits.

    python benchmarks/frontend_poses.py [--data ../shared/data] [--scenes fern lego dtu_scan24 temple]

Prints a table and writes ``benchmarks/results/frontend_poses.csv`` and ``.md`` (command, CPU model,
date). Times are wall seconds on this machine; the baseline runs in the same command, so compare the
ratios. Depth accuracy: our depth maps (scaled by the Sim(3) scale prior -> GT) against SIFT matches
triangulated with the ground-truth cameras (epipolar error <= 2 px, reprojection <= 2 px).
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import os
import platform
import shlex
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sparsepose_method.eval.alignment import DegenerateAlignmentError, umeyama_sim3  # noqa: E402
from sparsepose_method.eval.depth_metrics import depth_accuracy  # noqa: E402
from sparsepose_method.eval.pose_metrics import pose_metrics  # noqa: E402
from sparsepose_method.eval.splits import standard_split  # noqa: E402


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip() + f" ({os.cpu_count()} cores)"
    except OSError:
        pass
    return platform.processor() or "unknown"


def run_pycolmap_defaults(gt):
    """Plain pycolmap: SIFT extraction, exhaustive matching, incremental mapping, all defaults."""
    import pycolmap

    pycolmap.logging.minloglevel = 2
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        images = tmp / "images"
        images.mkdir()
        for p in gt.image_paths:
            os.symlink(p, images / Path(p).name)
        db = tmp / "database.db"
        t0 = time.perf_counter()
        pycolmap.extract_features(db, images, device=pycolmap.Device.cpu)
        pycolmap.match_exhaustive(db, device=pycolmap.Device.cpu)
        try:
            maps = pycolmap.incremental_mapping(db, images, tmp / "sparse")
        except Exception:  # noqa: BLE001 - a failed reconstruction is a result here
            maps = {}
        seconds = time.perf_counter() - t0
        est = np.tile(np.eye(4), (len(gt), 1, 1))
        registered = np.zeros(len(gt), dtype=bool)
        if maps:
            recon = max(maps.values(), key=lambda r: r.num_reg_images())
            names = [Path(p).name for p in gt.image_paths]
            for image in recon.images.values():
                if not image.has_pose if hasattr(image, "has_pose") and not callable(image.has_pose) else False:
                    continue
                i = names.index(image.name)
                cfw = image.cam_from_world() if callable(image.cam_from_world) else image.cam_from_world
                w2c = np.eye(4)
                w2c[:3] = np.asarray(cfw.matrix())
                est[i] = np.linalg.inv(w2c)
                registered[i] = True
    return est, registered, seconds


def run_ours(gt):
    from sparsepose_method.frontend.api import FrontendSettings, estimate_prior

    settings = FrontendSettings(backend="classical", allow_partial=True)
    t0 = time.perf_counter()
    try:
        prior = estimate_prior(gt.image_paths, settings, progress=None)
    except Exception as exc:  # noqa: BLE001 - fewer than 2 registered views: report as a failure
        print(f"  ours failed: {exc}")
        return np.tile(np.eye(4), (len(gt), 1, 1)), np.zeros(len(gt), dtype=bool), {"poses": time.perf_counter() - t0}, None
    names = [Path(p).name for p in gt.image_paths]
    est = np.tile(np.eye(4), (len(gt), 1, 1))
    registered = np.zeros(len(gt), dtype=bool)
    for j, name in enumerate(prior.names):
        est[names.index(name)] = prior.cam_to_world[j]
        registered[names.index(name)] = True
    return est, registered, prior.seconds, prior


def depth_scores(gt, prior, est, registered):
    """Fraction of GT-triangulated points within 5% (all pixels, and confident ones), or None."""
    from sparsepose_method.frontend.api import triangulate_with_poses
    from sparsepose_method.frontend.features import extract_sift, match_all_pairs
    from sparsepose_method.frontend.images import load_rgb, to_gray

    if prior is None or registered.sum() < 3:
        return None
    try:
        sim = umeyama_sim3(est[registered, :3, 3], gt.cam_to_world[registered, :3, 3])
    except DegenerateAlignmentError:
        return None
    feats = extract_sift([to_gray(load_rgb(p)) for p in gt.image_paths])
    _, obs = triangulate_with_poses(feats, match_all_pairs(feats), gt.intrinsics, gt.cam_to_world)
    names = [Path(p).name for p in gt.image_paths]
    within, within_conf, count = [], [], 0
    for j, name in enumerate(prior.names):
        uv, z = obs[names.index(name)]
        if len(z) == 0:
            continue
        a = depth_accuracy(prior.depths[j], uv, z, scale=sim.scale)
        b = depth_accuracy(prior.depths[j], uv, z, scale=sim.scale, confidence=prior.confidences[j], min_confidence=0.3)
        within.append(a["within"] * a["num_points"])
        if b["num_points"]:
            within_conf.append((b["within"] * b["num_points"], b["num_points"]))
        count += a["num_points"]
    if count == 0:
        return None
    conf_frac = sum(w for w, _ in within_conf) / max(sum(n for _, n in within_conf), 1)
    return {"depth_within5": sum(within) / count, "depth_within5_conf": conf_frac, "depth_points": count}


def fmt(x, pct=False):
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "-"
    return f"{100 * x:.0f}%" if pct else (f"{x:.3g}" if isinstance(x, float) else str(x))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    parser.add_argument("--scenes", nargs="+", default=["fern", "lego", "dtu_scan24", "temple"])
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "frontend_poses")
    args = parser.parse_args()
    rows = []
    for scene in args.scenes:
        gt = standard_split(scene, args.data)
        print(f"{scene}: {', '.join(gt.names)} ({gt.image_sizes[0][0]}x{gt.image_sizes[0][1]})", flush=True)
        for method in ("pycolmap_defaults", "ours_classical"):
            if method == "pycolmap_defaults":
                est, reg, secs = run_pycolmap_defaults(gt)
                seconds, prior = {"poses": secs}, None
            else:
                est, reg, seconds, prior = run_ours(gt)
            m = pose_metrics(est, gt.cam_to_world, reg)
            row = {
                "scene": scene, "method": method, "registered": f"{int(reg.sum())}/{len(reg)}",
                "ate": m["ate"], "ate_percent": m["ate_percent"], "rra@5": m["rra@5"], "rta@5": m["rta@5"],
                "rra@15": m["rra@15"], "rta@15": m["rta@15"], "maa@30": m["maa@30"],
                "pose_seconds": seconds.get("poses"), "dense_seconds": seconds.get("dense"),
                "depth_within5": None, "depth_within5_conf": None, "depth_points": None,
            }
            if prior is not None:
                row.update(depth_scores(gt, prior, est, reg) or {})
            rows.append(row)
            print("  " + ", ".join(f"{k}={fmt(v)}" for k, v in row.items() if k not in ("scene",)), flush=True)
    command = "python " + " ".join(shlex.quote(a) for a in sys.argv)
    stamp = dt.datetime.now().astimezone().isoformat(timespec="seconds")
    header = f"command: {command}\nmachine: {cpu_model()}\ndate: {stamp}\n"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with open(args.out.with_suffix(".csv"), "w", newline="") as handle:
        for line in header.splitlines():
            handle.write(f"# {line}\n")
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    cols = ["scene", "method", "registered", "ate_percent", "rra@5", "rta@5", "rra@15", "rta@15", "maa@30",
            "pose_seconds", "dense_seconds", "depth_within5", "depth_within5_conf"]
    pct = {"rra@5", "rta@5", "rra@15", "rta@15", "maa@30", "depth_within5", "depth_within5_conf"}
    lines = ["| " + " | ".join(c.replace("ate_percent", "ATE % rig") for c in cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        vals = []
        for c in cols:
            v = r[c]
            vals.append(fmt(v, c in pct) if c not in ("scene", "method", "registered") else str(v))
        lines.append("| " + " | ".join(vals) + " |")
    table = "\n".join(lines)
    md = f"# Front end: classical vs pycolmap defaults, 3-view standard splits\n\n```\n{header}```\n\n{table}\n\n" \
         "ATE after Sim(3) alignment as % of the GT rig extent (largest GT camera-centre distance); '-' = fewer " \
         "than 3 registered views. RRA/RTA/mAA over all 3 pairs, a pair with an unregistered view counts as a miss. " \
         "depth_within5: fraction of GT-pose-triangulated points whose depth is within 5% (all pixels); _conf: " \
         "pixels with confidence >= 0.3 only.\n"
    args.out.with_suffix(".md").write_text(md)
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
