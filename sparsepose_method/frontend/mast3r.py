"""MASt3R-SfM backend (naver/mast3r's sparse global alignment) for users who have it installed.

Only runs when the ``mast3r`` package (with its ``dust3r`` submodule) is importable and a local
checkpoint file is passed; nothing is ever downloaded. The conversion of its outputs into the prior's
conventions lives in :func:`prior_arrays_from_mast3r`, a pure function tested without the package.
"""

from __future__ import annotations

import importlib.util
import tempfile
import time
from pathlib import Path
from typing import Dict, Optional, Sequence, Tuple

import numpy as np

from sparsepose_method.errors import SparsePoseInputError

MAST3R_IMAGE_SIZE = 512


def mast3r_available(checkpoint: Optional[str]) -> Tuple[bool, str]:
    """``(usable, reason)``: the package is importable and ``checkpoint`` is an existing file."""
    if importlib.util.find_spec("mast3r") is None or importlib.util.find_spec("dust3r") is None:
        return False, "the mast3r package is not installed"
    if not checkpoint:
        return False, "no --mast3r-checkpoint given"
    if not Path(checkpoint).is_file():
        return False, f"the checkpoint {checkpoint} does not exist"
    return True, "mast3r and its checkpoint are available"


def dust3r_crop_geometry(width: int, height: int, size: int = MAST3R_IMAGE_SIZE) -> Tuple[float, Tuple[float, float], Tuple[int, int]]:
    """How dust3r's ``load_images(size=512)`` maps an image: longer side resized to ``size``, then a
    centred crop to multiples of 16 (a square becomes 4:3).

    Returns ``(scale, (offset_x, offset_y), (crop_width, crop_height))``: a processed pixel ``p``
    corresponds to the original pixel ``(p + offset) / scale``.
    """
    scale = size / max(width, height)
    new_w, new_h = int(round(width * scale)), int(round(height * scale))
    cx, cy = new_w // 2, new_h // 2
    half_w, half_h = ((2 * cx) // 16) * 8, ((2 * cy) // 16) * 8
    if new_w == new_h:
        half_h = 3 * half_w / 4
    return scale, (float(cx - half_w), float(cy - half_h)), (int(2 * half_w), int(2 * half_h))


def prior_arrays_from_mast3r(
    focals: np.ndarray, principal_points: np.ndarray, cam_to_world: np.ndarray, depthmaps: Sequence[np.ndarray],
    confidences: Sequence[np.ndarray], original_sizes: np.ndarray, size: int = MAST3R_IMAGE_SIZE,
) -> Dict[str, object]:
    r"""MASt3R-SfM outputs (at dust3r's processed resolution) -> prior arrays for the original images.

    Args:
        focals: ``(N,)`` or ``(N, 1)`` focal lengths in processed pixels (``SparseGA.get_focals()``).
        principal_points: ``(N, 2)`` in processed pixels (``get_principal_points()``).
        cam_to_world: ``(N, 4, 4)`` OpenCV camera-to-world (``get_im_poses()``).
        depthmaps: ``N`` z-depth maps, ``(h, w)`` or flattened ``(h * w,)`` (``get_dense_pts3d`` output).
        confidences: ``N`` maps like ``depthmaps``, MASt3R confidences :math:`c \ge 1`.
        original_sizes: ``(N, 2)`` (width, height) of the image files.

    Returns:
        ``intrinsics (N, 3, 3)``, ``cam_to_world (N, 4, 4)``, ``depths`` and ``confidences``
        (``N`` maps of the original sizes). Confidence :math:`1 - 1/c` in [0, 1].

    Convention: original pixels outside dust3r's crop get NaN depth and 0 confidence; non-finite or
    non-positive depths too.
    """
    focals = np.asarray(focals, dtype=np.float64).reshape(-1)
    pp = np.asarray(principal_points, dtype=np.float64).reshape(-1, 2)
    c2w = np.asarray(cam_to_world, dtype=np.float64)
    n = len(focals)
    if pp.shape != (n, 2) or c2w.shape != (n, 4, 4) or len(depthmaps) != n or len(confidences) != n:
        raise ValueError(f"expected N={n} principal points (N, 2), poses (N, 4, 4), depth and confidence maps")
    intrinsics, depths, confs = [], [], []
    for i in range(n):
        width, height = (int(x) for x in original_sizes[i])
        scale, (ox, oy), (cw, ch) = dust3r_crop_geometry(width, height, size)
        d = np.asarray(depthmaps[i], dtype=np.float64).reshape(ch, cw)
        c = np.asarray(confidences[i], dtype=np.float64).reshape(ch, cw)
        k = np.array([[focals[i] / scale, 0, (pp[i, 0] + ox) / scale], [0, focals[i] / scale, (pp[i, 1] + oy) / scale], [0, 0, 1.0]])
        # Sample processed maps at each original pixel centre (nearest neighbour keeps depth edges).
        xs = ((np.arange(width) + 0.5) * scale - ox - 0.5).round().astype(int)
        ys = ((np.arange(height) + 0.5) * scale - oy - 0.5).round().astype(int)
        inside = (xs[None, :] >= 0) & (xs[None, :] < cw) & (ys[:, None] >= 0) & (ys[:, None] < ch)
        xi, yi = np.clip(xs, 0, cw - 1), np.clip(ys, 0, ch - 1)
        depth = d[yi[:, None], xi[None, :]]
        conf = c[yi[:, None], xi[None, :]]
        valid = inside & np.isfinite(depth) & (depth > 0) & np.isfinite(conf)
        depth = np.where(valid, depth, np.nan)
        conf01 = np.where(valid, np.clip(1.0 - 1.0 / np.maximum(conf, 1e-12), 0.0, 1.0), 0.0)
        intrinsics.append(k)
        depths.append(depth.astype(np.float32))
        confs.append(conf01.astype(np.float32))
    return {"intrinsics": np.stack(intrinsics), "cam_to_world": c2w, "depths": depths, "confidences": confs}


def run_mast3r(paths: Sequence[Path], images: Sequence[np.ndarray], hashes: Sequence[str], settings, progress=print):
    """MASt3R-SfM on ``paths`` -> :class:`ScenePrior` (needs the package and a local checkpoint)."""
    from sparsepose_method.frontend.assembly import assemble_prior
    from sparsepose_method.frontend.settings import say

    usable, why = mast3r_available(settings.mast3r_checkpoint)
    if not usable:
        raise SparsePoseInputError(
            f"The mast3r backend cannot run: {why}.",
            "Install naver/mast3r (with dust3r) in this environment and pass --mast3r-checkpoint PATH to a local "
            ".pth file, or use --backend classical.",
        )
    import torch
    from dust3r.utils.image import load_images
    from mast3r.cloud_opt.sparse_ga import sparse_global_alignment
    from mast3r.image_pairs import make_pairs
    from mast3r.model import AsymmetricMASt3R

    t0 = time.perf_counter()
    device = settings.mast3r_device if (settings.mast3r_device != "cuda" or torch.cuda.is_available()) else "cpu"
    say(progress, f"front end: MASt3R-SfM on {device} with {settings.mast3r_checkpoint}")
    model = AsymmetricMASt3R.from_pretrained(str(Path(settings.mast3r_checkpoint).resolve())).to(device)
    files = [str(p) for p in paths]
    loaded = load_images(files, size=MAST3R_IMAGE_SIZE, verbose=False)
    pairs = make_pairs(loaded, scene_graph="complete", prefilter=None, symmetrize=True)
    with tempfile.TemporaryDirectory(prefix="sparsepose-mast3r-") as cache:
        scene = sparse_global_alignment(files, pairs, cache, model, device=device, shared_intrinsics=True)
        _, depthmaps, confs = scene.get_dense_pts3d(clean_depth=True)
        to_np = lambda x: x.detach().cpu().numpy() if hasattr(x, "detach") else np.asarray(x)  # noqa: E731
        arrays = prior_arrays_from_mast3r(
            to_np(scene.get_focals()), to_np(scene.get_principal_points()), to_np(scene.get_im_poses()),
            [to_np(d) for d in depthmaps], [to_np(c) for c in confs],
            np.array([(img.shape[1], img.shape[0]) for img in images]),
        )
    seconds: Dict[str, float] = {"poses": time.perf_counter() - t0}
    depths = [np.nan_to_num(d, nan=float(np.nanmedian(d))) for d in arrays["depths"]]
    return assemble_prior(
        paths, images, hashes, arrays["intrinsics"], arrays["cam_to_world"], np.zeros((0, 3)), settings, "mast3r",
        seconds, (), progress, depths=depths, confidences=arrays["confidences"],
    )
