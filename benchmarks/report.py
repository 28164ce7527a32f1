"""Regenerate ``benchmarks/results/report.md`` from the committed benchmark results.

    python benchmarks/report.py

Reads ``benchmarks/results/nvs/{posefree,gt}/<scene>/final.json`` (``benchmarks/nvs.py``), the
front-end pose table ``frontend_poses.csv`` (``benchmarks/frontend_poses.py``), the fern ablation
seed study ``seeds/ablation_fern.json`` and the quality changes tried over seeds (``REMEDIES``, each a
``benchmarks/seeds.py`` JSON); runs nothing.
"""

from __future__ import annotations

import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from sparsepose_method.eval.report import protocol_report  # noqa: E402

RESULTS = REPO / "benchmarks" / "results"
REMEDIES = (
    "free_space/free_space.json", "confident_patches/confident_patches.json", "weak_lm/weak_lm.json",
    "capacity/capacity.json", "capacity/distortion.json", "unseen_smoothness/unseen_smoothness.json",
)
"""Issue 14 item 5's seed studies, in the order they were run."""


def main() -> None:
    poses = RESULTS / "frontend_poses.csv"
    ablation = RESULTS / "seeds" / "ablation_fern.json"
    remedies = [RESULTS / study for study in REMEDIES if (RESULTS / study).exists()]
    report = protocol_report(
        RESULTS / "nvs", poses if poses.exists() else None, ablation if ablation.exists() else None, remedies
    )
    # The seed study predates the standard protocol; say so where its table starts.
    report = report.replace(
        "## Ablations on fern (Tables 5-7 style)\n",
        "## Ablations on fern (Tables 5-7 style)\n\nRun before the standard protocol: 600 iterations, ground-truth "
        "poses, held-out views at 252x189 (`seeds/ablation_fern.md`).\n",
    )
    (RESULTS / "report.md").write_text(report)
    print(report)


if __name__ == "__main__":
    main()
