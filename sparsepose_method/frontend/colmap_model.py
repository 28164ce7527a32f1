"""Our :class:`~sparsepose_method.frontend.sfm.SparseModel` and pycolmap's reconstructions.

- :func:`to_reconstruction`, :func:`adjust`, :func:`read_back`, :func:`adjusted_at_focal`: a model
  re-adjusted by pycolmap's Ceres bundle adjustment, where many small adjustments of one model are
  needed (the focal profile of :mod:`.reliability`: ~0.05 s each for three views, the numpy LM of
  :func:`~sparsepose_method.frontend.sfm.bundle_adjust` ~0.1-0.3 s).
- :func:`map_with_pycolmap`: pycolmap's incremental mapper, and GLOMAP's global one where it fails, on our
  keypoints and matches (4+ views); :func:`map_incremental` the incremental one alone.
"""

from __future__ import annotations

import dataclasses
from typing import List, Optional, Tuple

import numpy as np

from sparsepose_method.frontend.sfm import SparseModel, reprojection_errors


def to_reconstruction(model: SparseModel, sizes: np.ndarray, focal_px: float, radial: Optional[float] = None):
    """``(reconstruction, point_ids)``: one shared SIMPLE_PINHOLE camera of ``focal_px`` with the
    principal point at the image centre (a SIMPLE_RADIAL one with coefficient ``radial`` where given;
    sizes ``(N, 2)``: all views must share the first view's size, as the model's camera does), the
    registered views with their poses, every model point with its track. ``point_ids[p]`` is the
    reconstruction's id of model point ``p``."""
    import pycolmap

    width, height = (int(x) for x in sizes[0])
    rec = pycolmap.Reconstruction()
    params = [float(focal_px), width / 2.0, height / 2.0] + ([] if radial is None else [float(radial)])
    rec.add_camera_with_trivial_rig(pycolmap.Camera(
        model="SIMPLE_PINHOLE" if radial is None else "SIMPLE_RADIAL", width=width, height=height, params=params, camera_id=1))
    w2c = np.linalg.inv(model.cam_to_world)
    slot = np.zeros(len(model.obs_view), dtype=np.int64)  # index of each observation among its view's points2D
    for v in np.flatnonzero(model.registered):
        obs = np.flatnonzero(model.obs_view == v)
        slot[obs] = np.arange(len(obs))
        image = pycolmap.Image(name=str(v), keypoints=model.obs_uv[obs].astype(np.float64), camera_id=1, image_id=int(v) + 1)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(pycolmap.Rotation3d(w2c[v, :3, :3]), w2c[v, :3, 3]))
    order = np.argsort(model.obs_point, kind="stable")
    bounds = np.searchsorted(model.obs_point[order], np.arange(len(model.points) + 1))
    point_ids = np.zeros(len(model.points), dtype=np.int64)
    for p in range(len(model.points)):
        track = pycolmap.Track()
        for o in order[bounds[p]:bounds[p + 1]]:
            track.add_element(int(model.obs_view[o]) + 1, int(slot[o]))
        point_ids[p] = rec.add_point3D(model.points[p].astype(np.float64), track)
    return rec, point_ids


def adjust(rec, refine_focal: bool, loss_scale_px: float = 1.0, max_iterations: int = 50, refine_radial: bool = False) -> None:
    """pycolmap's global bundle adjustment of poses and points (and the focal when ``refine_focal``, a
    SIMPLE_RADIAL camera's coefficient when ``refine_radial``), soft-L1 loss of scale ``loss_scale_px``,
    principal point held, one thread (in place)."""
    import pycolmap

    options = pycolmap.BundleAdjustmentOptions()
    options.refine_focal_length = bool(refine_focal)
    options.refine_principal_point = False
    options.refine_extra_params = bool(refine_radial)
    options.print_summary = False
    options.ceres.loss_function_type = pycolmap.LossFunctionType.SOFT_L1
    options.ceres.loss_function_scale = float(loss_scale_px)
    options.ceres.solver_options.num_threads = 1
    options.ceres.solver_options.max_num_iterations = int(max_iterations)
    pycolmap.bundle_adjustment(rec, options)


