"""Front-end benchmark: our classical backend vs plain pycolmap defaults on the 3-view standard splits.

    python benchmarks/frontend_poses.py [--data ../shared/data] [--scenes fern horns ... wooden_bird]

Default: all eight shared scenes (the paper's five, then the phone captures fox, beer_can, wooden_bird
on their README's 3-view splits; their references are COLMAP on all frames, with a lens, so a pinhole
focal a few percent off theirs can be right).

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

from sparsepose_method.eval.depth_metrics import depth_accuracy, sample_depth  # noqa: E402
from sparsepose_method.eval.pose_metrics import focal_error, pose_metrics  # noqa: E402
from sparsepose_method.eval.splits import SHARED_SCENES, scene_folder, standard_split  # noqa: E402
from sparsepose_method.geometry import DegenerateAlignmentError, umeyama_sim3  # noqa: E402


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


def run_ours(gt, backend="classical", poses_folder=None):
    from sparsepose_method.frontend.api import FrontendSettings, estimate_prior

    settings = FrontendSettings(backend=backend, allow_partial=True, given_poses=str(poses_folder) if poses_folder else None)
    t0 = time.perf_counter()
    try:
        prior = estimate_prior(gt.image_paths, settings, progress=None)
    except Exception as exc:  # noqa: BLE001 - fewer than 2 registered views: report as a failure
        print(f"  ours failed: {exc}")
        return (*placed_cameras(None, gt.image_paths), {"poses": time.perf_counter() - t0}, None)
    est, registered = placed_cameras(prior, gt.image_paths)
    return est, registered, prior.seconds, prior


def placed_cameras(prior, image_paths):
    """Where the prior put each of ``image_paths``: ``(N, 4, 4)`` camera-to-world and ``(N,)`` placed.

    Convention: a view the prior left out (or every view, when ``prior`` is None) keeps the identity
    and ``placed=False``; the pose metrics count it as unregistered.
    """
    names = [Path(p).name for p in image_paths]
    est = np.tile(np.eye(4), (len(names), 1, 1))
    placed = np.zeros(len(names), dtype=bool)
    for j, name in enumerate(prior.names if prior is not None else ()):
        est[names.index(name)], placed[names.index(name)] = prior.cam_to_world[j], True
    return est, placed


def focal_ratio_of(prior, gt):
    """Median over the prior's views of estimated / true focal (in units of the longer side), or None."""
    error = focal_error_of(prior, gt)
    return None if error is None else 1.0 + error


def focal_error_of(prior, gt):
    """Median over the prior's views of estimated / true focal - 1, or None without a prior."""
    if prior is None:
        return None
    names = [Path(p).name for p in gt.image_paths]
    rows = [names.index(n) for n in prior.names]
    errors = focal_error(prior.intrinsics, gt.intrinsics[rows], prior.image_sizes(), gt.image_sizes[rows])
    return float(np.median(errors))


def depth_scores(gt, prior, est, registered):
    """Fraction of GT-triangulated points within 5% (all pixels, and confident ones), or None."""
    from sparsepose_method.frontend.sfm import triangulate_with_poses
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
    within, within_conf, within_med, count = [], [], [], 0
    ratios = []
    for j, name in enumerate(prior.names):
        uv, z = obs[names.index(name)]
        if len(z):
            ratios.append(z / (sim.scale * sample_depth(prior.depths[j], uv)))
    ratios = np.concatenate(ratios) if ratios else np.zeros(0)
    median_scale = float(np.nanmedian(ratios)) if np.isfinite(ratios).any() else 1.0
    for j, name in enumerate(prior.names):
        uv, z = obs[names.index(name)]
        if len(z) == 0:
            continue
        a = depth_accuracy(prior.depths[j], uv, z, scale=sim.scale)
        med = depth_accuracy(prior.depths[j], uv, z, scale=sim.scale * median_scale)
        within_med.append(med["within"] * med["num_points"])
        b = depth_accuracy(prior.depths[j], uv, z, scale=sim.scale, confidence=prior.confidences[j], min_confidence=0.3)
        within.append(a["within"] * a["num_points"])
        if b["num_points"]:
            within_conf.append((b["within"] * b["num_points"], b["num_points"]))
        count += a["num_points"]
    if count == 0:
        return None
    conf_frac = sum(w for w, _ in within_conf) / max(sum(n for _, n in within_conf), 1)
    return {
        "depth_within5": sum(within) / count,
        "depth_within5_conf": conf_frac,
        "depth_within5_medscale": sum(within_med) / count,
        "depth_scale_bias": median_scale,
        "depth_points": count,
    }


