"""The scene prior: what the front end hands to the radiance field, and its folder format.

A prior folder (format ``sparsepose-prior``, version 1) holds::

    PRIOR_DIR/
      manifest.json          # written last; a folder without it is never read as a prior
      depth/<k>_<stem>.npy   # float32 (H, W) z-depth along the camera axis, NaN where unknown
      confidence/<k>_<stem>.npy  # float32 (H, W) in [0, 1]; 0 wherever depth is NaN
      points.ply             # fused, cleaned point cloud (xyz float32, rgb uint8) in the prior's frame

``manifest.json`` keys: ``format``, ``version``, ``backend``, ``settings`` (the front-end options
used), ``settings_hash``, ``created``, ``seconds`` (timings per stage), ``camera_convention``
(always ``"opencv_c2w"``), ``normalization`` (``{"scale": s, "center": c}``: a point ``x`` of the
input frame maps to ``s * (x - c)`` in the prior frame; identity when the input had no frame),
``images_dir`` (absolute path of the image folder), ``num_points`` and ``views``: one entry per
view with ``name``, ``sha256`` (of the image file's bytes), ``width``, ``height``, ``intrinsics``
(3x3), ``cam_to_world`` (4x4), ``depth`` and ``confidence`` (paths relative to the folder), and,
when known, ``near`` and ``far`` (z-depth sampling bounds of that camera in the prior's frame, paper
eqs. 9-10), and, for a lens that is not a pinhole, ``lens_model`` (``opencv`` or ``fisheye``, see
:mod:`sparsepose_method.lens`) and ``distortion`` (``k1, k2, k3, k4, p1, p2``): the depth maps are then
on the photo's own (distorted) pixels, the depth at ``(u, v)`` being that of the ray through the real
lens. Optional top-level ``unregistered``: names of input images the front end could not place
(present only when it was asked to keep going without them).

Writing is atomic: everything goes to a hidden sibling folder that is renamed into place only once
complete, so a killed or failed run never leaves a folder that :func:`load_prior` accepts. An
existing folder is never overwritten.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from sparsepose_method.cameras import PosedViews
from sparsepose_method.errors import SparsePoseInputError

PRIOR_FORMAT = "sparsepose-prior"
PRIOR_VERSION = 1
MANIFEST_NAME = "manifest.json"


def sha256_of_file(path: Path, chunk_size: int = 1 << 20) -> str:
    """Hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(chunk_size), b""):
            digest.update(chunk)
    return digest.hexdigest()


