"""The fern 3-view run of benchmarks/gpu_check.sh: default sparsepose budget on the GPU, with timings.

    python benchmarks/gpu_fern.py --data PATH/fern_llff [--iterations N]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--iterations", type=int, default=None, help="default: the sparsepose config's")
    parser.add_argument("--out", type=Path, default=Path("/tmp/gpu_check"))
    args = parser.parse_args()

    from sparsepose_method.eval.bench import time_first_test_view
    from sparsepose_method.method_configs import sparsepose_config

    config = sparsepose_config()
    config.output_dir, config.vis, config.timestamp = args.out, "tensorboard", "gpu"
    config.pipeline.datamanager.dataparser.data = args.data
    config.pipeline.datamanager.dataparser.train_views = ("3",)
    config.pipeline.datamanager.dataparser.max_image_side = 504
    config.pipeline.progress_eval_points = 0
    config.pipeline.model.implementation = "tcnn"  # falls back to the torch grid without tiny-cuda-nn
    if args.iterations:
        config.max_num_iterations = args.iterations
    trainer = config.setup(local_rank=0, world_size=1)
    trainer.setup()
    torch.cuda.synchronize()
    start = time.perf_counter()
    trainer.train()
    torch.cuda.synchronize()
    train_seconds = time.perf_counter() - start
    pipeline = trainer.pipeline
    metrics = pipeline.get_average_eval_image_metrics()
    # An 800x800 frame: the first held-out camera with its image plane resampled to 800x800.
    cameras = pipeline.datamanager.eval_dataset.cameras
    camera = cameras[0:1]
    camera.rescale_output_resolution(torch.tensor([[800 / float(camera.height[0, 0]), 800 / float(camera.width[0, 0])]]).mean())
    camera.width[:] = 800
    camera.height[:] = 800
    pipeline.eval()
    pipeline.model.get_outputs_for_camera(camera.to(pipeline.device))
    torch.cuda.synchronize()
    start = time.perf_counter()
    pipeline.model.get_outputs_for_camera(camera.to(pipeline.device))
    torch.cuda.synchronize()
    render_800 = time.perf_counter() - start
    report = {
        "gpu": torch.cuda.get_device_name(0),
        "iterations": config.max_num_iterations,
        "rays_per_batch": config.pipeline.datamanager.train_num_rays_per_batch,
        "train_seconds_including_setup_free_loop": train_seconds,
        "psnr": metrics["psnr"],
        "ssim": metrics["ssim"],
        "render_800x800_seconds": render_800,
        "render_504x378_seconds": time_first_test_view(pipeline),
    }
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
