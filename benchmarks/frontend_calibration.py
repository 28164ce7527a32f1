"""Calibration set of the front end's verdict: is "reliable" said only when the cameras are right?

    python benchmarks/frontend_calibration.py [--data ../shared/data] [--only SUBSTRING] [--fresh] [--before REV]

Cases come from every shared scene (``sparsepose_method.eval.splits``: the five paper scenes, the
three phone walks and the two EXIF captures) and from variants made of them on the fly in a temporary
folder (nothing under ``--data`` is written):

- view sets: the standard 3-view split, other 3-view sets at a short and a wide baseline, 4 and 6
  spread-out views;
- photos cropped (centre square; 75% of the longer side, off centre) and resized to half; the
  captures' and DTU's frames also resized to 720 px on the longer side (a common download and export
  size; between 512 and 800 px SIFT upsamples them), every view set;
- EXIF as a camera writes it (``FocalLengthIn35mmFilm`` from the reference focal, rounded to a whole
  millimetre as cameras do, and ``PixelX/YDimension``) on scenes that have none, then stripped, kept
  stale after a crop, rewritten by an editor after a crop (``PixelX/YDimension`` = the crop), or
  kept after a resize; horns' own iPhone EXIF and the EXIF captures' own tags (a DSLR frame cropped to
  a square, a 20:9 phone frame) the same ways, and held on request (``--fix-focal``);
- wrong on purpose: views of two different scenes, and a focal given 20% off and held fixed.

For each case the classical backend's cameras (poses only, :func:`~sparsepose_method.frontend.api.estimate_poses`)
are compared with the reference: **accurate** = every view placed, RRA@5 and RTA@5 100%, focal within
5% (cases wrong on purpose are never accurate). The verdict is ``reliable``, ``unreliable`` or ``error``
(the front end refused with a message). The stated focal interval (``focal +-x%``) is checked for
containing the reference focal. Each case's row, with the verdict's evidence, is appended to the CSV
as it finishes and a finished case is skipped when the command runs again (``--fresh`` starts over);
the Markdown report is rewritten from the CSV at the end: the verdict **leave one scene out** (its
tuned thresholds chosen again for each scene on the other scenes' cases, :func:`leave_one_scene_out`),
per scene and in total, beside this run's in-sample verdict and the table committed at ``--before``.

Writes ``benchmarks/results/frontend_calibration.csv`` and ``.md``.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import itertools
import json
import subprocess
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
    fix_exif: bool = False
    """Hold the photos' EXIF focal (``--fix-focal`` without ``--focal``)."""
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


SCENES = ("fern", "horns", "lego", "dtu_scan24", "temple", "fox", "beer_can", "wooden_bird", "ethiopian_head", "kangaroo")
EXIF_CAPTURES = ("ethiopian_head", "kangaroo")
"""The captures whose photos carry their own EXIF focal (``shared/data/README.md``)."""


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
    for scene in ("dtu_scan24", "fox", "beer_can", "wooden_bird") + EXIF_CAPTURES:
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
    # The EXIF captures' own tags: stripped, held on request (--fix-focal), rewritten by an editor after a crop.
    for scene in EXIF_CAPTURES:
        std = sets[scene]["standard"]
        cases.append(Case(f"{scene}/exif-strip", scene, std, exif="strip", tags=["exif"]))
        cases.append(Case(f"{scene}/exif-fix-focal", scene, std, fix_exif=True, tags=["exif"]))
        cases.append(Case(f"{scene}/exif-crop-band-rewritten", scene, std, "crop-band", "rewritten", tags=["exif", "crop"]))
    std = sets["horns"]["standard"]
    cases.append(Case("horns/exif-strip", "horns", std, exif="strip", tags=["exif"]))
    cases.append(Case("horns/exif-fix-focal", "horns", std, fix_exif=True, tags=["exif"]))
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
    from PIL import Image

    from sparsepose_method.frontend.api import FrontendSettings, estimate_poses

    views = all_views(case.scene, data)
    gt = views.subset([views.index_of(n) for n in case.views])
    row: Dict[str, object] = {"case": case.name, "scene": case.scene, "views": len(case.views)
                              + (len(case.other_scene[1]) if case.other_scene else 0),
                              "edit": case.edit, "exif": case.exif, "wrong_on_purpose": case.wrong_on_purpose}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        paths, ref_k = make_photos(case, gt, folder)
        photo_sizes = [Image.open(path).size for path in paths]
        if case.other_scene is not None:
            other = all_views(case.other_scene[0], data)
            extra = other.subset([other.index_of(n) for n in case.other_scene[1]])
            more, _ = make_photos(Case("other", case.other_scene[0], case.other_scene[1]), extra, folder, prefix="z")
            paths += more
        settings = FrontendSettings(backend="classical", allow_partial=True)
        settings.radial.enabled = radial
        if case.fix_exif:
            settings.exif_focal = "fix"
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
    longer_sides = np.array([max(photo_sizes[i]) for i in placed], dtype=float)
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
        median_view_rotation_deg=(quality.get("evidence") or {}).get("median_view_rotation_deg"),
        reference_focal_relative=round(float(np.median(focal_ref / longer_sides)), 5) if len(placed) else None,
        rotations_accurate=bool(not case.wrong_on_purpose and registered.all() and metrics["rra@5"] >= 1 - 1e-9
                                and metrics["rta@5"] >= 1 - 1e-9),
        evidence=json.dumps(quality.get("evidence") or {}, sort_keys=True) if quality.get("pose_method") == "features" else "",
        **focal_start_stats((quality.get("evidence") or {}).get("focal_starts"), (quality.get("evidence") or {}).get("chosen_start_focal_relative")),
    )
    return row