def read_back(model: SparseModel, rec, point_ids: np.ndarray) -> SparseModel:
    """``model`` with the poses, points and focal of ``rec`` (same views and observations)."""
    c2w = model.cam_to_world.copy()
    for v in np.flatnonzero(model.registered):
        pose = rec.image(int(v) + 1).cam_from_world()
        w2c = np.eye(4)
        w2c[:3] = np.asarray(pose.matrix())
        c2w[v] = np.linalg.inv(w2c)
    points = np.stack([np.asarray(rec.point3D(int(i)).xyz) for i in point_ids]) if len(point_ids) else model.points
    focal = float(rec.camera(1).params[0])
    intrinsics = model.intrinsics.copy()
    intrinsics[:, 0, 0] = intrinsics[:, 1, 1] = focal
    out = dataclasses.replace(model, cam_to_world=c2w, points=points, intrinsics=intrinsics)
    errors = reprojection_errors(out)
    longer = float(max(rec.camera(1).width, rec.camera(1).height))
    return dataclasses.replace(out, focal_relative=focal / longer,
                               reprojection_error_px=float(errors.mean()) if len(errors) else float("nan"))


def soft_l1_cost(errors: np.ndarray, scale_px: float = 1.0) -> float:
    r""":math:`\frac{1}{2}\sum \delta^2 \, 2(\sqrt{1 + e^2/\delta^2} - 1)`, the cost :func:`adjust` minimizes."""
    d2 = float(scale_px) ** 2
    return float(0.5 * d2 * (2.0 * (np.sqrt(1.0 + errors**2 / d2) - 1.0)).sum())


def radial_reprojection_errors(model: SparseModel, radial: float) -> np.ndarray:
    """``(O,)`` pixel distances of ``model``'s observations from its points projected through a
    SIMPLE_RADIAL lens (``u_d = u (1 + radial |u|^2)`` in normalized coordinates, COLMAP's and OpenCV's
    ``k1``) with the model's pinhole intrinsics."""
    w2c = np.linalg.inv(model.cam_to_world)[model.obs_view]
    cam = np.einsum("oij,oj->oi", w2c[:, :3, :3], model.points[model.obs_point]) + w2c[:, :3, 3]
    u = cam[:, :2] / np.maximum(cam[:, 2:3], 1e-12)
    u = u * (1.0 + radial * (u**2).sum(axis=1, keepdims=True))
    k = model.intrinsics[model.obs_view]
    pixels = np.stack([k[:, 0, 0] * u[:, 0] + k[:, 0, 2], k[:, 1, 1] * u[:, 1] + k[:, 1, 2]], axis=1)
    return np.linalg.norm(pixels - model.obs_uv, axis=1)


def adjusted_with_radial(model: SparseModel, sizes: np.ndarray, refine_focal: bool) -> Tuple[SparseModel, float, float]:
    """``model`` re-adjusted through a SIMPLE_RADIAL lens (coefficient free, started at 0; the focal free
    when ``refine_focal``): ``(model with the new poses, points and focal, radial coefficient, soft-L1 cost)``.
    The returned model's ``reprojection_error_px`` is measured through that lens."""
    rec, ids = to_reconstruction(model, sizes, float(model.intrinsics[0, 0, 0]), radial=0.0)
    adjust(rec, refine_focal=refine_focal, refine_radial=True)
    radial = float(rec.camera(1).params[3])
    out = read_back(model, rec, ids)
    errors = radial_reprojection_errors(out, radial)
    out = dataclasses.replace(out, reprojection_error_px=float(errors.mean()) if len(errors) else float("nan"))
    return out, radial, soft_l1_cost(errors)


def adjusted_at_focal(model: SparseModel, sizes: np.ndarray, focal_px: float) -> Tuple[SparseModel, float]:
    """``model`` re-adjusted with the focal held at ``focal_px``, and its soft-L1 cost."""
    rec, ids = to_reconstruction(model, sizes, focal_px)
    adjust(rec, refine_focal=False)
    out = read_back(model, rec, ids)
    return out, soft_l1_cost(reprojection_errors(out))


# ------------------------------------------------------------------------------- incremental mapping


MAPPERS = ("incremental", "relaxed", "global")
"""pycolmap's mappers :func:`map_with_pycolmap` can run: COLMAP's incremental one; the same with its
initial-pair thresholds divided by ``relaxation``; GLOMAP's global one (rotation averaging then global
positioning), which needs no initial pair."""


