"""Novel-view synthesis of this tree against an earlier revision, or of two variants, paired by scene and seed.

    python benchmarks/nvs_ab.py --protocol posefree --scenes fern,horns,lego,dtu_scan24,temple --seeds 0,1 \\
        [--before-rev b7cf077] [--run sparsepose@300] [--final-eval sampled] [--name paper_posefree]
    python benchmarks/nvs_ab.py --protocol gt --scenes horns,fern,beer_can --seeds 0,1 --before-rev . \\
        --before-run sparsepose@30000 --after-run sparsepose-weak-lu@30000 --max-iterations 650 --out FOLDER

Checks out ``--before-rev`` into a temporary git worktree (``.``: this tree on both sides, to compare two
variants) and, for each (scene, seed), runs ``benchmarks/nvs.py`` of that revision and of this tree
**at the same time**, each with one BLAS/torch thread, so that both budgets see the same machine (two
runs side by side on two cores, as the committed 5-minute rows were made). Each side can have its own
run (``--before-run`` / ``--after-run``, default ``--run``) and extra ``nvs.py`` arguments
(``--before-args`` / ``--after-args``, e.g. ``--before-args=--fix-exif-focal``); ``--max-iterations`` caps both (with a
budget that cannot run out, the same steps on both sides whatever the machine's load). A pair already
finished under ``--out`` is not run again, so the command resumes where it stopped; a pair whose one
half is missing runs that half alone (the command's output says so).

The table gives, per pair, the steps each side trained, its held-out PSNR on the same sampled pixels
(``psnr_sampled``; the full images too where ``--final-eval full``), both sides' training-view PSNR
(``psnr_train_sampled``, where the revision measured it), and after - before; then the mean difference
per scene and over all pairs. Writes ``<out>/<name>.csv`` and ``.md``; each run's ``final.json`` and
``progress.csv`` stay under ``<out>/<label>/seed<S>/``.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import datetime as dt
import json
import os
import shlex
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Dict, List, Optional

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from frontend_poses import cpu_model  # noqa: E402
from revisions import revision_worktree  # noqa: E402
from sparsepose_method.eval.report import markdown_table  # noqa: E402

LABELS = ("before", "after")
SUMMARY = ["scene", "pairs", "mean", "min", "max"]


def result_path(out: Path, label: str, seed: int, protocol: str, scene: str, run: str) -> Path:
    method, seconds = run.split("@")
    return out / label / f"seed{seed}" / protocol / scene / f"{method}_{float(seconds):g}s" / "final.json"


def side_run(args, label: str) -> str:
    """The METHOD@SECONDS of one side (``--before-run`` / ``--after-run``, else ``--run``)."""
    return getattr(args, f"{label}_run") or args.run


def read_final(path: Path) -> Optional[Dict]:
    """The run's final row, or None where it has not finished well."""
    if not path.exists():
        return None
    final = json.loads(path.read_text())["final"]
    return final if final.get("status") == "ok" else None


def nvs_command(tree: Path, args, scene: str, seed: int, label: str) -> List[str]:
    capped = [] if args.max_iterations is None else ["--max-iterations", str(args.max_iterations)]
    return [sys.executable, str(tree / "benchmarks" / "nvs.py"), "--protocol", args.protocol, "--scenes", scene,
            "--runs", side_run(args, label), "--final-eval", args.final_eval, "--seed", str(seed), *capped,
            *shlex.split(getattr(args, f"{label}_args")), "--out", str(args.out / label / f"seed{seed}")]


def run_pair(trees: Dict[str, Path], args, scene: str, seed: int) -> str:
    """Both revisions' runs of (scene, seed), side by side; which halves ran ("both", "after only", ...)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    todo = [label for label in LABELS
            if read_final(result_path(args.out, label, seed, args.protocol, scene, side_run(args, label))) is None]
    processes = []
    for label in todo:
        log = args.out / "runs" / label / f"seed{seed}" / f"{scene}.log"  # ignored by git: it holds this machine's paths
        log.parent.mkdir(parents=True, exist_ok=True)
        with open(log, "w") as handle:
            processes.append((label, subprocess.Popen(nvs_command(trees[label], args, scene, seed, label),
                                                      cwd=trees[label], env=env, stdout=handle, stderr=subprocess.STDOUT)))
    for label, process in processes:
        if process.wait() != 0:
            print(f"{scene} seed {seed} {label}: nvs.py exited {process.returncode}; see its log", flush=True)
    return "both" if len(todo) == 2 else (f"{todo[0]} only" if todo else "earlier")


def drop_machine_paths(folder: Path) -> None:
    """nvs.py records its ``--out``, an absolute path here, in each run's tables: make it relative to the
    repository (committed results hold no path of this machine)."""
    prefix = f"{ROOT}/"
    for path in folder.rglob("*"):
        if path.suffix in (".json", ".md", ".csv") and "runs" not in path.parts:
            text = path.read_text()
            if prefix in text:
                path.write_text(text.replace(prefix, ""))


def number(final: Optional[Dict], key: str) -> Optional[float]:
    value = None if final is None else final.get(key)
    return None if value in (None, "") else float(value)


def utc_now() -> str:
    """The time now, UTC, to the second (ISO 8601), for the table's header."""
    return dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")


