"""Shared fixtures: paths of the real scenes and small helpers."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = (REPO / ".." / "shared" / "data").resolve()
EXAMPLE = REPO / "examples" / "fern"


@pytest.fixture(scope="session", autouse=True)
def hermetic_cache(tmp_path_factory):
    """Front-end caches for read-only data go to a per-session folder, not the user's ~/.cache, and
    nothing is downloaded (LPIPS' weights: SPARSEPOSE_OFFLINE)."""
    import os

    previous = {name: os.environ.get(name) for name in ("XDG_CACHE_HOME", "SPARSEPOSE_OFFLINE")}
    os.environ["XDG_CACHE_HOME"] = str(tmp_path_factory.mktemp("xdg-cache"))
    os.environ["SPARSEPOSE_OFFLINE"] = "1"
    yield
    for name, value in previous.items():
        if value is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = value


def shared_scene(name: str) -> Path:
    path = SHARED_DATA / name
    if not path.is_dir():
        raise FileNotFoundError(f"the shared scene {path} is missing; tests read ../shared/data (see its README.md)")
    return path


@pytest.fixture(scope="session")
def fern_dir() -> Path:
    return shared_scene("fern_llff")


@pytest.fixture(scope="session")
def lego_dir() -> Path:
    return shared_scene("lego")


@pytest.fixture(scope="session")
def dtu_dir() -> Path:
    return shared_scene("dtu_scan24")


@pytest.fixture(scope="session")
def temple_dir() -> Path:
    return shared_scene("middlebury_temple")


def plane_prior(views, out_dir: Path, plane_point, plane_normal, names=None, scale: float = 1.0, center=(0, 0, 0)):
    """Write a prior whose depth maps are the exact z-depths of a world plane seen by ``views``.

    The prior's frame is ``scale * (x - center)`` of the views' frame (recorded in ``normalization``), so
    tests can check that the dataparser brings depth, poses and cloud back into one consistent frame.
    """
    import numpy as np

    from sparsepose_method.frontend.scene_prior import ScenePrior, save_prior, sha256_of_file

    names = list(names or views.names)
    idx = [views.names.index(n) for n in names]
    p0, n = np.asarray(plane_point, float), np.asarray(plane_normal, float)
    n = n / np.linalg.norm(n)
    center = np.asarray(center, float)
    depths, c2ws, points = [], [], []
    for i in idx:
        width, height = views.image_sizes[i]
        k, c2w = views.intrinsics[i], views.cam_to_world[i]
        v, u = np.mgrid[0:height, 0:width] + 0.5
        rays_cam = np.stack([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], np.ones_like(u)], -1)
        rays_world = rays_cam @ c2w[:3, :3].T
        z = ((p0 - c2w[:3, 3]) @ n) / (rays_world @ n)  # z-depth, since rays_cam has z = 1
        z = np.where(z > 0, z, np.nan)
        depths.append((z * scale).astype(np.float32))
        pts = c2w[:3, 3] + rays_world[::8, ::8].reshape(-1, 3) * z[::8, ::8].reshape(-1, 1)
        points.append(pts[np.isfinite(pts).all(1)])
        c2w_prior = c2w.copy()
        c2w_prior[:3, 3] = scale * (c2w[:3, 3] - center)
        c2ws.append(c2w_prior)
    cloud = scale * (np.concatenate(points) - center)
    prior = ScenePrior(
        names=[Path(views.image_paths[i]).name for i in idx],
        images_dir=Path(views.image_paths[idx[0]]).parent,
        intrinsics=views.intrinsics[idx],
        cam_to_world=np.stack(c2ws),
        depths=depths,
        confidences=[np.where(np.isfinite(d), 0.8, 0.0).astype(np.float32) for d in depths],
        points=cloud.astype(np.float32),
        image_sha256=[sha256_of_file(views.image_paths[i]) for i in idx],
        backend="test-plane",
        normalization={"scale": scale, "center": center.tolist()},
    )
    return save_prior(prior, out_dir)


