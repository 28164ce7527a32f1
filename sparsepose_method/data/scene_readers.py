"""Readers for posed-image scene folders, all returning one structure in one convention.

Every reader returns :class:`PosedViews`: per-view pinhole intrinsics and lens distortion
(:mod:`sparsepose_method.lens`) for the image files as stored on disk and camera-to-world matrices in
the OpenCV convention (x right, y down, z forward). The
dataparser and the pose evaluation both read ground truth through here, so a format is parsed in
exactly one place.

Supported layouts (detected by :func:`detect_scene_format`):

========== ====================================================================================
format     files
========== ====================================================================================
prior      ``manifest.json`` written by ``sparsepose-estimate`` (see ``frontend/scene_prior.py``)
blender    ``transforms_train.json`` (+ ``transforms_val.json``, ``transforms_test.json``)
nerfstudio ``transforms.json`` (+ ``images_N/``, per-frame ``mask_path``, ``depth_file_path``)
llff       ``poses_bounds.npy`` + ``images*/`` (+ ``masks/``)
colmap     ``sparse/0/`` (or ``sparse/``, ``colmap/sparse/0``) + ``images*/`` (+ ``masks/``)
dtu        ``cameras.npz`` (``world_mat_i``) + ``image/``
middlebury ``*_par.txt`` + the images it names
images     a plain folder of photos (no poses: the front end estimates them)
========== ====================================================================================

Image folders follow nerfstudio's conventions: ``images_N/`` holds the photos downscaled N times (as
``ns-process-data`` writes them, also when ``images/`` itself was not kept), masks and depth maps
downscaled alike live in ``masks_N/`` and ``depths_N/``. Which factor is read is
:func:`choose_downscale_factor`'s rule; the intrinsics are scaled from the size the calibration states
to the size of the files read.

Map: image folders and sizes (:func:`downscale_factor_of`, :func:`choose_downscale_factor`,
:func:`image_folders`, :func:`check_image_sizes` with :func:`aspect_mismatches` /
:func:`minority_sizes`); which format a folder holds (:func:`foreign_layout` for nerfstudio layouts
refused, :func:`detect_scene_format`); :func:`read_posed_views` dispatching to one reader per format
(:func:`read_llff`, :func:`read_blender`, :func:`read_nerfstudio_transforms`, :func:`read_colmap` with
:func:`colmap_camera_lens`, :func:`read_dtu`, :func:`read_middlebury`), with the shared
:func:`pick_images_dir`, :func:`folder_masks` and :func:`downscaled_path`.
"""

from __future__ import annotations

import json
import re
from pathlib import Path, PurePath
from typing import Callable, Dict, List, Literal, Optional, Sequence, Tuple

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


# ------------------------------------------------------------------------------- image folders, sizes

DEFAULT_MAX_SIDE = 1600
"""nerfstudio's ``MAX_AUTO_RESOLUTION``: the longest image side its parser reads without being told."""


def downscale_factor_of(folder_name: str, base: str = "images") -> Optional[int]:
    """The downscale factor a folder's name says in nerfstudio's convention: 1 for ``base``, ``N`` for
    ``base_N`` (``N >= 1``), None for any other name."""
    if folder_name == base:
        return 1
    match = re.fullmatch(re.escape(base) + r"_(\d+)", folder_name)
    return int(match.group(1)) if match and int(match.group(1)) >= 1 else None


def choose_downscale_factor(
    sizes: Dict[int, Tuple[int, int]], requested: Optional[int] = None, max_side: int = DEFAULT_MAX_SIDE
) -> Optional[int]:
    """Which of the available downscaled copies of a dataset's images to read.

    Args:
        sizes: downscale factor -> ``(width, height)`` of that folder's images, for the folders present
            (1: ``images/``, N: ``images_N/``).
        requested: an explicit factor (``--downscale-factor``), used when present.
        max_side: the longest image side wanted.

    Returns:
        ``requested``; else the factor of the largest images whose longer side is at most ``max_side``;
        else (none is that small) the factor of the smallest images, which the dataparser downscales
        further on load. None when ``requested`` is not among ``sizes``.

    Convention: nerfstudio's parser takes the factor 1, 2, 4, ... the first of whose images fits
    ``max_side`` (1600 px), stopping at the first missing folder, and needs ``images/`` to measure; this
    rule picks the same folder whenever every folder nerfstudio walks through is present, and needs no
    ``images/``.
    """
    if requested is not None:
        return requested if requested in sizes else None
    if not sizes:
        raise ValueError("choose_downscale_factor needs at least one folder")
    fitting = [factor for factor, (width, height) in sizes.items() if max(width, height) <= max_side]
    if fitting:
        return min(fitting, key=lambda f: (-max(sizes[f]), f))
    return min(sizes, key=lambda f: (max(sizes[f]), f))


