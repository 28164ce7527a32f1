"""Readers for posed-image scene folders, all returning one structure in one convention.

Every reader returns :class:`PosedViews`: per-view pinhole intrinsics for the image files as stored
on disk and camera-to-world matrices in the OpenCV convention (x right, y down, z forward). The
dataparser and the pose evaluation both read ground truth through here, so a format is parsed in
exactly one place.

Supported layouts (detected by :func:`detect_scene_format`):

========== ====================================================================================
format     files
========== ====================================================================================
prior      ``manifest.json`` written by ``sparsepose-estimate`` (see ``frontend/scene_prior.py``)
blender    ``transforms_train.json`` (+ ``transforms_val.json``, ``transforms_test.json``)
nerfstudio ``transforms.json``
llff       ``poses_bounds.npy`` + ``images*/``
colmap     ``sparse/0/`` (or ``sparse/``, ``colmap/sparse/0``) + ``images/``
dtu        ``cameras.npz`` (``world_mat_i``) + ``image/``
middlebury ``*_par.txt`` + the images it names
images     a plain folder of photos (no poses: the front end estimates them)
========== ====================================================================================
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Dict, List, Literal, Optional, Sequence

import numpy as np

from sparsepose_method.cameras import OPENGL_TO_OPENCV, PosedViews
from sparsepose_method.errors import SparsePoseInputError
from sparsepose_method.image_files import IMAGE_SUFFIXES, image_size, list_images

SceneFormat = Literal["prior", "blender", "nerfstudio", "llff", "colmap", "dtu", "middlebury", "images"]


def _sizes(paths: Sequence[Path]) -> np.ndarray:
    return np.array([image_size(p) for p in paths], dtype=np.int64).reshape(-1, 2)


def _pinhole(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def _require(path: Path, what: str, remedy: str) -> Path:
    if not path.exists():
        raise SparsePoseInputError(f"{what} {path} does not exist.", remedy)
    return path


def _world_to_cam_to_c2w(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """World-to-camera ``x_c = R x_w + t`` to a ``(4, 4)`` camera-to-world matrix."""
    c2w = np.eye(4)
    c2w[:3, :3] = rotation.T
    c2w[:3, 3] = -rotation.T @ translation
    return c2w


# --------------------------------------------------------------------------------------------- detect


def detect_scene_format(folder: Path) -> SceneFormat:
    """Which layout ``folder`` holds (see the module docstring); raises if none."""
    folder = Path(folder)
    if not folder.exists():
        raise SparsePoseInputError(
            f"The data folder {folder} does not exist.",
            "Pass --data with the folder that holds your photos (or a scene with poses, or a prior "
            "written by sparsepose-estimate).",
        )
    if not folder.is_dir():
        raise SparsePoseInputError(
            f"The data path {folder} is a file, not a folder.",
            "Pass --data with the folder that contains the images, not an image itself.",
        )
    manifest = folder / "manifest.json"
    if manifest.exists():
        return "prior"
    if (folder / "transforms_train.json").exists():
        return "blender"
    if (folder / "transforms.json").exists():
        return "nerfstudio"
    if (folder / "poses_bounds.npy").exists():
        return "llff"
    if _colmap_model_dir(folder) is not None:
        return "colmap"
    if (folder / "cameras.npz").exists():
        return "dtu"
    if sorted(folder.glob("*_par.txt")):
        return "middlebury"
    if list_images(folder):
        return "images"
    if (folder / "images").is_dir() and list_images(folder / "images"):
        return "images"
    raise SparsePoseInputError(
        f"The folder {folder} holds no images and no known scene layout.",
        "Point --data at a folder of photos (.png/.jpg), or at a scene with poses (LLFF poses_bounds.npy, "
        "Blender transforms_*.json, nerfstudio transforms.json, COLMAP sparse/0, DTU cameras.npz, "
        "Middlebury *_par.txt), or at a prior folder written by sparsepose-estimate.",
    )


def read_posed_views(folder: Path, scene_format: Optional[SceneFormat] = None, **kwargs) -> PosedViews:
    """Read any supported posed layout. ``kwargs`` go to the format's reader (e.g. ``images_subdir``)."""
    folder = Path(folder).resolve()
    scene_format = scene_format or detect_scene_format(folder)
    readers = {
        "blender": read_blender,
        "nerfstudio": read_nerfstudio_transforms,
        "llff": read_llff,
        "colmap": read_colmap,
        "dtu": read_dtu,
        "middlebury": read_middlebury,
    }
    if scene_format == "prior":
        from sparsepose_method.frontend.scene_prior import load_prior

        return load_prior(folder).as_posed_views()
    if scene_format == "images":
        raise SparsePoseInputError(
            f"The folder {folder} holds photos without camera poses.",
            "Estimate them first with `sparsepose-estimate {folder} -o PRIOR_DIR`, or train directly on the "
            "folder (the dataparser runs the front end for you).",
        )
    return readers[scene_format](folder, **kwargs)


