"""What a newcomer waits for on a CPU: ``ns-train sparsepose`` with a short time budget, from the command
to its exit, split into set-up (reading, the depth prior, building the model) and the rest (training,
every evaluation, checkpoints), against the budget.

    python benchmarks/eval_cost.py [--data ../shared/data/wooden_bird_colmap] [--budget 120]
        [--final-eval budgeted|full|sampled] [--out benchmarks/results/eval_cost]

The dataset is read as ``ns-train`` reads it with its defaults: the wooden bird's 544x960 photos, 3
training views, every 8th of its 184 photos held out (23 views). Training starts when the progress
recorder creates ``progress.csv`` (just before the first step); the run's progress rows give the
training and evaluation seconds. Writes ``eval_cost.csv`` (one row per run, appended) and
``eval_cost.md`` (the table) in ``--out``.
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from sparsepose_method.eval.bench import machine_description  # noqa: E402
from sparsepose_method.eval.progress import read_progress  # noqa: E402
from sparsepose_method.eval.report import markdown_table  # noqa: E402

COLUMNS = ("date", "data", "budget_s", "final_eval", "exit_code", "setup_s", "after_setup_s", "after_setup_over_budget",
           "train_s", "eval_s", "eval_over_train", "iterations", "evaluations", "psnr_sampled", "psnr_train_sampled",
           "eval_scale", "evaluated")


def run(data: Path, budget: float, final_eval: str, work: Path) -> dict:
    command = [str(REPO / ".venv" / "bin" / "ns-train"), "sparsepose", "--vis", "tensorboard", "--output-dir", str(work),
               "--pipeline.time-budget-s", str(budget), "--pipeline.final-eval", final_eval,
               "sparsepose-data", "--data", str(data)]
    started = time.perf_counter()
    with open(work / "log.txt", "w") as log:
        process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, cwd=work)
        training_started = None
        while process.poll() is None:
            if training_started is None and any(work.glob("**/progress.csv")):
                training_started = time.perf_counter()
            time.sleep(0.2)
    ended = time.perf_counter()
    progress_csv = next(work.glob("**/progress.csv"), None)
    rows = read_progress(progress_csv) if progress_csv else []
    last = rows[-1] if rows else {}
    jsonl = progress_csv.with_suffix(".jsonl") if progress_csv else None
    evaluated = json.loads(jsonl.read_text().splitlines()[-1]).get("evaluated", "") if jsonl and jsonl.exists() else ""
    setup = (training_started or ended) - started
    return {
        "date": dt.date.today().isoformat(),
        "data": data.name,
        "budget_s": budget,
        "final_eval": final_eval,
        "exit_code": process.returncode,
        "setup_s": round(setup, 1),
        "after_setup_s": round(ended - started - setup, 1),
        "after_setup_over_budget": round((ended - started - setup) / budget, 3),
        "train_s": round(last.get("train_seconds") or 0.0, 1),
        "eval_s": round(last.get("eval_seconds") or 0.0, 1),
        "eval_over_train": round((last.get("eval_seconds") or 0.0) / max(last.get("train_seconds") or 1e-9, 1e-9), 3),
        "iterations": (last.get("step") or -1) + 1,
        "evaluations": len(rows),
        "psnr_sampled": last.get("psnr_sampled"),
        "psnr_train_sampled": last.get("psnr_train_sampled"),
        "eval_scale": last.get("eval_scale"),
        "evaluated": evaluated,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "wooden_bird_colmap")
    parser.add_argument("--budget", type=float, default=120.0)
    parser.add_argument("--final-eval", choices=["budgeted", "full", "sampled"], default="budgeted")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "eval_cost")
    args = parser.parse_args()
    if not args.data.is_dir():
        parser.error(f"--data {args.data}: no such folder; give a dataset folder (the default is the shared wooden bird, "
                     f"{os.path.relpath(parser.get_default('data'), Path.cwd())})")
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as work:
        row = run(args.data.resolve(), args.budget, args.final_eval, Path(work))
        if row["exit_code"] != 0:
            # A failed run is not a row of the table: say why and keep the table as it was.
            log_tail = (Path(work) / "log.txt").read_text(errors="replace").splitlines()[-20:]
            sys.exit("ns-train exited with code {}; nothing was added to {}. Its last lines:\n{}".format(
                row["exit_code"], args.out / "eval_cost.csv", "\n".join(log_tail)))
    table = args.out / "eval_cost.csv"
    new = not table.exists()
    with open(table, "a", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=COLUMNS)
        if new:
            writer.writeheader()
        writer.writerow(row)
    with open(table, newline="") as handle:
        rows = list(csv.DictReader(handle))
    shown = [c for c in COLUMNS if c != "evaluated"]
    lines = [
        "# ns-train's wait on a CPU: set-up, then training and every evaluation, against the budget",
        "",
        f"command: `python benchmarks/eval_cost.py --data {os.path.relpath(args.data.resolve(), REPO)} --budget {args.budget:g} --final-eval {args.final_eval}` (one row per run)",
        f"machine: {machine_description()} (threads as ns-train sets them: OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')})",
        "",
        markdown_table(rows, shown),
        "",
        "What each run's final evaluation measured (its own words):",
        "",
        *(f"- {r['date']}, {r['data']}, {r['budget_s']} s, {r['final_eval']}: {r['evaluated']}" for r in rows),
        "",
    ]
    (args.out / "eval_cost.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