def image_folders(folder: Path, base: str = "images") -> Dict[int, Path]:
    """Downscale factor -> folder for the ``base`` and ``base_N`` folders directly in ``folder``."""
    found = {}
    for child in sorted(Path(folder).iterdir()):
        factor = downscale_factor_of(child.name, base) if child.is_dir() else None
        if factor is not None:
            found[factor] = child
    return found


def _pick_factor(sizes: Dict[int, Tuple[int, int]], requested: Optional[int], max_side: int, where: str) -> int:
    """:func:`choose_downscale_factor`, with the error a requested factor without its folder gives."""
    if not sizes:
        raise SparsePoseInputError(
            f"{where} has none of its images in images/ or an images_N/ folder.",
            "Put the photos (or the copies ns-process-data downscales into images_2/, images_4/, images_8/) "
            "where the dataset's files say they are.",
        )
    factor = choose_downscale_factor(sizes, requested, max_side)
    if factor is None:
        have = ", ".join("images/" if f == 1 else f"images_{f}/" for f in sorted(sizes))
        raise SparsePoseInputError(
            f"--downscale-factor {requested} asks for the images in images_{requested}/, but {where} has its "
            f"images in {have} only.",
            f"Pass one of the factors present ({', '.join(str(f) for f in sorted(sizes))}), or leave "
            "--downscale-factor out to read the largest images within --max-image-side.",
        )
    return factor


