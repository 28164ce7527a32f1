"""Variants at an equal training-time budget, over seeds, from `benchmarks/nvs.py` runs: paired table.

    # one run per core; each seed in its own results folder:
    taskset -c 0 python benchmarks/nvs.py --protocol gt --scenes fox --runs sparsepose@300 \\
        --final-eval sampled --seed 1 --out benchmarks/results/nvs_schedule/seed1
    taskset -c 1 python benchmarks/nvs.py --protocol gt --scenes fox --runs sparsepose-stretched@300 \\
        --final-eval sampled --seed 1 --out benchmarks/results/nvs_schedule/seed1
    python benchmarks/budget_variants.py --root benchmarks/results/nvs_schedule [--protocol gt] [--budget 300]

`benchmarks/seeds.py` compares variants at a fixed iteration count; here every run had the same
wall-time budget, so a variant that trains more slowly pays for it in steps, as a user's run would.
Reads ``<root>/seed<N>/<protocol>/<scene>/<method>_<budget>s/final.json``, compares every variant with
``--reference`` on the seeds both ran (sampled-pixel PSNR: the same held-out pixels in every run) and
applies the project's rule for a quality change (:func:`~sparsepose_method.eval.report.remedy_verdicts`:
better on a scene = higher on every paired seed, at least two). Writes ``<root>/table.md`` and
``<root>/runs.csv``.
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import sys
from pathlib import Path
from typing import Dict, List

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from sparsepose_method.eval.report import remedy_verdicts  # noqa: E402


def collect(root: Path, protocol: str, budget: float) -> List[Dict]:
    """One row per finished run: scene, seed, method, psnr (sampled pixels), iterations, status."""
    rows = []
    suffix = f"_{budget:g}s"
    for path in sorted(root.glob(f"seed*/{protocol}/*/*{suffix}/final.json")):
        seed = int(re.fullmatch(r"seed(\d+)", path.parents[3].name).group(1))
        final = json.loads(path.read_text())["final"]
        rows.append({"scene": path.parents[1].name, "seed": seed, "method": path.parent.name[: -len(suffix)],
                     "psnr": final.get("psnr_sampled"), "iterations": final.get("iterations"),
                     "status": final.get("status")})
    return rows


def table(rows: List[Dict], reference: str) -> str:
    lines = [f"| variant | scene | seeds | {reference} PSNR | variant PSNR | Δ (paired mean) | per seed | verdict |",
             "|---|---|---|---|---|---|---|---|"]
    by = {(r["scene"], r["method"], r["seed"]): r for r in rows}
    for verdict in remedy_verdicts(rows, reference):
        for scene, v in verdict["scenes"].items():
            if not v["seeds"]:
                continue
            seeds = sorted(s for (sc, m, s) in by if sc == scene and m == verdict["method"] and (sc, reference, s) in by)
            per_seed = ", ".join(f"{by[(scene, verdict['method'], s)]['psnr'] - by[(scene, reference, s)]['psnr']:+.2f}"
                                 for s in seeds if by[(scene, verdict['method'], s)]['psnr'] is not None
                                 and by[(scene, reference, s)]['psnr'] is not None)
            lines.append(f"| {verdict['method']} | {scene} | {v['seeds']} | {v['reference']:.2f} | {v['variant']:.2f} | "
                         f"{v['delta']:+.2f} | {per_seed} | {v['verdict']} |")
        lines.append(f"| {verdict['method']} | **better on** | | | | | | {', '.join(verdict['better_on']) or 'none'}"
                     f"{' (kept by the rule)' if verdict['kept'] else ''} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", type=Path, required=True)
    parser.add_argument("--protocol", default="gt")
    parser.add_argument("--budget", type=float, default=300.0)
    parser.add_argument("--reference", default="sparsepose")
    args = parser.parse_args()
    rows = collect(args.root, args.protocol, args.budget)
    if not rows:
        raise SystemExit(f"no finished runs under {args.root}/seed*/{args.protocol}/*/*_{args.budget:g}s/")
    with open(args.root / "runs.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=["scene", "seed", "method", "psnr", "iterations", "status"])
        writer.writeheader()
        writer.writerows(sorted(rows, key=lambda r: (r["scene"], r["method"], r["seed"])))
    text = table(rows, args.reference)
    (args.root / "table.md").write_text(
        f"# Variants at {args.budget:g} s of training ({args.protocol} cameras), paired by seed\n\n"
        f"command: `python benchmarks/budget_variants.py --root {args.root.resolve().relative_to(REPO) if args.root.resolve().is_relative_to(REPO) else args.root}"
        f" --protocol {args.protocol} --budget {args.budget:g} --reference {args.reference}`\n\n"
        "PSNR on the same 8192 sampled held-out pixels (`benchmarks/nvs.py --final-eval sampled`); each pair ran "
        "side by side, one per core. Rule: better on a scene = higher on every paired seed (at least two).\n\n"
        + text + "\n")
    print(text)


if __name__ == "__main__":
    main()
