"""How much of the pose-free gap is the placement of the held-out cameras? Same checkpoints, four placements.

    python benchmarks/posefree_alignment.py [--scenes fern,horns,lego,dtu_scan24,temple] [--run sparsepose_300s]

The pose-free protocol maps each held-out ground-truth camera into the model's frame by the Sim(3)
that aligns the front end's training cameras to their ground truth, and renders it with some
intrinsics. Training never sees the held-out cameras (the scene normalization uses the training
cameras only), so one trained checkpoint (``benchmarks/nvs.py``'s pose-free runs keep theirs in the
ignored ``runs/`` folders) can be evaluated under each placement:

- alignment ``cameras``: rotation from the training cameras' orientations, scale and translation from
  their centres (``camera_sim3``); ``centres``: Umeyama on the centres alone (the earlier protocol);
- focal ``estimated``: the dataset's intrinsics with the focal the front end estimated for the
  training views (the model's calibration); ``dataset``: the dataset's intrinsics as they are.

Each placement is scored by PSNR on the same 8192 sampled held-out pixels, with the orientation error
left on the training cameras after the alignment (RMS degrees) and the focal ratio applied. Each
scene's rows go to ``benchmarks/results/nvs/posefree/<scene>/alignment_<run>.json`` (a later command
on other scenes keeps them, and runs on different scenes may go side by side); the table of every
scene that has them is written to ``benchmarks/results/nvs/posefree/alignment.md``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from scenes import POSEFREE_RESULTS as RESULTS, SCENES, posefree_checkpoints  # noqa: E402
from sparsepose_method.eval.bench import machine_description  # noqa: E402
from sparsepose_method.eval.progress import sampled_psnr  # noqa: E402

PLACEMENTS = (("cameras", "estimated"), ("cameras", "dataset"), ("centres", "estimated"), ("centres", "dataset"))


def placement_scores(config: Path, num_pixels: int) -> list:
    """Sampled held-out PSNR of one checkpoint under each of ``PLACEMENTS``."""
    from nerfstudio.utils.eval_utils import eval_setup

    rows = []
    for alignment, focal in PLACEMENTS:
        def placed(trainer_config, alignment=alignment, focal=focal):
            parser = trainer_config.pipeline.datamanager.dataparser
            parser.test_alignment, parser.test_focal = alignment, focal
            return trainer_config

        # The placement is a dataparser option, applied when the eval dataset is built: one setup each.
        _, pipeline, _, step = eval_setup(config, test_mode="test", update_config_callback=placed)
        placement = pipeline.datamanager.eval_dataset.metadata["test_pose_alignment"]
        rows.append({"alignment": alignment, "focal": focal, "step": step, "psnr_sampled": sampled_psnr(pipeline, num_pixels),
                     "orientation_rms_deg": placement["orientation_rms_deg"],
                     "centre_rms_percent": placement["residual_percent_of_extent"],
                     "focal_ratio": placement["focal_ratio_x"]})
    return rows


def scene_rows_path(scene: str, run: str) -> Path:
    return RESULTS / scene / f"alignment_{run}.json"


def table(run: str) -> str:
    """alignment.md from every scene's stored rows for ``run`` (scenes without them: "not run")."""
    lines = ["| scene | alignment | held-out focal | training orientation error after alignment (RMS deg) | "
             "training centre error (% of rig) | focal ratio applied | sampled PSNR |",
             "|---|---|---|---|---|---|---|"]
    commands, machines, dates = [], [], []
    for scene in SCENES:
        path = scene_rows_path(scene, run)
        if not path.exists():
            lines.append(f"| {scene} | not run | | | | | |")
            continue
        stored = json.loads(path.read_text())
        commands.append(stored["command"])
        machines.append(stored["machine"])
        dates.append(stored["date"])
        for row in stored["rows"]:
            lines.append(f"| {scene} | {row['alignment']} | {row['focal']} | {row['orientation_rms_deg']:.2f} | "
                         f"{row['centre_rms_percent']:.2f} | {row['focal_ratio']:.3f} | {row['psnr_sampled']:.2f} |")
    return ("# Pose-free: where the held-out cameras are placed, on the same checkpoints\n\n"
            f"Checkpoints: each scene's `{run}` pose-free run (`benchmarks/nvs.py`). The protocol's default "
            "is the first row of each scene (cameras, estimated); the earlier protocol is the last (centres, dataset).\n\n"
            + "\n".join(lines) + "\n\n"
            + "".join(f"Command: `{c}`\n" for c in dict.fromkeys(commands))
            + "".join(f"Machine: {m}\n" for m in dict.fromkeys(machines))
            + "".join(f"Date: {d}\n" for d in dict.fromkeys(dates)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenes", default=",".join(SCENES))
    parser.add_argument("--run", default="sparsepose_300s", help="run folder under each scene")
    parser.add_argument("--sampled-pixels", type=int, default=8192)
    args = parser.parse_args()
    command = f"python benchmarks/posefree_alignment.py --scenes {args.scenes} --run {args.run}"
    for scene, config in posefree_checkpoints(args.scenes, args.run):
        rows = placement_scores(config, args.sampled_pixels)
        for row in rows:
            print(scene, row, flush=True)
        scene_rows_path(scene, args.run).write_text(json.dumps(
            {"command": command, "machine": machine_description(), "date": datetime.date.today().isoformat(),
             "rows": rows}, indent=1))
    text = table(args.run)
    (RESULTS / "alignment.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