def aspect_mismatches(measured: np.ndarray, stated: np.ndarray, tolerance_px: float = 1.0) -> List[int]:
    """Views whose image files are not a uniform scaling of the size their calibration states.

    Args:
        measured: ``(N, 2)`` ``(width, height)`` of the image files.
        stated: ``(N, 2)`` or ``(2,)`` ``(width, height)`` the calibration describes.
        tolerance_px: how far (pixels of the file) the height may be from the stated height scaled by
            the widths' ratio; downscaling rounds each side on its own.

    Returns:
        Indices of the views whose aspect differs (e.g. a photo rotated by 90 degrees).

    Convention: a stated size with a zero side matches nothing.
    """
    measured = np.asarray(measured, dtype=np.float64).reshape(-1, 2)
    stated = np.broadcast_to(np.asarray(stated, dtype=np.float64).reshape(-1, 2), measured.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        expected_height = stated[:, 1] * measured[:, 0] / stated[:, 0]
        off = ~(np.abs(measured[:, 1] - expected_height) <= np.maximum(tolerance_px, 0.01 * measured[:, 1]))
    return [int(i) for i in np.flatnonzero(off | (stated.min(axis=1) <= 0))]


def minority_sizes(measured: np.ndarray) -> Tuple[Tuple[int, int], List[int]]:
    """The most common ``(width, height)`` of ``(N, 2)`` sizes and the indices of the views of other
    sizes. Convention: a tie goes to the size that comes first."""
    measured = np.asarray(measured, dtype=np.int64).reshape(-1, 2)
    keys = [tuple(int(v) for v in row) for row in measured]
    counts: Dict[Tuple[int, int], int] = {}
    for key in keys:
        counts[key] = counts.get(key, 0) + 1
    majority = max(counts, key=lambda k: (counts[k], -keys.index(k)))
    return majority, [i for i, key in enumerate(keys) if key != majority]


def _listing(names: Sequence[str], sizes: np.ndarray, indices: Sequence[int], most: int = 6) -> str:
    shown = [f"{names[i]} ({sizes[i][0]}x{sizes[i][1]})" for i in indices[:most]]
    more = len(indices) - len(shown)
    return ", ".join(shown) + (f" and {more} more" if more > 0 else "")


def check_image_sizes(
    names: Sequence[str], measured: np.ndarray, where: str, stated: Optional[np.ndarray] = None, shared: bool = False
) -> None:
    """Refuse image files whose size does not fit the calibration, naming them, before anything else runs.

    ``stated``: ``(N, 2)`` or ``(2,)`` sizes the calibration describes (each file may be a uniform
    downscaling of it); ``shared``: the format has one calibration for all images (LLFF, DTU), so every
    file must also have the size most of them have.
    """
    measured = np.asarray(measured, dtype=np.int64).reshape(-1, 2)
    if stated is not None:
        odd = aspect_mismatches(measured, stated)
        if odd:
            stated_rows = np.broadcast_to(np.asarray(stated, dtype=np.float64).reshape(-1, 2), measured.shape)
            first = stated_rows[odd[0]]
            raise SparsePoseInputError(
                f"{where} describes {first[0]:g}x{first[1]:g} images (or copies of them downscaled alike), but "
                f"{_listing(names, measured, odd)} {'has' if len(odd) == 1 else 'have'} another shape.",
                "Use the images the calibration was made for (a photo turned by 90 degrees, cropped or resized "
                "to another aspect does not fit it), or remove those from the dataset and its pose file.",
            )
    if shared:
        majority, odd = minority_sizes(measured)
        if odd:
            raise SparsePoseInputError(
                f"{where} describes one camera for all images, and {len(measured) - len(odd)} of {len(measured)} "
                f"are {majority[0]}x{majority[1]}, but {_listing(names, measured, odd)} "
                f"{'is' if len(odd) == 1 else 'are'} not.",
                f"Resize those to {majority[0]}x{majority[1]} (or use the copies the poses were made for), or "
                "re-run the pose estimation on the current images.",
            )


# ----------------------------------------------------------------------------- other tools' layouts


def _first_frame(meta_path: Path) -> dict:
    try:
        frames = json.loads(meta_path.read_text()).get("frames") or [{}]
    except (OSError, ValueError, AttributeError):
        return {}
    return frames[0] if isinstance(frames[0], dict) else {}


# nerfstudio's other dataparsers' layouts, each refused with why and what to do instead: (subcommand,
# test of a folder, reason, remedy). The table in docs/dataparsers.md lists these and the layouts read.
FOREIGN_LAYOUTS: Tuple[Tuple[str, Callable[[Path], bool], str, str], ...] = (
    ("dnerf-data", lambda f: (f / "transforms_train.json").is_file() and "time" in _first_frame(f / "transforms_train.json"),
     "a D-NeRF dynamic scene (its frames carry a time): sparsepose's radiance field is static",
     "Train a dynamic method on it (nerfstudio's tensorf/dnerf-style methods), or keep only frames of one time."),
    ("dycheck-data", lambda f: (f / "dataset.json").is_file() and (f / "scene.json").is_file(),
     "a DyCheck (iPhone) dynamic capture: sparsepose's radiance field is static",
     "Train a dynamic method on it, or give sparsepose still photos of a still scene."),
    ("nuscenes-data", lambda f: any(d.is_dir() and d.name.startswith("v1.0-") for d in f.iterdir()),
     "a nuScenes driving log: moving cameras on a car among moving objects, read through nuscenes-devkit",
     "Use nerfstudio's nuscenes-data with a method made for it; sparsepose expects a few photos of one still scene."),
    ("phototourism-data", lambda f: (f / "dense" / "sparse").is_dir() and (f / "dense" / "images").is_dir(),
     "a Phototourism scene, whose COLMAP model and images are in dense/",
     "Pass --data FOLDER/dense: it is a COLMAP model (dense/sparse) with its images (dense/images), which "
     "sparsepose reads (the photos' differing appearance is then one scene's, without nerfstudio-W's "
     "per-image appearance)."),
    ("scannet-data", lambda f: all((f / d).is_dir() for d in ("color", "pose", "intrinsic")),
     "a ScanNet scan (color/, depth/, pose/, intrinsic/), a layout sparsepose does not read",
     "Write its cameras as a transforms.json (nerfstudio's scannet-data parser has the conventions), or point "
     "--data at color/ alone to let the front end estimate the poses of a few of its photos."),
    ("scannetpp-data", lambda f: (f / "dslr" / "nerfstudio" / "transforms.json").is_file(),
     "a ScanNet++ scene, whose transforms.json (dslr/nerfstudio/) names images in another folder (dslr/resized_images/)",
     "Copy dslr/nerfstudio/transforms.json next to the images it names (file_path relative to it), and pass "
     "that folder as --data."),
    ("sdfstudio-data", lambda f: (f / "meta_data.json").is_file(),
     "an SDFStudio dataset (meta_data.json), a layout sparsepose does not read",
     "Write its cameras as a transforms.json (camtoworld is OpenGL's c2w, intrinsics its fl/cx/cy), or use "
     "sdfstudio's own methods."),
    ("sitcoms3d-data", lambda f: (f / "cameras.json").is_file(),
     "a Sitcoms3D scene (cameras.json with panoptic segmentations), a layout sparsepose does not read",
     "Write its cameras as a transforms.json, or point --data at its images/ for the front end."),
    ("nerfosr-data", lambda f: (f / "final").is_dir() and any((d / "pose").is_dir() for d in (f / "final").iterdir()),
     "a NeRF-OSR outdoor relighting scene (final/<split>/pose, intrinsics): sparsepose does not read it",
     "Write its cameras as a transforms.json, or use nerfstudio's nerfosr-data with a method made for it."),
    ("arkit-data", lambda f: any(d.is_dir() and d.name.endswith("_frames") and (d / "lowres_wide.traj").is_file()
                                 for d in f.iterdir()),
     "an ARKitScenes capture (<video>_frames/lowres_wide.traj), a layout sparsepose does not read",
     "Write its cameras as a transforms.json (nerfstudio's arkit-data parser has the conventions), or point "
     "--data at <video>_frames/lowres_wide for the front end."),
)


def foreign_layout(folder: Path) -> Optional[Tuple[str, str, str]]:
    """``(nerfstudio subcommand, reason, remedy)`` when ``folder`` holds one of nerfstudio's other
    dataparsers' layouts that sparsepose refuses (:data:`FOREIGN_LAYOUTS`), else None."""
    for parser, holds, reason, remedy in FOREIGN_LAYOUTS:
        if holds(folder):
            return parser, reason, remedy
    return None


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
    if folder.is_file() and folder.suffix == ".npz":
        raise SparsePoseInputError(
            f"The data path {folder} is an .npz file: the layout of nerfstudio's minimal-parser (cameras already "
            "parsed and normalized, written for its tests), which sparsepose does not read.",
            "Pass the dataset the .npz was made from (a folder with transforms.json, a COLMAP model, ...).",
        )
    if not folder.is_dir():
        raise SparsePoseInputError(
            f"The data path {folder} is a file, not a folder.",
            "Pass --data with the folder that contains the images, not an image itself.",
        )
    manifest = folder / "manifest.json"
    if manifest.exists():
        return "prior"
    foreign = foreign_layout(folder)
    if foreign is not None:
        parser, reason, remedy = foreign
        raise SparsePoseInputError(f"{folder} holds {reason} (nerfstudio reads it with {parser}).", remedy)
    if (folder / "transforms_train.json").exists():
        return "blender"
    if (folder / "transforms.json").exists():
        return "nerfstudio"
    if (folder / "poses_bounds.npy").exists():
        return "llff"
    if colmap_model_dir(folder) is not None:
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


def read_posed_views(
    folder: Path, scene_format: Optional[SceneFormat] = None, downscale_factor: Optional[int] = None,
    max_side: int = DEFAULT_MAX_SIDE, **kwargs,
) -> PosedViews:
    """Read any supported posed layout. ``downscale_factor`` and ``max_side`` choose the ``images_N/``
    folder of the formats that have them (transforms.json, LLFF, COLMAP: :func:`choose_downscale_factor`);
    ``kwargs`` go to the format's reader (e.g. ``images_subdir``)."""
    folder = Path(folder).resolve()
    scene_format = scene_format or detect_scene_format(folder)
    if scene_format in ("nerfstudio", "llff", "colmap"):
        kwargs.update(downscale_factor=downscale_factor, max_side=max_side)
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


def _first_image_sizes(folders: Dict[int, Path]) -> Dict[int, Tuple[int, int]]:
    """Factor -> size of the first image (by name) of each folder that holds images."""
    return {f: image_size(list_images(d)[0]) for f, d in folders.items() if list_images(d)}


def pick_images_dir(
    folder: Path, images_subdir: Optional[str] = None, downscale_factor: Optional[int] = None,
    max_side: int = DEFAULT_MAX_SIDE,
) -> Path:
    """The images folder of an LLFF or COLMAP scene: ``images_subdir`` when given, else the ``images/``
    or ``images_N/`` folder :func:`choose_downscale_factor` picks."""
    if images_subdir is not None:
        return _require(folder / images_subdir, "The images folder", "Check --images-subdir.")
    folders = image_folders(folder)
    factor = _pick_factor(_first_image_sizes(folders), downscale_factor, max_side, str(folder))
    return folders[factor]


def folder_masks(folder: Path, images_dir: Path, image_names: Sequence[str]) -> Optional[List[Path]]:
    """The masks of an LLFF or COLMAP scene's images, as nerfstudio's COLMAP parser reads them: for the
    image ``images[_N]/a/b.jpg``, ``masks_N/a/b.png`` (the copy downscaled alike) or else
    ``masks/a/b.png`` (or the image's own file name there); None when the scene has no ``masks/`` or
    ``masks_N/`` folder. 0 in a mask marks a pixel to ignore."""
    factor = downscale_factor_of(images_dir.name) or 1
    roots = [folder / f"masks_{factor}"] if factor > 1 else []
    roots = [r for r in roots + [folder / "masks"] if r.is_dir()]
    if not roots:
        return None
    found, missing = [], []
    for name in image_names:
        options = [r / Path(name).with_suffix(".png") for r in roots] + [r / name for r in roots]
        path = next((p for p in options if p.is_file()), None)
        found.append(path)
        if path is None:
            missing.append(name)
    if missing:
        raise SparsePoseInputError(
            f"{folder} has a masks folder ({roots[-1].name}/), but no mask for {', '.join(missing[:6])}"
            + (f" and {len(missing) - 6} more" if len(missing) > 6 else "") + ".",
            "Give every image a mask of its own name with .png (0 where a pixel is to be ignored, e.g. "
            "masks/IMG_0001.png for images/IMG_0001.jpg), or move the masks folder away to use no masks.",
        )
    return [p.resolve() for p in found]


def read_llff(
    folder: Path, images_subdir: Optional[str] = None, downscale_factor: Optional[int] = None,
    max_side: int = DEFAULT_MAX_SIDE,
) -> PosedViews:
    """LLFF ``poses_bounds.npy``: rows of a 3x5 ``[R | C | hwf]`` (columns down, right, back) + near/far.

    ``hwf`` refers to the original capture; intrinsics are rescaled to the chosen images folder
    (``images_subdir``, else :func:`pick_images_dir`'s). Every image must have one size, of the
    aspect ``hwf`` states (:func:`check_image_sizes`). Masks: :func:`folder_masks`.
    """
    folder = Path(folder)
    raw = np.load(folder / "poses_bounds.npy")
    if raw.ndim != 2 or raw.shape[1] != 17:
        raise SparsePoseInputError(
            f"{folder / 'poses_bounds.npy'} has shape {raw.shape}; LLFF expects (N, 17).",
            "Regenerate it with LLFF's imgs2poses.py, or use another pose format.",
        )
    images_dir = pick_images_dir(folder, images_subdir, downscale_factor, max_side)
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
    check_image_sizes([p.name for p in paths], sizes, f"The LLFF calibration ({folder / 'poses_bounds.npy'})",
                      stated=np.array([width0, height0]), shared=True)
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
        mask_paths=folder_masks(folder, images_dir, [p.name for p in paths]),
    )