# ---------------------------------------------------------------------------------------------- llff


def _pick_llff_images_dir(folder: Path, images_subdir: Optional[str], max_side: int) -> Path:
    if images_subdir is not None:
        return _require(folder / images_subdir, "The images folder", "Check --images-subdir.")
    candidates = [d for d in folder.iterdir() if d.is_dir() and re.fullmatch(r"images(_\d+)?", d.name)]
    candidates = [d for d in candidates if list_images(d)]
    if not candidates:
        raise SparsePoseInputError(
            f"The LLFF scene {folder} has poses_bounds.npy but no images/ or images_N/ folder with images.",
            "Put the photos in images/ (or a downscaled copy in images_8/ etc.) next to poses_bounds.npy.",
        )
    sized = [(max(image_size(list_images(d)[0])), d) for d in candidates]
    fitting = [s for s in sized if s[0] <= max_side]
    return max(fitting)[1] if fitting else min(sized)[1]


def read_llff(folder: Path, images_subdir: Optional[str] = None, max_side: int = 1600) -> PosedViews:
    """LLFF ``poses_bounds.npy``: rows of a 3x5 ``[R | C | hwf]`` (columns down, right, back) + near/far.

    ``hwf`` refers to the original capture; intrinsics are rescaled to the chosen images folder
    (``images_subdir``, else the largest ``images*`` folder whose longer side is at most ``max_side``).
    """
    folder = Path(folder)
    raw = np.load(folder / "poses_bounds.npy")
    if raw.ndim != 2 or raw.shape[1] != 17:
        raise SparsePoseInputError(
            f"{folder / 'poses_bounds.npy'} has shape {raw.shape}; LLFF expects (N, 17).",
            "Regenerate it with LLFF's imgs2poses.py, or use another pose format.",
        )
    images_dir = _pick_llff_images_dir(folder, images_subdir, max_side)
    paths = list_images(images_dir)
    if len(paths) != raw.shape[0]:
        raise SparsePoseInputError(
            f"{folder / 'poses_bounds.npy'} has {raw.shape[0]} poses but {images_dir} has {len(paths)} images.",
            "The pose file must list exactly one pose per image in that folder (sorted by name); remove extra "
            "images or regenerate the poses.",
        )
    mats = raw[:, :15].reshape(-1, 3, 5)
    height0, width0, focal0 = mats[0, :, 4]
    sizes = _sizes(paths)
    scale = sizes[:, 0] / width0
    # LLFF columns are (down, right, back); OpenCV wants (right, down, forward).
    rot = np.stack([mats[:, :, 1], mats[:, :, 0], -mats[:, :, 2]], axis=-1)
    c2w = np.tile(np.eye(4), (len(paths), 1, 1))
    c2w[:, :3, :3] = rot
    c2w[:, :3, 3] = mats[:, :, 3]
    intr = np.stack(
        [_pinhole(focal0 * s, focal0 * s, w / 2.0, h / 2.0) for s, (w, h) in zip(scale, sizes)]
    )
    return PosedViews(
        names=[p.name for p in paths],
        image_paths=[p.resolve() for p in paths],
        intrinsics=intr,
        cam_to_world=c2w,
        image_sizes=sizes,
        source_format="llff",
        depth_bounds=raw[:, 15:17].astype(np.float64),
    )


# --------------------------------------------------------------------------------- blender/nerfstudio


def _frame_image_path(folder: Path, file_path: str) -> Path:
    path = (folder / file_path).resolve()
    if path.suffix.lower() in IMAGE_SUFFIXES and path.exists():
        return path
    for suffix in IMAGE_SUFFIXES:
        candidate = path.with_name(path.name + suffix)
        if candidate.exists():
            return candidate
    raise SparsePoseInputError(
        f"The image {file_path!r} listed in {folder}'s transforms file does not exist.",
        "Fix the file_path entries or restore the missing image.",
    )