def tiny_trainer_config(data: Path, output_dir: Path, steps: int = 30, **dataparser_kwargs):
    """A sparsepose TrainerConfig sized for this CPU: tiny images, few rays, a small hash table."""
    from sparsepose_method.method_configs import sparsepose_config

    config = sparsepose_config()
    config.output_dir = output_dir
    config.experiment_name = "tiny"
    config.timestamp = "run"
    config.vis = "tensorboard"
    config.max_num_iterations = steps
    config.pipeline.progress_sampled_pixels = None  # every progress row in full: tests read them
    config.steps_per_save = max(steps // 2, 1)
    config.steps_per_eval_batch = 10_000
    config.steps_per_eval_image = 10_000
    config.steps_per_eval_all_images = 100_000
    config.save_only_latest_checkpoint = False
    config.pipeline.datamanager.train_num_rays_per_batch = 256
    config.pipeline.datamanager.eval_num_rays_per_batch = 256
    config.pipeline.datamanager.depth_patch_ray_fraction = 0.5  # 2 patches of 8 x 8 in 256 rays
    config.pipeline.model.log2_hashmap_size = 12
    config.pipeline.model.num_levels = 8
    config.pipeline.model.max_res = 256
    config.pipeline.model.num_proposal_samples_per_ray = (32, 16)
    config.pipeline.model.num_nerf_samples_per_ray = 16
    config.pipeline.model.proposal_net_args_list = [
        {"hidden_dim": 16, "log2_hashmap_size": 12, "num_levels": 4, "max_res": 64, "use_linear": False},
        {"hidden_dim": 16, "log2_hashmap_size": 12, "num_levels": 4, "max_res": 128, "use_linear": False},
    ]
    config.pipeline.datamanager.dataparser.data = data
    config.pipeline.datamanager.dataparser.max_image_side = dataparser_kwargs.pop("max_image_side", 64)
    if "depth_prior" in dataparser_kwargs:
        config.pipeline.datamanager.dataparser.depth_prior = dataparser_kwargs.pop("depth_prior")
    for key, value in dataparser_kwargs.items():
        setattr(config.pipeline.datamanager.dataparser, key, value)
    return config


def set_up_trainer(config):
    """nerfstudio's Trainer for ``config``, set up after seeding Python, NumPy and torch with
    ``config.machine.seed``, as ns-train's launcher does. Without the seed, a training's initialisation
    would depend on which tests ran before it in the same process."""
    from sparsepose_method.eval.bench import seed_everything

    seed_everything(config.machine.seed)
    trainer = config.setup(local_rank=0, world_size=1)
    trainer.setup()
    return trainer


def train(config):
    """Run nerfstudio's own Trainer in this process (as ns-train's train_loop does); returns it."""
    config.print_to_terminal()
    config.save_config()
    trainer = set_up_trainer(config)
    trainer.train()
    return trainer


@pytest.fixture(scope="session")
def trained_run(tmp_path_factory, fern_dir):
    """One tiny sparsepose run on fern's standard 3 views (GT poses), shared by the slow tests."""
    output_dir = tmp_path_factory.mktemp("runs")
    config = tiny_trainer_config(fern_dir, output_dir, steps=30)
    trainer = train(config)
    return {"config": config, "config_path": config.get_base_dir() / "config.yml", "trainer": trainer}


def camera_ring(num: int = 4, radius: float = 3.0, spread_deg: float = 90.0, wobble: float = 0.0):
    """``(num, 4, 4)`` OpenCV cameras on an arc of ``spread_deg`` looking at the origin (heights vary by
    ``wobble`` so that the centres are not collinear)."""
    import numpy as np

    c2w = []
    for angle in np.radians(np.linspace(-spread_deg / 2, spread_deg / 2, num)):
        center = np.array([radius * np.sin(angle), wobble * np.cos(3 * angle), -radius * np.cos(angle)])
        z = -center / np.linalg.norm(center)
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        pose = np.eye(4)
        pose[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
        pose[:3, 3] = center
        c2w.append(pose)
    return np.stack(c2w)


FERN_TRAIN = ["image001.png", "image010.png", "image019.png"]


def fern_plane_prior(fern_dir: Path, out_dir: Path) -> Path:
    """A plane prior for fern's standard training views (a tilted plane 20 units in front of view 1)."""
    from sparsepose_method.data.scene_readers import read_posed_views

    views = read_posed_views(fern_dir)
    point = views.cam_to_world[1, :3, 3] + 20.0 * views.cam_to_world[1, :3, 2]
    return plane_prior(views, out_dir, point, views.cam_to_world[1, :3, 2], FERN_TRAIN)