def settings_hash(settings: Dict[str, Any]) -> str:
    """Stable short hash of a JSON-serializable settings dict (key order does not matter)."""
    blob = json.dumps(settings, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


@dataclass
class ScenePrior:
    """Front-end output for ``N`` views.

    Attributes:
        names: ``N`` image file names, matching ``images_dir / name``.
        images_dir: folder holding the images.
        intrinsics: ``(N, 3, 3)`` pinhole matrices in pixels of the image files.
        cam_to_world: ``(N, 4, 4)`` camera-to-world, OpenCV axes (x right, y down, z forward).
        depths: ``N`` arrays ``(H_i, W_i)`` float32 z-depth; NaN where unknown.
        confidences: ``N`` arrays ``(H_i, W_i)`` float32 in [0, 1].
        points: ``(M, 3)`` float32 fused cloud in the same frame as ``cam_to_world``.
        colors: ``(M, 3)`` uint8 point colours, or None.
        image_sha256: ``N`` hex digests of the image files the prior was computed from.
        backend: front end that produced it (``classical``, ``mast3r``, ``given``, ...).
        settings: the options it ran with (part of the cache key).
        seconds: wall time per stage.
        normalization: ``{"scale": s, "center": [3]}`` from the input frame to this one.
        near_far: ``(N, 2)`` per-camera ``[near, far]`` z-depths (paper eqs. 9-10), or None.
        unregistered: names of input images left out because they could not be registered.
        quality: how the poses were found and how well they fit, e.g. ``{"pose_method": "features",
            "reprojection_error_px": 0.5}`` (``silhouettes`` for the object-centric fallback, ``dataset``
            for given poses); the scene plan reads it to decide on pose refinement.
        lens_models: ``N`` lens model names (:mod:`sparsepose_method.lens`), or None: all pinhole.
        distortion: ``(N, 6)`` lens coefficients, or None: all zero. Depth and confidence are on the
            photos' own pixels through this lens.
    """

    names: List[str]
    images_dir: Path
    intrinsics: np.ndarray
    cam_to_world: np.ndarray
    depths: List[np.ndarray]
    confidences: List[np.ndarray]
    points: np.ndarray
    colors: Optional[np.ndarray] = None
    image_sha256: List[str] = field(default_factory=list)
    backend: str = "unknown"
    settings: Dict[str, Any] = field(default_factory=dict)
    seconds: Dict[str, float] = field(default_factory=dict)
    normalization: Dict[str, Any] = field(default_factory=lambda: {"scale": 1.0, "center": [0.0, 0.0, 0.0]})
    near_far: Optional[np.ndarray] = None
    unregistered: List[str] = field(default_factory=list)
    quality: Dict[str, Any] = field(default_factory=dict)
    lens_models: Optional[List[str]] = None
    distortion: Optional[np.ndarray] = None

    def __post_init__(self) -> None:
        n = len(self.names)
        self.lens_models = list(self.lens_models) if self.lens_models is not None else ["pinhole"] * n
        self.distortion = np.zeros((n, 6)) if self.distortion is None else np.asarray(self.distortion, dtype=np.float64)
        self.validate()

    def __len__(self) -> int:
        return len(self.names)

    @property
    def image_paths(self) -> List[Path]:
        return [Path(self.images_dir) / name for name in self.names]

    def validate(self) -> None:
        """Check shapes and value ranges; raises ``ValueError`` naming the offending field."""
        n = len(self.names)
        if self.intrinsics.shape != (n, 3, 3):
            raise ValueError(f"intrinsics must be (N, 3, 3) with N={n}, got {self.intrinsics.shape}")
        if self.cam_to_world.shape != (n, 4, 4):
            raise ValueError(f"cam_to_world must be (N, 4, 4) with N={n}, got {self.cam_to_world.shape}")
        if len(self.depths) != n or len(self.confidences) != n:
            raise ValueError(f"need {n} depth and confidence maps, got {len(self.depths)} and {len(self.confidences)}")
        for name, depth, conf in zip(self.names, self.depths, self.confidences):
            if depth.ndim != 2 or conf.shape != depth.shape:
                raise ValueError(f"{name}: depth {depth.shape} and confidence {conf.shape} must be equal (H, W)")
            finite = np.isfinite(conf)
            if not finite.all() or conf.min(initial=0.0) < 0.0 or conf.max(initial=0.0) > 1.0:
                raise ValueError(f"{name}: confidence must be finite and in [0, 1]")
        if self.points.ndim != 2 or self.points.shape[1] != 3 or len(self.points) == 0:
            raise ValueError(f"points must be (M, 3) with M >= 1, got {self.points.shape}")
        if self.colors is not None and self.colors.shape != self.points.shape:
            raise ValueError(f"colors must be (M, 3) like points, got {self.colors.shape}")
        if len(self.lens_models) != n or self.distortion.shape != (n, 6):
            raise ValueError(f"need {n} lens models and (N, 6) distortion, got {len(self.lens_models)} and {self.distortion.shape}")
        if self.image_sha256 and len(self.image_sha256) != n:
            raise ValueError(f"need {n} image hashes, got {len(self.image_sha256)}")
        if self.near_far is not None:
            nf = np.asarray(self.near_far)
            if nf.shape != (n, 2) or not np.isfinite(nf).all() or (nf[:, 0] <= 0).any() or (nf[:, 1] <= nf[:, 0]).any():
                raise ValueError(f"near_far must be (N, 2) with 0 < near < far, N={n}, got {nf.shape}")

    def image_sizes(self) -> np.ndarray:
        """``(N, 2)`` ``(width, height)`` of the depth maps (equal to the images')."""
        return np.array([(d.shape[1], d.shape[0]) for d in self.depths], dtype=np.int64).reshape(-1, 2)

    def as_posed_views(self):
        """The prior's cameras as :class:`~sparsepose_method.cameras.PosedViews`."""
        return PosedViews(
            names=list(self.names),
            image_paths=[p.resolve() for p in self.image_paths],
            intrinsics=self.intrinsics.astype(np.float64),
            cam_to_world=self.cam_to_world.astype(np.float64),
            image_sizes=self.image_sizes(),
            source_format="prior",
            lens_models=list(self.lens_models),
            distortion=self.distortion.copy(),
        )


# ------------------------------------------------------------------------------------------- writing


def _json_value(value: Any) -> Any:
    """numpy scalars and arrays as JSON values (``bool`` stays a bool)."""
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"cannot write {type(value).__name__} to the manifest")


def _view_file(index: int, name: str) -> str:
    return f"{index:03d}_{Path(name).stem}.npy"