def read_blender(folder: Path) -> PosedViews:
    """NeRF-synthetic ``transforms_{train,val,test}.json`` (OpenGL c2w, ``camera_angle_x``)."""
    folder = Path(folder)
    names: List[str] = []
    paths: List[Path] = []
    c2ws: List[np.ndarray] = []
    intrs: List[np.ndarray] = []
    sizes: List[tuple] = []
    splits: Dict[str, List[int]] = {}
    for split in ("train", "val", "test"):
        meta_path = folder / f"transforms_{split}.json"
        if not meta_path.exists():
            continue
        meta = json.loads(meta_path.read_text())
        splits[split] = []
        for frame in meta["frames"]:
            path = _frame_image_path(folder, frame["file_path"])
            width, height = image_size(path)
            focal = 0.5 * width / np.tan(0.5 * float(meta["camera_angle_x"]))
            splits[split].append(len(names))
            # Blender splits reuse file names (train/r_0, test/r_0): keep the folder in the name.
            names.append(str(path.relative_to(folder.resolve())))
            paths.append(path)
            c2ws.append(np.asarray(frame["transform_matrix"], dtype=np.float64) @ OPENGL_TO_OPENCV)
            intrs.append(_pinhole(focal, focal, width / 2.0, height / 2.0))
            sizes.append((width, height))
    return PosedViews.from_lists(names, paths, intrs, c2ws, sizes, "blender", splits=splits)


def read_nerfstudio_transforms(folder: Path) -> PosedViews:
    """nerfstudio ``transforms.json`` (OpenGL c2w; intrinsics per frame or shared at the top level).

    Distortion parameters are not supported: images must be undistorted (a clear error otherwise).
    """
    folder = Path(folder)
    meta = json.loads((folder / "transforms.json").read_text())
    frames = meta.get("frames", [])
    if not frames:
        raise SparsePoseInputError(
            f"{folder / 'transforms.json'} lists no frames.", "Add frames or point --data at another folder."
        )
    distortion_keys = ("k1", "k2", "k3", "k4", "p1", "p2")
    names, paths, c2ws, intrs, sizes = [], [], [], [], []
    for frame in frames:
        def get(key: str, frame=frame):
            value = frame.get(key, meta.get(key))
            if value is None:
                raise SparsePoseInputError(
                    f"{folder / 'transforms.json'} has no {key!r} for frame {frame.get('file_path')}.",
                    "Each frame (or the file's top level) needs fl_x, fl_y, cx, cy, w, h.",
                )
            return float(value)

        if any(abs(float(frame.get(k, meta.get(k, 0.0)) or 0.0)) > 0 for k in distortion_keys):
            raise SparsePoseInputError(
                f"{folder / 'transforms.json'} has lens distortion for frame {frame.get('file_path')}.",
                "Undistort the images first (e.g. ns-process-data does) so that a pinhole model holds.",
            )
        path = _frame_image_path(folder, frame["file_path"])
        width, height = image_size(path)
        sx, sy = width / get("w"), height / get("h")
        names.append(path.name)
        paths.append(path)
        c2ws.append(np.asarray(frame["transform_matrix"], dtype=np.float64) @ OPENGL_TO_OPENCV)
        intrs.append(_pinhole(get("fl_x") * sx, get("fl_y") * sy, get("cx") * sx, get("cy") * sy))
        sizes.append((width, height))
    c2ws = [np.concatenate([c, [[0, 0, 0, 1.0]]]) if c.shape[0] == 3 else c for c in c2ws]
    return PosedViews.from_lists(names, paths, intrs, c2ws, sizes, "nerfstudio")


# --------------------------------------------------------------------------------------------- colmap


def _colmap_model_dir(folder: Path) -> Optional[Path]:
    for candidate in (folder / "sparse" / "0", folder / "sparse", folder / "colmap" / "sparse" / "0"):
        if any((candidate / f"images{ext}").exists() for ext in (".bin", ".txt")):
            return candidate
    return None


def read_colmap(folder: Path, model_dir: Optional[Path] = None, images_dir: Optional[Path] = None) -> PosedViews:
    """A COLMAP model read with pycolmap (pinhole-like cameras only; distortion must be undone first)."""
    import pycolmap

    folder = Path(folder)
    model_dir = Path(model_dir) if model_dir is not None else _colmap_model_dir(folder)
    if model_dir is None:
        raise SparsePoseInputError(
            f"No COLMAP model (sparse/0/images.bin or .txt) under {folder}.", "Run COLMAP's mapper first."
        )
    images_dir = Path(images_dir) if images_dir is not None else folder / "images"
    recon = pycolmap.Reconstruction(str(model_dir))
    entries = sorted(recon.images.values(), key=lambda im: im.name)
    names, paths, c2ws, intrs, sizes = [], [], [], [], []
    for image in entries:
        camera = recon.cameras[image.camera_id]
        model = camera.model.name
        params = list(camera.params)
        if model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL") and (model == "SIMPLE_PINHOLE" or abs(params[3]) < 1e-9):
            fx = fy = params[0]
            cx, cy = params[1], params[2]
        elif model == "PINHOLE":
            fx, fy, cx, cy = params[:4]
        else:
            raise SparsePoseInputError(
                f"The COLMAP camera of {image.name} uses the {model} model with distortion.",
                "Undistort the model first (colmap image_undistorter) and point --data at the result.",
            )
        path = images_dir / image.name
        _require(path, "The image", f"COLMAP lists {image.name}; put the images in {images_dir}.")
        width, height = image_size(path)
        sx, sy = width / camera.width, height / camera.height
        cam_from_world = image.cam_from_world() if callable(image.cam_from_world) else image.cam_from_world
        w2c = np.asarray(cam_from_world.matrix())
        names.append(Path(image.name).name)
        paths.append(path.resolve())
        c2ws.append(_world_to_cam_to_c2w(w2c[:3, :3], w2c[:3, 3]))
        intrs.append(_pinhole(fx * sx, fy * sy, cx * sx, cy * sy))
        sizes.append((width, height))
    if not names:
        raise SparsePoseInputError(f"The COLMAP model in {model_dir} has no registered images.", "Re-run the mapper.")
    return PosedViews.from_lists(names, paths, intrs, c2ws, sizes, "colmap")