def target_report(rows) -> str:
    """The issue's acceptance targets against this run's ``ours_classical`` rows, with the gap when missed."""
    lines = ["## Targets (issue 15), ours_classical, computed from the table above", "",
             "A result marked unreliable meets a pose or focal target by saying so; a wrong result marked reliable "
             "never does.", ""]
    for r in (r for r in rows if r["method"] == "ours_classical"):
        done, total = (int(x) for x in r["registered"].split("/"))
        accurate = done == total and r["rra@5"] >= 0.95 and r["rta@5"] >= 0.90
        focal_ok = r.get("focal_error") is not None and abs(r["focal_error"]) <= 0.05
        flagged = r.get("reliable") is False
        focal_text = "-" if r.get("focal_error") is None else f"{100 * r['focal_error']:+.1f}%"
        checks = [
            ("registration 100% with RRA@5 >= 95% and RTA@5 >= 90%, or marked unreliable", accurate or flagged,
             f"{done}/{total}, RRA@5 {100 * r['rra@5']:.0f}%, RTA@5 {100 * r['rta@5']:.0f}%, reliable {r.get('reliable')}"),
            ("focal within 5%, or marked unreliable", focal_ok or flagged,
             f"focal {focal_text}, reliable {r.get('reliable')}"),
        ]
        depth = r.get("depth_within5")
        checks.append(("(issue 3) depth within 5% on >= 80%", depth is not None and depth >= 0.8,
                       "not measurable (< 3 registered views)" if depth is None else f"{100 * depth:.0f}%"))
        checks.append(("poses <= 4 s", r["pose_seconds"] <= 4.0, f"{r['pose_seconds']:.2f} s"))
        text = "; ".join(f"{name}: {'met' if ok else 'MISSED'} ({value})" for name, ok, value in checks)
        lines.append(f"- {r['scene']} ({r.get('image_size')}): {text}")
    return "\n".join(lines)


# Further 3-view subsets of the two object scenes (evenly spread indices, not tuned on): how often the
# object-centric fallback places all views correctly beyond the standard splits.
OBJECT_SPLITS = {
    "lego": [[f"train/r_{i}.png" for i in t] for t in ((26, 86, 2), (0, 33, 66), (10, 45, 80), (5, 50, 95))],
    "temple": [[f"templeSR{i:04d}.png" for i in t] for t in ((1, 5, 9), (2, 6, 10), (3, 8, 13), (4, 9, 14))],
}


def object_centric_splits(data: Path, out: Path) -> str:
    """Classical backend on :data:`OBJECT_SPLITS`; writes ``out`` .csv/.md and returns the table."""
    from sparsepose_method.data.scene_readers import read_posed_views
    from sparsepose_method.eval.splits import SCENE_FOLDERS as folders
    from sparsepose_method.frontend.api import FrontendSettings, estimate_prior
    from sparsepose_method.frontend.dense import DenseSettings

    rows = []
    for scene, triples in OBJECT_SPLITS.items():
        views = read_posed_views(data / folders[scene])
        for names in triples:
            gt = views.subset([views.index_of(n) for n in names])
            messages = []
            settings = FrontendSettings(backend="classical", allow_partial=True, dense=DenseSettings(max_side=64, num_depths=8))
            try:
                prior = estimate_prior(gt.image_paths, settings, progress=messages.append)
            except Exception as exc:  # noqa: BLE001 - a failure is a result here
                prior = None
                messages.append(str(exc))
            est, reg = placed_cameras(prior, gt.image_paths)
            seconds, focal_ratio = (prior.seconds if prior is not None else {}), focal_ratio_of(prior, gt)
            m = pose_metrics(est, gt.cam_to_world, reg)
            how = next((x.split("object-centric fallback", 1)[1].split("(")[0].strip(" :") for x in messages
                        if "object-centric fallback" in x), "did not run")
            rows.append({
                "scene": scene, "views": " ".join(Path(n).name for n in names), "registered": f"{int(reg.sum())}/{len(reg)}",
                "max_rot_err_deg": max((x for x in m["pair_rotation_deg"] if x is not None), default=None) if reg.all() else None,
                "max_trans_err_deg": max((x for x in m["pair_translation_deg"] if x is not None), default=None) if reg.all() else None,
                "rra@5": m["rra@5"], "rta@5": m["rta@5"], "rra@15": m["rra@15"], "focal_ratio": focal_ratio,
                "pose_seconds": seconds.get("poses"), "fallback_seconds": seconds.get("object_centric"), "fallback": how,
            })
            print("  " + ", ".join(f"{k}={fmt(v)}" for k, v in rows[-1].items()), flush=True)
    with open(out.with_suffix(".csv"), "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    cols = list(rows[0])
    pct = {"rra@5", "rta@5", "rra@15"}
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(fmt(r[c], c in pct) if c not in ("scene", "views", "registered", "fallback") else str(r[c]) for c in cols) + " |" for r in rows]
    return "\n".join(lines)


