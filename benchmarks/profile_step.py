"""Where a training step and a view render of `sparsepose` and `nerfacto` spend their time (torch
profiler, CPU), on fern (3 views, ground-truth poses), after a few warm-up steps.

    python benchmarks/profile_step.py [--steps 6] [--rays 1024] [--max-image-side 252]

Writes profile.md in --out (default benchmarks/results/profile): per method, the seconds of one training
step and of one held-out render, and the operators with the most self CPU time.
"""

import argparse
import sys
import time
from pathlib import Path

import torch
from torch.profiler import ProfilerActivity, profile

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from scenes import SCENES  # noqa: E402
from sparsepose_method.eval import bench  # noqa: E402


def train_steps(trainer, first_step: int, count: int) -> None:
    for step in range(first_step, first_step + count):
        trainer.train_iteration(step)


def profile_method(method: str, settings: bench.BenchSettings, steps: int, top: int):
    config = bench.configure(method, settings)
    with bench.baseline_lpips(settings.baseline_lpips):  # nerfacto would download LPIPS weights otherwise
        trainer = config.setup(local_rank=0, world_size=1)
        trainer.setup()
    trainer.pipeline.train()
    train_steps(trainer, 0, 2)  # warm-up: allocator, lazy buffers
    started = time.perf_counter()
    with profile(activities=[ProfilerActivity.CPU]) as train_profile:
        train_steps(trainer, 2, steps)
    step_seconds = (time.perf_counter() - started) / steps
    with profile(activities=[ProfilerActivity.CPU]) as render_profile:
        render_seconds = bench.time_first_test_view(trainer.pipeline)
    return {
        "step_seconds": step_seconds,
        "render_seconds": render_seconds,
        "train_table": train_profile.key_averages().table(sort_by="self_cpu_time_total", row_limit=top),
        "render_table": render_profile.key_averages().table(sort_by="self_cpu_time_total", row_limit=top),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--methods", default="sparsepose,nerfacto")
    parser.add_argument("--steps", type=int, default=6)
    parser.add_argument("--rays", type=int, default=1024)
    parser.add_argument("--max-image-side", type=int, default=252)
    parser.add_argument("--top", type=int, default=15)
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "profile")
    args = parser.parse_args()
    scene = SCENES["fern"]
    settings = bench.BenchSettings(
        data=scene.data, out=args.out, train_views=scene.train_views, max_image_side=args.max_image_side,
        iterations=args.steps + 2, rays_per_batch=args.rays,
    )
    command = "python benchmarks/profile_step.py " + " ".join(sys.argv[1:])
    results = {m: profile_method(m, settings, args.steps, args.top) for m in args.methods.split(",")}
    lines = [f"# Profile of a training step and a render (fern, {args.rays} rays, {args.max_image_side} px)", "",
             "| method | s / training step | s / held-out view render |", "|---|---|---|"]
    lines += [f"| {m} | {r['step_seconds']:.3f} | {r['render_seconds']:.2f} |" for m, r in results.items()]
    for method, result in results.items():
        lines += ["", f"## {method}: training steps, top operators by self CPU time", "", "```",
                  result["train_table"], "```", "", f"## {method}: render of one held-out view", "", "```",
                  result["render_table"], "```"]
    lines += ["", f"Command: `{command}`", f"Machine: {bench.machine_description()}",
              f"Threads: {torch.get_num_threads()}", ""]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "profile.md").write_text("\n".join(lines))
    print("\n".join(lines[:4 + len(results)]))


if __name__ == "__main__":
    main()