def map_with_pycolmap(
    features, matches, sizes: np.ndarray, focal_px: Optional[float] = None, fix_focal: bool = False,
    focal_guess: float = 1.2, seed: int = 0, mappers: Tuple[str, ...] = ("incremental",),
    init_min_tri_angle_deg: float = 16.0, init_min_num_inliers: int = 100, relaxation: float = 4.0,
) -> Tuple[SparseModel, str, List[Tuple[str, int]]]:
    """Poses, one shared focal and points of ``N`` views by pycolmap from our keypoints and putative
    matches (its own two-view verification, then each of ``mappers`` in turn until one registers every
    view), which mapper gave the model, and ``(mapper, views registered)`` of each one tried.

    Args:
        features: ``N`` :class:`~sparsepose_method.frontend.features.ImageFeatures`; matches
            ``{(i, j): (M, 2)}``; sizes ``(N, 2)`` (all equal: one camera is shared).
        focal_px: known focal (pixels), refined unless ``fix_focal``; else ``focal_guess`` x longer side
            (COLMAP's default prior), refined.
        mappers: names from :data:`MAPPERS`, tried in order on the same verified matches.
        init_min_tri_angle_deg, init_min_num_inliers: the incremental mapper's initial-pair thresholds
            (COLMAP's defaults; it halves them once itself before giving up); ``relaxed`` divides both
            by ``relaxation`` (> 1) first.

    Returns the model registering most views (the first mapper's on a tie; unregistered views: identity
    poses; nothing registered when no mapper found a model), with ``pair_inliers`` the verified matches of
    every matched pair, and the name of the mapper that made it.

    Convention: an unknown mapper name or a relaxation of 1 or less raises ``ValueError``; a mapper that
    raises (pycolmap reports some failures so) counts as registering nothing.
    """
    import tempfile
    from pathlib import Path

    import pycolmap

    unknown = [m for m in mappers if m not in MAPPERS]
    if unknown or not mappers:
        raise ValueError(f"mappers must be a non-empty sequence of {MAPPERS}, got {tuple(mappers)}")
    if not relaxation > 1:
        raise ValueError(f"relaxation must be above 1 (it divides the initial-pair thresholds), got {relaxation}")
    n = len(features)
    width, height = (int(x) for x in sizes[0])
    focal = float(focal_px) if focal_px is not None else focal_guess * max(width, height)
    best, best_name, tried = None, mappers[0], []
    with tempfile.TemporaryDirectory() as tmp:
        db_path = Path(tmp) / "database.db"
        image_ids = _write_database(db_path, features, matches, width, height, focal, focal_px is not None)
        pairs = Path(tmp) / "pairs.txt"
        pairs.write_text("".join(f"{i} {j}\n" for i, j in matches))
        verification = pycolmap.TwoViewGeometryOptions()
        # COLMAP's RANSAC seeds itself from the clock by default (random_seed -1): the same photos gave
        # other verified matches, hence other cameras and verdicts, from run to run.
        verification.ransac.random_seed = int(seed)
        pycolmap.verify_matches(str(db_path), str(pairs), verification)
        db = pycolmap.Database.open(str(db_path))
        verified = {(i, j): int(db.read_two_view_geometry(image_ids[i], image_ids[j]).inlier_matches.shape[0])
                    if db.exists_two_view_geometry(image_ids[i], image_ids[j]) else 0 for i, j in matches}
        db.close()
        for name in mappers:
            out = Path(tmp) / f"sparse-{name}"
            out.mkdir()
            try:
                if name in ("incremental", "relaxed"):
                    divide = relaxation if name == "relaxed" else 1.0
                    options = pycolmap.IncrementalPipelineOptions()
                    options.num_threads = 1
                    options.random_seed = int(seed)
                    options.multiple_models = False
                    options.ba_refine_focal_length = not fix_focal
                    options.mapper.init_min_tri_angle = float(init_min_tri_angle_deg) / divide
                    # Not below 15: pairs with fewer verified matches are not kept by verification anyway.
                    options.mapper.init_min_num_inliers = max(int(round(init_min_num_inliers / divide)), 15)
                    maps = pycolmap.incremental_mapping(str(db_path), tmp, str(out), options)
                else:
                    options = pycolmap.GlobalPipelineOptions()
                    options.num_threads = 1
                    options.random_seed = int(seed)
                    options.multiple_models = False
                    options.mapper.num_threads = 1
                    options.mapper.random_seed = int(seed)
                    options.mapper.bundle_adjustment.refine_focal_length = not fix_focal
                    options.mapper.bundle_adjustment.refine_extra_params = False  # SIMPLE_PINHOLE has none
                    maps = pycolmap.global_mapping(str(db_path), tmp, str(out), options)
            except Exception:  # noqa: BLE001 - pycolmap raises on some failures; another mapper may succeed
                maps = {}
            rec = max(maps.values(), key=lambda r: r.num_reg_images()) if maps else None
            model = dataclasses.replace(_sparse_model_of(rec, n, sizes, focal), pair_inliers=dict(verified))
            tried.append((name, model.num_registered))
            if best is None or model.num_registered > best.num_registered:
                best, best_name = model, name
            if best.num_registered == n:
                break
    return best, best_name, tried


