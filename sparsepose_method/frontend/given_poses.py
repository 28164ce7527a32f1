"""The given backend: cameras from a posed dataset (LLFF, Blender, transforms.json, COLMAP, DTU,
Middlebury), matched by image file name; depth, cloud and bounds still estimated.

A dataset whose cameras distort (OpenCV / fisheye lenses, e.g. COLMAP's SIMPLE_RADIAL) is matched and
triangulated on the photos' pinhole views, and its prior keeps the lens: :func:`assemble_prior` puts
the depth maps back on the photos' own pixels (``settings.given_lens = "ignore"`` treats every camera as
a pinhole instead, for comparisons)."""

from __future__ import annotations

from pathlib import Path
from typing import Dict, List

import numpy as np

from sparsepose_method import lens
from sparsepose_method.errors import SparsePoseInputError
from sparsepose_method.frontend.assembly import assemble_prior
from sparsepose_method.frontend.classical import features_and_matches
from sparsepose_method.frontend.scene_prior import ScenePrior
from sparsepose_method.frontend.settings import FrontendSettings
from sparsepose_method.frontend.sfm import triangulate_with_poses


def run_given(paths, images, hashes, settings: FrontendSettings, progress, seconds: Dict[str, float]) -> ScenePrior:
    from sparsepose_method.data.scene_readers import downscale_factor_of, read_posed_views

    images_dir = Path(paths[0]).parent
    candidates = [Path(settings.given_poses)] if settings.given_poses else [images_dir, images_dir.parent]
    # The dataset's cameras for the copies these photos are (images_4/ -> factor 4), whatever it has else.
    factor = downscale_factor_of(images_dir.name)
    views, errors = None, []
    for folder in candidates:
        try:
            views = read_posed_views(folder, downscale_factor=factor)
            break
        except SparsePoseInputError as exc:
            errors.append(str(exc))
    if views is None:
        raise SparsePoseInputError(
            f"The given backend found no poses for {images_dir} ({' / '.join(errors)}).",
            "Pass --given-poses with the posed dataset folder (LLFF, Blender, transforms.json, COLMAP, DTU, Middlebury).",
        )
    by_path = {Path(p).resolve(): i for i, p in enumerate(views.image_paths)}
    by_name: Dict[str, List[int]] = {}
    for i, p in enumerate(views.image_paths):
        by_name.setdefault(Path(p).name, []).append(i)
    index = []
    for p in paths:
        i = by_path.get(Path(p).resolve())
        if i is None and len(by_name.get(Path(p).name, [])) == 1:
            i = by_name[Path(p).name][0]
        if i is None:
            raise SparsePoseInputError(
                f"The posed dataset ({views.source_format}) has no camera for {Path(p).name}.",
                "Use images that the pose file lists, or another --given-poses folder.",
            )
        index.append(i)
    sub = views.subset(index)
    if settings.given_lens == "ignore":
        sub = sub.as_pinhole()
    sizes = np.array([(img.shape[1], img.shape[0]) for img in images])
    if (sub.image_sizes != sizes).any():
        raise SparsePoseInputError("The posed dataset's image sizes differ from the image files.", "Check --given-poses.")
    seconds["poses"] = 0.0
    pinhole_images = [
        lens.pinhole_view(img, k, model, coefficients) if bent else img
        for img, k, model, coefficients, bent in zip(images, sub.intrinsics, sub.lens_models, sub.distortion, sub.distorted)
    ]
    features, matches = features_and_matches(pinhole_images, settings, seconds, progress)
    points, _ = triangulate_with_poses(features, matches, sub.intrinsics, sub.cam_to_world)
    return assemble_prior(paths, pinhole_images, hashes, sub.intrinsics, sub.cam_to_world, points, settings, "given", seconds, (),
                          progress, quality={"pose_method": "dataset"}, lens_models=sub.lens_models,
                          distortion=sub.distortion)