def _write_ply(path: Path, points: np.ndarray, colors: Optional[np.ndarray]) -> None:
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    if colors is not None:
        cloud.colors = o3d.utility.Vector3dVector(colors.astype(np.float64) / 255.0)
    if not o3d.io.write_point_cloud(str(path), cloud, write_ascii=False):
        raise OSError(f"open3d could not write {path}")


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def save_prior(prior: ScenePrior, out_dir: Path) -> Path:
    """Write ``prior`` to ``out_dir`` atomically; refuses to replace anything that exists.

    Returns ``out_dir``. On any failure (disk full, kill) the partial files live only in a hidden
    temporary sibling folder, which is removed when the failure is an exception.
    """
    prior.validate()
    out_dir = Path(out_dir).absolute()
    if out_dir.exists():
        raise SparsePoseInputError(
            f"The output folder {out_dir} already exists.",
            "Choose a new folder for the prior (existing files are never overwritten), or delete that folder "
            "yourself if you no longer need it.",
        )
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.partial-", dir=out_dir.parent))
    # mkdtemp makes the folder private (0700); a prior is an ordinary folder of the user's.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(staging, 0o777 & ~umask)
    try:
        (staging / "depth").mkdir()
        (staging / "confidence").mkdir()
        views = []
        for i, name in enumerate(prior.names):
            file_name = _view_file(i, name)
            np.save(staging / "depth" / file_name, prior.depths[i].astype(np.float32))
            np.save(staging / "confidence" / file_name, prior.confidences[i].astype(np.float32))
            height, width = prior.depths[i].shape
            views.append(
                {
                    "name": name,
                    "sha256": prior.image_sha256[i] if prior.image_sha256 else None,
                    "width": int(width),
                    "height": int(height),
                    "intrinsics": np.asarray(prior.intrinsics[i], dtype=float).tolist(),
                    "cam_to_world": np.asarray(prior.cam_to_world[i], dtype=float).tolist(),
                    "depth": f"depth/{file_name}",
                    "confidence": f"confidence/{file_name}",
                }
            )
            if prior.lens_models[i] != "pinhole":
                views[-1]["lens_model"] = prior.lens_models[i]
                views[-1]["distortion"] = [float(v) for v in prior.distortion[i]]
            if prior.near_far is not None:
                views[-1]["near"] = float(prior.near_far[i, 0])
                views[-1]["far"] = float(prior.near_far[i, 1])
        _write_ply(staging / "points.ply", prior.points, prior.colors)
        manifest = {
            "format": PRIOR_FORMAT,
            "version": PRIOR_VERSION,
            "backend": prior.backend,
            "settings": prior.settings,
            "settings_hash": settings_hash(prior.settings),
            "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "seconds": {k: float(v) for k, v in prior.seconds.items()},
            "camera_convention": "opencv_c2w",
            "normalization": prior.normalization,
            "images_dir": str(Path(prior.images_dir).resolve()),
            "num_points": int(len(prior.points)),
            "views": views,
        }
        if prior.unregistered:
            manifest["unregistered"] = list(prior.unregistered)
        if prior.quality:
            manifest["quality"] = json.loads(json.dumps(prior.quality, default=_json_value))
        manifest_tmp = staging / (MANIFEST_NAME + ".tmp")
        with open(manifest_tmp, "w", encoding="utf-8") as handle:
            json.dump(manifest, handle, indent=1)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(manifest_tmp, staging / MANIFEST_NAME)
        _fsync_dir(staging)
        # A rename onto an existing non-empty folder fails, so a folder created meanwhile is never replaced.
        os.rename(staging, out_dir)
        _fsync_dir(out_dir.parent)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return out_dir


# ------------------------------------------------------------------------------------------- reading


def is_prior_dir(path: Path) -> bool:
    """True when ``path`` holds a complete prior manifest (content is not verified)."""
    manifest = Path(path) / MANIFEST_NAME
    if not manifest.is_file():
        return False
    try:
        data = json.loads(manifest.read_text())
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and data.get("format") == PRIOR_FORMAT


def read_manifest(prior_dir: Path) -> Dict[str, Any]:
    """The parsed manifest of a prior folder, with format and version checked."""
    prior_dir = Path(prior_dir)
    path = prior_dir / MANIFEST_NAME
    remedy = f"Recompute it with `sparsepose-estimate IMAGES_DIR -o NEW_DIR` (the folder {prior_dir} is left as is)."
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise SparsePoseInputError(f"{prior_dir} has no {MANIFEST_NAME}, so it is not a complete prior.", remedy)
    except ValueError as exc:
        raise SparsePoseInputError(f"{path} is not valid JSON ({exc}).", remedy) from exc
    if not isinstance(data, dict) or data.get("format") != PRIOR_FORMAT:
        raise SparsePoseInputError(f"{path} is not a sparsepose prior manifest.", remedy)
    if data.get("version") != PRIOR_VERSION:
        raise SparsePoseInputError(
            f"{path} has prior format version {data.get('version')}; this sparsepose reads version {PRIOR_VERSION}.",
            remedy,
        )
    return data


