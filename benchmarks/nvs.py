"""Novel-view synthesis on the shared scenes on the standard protocol, one resumable run at a time.

    python benchmarks/nvs.py --protocol posefree|gt --scenes fern,horns,lego,dtu_scan24,temple \\
        [--runs sparsepose@300,nerfacto@300,depth-nerfacto@300,sparsepose@1200] [--refine-steps 100] [--force]
        [--known-focal | --fix-exif-focal] [--features sift|aliked|disk] [--out FOLDER]

Each run is one method with one training-time budget (``--pipeline.time-budget-s``: the iteration count
comes from the measured time per step, so every schedule spans the budget; the baselines get the same
budget mechanism for their learning-rate schedules). Protocols: ``gt`` trains on the dataset's poses
(depth prior estimated on them); ``posefree`` trains on the front end's poses from the photos, held-out
cameras by Sim(3) alignment of the estimated training cameras to ground truth, reported as trained and
after ``--refine-steps`` of test-time pose refinement (sparsepose only: the baselines' datamanager has
no refinement). Pose-free diagnostics: ``--known-focal`` gives the front end the reference focal of the
training views, held fixed; ``--features`` its local features (write them to another ``--out``).
Evaluation: all test views at the standard size (``benchmarks/scenes.py``), PSNR / SSIM / LPIPS (LPIPS where its weights can be had); with ``--final-eval sampled`` only PSNR on the same
``--sampled-pixels`` held-out pixels every run draws (``psnr_sampled``), which the report uses for the
equal-time goals where a full evaluation is missing.

Every finished run is kept in ``benchmarks/results/nvs/<protocol>/<scene>/<method>_<budget>s/``
(``final.json``, ``progress.csv``) and skipped when the command is run again unless it failed (``--force``
reruns it), so
a long benchmark resumes where it stopped; after each run the scene's combined tables and
PSNR-vs-time plot (``<scene>/summary.md``, ``final.csv``, ``progress.csv``, ``psnr_vs_time.png``) are
rewritten from all its finished runs. ``benchmarks/report.py`` builds the report from them.
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
import sys
from pathlib import Path
from typing import Dict, List, Tuple

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from scenes import SCENES, SHARED  # noqa: E402
from sparsepose_method.eval import bench  # noqa: E402
from sparsepose_method.eval.progress import PROGRESS_COLUMNS, read_progress  # noqa: E402

RESULTS = REPO / "benchmarks" / "results" / "nvs"
DEFAULT_RUNS = "sparsepose@300,nerfacto@300,depth-nerfacto@300,sparsepose@1200"


def _relative(path: Path) -> str:
    path = Path(path).resolve()
    return str(path.relative_to(REPO)) if path.is_relative_to(REPO) else path.name


def _finished_ok(folder: Path) -> bool:
    """A run to skip: its result exists and it did not fail (a failed run is tried again)."""
    path = folder / "final.json"
    return path.exists() and json.loads(path.read_text())["final"].get("status") == "ok"


def parse_runs(text: str) -> List[Tuple[str, float]]:
    """``method@seconds,...`` -> [(method, seconds)]."""
    runs = []
    for item in text.split(","):
        method, _, seconds = item.strip().partition("@")
        if method not in bench.METHODS or not seconds:
            raise SystemExit(f"run {item!r}: expected METHOD@SECONDS with METHOD in {sorted(bench.METHODS)}")
        runs.append((method, float(seconds)))
    return runs


def run_label(method: str, seconds: float) -> str:
    return f"{method} {seconds / 60:g} min"


def run_folder(protocol: str, scene: str, method: str, seconds: float) -> Path:
    return RESULTS / protocol / scene / f"{method}_{seconds:g}s"


def settings_for(scene_name: str, protocol: str, seconds: float, args, out: Path) -> bench.BenchSettings:
    scene = SCENES[scene_name]
    posefree = protocol == "posefree"
    return bench.BenchSettings(
        data=scene.photos_dir if posefree else scene.data,
        scene_format="images" if posefree else scene.scene_format,
        test_poses_from=scene.data if posefree else None,
        out=out,
        train_views=scene.train_views,
        test_views=scene.test_views,
        max_image_side=scene.max_image_side,
        iterations=args.max_iterations,
        seconds=seconds,
        rays_per_batch=args.rays,
        eval_points=args.eval_points,
        sampled_pixels=args.sampled_pixels,
        final_eval=args.final_eval,
        refine_test_steps=args.refine_steps if posefree else 0,
        seed=args.seed,
        frontend_focal=reference_focal(scene) if posefree and args.known_focal else None,
        frontend_fix_focal=posefree and args.fix_exif_focal,
        frontend_features=args.features,
    )


def reference_focal(scene) -> float:
    """The median reference focal length of ``scene``'s standard training views, in pixels of its photos
    (the files the pose-free protocol gives the front end)."""
    from sparsepose_method.eval.splits import standard_split
    from sparsepose_method.image_files import image_size

    views = standard_split(scene.name, SHARED)
    path = Path(views.image_paths[0])
    photo = next(p for p in sorted(scene.photos_dir.iterdir()) if p.stem == path.stem)
    return float(np.median(views.intrinsics[:, 0, 0])) * image_size(photo)[0] / image_size(path)[0]


def run_one(scene: str, protocol: str, method: str, seconds: float, args, command: str) -> Dict:
    """Train and evaluate one run; keep its final row and relabelled progress in its folder."""
    folder = run_folder(protocol, scene, method, seconds)
    settings = settings_for(scene, protocol, seconds, args, folder)
    final = bench.run_method(method, settings)
    label = run_label(method, seconds)
    final.update(label=label, scene=scene, protocol=protocol, budget_seconds=seconds, final_eval=args.final_eval,
                 sampled_pixels=args.sampled_pixels)
    run_dir = final.get("run_dir")
    rows = read_progress(Path(run_dir) / "progress.csv") if run_dir and (Path(run_dir) / "progress.csv").exists() else []
    with open(folder / "progress.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(PROGRESS_COLUMNS)
        for row in rows:
            row["method"] = label
            writer.writerow(["" if row.get(c) is None else row.get(c) for c in PROGRESS_COLUMNS])
    final["run_dir"] = _relative(folder)  # the run's checkpoints stay in the ignored runs/ folder
    (folder / "final.json").write_text(
        json.dumps(
            {"command": command, "machine": bench.machine_description(), "note": SCENES[scene].note, "final": final},
            indent=1,
            default=str,
        )
    )
    return final


def write_scene_outputs(protocol: str, scene: str) -> None:
    """The scene's combined tables and plots from every finished run in its folder."""
    scene_dir = RESULTS / protocol / scene
    finals = []
    for path in sorted(scene_dir.glob("*/final.json"), key=lambda p: (p.parent.name.split("_")[0] != "sparsepose", p.parent.name)):
        data = json.loads(path.read_text())
        finals.append(dict(data["final"], method=data["final"]["label"], run_dir=str(path.parent), command=data["command"]))
    if not finals:
        return
    settings = bench.BenchSettings(data=SCENES[scene].data, out=scene_dir, train_views=SCENES[scene].train_views)
    command = "; ".join(dict.fromkeys(final["command"] for final in finals))
    bench.write_outputs(settings, finals, command=f"{command}  # {protocol}, {SCENES[scene].note}")
    # write_outputs records the run folders as absolute paths; keep committed files free of them.
    data = json.loads((scene_dir / "final.json").read_text())
    for final in data["finals"]:
        final["run_dir"] = _relative(Path(final["run_dir"]))
    (scene_dir / "final.json").write_text(json.dumps(data, indent=1, default=str))


