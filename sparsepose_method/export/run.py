"""What a trained run holds for export: its cameras per split, their images, and its two frames.

Frames (``--frame``):

- ``original``: the frame of the poses the run was trained from, i.e. of the ``--data`` folder (an
  LLFF/Blender/COLMAP/... scene's own poses, or a prior folder's frame for ``sparsepose-estimate``
  output). Units and axes are those of that source.
- ``normalized``: nerfstudio's frame of the run, in which the model, the viewer and ``ns-render``
  camera paths live. ``dataparser_transforms.json`` holds the map
  ``x_normalized = scale * (R @ x_original + t)`` (``transform`` = ``[R | t]``).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, List, Literal, Sequence, Tuple

import numpy as np

from sparsepose_method.cameras import OPENGL_TO_OPENCV, PosedViews
from sparsepose_method.image_files import image_size
from sparsepose_method.errors import SparsePoseInputError

if TYPE_CHECKING:
    from nerfstudio.cameras.cameras import Cameras
    from nerfstudio.data.dataparsers.base_dataparser import DataparserOutputs
    from nerfstudio.pipelines.base_pipeline import Pipeline

Frame = Literal["original", "normalized"]
Split = Literal["train", "test"]


def load_run(config_path: Path) -> "Pipeline":
    """The run's pipeline with its latest checkpoint, as ``ns-render``/``ns-eval`` load it."""
    config_path = Path(config_path)
    if not config_path.is_file():
        raise SparsePoseInputError(
            f"The run config {config_path} does not exist.",
            "Pass the config.yml of a run: outputs/<experiment>/sparsepose/<timestamp>/config.yml.",
        )
    from nerfstudio.utils.eval_utils import eval_setup

    _, pipeline, _, _ = eval_setup(config_path, test_mode="test")
    return pipeline


def split_cameras(pipeline: "Pipeline", split: Split) -> Tuple["Cameras", List[Path]]:
    """The nerfstudio cameras (normalized frame, OpenGL axes) of ``split`` and their image files.

    Training cameras include the pose refinement the model learnt (when camera refinement was on),
    applied the way nerfstudio applies it to rays: rotation left-multiplied, translation added.
    """
    import copy

    import torch

    datamanager = pipeline.datamanager
    dataset = datamanager.train_dataset if split == "train" else datamanager.eval_dataset
    cameras = dataset.cameras
    if split == "train":
        optimizer = getattr(pipeline.model, "camera_optimizer", None)
        if optimizer is not None and optimizer.config.mode != "off":
            with torch.no_grad():
                indices = torch.arange(len(cameras), device=optimizer.pose_adjustment.device)
                correction = optimizer(indices).to(cameras.device)
            refined = cameras.camera_to_worlds.clone()
            refined[:, :3, :3] = correction[:, :3, :3] @ refined[:, :3, :3]
            refined[:, :3, 3] = refined[:, :3, 3] + correction[:, :3, 3]
            cameras = copy.deepcopy(cameras)  # the dataset's cameras stay as they are
            cameras.camera_to_worlds = refined
    return cameras, [Path(p) for p in dataset.image_filenames]


def _to_original(outputs: "DataparserOutputs", poses_gl, camera_convention: str):
    """nerfstudio's inverse of the dataparser transform, in float64 (the run stores float32)."""
    import torch
    from nerfstudio.data.dataparsers.base_dataparser import transform_poses_to_original_space

    return transform_poses_to_original_space(
        torch.as_tensor(poses_gl, dtype=torch.float64).reshape(-1, 3, 4),
        outputs.dataparser_transform.to(torch.float64),
        float(outputs.dataparser_scale),
        camera_convention=camera_convention,
    ).numpy()


def poses_in_frame(outputs: "DataparserOutputs", camera_to_worlds, frame: Frame) -> np.ndarray:
    """``(N, 4, 4)`` OpenCV camera-to-world in ``frame`` from nerfstudio's ``(N, 3, 4)`` OpenGL poses."""
    poses = np.asarray(camera_to_worlds, dtype=np.float64).reshape(-1, 3, 4)
    out = np.tile(np.eye(4), (len(poses), 1, 1))
    if frame == "original":
        out[:, :3, :4] = _to_original(outputs, poses, camera_convention="opencv")  # also flips to OpenCV axes
        return out
    out[:, :3, :4] = poses
    return out @ OPENGL_TO_OPENCV