# --------------------------------------------------------------------------------- blender/nerfstudio


def _existing_image(path: Path) -> Optional[Path]:
    """``path`` when it is an image file, else ``path`` + an image suffix that exists (instant-ngp's
    file_path entries may leave the suffix out), else None."""
    if path.suffix.lower() in IMAGE_SUFFIXES and path.exists():
        return path
    return next((c for c in (path.with_name(path.name + s) for s in IMAGE_SUFFIXES) if c.exists()), None)


def downscaled_path(folder: Path, file_path: str, factor: int, prefix: str = "images") -> Path:
    """nerfstudio's ``_get_fname``: ``folder / file_path`` at factor 1, else ``folder / f"{prefix}_{factor}"
    / name`` (ns-process-data keeps one folder per factor, whatever folder ``file_path`` names)."""
    return (folder / file_path) if factor == 1 else folder / f"{prefix}_{factor}" / PurePath(file_path).name


def _frame_image_path(folder: Path, file_path: str, factor: int = 1) -> Path:
    path = _existing_image(downscaled_path(folder, file_path, factor))
    if path is None:
        where = f" (read from images_{factor}/, as the dataset's images are)" if factor > 1 else ""
        raise SparsePoseInputError(
            f"The image {file_path!r}{where} listed in {folder}'s transforms file does not exist.",
            "Fix the file_path entries or restore the missing image.",
        )
    return path.resolve()