def focal_start_stats(starts: Optional[List[List[float]]], chosen: Optional[float]) -> Dict[str, object]:
    """From the verdict's ``focal_starts`` (``[[focal / longer side, observations explained], ...]``):
    how many starts ended within 2% of the chosen focal, and the best fraction of the chosen start's
    observations that a start ending more than 5% away explains (empty without starts)."""
    if not starts or chosen is None:
        return {"starts_agreeing": None, "far_start_best_fraction": None}
    best = max((n for f, n, *_ in starts if abs(f - chosen) <= 1e-4), default=None)
    agreeing = sum(abs(math.log(f / chosen)) <= math.log(1.02) for f, *_ in starts)
    far = [n for f, n, *_ in starts if abs(math.log(f / chosen)) >= math.log(1.05)]
    return {"starts_agreeing": f"{agreeing}/{len(starts)}", "far_start_best_fraction": round(max(far) / best, 4) if far and best else None}


COLUMNS = ["case", "scene", "views", "edit", "exif", "wrong_on_purpose", "verdict", "accurate", "registered", "rra5", "rta5",
           "rra15", "max_rotation_error_deg", "focal_error", "focal_half_width", "interval_contains", "focal_reliable",
           "pose_method", "focal_source", "seconds", "reasons", "points_in_3_views", "min_observations_per_view",
           "pairs_checked", "held_focal_fit_ratio", "profile_half_width", "radial_k1", "starts_agreeing",
           "far_start_best_fraction", "median_view_rotation_deg", "reference_focal_relative", "rotations_accurate", "evidence"]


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


