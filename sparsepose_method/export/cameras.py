"""Cameras for other tools: a COLMAP text model and a nerfstudio ``transforms.json``.

Both take :class:`~sparsepose_method.cameras.PosedViews` (OpenCV camera-to-world,
pinhole intrinsics and lens of the image files as stored) and write what the project's own readers
(:func:`~sparsepose_method.data.scene_readers.read_colmap`,
:func:`~sparsepose_method.data.scene_readers.read_nerfstudio_transforms`) read back to the same poses.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import List, Optional, Tuple

import numpy as np

from sparsepose_method.cameras import OPENGL_TO_OPENCV, PosedViews
from sparsepose_method.lens import check_lens


def image_root(views: PosedViews) -> Path:
    """The folder all images sit under (COLMAP names images relative to one folder)."""
    return Path(os.path.commonpath([str(Path(p).resolve().parent) for p in views.image_paths]))


def colmap_camera(intrinsics: np.ndarray, lens_model: str, coefficients: np.ndarray) -> Tuple[str, List[float]]:
    """COLMAP's camera model and parameters for a pinhole matrix and lens (:mod:`sparsepose_method.lens`):
    PINHOLE, OPENCV (or FULL_OPENCV where k3 is used) or OPENCV_FISHEYE, which read back to the same lens."""
    fx, fy, cx, cy = (float(v) for v in (intrinsics[0, 0], intrinsics[1, 1], intrinsics[0, 2], intrinsics[1, 2]))
    k1, k2, k3, k4, p1, p2 = (float(v) for v in check_lens(lens_model, coefficients))
    if lens_model == "pinhole":
        return "PINHOLE", [fx, fy, cx, cy]
    if lens_model == "fisheye":
        return "OPENCV_FISHEYE", [fx, fy, cx, cy, k1, k2, k3, k4]
    if k3 != 0:
        return "FULL_OPENCV", [fx, fy, cx, cy, k1, k2, p1, p2, k3, 0.0, 0.0, 0.0]
    return "OPENCV", [fx, fy, cx, cy, k1, k2, p1, p2]


def write_colmap_text(
    views: PosedViews,
    model_dir: Path,
    points: Optional[np.ndarray] = None,
    colors: Optional[np.ndarray] = None,
) -> Path:
    """Write ``views`` (and optionally a cloud) as a COLMAP text model into the existing ``model_dir``.

    One camera per view (``cameras.txt``) in the COLMAP model of its lens (:func:`colmap_camera`), its
    world-to-camera pose (``images.txt``, image
    names relative to :func:`image_root`), and ``points`` ``(M, 3)`` with ``colors`` ``(M, 3)`` uint8
    as track-less 3D points (``points3D.txt``; splatfacto initialises from them). Written by pycolmap,
    which also writes COLMAP's ``rigs.txt`` and ``frames.txt`` (one trivial rig and frame per image).

    Convention:
        Without ``points`` the model has no 3D points (an empty ``points3D.txt``).

    Raises:
        ValueError: ``points`` not ``(M, 3)``, or ``colors`` not the same shape as ``points``.
    """
    import pycolmap

    root = image_root(views)
    recon = pycolmap.Reconstruction()
    for index in range(len(views)):
        width, height = (int(v) for v in views.image_sizes[index])
        model, params = colmap_camera(views.intrinsics[index], views.lens_models[index], views.distortion[index])
        camera = pycolmap.Camera(model=model, width=width, height=height, params=params, camera_id=index + 1)
        recon.add_camera_with_trivial_rig(camera)
        world_to_camera = np.linalg.inv(views.cam_to_world[index])[:3, :4]
        name = Path(views.image_paths[index]).resolve().relative_to(root).as_posix()
        image = pycolmap.Image(name=name, camera_id=index + 1, image_id=index + 1)
        recon.add_image_with_trivial_frame(image, pycolmap.Rigid3d(world_to_camera))
    if points is not None:
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"points must be (M, 3), got {points.shape}")
        if colors is None:
            colors = np.full(points.shape, 128, dtype=np.uint8)
        colors = np.asarray(colors, dtype=np.uint8)
        if colors.shape != points.shape:
            raise ValueError(f"colors must be (M, 3) like points {points.shape}, got {colors.shape}")
        for xyz, rgb in zip(points, colors):
            recon.add_point3D(xyz, pycolmap.Track(), rgb)
    recon.write_text(str(model_dir))
    return Path(model_dir)


def transforms_json(views: PosedViews, base_dir: Path, ply_file_path: Optional[str] = None) -> dict:
    """The nerfstudio ``transforms.json`` content for ``views`` (per-frame intrinsics and lens: ``k1``..``k4``,
    ``p1``, ``p2``; ``camera_model`` OPENCV, or OPENCV_FISHEYE when every lens is a fisheye).

    ``file_path`` entries are relative to ``base_dir`` when the image lies below it, else absolute
    (nerfstudio and :func:`read_nerfstudio_transforms` accept both). ``transform_matrix`` is the
    OpenGL camera-to-world nerfstudio expects. ``ply_file_path`` (relative to ``base_dir``) names a
    cloud that nerfstudio's splatfacto uses as its initial points.
    """
    base_dir = Path(base_dir).resolve()
    frames = []
    for index in range(len(views)):
        path = Path(views.image_paths[index]).resolve()
        try:
            file_path = path.relative_to(base_dir).as_posix()
        except ValueError:
            file_path = str(path)
        k = views.intrinsics[index]
        frames.append(
            {
                "file_path": file_path,
                "transform_matrix": (views.cam_to_world[index] @ OPENGL_TO_OPENCV).tolist(),
                "fl_x": float(k[0, 0]),
                "fl_y": float(k[1, 1]),
                "cx": float(k[0, 2]),
                "cy": float(k[1, 2]),
                "w": int(views.image_sizes[index][0]),
                "h": int(views.image_sizes[index][1]),
                # nerfstudio's keys, read per frame by its dataparser and by read_nerfstudio_transforms.
                **dict(zip(("k1", "k2", "k3", "k4", "p1", "p2"), (float(v) for v in views.distortion[index]))),
            }
        )
    fisheye = {m == "fisheye" for m in views.lens_models}
    if len(fisheye) > 1:
        raise ValueError(
            "transforms.json has one camera_model for all frames, but these views mix fisheye and perspective lenses"
        )
    content = {"camera_model": "OPENCV_FISHEYE" if fisheye == {True} else "OPENCV", "frames": frames}
    if ply_file_path is not None:
        content["ply_file_path"] = ply_file_path
    return content


def write_transforms_json(views: PosedViews, path: Path, base_dir: Path, ply_file_path: Optional[str] = None) -> Path:
    """Write :func:`transforms_json` to ``path`` (a new file inside a staging folder)."""
    Path(path).write_text(json.dumps(transforms_json(views, base_dir, ply_file_path), indent=2))
    return Path(path)