def load_prior(prior_dir: Path, images_dir: Optional[Path] = None, verify_images: bool = True) -> ScenePrior:
    """Read a prior folder.

    Args:
        prior_dir: folder written by :func:`save_prior`.
        images_dir: where the images are now (default: the manifest's ``images_dir``).
        verify_images: check every image's SHA-256 against the manifest; a mismatch raises, so a
            prior is never silently used with images it was not computed from.
    """
    import open3d as o3d

    prior_dir = Path(prior_dir)
    manifest = read_manifest(prior_dir)
    images_dir = Path(images_dir) if images_dir is not None else Path(manifest["images_dir"])
    remedy = f"Recompute the prior with `sparsepose-estimate {images_dir} -o NEW_DIR`."
    depths, confs = [], []
    for view in manifest["views"]:
        try:
            depth = np.load(prior_dir / view["depth"])
            conf = np.load(prior_dir / view["confidence"])
        except (OSError, ValueError) as exc:
            raise SparsePoseInputError(f"The prior {prior_dir} has a missing or corrupt map for {view['name']} ({exc}).", remedy) from exc
        if depth.shape != (view["height"], view["width"]):
            raise SparsePoseInputError(
                f"The depth map of {view['name']} in {prior_dir} is {depth.shape}, the manifest says "
                f"{(view['height'], view['width'])}.",
                remedy,
            )
        depths.append(depth.astype(np.float32))
        confs.append(conf.astype(np.float32))
    if verify_images:
        mismatched = []
        for view in manifest["views"]:
            path = images_dir / view["name"]
            if not path.exists():
                raise SparsePoseInputError(
                    f"The prior {prior_dir} was computed from {view['name']}, which is not in {images_dir}.",
                    f"Restore the image or {remedy[0].lower()}{remedy[1:]}",
                )
            if view.get("sha256") and sha256_of_file(path) != view["sha256"]:
                mismatched.append(view["name"])
        if mismatched:
            raise SparsePoseInputError(
                f"The prior {prior_dir} was computed from different images than those now in {images_dir} "
                f"(changed: {', '.join(mismatched)}).",
                remedy,
            )
    cloud = o3d.io.read_point_cloud(str(prior_dir / "points.ply"))
    points = np.asarray(cloud.points, dtype=np.float32).reshape(-1, 3)
    colors = (np.asarray(cloud.colors) * 255.0).round().astype(np.uint8) if cloud.has_colors() else None
    return ScenePrior(
        names=[v["name"] for v in manifest["views"]],
        images_dir=images_dir,
        intrinsics=np.array([v["intrinsics"] for v in manifest["views"]], dtype=np.float64),
        cam_to_world=np.array([v["cam_to_world"] for v in manifest["views"]], dtype=np.float64),
        depths=depths,
        confidences=confs,
        points=points,
        colors=colors,
        image_sha256=[v.get("sha256") or "" for v in manifest["views"]],
        backend=manifest.get("backend", "unknown"),
        settings=manifest.get("settings", {}),
        seconds=manifest.get("seconds", {}),
        normalization=manifest.get("normalization", {"scale": 1.0, "center": [0.0, 0.0, 0.0]}),
        near_far=(
            np.array([[v["near"], v["far"]] for v in manifest["views"]], dtype=np.float64)
            if all("near" in v and "far" in v for v in manifest["views"])
            else None
        ),
        unregistered=list(manifest.get("unregistered", [])),
        quality=dict(manifest.get("quality", {})),
        lens_models=[v.get("lens_model", "pinhole") for v in manifest["views"]],
        distortion=np.array([v.get("distortion", [0.0] * 6) for v in manifest["views"]], dtype=np.float64).reshape(-1, 6),
    )


def prior_matches(prior_dir: Path, image_paths: Sequence[Path], settings: Dict[str, Any]) -> bool:
    """True when the complete prior at ``prior_dir`` was computed from exactly these image files
    (same names, same bytes, same order) with these settings — the cache-reuse test.

    A prior that lists ``unregistered`` views matches when its views plus those names are exactly
    the requested files (registered ones in the requested order, their bytes unchanged)."""
    if not is_prior_dir(prior_dir):
        return False
    try:
        manifest = read_manifest(prior_dir)
    except SparsePoseInputError:
        return False
    views = manifest.get("views", [])
    unregistered = list(manifest.get("unregistered", []))
    if manifest.get("settings_hash") != settings_hash(settings) or len(views) + len(unregistered) != len(image_paths):
        return False
    names = [Path(p).name for p in image_paths]
    if not set(unregistered) <= set(names):
        return False
    kept = [(n, p) for n, p in zip(names, image_paths) if n not in unregistered]
    for view, (name, path) in zip(views, kept):
        if view["name"] != name or view.get("sha256") != sha256_of_file(Path(path)):
            return False
    return True