def map_incremental(
    features, matches, sizes: np.ndarray, focal_px: Optional[float] = None, fix_focal: bool = False,
    focal_guess: float = 1.2, seed: int = 0,
) -> SparseModel:
    """pycolmap's incremental mapper alone (:func:`map_with_pycolmap` with its defaults): the largest
    reconstruction as a :class:`SparseModel`, nothing registered when it finds no initial pair."""
    return map_with_pycolmap(features, matches, sizes, focal_px, fix_focal, focal_guess, seed)[0]


def _write_database(db_path, features, matches, width: int, height: int, focal: float, focal_known: bool):
    """A COLMAP database at ``db_path`` with one shared SIMPLE_PINHOLE camera, one image per view (named
    by its index) with its keypoints, and the putative matches; returns the views' image ids."""
    import pycolmap

    db = pycolmap.Database.open(str(db_path))
    camera = pycolmap.Camera(model="SIMPLE_PINHOLE", width=width, height=height, params=[focal, width / 2.0, height / 2.0])
    camera.has_prior_focal_length = focal_known
    camera_id = db.write_camera(camera)
    sensor = pycolmap.sensor_t(type=pycolmap.SensorType.CAMERA, id=camera_id)
    rig = pycolmap.Rig()
    rig.add_ref_sensor(sensor)
    rig_id = db.write_rig(rig)
    image_ids = []
    for k, feat in enumerate(features):
        image_id = db.write_image(pycolmap.Image(name=f"{k}", camera_id=camera_id))
        frame = pycolmap.Frame()
        frame.rig_id = rig_id
        frame.add_data_id(pycolmap.data_t(sensor_id=sensor, id=image_id))
        db.write_frame(frame)
        db.write_keypoints(image_id, feat.keypoints.astype(np.float32))
        image_ids.append(image_id)
    for (i, j), m in matches.items():
        db.write_matches(image_ids[i], image_ids[j], np.asarray(m, dtype=np.uint32))
    db.close()
    return image_ids


def _sparse_model_of(rec, n: int, sizes: np.ndarray, focal: float) -> SparseModel:
    """A pycolmap reconstruction whose image names are view indices, as a :class:`SparseModel`."""
    c2w = np.tile(np.eye(4), (n, 1, 1))
    registered = np.zeros(n, dtype=bool)
    intrinsics = np.stack([np.array([[focal, 0, w / 2.0], [0, focal, h / 2.0], [0, 0, 1.0]]) for w, h in sizes])
    if rec is None:
        return SparseModel(intrinsics, c2w, registered, np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0, np.int64),
                           np.zeros((0, 2)))
    view_of = {}
    for image_id, image in rec.images.items():
        v = int(image.name)
        view_of[image_id] = v
        w2c = np.eye(4)
        w2c[:3] = np.asarray(image.cam_from_world().matrix())
        c2w[v] = np.linalg.inv(w2c)
        registered[v] = True
        f = float(rec.camera(image.camera_id).params[0])
        intrinsics[v, 0, 0] = intrinsics[v, 1, 1] = f
    points, obs_point, obs_view, obs_uv = [], [], [], []
    for p, point in enumerate(rec.points3D.values()):
        points.append(np.asarray(point.xyz))
        for element in point.track.elements:
            obs_point.append(p)
            obs_view.append(view_of[element.image_id])
            obs_uv.append(np.asarray(rec.image(element.image_id).points2D[element.point2D_idx].xy))
    model = SparseModel(
        intrinsics=intrinsics, cam_to_world=c2w, registered=registered,
        points=np.array(points).reshape(-1, 3), obs_point=np.array(obs_point, dtype=np.int64),
        obs_view=np.array(obs_view, dtype=np.int64), obs_uv=np.array(obs_uv).reshape(-1, 2),
        focal_relative=float(intrinsics[registered][0, 0, 0]) / float(np.max(sizes)) if registered.any() else float("nan"),
    )
    errors = reprojection_errors(model)
    return dataclasses.replace(model, reprojection_error_px=float(errors.mean()) if len(errors) else float("nan"))