def points_in_frame(outputs: "DataparserOutputs", points: np.ndarray, frame: Frame) -> np.ndarray:
    """``(M, 3)`` points of the normalized frame in ``frame``."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if frame == "normalized" or len(points) == 0:
        return points
    # Each point as an identity-rotation pose, so that one inverse (nerfstudio's) serves poses and points.
    poses = np.zeros((len(points), 3, 4))
    poses[:, :, :3] = np.eye(3)
    poses[:, :, 3] = points
    return _to_original(outputs, poses, camera_convention="opengl")[:, :, 3]


def intrinsics_for_files(cameras: "Cameras", image_paths: Sequence[Path]) -> Tuple[np.ndarray, np.ndarray]:
    """``(N, 3, 3)`` pinhole matrices for the image files as stored, and their ``(N, 2)`` (width, height).

    A run's cameras are for its (possibly downscaled, ``--max-image-side``) training resolution; other
    tools read the files themselves, so the intrinsics are rescaled to the files' sizes.
    """
    sizes = np.array([image_size(p) for p in image_paths], dtype=np.int64).reshape(-1, 2)
    width = cameras.width.reshape(-1).double().numpy()
    height = cameras.height.reshape(-1).double().numpy()
    sx, sy = sizes[:, 0] / width, sizes[:, 1] / height
    k = np.zeros((len(sizes), 3, 3))
    k[:, 0, 0] = cameras.fx.reshape(-1).double().numpy() * sx
    k[:, 1, 1] = cameras.fy.reshape(-1).double().numpy() * sy
    k[:, 0, 2] = cameras.cx.reshape(-1).double().numpy() * sx
    k[:, 1, 2] = cameras.cy.reshape(-1).double().numpy() * sy
    k[:, 2, 2] = 1.0
    return k, sizes


def run_views(pipeline: "Pipeline", splits: Sequence[Split], frame: Frame) -> PosedViews:
    """The cameras of ``splits`` (each image once, train first) as :class:`PosedViews` in ``frame``."""
    import torch

    outputs = pipeline.datamanager.train_dataparser_outputs
    names, paths, c2ws, intrinsics, sizes, lens_models, distortion = [], [], [], [], [], [], []
    seen = set()
    for split in splits:
        cameras, image_paths = split_cameras(pipeline, split)
        keep = [i for i, p in enumerate(image_paths) if Path(p).resolve() not in seen]
        if not keep:
            continue
        cameras = cameras[torch.tensor(keep, dtype=torch.long)]
        image_paths = [Path(image_paths[i]).resolve() for i in keep]
        seen.update(image_paths)
        k, wh = intrinsics_for_files(cameras, image_paths)
        models, coefficients = lenses_of(cameras)
        lens_models += models
        distortion.append(coefficients)
        names += [p.name for p in image_paths]
        paths += image_paths
        c2ws.append(poses_in_frame(outputs, cameras.camera_to_worlds.detach().cpu().numpy(), frame))
        intrinsics.append(k)
        sizes.append(wh)
    return PosedViews(
        names=names,
        image_paths=paths,
        intrinsics=np.concatenate(intrinsics),
        cam_to_world=np.concatenate(c2ws),
        image_sizes=np.concatenate(sizes),
        source_format=f"sparsepose run ({frame} frame)",
        lens_models=lens_models,
        distortion=np.concatenate(distortion),
    )


def lenses_of(cameras: "Cameras") -> Tuple[List[str], np.ndarray]:
    """The lens model names and ``(N, 6)`` coefficients of nerfstudio cameras (:mod:`sparsepose_method.lens`)."""
    from nerfstudio.cameras.cameras import CameraType

    from sparsepose_method.lens import is_distorted

    count = len(cameras)
    types = cameras.camera_type.reshape(-1).tolist()
    coefficients = np.zeros((count, 6)) if cameras.distortion_params is None else cameras.distortion_params.reshape(count, 6).double().cpu().numpy()
    models = ["fisheye" if t == CameraType.FISHEYE.value else "opencv" for t in types]
    return [m if is_distorted(m, c) else "pinhole" for m, c in zip(models, coefficients)], coefficients
