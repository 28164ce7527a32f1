"""Calibration set of the front end's verdict: is "reliable" said only when the cameras are right?

    python benchmarks/frontend_calibration.py [--data ../shared/data] [--only SUBSTRING] [--fresh]

Cases come from every shared scene (``sparsepose_method.eval.splits``: the five paper scenes and the
three phone captures) and from variants made of them on the fly in a temporary folder (nothing under
``--data`` is written):

- view sets: the standard 3-view split, other 3-view sets at a short and a wide baseline, 4 and 6
  spread-out views;
- photos cropped (centre square; 75% of the longer side, off centre) and resized to half; the phone
  captures' and DTU's frames also resized to 720 px on the longer side (a common download and export
  size; between 512 and 800 px SIFT upsamples them), every view set;
- EXIF as a camera writes it (``FocalLengthIn35mmFilm`` from the reference focal, rounded to a whole
  millimetre as cameras do, and ``PixelX/YDimension``) on scenes that have none, then stripped, kept
  stale after a crop, rewritten by an editor after a crop (``PixelX/YDimension`` = the crop), or
  kept after a resize; horns' own iPhone EXIF the same ways;
- wrong on purpose: views of two different scenes, and a focal given 20% off and held fixed.

For each case the classical backend's cameras (poses only, :func:`~sparsepose_method.frontend.api.estimate_poses`)
are compared with the reference: **accurate** = every view placed, RRA@5 and RTA@5 100%, focal within
5% (cases wrong on purpose are never accurate). The verdict is ``reliable``, ``unreliable`` or ``error``
(the front end refused with a message). The stated focal interval (``focal +-x%``) is checked for
containing the reference focal. Each case's row is appended to the CSV as it finishes and a finished
case is skipped when the command runs again (``--fresh`` starts over); the Markdown table is
rewritten from the CSV at the end.

Writes ``benchmarks/results/frontend_calibration.csv`` and ``.md``.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import datetime as dt
import math
import shlex
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from frontend_poses import cpu_model  # noqa: E402
from sparsepose_method.cameras import PosedViews  # noqa: E402
from sparsepose_method.eval.pose_metrics import pose_metrics  # noqa: E402
from sparsepose_method.eval.splits import all_views, standard_split  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
FULL_FRAME_DIAGONAL_MM = math.hypot(36.0, 24.0)


# ------------------------------------------------------------------------------------------- cases


@dataclass
class Case:
    """One photo set to run: ``views`` name the reference views; ``edit`` how the photos are changed."""

    name: str
    scene: str
    views: Tuple[str, ...]
    edit: str = "none"
    """``none``, ``crop-square`` (centred), ``crop-band`` (75% of the longer side, off centre), ``resize-half``,
    ``resize-720`` (720 px on the longer side)."""
    exif: str = "as-is"
    """``as-is`` (the files' own), ``strip``, ``synthetic`` (a camera's EXIF from the reference focal,
    written before the edit, so it is stale after a crop and kept after a resize), ``rewritten`` (as
    ``synthetic`` or the file's own, with ``PixelX/YDimension`` set to the edited size, as some editors do)."""
    other_scene: Optional[Tuple[str, Tuple[str, ...]]] = None
    """Views of a second scene mixed in (wrong on purpose)."""
    focal_factor: Optional[float] = None
    """Give the reference focal times this with ``--fix-focal`` (wrong on purpose when != 1)."""
    notes: str = ""
    tags: List[str] = field(default_factory=list)

    @property
    def wrong_on_purpose(self) -> bool:
        return self.other_scene is not None or (self.focal_factor is not None and abs(self.focal_factor - 1) > 0.05)


def _names(views: PosedViews, indices: Sequence[int]) -> Tuple[str, ...]:
    return tuple(views.names[i] for i in indices)


def view_sets(scene: str, data: Path) -> Dict[str, Tuple[str, ...]]:
    """Named view sets of ``scene``: ``standard`` and, by index along the capture (not tuned on),
    ``short`` (neighbours about a third of the standard step apart), ``wide`` (about 1.5x the standard
    step), ``four`` and ``six`` (spread over the standard span and a little beyond)."""
    views = all_views(scene, data)
    std = standard_split(scene, data).names
    idx = [views.names.index(n) for n in std]
    n = len(views)
    out = {"standard": tuple(std)}
    if scene == "lego":  # Blender's train views are in random order: other seeds of evenly spaced indices
        out.update(short=_names(views, [0, 33, 66]), wide=_names(views, [10, 45, 80]),
                   four=_names(views, [5, 30, 55, 80]), six=_names(views, [3, 20, 37, 54, 71, 88]))
        return out
    lo, hi = min(idx), max(idx)
    step = max((hi - lo) // 2, 1)
    centre = idx[1] if len(idx) == 3 else (lo + hi) // 2
    short = max(step // 3, 1)
    out["short"] = _names(views, [min(max(centre + k * short, 0), n - 1) for k in (-1, 0, 1)])
    wide = max(int(round(step * 1.5)), step + 1)
    out["wide"] = _names(views, sorted({min(max(centre + k * wide, 0), n - 1) for k in (-1, 0, 1)}))
    span_lo, span_hi = max(lo - step // 4, 0), min(hi + step // 4, n - 1)
    out["four"] = _names(views, sorted({int(round(x)) for x in np.linspace(span_lo, span_hi, 4)}))
    out["six"] = _names(views, sorted({int(round(x)) for x in np.linspace(span_lo, span_hi, 6)}))
    return out


SCENES = ("fern", "horns", "lego", "dtu_scan24", "temple", "fox", "beer_can", "wooden_bird")


def build_cases(data: Path) -> List[Case]:
    cases: List[Case] = []
    sets = {scene: view_sets(scene, data) for scene in SCENES}
    for scene in SCENES:
        for set_name, names in sets[scene].items():
            if len(set(names)) < 3:
                continue
            cases.append(Case(f"{scene}/{set_name}", scene, names, tags=["views"]))
        std = sets[scene]["standard"]
        cases.append(Case(f"{scene}/crop-square", scene, std, "crop-square", tags=["crop"]))
        cases.append(Case(f"{scene}/crop-band", scene, std, "crop-band", tags=["crop"]))
        cases.append(Case(f"{scene}/resize-half", scene, std, "resize-half", tags=["resize"]))
    for scene in ("dtu_scan24", "fox", "beer_can", "wooden_bird"):
        for set_name, names in sets[scene].items():
            if len(set(names)) >= 3:
                cases.append(Case(f"{scene}/{set_name}-720", scene, names, "resize-720", tags=["resize", "views"]))
    # EXIF: a camera's tags on scenes that have none (lego and temple are renders / a lab rig: no camera EXIF).
    for scene in ("fern", "dtu_scan24", "fox", "beer_can", "wooden_bird"):
        std = sets[scene]["standard"]
        cases.append(Case(f"{scene}/exif", scene, std, exif="synthetic", tags=["exif"]))
        cases.append(Case(f"{scene}/exif-crop-square-stale", scene, std, "crop-square", "synthetic", tags=["exif", "crop"]))
        cases.append(Case(f"{scene}/exif-crop-band-stale", scene, std, "crop-band", "synthetic", tags=["exif", "crop"]))
        cases.append(Case(f"{scene}/exif-resize-half", scene, std, "resize-half", "synthetic", tags=["exif", "resize"]))
    for scene in ("fern", "fox", "wooden_bird"):
        std = sets[scene]["standard"]
        cases.append(Case(f"{scene}/exif-crop-square-rewritten", scene, std, "crop-square", "rewritten", tags=["exif", "crop"]))
    std = sets["horns"]["standard"]
    cases.append(Case("horns/exif-strip", "horns", std, exif="strip", tags=["exif"]))
    cases.append(Case("horns/exif-crop-band-rewritten", "horns", std, "crop-band", "rewritten", tags=["exif", "crop"]))
    cases.append(Case("horns/exif-crop-square-rewritten", "horns", std, "crop-square", "rewritten", tags=["exif", "crop"]))
    cases.append(Case("horns/six-crop-square", "horns", sets["horns"]["six"], "crop-square", tags=["crop", "views"]))
    cases.append(Case("fox/six-crop-square", "fox", sets["fox"]["six"], "crop-square", tags=["crop", "views"]))
    # Wrong on purpose.
    for scene, other in (("fern", "horns"), ("fox", "wooden_bird"), ("beer_can", "fox")):
        mine = sets[scene]["standard"][:2]
        cases.append(Case(f"{scene}/mixed-with-{other}", scene, mine, other_scene=(other, sets[other]["standard"][:1]),
                          tags=["wrong"]))
    for scene in ("fern", "horns", "fox", "wooden_bird"):
        std = sets[scene]["standard"]
        cases.append(Case(f"{scene}/focal-0.8-fixed", scene, std, focal_factor=0.8, tags=["wrong"]))
        cases.append(Case(f"{scene}/focal-1.25-fixed", scene, std, focal_factor=1.25, tags=["wrong"]))
    cases.append(Case("horns/focal-true-fixed", "horns", sets["horns"]["standard"], focal_factor=1.0, tags=["given"]))
    cases.append(Case("dtu_scan24/focal-true-fixed", "dtu_scan24", sets["dtu_scan24"]["standard"], focal_factor=1.0,
                      tags=["given"]))
    return cases


# ------------------------------------------------------------------------------------------ photos


def crop_box(size: Tuple[int, int], edit: str) -> Tuple[int, int, int, int]:
    """``(left, top, right, bottom)`` of the kept part of a ``(w, h)`` photo for ``edit``."""
    w, h = size
    if edit == "crop-square":
        side = min(w, h)
        return (w - side) // 2, (h - side) // 2, (w - side) // 2 + side, (h - side) // 2 + side
    if edit == "crop-band":  # 75% of the longer side, off centre (a quarter of the spare length from the start): a new aspect ratio
        if w >= h:
            keep = int(round(0.75 * w))
            left = (w - keep) // 4
            return left, 0, left + keep, h
        keep = int(round(0.75 * h))
        top = (h - keep) // 4
        return 0, top, w, top + keep
    return 0, 0, w, h


def camera_exif(focal_px: float, frame_size: Tuple[int, int]):
    """EXIF a camera would write for a photo of ``frame_size`` at ``focal_px``: the 35 mm equivalent
    rounded to a whole millimetre, and ``PixelX/YDimension``."""
    from PIL import Image

    exif = Image.Exif()
    exif[0x0110] = "SyntheticCam"
    ifd = exif.get_ifd(0x8769)
    ifd[0xA405] = int(round(focal_px / math.hypot(*frame_size) * FULL_FRAME_DIAGONAL_MM))
    ifd[0xA002], ifd[0xA003] = int(frame_size[0]), int(frame_size[1])
    return exif


def make_photos(case: Case, gt: PosedViews, folder: Path, prefix: str = "") -> Tuple[List[Path], np.ndarray]:
    """Write the case's photos into ``folder`` (same format as the originals, ``prefix`` before the
    names); returns their paths and the reference intrinsics ``(N, 3, 3)`` of the written photos."""
    from PIL import Image

    paths, intrinsics = [], []
    for k, path in enumerate(gt.image_paths):
        image = Image.open(path)
        image.load()
        size = image.size
        K = gt.intrinsics[k].copy()
        own = image.getexif()
        has_own = bool(own.get_ifd(0x8769))
        if case.exif == "strip":
            exif = None
        elif case.exif == "as-is":
            exif = own if has_own else None
        else:
            exif = own if has_own else camera_exif(float(K[0, 0]), size)
        if case.edit.startswith("crop"):
            box = crop_box(size, case.edit)
            image = image.crop(box)
            K[0, 2] -= box[0]
            K[1, 2] -= box[1]
        elif case.edit.startswith("resize"):
            if case.edit == "resize-half":
                new = (size[0] // 2, size[1] // 2)
            else:
                new = (int(round(size[0] * 720 / max(size))), int(round(size[1] * 720 / max(size))))
            image = image.resize(new, Image.LANCZOS)
            K[:2] *= np.array([[new[0] / size[0]], [new[1] / size[1]]])
        if exif is not None and case.exif == "rewritten":
            ifd = exif.get_ifd(0x8769)
            ifd[0xA002], ifd[0xA003] = image.size
        out = folder / f"{prefix}{k:02d}_{Path(path).name}"
        options = {"exif": exif.tobytes()} if exif is not None else {}
        if out.suffix.lower() in (".jpg", ".jpeg"):
            options["quality"] = 95
            image = image.convert("RGB")
        image.save(out, **options)
        paths.append(out)
        intrinsics.append(K)
    return paths, np.array(intrinsics)


# -------------------------------------------------------------------------------------------- a run


def run_case(case: Case, data: Path, radial: bool = True) -> Dict[str, object]:
    from sparsepose_method.frontend.api import FrontendSettings, estimate_poses

    views = all_views(case.scene, data)
    gt = views.subset([views.index_of(n) for n in case.views])
    row: Dict[str, object] = {"case": case.name, "scene": case.scene, "views": len(case.views)
                              + (len(case.other_scene[1]) if case.other_scene else 0),
                              "edit": case.edit, "exif": case.exif, "wrong_on_purpose": case.wrong_on_purpose}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        paths, ref_k = make_photos(case, gt, folder)
        if case.other_scene is not None:
            other = all_views(case.other_scene[0], data)
            extra = other.subset([other.index_of(n) for n in case.other_scene[1]])
            more, _ = make_photos(Case("other", case.other_scene[0], case.other_scene[1]), extra, folder, prefix="z")
            paths += more
        settings = FrontendSettings(backend="classical", allow_partial=True)
        settings.radial.enabled = radial
        if case.focal_factor is not None:
            # FrontendSettings' focal is in pixels of the photos as written.
            settings.sfm = dataclasses.replace(settings.sfm, focal=float(ref_k[0, 0, 0]) * case.focal_factor, fix_focal=True)
        messages: List[str] = []
        t0 = time.perf_counter()
        try:
            poses = estimate_poses(paths, settings, progress=messages.append)
        except Exception as exc:  # noqa: BLE001 - a refusal is a verdict here
            row.update(verdict="error", seconds=round(time.perf_counter() - t0, 2), accurate=False,
                       reasons=str(exc).splitlines()[0][:200])
            return row
        seconds = time.perf_counter() - t0
    quality = poses.quality
    n = len(case.views)
    placed = [i for i in poses.placed if i < n]
    est = np.tile(np.eye(4), (n, 1, 1))
    registered = np.zeros(n, dtype=bool)
    for j, i in enumerate(poses.placed):
        if i < n:
            est[i], registered[i] = poses.cam_to_world[j], True
    metrics = pose_metrics(est, gt.cam_to_world, registered)
    focal_est = np.array([poses.intrinsics[j][0, 0] for j, i in enumerate(poses.placed) if i < n])
    focal_ref = ref_k[placed, 0, 0]
    focal_err = float(np.median(focal_est / focal_ref - 1)) if len(placed) else None
    half = (quality.get("evidence") or {}).get("focal_interval_half_width")
    accurate = (not case.wrong_on_purpose and registered.all() and metrics["rra@5"] >= 1 - 1e-9
                and metrics["rta@5"] >= 1 - 1e-9 and focal_err is not None and abs(focal_err) <= 0.05)
    rot = [x for x in metrics["pair_rotation_deg"] if x is not None and math.isfinite(x)]
    row.update(
        verdict="reliable" if quality.get("reliable") else "unreliable", accurate=bool(accurate),
        registered=f"{int(registered.sum())}/{n}" + (f"+{len(poses.placed) - len(placed)}" if case.other_scene else ""),
        rra5=metrics["rra@5"], rta5=metrics["rta@5"], rra15=metrics["rra@15"],
        max_rotation_error_deg=round(max(rot), 2) if rot else None,
        focal_error=None if focal_err is None else round(focal_err, 4),
        focal_half_width=half, focal_reliable=quality.get("focal_reliable"),
        interval_contains=(None if half is None or focal_err is None
                           else bool(abs(math.log1p(focal_err)) <= math.log1p(half) + 1e-9)),
        focal_source=str(quality.get("focal_source", ""))[:160],
        pose_method=quality.get("pose_method"), seconds=round(seconds, 2),
        reasons=" | ".join(quality.get("reasons", []))[:300],
        points_in_3_views=(quality.get("evidence") or {}).get("points_in_3_views"),
        min_observations_per_view=min((quality.get("evidence") or {}).get("observations_per_view") or [0]),
        pairs_checked=len((quality.get("evidence") or {}).get("pair_rotation_disagreement_deg") or {}),
        held_focal_fit_ratio=(quality.get("evidence") or {}).get("held_focal_fit_ratio"),
        profile_half_width=(quality.get("evidence") or {}).get("focal_profile_half_width"),
        radial_k1=(quality.get("radial") or {}).get("k1") if (quality.get("radial") or {}).get("kept") else None,
        **focal_start_stats((quality.get("evidence") or {}).get("focal_starts"), (quality.get("evidence") or {}).get("chosen_start_focal_relative")),
    )
    return row


def focal_start_stats(starts: Optional[List[List[float]]], chosen: Optional[float]) -> Dict[str, object]:
    """From the verdict's ``focal_starts`` (``[[focal / longer side, observations explained], ...]``):
    how many starts ended within 2% of the chosen focal, and the best fraction of the chosen start's
    observations that a start ending more than 5% away explains (empty without starts)."""
    if not starts or chosen is None:
        return {"starts_agreeing": None, "far_start_best_fraction": None}
    best = max((n for f, n in starts if abs(f - chosen) <= 1e-4), default=None)
    agreeing = sum(abs(math.log(f / chosen)) <= math.log(1.02) for f, _ in starts)
    far = [n for f, n in starts if abs(math.log(f / chosen)) >= math.log(1.05)]
    return {"starts_agreeing": f"{agreeing}/{len(starts)}", "far_start_best_fraction": round(max(far) / best, 4) if far and best else None}


COLUMNS = ["case", "scene", "views", "edit", "exif", "wrong_on_purpose", "verdict", "accurate", "registered", "rra5", "rta5",
           "rra15", "max_rotation_error_deg", "focal_error", "focal_half_width", "interval_contains", "focal_reliable",
           "pose_method", "focal_source", "seconds", "reasons", "points_in_3_views", "min_observations_per_view",
           "pairs_checked", "held_focal_fit_ratio", "profile_half_width", "radial_k1", "starts_agreeing",
           "far_start_best_fraction"]


def read_rows(path: Path) -> List[Dict[str, str]]:
    if not path.exists():
        return []
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def append_row(path: Path, row: Dict[str, object]) -> None:
    new = not path.exists()
    with open(path, "a", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=COLUMNS)
        if new:
            writer.writeheader()
        writer.writerow({k: row.get(k) for k in COLUMNS})


def summarize(rows: List[Dict[str, str]]) -> Dict[str, object]:
    """Confusion counts and interval coverage from the CSV's rows."""
    truth = lambda r: r["accurate"] == "True"  # noqa: E731
    out = {"cases": len(rows)}
    for acc in (True, False):
        for verdict in ("reliable", "unreliable", "error"):
            out[(acc, verdict)] = sum(1 for r in rows if truth(r) == acc and r["verdict"] == verdict)
    stated = [r for r in rows if r["interval_contains"] in ("True", "False")]
    stated_reliable = [r for r in stated if r["verdict"] == "reliable"]
    raw = [r for r in rows if r.get("profile_half_width") not in ("", None) and r["focal_error"] not in ("", None)]
    out["profiles"] = len(raw)
    out["profiles_contain"] = sum(abs(math.log1p(float(r["focal_error"]))) <= math.log1p(float(r["profile_half_width"])) + 1e-9
                                  for r in raw)
    out["intervals"] = len(stated)
    out["intervals_contain"] = sum(r["interval_contains"] == "True" for r in stated)
    out["intervals_reliable"] = len(stated_reliable)
    out["intervals_reliable_contain"] = sum(r["interval_contains"] == "True" for r in stated_reliable)
    return out


def write_markdown(rows: List[Dict[str, str]], path: Path, command: str, started: str) -> str:
    s = summarize(rows)
    wrong_reliable = [r for r in rows if r["accurate"] != "True" and r["verdict"] == "reliable"]
    lines = [
        "# Front-end verdict calibration (issue 26)", "",
        "```", f"command: {command}", f"machine: {cpu_model()}", f"date: {started}", "```", "",
        f"{s['cases']} cases from the eight shared scenes and variants made of them (see the script's docstring). "
        "**accurate** = every view placed, RRA@5 and RTA@5 100% and the focal within 5% of the reference "
        "(the captures' references are COLMAP on all frames); cases wrong on purpose (two scenes mixed, a focal "
        "20-25% off held fixed) are never accurate. **error** = the front end refused with a message.", "",
        "## Confusion table", "",
        "| | reliable | unreliable | error |", "|---|---|---|---|",
        f"| accurate | {s[(True, 'reliable')]} | {s[(True, 'unreliable')]} | {s[(True, 'error')]} |",
        f"| not accurate | **{s[(False, 'reliable')]}** | {s[(False, 'unreliable')]} | {s[(False, 'error')]} |", "",
        f"Wrong and reliable: **{len(wrong_reliable)}**"
        + ("" if not wrong_reliable else " (" + ", ".join(r["case"] for r in wrong_reliable) + ")") + ".", "",
        f"Of the cases marked reliable, {s[(True, 'reliable')]} of {s[(True, 'reliable')] + s[(False, 'reliable')]} were accurate; "
        f"of the accurate cases, {s[(True, 'reliable')]} of {s[(True, 'reliable')] + s[(True, 'unreliable')] + s[(True, 'error')]} "
        "were marked reliable.", "",
        "## Focal interval", "",
        f"The verdict states a focal interval (`focal +-x%` in its headline) only where it marks the result reliable "
        f"with a self-calibrated focal: on {s['intervals_reliable']} cases, where it contains the reference on "
        f"{s['intervals_reliable_contain']} ({100 * s['intervals_reliable_contain'] / max(s['intervals_reliable'], 1):.0f}%). "
        "That interval is the 99% profile-likelihood half width combined in quadrature with a 2% error the profile "
        "cannot see (`ReliabilitySettings.focal_model_error`: the lens, the principal point). The bare profile interval "
        f"was measured on {s['profiles']} cases and contained the reference on {s['profiles_contain']} "
        f"({100 * s['profiles_contain'] / max(s['profiles'], 1):.0f}%); with the 2% term on {s['intervals_contain']} of "
        f"{s['intervals']}. So no interval is stated where the verdict is unreliable: it says the focal is not pinned, "
        "or names the doubt, instead. A focal held from EXIF or given on the command line gets no interval either; "
        "it is checked against a self-calibrated reconstruction of the same matches (`held_focal_fit_ratio`).", "",
        "## Cases", "",
    ]
    cols = ["case", "views", "verdict", "accurate", "registered", "rra5", "rta5", "max_rotation_error_deg", "focal_error",
            "focal_half_width", "interval_contains", "seconds", "reasons"]
    lines += ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        cells = []
        for c in cols:
            v = r.get(c, "")
            if c in ("rra5", "rta5") and v not in ("", None):
                v = f"{100 * float(v):.0f}%"
            elif c in ("focal_error", "focal_half_width") and v not in ("", None):
                v = f"{100 * float(v):+.1f}%" if c == "focal_error" else (f"{100 * float(v):.1f}%" if float(v) <= 10 else "> 1000%")
            cells.append(str(v).replace("|", "/"))
        lines.append("| " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    path.write_text(text)
    return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    parser.add_argument("--only", default="", help="run only cases whose name contains one of these (comma-separated)")
    parser.add_argument("--radial", choices=["on", "off"], default="on", help="the front end's radial lens term (A/B)")
    parser.add_argument("--fresh", action="store_true", help="start over (the CSV is moved aside, not deleted)")
    parser.add_argument("--out", type=Path, default=RESULTS / "frontend_calibration")
    args = parser.parse_args()
    csv_path, md_path = args.out.with_suffix(".csv"), args.out.with_suffix(".md")
    if args.fresh and csv_path.exists():
        csv_path.rename(csv_path.with_suffix(f".csv.{int(time.time())}.bak"))
    done = {r["case"] for r in read_rows(csv_path)}
    started = dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")
    wanted = [w for w in args.only.split(",") if w] or [""]
    cases = [c for c in build_cases(args.data) if any(w in c.name for w in wanted)]
    print(f"{len(cases)} cases, {len(done & {c.name for c in cases})} already done")
    for case in cases:
        if case.name in done:
            continue
        row = run_case(case, args.data, radial=args.radial == "on")
        append_row(csv_path, row)
        print(f"{row['case']:40s} {row['verdict']:10s} accurate={row['accurate']} focal={row.get('focal_error')} "
              f"+-{row.get('focal_half_width')} {row.get('seconds')} s  {row.get('reasons', '')[:100]}", flush=True)
    rows = read_rows(csv_path)
    order = {c.name: k for k, c in enumerate(build_cases(args.data))}
    rows.sort(key=lambda r: order.get(r["case"], 10**6))
    command = "python benchmarks/frontend_calibration.py" + "".join(f" {shlex.quote(a)}" for a in sys.argv[1:])
    text = write_markdown(rows, md_path, command, started)
    print(text.split("## Cases")[0])
    main_csv = RESULTS / "frontend_calibration.csv"
    if args.radial == "off" and main_csv.exists() and csv_path != main_csv:
        print(write_radial_comparison(read_rows(main_csv), rows, md_path.with_name(md_path.stem + "_comparison.md"), command))


def write_radial_comparison(with_radial: List[Dict[str, str]], without: List[Dict[str, str]], path: Path, command: str) -> str:
    """Per case run both ways: where the radial term was kept, its coefficient, the focal error and
    the verdict with and without it."""
    by_case = {r["case"]: r for r in with_radial}
    lines = ["# The radial lens term, on and off (issue 26)", "", "```", f"command: {command}", f"machine: {cpu_model()}",
             "```", "", "The cases of the calibration set where the radial term was kept "
             "(`benchmarks/results/frontend_calibration.csv`), run again with `--radial off`.", "",
             "| case | k1 kept | focal error, radial on | off | verdict on | off | accurate on | off |", "|---|---|---|---|---|---|---|---|"]
    for r in without:
        on = by_case.get(r["case"])
        if on is None or not on.get("radial_k1"):
            continue
        fmt = lambda v: "-" if v in ("", None) else f"{100 * float(v):+.2f}%"  # noqa: E731
        lines.append(f"| {r['case']} | {float(on['radial_k1']):+.4f} | {fmt(on['focal_error'])} | {fmt(r['focal_error'])} | "
                     f"{on['verdict']} | {r['verdict']} | {on['accurate']} | {r['accurate']} |")
    text = "\n".join(lines) + "\n"
    path.write_text(text)
    return text


if __name__ == "__main__":
    main()