def cell(value: Optional[float], digits: int = 2) -> str:
    return "not run" if value is None else f"{value:.{digits}f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--protocol", choices=["gt", "posefree"], required=True)
    parser.add_argument("--scenes", default="fern,horns,lego,dtu_scan24,temple")
    parser.add_argument("--seeds", default="0,1")
    parser.add_argument("--before-rev", default="b7cf077", help="the revision of the before side ('.': this tree)")
    parser.add_argument("--run", default="sparsepose@300", help="METHOD@SECONDS of both sides")
    parser.add_argument("--before-run", default=None, help="METHOD@SECONDS of the before side (default --run)")
    parser.add_argument("--after-run", default=None, help="METHOD@SECONDS of the after side (default --run)")
    parser.add_argument("--before-args", default="", help="extra nvs.py arguments of the before side")
    parser.add_argument("--after-args", default="", help="extra nvs.py arguments of the after side")
    parser.add_argument("--max-iterations", type=int, default=None, help="nvs.py's cap of the iteration count, both sides")
    parser.add_argument("--final-eval", choices=["full", "sampled"], default="sampled")
    parser.add_argument("--name", default=None, help="table name (default <protocol>)")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "nvs_ab")
    parser.add_argument("--table-only", action="store_true", help="run nothing; tabulate what has finished")
    args = parser.parse_args()
    args.out = args.out.resolve()
    name = args.name or args.protocol
    scenes = [s for s in args.scenes.split(",") if s]
    seeds = [int(s) for s in args.seeds.split(",") if s]
    started = utc_now()
    if not args.table_only:
        with contextlib.nullcontext(ROOT) if args.before_rev == "." else revision_worktree(args.before_rev) as before:
            for scene in scenes:
                for seed in seeds:
                    ran = run_pair({"before": before, "after": ROOT}, args, scene, seed)
                    print(f"{scene} seed {seed}: {ran}", flush=True)

    for label in LABELS:
        if (args.out / label).exists():
            drop_machine_paths(args.out / label)
    header = ["scene", "seed", "steps before", "steps after", "held-out before", "held-out after", "after - before",
              "training views before", "training views after"]
    if args.final_eval == "full":
        header[4:6] = ["held-out sampled before", "held-out sampled after", "full-image PSNR before", "full-image PSNR after"]
    rows, differences = [], {}
    for scene in scenes:
        for seed in seeds:
            finals = {label: read_final(result_path(args.out, label, seed, args.protocol, scene, side_run(args, label)))
                      for label in LABELS}
            held = {label: number(finals[label], "psnr_sampled") for label in LABELS}
            diff = None if None in held.values() else held["after"] - held["before"]
            if diff is not None:
                differences.setdefault(scene, []).append(diff)
            row = [scene, str(seed), cell(number(finals["before"], "iterations"), 0), cell(number(finals["after"], "iterations"), 0),
                   cell(held["before"]), cell(held["after"])]
            if args.final_eval == "full":
                row += [cell(number(finals["before"], "psnr")), cell(number(finals["after"], "psnr"))]
            row += ["not run" if diff is None else f"{diff:+.2f}", cell(number(finals["before"], "psnr_train_sampled")),
                    cell(number(finals["after"], "psnr_train_sampled"))]
            rows.append(row)
    all_diffs = [d for ds in differences.values() for d in ds]
    summary = [[scene, str(len(ds)), f"{statistics.mean(ds):+.2f}", f"{min(ds):+.2f}", f"{max(ds):+.2f}"]
               for scene, ds in differences.items()]
    if all_diffs:
        summary.append(["all", str(len(all_diffs)), f"{statistics.mean(all_diffs):+.2f}", f"{min(all_diffs):+.2f}",
                        f"{max(all_diffs):+.2f}"])
    # The command that makes the table: a --table-only call only collects what it ran.
    command = "python benchmarks/nvs_ab.py" + "".join(f" {shlex.quote(a)}" for a in sys.argv[1:] if a != "--table-only")
    sides = {label: " ".join([side_run(args, label), getattr(args, f"{label}_args")]).strip() for label in LABELS}
    before_name = "this tree" if args.before_rev == "." else args.before_rev
    title = (f"{sides['after']}, {args.protocol}: this tree against {args.before_rev}" if sides["before"] == sides["after"]
             else f"{args.protocol}: {sides['after']} (after) against {sides['before']} of {before_name} (before)")
    lines = [f"# {title}, paired by seed" + ("" if args.max_iterations is None else f", {args.max_iterations} steps at most"),
             "", "```",
             f"command: {command}", f"machine: {cpu_model()}", *([] if args.table_only else [f"started: {started}"]),
             f"tabulated: {utc_now()}", "```", "",
             "Each pair ran side by side, one thread each (a pair with one half left from an earlier call runs that "
             "half alone: this call's output says which). Held-out: PSNR on the same sampled held-out pixels (`psnr_sampled`).", "",
             markdown_table([dict(zip(header, r)) for r in rows], header), "", "Mean of after - before (held-out PSNR, dB) per scene, over its seeds:", "",
             markdown_table([dict(zip(SUMMARY, r)) for r in summary], SUMMARY)]
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / f"{name}.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        writer.writerows(rows)
    (args.out / f"{name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
