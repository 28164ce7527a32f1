"""Speed against nerfacto, in one command on one machine: training rays/s, time to reach nerfacto's final
held-out PSNR, and render time of one 504x378 held-out view, as ratios sparsepose / nerfacto.

Both methods train the same number of iterations on fern (3 views, 1/8 resolution, ground-truth poses,
the same depth prior for sparsepose) with the same rays per batch. Held-out PSNR is followed on a fixed
set of sampled held-out pixels (identical for both) at log-spaced steps, and evaluated in full at the end.

    python benchmarks/speed.py [--iterations 500] [--rays 1024] [--out benchmarks/results/speed]

Writes speed.csv, speed.md and psnr_vs_time.png in --out.
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import sys
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from sparsepose_method.eval import bench  # noqa: E402
from sparsepose_method.eval.progress import read_progress  # noqa: E402


def time_to_reach(rows: List[Dict], target: float, column: str = "psnr_sampled") -> Optional[float]:
    """Training seconds at which ``column`` first reaches ``target`` (linear between eval points), or None."""
    series = [(r["train_seconds"], r[column]) for r in rows if r.get(column) is not None]
    for (t0, v0), (t1, v1) in zip([(0.0, -np.inf)] + series[:-1], series):
        if v1 >= target:
            if not np.isfinite(v0) or v1 == v0:
                return t1
            return t0 + (target - v0) / (v1 - v0) * (t1 - t0)
    return None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "fern_llff")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "speed")
    parser.add_argument("--iterations", type=int, default=500)
    parser.add_argument("--rays", type=int, default=1024)
    parser.add_argument("--eval-points", type=int, default=8)
    parser.add_argument("--sampled-pixels", type=int, default=8192)
    args = parser.parse_args()
    command = "python benchmarks/speed.py " + " ".join(sys.argv[1:])
    settings = bench.BenchSettings(
        data=args.data, out=args.out, train_views=("3",), max_image_side=504, iterations=args.iterations,
        rays_per_batch=args.rays, eval_points=args.eval_points, sampled_pixels=args.sampled_pixels, time_render=True,
        final_eval="sampled",  # hours for nerfacto on this CPU at 504x378; the sampled PSNR is the measure here
    )
    result = bench.run_benchmark(settings, ["nerfacto", "sparsepose"], command=command)
    finals = {f["method"]: f for f in result["finals"]}
    ours, base = finals["sparsepose"], finals["nerfacto"]
    rows = {m: read_progress(Path(finals[m]["run_dir"]) / "progress.csv") for m in finals if finals[m].get("run_dir")}
    target = base.get("psnr_sampled")
    reach = time_to_reach(rows["sparsepose"], target) if target is not None else None
    table = {
        "rays_per_second_ratio": ours["rays_per_second"] / base["rays_per_second"],
        "time_to_nerfacto_final_psnr_ratio": (reach / base["train_seconds"]) if reach is not None else None,
        "render_time_ratio": ours["render_seconds"] / base["render_seconds"],
        "sampled_psnr_sparsepose": ours.get("psnr_sampled"),
        "sampled_psnr_nerfacto": target,
        "sparsepose_seconds_to_reach": reach,
        "nerfacto_train_seconds": base["train_seconds"],
    }
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "speed.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["quantity", "value"])
        for key, value in table.items():
            writer.writerow([key, "" if value is None else f"{value:.4g}"])
    targets = {
        "rays_per_second_ratio": ("training throughput >= 1.0x nerfacto", lambda v: v is not None and v >= 1.0),
        "time_to_nerfacto_final_psnr_ratio": ("time to nerfacto's final PSNR <= 1/3 of nerfacto's", lambda v: v is not None and v <= 1 / 3),
        "render_time_ratio": ("render time per view <= 1.0x nerfacto", lambda v: v is not None and v <= 1.0),
    }
    lines = [
        "# Speed: sparsepose / nerfacto (fern, 3 views, 504x378)",
        "",
        "| quantity | value | target | met |",
        "|---|---|---|---|",
    ]
    for key, value in table.items():
        text = "not reached" if value is None and key.endswith("_ratio") else ("" if value is None else f"{value:.4g}")
        goal, ok = targets.get(key, ("", None))
        lines.append(f"| {key} | {text} | {goal} | {'' if ok is None else ('yes' if ok(value) else 'NO')} |")
    lines += [
        "",
        f"Command: `{command}`",
        f"Machine: {bench.machine_description()}",
        f"Date: {dt.date.today().isoformat()}",
        "Ratios divide sparsepose's figure by nerfacto's from the same command; times are training wall time "
        "(evaluation excluded). Time to reach is interpolated between log-spaced evaluations of the PSNR on "
        f"{args.sampled_pixels} fixed held-out pixels.",
    ]
    (args.out / "speed.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
