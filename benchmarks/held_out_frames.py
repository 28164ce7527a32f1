"""Rendered held-out frames beside the photos, one strip per scene, to see what fails.

    python benchmarks/held_out_frames.py --protocol gt --scenes fox,beer_can \\
        [--runs sparsepose_300s,sparsepose-pinhole_300s,sparsepose-contracted_300s] [--downscale 2]

For each scene, loads the checkpoints ``benchmarks/nvs.py`` kept for the given runs (the ignored
``runs/`` folders of ``benchmarks/results/nvs/<protocol>/<scene>/<run>/``; the baselines keep none), renders every held-out
camera at ``1 / downscale`` of the evaluation size, and writes
``benchmarks/results/nvs/<protocol>/<scene>/held_out_frames.png``: one column per held-out view, the
photo in the first row and one row per run, labelled. A run without a checkpoint (or one that cannot be
loaded) is reported and left out.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import List, Optional

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

RESULTS = REPO / "benchmarks" / "results" / "nvs"
DEFAULT_RUNS = "sparsepose_300s,sparsepose-pinhole_300s,sparsepose-contracted_300s,sparsepose_1200s"


def render_held_out(config: Path, downscale: int) -> Optional[dict]:
    """``{"photos": [...], "renders": [...]}`` ``(H, W, 3)`` float arrays of every held-out view."""
    import torch
    from nerfstudio.utils.eval_utils import eval_setup

    _alias_variant(config)
    _, pipeline, _, _ = eval_setup(config, test_mode="test")
    dataset = pipeline.datamanager.eval_dataset
    photos, renders = [], []
    for index in range(len(dataset)):
        camera = dataset.cameras[index : index + 1]
        camera.rescale_output_resolution(1.0 / downscale)
        with torch.no_grad():
            outputs = pipeline.model.get_outputs_for_camera(camera.to(pipeline.device))
        renders.append(outputs["rgb"].clamp(0, 1).cpu().numpy())
        image = dataset[index]["image"][..., :3].numpy()
        photos.append(image[::downscale, ::downscale][: renders[-1].shape[0], : renders[-1].shape[1]])
    return {"photos": photos, "renders": renders}


def _alias_variant(config: Path) -> None:
    """nerfstudio's eval_setup looks the datamanager class up by the run's method name; a benchmark variant
    (``sparsepose-pinhole``, ...) is sparsepose with other options, so it gets sparsepose's entry."""
    import yaml
    from nerfstudio.configs.method_configs import all_methods

    name = yaml.load(Path(config).read_text(), Loader=yaml.Loader).method_name
    if name not in all_methods and name.startswith("sparsepose"):
        all_methods[name] = all_methods["sparsepose"]


def labelled_row(images: List[np.ndarray], label: str) -> np.ndarray:
    """Images side by side with ``label`` written above them (PIL's default font)."""
    from PIL import Image, ImageDraw

    row = np.concatenate(images, axis=1)
    canvas = Image.new("RGB", (row.shape[1], row.shape[0] + 16), "white")
    canvas.paste(Image.fromarray((row * 255).round().astype(np.uint8)), (0, 16))
    ImageDraw.Draw(canvas).text((4, 2), label, fill="black")
    return np.asarray(canvas).astype(np.float32) / 255.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--protocol", choices=["gt", "posefree"], required=True)
    parser.add_argument("--scenes", default="fox,beer_can")
    parser.add_argument("--runs", default=DEFAULT_RUNS, help="run folders of benchmarks/nvs.py, comma-separated")
    parser.add_argument("--downscale", type=int, default=2)
    args = parser.parse_args()
    from PIL import Image

    for scene in args.scenes.split(","):
        rows, photos = [], None
        for run in args.runs.split(","):
            configs = sorted((RESULTS / args.protocol / scene / run / "runs").glob("**/config.yml"))
            if not configs:
                print(f"{scene}: no checkpoint of {run}; left out")
                continue
            try:
                frames = render_held_out(configs[-1], args.downscale)
            except Exception as exc:  # a baseline whose config cannot be loaded here is reported, not fatal
                print(f"{scene}: {run} could not be rendered ({type(exc).__name__}: {exc}); left out")
                continue
            photos = photos or frames["photos"]
            rows.append(labelled_row(frames["renders"], run.replace("_", " ")))
        if not rows:
            continue
        strip = np.concatenate([labelled_row(photos, "held-out photos")] + rows, axis=0)
        out = RESULTS / args.protocol / scene / "held_out_frames.png"
        Image.fromarray((strip * 255).round().astype(np.uint8)).save(out)
        print(f"{scene}: wrote {out.relative_to(REPO)} ({len(rows)} runs, {len(photos)} held-out views)")


if __name__ == "__main__":
    main()