def depth_bias_diagnostics(data: Path, scenes) -> str:
    """Where the depth/baseline scale bias comes from: the classical SfM alone (no dense stage), its
    sparse points' depths against the same observations triangulated with the GT cameras, after the
    camera-centre Sim(3) of the main table; self-calibrated, with the GT focal fixed, and bundle
    adjustment of those observations started at the GT cameras (where the reprojection optimum of the
    data itself lies). Also the conditioning of that Sim(3): singular values of the centred GT camera
    centres."""
    import dataclasses

    from sparsepose_method.frontend.classical import features_and_matches
    from sparsepose_method.frontend.settings import FrontendSettings
    from sparsepose_method.frontend.images import check_input_images
    from sparsepose_method.frontend.sfm import bundle_adjust, project_batch, reconstruct_sparse, triangulate_batch

    lines = ["| scene | cameras | focal est/GT | pair rotation errors (deg) | sparse depth bias GT/ours | "
             "mean reprojection (px) | GT centre singular values |",
             "|---|---|---|---|---|---|---|"]
    for scene in scenes:
        gt = standard_split(scene, data)
        checked = check_input_images(gt.image_paths)
        settings = FrontendSettings(backend="classical")
        feats, matches = features_and_matches(checked["images"], settings, {}, None)
        sizes = np.array([(i.shape[1], i.shape[0]) for i in checked["images"]])
        longer = float(sizes.max())
        centres = gt.cam_to_world[:, :3, 3]
        sv = np.linalg.svd(centres - centres.mean(axis=0), compute_uv=False)
        w2c_gt = np.linalg.inv(gt.cam_to_world)
        gt_focal = float(gt.intrinsics[0, 0, 0])
        observations = None  # the self-calibrated model's, reused for the started-at-GT rows
        runs = [("SfM, self-calibrated", dataclasses.replace(settings.sfm, focal=None)),
                ("SfM, GT focal fixed", dataclasses.replace(settings.sfm, focal=gt_focal, fix_focal=True)),
                ("BA from GT cameras, GT focal fixed", False), ("BA from GT cameras, focal free", True)]
        for label, how in runs:
            if isinstance(how, bool):  # bundle adjustment of the SfM's observations, started at the truth
                uv, mask = observations
                w2c, f_rel = bundle_adjust(w2c_gt.copy(), gt_focal / longer, sizes, uv, mask, fixed_view=0,
                                           moving=np.ones(len(gt), dtype=bool), refine_focal=how, max_nfev=200)
                cam_to_world, focal = np.linalg.inv(w2c), f_rel * longer
            else:
                model = reconstruct_sparse(feats, matches, sizes, how)
                if model.num_registered < 3:
                    lines.append(f"| {scene} | {label} | - | fewer than 3 views registered | - | - | - |")
                    continue
                uv = np.zeros((len(model.points), len(gt), 2))
                mask = np.zeros((len(model.points), len(gt)), dtype=bool)
                uv[model.obs_point, model.obs_view] = model.obs_uv
                mask[model.obs_point, model.obs_view] = True
                observations = observations or (uv, mask)
                cam_to_world, focal = model.cam_to_world, float(model.intrinsics[0, 0, 0])
            k_est = np.stack([np.array([[focal, 0, w / 2.0], [0, focal, h / 2.0], [0, 0, 1]]) for w, h in sizes])
            w2c_est = np.linalg.inv(cam_to_world)
            points = triangulate_batch(w2c_est, k_est, uv, mask)
            proj, _ = project_batch(points, w2c_est, k_est)
            reproj = np.linalg.norm(proj - uv, axis=-1)[mask]
            sim = umeyama_sim3(cam_to_world[:, :3, 3], centres)
            _, z_ours = project_batch(sim.apply(points), w2c_gt, gt.intrinsics)
            _, z_gt = project_batch(triangulate_batch(w2c_gt, gt.intrinsics, uv, mask), w2c_gt, gt.intrinsics)
            ratio = (z_gt / z_ours)[mask]
            ratio = ratio[np.isfinite(ratio) & (ratio > 0)]
            rot = pose_metrics(cam_to_world, gt.cam_to_world)["pair_rotation_deg"]
            lines.append(f"| {scene} | {label} | {focal / gt_focal:.3f} | "
                         f"{', '.join(f'{r:.2f}' for r in rot)} | {np.median(ratio):.3f} ({len(ratio)} obs.) | "
                         f"{np.nanmean(reproj):.3f} | {', '.join(f'{x:.3g}' for x in sv[:2])} |")
        gt_proj, _ = project_batch(triangulate_batch(w2c_gt, gt.intrinsics, *observations), w2c_gt, gt.intrinsics)
        gt_reproj = np.linalg.norm(gt_proj - observations[0], axis=-1)[observations[1]]
        lines.append(f"| {scene} | GT cameras (no adjustment) | 1.000 | 0, 0, 0 | 1 | {np.nanmean(gt_reproj):.3f} | "
                     f"{', '.join(f'{x:.3g}' for x in sv[:2])} |")
    return "\n".join(lines)


