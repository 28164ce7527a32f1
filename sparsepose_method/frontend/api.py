"""The front-end interface: image files -> :class:`ScenePrior`, with backends and a cache.

Backends:
- ``classical`` (:mod:`.classical`): SIFT + sparse-view SfM (:mod:`.sfm`) + plane-sweep depth (:mod:`.dense`);
  views that matching cannot place are placed from object silhouettes when the photos allow (:mod:`.object_centric`).
- ``mast3r``: MASt3R-SfM when the ``mast3r`` package and a checkpoint are available (:mod:`.mast3r`).
- ``given`` (:mod:`.given_poses`): poses and intrinsics from a posed dataset; depth etc. still estimated.
- ``auto``: ``mast3r`` if available, else ``classical`` (it says which).

This module holds the orchestration (:func:`estimate_prior`) and the cache (:func:`get_or_compute_prior`);
what every backend shares for building a prior is in :mod:`.assembly`, the options in :mod:`.settings`.
"""

from __future__ import annotations

import hashlib
import os
import time
from pathlib import Path
from typing import Optional, Sequence, Tuple

from sparsepose_method.errors import SparsePoseInputError
from sparsepose_method.frontend.images import check_input_images
from sparsepose_method.frontend.scene_prior import (
    ScenePrior,
    load_prior,
    prior_matches,
    save_prior,
    settings_hash,
)
from sparsepose_method.frontend.settings import FrontendSettings, Progress, say

__all__ = ["FrontendSettings", "estimate_prior", "estimate_poses", "get_or_compute_prior", "resolve_backend", "limit_threads"]


def resolve_backend(settings: FrontendSettings, progress: Optional[Progress] = None) -> str:
    """The backend that will run: ``auto`` becomes ``mast3r`` when usable, else ``classical`` (printed)."""
    from sparsepose_method.frontend.mast3r import mast3r_available

    if settings.backend != "auto":
        return settings.backend
    usable, why = mast3r_available(settings.mast3r_checkpoint)
    chosen = "mast3r" if usable else "classical"
    say(progress, f"front end: backend auto -> {chosen}" + ("" if usable else f" ({why})"))
    return chosen


class limit_threads:
    """Limit torch and BLAS to ``count`` threads for the duration (restored afterwards)."""

    def __init__(self, count: Optional[int]):
        self.count = count

    def __enter__(self):
        import torch
        from threadpoolctl import threadpool_limits

        if self.count is None:
            return self
        self.previous = torch.get_num_threads()
        torch.set_num_threads(self.count)
        self.blas = threadpool_limits(limits=self.count)
        return self

    def __exit__(self, *exc):
        import torch

        if self.count is not None:
            torch.set_num_threads(self.previous)
            self.blas.restore_original_limits()
        return False


def estimate_prior(
    image_paths: Sequence[Path], settings: Optional[FrontendSettings] = None, progress: Optional[Progress] = print,
    num_threads: Optional[int] = 1,
) -> ScenePrior:
    """Run the front end on ``image_paths`` (3 or more photos of one scene).

    ``num_threads`` limits torch/BLAS threads while it runs (None: leave as is). The default of 1 is
    deliberate: the work is many small operations whose multi-threaded versions spin-wait, and on a
    2-core machine shared with another busy process (e.g. training) 2 threads were measured ~18x
    slower than 1 for the dense stage (95 s vs 5 s), while on an idle machine 1 thread costs ~2x.

    Raises :class:`SparsePoseInputError` naming the images at fault for too few images, identical
    files, textureless images, and views that cannot be registered (unless ``allow_partial``).
    """
    with limit_threads(num_threads):
        return _estimate_prior(image_paths, settings, progress)


def estimate_poses(
    image_paths: Sequence[Path], settings: Optional[FrontendSettings] = None, progress: Optional[Progress] = print,
    num_threads: Optional[int] = 1,
):
    """The classical backend's cameras and verdict for ``image_paths``, without the dense stage
    (:class:`~sparsepose_method.frontend.classical.ClassicalPoses`; its ``quality`` is what
    :func:`estimate_prior` would write). For checking poses on many photo sets quickly; raises as
    :func:`estimate_prior` does."""
    from sparsepose_method.frontend.classical import classical_poses

    settings = settings or FrontendSettings()
    paths = [Path(p) for p in image_paths]
    with limit_threads(num_threads):
        t0 = time.perf_counter()
        checked = check_input_images(paths, decode_side=settings.pose_image_side)
        seconds = {"load": time.perf_counter() - t0}
        poses = classical_poses(paths, checked["images"], checked["sizes"], settings, progress, seconds)
    poses.seconds = seconds
    return poses


