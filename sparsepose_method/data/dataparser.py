"""``sparsepose-data``: scenes with or without poses, plus the scene prior, as nerfstudio inputs."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Literal, Optional, Sequence, Tuple, Type

import numpy as np
import torch
from nerfstudio.cameras.cameras import Cameras, CameraType
from nerfstudio.data.dataparsers.base_dataparser import DataParser, DataParserConfig, DataparserOutputs
from nerfstudio.data.scene_box import SceneBox
from nerfstudio.utils.rich_utils import CONSOLE

from sparsepose_method.data.normalization import SceneNormalization, normalize_scene
from sparsepose_method.cameras import OPENGL_TO_OPENCV, PosedViews
from sparsepose_method.data.scene_readers import (
    SceneFormat,
    colmap_model_dir,
    detect_scene_format,
    read_posed_views,
)
from sparsepose_method.data.view_selection import split_views
from sparsepose_method.errors import SparsePoseInputError
from sparsepose_method.frontend.bounds import near_far_from_points
from sparsepose_method.frontend.images import scale_intrinsics, working_size
from sparsepose_method.frontend.scene_prior import ScenePrior, load_prior
from sparsepose_method.refinement_rules import recorded_training_blind


@dataclass
class SparsePoseDataParserConfig(DataParserConfig):
    """Scene folder (photos, a posed dataset, or a scene prior) for ``sparsepose``."""

    _target: Type = field(default_factory=lambda: SparsePoseDataParser)
    data: Path = Path()
    """Scene folder: plain photos, a posed scene (LLFF, Blender, transforms.json, COLMAP sparse/0, DTU
    cameras.npz, Middlebury *_par.txt) or a prior folder written by sparsepose-estimate."""
    scene_format: Literal["auto", "images", "prior", "blender", "nerfstudio", "llff", "colmap", "dtu", "middlebury"] = "auto"
    """Layout of --data; auto detects it from the files present. images treats the folder as plain photos
    (the front end estimates the poses) even when it also holds a pose file."""
    train_views: Tuple[str, ...] = ("auto",)
    """Training views: a count spread evenly over the non-test views (e.g. 3), indices into the image
    list sorted by name (e.g. 25 22 28; a single index as 7,), image file names, or all. auto: all views
    of a photo folder or prior, 3 of a posed dataset (the sparse-view protocol)."""
    test_every: int = 8
    """Hold out every N-th image for testing (LLFF convention); ignored when the scene defines a test
    split (Blender) or --test-views is given. 0 holds out nothing."""
    test_views: Tuple[str, ...] = ()
    """Explicit held-out test views (overrides --test-every): indices into the image list sorted by name
    (e.g. 0 8 16) or image file names (e.g. 0019.jpg), as --train-views takes them."""
    downscale_factor: Optional[int] = None
    """Posed datasets with downscaled copies (transforms.json, COLMAP, LLFF: images_2/, images_4/, ... as
    ns-process-data writes them): read the images from images_N/ with N this factor, as nerfstudio's
    --downscale-factor; the intrinsics are scaled to them. None: the largest images/ or images_N/ folder
    whose longer side is at most --max-image-side (the smallest when none is); images/ need not exist."""
    images_subdir: Optional[str] = None
    """LLFF: images folder to use (overrides --downscale-factor's choice)."""
    depth_prior: str = "auto"
    """Depth prior: auto (the prior of a photo folder or prior folder; for a posed dataset, its sensor depth
    when its frames have depth_file_path (see --sensor-depth), else dense depth estimated on its poses by the
    front end's given backend, cached), none, or a prior folder path."""
    frontend_backend: Literal["auto", "classical", "mast3r", "given"] = "auto"
    """Front end run on a folder of photos: auto (mast3r when installed with --mast3r-checkpoint, else
    classical), classical, mast3r, or given (poses from a dataset next to the photos)."""
    mast3r_checkpoint: Optional[str] = None
    """Local MASt3R checkpoint for the mast3r front end (nothing is ever downloaded)."""
    exif_focal: Literal["fix", "refine", "ignore"] = "refine"
    """classical front end: the focal length recorded in the photos' EXIF (when all agree) as a start and
    prior of the self-calibration, checked against the matches (refine: EXIF often describes another frame
    than the file's), held fixed (fix, as --fix-focal without --focal), or ignored."""
    focal: Optional[float] = None
    """Photo folders, classical front end: the photos' focal length in pixels of their own size (shared by
    all views), as ``sparsepose-estimate --focal``: from a calibration or a lens you know. It starts the
    bundle adjustment and wins over EXIF; None: EXIF or self-calibration (exif_focal)."""
    fix_focal: bool = False
    """With --focal: hold it fixed in bundle adjustment (else it is refined from there)."""
    features: Literal["sift", "aliked", "disk"] = "sift"
    """Photo folders: the front end's local features (SIFT, or ALIKED / DISK with LightGlue)."""
    pose_image_side: int = 1000
    """Photo folders: the front end finds features and poses on the photos resized to this longer side
    (cameras are scaled back to the photos' size)."""
    near_far_margin: float = 0.05
    """Margin xi added to the cloud's depth range on both sides for near/far (paper: 5%)."""
    max_image_side: int = 1600
    """Images with a longer side are downscaled to this (with a message); the prior is resized alike."""
    sensor_depth: Literal["use", "ignore"] = "use"
    """transforms.json frames with depth_file_path (Record3D, Polycam and other depth sensors through
    ns-process-data): use the sensor's depth maps as the depth prior instead of the plane sweep's, or
    ignore them."""
    depth_unit_scale_factor: float = 1e-3
    """Sensor depth files' values times this are the dataset's length unit (nerfstudio's default 1e-3:
    16-bit PNGs in millimetres, poses in metres)."""
    sensor_depth_confidence: float = 0.9
    """Confidence of every sensor depth pixel with a value (0 where the file has none), in the [0, 1]
    units of the plane sweep's confidence that the depth losses weigh by."""
    test_poses_from: Optional[Path] = None
    """Pose-free protocol: a posed dataset (any format above) holding ground truth for the held-out views.
    The prior's training cameras are aligned to their ground truth by Sim(3) (matched by file name), and
    the dataset's held-out views (--test-every / --test-views, or its test split) are mapped into the
    prior's frame; they are never used for training or for the prior."""
    test_alignment: Literal["cameras", "centres"] = "cameras"
    """Pose-free protocol: fit the Sim(3) to the training cameras' orientations and centres (rotation from
    the orientations, well posed however few the cameras are and however they lie), or to their centres
    alone (Umeyama; the rotation about a near-line of three centres is then poorly determined)."""
    test_focal: Literal["estimated", "dataset"] = "estimated"
    """Pose-free protocol: held-out views get the dataset's intrinsics with the focal length the prior
    estimated for the training views (the same camera, so the model's calibration; their median ratio to
    the dataset's focal, per axis), or the dataset's own intrinsics."""
    lens_distortion: Literal["use", "ignore"] = "use"
    """Cameras with lens distortion (transforms.json OPENCV / OPENCV_FISHEYE, COLMAP SIMPLE_RADIAL etc., a
    prior that carries a lens): use it, so every ray goes through the real lens (nerfstudio's
    distortion_params), or ignore it and treat every camera as a pinhole (wrong towards the image edges;
    for comparisons)."""
    alpha_color: Literal["white", "black"] = "white"
    """Colour that transparent pixels of RGBA images are composited onto."""
    orient_up: bool = True
    """Rotate the scene so that the mean camera up vector is +z (the viewer's up)."""


@dataclass
class _SceneInputs:
    """Everything read from disk, before splitting and normalization."""

    views: PosedViews
    prior: Optional[ScenePrior]
    scene_format: SceneFormat
    train_chosen: bool = False
    """The views' ``train`` split is already the requested training views (the front end ran on just
    those photos), so ``--train-views`` is not applied to it a second time."""


class SparsePoseDataParser(DataParser):
    """Reads any supported scene folder into nerfstudio :class:`DataparserOutputs`.

    Cameras are normalized by :func:`normalize_scene` (region of interest into [-1, 1]^3); the prior's
    depth maps are scaled by the same factor, so depth, near/far and poses share units. Metadata:

    - ``depth_maps`` / ``confidence_maps``: per-image float32 ``(H, W)`` z-depth / [0, 1] (train split
      only, when a prior exists),
    - ``near_far``: ``(N, 2)`` z-depth bounds per camera (also in ``cameras.metadata``),
    - ``prior_points``: ``(M, 3)`` normalized fused cloud or None, ``prior_backend``: its source,
    - ``scene_format``, ``view_names``, ``mask_paths`` (per image a mask file or None; None: no masks).
    """

    config: SparsePoseDataParserConfig

    def __init__(self, config: SparsePoseDataParserConfig):
        super().__init__(config=config)
        self._inputs: Optional[_SceneInputs] = None

    # ------------------------------------------------------------------------------------ reading
    def _read_inputs(self) -> _SceneInputs:
        if self._inputs is not None:
            return self._inputs
        data = Path(self.config.data)
        scene_format = detect_scene_format(data) if self.config.scene_format == "auto" else self.config.scene_format
        folder_choice = {"downscale_factor": self.config.downscale_factor, "max_side": self.config.max_image_side}
        gt = (read_posed_views(Path(self.config.test_poses_from), **folder_choice)
              if self.config.test_poses_from is not None else None)
        prior: Optional[ScenePrior] = None
        train_chosen = False
        if scene_format == "images":
            prior = self._prior_from_photos(data, gt)
            scene_format = "prior"
            views = prior.as_posed_views()
            train_chosen = gt is not None
        elif scene_format == "prior":
            prior = load_prior(data)
            views = prior.as_posed_views()
        else:
            kwargs = {"images_subdir": self.config.images_subdir} if scene_format == "llff" else {}
            views = read_posed_views(data, scene_format, **folder_choice, **kwargs)
            if scene_format == "llff" and self.config.scene_format == "auto" and colmap_model_dir(data) is not None:
                CONSOLE.print(
                    f"[yellow]sparsepose: {data} holds both poses_bounds.npy (read, pinhole cameras) and a COLMAP "
                    "model; pass --pipeline.datamanager.dataparser.scene-format colmap to read the COLMAP cameras "
                    "with their lens distortion instead."
                )
        self.test_alignment: Optional[Dict[str, object]] = None
        if gt is not None:
            if scene_format != "prior":
                raise SparsePoseInputError(
                    "--test-poses-from is for photos or a prior folder given as --data (estimated training poses).",
                    "Pass the photos or the prior folder as --data, or drop --test-poses-from to use the dataset's "
                    "own poses.",
                )
            views, self.test_alignment = views_with_aligned_test_poses(
                views, gt, self.config.test_every, self.config.test_views,
                alignment=self.config.test_alignment, focal=self.config.test_focal,
            )
        if self.config.lens_distortion == "ignore":
            views = views.as_pinhole()
        if self.config.depth_prior == "none":
            prior = None
        elif self.config.depth_prior != "auto":
            prior = load_prior(Path(self.config.depth_prior))
        elif prior is None and views.depth_paths is not None and self.config.sensor_depth == "use":
            prior = self._prior_from_sensor_depth(views, scene_format)
        elif prior is None:
            prior = self._prior_on_dataset_poses(data, views, scene_format)
        if prior is not None and scene_format == "prior":
            from sparsepose_method.frontend.reliability import describe

            CONSOLE.print(describe(prior.quality), highlight=False, markup=False)
        self._inputs = _SceneInputs(views=views, prior=prior, scene_format=scene_format, train_chosen=train_chosen)
        return self._inputs

    def _train_spec(self, scene_format: str) -> Tuple[str, ...]:
        if tuple(self.config.train_views) != ("auto",):
            return tuple(self.config.train_views)
        return ("all",) if scene_format in ("images", "prior") else ("3",)

    def _splits(self, views: PosedViews, scene_format: str, train_chosen: bool = False) -> Dict[str, List[int]]:
        return split_views(
            views.names,
            ("all",) if train_chosen else self._train_spec(scene_format),
            test_every=self.config.test_every,
            test_indices=() if self.config.test_poses_from is not None else self.config.test_views,
            predefined=views.splits,
        )

    def _frontend_settings(self, **overrides):
        from sparsepose_method.frontend.api import FrontendSettings
        from sparsepose_method.frontend.settings import set_known_focal

        settings = FrontendSettings(
            backend=self.config.frontend_backend,
            mast3r_checkpoint=self.config.mast3r_checkpoint,
            near_far_margin=self.config.near_far_margin,
            exif_focal=self.config.exif_focal,
            pose_image_side=self.config.pose_image_side,
            features=self.config.features,
            given_lens=self.config.lens_distortion,
        )
        set_known_focal(settings, self.config.focal, self.config.fix_focal)
        for key, value in overrides.items():
            setattr(settings, key, value)
        return settings

    def _prior_from_photos(self, data: Path, gt: Optional[PosedViews]) -> ScenePrior:
        """Run (or reuse) the front end on the training photos of a plain photo folder."""
        from sparsepose_method.image_files import list_images
        from sparsepose_method.frontend.api import get_or_compute_prior

        photos = list_images(data) or list_images(data / "images")
        photos_dir = photos[0].parent if photos else data / "images"
        names = [p.name for p in photos]
        if gt is None:
            train_names = [names[i] for i in split_views(names, self._train_spec("images"), test_every=0)["train"]]
        else:
            train_names = self._training_photos_of_ground_truth(photos, gt)
        CONSOLE.print(f"sparsepose: estimating the scene prior from {len(train_names)} photos in {photos_dir}")
        prior, prior_dir = get_or_compute_prior(photos_dir, train_names, self._frontend_settings(), progress=CONSOLE.print)
        self.prior_dir = prior_dir
        return prior

    def _training_photos_of_ground_truth(self, photos: List[Path], gt: PosedViews) -> List[str]:
        """Pose-free protocol: ``--train-views`` and the held-out views address the ground-truth dataset's
        image list (as in the ground-truth-pose protocol, so both train on the same views); returns the
        file names of those training views among ``photos``. Held-out views are never shown to the front end."""
        gt_split = split_views(gt.names, self._train_spec("images"), self.config.test_every, self.config.test_views, gt.splits)
        matched = match_to_ground_truth(photos, gt)
        photo_of_gt = {j: i for i, j in enumerate(matched) if j is not None}
        missing = [gt.names[j] for j in gt_split["train"] if j not in photo_of_gt]
        if missing:
            raise SparsePoseInputError(
                f"The training view(s) {', '.join(missing[:4])} of --test-poses-from ({gt.source_format}) are not "
                f"among the photos in {photos[0].parent if photos else self.config.data}.",
                "Pass the dataset's own image folder as --data (the photos are matched to the ground truth by "
                "file), or choose training views that are in it with --train-views.",
            )
        return [photos[photo_of_gt[j]].name for j in gt_split["train"]]

    def _prior_on_dataset_poses(self, data: Path, views: PosedViews, scene_format: str) -> Optional[ScenePrior]:
        """Dense depth for the training views of a posed dataset, on its own poses (given backend)."""
        from sparsepose_method.frontend.api import get_or_compute_prior

        train = self._splits(views, scene_format)["train"]
        folders = {views.image_paths[i].parent for i in train}
        if len(folders) != 1:
            CONSOLE.print("[yellow]sparsepose: training images are in several folders; no depth prior estimated.")
            return None
        CONSOLE.print(f"sparsepose: estimating dense depth for {len(train)} training views on the dataset's poses")
        prior, prior_dir = get_or_compute_prior(
            folders.pop(),
            [views.image_paths[i].name for i in train],
            self._frontend_settings(backend="given", given_poses=str(Path(data).resolve())),
            progress=CONSOLE.print,
        )
        self.prior_dir = prior_dir
        return prior

    def _prior_from_sensor_depth(self, views: PosedViews, scene_format: str) -> ScenePrior:
        """The training views' sensor depth (``depth_file_path``) as the depth prior."""
        from sparsepose_method.data.sensor_depth import sensor_depth_prior

        train = self._splits(views, scene_format)["train"]
        CONSOLE.print(
            f"sparsepose: the dataset has sensor depth; using it as the depth prior of the {len(train)} training "
            f"views (x {self.config.depth_unit_scale_factor:g} to the poses' unit, confidence "
            f"{self.config.sensor_depth_confidence:g}) instead of the plane sweep"
        )
        return sensor_depth_prior(views, train, self.config.depth_unit_scale_factor, self.config.sensor_depth_confidence)

    def _prior_for_views(self, prior: ScenePrior, names: List[str]) -> Dict[str, int]:
        lookup = {n: i for i, n in enumerate(prior.names)}
        lookup.update({Path(n).name: i for i, n in enumerate(prior.names)})
        missing = [n for n in names if n not in lookup and Path(n).name not in lookup]
        if missing:
            raise SparsePoseInputError(
                f"The depth prior has no view for training image(s) {', '.join(missing)}.",
                "Compute the prior for the same training views (sparsepose-estimate --views ...), or pass "
                "--pipeline.datamanager.dataparser.depth-prior none.",
            )
        return {n: lookup.get(n, lookup.get(Path(n).name)) for n in names}

    # ------------------------------------------------------------------------------------ outputs
    def _generate_dataparser_outputs(self, split: str = "train", **kwargs) -> DataparserOutputs:
        inputs = self._read_inputs()
        views = inputs.views
        splits = self._splits(views, inputs.scene_format, inputs.train_chosen)
        if split not in splits:
            raise ValueError(f"unknown split {split!r}; expected one of {sorted(splits)}")
        train_idx, split_idx = splits["train"], splits[split]
        if split == "train" and splits["test"] == splits["train"]:
            CONSOLE.print(
                "[yellow]sparsepose: no held-out views in this scene; evaluation metrics are computed on the "
                "training views."
            )

        prior = inputs.prior
        prior_index: Dict[str, int] = {}
        prior_to_data_scale = 1.0
        points_world: Optional[np.ndarray] = None
        if prior is not None:
            prior_index = self._prior_for_views(prior, [views.names[i] for i in train_idx])
            if inputs.scene_format == "prior":
                points_world = prior.points
            else:
                # The prior lives in its own normalized frame: x_prior = s * (x_data - c).
                scale = float(prior.normalization.get("scale", 1.0))
                center = np.asarray(prior.normalization.get("center", [0.0, 0.0, 0.0]), dtype=np.float64)
                prior_to_data_scale = 1.0 / scale
                points_world = prior.points / scale + center

        train_c2w = views.cam_to_world[train_idx]
        bounds = views.depth_bounds[train_idx] if views.depth_bounds is not None else None
        norm = normalize_scene(train_c2w, points_world, bounds, orient=self.config.orient_up)

        c2w_split = norm.apply_to_poses(views.cam_to_world[split_idx])
        intrinsics = views.intrinsics[split_idx]
        sizes = views.image_sizes[split_idx].copy()
        new_sizes = np.array([working_size(w, h, self.config.max_image_side) for w, h in sizes], dtype=np.int64).reshape(-1, 2)
        if (new_sizes != sizes).any() and split == "train":
            CONSOLE.print(
                f"[yellow]sparsepose: images larger than {self.config.max_image_side} px are downscaled on load "
                "(set --pipeline.datamanager.dataparser.max-image-side to change this)."
            )
        intrinsics = scale_intrinsics(intrinsics, sizes, new_sizes)

        points_norm = norm.apply_to_points(points_world) if points_world is not None else None
        near_far = self._near_far(views, norm, points_norm, c2w_split, intrinsics, new_sizes, split_idx)

        c2w_gl = c2w_split @ OPENGL_TO_OPENCV  # OpenCV -> OpenGL axes (the flip is its own inverse)
        lens_models = [views.lens_models[i] for i in split_idx]
        distorted = views.distorted[split_idx]
        cameras = Cameras(
            camera_to_worlds=torch.from_numpy(c2w_gl[:, :3, :4]).float(),
            fx=torch.from_numpy(intrinsics[:, 0, 0]).float()[:, None],
            fy=torch.from_numpy(intrinsics[:, 1, 1]).float()[:, None],
            cx=torch.from_numpy(intrinsics[:, 0, 2]).float()[:, None],
            cy=torch.from_numpy(intrinsics[:, 1, 2]).float()[:, None],
            width=torch.from_numpy(new_sizes[:, 0]).long()[:, None],
            height=torch.from_numpy(new_sizes[:, 1]).long()[:, None],
            # Distortion coefficients are in normalized image coordinates: a resize leaves them as they are.
            distortion_params=torch.from_numpy(views.distortion[split_idx]).float() if distorted.any() else None,
            camera_type=torch.tensor(
                [[(CameraType.FISHEYE if m == "fisheye" else CameraType.PERSPECTIVE).value] for m in lens_models]
            ),
            metadata=self._camera_metadata(near_far, c2w_gl, lens_models),
        )

        depth_maps: Optional[List[np.ndarray]] = None
        confidence_maps: Optional[List[np.ndarray]] = None
        if prior is not None and split == "train":
            depth_maps, confidence_maps = [], []
            for i in split_idx:
                j = prior_index[views.names[i]]
                depth_maps.append(prior.depths[j] * np.float32(prior_to_data_scale * norm.scale))
                confidence_maps.append(prior.confidences[j])

        aabb = torch.tensor([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])
        alpha = torch.tensor([1.0, 1.0, 1.0]) if self.config.alpha_color == "white" else torch.zeros(3)
        metadata = {
            "depth_maps": depth_maps,
            "confidence_maps": confidence_maps,
            "near_far": near_far,
            "prior_points": None if points_norm is None else points_norm.astype(np.float32),
            "prior_backend": None if prior is None else prior.backend,
            "scene_format": inputs.scene_format,
            "view_names": [views.names[i] for i in split_idx],
            # nerfstudio's masks (0 = ignore): never sampled for training, never scored.
            "mask_paths": None if views.mask_paths is None else [views.mask_paths[i] for i in split_idx],
            "image_sizes": new_sizes,
            "test_pose_alignment": self.test_alignment,
            # How well estimated training poses fit their images (the plan's pose-refinement decision).
            "pose_residual_px": (prior.quality.get("reprojection_error_px") if prior is not None and inputs.scene_format == "prior" else None),
            # The front end's verdict on its poses (None: not assessed, e.g. priors written before it).
            "pose_reliable": (prior.quality.get("reliable") if prior is not None and inputs.scene_format == "prior" else None),
            "focal_reliable": (prior.quality.get("focal_reliable") if prior is not None and inputs.scene_format == "prior" else None),
            # Camera-to-world rotations of this split's cameras (OpenGL axes), for focal refinement.
            "train_rotations": c2w_gl[:, :3, :3].astype(np.float32),
            "pose_unreliable_reasons": (list(prior.quality.get("reasons", [])) if prior is not None and inputs.scene_format == "prior" else []),
            "only_training_blind_doubts": recorded_training_blind(prior.quality) if prior is not None and inputs.scene_format == "prior" else False,
        }
        return DataparserOutputs(
            image_filenames=[views.image_paths[i] for i in split_idx],
            cameras=cameras,
            alpha_color=alpha,
            scene_box=SceneBox(aabb=aabb),
            metadata=metadata,
            dataparser_transform=torch.from_numpy(norm.transform).float(),
            dataparser_scale=float(norm.scale),
        )

    @staticmethod
    def _camera_metadata(near_far: np.ndarray, c2w_gl: np.ndarray, lens_models: Sequence[str]) -> Dict[str, torch.Tensor]:
        """Per-camera ray metadata: ``near_far`` z-depths, and with a fisheye among the cameras each one's
        forward axis ``optical_axis`` ``(N, 3)``, from which the model gets the rays' distance per unit
        z-depth (nerfstudio's fisheye rays carry no such norm)."""
        metadata = {"near_far": torch.from_numpy(near_far).float()}
        if "fisheye" in lens_models:
            metadata["optical_axis"] = torch.from_numpy(-c2w_gl[:, :3, 2].copy()).float()
        return metadata

    def _near_far(
        self,
        views: PosedViews,
        norm: SceneNormalization,
        points_norm: Optional[np.ndarray],
        c2w_norm: np.ndarray,
        intrinsics: np.ndarray,
        sizes: np.ndarray,
        split_idx: List[int],
    ) -> np.ndarray:
        """``(N, 2)`` near/far z-depths in normalized units for the cameras of a split."""
        if points_norm is not None and len(points_norm) > 0:
            return near_far_from_points(points_norm, c2w_norm, intrinsics, sizes, margin=self.config.near_far_margin)
        if views.depth_bounds is not None:
            bounds = views.depth_bounds[split_idx] * norm.scale
            spread = bounds[:, 1] - bounds[:, 0]
            near = np.maximum(bounds[:, 0] - self.config.near_far_margin * spread, 1e-3 * bounds[:, 1])
            return np.stack([near, bounds[:, 1] + self.config.near_far_margin * spread], axis=1)
        # No cloud, no bounds: from just in front of each camera to the far side of the cube [-1, 1]^3.
        corners = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T.astype(np.float64)
        far = near_far_from_points(corners, c2w_norm, margin=0.0)[:, 1]
        return np.stack([0.01 * far, far], axis=1)


def match_to_ground_truth(image_paths: Sequence[Path], gt: PosedViews) -> List[Optional[int]]:
    """For each image, the index of the same image in ``gt`` or None.

    Convention: an image is the ground truth's when both paths resolve to the same file; otherwise
    when its file name is the name of exactly one ground-truth image (a copy of the photos elsewhere).
    A name that several ground-truth images share (Blender's ``train/r_0.png`` and ``test/r_0.png``)
    matches only by path.
    """
    by_path = {Path(p).resolve(): j for j, p in enumerate(gt.image_paths)}
    by_name: Dict[str, List[int]] = {}
    for j, p in enumerate(gt.image_paths):
        by_name.setdefault(Path(p).name, []).append(j)
    matched: List[Optional[int]] = []
    for path in image_paths:
        j = by_path.get(Path(path).resolve())
        if j is None:
            candidates = by_name.get(Path(path).name, [])
            j = candidates[0] if len(candidates) == 1 else None
        matched.append(j)
    return matched


def views_with_aligned_test_poses(
    prior_views: PosedViews,
    gt: PosedViews,
    test_every: int,
    test_views: Tuple[int, ...],
    alignment: str = "cameras",
    focal: str = "estimated",
) -> Tuple[PosedViews, Dict[str, object]]:
    """The prior's views followed by ground-truth held-out views mapped into the prior's frame.

    The Sim(3) from the prior's training cameras to their ground truth (``alignment``: ``cameras`` =
    :func:`camera_sim3`, rotation from the orientations; ``centres`` = Umeyama on the centres) is
    inverted and applied to the held-out ground-truth cameras. Images and intrinsics are the dataset's,
    except that with ``focal="estimated"`` the focal lengths are scaled by the median ratio (per axis,
    in units of the image width / height) of the prior's training focals to their ground truth, and they
    get the prior's lens when all its views share one (else a pinhole): the model was fitted with the
    prior's calibration, and a held-out photo of the same camera is rendered with it. With
    ``focal="dataset"`` they keep the dataset's intrinsics and lens. Returns the merged views (splits ``train`` = the prior's views, ``test`` = the held-out
    ones) and the alignment: scale, RMS centre error in ground-truth units and as a percentage of the
    rig's extent, RMS orientation error in degrees, and the focal ratio applied.
    """
    from sparsepose_method.geometry import DegenerateAlignmentError, camera_sim3, rotation_angle_deg, umeyama_sim3

    matched = match_to_ground_truth(prior_views.image_paths, gt)
    missing = [n for n, j in zip(prior_views.names, matched) if j is None]
    if missing:
        raise SparsePoseInputError(
            f"--test-poses-from ({gt.source_format}) has no ground truth for the prior's view(s) {', '.join(missing)}.",
            "Use the dataset the prior's images come from (views are matched by file, else by a unique file name).",
        )
    gt_test = split_views(gt.names, ("all",), test_every=test_every, test_indices=test_views, predefined=gt.splits)["test"]
    test_set = set(gt_test)
    used = sorted(prior_views.names[k] for k, j in enumerate(matched) if j in test_set)
    if used:
        raise SparsePoseInputError(
            f"The held-out view(s) {', '.join(used)} were used to compute the prior, so they cannot be test views.",
            "Compute the prior from training views only (sparsepose-estimate --views ...), or choose other "
            "test views with --test-views.",
        )
    if alignment not in ("cameras", "centres"):
        raise ValueError(f"alignment must be 'cameras' or 'centres', got {alignment!r}")
    if focal not in ("estimated", "dataset"):
        raise ValueError(f"focal must be 'estimated' or 'dataset', got {focal!r}")
    source = prior_views.cam_to_world[:, :3, 3]
    target = gt.cam_to_world[matched, :3, 3]
    try:
        if alignment == "cameras":
            sim = camera_sim3(prior_views.cam_to_world, gt.cam_to_world[matched])
        else:
            sim = umeyama_sim3(source, target)
    except DegenerateAlignmentError as exc:
        raise SparsePoseInputError(
            f"The prior's training cameras cannot be aligned to their ground truth: {exc}.",
            "The pose-free protocol needs at least 3 training cameras that are not all on one line."
            if alignment == "centres"
            else "The pose-free protocol needs at least 2 training cameras at distinct places whose estimated "
            "poses agree with their ground truth up to a similarity.",
        ) from exc
    residual = float(np.sqrt(np.mean(np.sum((sim.apply(source) - target) ** 2, axis=1))))
    extent = float(np.max(np.linalg.norm(target[:, None] - target[None], axis=-1)))
    aligned_rotations = sim.rotation @ prior_views.cam_to_world[:, :3, :3]
    orientation_errors = rotation_angle_deg(np.swapaxes(aligned_rotations, -1, -2) @ gt.cam_to_world[matched, :3, :3])
    inverse_rotation = sim.rotation.T
    test_c2w = gt.cam_to_world[gt_test].copy()
    test_c2w[:, :3, :3] = inverse_rotation @ test_c2w[:, :3, :3]
    test_c2w[:, :3, 3] = (test_c2w[:, :3, 3] - sim.translation) @ inverse_rotation.T / sim.scale
    test_intrinsics = gt.intrinsics[gt_test].copy()
    focal_ratio = np.ones(2)
    if focal == "estimated":
        est_sizes = prior_views.image_sizes.astype(np.float64)
        gt_sizes = gt.image_sizes[matched].astype(np.float64)
        per_view = np.stack(
            [prior_views.intrinsics[:, 0, 0] / est_sizes[:, 0] / (gt.intrinsics[matched, 0, 0] / gt_sizes[:, 0]),
             prior_views.intrinsics[:, 1, 1] / est_sizes[:, 1] / (gt.intrinsics[matched, 1, 1] / gt_sizes[:, 1])],
            axis=1,
        )
        focal_ratio = np.median(per_view, axis=0)
        test_intrinsics[:, 0, 0] *= focal_ratio[0]
        test_intrinsics[:, 1, 1] *= focal_ratio[1]
        test_lenses, test_distortion = _shared_lens(prior_views, len(gt_test))
    else:
        test_lenses, test_distortion = [gt.lens_models[i] for i in gt_test], gt.distortion[gt_test]
    num_train = len(prior_views)
    merged = PosedViews(
        names=list(prior_views.names) + [gt.names[i] for i in gt_test],
        image_paths=list(prior_views.image_paths) + [gt.image_paths[i] for i in gt_test],
        intrinsics=np.concatenate([prior_views.intrinsics, test_intrinsics]),
        cam_to_world=np.concatenate([prior_views.cam_to_world, test_c2w]),
        image_sizes=np.concatenate([prior_views.image_sizes, gt.image_sizes[gt_test]]),
        source_format="prior",
        splits={"train": list(range(num_train)), "test": list(range(num_train, num_train + len(gt_test)))},
        lens_models=list(prior_views.lens_models) + test_lenses,
        distortion=np.concatenate([prior_views.distortion, test_distortion]),
        mask_paths=None if gt.mask_paths is None else [None] * num_train + [gt.mask_paths[i] for i in gt_test],
    )
    alignment = {
        "scale": float(sim.scale),
        "residual": residual,
        "residual_percent_of_extent": 100.0 * residual / extent if extent > 0 else float("nan"),
        "orientation_rms_deg": float(np.sqrt(np.mean(orientation_errors**2))),
        "alignment": alignment,
        "focal_ratio_x": float(focal_ratio[0]),
        "focal_ratio_y": float(focal_ratio[1]),
        "num_test_views": len(gt_test),
    }
    return merged, alignment


def _shared_lens(views: PosedViews, count: int) -> Tuple[List[str], np.ndarray]:
    """``count`` copies of the lens all ``views`` share, or pinholes when they differ."""
    first_model, first = views.lens_models[0], views.distortion[0]
    shared = all(m == first_model for m in views.lens_models) and np.allclose(views.distortion, first[None])
    if not shared:
        return ["pinhole"] * count, np.zeros((count, 6))
    return [first_model] * count, np.tile(first, (count, 1))
