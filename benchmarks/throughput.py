"""Training throughput on a CPU, in one command: sparsepose's rays/s against nerfacto's, on one and on two
torch threads, and sparsepose with and without looking up the hash levels its annealing mask zeroes.

    python benchmarks/throughput.py [--steps 8] [--rounds 2] [--rays 1024] [--points 0,225,450]
        [--out benchmarks/results/speed]

fern, 3 views, ground-truth poses, 504x378 (as ``benchmarks/speed.py``). A 1024-ray training step is
timed after 3 warm-up steps. sparsepose is timed at the annealing state of the given steps of a
1500-step schedule (the schedule floor of a CPU budget: 5 minutes train 300-700 of its steps), and at
each point the two variants alternate ``--rounds`` times, ``--steps`` steps each, in one process:
``all levels`` is the code before the change (every level looked up, then multiplied by its weight),
``open levels`` looks up only the levels up to the last non-zero weight (the same outputs and gradients,
``tests/test_encodings.py``). nerfacto is timed once per thread count. Writes ``throughput.csv`` and
``throughput.md`` in ``--out``; ratios divide by nerfacto's rays/s at the same thread count.
"""

from __future__ import annotations

import argparse
import csv
import statistics
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from scenes import SCENES  # noqa: E402
from sparsepose_method.eval import bench  # noqa: E402
from sparsepose_method.eval.report import markdown_table  # noqa: E402
from sparsepose_method.model import encodings  # noqa: E402

SCHEDULE_STEPS = 1500


@contextmanager
def all_levels_looked_up():
    """The encoding as it was before: every level looked up, the mask applied afterwards."""
    patched = encodings.AnnealedHashEncoding.active_levels
    encodings.AnnealedHashEncoding.active_levels = lambda self: self.num_bands
    try:
        yield
    finally:
        encodings.AnnealedHashEncoding.active_levels = patched


def trainer_for(method: str, settings: bench.BenchSettings):
    config = bench.configure(method, settings)
    with bench.baseline_lpips(settings.baseline_lpips):
        trainer = config.setup(local_rank=0, world_size=1)
        trainer.setup()
    trainer.pipeline.train()
    return trainer


def seconds_per_step(trainer, first_step: int, steps: int) -> float:
    started = time.perf_counter()
    for step in range(first_step, first_step + steps):
        trainer.train_iteration(step)
    return (time.perf_counter() - started) / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=8)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--rays", type=int, default=1024)
    parser.add_argument("--points", default="0,225,450", help="steps of the 1500-step schedule to time at")
    parser.add_argument("--threads", default="1,2")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "speed")
    args = parser.parse_args()
    scene = SCENES["fern"]
    settings = bench.BenchSettings(data=scene.data, out=args.out / "throughput_runs", train_views=scene.train_views,
                                   max_image_side=504, iterations=10**6, rays_per_batch=args.rays)
    points = [int(p) for p in args.points.split(",")]
    rows = []
    nerfacto = trainer_for("nerfacto", settings)
    ours = trainer_for("sparsepose", settings)
    model = ours.pipeline.model
    model.set_total_steps(SCHEDULE_STEPS)
    for threads in (int(t) for t in args.threads.split(",")):
        torch.set_num_threads(threads)
        seconds_per_step(nerfacto, 0, 3)
        base = seconds_per_step(nerfacto, 3, args.steps)
        rows.append({"threads": threads, "method": "nerfacto", "variant": "", "schedule_step": "", "open_levels": "",
                     "seconds_per_step": base, "rays_per_second": args.rays / base, "ratio_vs_nerfacto": 1.0})
        for point in points:
            model._apply_schedules(point)
            open_levels = model.field.position_encoding.active_levels()
            seconds_per_step(ours, point, 3)
            timings = {"all levels": [], "open levels": []}
            for _ in range(args.rounds):
                with all_levels_looked_up():
                    timings["all levels"].append(seconds_per_step(ours, point, args.steps))
                timings["open levels"].append(seconds_per_step(ours, point, args.steps))
            for variant, values in timings.items():
                step_s = statistics.median(values)
                rows.append({"threads": threads, "method": "sparsepose", "variant": variant, "schedule_step": point,
                             "open_levels": f"{open_levels}/{model.field.position_encoding.num_bands}",
                             "seconds_per_step": step_s, "rays_per_second": args.rays / step_s,
                             "ratio_vs_nerfacto": base / step_s})
            print(rows[-2], rows[-1], flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    columns = list(rows[0])
    with open(args.out / "throughput.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
    lines = [
        "# Training throughput: sparsepose against nerfacto, and skipping the hash levels the annealing closes",
        "",
        f"Command: `python benchmarks/throughput.py {' '.join(sys.argv[1:])}`",
        f"Machine: {bench.machine_description()}",
        "",
        markdown_table(rows, columns, lambda v: f"{v:.4g}" if isinstance(v, float) else str(v)),
        "",
        "`all levels` is the encoding before the change (every level looked up, then weighted), `open levels` "
        "after it; both alternate in this one process at each schedule point (median of the rounds).",
        "",
    ]
    (args.out / "throughput.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
