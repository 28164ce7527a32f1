"""``sparsepose-export cameras|pointcloud``: a run's or a prior's cameras and clouds for other tools.

Examples::

    sparsepose-export cameras --load-config RUN/config.yml --output-dir RUN/export
    sparsepose-export cameras --prior PRIOR_DIR --output-dir PRIOR_DIR-cameras
    sparsepose-export pointcloud --load-config RUN/config.yml --output-path RUN/model_cloud.ply
    sparsepose-export pointcloud --load-config RUN/config.yml --source prior --output-path RUN/prior_cloud.ply

Exports are written in the run's ``original`` frame by default (that of the poses in ``--data``; see
:mod:`sparsepose_method.export.run`); ``--frame normalized`` gives nerfstudio's frame of the run (the
viewer's and ``ns-render`` camera paths'). Nothing existing is ever overwritten.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import List, Literal, Optional, Tuple, Union

import numpy as np
import tyro
from typing_extensions import Annotated

from sparsepose_method.errors import SparsePoseInputError, install_excepthook
from sparsepose_method.export.files import new_folder, refuse_existing
from sparsepose_method.export.run import Frame, Split

Views = Literal["train", "test", "all"]


def _splits(views: Views) -> List[Split]:
    return ["train", "test"] if views == "all" else [views]


def _prior_folder_of_run(pipeline) -> Optional[Path]:
    """The prior folder a run read its depth prior and cloud from, if any: the one the dataparser
    estimated or reused (photos, or depth on a dataset's poses), a --depth-prior folder, or --data."""
    from sparsepose_method.frontend.scene_prior import is_prior_dir

    dataparser = getattr(pipeline.datamanager, "dataparser", None)
    candidates = [getattr(dataparser, "prior_dir", None)]
    config = pipeline.datamanager.config.dataparser
    depth_prior = getattr(config, "depth_prior", "none")
    if depth_prior not in ("auto", "none"):
        candidates.append(depth_prior)
    candidates.append(config.data)
    return next((Path(c) for c in candidates if c is not None and is_prior_dir(Path(c))), None)


def run_prior_cloud(pipeline, frame: Frame) -> Optional[Tuple[np.ndarray, Optional[np.ndarray]]]:
    """The prior's fused cloud of a run in ``frame`` (with the prior folder's colours), or None."""
    from sparsepose_method.export.run import points_in_frame
    from sparsepose_method.frontend.scene_prior import load_prior

    outputs = pipeline.datamanager.train_dataparser_outputs
    normalized = outputs.metadata.get("prior_points")
    if normalized is None or len(normalized) == 0:
        return None
    colors = None
    folder = _prior_folder_of_run(pipeline)
    if folder is not None:
        prior = load_prior(folder, verify_images=False)
        if prior.colors is not None and len(prior.colors) == len(normalized):
            colors = prior.colors
    return points_in_frame(outputs, normalized, frame), colors


@dataclass
class ExportCameras:
    """Write cameras as a COLMAP text model (colmap/sparse/0/) and a nerfstudio transforms.json.

    With a run (--load-config), its training and test cameras are written (training poses include the
    learnt refinement when camera refinement was on); with --prior, the prior folder's cameras. When a
    prior cloud exists it is written too (points.ply, referenced by transforms.json as ply_file_path,
    and as COLMAP points3D), so splatfacto can start from it.
    """

    output_dir: Path
    """New folder for the export (must not exist)."""
    load_config: Optional[Path] = None
    """config.yml of a sparsepose run."""
    prior: Optional[Path] = None
    """A prior folder written by sparsepose-estimate (instead of --load-config)."""
    frame: Frame = "original"
    """original: the frame of the poses in --data (a prior folder's frame for sparsepose-estimate output);
    normalized: nerfstudio's frame of the run (viewer, ns-render camera paths). Runs only."""
    views: Views = "all"
    """Which cameras of a run: train, test (held-out views) or all."""
    with_points: bool = True
    """Write the prior's fused cloud too, when there is one."""

    def main(self) -> None:
        from sparsepose_method.export.cameras import image_root, write_colmap_text, write_transforms_json
        from sparsepose_method.export.pointcloud import write_ply

        if (self.load_config is None) == (self.prior is None):
            raise SparsePoseInputError(
                "sparsepose-export cameras needs exactly one source.",
                "Pass --load-config RUN/config.yml (a trained run) or --prior PRIOR_DIR (a sparsepose-estimate folder).",
            )
        refuse_existing(self.output_dir)
        cloud = None
        if self.prior is not None:
            from sparsepose_method.frontend.scene_prior import load_prior

            if self.frame != "original":
                raise SparsePoseInputError(
                    "A prior folder has only its own frame; --frame normalized needs a run.",
                    "Drop --frame, or pass --load-config of a run trained on this prior.",
                )
            prior = load_prior(self.prior)
            views = prior.as_posed_views()
            cloud = (prior.points, prior.colors)
        else:
            from sparsepose_method.export.run import load_run, run_views

            pipeline = load_run(self.load_config)
            views = run_views(pipeline, _splits(self.views), self.frame)
            cloud = run_prior_cloud(pipeline, self.frame)
        if not self.with_points:
            cloud = None
        out_dir = Path(self.output_dir).absolute()
        with new_folder(out_dir) as staging:
            model_dir = staging / "colmap" / "sparse" / "0"
            model_dir.mkdir(parents=True)
            write_colmap_text(views, model_dir, *(cloud if cloud is not None else (None, None)))
            if cloud is not None:
                write_ply(staging / "points.ply", *cloud)
            write_transforms_json(views, staging / "transforms.json", out_dir, "points.ply" if cloud else None)
        source = f"run {self.load_config}" if self.prior is None else f"prior {self.prior}"
        print(f"wrote {len(views)} cameras of {source} ({self.frame} frame) to {out_dir}:")
        print(f"  {out_dir / 'transforms.json'} (nerfstudio; images by absolute path)")
        print(f"  {out_dir / 'colmap' / 'sparse' / '0'} (COLMAP text model; image folder {image_root(views)})")
        if cloud is not None:
            print(f"  {out_dir / 'points.ply'} ({len(cloud[0])} points of the prior's fused cloud, also COLMAP points3D)")


@dataclass
class ExportPointCloud:
    """Write a run's point cloud as PLY: the trained model's (source model) or the prior's (source prior).

    The model's cloud: each chosen view is rendered at its pose (as ns-render does), pixels whose
    accumulated opacity reaches --min-accumulation become points at their expected ray distance, and
    the union is thinned on a voxel grid and cleaned of statistical outliers with open3d.
    """

    load_config: Path
    """config.yml of a sparsepose run."""
    output_path: Path
    """New .ply file (must not exist)."""
    source: Literal["model", "prior"] = "model"
    """model: back-projected rendered depth; prior: the prior's fused cloud the run was trained with."""
    frame: Frame = "original"
    """original: the frame of the poses in --data; normalized: nerfstudio's frame of the run."""
    views: Views = "train"
    """Views rendered for the model's cloud: train, test or all."""
    downscale_factor: float = 1.0
    """Render at 1/downscale-factor of each view's training resolution (fewer points, faster)."""
    min_accumulation: float = 0.5
    """Pixels with less accumulated opacity (mostly empty space) give no point."""
    voxel_size: float = 0.005
    """Voxel size for thinning, in the normalized frame's units (the scene spans about 2); 0 keeps all points."""
    outlier_neighbors: int = 20
    """Neighbours of open3d's statistical outlier removal; 0 turns the removal off."""
    outlier_std_ratio: float = 2.0
    """Points farther than this many standard deviations above the mean neighbour distance are removed."""

    def main(self) -> None:
        from sparsepose_method.export.pointcloud import clean_point_cloud, render_point_cloud, write_ply
        from sparsepose_method.export.run import load_run, points_in_frame, split_cameras

        if Path(self.output_path).suffix.lower() != ".ply":
            raise SparsePoseInputError(f"{self.output_path} does not end in .ply.", "Name the output file *.ply.")
        refuse_existing(self.output_path)
        pipeline = load_run(self.load_config)
        outputs = pipeline.datamanager.train_dataparser_outputs
        if self.source == "prior":
            cloud = run_prior_cloud(pipeline, self.frame)
            if cloud is None:
                raise SparsePoseInputError(
                    f"The run {self.load_config} was trained without a prior cloud.",
                    "Export --source model, or train on a sparsepose-estimate folder (or with --depth-prior).",
                )
            points, colors = cloud
        else:
            all_points, all_colors = [], []
            for split in _splits(self.views):
                cameras, _ = split_cameras(pipeline, split)
                p, c = render_point_cloud(pipeline.model, cameras, self.downscale_factor, self.min_accumulation)
                all_points.append(p)
                all_colors.append(c)
            rendered = np.concatenate(all_points)
            if len(rendered) == 0:
                raise SparsePoseInputError(
                    f"No pixel of the rendered views reaches accumulation {self.min_accumulation}.",
                    "Lower --min-accumulation, or train longer (an untrained model renders empty space).",
                )
            # Thin and clean in the normalized frame, where --voxel-size has the same meaning for every scene.
            cleaned = clean_point_cloud(
                rendered, np.concatenate(all_colors), self.voxel_size, self.outlier_neighbors, self.outlier_std_ratio
            )
            points = points_in_frame(outputs, np.asarray(cleaned.points), self.frame)
            colors = np.round(np.asarray(cleaned.colors) * 255.0).astype(np.uint8)
        write_ply(self.output_path, points, colors)
        print(f"wrote {len(points)} points ({self.source}, {self.frame} frame) to {Path(self.output_path).absolute()}")


@dataclass
class DepthRange:
    """Print ns-render flags that give depth a fixed colour range: --depth-near-plane A --depth-far-plane B.

    Without them ns-render stretches each frame's own min..max over the colormap, so colours change meaning
    from frame to frame (and the far background takes most of the range). The range printed is a quantile
    range of the rendered depth of the run's views, in the normalized frame's units that ns-render uses.
    The last line printed is the flags alone.
    """

    load_config: Path
    """config.yml of a sparsepose run."""
    views: Views = "train"
    """Views rendered to measure depth: train, test or all."""
    downscale_factor: float = 4.0
    """Render at 1/downscale-factor of each view's training resolution."""
    low_quantile: float = 0.02
    """Quantile of the rendered depth mapped to the first colour."""
    high_quantile: float = 0.98
    """Quantile of the rendered depth mapped to the last colour."""
    min_accumulation: float = 0.5
    """Pixels with less accumulated opacity (empty space) are not measured."""

    def main(self) -> None:
        from sparsepose_method.export.pointcloud import depth_range
        from sparsepose_method.export.run import load_run, split_cameras

        if not 0.0 <= self.low_quantile < self.high_quantile <= 1.0:
            raise SparsePoseInputError(
                f"The quantiles {self.low_quantile} and {self.high_quantile} are not 0 <= low < high <= 1.",
                "Pass e.g. --low-quantile 0.02 --high-quantile 0.98.",
            )
        pipeline = load_run(self.load_config)
        camera_sets = [split_cameras(pipeline, split)[0] for split in _splits(self.views)]
        near, far, pixels = depth_range(
            pipeline.model, camera_sets, self.downscale_factor, (self.low_quantile, self.high_quantile),
            self.min_accumulation,
        )
        bounds = np.asarray(pipeline.datamanager.train_dataparser_outputs.metadata["near_far"])
        print(f"sampling bounds of the training cameras: {bounds[:, 0].min():.4g} .. {bounds[:, 1].max():.4g}")
        print(
            f"rendered depth of the {self.views} views ({self.low_quantile:g}..{self.high_quantile:g} quantiles of "
            f"{pixels} pixels): {near:.4g} .. {far:.4g}"
        )
        print(f"--depth-near-plane {near:.4g} --depth-far-plane {far:.4g}")


Commands = tyro.conf.FlagConversionOff[
    Union[
        Annotated[ExportCameras, tyro.conf.subcommand(name="cameras")],
        Annotated[ExportPointCloud, tyro.conf.subcommand(name="pointcloud")],
        Annotated[DepthRange, tyro.conf.subcommand(name="depth-range")],
    ]
]


def entrypoint(argv: Optional[List[str]] = None) -> int:
    """Console entry point of ``sparsepose-export`` (``argv`` for tests; default ``sys.argv[1:]``)."""
    install_excepthook()
    tyro.extras.set_accent_color("bright_yellow")
    tyro.cli(Commands, args=argv, prog="sparsepose-export").main()
    return 0


if __name__ == "__main__":
    sys.exit(entrypoint())