def _estimate_prior(image_paths, settings, progress) -> ScenePrior:
    settings = settings or FrontendSettings()
    if settings.pose_image_side < 64:
        raise SparsePoseInputError(f"pose_image_side must be at least 64 pixels, got {settings.pose_image_side}.",
                                   "Use about 1000 (the default); smaller sizes lose the detail features need.")
    paths = [Path(p) for p in image_paths]
    backend = resolve_backend(settings, progress)
    t0 = time.perf_counter()
    # The classical backend's poses need the photos at the pose working size only; the dense stage
    # decodes them in full where that was smaller.
    checked = check_input_images(paths, decode_side=settings.pose_image_side if backend == "classical" else None)
    checked["seconds"] = {"load": time.perf_counter() - t0}
    say(progress, f"front end: {backend} on {len(paths)} images from {paths[0].parent}")
    if backend == "classical":
        from sparsepose_method.frontend.classical import run_classical

        return run_classical(paths, checked["images"], checked["sizes"], checked["sha256"], settings, progress,
                             checked["seconds"])
    if backend == "given":
        from sparsepose_method.frontend.given_poses import run_given

        return run_given(paths, checked["images"], checked["sha256"], settings, progress, checked["seconds"])
    if backend == "mast3r":
        from sparsepose_method.frontend.mast3r import run_mast3r

        return run_mast3r(paths, checked["images"], checked["sha256"], settings, progress)
    raise SparsePoseInputError(f"Unknown front-end backend {backend!r}.", "Use auto, classical, mast3r or given.")


# --------------------------------------------------------------------------------------------- cache


CACHE_REVISION = 9
"""Part of every cache key: raised whenever the front end's result for the same photos and settings
changes (2: a rival focal that fits as well makes the verdict unreliable; 3: the verdict records
``only_rival_focals``; 4: the given backend keeps a dataset's lens distortion; 5: SIFT capped at 2000
detections per photo (photos with more, e.g. lego's and temple's, get other features), EXIF read against
the file's size (a cropped photo's focal changes, ``focal_source`` names the reading), pycolmap's
relaxed and global mappers tried where the incremental one leaves views out; 6: a held focal checked
against a self-calibrated reconstruction, a radial lens term kept where the matches pin it; 7: the
verdict's evidence lists where every focal start ended; 8: the EXIF focal is a start and prior of the
self-calibration, not held, unless --fix-focal, and the verdict doubts a focal under near-pure
translation; 9: the verdict records ``only_training_blind_doubts`` in place of ``only_rival_focals``),
so no earlier result is reused."""


def _cache_key(image_paths: Sequence[Path], settings: FrontendSettings) -> str:
    from sparsepose_method.frontend.scene_prior import sha256_of_file

    blob = f"r{CACHE_REVISION}:" + settings_hash(settings.to_dict()) + "".join(f"{Path(p).name}:{sha256_of_file(Path(p))};" for p in image_paths)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def data_folder_writable(folder: Path) -> bool:
    """Whether the cache may be written inside ``folder``: not on a read-only file system, with a write
    bit set (root ignores permissions, so a folder laid out without write bits, like a read-only data
    share, counts as read-only even for root), and the ``.sparsepose`` subfolder can be created."""
    import stat

    folder = Path(folder)
    try:
        if os.statvfs(folder).f_flag & os.ST_RDONLY:
            return False
        if not folder.stat().st_mode & (stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH) or not os.access(folder, os.W_OK):
            return False
        (folder / ".sparsepose").mkdir(exist_ok=True)
    except OSError:
        return False
    return os.access(folder / ".sparsepose", os.W_OK)


def get_or_compute_prior(
    images_dir: Path, image_names: Optional[Sequence[str]] = None, settings: Optional[FrontendSettings] = None,
    cache_root: Optional[Path] = None, progress: Optional[Progress] = print,
) -> Tuple[ScenePrior, Path]:
    """The prior for these images and settings, computed once and cached.

    Cached at ``images_dir/.sparsepose/prior-<key>/`` (``key`` hashes the settings, the image names and
    bytes), or, when ``images_dir`` is read-only, at ``$XDG_CACHE_HOME/sparsepose/<folder-hash>/prior-<key>/``
    (``~/.cache`` without XDG_CACHE_HOME), with a message. A cached prior is reused only if
    :func:`prior_matches` confirms names, image hashes and settings; otherwise a new one is computed
    (old ones are left in place; nothing is overwritten).

    Returns ``(prior, prior_dir)``.
    """
    from sparsepose_method.frontend.images import resolve_views

    settings = settings or FrontendSettings()
    images_dir = Path(images_dir).resolve()
    paths = resolve_views(images_dir, list(image_names) if image_names else None)
    key = _cache_key(paths, settings)
    if cache_root is None:
        if data_folder_writable(images_dir):
            cache_root = images_dir / ".sparsepose"
        else:
            base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "sparsepose"
            cache_root = base / hashlib.sha256(str(images_dir).encode()).hexdigest()[:16]
            say(progress, f"front end: {images_dir} is read-only; caching the prior in {cache_root}")
    prior_dir = Path(cache_root) / f"prior-{key}"
    if prior_matches(prior_dir, paths, settings.to_dict()):
        say(progress, f"front end: reusing cached prior {prior_dir}")
        return load_prior(prior_dir, images_dir=images_dir), prior_dir
    prior = estimate_prior(paths, settings, progress)
    if prior_dir.exists():  # a stale or foreign folder with this name: keep it, write beside it
        prior_dir = prior_dir.with_name(f"{prior_dir.name}-{int(time.time())}")
    save_prior(prior, prior_dir)
    say(progress, f"front end: prior written to {prior_dir}")
    return prior, prior_dir
