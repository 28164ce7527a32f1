"""Variants over several seeds and scenes, one process per run, with the mean and spread per variant.

Each (scene, seed, method) trains in its own `benchmarks/ablation.py` process, so memory a finished
trainer leaves behind never adds up, and `--jobs` of them run at a time. The table gives every seed's
held-out PSNR, the mean and the sample standard deviation, and each variant's mean difference to the
first method paired by seed (same rays, same initialisation where the variants allow it).

    python benchmarks/seeds.py --scenes fern,dtu_scan24 --seeds 0,1,2 \\
        --methods sparsepose,sparsepose-no-lowfreq [--first-seed-only nerfacto] [--iterations 600] [--jobs 2] \\
        [--out benchmarks/results/seeds] [--name seeds] [--table-only]

``--table-only`` launches nothing: the table, plot and JSON hold the runs already finished under
``--out`` and say "not run" for the others (a study cut short, or a variant dropped on some scene).
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import statistics
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Dict, List, Optional

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from scenes import SCENES  # noqa: E402
from sparsepose_method.eval.bench import machine_description  # noqa: E402
from sparsepose_method.eval.report import paired_differences  # noqa: E402


def run_dir(out: Path, scene: str, seed: int, method: str) -> Path:
    return out / "runs" / scene / f"seed{seed}" / method


def launch(out: Path, scene: str, seed: int, method: str, iterations: int, rays: int, env: Dict[str, str]) -> Dict:
    """One ablation.py process; its final row (or the failure) as a dict."""
    target = run_dir(out, scene, seed, method)
    result = target / "final.json"
    if result.exists():  # a rerun resumes an interrupted study
        return json.loads(result.read_text())["finals"][0]
    target.mkdir(parents=True, exist_ok=True)
    command = [
        sys.executable, str(REPO / "benchmarks" / "ablation.py"), "--scene", scene, "--seed", str(seed),
        "--methods", method, "--iterations", str(iterations), "--rays", str(rays), "--eval-points", "2",
        "--out", str(target),
    ]
    with open(target / "log.txt", "w") as log:
        code = subprocess.run(command, stdout=log, stderr=subprocess.STDOUT, env=env).returncode
    if code != 0 or not result.exists():
        return {"method": method, "status": f"failed: exit code {code}, see {target / 'log.txt'}"}
    return json.loads(result.read_text())["finals"][0]


def _mean(values) -> Optional[float]:
    values = list(values)
    return statistics.fmean(values) if values else None


def _number(value: Optional[float], digits: int = 2, sign: bool = False) -> str:
    return "–" if value is None else (f"{value:+.{digits}f}" if sign else f"{value:.{digits}f}")


def table(finals: Dict, scenes: List[str], seeds: List[int], methods: List[str]) -> str:
    lines = []
    for scene in scenes:
        lines += [
            f"## {scene}", "",
            "| variant | " + " | ".join(f"PSNR seed {s}" for s in seeds)
            + f" | mean | std | Δ vs {methods[0]} (paired) | mean SSIM |",
            "|---|" + "---|" * (len(seeds) + 4),
        ]
        def psnr_of(method):
            rows = {s: finals.get((scene, s, method)) for s in seeds}
            return {s: r.get("psnr") if r.get("status") == "ok" else None for s, r in rows.items() if r is not None}

        reference = psnr_of(methods[0])
        for method in methods:
            psnr = psnr_of(method)
            values = [v for v in psnr.values() if v is not None]
            ssim = [finals[scene, s, method]["ssim"] for s in psnr if psnr[s] is not None and finals[scene, s, method].get("ssim") is not None]
            cells = ["not run" if s not in psnr else "failed" if psnr[s] is None else f"{psnr[s]:.2f}" for s in seeds]
            cells += [
                _number(_mean(values)),
                _number(statistics.stdev(values) if len(values) > 1 else None),
                "–" if method == methods[0] else _number(_mean(paired_differences(psnr, reference).values()), sign=True),
                _number(_mean(ssim), 3),
            ]
            lines.append(f"| {method} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def plot(finals: Dict, scenes: List[str], seeds: List[int], methods: List[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(scenes), figsize=(4.5 * len(scenes), 3.8), dpi=120, squeeze=False)
    for ax, scene in zip(axes[0], scenes):
        for i, method in enumerate(methods):
            values = [finals[scene, s, method].get("psnr") for s in seeds if finals.get((scene, s, method), {}).get("status") == "ok"]
            ax.scatter([i] * len(values), values, alpha=0.6)
            if values:
                ax.errorbar([i], [statistics.fmean(values)], yerr=[statistics.stdev(values) if len(values) > 1 else 0],
                            fmt="_", color="black", markersize=18, capsize=4)
        ax.set_xticks(range(len(methods)), [m.replace("sparsepose-", "") for m in methods], rotation=30, ha="right")
        ax.set_ylabel("held-out PSNR")
        ax.set_title(f"{scene}: {len(seeds)} seeds (dots), mean ± std")
        ax.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenes", default="fern,dtu_scan24")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--methods", default="sparsepose,sparsepose-no-lowfreq")
    parser.add_argument("--iterations", type=int, default=600)
    parser.add_argument("--rays", type=int, default=1024)
    parser.add_argument("--first-seed-only", default="", help="comma-separated methods run with the first seed only (slow references)")
    parser.add_argument("--name", default="seeds", help="the table, plot and JSON are written as NAME.md, NAME.png, NAME.json")
    parser.add_argument("--jobs", type=int, default=2, help="runs at a time")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "seeds")
    parser.add_argument("--table-only", action="store_true", help="launch nothing; tabulate the runs already finished")
    args = parser.parse_args()
    scenes = args.scenes.split(",")
    seeds = [int(s) for s in args.seeds.split(",")]
    methods = args.methods.split(",")
    unknown = [s for s in scenes if s not in SCENES]
    if unknown:
        parser.error(f"unknown scene(s) {unknown}; choose from {sorted(SCENES)}")
    once = set(filter(None, args.first_seed_only.split(",")))
    methods += [m for m in once if m not in methods]
    jobs = [(sc, se, m) for sc, se, m in itertools.product(scenes, seeds, methods) if m not in once or se == seeds[0]]
    # Runs share the cores: each gets its share of threads unless the caller set OMP_NUM_THREADS.
    env = dict(os.environ)
    env.setdefault("OMP_NUM_THREADS", str(max(1, (os.cpu_count() or 1) // args.jobs)))
    if args.table_only:
        jobs = [job for job in jobs if (run_dir(args.out, *job) / "final.json").exists()]
        if not jobs:
            parser.error(f"--table-only: no finished run under {args.out / 'runs'}")
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        results = list(pool.map(lambda job: launch(args.out, *job, args.iterations, args.rays, env), jobs))
    finals = dict(zip(jobs, results))
    args.out.mkdir(parents=True, exist_ok=True)
    plot(finals, scenes, seeds, methods, args.out / f"{args.name}.png")
    command = "python benchmarks/seeds.py " + " ".join(sys.argv[1:])
    text = "\n".join([
        f"# {', '.join(methods)} over seeds {', '.join(map(str, seeds))}", "",
        f"{args.iterations} iterations of {args.rays} rays per run, ground-truth poses, the scenes' standard 3-view splits "
        "(benchmarks/scenes.py). Each run is its own process; `--jobs` ran at a time.", "",
        table(finals, scenes, seeds, methods),
        f"Command: `{command}`",
        f"Machine: {machine_description()}; " + (
            "tabulated with --table-only from runs that earlier `benchmarks/seeds.py` commands made under the same "
            "--out (the study's notes name them, with how many ran at a time)" if args.table_only
            else f"each run process with OMP_NUM_THREADS={env['OMP_NUM_THREADS']}, {args.jobs} runs at a time"),
        "",
    ])
    (args.out / f"{args.name}.md").write_text(text)
    (args.out / f"{args.name}.json").write_text(json.dumps(
        [{"scene": sc, "seed": se, "method": m, **finals[sc, se, m]} for sc, se, m in jobs], indent=1, default=str))
    print(text)


if __name__ == "__main__":
    main()