def write_markdown(rows: List[Dict[str, str]], path: Path, command: str, started: str,
                   before: Optional[List[Dict[str, str]]] = None, before_revision: str = "") -> str:
    s = summarize(rows)
    wrong_reliable = [r for r in rows if r["accurate"] != "True" and r["verdict"] == "reliable"]
    lines = [
        "# Front-end verdict calibration (issues 26, 37)", "",
        "```", f"command: {command}", f"machine: {cpu_model()}", f"date: {started}", "```", "",
        f"{s['cases']} cases from the {len({r['scene'] for r in rows})} shared scenes and variants made of them (see the script's docstring). "
        "**accurate** = every view placed, RRA@5 and RTA@5 100% and the focal within 5% of the reference "
        "(the captures' references are COLMAP on all frames); cases wrong on purpose (two scenes mixed, a focal "
        "20-25% off held fixed) are never accurate. **error** = the front end refused with a message.", "",
        *(loso_markdown(rows, before or [], before_revision) if any(r.get("evidence") for r in rows) else []),
        "## Confusion table, in sample (the default thresholds, chosen on all these scenes)", "",
        "| | reliable | unreliable | error |", "|---|---|---|---|",
        f"| accurate | {s[(True, 'reliable')]} | {s[(True, 'unreliable')]} | {s[(True, 'error')]} |",
        f"| not accurate | **{s[(False, 'reliable')]}** | {s[(False, 'unreliable')]} | {s[(False, 'error')]} |", "",
        f"Wrong and reliable: **{len(wrong_reliable)}**"
        + ("" if not wrong_reliable else " (" + ", ".join(r["case"] for r in wrong_reliable) + ")") + ".", "",
        f"Of the cases marked reliable, {s[(True, 'reliable')]} of {s[(True, 'reliable')] + s[(False, 'reliable')]} were accurate; "
        f"of the accurate cases, {s[(True, 'reliable')]} of {s[(True, 'reliable')] + s[(True, 'unreliable')] + s[(True, 'error')]} "
        "were marked reliable.", "",
        "## Focal interval", "",
        f"A reliable verdict with a self-calibrated focal states the accuracy it vouches for, `focal +- 5% (profile +-x%)`: "
        f"on {s['intervals_reliable']} cases in sample, where the profile's interval (the 99% profile-likelihood half width "
        "combined in quadrature with a 2% error the profile cannot see, `ReliabilitySettings.focal_model_error`: the lens, "
        f"the principal point) contains the reference on {s['intervals_reliable_contain']} "
        f"({100 * s['intervals_reliable_contain'] / max(s['intervals_reliable'], 1):.0f}%). The bare profile interval "
        f"was measured on {s['profiles']} cases and contained the reference on {s['profiles_contain']} "
        f"({100 * s['profiles_contain'] / max(s['profiles'], 1):.0f}%); with the 2% term on {s['intervals_contain']} of "
        f"{s['intervals']}. Where the verdict is unreliable no interval is stated: it says the focal is not pinned, "
        "or names the doubt, instead. A focal held from EXIF (`--fix-focal`) or given on the command line gets no interval "
        "either; it is checked against a self-calibrated reconstruction of the same matches (`held_focal_fit_ratio`).", "",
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


# ------------------------------------------------------------------------------ leave one scene out


TUNED: Dict[str, Tuple[float, ...]] = {
    "focal_model_error": (0.04, 0.02, 0.01, 0.0),
    "max_rotation_per_focal_step_deg": (1.0, 1.5, 2.0, 3.0),
    "min_view_rotation_for_focal_deg": (15.0, 10.0, 5.0, 0.0),
    "max_exif_disagreement": (0.05, 0.1, 0.2),
    "min_points_in_3_views": (45, 30, 15),
    "max_pair_disagreement_deg": (3.0, 5.0, 8.0),
    "held_focal_min_fit": (0.99, 0.97, 0.95),
    "rival_explained_fraction": (0.95, 0.97, 0.99),
}
"""The verdict's thresholds that were chosen from measurements (``ReliabilitySettings``), and the values
the leave-one-scene-out selection may pick for each (the default among them), strictest first."""

COVERAGE = 0.95
"""Fewest share of the stated focal intervals that must contain the reference on the training scenes."""

RULE_THRESHOLD = {"loop": "min_points_in_3_views", "held_focal": "held_focal_min_fit", "rival_focal": "rival_explained_fraction",
                  "focal_interval": "focal_model_error", "focal_tradeoff": "max_rotation_per_focal_step_deg",
                  "translation_only": "min_view_rotation_for_focal_deg", "exif_disagrees": "max_exif_disagreement",
                  "pair_disagreement": "max_pair_disagreement_deg"}
"""Which threshold each rule of :func:`~sparsepose_method.frontend.reliability.verdict_reasons` reads; the
rules not listed read fixed thresholds (the reprojection error, the triangulation angle, observations
per view, views placed)."""


def rule_table(rows: List[Dict[str, str]]) -> Dict[str, object]:
    """Each rule re-applied to each case's recorded evidence at every value of :data:`TUNED`, and what
    the case's accuracy is with the focal the front end keeps.

    Returns a dict of arrays over the ``R`` rows: ``passes[name]`` ``(R, V)`` bool, the rules reading
    threshold ``name`` pass at its ``v``-th value (``focal_passes``: those that doubt the focal);
    ``fixed_ok`` / ``fixed_focal_ok`` ``(R,)``: the rules with fixed thresholds pass (False for rows
    without evidence: silhouettes, refusals); ``accurate`` / ``error`` as recorded, and
    ``accurate_trusted`` / ``error_trusted``: with the matches' own focal (``focal_matches_relative``
    against the reference), what the front end keeps where it trusts the focal; ``recorded_focal_ok``.
    """
    from sparsepose_method.frontend.reliability import ReliabilitySettings, stated_half_width, verdict_reasons

    n = len(rows)
    out = {"passes": {k: np.ones((n, len(v)), dtype=bool) for k, v in TUNED.items()},
           "focal_passes": {k: np.ones((n, len(v)), dtype=bool) for k, v in TUNED.items()},
           "fixed_ok": np.zeros(n, dtype=bool), "fixed_focal_ok": np.zeros(n, dtype=bool),
           "accurate": np.array([r["accurate"] == "True" for r in rows]),
           "error": np.array([float(r["focal_error"]) if r["focal_error"] not in ("", None) else np.nan for r in rows]),
           "recorded_focal_ok": np.array([r["focal_reliable"] == "True" for r in rows]),
           "profile": np.full(n, np.nan), "self_calibrated": np.zeros(n, dtype=bool)}
    out["accurate_trusted"], out["error_trusted"] = out["accurate"].copy(), out["error"].copy()
    out["contains"] = np.zeros((n, len(TUNED["focal_model_error"])), dtype=bool)
    out["contains_profile"] = np.zeros((n, len(TUNED["focal_model_error"])), dtype=bool)
    vouched = ReliabilitySettings().max_focal_half_width
    for r, row in enumerate(rows):
        if not row.get("evidence"):
            continue
        evidence = json.loads(row["evidence"])
        found = verdict_reasons(evidence, ReliabilitySettings())
        fixed = [f for f in found if f["rule"] not in RULE_THRESHOLD]
        out["fixed_ok"][r] = not fixed
        out["fixed_focal_ok"][r] = not any(f["focal"] for f in fixed)
        out["self_calibrated"][r] = evidence.get("focal_mode") == "self-calibrated"
        if evidence.get("focal_profile_half_width") is not None:
            out["profile"][r] = evidence["focal_profile_half_width"]
        matches = evidence.get("focal_matches_relative")
        if matches is not None and row.get("reference_focal_relative") and row["focal_reliable"] != "True":
            out["error_trusted"][r] = matches / float(row["reference_focal_relative"]) - 1
            out["accurate_trusted"][r] = row["rotations_accurate"] == "True" and abs(out["error_trusted"][r]) <= 0.05
        error = out["error_trusted"][r] if row["focal_reliable"] != "True" else out["error"][r]
        for v, model_error in enumerate(TUNED["focal_model_error"]):
            if math.isfinite(out["profile"][r]) and math.isfinite(error):
                half = stated_half_width(out["profile"][r], model_error)
                out["contains_profile"][r, v] = abs(math.log1p(error)) <= math.log1p(half) + 1e-9
                out["contains"][r, v] = abs(math.log1p(error)) <= math.log1p(max(half, vouched)) + 1e-9
        for name, values in TUNED.items():
            for v, value in enumerate(values):
                fired = [f for f in verdict_reasons(evidence, ReliabilitySettings(**{name: value}))
                         if RULE_THRESHOLD.get(f["rule"]) == name]
                out["passes"][name][r, v] = not fired
                out["focal_passes"][name][r, v] = not any(f["focal"] for f in fired)
    return out


def replayed_outcome(table: Dict[str, object], choice: Dict[str, int]) -> Tuple[np.ndarray, ...]:
    """``(reliable, accurate, stated, contains, contains_profile)`` ``(R,)`` of every case under thresholds
    ``choice`` (name -> index into :data:`TUNED`): the verdict, the accuracy (where the replayed verdict
    trusts a focal the recorded run doubted and then weighed against a prior, with the matches' own
    focal: what the front end would then have kept), whether a focal interval is stated (reliable,
    self-calibrated, profiled), whether the stated interval contains the reference (the accuracy the
    verdict vouches for, ``max_focal_half_width``, or the profile's interval where wider: it never is on a
    reliable case) and whether the profile's own interval (its half width with ``focal_model_error``) does."""
    reliable, focal_ok = table["fixed_ok"].copy(), table["fixed_focal_ok"].copy()
    for name, v in choice.items():
        reliable &= table["passes"][name][:, v]
        focal_ok &= table["focal_passes"][name][:, v]
    trusted = focal_ok & ~table["recorded_focal_ok"]
    accurate = np.where(trusted, table["accurate_trusted"], table["accurate"])
    stated = reliable & table["self_calibrated"] & np.isfinite(table["profile"])
    column = choice["focal_model_error"]
    return reliable, accurate, stated, stated & table["contains"][:, column], stated & table["contains_profile"][:, column]


def choose_thresholds(table: Dict[str, object], train: np.ndarray, coverage_of: str = "profile") -> Dict[str, int]:
    """The thresholds chosen on the ``train`` rows alone: among the settings of :data:`TUNED` that call
    no inaccurate training case reliable and under which the focal interval contains the reference on at
    least :data:`COVERAGE` of the training cases that state one, the one calling most accurate training
    cases reliable (ties: the fewest grid steps from the defaults, then the stricter: lower indices).

    ``coverage_of``: ``profile`` (the profile's own interval must be honest on the training scenes: where
    it is not, the matches did not pin the focal as the thresholds let the verdict say) or ``vouched``
    (only the +-``max_focal_half_width`` a reliable verdict states).
    """
    from sparsepose_method.frontend.reliability import ReliabilitySettings

    default = {k: TUNED[k].index(getattr(ReliabilitySettings(), k)) for k in TUNED}
    best, best_key = None, None
    for combo in itertools.product(*(range(len(v)) for v in TUNED.values())):
        choice = dict(zip(TUNED, combo))
        reliable, accurate, stated, contains, contains_profile = replayed_outcome(table, choice)
        covered = contains_profile if coverage_of == "profile" else contains
        if (reliable & ~accurate & train).any() or (covered & train).sum() < COVERAGE * (stated & train).sum():
            continue
        key = (int((reliable & accurate & train).sum()), -sum(abs(choice[k] - default[k]) for k in TUNED), -sum(combo))
        if best_key is None or key > best_key:
            best, best_key = choice, key
    return best


def leave_one_scene_out(rows: List[Dict[str, str]], coverage_of: str = "profile") -> Dict[str, object]:
    """Every scene's cases scored with thresholds chosen on the other scenes' cases (all variants of a
    scene leave together, :func:`choose_thresholds` with ``coverage_of``): ``{"reliable", "accurate",
    "stated", "contains", "contains_profile" (R,), "choices": {scene: {name: value}}}``."""
    table = rule_table(rows)
    scenes = np.array([r["scene"] for r in rows])
    n = len(rows)
    keys = ("reliable", "accurate", "stated", "contains", "contains_profile")
    out = {key: np.zeros(n, dtype=bool) for key in keys}
    out["choices"] = {}
    for scene in dict.fromkeys(scenes):
        held = scenes == scene
        choice = choose_thresholds(table, ~held, coverage_of)
        out["choices"][scene] = {k: TUNED[k][v] for k, v in choice.items()}
        for key, values in zip(keys, replayed_outcome(table, choice)):
            out[key][held] = values[held]
    return out


def scene_counts(rows, reliable: np.ndarray, accurate: np.ndarray) -> Dict[str, Dict[str, int]]:
    """Per scene (and ``total``): cases, accurate and reliable, accurate and not, wrong and reliable,
    wrong and not (refusals included), refusals."""
    out: Dict[str, Dict[str, int]] = {}
    for k, row in enumerate(rows):
        for key in (row["scene"], "total"):
            c = out.setdefault(key, {"cases": 0, "acc_rel": 0, "acc_unrel": 0, "wrong_rel": 0, "wrong_unrel": 0, "error": 0})
            c["cases"] += 1
            c["error"] += row["verdict"] == "error"
            c[("acc" if accurate[k] else "wrong") + ("_rel" if reliable[k] else "_unrel")] += 1
    return out


def previous_rows(revision: str) -> List[Dict[str, str]]:
    """The calibration CSV as committed at ``revision`` (empty where git has none)."""
    try:
        text = subprocess.run(["git", "show", f"{revision}:benchmarks/results/frontend_calibration.csv"], cwd=ROOT,
                              capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return []
    return list(csv.DictReader(text.splitlines()))


def loso_markdown(rows: List[Dict[str, str]], before: List[Dict[str, str]], before_revision: str) -> List[str]:
    """The leave-one-scene-out section of the report: per scene and in total, next to the in-sample
    verdict of this run and the committed table of ``before_revision``."""
    result = leave_one_scene_out(rows)
    in_sample = np.array([r["verdict"] == "reliable" for r in rows])
    recorded_accurate = np.array([r["accurate"] == "True" for r in rows])
    now = scene_counts(rows, in_sample, recorded_accurate)
    loso = scene_counts(rows, result["reliable"], result["accurate"])
    old = scene_counts(before, np.array([r["verdict"] == "reliable" for r in before]),
                       np.array([r["accurate"] == "True" for r in before])) if before else {}
    lines = ["## Leave one scene out", "",
             "Every threshold of `ReliabilitySettings` that was chosen from measurements (`TUNED` in the script: "
             + ", ".join(f"`{k}` {'/'.join(f'{v:g}' for v in vals)}" for k, vals in TUNED.items())
             + ") is chosen again for each scene on the other scenes' cases alone (all variants of a scene leave "
             "together): the setting that calls no inaccurate case of the other scenes reliable, under which the "
             "focal profile's own interval contains the reference on at least 95% of the other scenes' cases that "
             "state one, and that calls most of their accurate cases reliable (ties: nearest the defaults, then the "
             "stricter). That scene's cases are then "
             "scored with it, from the evidence each case recorded (`evidence` in the CSV; "
             "`sparsepose_method.frontend.reliability.verdict_reasons` is the verdict's own code). Where the "
             "replayed verdict trusts a focal the run doubted, the case is scored with the matches' own focal.", "",
             f"| scene | cases | LOSO: accurate + reliable | accurate, unreliable | **wrong + reliable** | wrong, unreliable "
             f"| in-sample (defaults): accurate + reliable | wrong + reliable | before ({before_revision}): cases | accurate + reliable | wrong + reliable |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for scene in list(dict.fromkeys(r["scene"] for r in rows)) + ["total"]:
        c, i, o = loso[scene], now[scene], old.get(scene)
        label = "**total**" if scene == "total" else scene
        before_cells = f"{o['cases']} | {o['acc_rel']} | {o['wrong_rel']}" if o else "0 | - | -"
        lines.append(f"| {label} | {c['cases']} | {c['acc_rel']} | {c['acc_unrel']} | **{c['wrong_rel']}** | {c['wrong_unrel']} "
                     f"| {i['acc_rel']} | {i['wrong_rel']} | {before_cells} |")
    wrong = [r["case"] for k, r in enumerate(rows) if result["reliable"][k] and not result["accurate"][k]]
    loose = leave_one_scene_out(rows, coverage_of="vouched")
    loose_wrong = [r["case"] for k, r in enumerate(rows) if loose["reliable"][k] and not loose["accurate"][k]]
    loose_right = int((loose["reliable"] & loose["accurate"]).sum())
    stated, contains, profile = int(result["stated"].sum()), int(result["contains"].sum()), int(result["contains_profile"].sum())
    lines += ["", f"Wrong and reliable, leave one scene out: **{len(wrong)}**" + (f" ({', '.join(wrong)})" if wrong else "") + ".", "",
              f"Focal interval, leave one scene out: stated on {stated} cases (reliable, self-calibrated): the "
              f"+-{100 * _defaults().max_focal_half_width:.0f}% the verdict vouches for contains the reference on {contains} "
              f"({100 * contains / max(stated, 1):.0f}%); the profile's own interval (99% profile likelihood with "
              f"`focal_model_error` in quadrature), which the verdict therefore does not state as its bound, on {profile} "
              f"({100 * profile / max(stated, 1):.0f}%).", "",
              "Sensitivity to the selection rule: where the thresholds need only keep the stated +-5% honest on the "
              "other scenes (not the profile's own interval), leave one scene out calls "
              f"{loose_right} accurate cases reliable and **{len(loose_wrong)}** wrong ones"
              + (f" ({', '.join(loose_wrong)})" if loose_wrong else "") + ": the other scenes then allow a self-calibrated "
              "focal from views that turn less, which the left-out scene contradicts.", "",
              "Thresholds chosen per left-out scene (the defaults: "
              + ", ".join(f"`{k}` {getattr(_defaults(), k):g}" for k in TUNED) + "):", "",
              "| left out | " + " | ".join(f"`{k}`" for k in TUNED) + " |", "|---|" + "---|" * len(TUNED)]
    for scene, choice in result["choices"].items():
        lines.append(f"| {scene} | " + " | ".join(f"{v:g}" for v in choice.values()) + " |")
    return lines + [""]


def _defaults():
    from sparsepose_method.frontend.reliability import ReliabilitySettings

    return ReliabilitySettings()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    parser.add_argument("--only", default="", help="run only cases whose name contains one of these (comma-separated)")
    parser.add_argument("--radial", choices=["on", "off"], default="on", help="the front end's radial lens term (A/B)")
    parser.add_argument("--fresh", action="store_true", help="start over (the CSV is moved aside, not deleted)")
    parser.add_argument("--out", type=Path, default=RESULTS / "frontend_calibration")
    parser.add_argument("--before", default="b7cf077", help="git revision whose committed table is shown beside this one")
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
    text = write_markdown(rows, md_path, command, started, previous_rows(args.before), args.before)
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
