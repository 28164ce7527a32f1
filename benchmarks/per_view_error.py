"""Where the held-out error is: PSNR of each held-out view against its distance from the training views.

    python benchmarks/per_view_error.py [--scenes fern,horns,lego,dtu_scan24,temple] [--run sparsepose_300s]

For each scene's trained pose-free checkpoint (``benchmarks/nvs.py``'s runs keep theirs in the ignored
``runs/`` folders), every held-out view is scored by PSNR on sampled pixels (the same pixels for any
checkpoint) and placed against the closest training camera: the distance between the centres, in units
of the training rig's spread, and the rotation between the two cameras. The held-out cameras are where
the protocol puts them (the Sim(3) of the training cameras), so the distances are in the model's frame.
Spearman's rank correlation per scene says whether the far views are the bad ones.

Writes ``benchmarks/results/nvs/posefree/per_view.csv`` and ``per_view.md`` (every scene asked for).

    python benchmarks/per_view_error.py --study benchmarks/results/unseen_smoothness --seed 0 \
        --methods sparsepose,sparsepose-unseen-smoothness-weak [--scenes fern,horns]

scores instead the checkpoints a ``benchmarks/seeds.py`` study kept (ground-truth poses), the variants
side by side per view, into ``per_view.csv`` and ``per_view.md`` of the study's folder.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import sys
from pathlib import Path
from typing import Iterator, Tuple

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from scenes import POSEFREE_RESULTS as RESULTS, SCENES, posefree_checkpoints  # noqa: E402
from sparsepose_method.eval.bench import METHODS, machine_description  # noqa: E402
from sparsepose_method.eval.pose_metrics import nearest_reference_view  # noqa: E402
from sparsepose_method.eval.progress import sampled_squared_errors  # noqa: E402
from sparsepose_method.image_metrics import psnr_from_mse  # noqa: E402

FIELDS = ("scene", "view", "psnr_sampled", "nearest_training_view", "centre_distance_rig", "rotation_deg")


def per_view_rows(scene: str, config: Path, pixels_per_view: int) -> list:
    """One row per held-out view of the checkpoint ``config``."""
    from nerfstudio.utils.eval_utils import eval_setup

    _, pipeline, _, _ = eval_setup(config, test_mode="test")
    datamanager = pipeline.datamanager
    errors = sampled_squared_errors(pipeline, pixels_per_view * len(datamanager.eval_dataset))
    near = nearest_reference_view(datamanager.eval_dataset.cameras.camera_to_worlds.numpy(),
                                  datamanager.train_dataset.cameras.camera_to_worlds.numpy())
    train_names = [Path(p).stem for p in datamanager.train_dataset.image_filenames]
    return [{"scene": scene, "view": Path(name).stem,
             "psnr_sampled": float(psnr_from_mse(error.mean())),
             "nearest_training_view": train_names[int(index)], "centre_distance_rig": float(distance),
             "rotation_deg": float(rotation)}
            for name, error, index, distance, rotation in zip(
                datamanager.eval_dataset.image_filenames, errors, near["index"], near["centre_distance"],
                near["rotation_deg"])]


def table(rows: list, run: str, command: str) -> str:
    from scipy.stats import spearmanr

    lines = [f"# Held-out error per view against the distance from the training views (`{run}`, pose-free)", "",
             "PSNR on sampled pixels of each held-out view; its closest training camera (by centre), the distance "
             "between the centres in units of the training rig's spread (largest distance between two training "
             "centres) and the rotation between the two cameras.", "",
             "| scene | view | sampled PSNR | closest training view | centre distance (rig spreads) | rotation (deg) |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {r['scene']} | {r['view']} | {r['psnr_sampled']:.2f} | {r['nearest_training_view']} | "
              f"{r['centre_distance_rig']:.2f} | {r['rotation_deg']:.1f} |" for r in rows]
    lines += ["", "| scene | views | PSNR range | Spearman rho, PSNR vs centre distance | vs rotation |", "|---|---|---|---|---|"]
    for scene in dict.fromkeys(r["scene"] for r in rows):
        own = [r for r in rows if r["scene"] == scene]
        psnr = [r["psnr_sampled"] for r in own]
        if len(own) >= 3:
            by_distance = spearmanr(psnr, [r["centre_distance_rig"] for r in own]).statistic
            by_rotation = spearmanr(psnr, [r["rotation_deg"] for r in own]).statistic
            rho = f"{by_distance:+.2f} | {by_rotation:+.2f}"
        else:
            rho = "– (fewer than 3 views) | –"
        lines.append(f"| {scene} | {len(own)} | {min(psnr):.2f} - {max(psnr):.2f} | {rho} |")
    lines += ["", f"Command: `{command}`", f"Machine: {machine_description()}",
              f"Date: {datetime.date.today().isoformat()}"]
    return "\n".join(lines) + "\n"


def study_checkpoints(study: Path, scenes: str, seed: int, methods: str) -> Iterator[Tuple[str, str, Path]]:
    """``(scene, variant, config.yml)`` of each run a ``benchmarks/seeds.py`` study under ``study`` kept,
    for the comma-separated ``scenes`` and ``methods``; a run without a checkpoint is reported and skipped."""
    from nerfstudio.utils import eval_utils

    for scene in scenes.split(","):
        for method in methods.split(","):
            if method not in METHODS:
                raise SystemExit(f"--methods: unknown variant {method!r}; expected some of {', '.join(METHODS)}")
            # eval_setup restores the datamanager from the registered method of that name; a bench variant
            # is sparsepose's config with other options, so it shares sparsepose's datamanager.
            eval_utils.all_methods.setdefault(method, eval_utils.all_methods["sparsepose"])
            configs = sorted((study / "runs" / scene / f"seed{seed}" / method).glob("**/config.yml"))
            if not configs:
                print(f"{scene}: no checkpoint of {method} seed {seed} under {study}; skipped")
                continue
            yield scene, method, configs[-1]


def study_table(rows: list, command: str) -> str:
    """The variants' sampled PSNR side by side, per held-out view, with the view's distance from the rig."""
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    lines = ["# Held-out error per view, per variant (ground-truth poses)", "",
             "Sampled PSNR of each held-out view (the same pixels for every variant); centre distance to the closest "
             "training camera in units of the training rig's spread.", "",
             "| scene | view | centre distance (rig spreads) | " + " | ".join(variants) + " |",
             "|---|---|---|" + "---|" * len(variants)]
    views = dict.fromkeys((r["scene"], r["view"]) for r in rows)
    for scene, view in views:
        own = {r["variant"]: r for r in rows if (r["scene"], r["view"]) == (scene, view)}
        distance = next(iter(own.values()))["centre_distance_rig"]
        cells = [f"{own[v]['psnr_sampled']:.2f}" if v in own else "not run" for v in variants]
        lines.append(f"| {scene} | {view} | {distance:.2f} | " + " | ".join(cells) + " |")
    lines += ["", f"Command: `{command}`", f"Machine: {machine_description()}",
              f"Date: {datetime.date.today().isoformat()}"]
    return "\n".join(lines) + "\n"


def write_results(folder: Path, rows: list, fields: tuple, text: str) -> None:
    """``per_view.csv`` (``rows`` with ``fields``) and ``per_view.md`` (``text``) in ``folder``; prints the table."""
    with open(folder / "per_view.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
    (folder / "per_view.md").write_text(text)
    print(text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenes", default=",".join(SCENES))
    parser.add_argument("--run", default="sparsepose_300s", help="run folder under each scene")
    parser.add_argument("--pixels-per-view", type=int, default=4096)
    parser.add_argument("--study", type=Path, help="a benchmarks/seeds.py --out folder: score its kept checkpoints instead")
    parser.add_argument("--seed", type=int, default=0, help="with --study: which seed's runs")
    parser.add_argument("--methods", default="sparsepose", help="with --study: comma-separated variants")
    args = parser.parse_args()
    if args.study is not None:
        study = args.study.resolve()
        command = (f"python benchmarks/per_view_error.py --study {study.relative_to(REPO) if study.is_relative_to(REPO) else study} "
                   f"--seed {args.seed} --methods {args.methods} --scenes {args.scenes} --pixels-per-view {args.pixels_per_view}")
        rows = []
        for scene, method, config in study_checkpoints(study, args.scenes, args.seed, args.methods):
            rows += [{"variant": method, **row} for row in per_view_rows(scene, config, args.pixels_per_view)]
            print(scene, method, [round(r["psnr_sampled"], 2) for r in rows if r["variant"] == method and r["scene"] == scene], flush=True)
        write_results(study, rows, ("variant", *FIELDS), study_table(rows, command))
        return
    command = (f"python benchmarks/per_view_error.py --scenes {args.scenes} --run {args.run} "
               f"--pixels-per-view {args.pixels_per_view}")
    rows = []
    for scene, config in posefree_checkpoints(args.scenes, args.run):
        scene_rows = per_view_rows(scene, config, args.pixels_per_view)
        for row in scene_rows:
            print(row, flush=True)
        rows += scene_rows
    write_results(RESULTS, rows, FIELDS, table(rows, args.run, command))


if __name__ == "__main__":
    main()