# --------------------------------------------------------------------------------------------- dtu


def _decompose_projection(projection: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``P = K [R | t]`` (3x4) to ``K`` (3x3, positive diagonal) and the ``(4, 4)`` camera-to-world."""
    import cv2

    k, rot, center_h = cv2.decomposeProjectionMatrix(projection)[:3]
    k = k / k[2, 2]
    center = (center_h[:3] / center_h[3]).ravel()
    c2w = np.eye(4)
    c2w[:3, :3] = rot.T
    c2w[:3, 3] = center
    return k, c2w


def read_dtu(
    folder: Path,
    images_subdir: str = "image",
    crop_offset: tuple[float, float] = (200.0, 0.0),
    original_size: tuple[int, int] = (1600, 1200),
) -> PosedViews:
    """DTU ``cameras.npz`` (``world_mat_i`` = K[R|t] for the original 1600x1200 images).

    Image crops like MonoSDF's 384x384 are handled by shifting the principal point by ``crop_offset``
    (applied only when the stored images are not ``original_size``) and scaling by height.
    """
    folder = Path(folder)
    cams = np.load(folder / "cameras.npz")
    images_dir = _require(folder / images_subdir, "The DTU images folder", "Put the images in image/.")
    paths = list_images(images_dir)
    n_mats = len([k for k in cams.files if k.startswith("world_mat_") and "inv" not in k])
    if n_mats != len(paths):
        raise SparsePoseInputError(
            f"{folder / 'cameras.npz'} has {n_mats} cameras but {images_dir} has {len(paths)} images.",
            "Each image (sorted by name) needs its world_mat_i; remove extra images or fix the file.",
        )
    sizes = _sizes(paths)
    intrs, c2ws = [], []
    for i, (width, height) in enumerate(sizes):
        k, c2w = _decompose_projection(cams[f"world_mat_{i}"][:3, :4].astype(np.float64))
        if (width, height) != tuple(original_size):
            k[0, 2] -= crop_offset[0]
            k[1, 2] -= crop_offset[1]
            k[:2] *= height / original_size[1]
        intrs.append(k)
        c2ws.append(c2w)
    return PosedViews(
        names=[p.name for p in paths],
        image_paths=[p.resolve() for p in paths],
        intrinsics=np.stack(intrs),
        cam_to_world=np.stack(c2ws),
        image_sizes=sizes,
        source_format="dtu",
    )


# --------------------------------------------------------------------------------------- middlebury


def read_middlebury(folder: Path) -> PosedViews:
    """Middlebury multi-view ``*_par.txt``: per line ``name k11..k33 r11..r33 t1 t2 t3``, ``x = K[R|t]X``."""
    folder = Path(folder)
    par_files = sorted(folder.glob("*_par.txt"))
    lines = [ln.split() for ln in par_files[0].read_text().splitlines()[1:] if ln.strip()]
    names, paths, c2ws, intrs = [], [], [], []
    for fields_ in lines:
        if len(fields_) != 22:
            raise SparsePoseInputError(
                f"{par_files[0]} has a line with {len(fields_)} fields; expected 22 (name, K, R, t).",
                "Restore the original Middlebury parameter file.",
            )
        values = np.array(fields_[1:], dtype=np.float64)
        path = _require(folder / fields_[0], "The image", f"{par_files[0].name} lists it; restore it.")
        names.append(fields_[0])
        paths.append(path.resolve())
        intrs.append(values[:9].reshape(3, 3))
        c2ws.append(_world_to_cam_to_c2w(values[9:18].reshape(3, 3), values[18:21]))
    order = np.argsort(names)
    return PosedViews(
        names=[names[i] for i in order],
        image_paths=[paths[i] for i in order],
        intrinsics=np.stack(intrs)[order],
        cam_to_world=np.stack(c2ws)[order],
        image_sizes=_sizes([paths[i] for i in order]),
        source_format="middlebury",
    )
