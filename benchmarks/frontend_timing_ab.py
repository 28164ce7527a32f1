"""Pose time of the front end against an earlier revision, alternated in one session (issue 37).

    python benchmarks/frontend_timing_ab.py [--before-rev b7cf077] [--rounds 2] [--views 3] [--repeats 3]

Checks out ``--before-rev`` into a temporary git worktree, then runs ``benchmarks/frontend_timing.py``
(poses only, one thread, ``--repeats`` runs per case, the median kept) of that revision and of this
tree in turn, ``--rounds`` times, so that both see the same machine (its speed drifts over a day and
with other work). The order alternates (before first in odd rounds, this tree first in even ones), so
that a drift within a round, or whatever the first run of a round pays, falls on both sides.

The table gives each case's median pose time per round and the ratio this tree / before (the median
over rounds of the per-round ratio). The 3-view target of 4 s is read two ways: this tree's median
time today, and the ratio applied to the before revision's own committed row
(``benchmarks/results/frontend_timing.csv`` as that revision has it, the run that met the target):
what this tree would have taken on the machine as it was then. The machine's pace changes from day to
day by more than the two revisions differ, so the second is the one a change is judged by.

Writes ``benchmarks/results/frontend_timing_ab.csv`` and ``.md``; the worktree is removed afterwards.
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import os
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Dict, List

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from frontend_poses import cpu_model  # noqa: E402
from revisions import revision_worktree  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
TARGET_3_VIEWS = 4.0


def run_timing(tree: Path, data: Path, views: List[int], repeats: int, out: Path) -> List[Dict[str, str]]:
    """``tree``'s ``benchmarks/frontend_timing.py`` run in a fresh process (one BLAS thread): its rows."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    out.parent.mkdir(parents=True, exist_ok=True)
    command = [sys.executable, str(tree / "benchmarks" / "frontend_timing.py"), "--data", str(data), "--repeats", str(repeats),
               "--out", str(out), "--views", *map(str, views)]
    subprocess.run(command, cwd=tree, env=env, check=True, stdout=subprocess.DEVNULL)
    with open(out.with_suffix(".csv"), newline="") as handle:
        return list(csv.DictReader(handle))


def committed_seconds(tree: Path) -> Dict[str, float]:
    """The pose seconds per case in ``tree``'s committed ``frontend_timing.csv`` (empty if it has none)."""
    path = tree / "benchmarks" / "results" / "frontend_timing.csv"
    if not path.is_file():
        return {}
    with open(path, newline="") as handle:
        return {row["case"]: float(row["pose_seconds"]) for row in csv.DictReader(handle) if row.get("pose_seconds")}


def committed_date(tree: Path) -> str:
    """The date line of ``tree``'s committed ``frontend_timing.md`` ("" if none)."""
    path = tree / "benchmarks" / "results" / "frontend_timing.md"
    lines = path.read_text().splitlines() if path.is_file() else []
    return next((line.split(":", 1)[1].strip()[:10] for line in lines if line.startswith("date:")), "")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    parser.add_argument("--before-rev", default="b7cf077")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--views", type=int, nargs="+", default=[3])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=RESULTS / "frontend_timing_ab")
    parser.add_argument("--note", default="", help="what else ran on the machine (written under the command)")
    args = parser.parse_args()
    started = dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")
    data = args.data.resolve()
    times: Dict[str, Dict[str, List[float]]] = {}
    with tempfile.TemporaryDirectory() as tmp, revision_worktree(args.before_rev) as before:
        committed, committed_on = committed_seconds(before), committed_date(before)
        for k in range(args.rounds):
            order = (("before", before), ("after", ROOT))
            for label, tree in order if k % 2 == 0 else order[::-1]:
                rows = run_timing(tree, data, args.views, args.repeats, Path(tmp) / f"{label}-{k}" / "frontend_timing")
                for row in rows:
                    times.setdefault(row["case"], {"before": [], "after": []})[label].append(float(row["pose_seconds"]))
                print(f"round {k + 1} {label}: " + ", ".join(f"{r['case']} {r['pose_seconds']} s" for r in rows), flush=True)
    command = "python benchmarks/frontend_timing_ab.py" + "".join(f" {shlex.quote(a)}" for a in sys.argv[1:])
    header = ["case"] + [f"{label}, round {k + 1}" for k in range(args.rounds) for label in ("before", "after")] + [
        "after / before", f"after <= {TARGET_3_VIEWS:g} s today (3 views, median of rounds)",
        f"before, committed ({committed_on or 'none'})", "after at that pace (committed x ratio)",
        f"<= {TARGET_3_VIEWS:g} s at that pace (3 views)"]
    lines = [f"# Pose time, this tree against {args.before_rev} (issue 37)", "", "```", f"command: {command}",
             f"machine: {cpu_model()}", f"date: {started}", *([f"note: {args.note}"] if args.note else []), "```", "",
             f"Median pose seconds of {args.repeats} runs per case and round (`benchmarks/frontend_timing.py`, poses only, one "
             f"thread); each round runs {args.before_rev} (a temporary git worktree) and this tree, in alternating order, so "
             "both see the same machine. The ratio is the median over rounds of after / before; the last columns apply it to "
             f"{args.before_rev}'s committed row.", "",
             "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    with open(args.out.with_suffix(".csv"), "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        for case, t in times.items():
            ratio = float(np.median(np.array(t["after"]) / np.array(t["before"])))
            three_views = case.split("/")[1].startswith("3")
            met = str(float(np.median(t["after"])) <= TARGET_3_VIEWS) if three_views else ""
            then = committed.get(case)
            projected = None if then is None else then * ratio
            cells = [case] + [f"{t[label][k]:.2f}" for k in range(args.rounds) for label in ("before", "after")] + [
                f"{ratio:.2f}", met, "" if then is None else f"{then:.2f}", "" if projected is None else f"{projected:.2f}",
                str(projected <= TARGET_3_VIEWS) if three_views and projected is not None else ""]
            writer.writerow(cells)
            lines.append("| " + " | ".join(cells) + " |")
    args.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
