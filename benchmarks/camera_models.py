"""Lens distortion used versus ignored on the distorted phone captures: the camera-models table.

    python benchmarks/nvs.py --protocol gt --scenes fox,beer_can --runs sparsepose@300,sparsepose-pinhole@300
    python benchmarks/nvs.py --protocol gt --scenes fox,beer_can --runs nerfacto@300 --final-eval sampled
    python benchmarks/nvs.py --protocol posefree --scenes fox,beer_can --runs sparsepose@300
    python benchmarks/camera_models.py

The first two commands train (one resumable run at a time, ``benchmarks/nvs.py``); this one reads their
``final.json`` files and writes ``benchmarks/results/camera_models/table.md`` and ``table.csv``: per scene,
held-out PSNR / SSIM (all held-out views in full) and PSNR on 8192 sampled held-out pixels of sparsepose with the cameras' lens (``sparsepose``),
with every camera treated as a pinhole (``sparsepose-pinhole``: rays and depth prior alike), nerfacto on
the same cameras with their lens, and sparsepose on the front end's cameras (pose-free protocol).
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

from scenes import SCENES  # noqa: E402

NVS = REPO / "benchmarks" / "results" / "nvs"
OUT = REPO / "benchmarks" / "results" / "camera_models"
ROWS = (
    ("gt", "sparsepose", "sparsepose, lens used"),
    ("gt", "sparsepose-pinhole", "sparsepose, lens ignored (pinhole)"),
    ("gt", "nerfacto", "nerfacto, lens used"),
    ("posefree", "sparsepose", "sparsepose, pose-free (front end's cameras)"),
)
COLUMNS = ("scene", "protocol", "variant", "iterations", "psnr", "ssim", "psnr_refined", "psnr_sampled", "sampled_minus_lens_used",
           "machine", "command")


def read_rows(scenes, budget: int):
    rows = []
    for scene in scenes:
        reference = None
        for protocol, method, label in ROWS:
            path = NVS / protocol / scene / f"{method}_{budget}s" / "final.json"
            if not path.exists():
                print(f"{scene}: no {protocol} {method} run ({path.relative_to(REPO)}); left out")
                continue
            data = json.loads(path.read_text())
            final = data["final"]
            if final.get("status") != "ok":
                print(f"{scene}: {protocol} {method} failed: {final.get('error')}")
                continue
            is_reference = (protocol, method) == ("gt", "sparsepose")
            if is_reference:
                reference = final["psnr_sampled"]
            rows.append({
                "scene": scene, "protocol": protocol, "variant": label, "iterations": final.get("iterations"),
                "psnr": final.get("psnr"), "ssim": final.get("ssim"), "psnr_sampled": final.get("psnr_sampled"),
                "psnr_refined": final.get("psnr_refined"),
                "sampled_minus_lens_used": None if reference is None or is_reference else final["psnr_sampled"] - reference,
                "machine": data.get("machine"), "command": data.get("command"),
            })
    return rows


def main() -> None:
    scenes = ("fox", "beer_can")
    rows = read_rows(scenes, 300)
    OUT.mkdir(parents=True, exist_ok=True)
    with open(OUT / "table.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    lines = ["# Lens distortion used versus ignored (5-minute budget, 3 training views)", ""]
    for scene in scenes:
        lines.append(f"- {scene}: {SCENES[scene].note}")
    lines += ["", "| scene | variant | iterations | PSNR | SSIM | PSNR, test-time refined | PSNR, sampled pixels | vs lens used |",
              "|---|---|---|---|---|---|---|---|"]
    for row in rows:
        delta = "" if row["sampled_minus_lens_used"] is None else f"{row['sampled_minus_lens_used']:+.2f}"
        full = (f"{row['psnr']:.2f} | {row['ssim']:.4f}" if row["psnr"] is not None and row["ssim"] is not None
                else "not run | not run")
        refined = "" if row["psnr_refined"] is None else f"{row['psnr_refined']:.2f}"
        lines.append(f"| {row['scene']} | {row['variant']} | {row['iterations']} | {full} | {refined} | {row['psnr_sampled']:.2f} | {delta} |")
    machines = sorted({row["machine"] for row in rows if row["machine"]})
    commands = list(dict.fromkeys(row["command"] for row in rows if row["command"]))
    lines += ["", "PSNR / SSIM: every held-out view in full at 270x480; PSNR, sampled pixels: the same 8192 held-out "
              "pixels for every run (nerfacto is evaluated on those only: its full-image evaluation takes hours on "
              "this CPU); test-time refined: the pose-free held-out cameras after 100 steps of photometric pose "
              "refinement. Machine: " + "; ".join(machines) + ".",
              "Commands: " + "; ".join(f"`{c}`" for c in commands) + "; then `python benchmarks/camera_models.py`."]
    (OUT / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