def exif_focal_runs(data: Path, scenes) -> str:
    """The classical backend end to end on copies of the standard views that carry EXIF
    ``FocalLengthIn35mmFilm`` (written here from the calibrated focal, and from 1.05 x it, rounded to
    whole millimetres as cameras record it): what a camera's own focal buys, held fixed or refined."""
    from PIL import Image

    from sparsepose_method.cameras import PosedViews
    from sparsepose_method.frontend.api import FrontendSettings, estimate_prior
    from sparsepose_method.frontend.exif import FULL_FRAME_DIAGONAL_MM

    lines = ["| scene | EXIF 35 mm focal | focal use | focal est/GT | registered | rra@5 | rta@5 | depth_within5 | "
             "depth_scale_bias | pose_seconds |", "|---|---|---|---|---|---|---|---|---|---|"]
    for scene in scenes:
        gt = standard_split(scene, data)
        w, h = (int(x) for x in gt.image_sizes[0])
        f35_true = float(gt.intrinsics[0, 0, 0]) / np.hypot(w, h) * FULL_FRAME_DIAGONAL_MM
        with tempfile.TemporaryDirectory() as tmp:
            for kind, f35 in (("calibrated", round(f35_true)), ("long", round(1.05 * f35_true))):
                label = f"{f35 / f35_true:.3f} x calibrated"
                folder = Path(tmp) / kind
                folder.mkdir()
                paths = []
                for src in gt.image_paths:
                    with Image.open(src) as img:
                        exif = Image.Exif()
                        exif.get_ifd(0x8769)[0xA405] = int(f35)
                        img.save(folder / Path(src).name, exif=exif.tobytes())
                    paths.append(folder / Path(src).name)
                views = PosedViews(gt.names, paths, gt.intrinsics, gt.cam_to_world, gt.image_sizes, gt.source_format)
                for use in ("fix", "fix, no fit check", "refine", "ignore"):
                    if kind != "calibrated" and use == "ignore":
                        continue
                    check = {"exif_focal_min_fit": 0.0} if "no fit check" in use else {}
                    settings = FrontendSettings(backend="classical", exif_focal=use.split(",")[0], allow_partial=True, **check)
                    prior = estimate_prior(paths, settings, progress=None)
                    est, reg = placed_cameras(prior, paths)
                    m = pose_metrics(est, gt.cam_to_world, reg)
                    d = depth_scores(views, prior, est, reg) or {}
                    focal_ratio = focal_ratio_of(prior, gt)
                    lines.append(f"| {scene} | {f35} mm ({label}) | {use} | {focal_ratio:.3f} | {int(reg.sum())}/{len(reg)} | "
                                 f"{fmt(m['rra@5'], True)} | {fmt(m['rta@5'], True)} | {fmt(d.get('depth_within5'), True)} | "
                                 f"{fmt(d.get('depth_scale_bias'))} | {fmt(prior.seconds.get('poses'))} |")
                    print("  " + lines[-1], flush=True)
    return "\n".join(lines)