def _transforms_factor(folder: Path, file_path: str, requested: Optional[int], max_side: int) -> int:
    """The downscale factor a transforms.json dataset is read at, from the images of its first frame
    (``file_path`` itself and its copies in ``images_N/``)."""
    candidates = {1: _existing_image(folder / file_path)}
    for factor in image_folders(folder):
        if factor > 1:
            candidates[factor] = _existing_image(downscaled_path(folder, file_path, factor))
    sizes = {f: image_size(p) for f, p in candidates.items() if p is not None}
    if not sizes:
        raise SparsePoseInputError(
            f"The image {file_path!r} listed in {folder}'s transforms file does not exist, nor a downscaled copy "
            "of it in an images_N/ folder.",
            "Fix the file_path entries or restore the missing image (ns-process-data writes images/ and "
            "images_2/, images_4/, images_8/ copies; any one of them is enough).",
        )
    return _pick_factor(sizes, requested, max_side, f"{folder}'s transforms file")


def _frame_file(folder: Path, relative: str, factor: int, prefix: str, what: str, key: str) -> Path:
    """A frame's mask or depth file: its copy downscaled alike (``masks_N/``, ``depths_N/``, nerfstudio's
    folders) when there is one, else the file as listed (resized on load)."""
    for path in ([downscaled_path(folder, relative, factor, prefix)] if factor > 1 else []) + [folder / relative]:
        if path.is_file():
            return path.resolve()
    raise SparsePoseInputError(
        f"The {what} {relative!r} listed as {key} in {folder}'s transforms file does not exist.",
        f"Restore it, or remove the {key} entries from transforms.json.",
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


# nerfstudio's ``camera_model`` names (transforms.json) -> this project's lens models. nerfstudio reads
# the distortion keys whatever the model says, so PINHOLE with non-zero k1 means a distorted perspective
# camera to it as well.
_TRANSFORMS_LENS = {"PINHOLE": "opencv", "SIMPLE_PINHOLE": "opencv", "OPENCV": "opencv", "OPENCV_FISHEYE": "fisheye"}
_DISTORTION_KEYS = ("k1", "k2", "k3", "k4", "p1", "p2")


def _transforms_lens(meta: dict, frame: dict, where: str) -> Tuple[str, np.ndarray]:
    """The lens of one transforms.json frame: ``camera_model`` (or instant-ngp's ``is_fisheye``) and the
    coefficients from ``distortion_params`` (nerfstudio's 6-vector) or the k1..p2 keys, per frame or shared."""
    model_name = frame.get("camera_model", meta.get("camera_model"))
    if model_name is None:
        fisheye = bool(frame.get("is_fisheye", meta.get("is_fisheye", False)))
        model_name = "OPENCV_FISHEYE" if fisheye else "OPENCV"
    if model_name not in _TRANSFORMS_LENS:
        raise SparsePoseInputError(
            f"{where} uses the camera model {model_name!r}, which sparsepose does not read.",
            f"Use one of {', '.join(_TRANSFORMS_LENS)} (perspective or OpenCV fisheye cameras); an "
            "EQUIRECTANGULAR capture needs another method, e.g. nerfstudio's own nerfacto.",
        )
    params = frame.get("distortion_params", meta.get("distortion_params"))
    if params is not None:
        coefficients = np.asarray(params, dtype=np.float64).reshape(-1)
    else:
        coefficients = np.array([float(frame.get(k, meta.get(k, 0.0)) or 0.0) for k in _DISTORTION_KEYS])
    lens = _TRANSFORMS_LENS[model_name]
    if lens == "opencv" and not np.any(coefficients != 0):
        lens = "pinhole"
    try:
        from sparsepose_method.lens import check_lens

        return lens, check_lens(lens, coefficients)
    except ValueError as exc:
        raise SparsePoseInputError(
            f"{where}: the distortion of its {model_name} camera cannot be read: {exc}.",
            "Give k1, k2, k3, p1, p2 for OPENCV (k4 must be 0: OpenCV's model has no r^8 term) or k1..k4 for "
            "OPENCV_FISHEYE (no p1, p2), as nerfstudio's ns-process-data writes them.",
        ) from exc


def read_nerfstudio_transforms(
    folder: Path, downscale_factor: Optional[int] = None, max_side: int = DEFAULT_MAX_SIDE
) -> PosedViews:
    """nerfstudio / instant-ngp ``transforms.json`` (OpenGL c2w; intrinsics and lens per frame or shared).

    Cameras: ``camera_model`` PINHOLE, OPENCV or OPENCV_FISHEYE (instant-ngp: ``is_fisheye``), distortion
    as ``k1``..``k4``, ``p1``, ``p2`` or nerfstudio's ``distortion_params``; ``fl_x`` or
    ``camera_angle_x`` (``fl_y`` / ``camera_angle_y``, else ``fl_x``); ``w``/``h`` describe the images
    the intrinsics are for (default: the image's size times the downscale factor). The images are read
    from ``images_N/`` at the factor :func:`choose_downscale_factor` picks (``downscale_factor``, else the
    largest within ``max_side``), with the intrinsics scaled to them. Per frame, ``mask_path`` (0 =
    ignore) and ``depth_file_path`` (sensor depth, e.g. Record3D / Polycam through ns-process-data) are
    kept, from ``masks_N/`` and ``depths_N/`` when those hold copies at the same factor.
    """
    folder = Path(folder)
    where = folder / "transforms.json"
    meta = json.loads(where.read_text())
    frames = meta.get("frames", [])
    if not frames:
        raise SparsePoseInputError(f"{where} lists no frames.", "Add frames or point --data at another folder.")
    factor = _transforms_factor(folder, frames[0]["file_path"], downscale_factor, max_side)
    names, paths, c2ws, intrs, sizes, lenses, coefficients = [], [], [], [], [], [], []
    stated, masks, depths = [], [], []
    for frame in frames:
        def get(key: str, default=None, frame=frame):
            value = frame.get(key, meta.get(key, default))
            return None if value is None else float(value)

        path = _frame_image_path(folder, frame["file_path"], factor)
        width, height = image_size(path)
        described_w, described_h = get("w", width * factor), get("h", height * factor)
        fl_x = get("fl_x")
        if fl_x is None and get("camera_angle_x") is not None:
            fl_x = 0.5 * described_w / np.tan(0.5 * get("camera_angle_x"))
        fl_y = get("fl_y")
        if fl_y is None:
            fl_y = 0.5 * described_h / np.tan(0.5 * get("camera_angle_y")) if get("camera_angle_y") is not None else fl_x
        if fl_x is None:
            raise SparsePoseInputError(
                f"{where} has no focal length (fl_x or camera_angle_x) for frame {frame.get('file_path')}.",
                "Each frame (or the file's top level) needs fl_x (or camera_angle_x); cx, cy default to the centre.",
            )
        sx, sy = width / described_w, height / described_h
        cx, cy = get("cx", described_w / 2.0), get("cy", described_h / 2.0)
        lens, params = _transforms_lens(meta, frame, f"{where} (frame {frame.get('file_path')})")
        names.append(path.name)
        paths.append(path)
        c2ws.append(np.asarray(frame["transform_matrix"], dtype=np.float64) @ OPENGL_TO_OPENCV)
        intrs.append(_pinhole(fl_x * sx, fl_y * sy, cx * sx, cy * sy))
        sizes.append((width, height))
        stated.append((described_w, described_h))
        lenses.append(lens)
        coefficients.append(params)
        masks.append(_frame_file(folder, frame["mask_path"], factor, "masks", "mask", "mask_path") if "mask_path" in frame else None)
        depths.append(_frame_file(folder, frame["depth_file_path"], factor, "depths", "depth map", "depth_file_path")
                      if "depth_file_path" in frame else None)
    check_image_sizes(names, np.array(sizes), str(where), stated=np.array(stated))
    c2ws = [np.concatenate([c, [[0, 0, 0, 1.0]]]) if c.shape[0] == 3 else c for c in c2ws]
    return PosedViews.from_lists(names, paths, intrs, c2ws, sizes, "nerfstudio", lens_models=lenses,
                                 distortion=np.stack(coefficients),
                                 mask_paths=masks if any(m is not None for m in masks) else None,
                                 depth_paths=depths if any(d is not None for d in depths) else None)


# --------------------------------------------------------------------------------------------- colmap


def colmap_model_dir(folder: Path) -> Optional[Path]:
    """The folder of the COLMAP model under ``folder`` (``sparse/0``, ``sparse`` or ``colmap/sparse/0``), or None."""
    for candidate in (folder / "sparse" / "0", folder / "sparse", folder / "colmap" / "sparse" / "0"):
        if any((candidate / f"images{ext}").exists() for ext in (".bin", ".txt")):
            return candidate
    return None


def colmap_camera_lens(model: str, params: Sequence[float]) -> Optional[Tuple[np.ndarray, str, np.ndarray]]:
    """A COLMAP camera as ``(K, lens model, (k1, k2, k3, k4, p1, p2))``, or None for a model nerfstudio's
    cameras cannot represent (FOV, THIN_PRISM_FISHEYE, FULL_OPENCV with its rational k4..k6 in use).

    COLMAP's SIMPLE_RADIAL_FISHEYE and RADIAL_FISHEYE are the equidistant fisheye with ``theta (1 + k1
    theta^2 [+ k2 theta^4])``, which is OpenCV's fisheye model with the higher terms zero.
    """
    p = [float(v) for v in params]
    table = {
        "SIMPLE_PINHOLE": lambda: ((p[0], p[0], p[1], p[2]), "pinhole", ()),
        "PINHOLE": lambda: ((p[0], p[1], p[2], p[3]), "pinhole", ()),
        "SIMPLE_RADIAL": lambda: ((p[0], p[0], p[1], p[2]), "opencv", (p[3],)),
        "RADIAL": lambda: ((p[0], p[0], p[1], p[2]), "opencv", (p[3], p[4])),
        "OPENCV": lambda: ((p[0], p[1], p[2], p[3]), "opencv", (p[4], p[5], 0.0, 0.0, p[6], p[7])),
        "FULL_OPENCV": lambda: ((p[0], p[1], p[2], p[3]), "opencv", (p[4], p[5], p[8], 0.0, p[6], p[7])),
        "OPENCV_FISHEYE": lambda: ((p[0], p[1], p[2], p[3]), "fisheye", (p[4], p[5], p[6], p[7])),
        "SIMPLE_RADIAL_FISHEYE": lambda: ((p[0], p[0], p[1], p[2]), "fisheye", (p[3],)),
        "RADIAL_FISHEYE": lambda: ((p[0], p[0], p[1], p[2]), "fisheye", (p[3], p[4])),
    }
    if model not in table or (model == "FULL_OPENCV" and any(abs(v) > 0 for v in p[9:12])):
        return None
    (fx, fy, cx, cy), lens, coefficients = table[model]()
    coefficients = np.array(list(coefficients) + [0.0] * (6 - len(coefficients)), dtype=np.float64)
    if lens == "opencv" and not np.any(coefficients != 0):
        lens = "pinhole"
    return _pinhole(fx, fy, cx, cy), lens, coefficients


def read_colmap(
    folder: Path, model_dir: Optional[Path] = None, images_dir: Optional[Path] = None,
    downscale_factor: Optional[int] = None, max_side: int = DEFAULT_MAX_SIDE,
) -> PosedViews:
    """A COLMAP model read with pycolmap, one camera per image or shared, with its lens: SIMPLE_PINHOLE,
    PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, FULL_OPENCV (k4..k6 zero), OPENCV_FISHEYE,
    SIMPLE_RADIAL_FISHEYE, RADIAL_FISHEYE (see :func:`colmap_camera_lens`).

    Images: ``images_dir``, else the ``images/`` or ``images_N/`` folder :func:`choose_downscale_factor`
    picks, with the intrinsics scaled from the cameras' stated size; masks: :func:`folder_masks`."""
    import pycolmap

    folder = Path(folder)
    model_dir = Path(model_dir) if model_dir is not None else colmap_model_dir(folder)
    if model_dir is None:
        raise SparsePoseInputError(
            f"No COLMAP model (sparse/0/images.bin or .txt) under {folder}.", "Run COLMAP's mapper first."
        )
    recon = pycolmap.Reconstruction(str(model_dir))
    entries = sorted(recon.images.values(), key=lambda im: im.name)
    if images_dir is None and entries:
        folders = image_folders(folder)
        firsts = {f: d / entries[0].name for f, d in folders.items()}
        sizes_at = {f: image_size(p) for f, p in firsts.items() if p.is_file()}
        images_dir = folders[_pick_factor(sizes_at, downscale_factor, max_side, f"The COLMAP scene {folder}")]
    images_dir = Path(images_dir) if images_dir is not None else folder / "images"
    names, paths, c2ws, intrs, sizes, lenses, coefficients, stated = [], [], [], [], [], [], [], []
    for image in entries:
        camera = recon.cameras[image.camera_id]
        model = camera.model.name
        described = colmap_camera_lens(model, camera.params)
        if described is None:
            raise SparsePoseInputError(
                f"The COLMAP camera of {image.name} uses the {model} model, which nerfstudio's cameras cannot "
                "represent" + (" (FULL_OPENCV with its rational terms k4..k6 in use)" if model == "FULL_OPENCV" else "") + ".",
                "Undistort the model first (colmap image_undistorter) and point --data at the result, or "
                "calibrate with OPENCV, OPENCV_FISHEYE or a simpler model.",
            )
        k, lens, params = described
        path = images_dir / image.name
        _require(path, "The image", f"COLMAP lists {image.name}; put the images in {images_dir}.")
        width, height = image_size(path)
        sx, sy = width / camera.width, height / camera.height
        cam_from_world = image.cam_from_world() if callable(image.cam_from_world) else image.cam_from_world
        w2c = np.asarray(cam_from_world.matrix())
        names.append(Path(image.name).name)
        paths.append(path.resolve())
        c2ws.append(_world_to_cam_to_c2w(w2c[:3, :3], w2c[:3, 3]))
        intrs.append(np.diag([sx, sy, 1.0]) @ k)
        sizes.append((width, height))
        stated.append((camera.width, camera.height))
        lenses.append(lens)
        coefficients.append(params)
    if not names:
        raise SparsePoseInputError(f"The COLMAP model in {model_dir} has no registered images.", "Re-run the mapper.")
    check_image_sizes(names, np.array(sizes), f"The COLMAP model in {model_dir}", stated=np.array(stated))
    return PosedViews.from_lists(names, paths, intrs, c2ws, sizes, "colmap", lens_models=lenses,
                                 distortion=np.stack(coefficients),
                                 mask_paths=folder_masks(folder, images_dir, [image.name for image in entries]))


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
    check_image_sizes([p.name for p in paths], sizes, f"The DTU calibration ({folder / 'cameras.npz'})", shared=True)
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