def main() -> None:
    global RESULTS
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenes", default="fern,horns,lego,dtu_scan24,temple")
    parser.add_argument("--protocol", choices=["gt", "posefree"], required=True)
    parser.add_argument("--runs", default=DEFAULT_RUNS, help="METHOD@SECONDS,... (training-time budget per run)")
    parser.add_argument("--rays", type=int, default=1024, help="rays per batch, every method")
    parser.add_argument("--eval-points", type=int, default=6)
    parser.add_argument("--sampled-pixels", type=int, default=8192,
                        help="intermediate evaluations: PSNR on this many held-out pixels (the last one is full)")
    parser.add_argument("--refine-steps", type=int, default=100, help="posefree: test-time pose refinement steps")
    parser.add_argument("--final-eval", choices=["full", "budgeted", "sampled"], default="full",
                        help="sampled: the run's last evaluation is PSNR on the --sampled-pixels held-out pixels "
                             "only (psnr_sampled; no SSIM/LPIPS), for methods whose full evaluation would take "
                             "hours on a CPU (nerfacto renders ~350 rays/s here); budgeted: the held-out views at "
                             "the size that keeps evaluations within 20%% of training (eval_scale)")
    parser.add_argument("--max-iterations", type=int, default=10**6, help="cap of the budget's iteration count")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--known-focal", action="store_true",
                        help="posefree: give the front end the reference focal of the training views, held fixed "
                             "(poses with known intrinsics; use another --out)")
    parser.add_argument("--fix-exif-focal", action="store_true",
                        help="posefree: the front end holds the photos' EXIF focal (--fix-focal) instead of taking it as a "
                             "prior of the self-calibration (use another --out)")
    parser.add_argument("--features", choices=["sift", "aliked", "disk"], default="sift",
                        help="posefree: the front end's local features (use another --out for aliked / disk)")
    parser.add_argument("--force", action="store_true", help="rerun runs that already have results")
    parser.add_argument("--out", type=Path, default=None, help="results folder (default benchmarks/results/nvs)")
    args = parser.parse_args()
    RESULTS = (args.out or RESULTS).resolve()
    command = "python benchmarks/nvs.py " + " ".join(sys.argv[1:])
    for scene in args.scenes.split(","):
        if scene not in SCENES:
            raise SystemExit(f"unknown scene {scene!r}; choose from {sorted(SCENES)}")
        for method, seconds in parse_runs(args.runs):
            folder = run_folder(args.protocol, scene, method, seconds)
            if _finished_ok(folder) and not args.force:
                print(f"[nvs] {args.protocol} {scene} {run_label(method, seconds)}: done before, skipped")
                continue
            if folder.exists():
                shutil.rmtree(folder)
            folder.mkdir(parents=True)
            final = run_one(scene, args.protocol, method, seconds, args, command)
            print(f"[nvs] {args.protocol} {scene} {run_label(method, seconds)}: {final.get('status')} "
                  f"PSNR {final.get('psnr')} refined {final.get('psnr_refined')} after {final.get('iterations')} iterations",
                  flush=True)
            write_scene_outputs(args.protocol, scene)


if __name__ == "__main__":
    main()