def markdown_table(rows, cols, pct=(), text=("scene", "method", "registered"), headers=None) -> str:
    """Rows as a markdown table: ``pct`` columns as percentages, ``focal_error`` signed, ``text`` columns
    and booleans as they are, numbers by :func:`fmt`."""
    def cell(c, v):
        if c == "focal_error" and v is not None:
            return f"{100 * v:+.1f}%"
        if c in text or isinstance(v, bool):
            return "-" if v in (None, "") else str(v)
        return fmt(v, c in pct)

    lines = ["| " + " | ".join((headers or {}).get(c, c) for c in cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(cell(c, r[c]) for c in cols) + " |" for r in rows]
    return "\n".join(lines)


def run_header(load_start) -> str:
    """The lines every results file starts with: command, machine, date, load average at start
    (``load_start``, from ``os.getloadavg()``) and now."""
    command = "python " + " ".join(shlex.quote(a) for a in sys.argv)
    stamp = dt.datetime.now().astimezone().isoformat(timespec="seconds")
    load_end = os.getloadavg()
    return (f"command: {command}\nmachine: {cpu_model()}\ndate: {stamp}\n"
            f"load average (1 min) at start/end: {load_start[0]:.1f} / {load_end[0]:.1f} (other processes share the cores)\n")


def write_results(out: Path, title: str, header: str, rows, fields, table: str) -> None:
    """``out``.csv (:func:`write_results_csv`) and ``out``.md: ``title``, the header as a list, ``table``."""
    write_results_csv(out.with_suffix(".csv"), header, rows, fields)
    out.with_suffix(".md").write_text(f"# {title}\n\n" + "\n".join(f"- {line}" for line in header.splitlines())
                                      + "\n\n" + table + "\n")


def write_results_csv(path: Path, header: str, rows, fields) -> None:
    """``rows`` (dicts) as CSV at ``path`` under ``header``'s lines as ``#`` comments (command, machine, date)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as handle:
        for line in header.splitlines():
            handle.write(f"# {line}\n")
        writer = csv.DictWriter(handle, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)


def fmt(x, pct=False):
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "-"
    return f"{100 * x:.0f}%" if pct else (f"{x:.3g}" if isinstance(x, float) else str(x))


def dense_seconds(seconds: dict):
    """A prior's dense-stage time: the full-size decode of photos read smaller for the poses + the sweep
    (None for a method without a dense stage)."""
    return seconds["dense"] + seconds.get("full_decode", 0.0) if "dense" in seconds else None


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    parser.add_argument("--scenes", nargs="+", default=list(SHARED_SCENES))
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "frontend_poses")
    parser.add_argument("--depth-bias", action="store_true",
                        help="also diagnose the depth scale bias on fern and dtu_scan24 -> frontend_depth_bias.md")
    parser.add_argument("--object-splits", action="store_true",
                        help="also run the classical backend on further 3-view subsets of lego and temple "
                             "(robustness of the object-centric fallback) -> frontend_object_centric.md")
    args = parser.parse_args()
    load_start = os.getloadavg()
    rows = []
    for scene in args.scenes:
        gt = standard_split(scene, args.data)
        print(f"{scene}: {', '.join(gt.names)} ({gt.image_sizes[0][0]}x{gt.image_sizes[0][1]})", flush=True)
        for method in ("pycolmap_defaults", "ours_classical", "ours_given_gt_poses"):
            if method == "pycolmap_defaults":
                est, reg, secs = run_pycolmap_defaults(gt)
                seconds, prior = {"poses": secs}, None
            elif method == "ours_classical":
                est, reg, seconds, prior = run_ours(gt)
            else:  # dense stage alone: ground-truth cameras through the given backend
                est, reg, seconds, prior = run_ours(gt, "given", scene_folder(scene, args.data))
            m = pose_metrics(est, gt.cam_to_world, reg)
            if method == "ours_given_gt_poses":  # poses are the ground truth here: no pose figures
                m = {k: None for k in m}
            row = {
                "scene": scene, "method": method, "image_size": f"{gt.image_sizes[0][0]}x{gt.image_sizes[0][1]}",
                "registered": "GT poses" if method == "ours_given_gt_poses" else f"{int(reg.sum())}/{len(reg)}",
                "ate": m["ate"], "ate_percent": m["ate_percent"], "rra@5": m["rra@5"], "rta@5": m["rta@5"],
                "rra@15": m["rra@15"], "rta@15": m["rta@15"], "maa@30": m["maa@30"],
                "pose_seconds": None if method == "ours_given_gt_poses" else seconds.get("poses"),
                "fallback_seconds": seconds.get("object_centric") if method == "ours_classical" else None,
                "features_seconds": seconds.get("features") if method == "ours_classical" else None,
                "sfm_seconds": seconds.get("sfm") if method == "ours_classical" else None,
                "reliability_seconds": seconds.get("reliability") if method == "ours_classical" else None,
                "dense_seconds": dense_seconds(seconds),
                "focal_error": focal_error_of(prior, gt) if method == "ours_classical" else None,
                "reliable": prior.quality.get("reliable") if method == "ours_classical" and prior is not None else None,
                "reasons": "; ".join(prior.quality.get("reasons", [])) if method == "ours_classical" and prior is not None else None,
                "depth_within5": None, "depth_within5_conf": None, "depth_within5_medscale": None,
                "depth_scale_bias": None, "depth_points": None,
            }
            baseline = next((r["pose_seconds"] for r in rows if r["scene"] == scene and r["method"] == "pycolmap_defaults"), None)
            if method == "pycolmap_defaults":
                row["pose_time_vs_pycolmap"] = 1.0
            else:
                row["pose_time_vs_pycolmap"] = (
                    row["pose_seconds"] / baseline if baseline and row["pose_seconds"] is not None else None
                )
            if prior is not None:
                row.update(depth_scores(gt, prior, est, reg) or {})
            rows.append(row)
            print("  " + ", ".join(f"{k}={fmt(v)}" for k, v in row.items() if k not in ("scene",)), flush=True)
    command = "python " + " ".join(shlex.quote(a) for a in sys.argv)
    stamp = dt.datetime.now().astimezone().isoformat(timespec="seconds")
    load_end = os.getloadavg()
    header = (
        f"command: {command}\nmachine: {cpu_model()}\ndate: {stamp}\n"
        f"load average (1 min) at start/end: {load_start[0]:.1f} / {load_end[0]:.1f} (other processes share the cores)\n"
    )
    write_results_csv(args.out.with_suffix(".csv"), header, rows, list(rows[0]))
    cols = ["scene", "method", "registered", "ate_percent", "rra@5", "rta@5", "rra@15", "rta@15", "maa@30", "focal_error",
            "reliable", "pose_seconds", "pose_time_vs_pycolmap", "features_seconds", "sfm_seconds", "reliability_seconds",
            "fallback_seconds", "dense_seconds", "depth_within5", "depth_within5_conf", "depth_within5_medscale",
            "depth_scale_bias"]
    pct = {"rra@5", "rta@5", "rra@15", "rta@15", "maa@30", "depth_within5", "depth_within5_conf", "depth_within5_medscale"}
    table = markdown_table(rows, cols, pct, headers={"ate_percent": "ATE % rig"})
    reasons = [f"- {r['scene']}: {r['reasons']}" for r in rows if r["method"] == "ours_classical" and r.get("reasons")]
    if reasons:
        table += "\n\nWhy results are marked unreliable (quality.reasons):\n\n" + "\n".join(reasons)
    md = f"# Front end: classical vs pycolmap defaults, 3-view standard splits\n\n```\n{header}```\n\n{table}\n\n" \
         "ATE after Sim(3) alignment as % of the GT rig extent (largest GT camera-centre distance); '-' = fewer " \
         "than 3 registered views. RRA/RTA/mAA over all 3 pairs, a pair with an unregistered view counts as a miss. " \
         "depth_within5: fraction of GT-pose-triangulated points whose depth (scaled by the camera-centre Sim(3)) is " \
         "within 5% (all pixels); _conf: pixels with confidence >= 0.3 only; _medscale: after one extra per-scene " \
         "median depth-ratio scale (shape accuracy without the global depth/baseline scale); depth_scale_bias: that " \
         "median GT/ours ratio. ours_given_gt_poses: the same dense stage on ground-truth cameras (given backend), " \
         "isolating depth quality from pose error. pose_seconds of ours = image loading and input checks + SIFT + " \
         "matching + SfM (pycolmap's: extraction + exhaustive matching + incremental mapping), plus the " \
         "object-centric fallback where it ran (fallback_seconds: that part alone; it runs only when feature " \
         "matching places at most one pair of views and every view shows one object on a clean background); " \
         "dense_seconds = full-size decode of photos read smaller for the poses + plane " \
         "sweep + consistency + completion (fusion not included). Times are wall clock on a shared 2-core machine; " \
         "compare them with the pycolmap row of the same run. pycolmap's own RANSAC is not seeded, so its fern " \
         "result varies between 2/3 and 3/3 registered across runs; ours is seeded and repeatable.\n"
    md += "\n" + target_report(rows) + "\n"
    args.out.with_suffix(".md").write_text(md)
    print(table)
    if args.depth_bias:
        out = args.out.with_name("frontend_depth_bias")
        bias_scenes = [sc for sc in ("fern", "dtu_scan24") if sc in args.scenes]
        diag = depth_bias_diagnostics(args.data, bias_scenes)
        print(diag)
        exif = exif_focal_runs(args.data, bias_scenes)
        out.with_suffix(".md").write_text(
            f"# Depth scale bias of the 3-view classical SfM\n\n```\n{header}```\n\n{diag}\n\n"
            "Sparse depth bias: median of GT-pose depth / our depth (after the camera-centre Sim(3)) over the "
            "observations of the self-calibrated SfM model, no dense stage involved; the same observations in every "
            "row of a scene (SfM rows: each model's own). 'BA from GT cameras': bundle adjustment of those observations "
            "(soft-L1, principal point at the image centre) started at the ground-truth cameras -- where the "
            "reprojection optimum of the data lies. Where it stays as far from the truth as the SfM's own result, the "
            "bias is in the 3-view data, not in the SfM's search. Mean reprojection: linear triangulation of the "
            "observations with those cameras. The second singular value of the GT centres is far from 0, so the "
            "Sim(3) scale is well conditioned for these splits.\n\n"
            f"## With a focal length from EXIF\n\n{exif}\n\n"
            "The same views with EXIF FocalLengthIn35mmFilm written in (the shared data carry no EXIF): the calibrated "
            "focal and 1.05 x it, rounded to whole millimetres as cameras record it (the column gives the ratio after "
            "rounding). focal use = "
            "--exif-focal (fix: held in bundle adjustment, the default; refine: start only; ignore: "
            "self-calibrated); 'no fit check': exif_focal_min_fit 0, the EXIF focal kept even where its "
            "reconstruction reprojects far fewer observations within 0.5 px than the self-calibrated one (by default "
            "the self-calibrated model is then used: focal est/GT shows which). Depth columns as in frontend_poses.md.\n"
        )
    if args.object_splits:
        out = args.out.with_name("frontend_object_centric")
        print("object-centric fallback on further 3-view subsets", flush=True)
        extra = object_centric_splits(args.data, out)
        out.with_suffix(".md").write_text(
            f"# Object-centric fallback beyond the standard splits\n\n```\n{header}```\n\n{extra}\n\n"
            "The first row of each scene is its standard split. Classical backend end to end (dense stage at a "
            "tiny size; poses only are scored). max_rot_err_deg / max_trans_err_deg: worst pair over the 3 pairs; "
            "focal_ratio: estimated / calibrated focal; fallback: what the object-centric stage did. A placed-but-wrong result is possible: the silhouettes of "
            "3 views can be explained by more than one camera set, which is what the wrong rows are (their silhouette "
            "scores are as good as the true cameras').\n"
        )
        print(extra)
    return 0


if __name__ == "__main__":
    sys.exit(main())
