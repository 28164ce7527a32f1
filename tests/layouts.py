"""Small datasets written the way nerfstudio's tools lay them out (``ns-process-data``: ``images_4/``
only, masks, 16-bit depth PNGs in millimetres), of one synthetic scene rendered exactly: a textured ball
in front of a textured wall, seen by cameras on an arc. Images, masks and depth agree to the pixel, so
tests (and ``benchmarks/sensor_depth.py``) can check what each file does."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Dict, Optional, Tuple

import numpy as np
from PIL import Image

from conftest import camera_ring

OPENGL_TO_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])
BALL_RADIUS = 0.8
WALL_Z = 1.5


def arc_cameras(num: int) -> np.ndarray:
    """``(num, 4, 4)`` OpenCV cameras on a 60-degree arc of radius 3 looking at the ball, at heights that
    vary a little (:func:`conftest.camera_ring`)."""
    return camera_ring(num, radius=3.0, spread_deg=60.0, wobble=0.3)


def write_colmap_text_model(model_dir: Path, camera_line: str, names, cam_to_world) -> None:
    """A COLMAP text model (``cameras.txt`` with ``camera_line`` as camera 1, ``images.txt`` with one
    image per name at its OpenCV camera-to-world, no points) in ``model_dir``."""
    from scipy.spatial.transform import Rotation

    model_dir.mkdir(parents=True, exist_ok=True)
    (model_dir / "cameras.txt").write_text(camera_line + "\n")
    lines = []
    for i, (name, pose) in enumerate(zip(names, cam_to_world)):
        w2c = np.linalg.inv(pose)
        qx, qy, qz, qw = Rotation.from_matrix(w2c[:3, :3]).as_quat()
        lines += [f"{i + 1} {qw} {qx} {qy} {qz} {w2c[0, 3]} {w2c[1, 3]} {w2c[2, 3]} 1 {name}", ""]
    (model_dir / "images.txt").write_text("\n".join(lines) + "\n")
    (model_dir / "points3D.txt").write_text("")


def _texture(points: np.ndarray) -> np.ndarray:
    """A solid (3-D) colour texture, so every view sees the same surface colours."""
    freqs = np.array([[2.5, 1.5, 2.0], [1.0, 3.0, 1.75], [2.25, 1.25, 3.0]])
    phases = np.array([0.3, 1.7, 2.9])
    return 0.5 + 0.25 * np.sin(points @ freqs.T + phases) + 0.15 * np.sin(5.0 * points[..., :1] + 3.0 * points[..., 1:2])


def render(c2w: np.ndarray, intrinsics: np.ndarray, size: Tuple[int, int]) -> Tuple[np.ndarray, np.ndarray]:
    """``(H, W, 3)`` uint8 colours and ``(H, W)`` float z-depth of the scene for one OpenCV camera."""
    width, height = size
    v, u = np.mgrid[0:height, 0:width] + 0.5
    rays_cam = np.stack([(u - intrinsics[0, 2]) / intrinsics[0, 0], (v - intrinsics[1, 2]) / intrinsics[1, 1], np.ones_like(u)], -1)
    dirs = rays_cam @ c2w[:3, :3].T  # z-depth t: point = o + t * dirs
    origin = c2w[:3, 3]
    a = np.sum(dirs * dirs, -1)
    b = 2.0 * dirs @ origin
    c = origin @ origin - BALL_RADIUS**2
    disc = b * b - 4 * a * c
    t_ball = np.where(disc > 0, (-b - np.sqrt(np.maximum(disc, 0.0))) / (2 * a), np.inf)
    t_wall = np.where(dirs[..., 2] > 1e-9, (WALL_Z - origin[2]) / np.maximum(dirs[..., 2], 1e-9), np.inf)
    depth = np.minimum(np.where(t_ball > 0, t_ball, np.inf), t_wall)
    points = origin + depth[..., None] * dirs
    colour = np.clip(_texture(np.where(np.isfinite(points), points, 0.0)), 0.0, 1.0)
    return (colour * 255 + 0.5).astype(np.uint8), depth


def write_transforms_scene(
    folder: Path, num_views: int = 6, full_size: Tuple[int, int] = (256, 192), factor: int = 4,
    masks: bool = False, depth: bool = False, depth_size: Optional[Tuple[int, int]] = None,
    distortion: Optional[Dict[str, float]] = None,
) -> Dict[str, object]:
    """A transforms.json dataset as ``ns-process-data`` leaves it when only ``images_{factor}/`` was kept:
    ``w``/``h`` and intrinsics for the ``full_size`` images, ``file_path`` into ``images/`` (absent).

    ``masks``: ``mask_path`` per frame, masks in ``masks_{factor}/`` (0 on the left quarter of each image);
    ``depth``: ``depth_file_path`` per frame, 16-bit PNGs of z-depth in millimetres at ``depth_size``
    (default: the images' size) in ``depth/``; ``distortion``: OPENCV coefficients (k1, k2, p1, p2) stated
    for the camera (the images are rendered without them). Returns the cameras and file lists.
    """
    folder = Path(folder)
    width, height = full_size
    small = (width // factor, height // factor)
    focal = 0.9 * width
    k_small = np.array([[focal / factor, 0, small[0] / 2], [0, focal / factor, small[1] / 2], [0, 0, 1.0]])
    c2w = arc_cameras(num_views)
    image_dir = folder / (f"images_{factor}" if factor > 1 else "images")
    image_dir.mkdir(parents=True)
    frames, depths = [], []
    for i, pose in enumerate(c2w):
        name = f"frame_{i + 1:05d}.png"
        rgb, z = render(pose, k_small, small)
        Image.fromarray(rgb).save(image_dir / name)
        frame = {"file_path": f"images/{name}", "transform_matrix": (pose @ OPENGL_TO_OPENCV).tolist()}
        if masks:
            mask_dir = folder / (f"masks_{factor}" if factor > 1 else "masks")
            mask_dir.mkdir(exist_ok=True)
            mask = np.full(small[::-1], 255, dtype=np.uint8)
            mask[:, : small[0] // 4] = 0
            Image.fromarray(mask).save(mask_dir / name)
            frame["mask_path"] = f"masks/{name}"
        if depth:
            (folder / "depth").mkdir(exist_ok=True)
            dsize = depth_size or small
            k_depth = k_small * np.array([[dsize[0] / small[0]], [dsize[1] / small[1]], [1.0]])
            _, z_depth = render(pose, k_depth, dsize)
            millimetres = np.where(np.isfinite(z_depth), np.round(z_depth * 1000.0), 0).astype(np.uint16)
            Image.fromarray(millimetres).save(folder / "depth" / name)
            frame["depth_file_path"] = f"depth/{name}"
            depths.append(z_depth)
        frames.append(frame)
    meta = {
        "camera_model": "OPENCV", "w": width, "h": height, "fl_x": focal, "fl_y": focal, "cx": width / 2, "cy": height / 2,
        "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0, "frames": frames,
    }
    meta.update(distortion or {})
    (folder / "transforms.json").write_text(json.dumps(meta, indent=1))
    return {"cam_to_world": c2w, "intrinsics_small": k_small, "size_small": small, "depths": depths}
