"""Paper-style markdown tables from benchmark outputs, each with the command, machine and date under it.

- novel-view synthesis (the paper's Tables 3/4): PSNR / SSIM / LPIPS per scene and their mean, one row
  per method, from ``sparsepose-bench`` folders (``final.json``);
- camera poses (Tables 1/2): registration, RRA/RTA@5, mAA(30), ATE per scene and method, from
  ``benchmarks/frontend_poses.py``'s CSV;
- ablations (Tables 5-7): each variant's metrics and the difference to the full model, from one
  benchmark folder or as means over seeds from ``benchmarks/seeds.py``'s JSON.

    sparsepose-report --nvs DIR [DIR ...] --poses CSV --ablation DIR|SEEDS.json -o REPORT.md
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence

METRICS = (("psnr", "PSNR ↑"), ("ssim", "SSIM ↑"), ("lpips", "LPIPS ↓"))


def _fmt(value, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    return f"{value:.{digits}f}"


def load_bench(folder: Path) -> Dict:
    """``final.json`` of a ``sparsepose-bench`` output folder, with the scene name (folder name) added."""
    data = json.loads((Path(folder) / "final.json").read_text())
    data["scene"] = Path(folder).name
    return data


def load_seed_study(path: Path, scene: Optional[str] = None) -> Dict:
    """A ``benchmarks/seeds.py`` JSON (one row per scene, seed and method) as a ``load_bench``-like dict
    whose finals are each method's means over its successful seeds (``seeds`` says how many).

    Args:
        path: ``NAME.json`` written by ``benchmarks/seeds.py`` (its ``NAME.md`` holds the command).
        scene: which scene to take (default: the first in the file).
    """
    rows = json.loads(Path(path).read_text())
    scene = scene or rows[0]["scene"]
    finals = []
    for method in dict.fromkeys(r["method"] for r in rows if r["scene"] == scene):
        ok = [r for r in rows if r["scene"] == scene and r["method"] == method and r.get("status") == "ok"]
        mean = {}
        for key in ("psnr", "ssim", "lpips", "train_seconds", "iterations"):
            values = [r[key] for r in ok if isinstance(r.get(key), (int, float)) and not math.isnan(r[key])]
            mean[key] = sum(values) / len(values) if values else None
        if mean["iterations"] is not None:
            mean["iterations"] = round(mean["iterations"])
        finals.append({"method": method, "status": "ok" if ok else "failed", "seeds": len(ok), **mean})
    md = Path(path).with_suffix(".md")
    md_lines = md.read_text().splitlines() if md.exists() else []
    command = next((line.split("`")[1] for line in md_lines if line.startswith("Command:")), "")
    machine = next((line[len("Machine: "):] for line in md_lines if line.startswith("Machine:")), "")
    return {"scene": scene, "finals": finals, "command": command, "machine": machine}


def provenance(runs: Sequence[Dict]) -> List[str]:
    """Command / machine / date lines under a table (one per distinct value)."""
    lines = []
    for key in ("command", "machine", "date"):
        values = list(dict.fromkeys(str(r.get(key, "")) for r in runs if r.get(key)))
        for value in values:
            lines.append(f"{key.capitalize()}: `{value}`" if key == "command" else f"{key.capitalize()}: {value}")
    return lines


UNAVAILABLE = "n/a"
"""A metric the run could not compute (LPIPS without its weights)."""
NOT_RUN = "not run"


def _metric_cell(final: Optional[Dict], metric: str) -> str:
    if not final:
        return NOT_RUN
    if final.get("status") != "ok":
        return "failed"
    value = final.get(metric)
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return UNAVAILABLE if metric.startswith("lpips") else "–"
    return _fmt(value, 2 if metric.startswith("psnr") else 3)


def nvs_table(
    runs: Sequence[Dict],
    methods: Optional[Sequence[str]] = None,
    suffix: str = "",
    scenes: Optional[Sequence[str]] = None,
) -> str:
    """Table 3/4 style: for each scene PSNR/SSIM/LPIPS of every method, and the mean over scenes.

    Args:
        runs: ``load_bench`` dicts, one per scene.
        methods: rows, in order (default: every method found).
        suffix: metric-name suffix, e.g. ``"_refined"`` for the metrics after test-time pose refinement.
        scenes: columns, in order (default: the runs' scenes); a scene without a run is all "not run".

    Convention:
        "not run" where a method has no result for a scene, "failed" where it failed, "n/a" where LPIPS
        was unavailable; a mean is given only when every scene has the value.
    """
    scenes = list(scenes or [r["scene"] for r in runs])
    by_scene = {r["scene"]: {f["method"]: f for f in r["finals"]} for r in runs}
    methods = list(methods or dict.fromkeys(f["method"] for r in runs for f in r["finals"]))
    header = "| method | " + " | ".join(f"{s} {label}" for s in scenes for _, label in METRICS) + " | " + " | ".join(
        f"mean {label}" for _, label in METRICS
    ) + " |"
    lines = [header, "|" + "---|" * (1 + 3 * len(scenes) + 3)]
    for method in methods:
        cells, sums = [], {m: [] for m, _ in METRICS}
        for scene in scenes:
            final = by_scene.get(scene, {}).get(method)
            for metric, _ in METRICS:
                cells.append(_metric_cell(final, metric + suffix))
                value = final.get(metric + suffix) if final and final.get("status") == "ok" else None
                if value is not None and not (isinstance(value, float) and math.isnan(value)):
                    sums[metric].append(value)
        means = [
            _fmt(sum(v) / len(v), 3 if m != "psnr" else 2) if len(v) == len(scenes) else "–" for m, v in sums.items()
        ]
        lines.append(f"| {method} | " + " | ".join(cells) + " | " + " | ".join(means) + " |")
    return "\n".join(lines)


def ablation_table(run: Dict, full: str = "sparsepose") -> str:
    """Tables 5-7 style: every variant's metrics and training time, and its difference to ``full``."""
    finals = {f["method"]: f for f in run["finals"]}
    reference = finals.get(full, {})
    lines = [
        "| variant | PSNR ↑ | Δ PSNR | SSIM ↑ | LPIPS ↓ | training s | iterations | status |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for method, final in finals.items():
        ok = final.get("status") == "ok"
        delta = None
        if ok and reference.get("psnr") is not None and final.get("psnr") is not None:
            delta = final["psnr"] - reference["psnr"]
        lines.append(
            f"| {method} | {_fmt(final.get('psnr')) if ok else '–'} | {'' if delta is None else f'{delta:+.2f}'} | "
            f"{_fmt(final.get('ssim'), 3) if ok else '–'} | {_fmt(final.get('lpips'), 3) if ok else '–'} | "
            f"{_fmt(final.get('train_seconds'), 0) if ok else '–'} | {final.get('iterations', '–')} | {final.get('status', '')} |"
        )
    return "\n".join(lines)


def pose_table(csv_path: Path) -> str:
    """Tables 1/2 style from the front-end benchmark CSV (one row per scene and method)."""
    with open(csv_path, newline="") as handle:
        rows = list(csv.DictReader(line for line in handle if not line.startswith("#")))  # provenance lines
    columns = [c for c in ("scene", "method", "registered", "rra@5", "rta@5", "rra@15", "rta@15", "maa@30", "ate_percent", "pose_seconds") if c in rows[0]]
    return markdown_table(rows, columns, _fmt_cell)


def markdown_table(rows: Sequence[Dict], columns: Sequence[str], cell: Callable[[object], str] = str) -> str:
    """A Markdown table of ``rows`` (dicts) with ``columns`` as its header, each value through ``cell``
    (a missing key is ``""``)."""
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(cell(row.get(c, "")) for c in columns) + " |" for row in rows]
    return "\n".join(lines)


def _fmt_cell(text: str) -> str:
    """A CSV cell for a table: numbers to 3 significant digits, empty as a dash, words as they are."""
    if not text:
        return "–"
    try:
        return f"{float(text):.3g}"
    except ValueError:
        return text


def build_report(nvs: Sequence[Path] = (), poses: Optional[Path] = None, ablation: Optional[Path] = None) -> str:
    sections = ["# sparsepose results", ""]
    if nvs:
        runs = [load_bench(folder) for folder in nvs]
        sections += ["## Novel-view synthesis (Tables 3/4 style)", "", nvs_table(runs), ""]
        sections += provenance(runs) + [""]
    if poses is not None:
        sections += ["## Camera poses, 3 views (Tables 1/2 style)", "", pose_table(poses), ""]
        md = Path(poses).with_suffix(".md")
        if md.exists():
            head = [line for line in md.read_text().splitlines() if line.startswith(("command", "machine", "date"))]
            sections += [line.replace("command:", "Command:").replace("machine:", "Machine:").replace("date:", "Date:") for line in head] + [""]
    if ablation is not None:
        study = Path(ablation).suffix == ".json"
        run = load_seed_study(ablation) if study else load_bench(ablation)
        sections += [f"## Ablations on {run['scene']} (Tables 5-7 style)", "", ablation_table(run), ""]
        if study:
            seeds = sorted({f["seeds"] for f in run["finals"]})
            sections += [f"Each row is the mean over its seeds ({' or '.join(map(str, seeds))} per variant; per-seed values in "
                         f"{Path(ablation).with_suffix('.md').name}).", ""]
        sections += provenance([run]) + [""]
    return "\n".join(sections)


def paired_differences(values: Dict[int, Optional[float]], reference: Dict[int, Optional[float]]) -> Dict[int, float]:
    """``values[s] - reference[s]`` per seed ``s`` that both ran (None = a failed run), in seed order."""
    return {s: values[s] - reference[s] for s in sorted(values) if values[s] is not None and reference.get(s) is not None}


def remedy_verdicts(rows: Sequence[Dict], reference: str = "sparsepose") -> List[Dict]:
    """Issue 14's rule for a quality change, from ``benchmarks/seeds.py`` rows: a variant is better on a
    scene when it beats ``reference`` on every seed both ran (at least two), and is kept when it is
    better on at least two scenes.

    Returns:
        One dict per variant: ``method``, ``scenes`` (per scene: ``seeds`` paired, ``reference`` and
        ``variant`` mean PSNR, ``delta`` mean paired difference, ``wins`` seeds higher, ``better`` and
        ``verdict``, the table's words for it),
        ``better_on`` (scene names) and ``kept``.

    Convention:
        Failed runs (``status`` other than ``ok``) and seeds only one side ran are left out; a scene with
        fewer than two paired seeds is never "better" (and is "not better" once one paired seed is lower).
    """
    def psnr_by_seed(scene: str, method: str) -> Dict[int, Optional[float]]:
        return {r["seed"]: r.get("psnr") if r.get("status") == "ok" else None
                for r in rows if r["scene"] == scene and r["method"] == method}

    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    verdicts = []
    for method in dict.fromkeys(r["method"] for r in rows if r["method"] != reference):
        per_scene = {}
        for scene in scenes:
            ours, theirs = psnr_by_seed(scene, method), psnr_by_seed(scene, reference)
            deltas = paired_differences(ours, theirs)
            n = len(deltas)
            wins = sum(d > 0 for d in deltas.values())
            better = n >= 2 and wins == n
            per_scene[scene] = {
                "seeds": n,
                "reference": sum(theirs[s] for s in deltas) / n if n else None,
                "variant": sum(ours[s] for s in deltas) / n if n else None,
                "delta": sum(deltas.values()) / n if n else None,
                "wins": wins,
                "better": better,
                # One lower seed decides "not better", however many more would run.
                "verdict": NOT_RUN if n == 0 else "better" if better else "not better" if wins < n else "one seed: too few",
            }
        better_on = [scene for scene, v in per_scene.items() if v["better"]]
        verdicts.append({"method": method, "scenes": per_scene, "better_on": better_on, "kept": len(better_on) >= 2})
    return verdicts


def remedy_table(path: Path, reference: str = "sparsepose") -> str:
    """Each variant of a ``benchmarks/seeds.py`` study against ``reference``, scene by scene, with the
    verdict of :func:`remedy_verdicts` and the study's command and machine."""
    rows = json.loads(Path(path).read_text())
    lines = [
        f"| variant | scene | seeds | {reference} PSNR | variant PSNR | Δ (paired mean) | seeds higher | verdict |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for verdict in remedy_verdicts(rows, reference):
        for scene, v in verdict["scenes"].items():
            delta = "–" if v["delta"] is None else f"{v['delta']:+.2f}"
            lines.append(
                f"| {verdict['method']} | {scene} | {v['seeds']} | {_fmt(v['reference'])} | {_fmt(v['variant'])} | "
                f"{delta} | {v['wins']}/{v['seeds']} | {v['verdict']} |"
            )
        kept = "kept" if verdict["kept"] else "not kept"
        lines.append(f"| **{verdict['method']}** | **better on {len(verdict['better_on'])} scene(s)** | | | | | | **{kept}** |")
    study = load_seed_study(path)
    lines += ["", f"Per-seed values: {Path(path).with_suffix('.md').name}.", *provenance([study])]
    return "\n".join(lines)


STANDARD_SCENES = ("fern", "horns", "lego", "dtu_scan24", "temple")
RUN_ORDER = ("sparsepose 5 min", "sparsepose 20 min", "nerfacto 5 min", "depth-nerfacto 5 min")

PUBLISHED = """These come from other papers, on their own scene sets (all 8 LLFF scenes, the 15 DTU test scans, the
8 Blender scenes), resolutions, training lengths and hardware (GPUs); they are context, not a comparison
under equal conditions, and none of them was measured here.

| method | setting (as published) | PSNR ↑ | SSIM ↑ | LPIPS ↓ |
|---|---|---|---|---|
| SparsePose-NeRF (the paper, Table 7) | LLFF, 3 views, pose-free, 4.5 h on an RTX 4090 | 21.36 | – | – |
| SparsePose-NeRF (the paper, Table 7) | Blender, 3 views, pose-free | 24.47 | 0.832 | 0.162 |
| SparsePose-NeRF (the paper, Table 7) | DTU, 3 views, pose-free | 21.63 | – | – |
| FreeNeRF | LLFF mean, 3 views, ground-truth poses | 19.63 | 0.612 | 0.308 |
"""


def sampled_psnr_table(runs: Sequence[Dict], methods: Sequence[str], scenes: Sequence[str]) -> str:
    """PSNR of every run on the same sampled held-out pixels (``psnr_sampled``, the last evaluation of
    each run), method by scene: the comparison that includes runs evaluated on those pixels only.

    Convention: "not run" / "failed" as in :func:`nvs_table`; "–" where a run has no sampled PSNR.
    """
    by_scene = {r["scene"]: {f["method"]: f for f in r["finals"]} for r in runs}
    lines = ["| method | " + " | ".join(scenes) + " |", "|" + "---|" * (1 + len(scenes))]
    for method in methods:
        cells = [_metric_cell(by_scene.get(scene, {}).get(method), "psnr_sampled") for scene in scenes]
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


EARLIER_POSEFREE = "posefree_centres"
"""Folder of the pose-free runs made with the earlier placement of the held-out cameras."""


def load_protocol(root: Path, protocol: str, scenes: Sequence[str] = STANDARD_SCENES) -> List[Dict]:
    """``load_bench`` dicts of ``root/<protocol>/<scene>/`` (benchmarks/nvs.py's layout), scenes that ran."""
    folder = Path(root) / protocol
    return [load_bench(folder / scene) for scene in scenes if (folder / scene / "final.json").exists()]


PHONE_SCENES = ("fox", "beer_can", "wooden_bird")
"""Issue 28's phone captures around an object in a room (``benchmarks/scenes.py``), reported apart from the
five paper scenes."""
SAMPLED_MARK = "ˢ"
"""After a PSNR measured on the sampled held-out pixels only (the run had no full evaluation)."""


def _psnr_or_sampled(final: Optional[Dict], suffix: str = "") -> str:
    """Full-image PSNR, else the sampled-pixel PSNR marked with :data:`SAMPLED_MARK`, else as
    :func:`_metric_cell`."""
    cell = _metric_cell(final, "psnr" + suffix)
    if cell == "–" and final and final.get("psnr_sampled" + suffix) is not None:
        return _fmt(final["psnr_sampled" + suffix]) + SAMPLED_MARK
    return cell


def phone_methods(runs: Sequence[Dict], methods: Sequence[str] = RUN_ORDER) -> List[str]:
    """``methods`` in order, then every other method (benchmark variants) the runs have, sorted."""
    found = {f["method"] for r in runs for f in r["finals"]}
    return list(methods) + sorted(found - set(methods))


def phone_table(runs: Sequence[Dict], methods: Sequence[str], scenes: Sequence[str], refined: bool = False) -> str:
    """One row per scene and method that ran: PSNR (full images, else the sampled pixels, marked), SSIM,
    PSNR on the same sampled held-out pixels every run has (the equal-pixel comparison), with ``refined``
    (pose-free) the PSNR after test-time pose refinement, and the iterations the budget gave. The
    standard runs (``RUN_ORDER``) get a row on every scene, "not run" where missing; other methods (benchmark
    variants) only where they ran. Conventions as in :func:`nvs_table`."""
    by_scene = {r["scene"]: {f["method"]: f for f in r["finals"]} for r in runs}
    columns = ["PSNR ↑", "SSIM ↑", "sampled PSNR ↑"] + (["refined PSNR ↑"] if refined else []) + ["iterations"]
    lines = ["| scene | method | " + " | ".join(columns) + " |", "|" + "---|" * (2 + len(columns))]
    for scene in scenes:
        for method in [m for m in methods if m in RUN_ORDER or m in by_scene.get(scene, {})]:
            final = by_scene.get(scene, {}).get(method)
            if final is None:
                lines.append(f"| {scene} | {method} | " + " | ".join([NOT_RUN] * len(columns)) + " |")
                continue
            cells = [_psnr_or_sampled(final), _metric_cell(final, "ssim"), _metric_cell(final, "psnr_sampled")]
            if refined:
                cells.append(_psnr_or_sampled(final, "_refined"))
            cells.append(str(final.get("iterations") or "–"))
            lines.append(f"| {scene} | {method} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def phone_goals_table(gt: Sequence[Dict], posefree: Sequence[Dict], scenes: Sequence[str] = PHONE_SCENES) -> str:
    """Issue 28's goals at 5 minutes, scene by scene: ground-truth PSNR >= 20 dB, >= 3 dB above nerfacto
    (full images, else the same sampled pixels), pose-free (as trained and after test-time pose refinement)
    within 1.5 dB of the ground-truth row."""
    def finals(runs):
        return {r["scene"]: {f["method"]: f for f in r["finals"] if f.get("status") == "ok"} for r in runs}

    gt_runs, pf_runs = finals(gt), finals(posefree)
    lines = ["| goal | scene | measured | goal | status |", "|---|---|---|---|---|"]

    def row(goal: str, scene: str, value: Optional[float], target: float, signed: bool, basis: str = "") -> None:
        if value is None:
            lines.append(f"| {goal} | {scene} | {NOT_RUN} | ≥ {target:g} dB | {NOT_RUN} |")
            return
        status = "met" if value >= target else f"missed by {target - value:.2f} dB"
        lines.append(f"| {goal} | {scene} | {value:{'+' if signed else ''}.2f} dB{basis} | ≥ {target:g} dB | {status} |")

    ours = "sparsepose 5 min"
    for scene in scenes:
        gt_ours = gt_runs.get(scene, {}).get(ours, {})
        row("PSNR, ground-truth cameras, 5 min", scene, gt_ours.get("psnr"), 20.0, signed=False)
        gap, basis = equal_time_gap(gt_ours, gt_runs.get(scene, {}).get("nerfacto 5 min", {}))
        row("sparsepose minus nerfacto, ground-truth cameras, 5 min", scene, gap, 3.0, signed=True, basis=basis)
        pf_ours = pf_runs.get(scene, {}).get(ours, {})
        for key, when in (("psnr", "as trained"), ("psnr_refined", "after test-time pose refinement")):
            both = pf_ours.get(key) is not None and gt_ours.get("psnr") is not None
            row(f"pose-free ({when}) minus ground-truth cameras, 5 min", scene,
                pf_ours[key] - gt_ours["psnr"] if both else None, -1.5, signed=True)
    return "\n".join(lines)


def equal_time_gap(ours: Dict, other: Dict) -> tuple:
    """``(PSNR of ours minus other, how it was measured)``: on every held-out pixel where both runs
    were evaluated in full, else on the same sampled held-out pixels (``psnr_sampled``; the benchmark's
    ``--final-eval sampled`` for baselines whose full evaluation takes hours on a CPU), else ``(None, "")``."""
    if ours.get("psnr") is not None and other.get("psnr") is not None:
        return ours["psnr"] - other["psnr"], ""
    if ours.get("psnr_sampled") is not None and other.get("psnr_sampled") is not None:
        pixels = other.get("sampled_pixels") or ours.get("sampled_pixels")
        return ours["psnr_sampled"] - other["psnr_sampled"], f" (on {pixels or 'the same'} sampled held-out pixels)"
    return None, ""


def goals_table(posefree: Sequence[Dict]) -> str:
    """Issue 14's goals, scene by scene: measured value, the goal, met or by how much it is missed."""
    by_scene = {r["scene"]: {f["method"]: f for f in r["finals"] if f.get("status") == "ok"} for r in posefree}
    lines = ["| goal | scene | measured | goal | status |", "|---|---|---|---|---|"]

    def row(goal: str, scene: str, value: Optional[float], target: float, signed: bool, basis: str = "") -> None:
        if value is None:
            lines.append(f"| {goal} | {scene} | {NOT_RUN} | ≥ {target:g} dB | {NOT_RUN} |")
            return
        status = "met" if value >= target else f"missed by {target - value:.2f} dB"
        lines.append(f"| {goal} | {scene} | {value:{'+' if signed else ''}.2f} dB{basis} | ≥ {target:g} dB | {status} |")

    for scene in ("fern", "horns"):
        run = by_scene.get(scene, {}).get("sparsepose 20 min", {})
        row("PSNR, pose-free, 20 min", scene, run.get("psnr"), 21.0, signed=False)
        row("PSNR, pose-free, 20 min, after test-time pose refinement", scene, run.get("psnr_refined"), 21.0, signed=False)
    for scene in STANDARD_SCENES:
        runs = by_scene.get(scene, {})
        ours = runs.get("sparsepose 5 min", {})
        for baseline, margin in (("nerfacto 5 min", 3.0), ("depth-nerfacto 5 min", 1.5)):
            gap, basis = equal_time_gap(ours, runs.get(baseline, {}))
            row(f"sparsepose 5 min minus {baseline}, pose-free", scene, gap, margin, signed=True, basis=basis)
    return "\n".join(lines)


def protocol_report(
    root: Path, poses: Optional[Path] = None, ablation: Optional[Path] = None, remedies: Sequence[Path] = ()
) -> str:
    """The report of benchmarks/nvs.py's results under ``root``: pose-free (as trained and after test-time
    pose refinement) and ground-truth-pose tables on the five scenes, the goals, issue 28's phone captures
    (``PHONE_SCENES``, both protocols, in their own section), poses, ablations, the
    quality changes tried (``remedies``: ``benchmarks/seeds.py`` JSONs, one section each, in order) and the
    published figures apart."""
    posefree, gt = load_protocol(root, "posefree"), load_protocol(root, "gt")
    earlier = load_protocol(root, EARLIER_POSEFREE)
    placement = Path(root) / "posefree" / "alignment.md"
    sections = [
        "# sparsepose results",
        "",
        "Novel-view synthesis on the shared scenes' standard 3-view splits, every held-out view at the standard",
        "size (LLFF 504x378, Blender 400x400 on all 25 test views, DTU 384x384 and the temple 640x480 as shared);",
        "each run trains for a wall-time budget (`--pipeline.time-budget-s`; the baselines' learning-rate",
        "schedules span the same budget). Cells: \"not run\" = no result yet, \"–\" = not evaluated on full",
        "images (the baselines' sampled-pixel evaluations are in their own table), \"n/a\" = LPIPS unavailable (its",
        "AlexNet weights were not on this offline machine). Per-scene tables, progress CSVs and PSNR-vs-time",
        "plots: `nvs/<protocol>/<scene>/`.",
        "",
        "## Pose-free (the paper's protocol), as trained",
        "",
        "Training poses from the front end; each held-out ground-truth camera is mapped into the model's frame",
        "by the Sim(3) that aligns the estimated training cameras to their ground truth (rotation from the",
        "cameras' orientations, scale and translation from their centres: `camera_sim3`), and rendered with",
        "the focal length the front end estimated for the training views (the model's calibration; the",
        "dataset's intrinsics otherwise). What this placement changes on the same checkpoints is in",
        "\"Pose-free: where the held-out cameras are placed\" below.",
        "",
        nvs_table(posefree, RUN_ORDER, scenes=STANDARD_SCENES),
        "",
        "## Pose-free, after test-time pose refinement (100 steps per run, model frozen)",
        "",
        "Only sparsepose's datamanager has the refinement; the baselines' rows stay \"not run\".",
        "",
        nvs_table(posefree, RUN_ORDER, suffix="_refined", scenes=STANDARD_SCENES),
        "",
        "## Pose-free, PSNR on the same sampled held-out pixels",
        "",
        "Each run's last evaluation on the same 8192 held-out pixels (drawn with one seed over the test views).",
        "The baselines' full-image evaluation takes hours on this CPU (nerfacto renders about 350 rays/s), so",
        "where it was not run (`benchmarks/nvs.py --final-eval sampled`) this is the equal-time comparison the",
        "goals below use; it has no SSIM or LPIPS.",
        "",
        sampled_psnr_table(posefree, RUN_ORDER, STANDARD_SCENES),
        "",
    ]
    if placement.exists():
        sections += ["## Pose-free: where the held-out cameras are placed", "",
                     placement.read_text().split("\n", 2)[2].strip(), ""]
    if earlier:
        sections += [
            "## Pose-free, earlier placement (centre-only Sim(3), the dataset's focal), PSNR on the sampled pixels", "",
            f"Runs of 2026-12-15 kept in `nvs/{EARLIER_POSEFREE}/`, before the placement above. Their front end was",
            "that day's: on fern its focal differed from today's (see the placement notes), so these rows are",
            "not the same models as the rows above, only the earlier protocol's figures.", "",
            sampled_psnr_table(earlier, RUN_ORDER, STANDARD_SCENES), "",
        ]
    sections += [
        "## Ground-truth poses",
        "",
        nvs_table(gt, RUN_ORDER, scenes=STANDARD_SCENES),
        "",
        "## Ground-truth poses, PSNR on the same sampled held-out pixels",
        "",
        "As for the pose-free runs above: where a baseline's full-image evaluation was not run.",
        "",
        sampled_psnr_table(gt, RUN_ORDER, STANDARD_SCENES),
        "",
        "## Goals (issue 14), scene by scene",
        "",
        goals_table(posefree),
        "",
    ]
    sections += provenance(posefree + gt) + [""]
    phone_gt, phone_posefree = load_protocol(root, "gt", PHONE_SCENES), load_protocol(root, "posefree", PHONE_SCENES)
    if phone_gt or phone_posefree:
        sections += [
            "## Phone captures around an object in a room (issue 28)",
            "",
            "Fox, beer can and wooden bird (`benchmarks/scenes.py`: 3 training views about 25-50° apart, 4 held-out",
            "views between and just beyond them, 270x480 / 272x480), apart from the five paper scenes above. PSNR is on",
            "full held-out images where the run was evaluated on them, else on the 8192 sampled held-out pixels (marked",
            f"{SAMPLED_MARK}: the baselines' `--final-eval sampled`, their full evaluation taking hours on this CPU); the",
            "sampled-PSNR column is every run on the same pixels. Per scene: PSNR-vs-time plot",
            "`nvs/<protocol>/<scene>/psnr_vs_time.png`, rendered held-out frames `held_out_frames.png`.",
            "",
            "### Ground-truth cameras",
            "",
            phone_table(phone_gt, phone_methods(phone_gt), PHONE_SCENES),
            "",
            "### Pose-free (front end's cameras; refined: after 100 steps of test-time pose refinement)",
            "",
            phone_table(phone_posefree, phone_methods(phone_posefree), PHONE_SCENES, refined=True),
            "",
            "### Goals (issue 28), scene by scene",
            "",
            phone_goals_table(phone_gt, phone_posefree),
            "",
        ]
        sections += provenance(phone_posefree + phone_gt) + [""]
    if poses is not None or ablation is not None:
        rest = build_report(poses=poses, ablation=ablation).split("\n", 2)[2]  # without its title
        sections += [rest]
    for study in remedies:
        sections += [
            f"## Quality change tried: {Path(study).stem} (issue 14 item 5)", "",
            "Kept only when better on at least two scenes over repeated seeds (better on a scene: higher on every",
            "seed both variants ran).", "", remedy_table(study), "",
        ]
    sections += ["## Published figures (not measured here)", "", PUBLISHED]
    return "\n".join(sections)


def report_entrypoint(argv: Optional[List[str]] = None) -> int:
    """Console script ``sparsepose-report``."""
    parser = argparse.ArgumentParser(prog="sparsepose-report", description=__doc__.split("\n\n")[0])
    parser.add_argument("--nvs", type=Path, nargs="*", default=[], help="sparsepose-bench output folders, one per scene")
    parser.add_argument("--poses", type=Path, default=None, help="benchmarks/results/frontend_poses.csv")
    parser.add_argument("--ablation", type=Path, default=None,
                        help="a sparsepose-bench folder with the ablation variants, or a benchmarks/seeds.py JSON (means over seeds)")
    parser.add_argument("-o", "--output", type=Path, required=True)
    args = parser.parse_args(argv)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(build_report(args.nvs, args.poses, args.ablation))
    print(args.output.read_text())
    return 0
