"""Scene plan: decide from the data which parts of the method a scene needs, and say why.

:func:`scene_facts` measures the scene (pure functions of cameras, cloud and image statistics);
:func:`make_plan` turns facts plus the user's explicit options into decisions, each with its
reason; :func:`apply_plan` writes the decisions into a model config. Options left at ``None`` (auto)
are decided; an explicit value always wins and is recorded as an override.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch

# The refinement rules are shared with the front end's description of its verdict (one account).
from sparsepose_method.refinement_rules import camera_refinement_rule, focal_refinement_rule

# Decision thresholds (documented in the reasons the plan prints).
FORWARD_FACING_MAX_ANGLE_DEG = 30.0
BOUNDED_CLOUD_RADIUS_FRACTION = 0.9
BACKGROUND_BORDER_FRACTION = 0.9
BACKGROUND_TOLERANCE = 0.05
MIN_LOW_FREQUENCY_FRACTION = 0.02
MAX_PATCH_REGION_ON_BACKGROUND = 0.5
APPEARANCE_MIN_VIEWS = 6
EXPOSURE_MAX_SPREAD = 0.05


@dataclass
class SceneFacts:
    """What the plan decides from (all measured, none assumed)."""

    num_views: int
    scene_format: str
    pose_source: str
    """``dataset`` (poses read from files) or ``prior:<backend>`` (estimated)."""
    has_depth_prior: bool
    scene_kind: str
    """``forward-facing``, ``object-centric`` or ``unbounded``."""
    scene_kind_evidence: str
    max_axis_angle_deg: float
    cloud_bounds: Optional[List[List[float]]] = None
    """``[min, max]`` corners of the normalized cloud (0.5% / 99.5% quantiles per axis), if there is a cloud."""
    frustum_bounds: Optional[List[List[float]]] = None
    """``[min, max]`` corners of the training cameras' view frusta between their near and far bounds."""
    background: Optional[str] = None
    background_evidence: str = ""
    low_frequency_fraction: Optional[float] = None
    patch_region_fraction: Optional[float] = None
    """Share of training pixels a depth patch may cover: low-frequency and, where the datamanager asks
    for it, with a confident prior (None: not measured; the low-frequency share stands in)."""
    patch_region_colours: Optional[Dict[str, float]] = None
    """Shares of those pixels that are near white and near black (None: not measured)."""
    exposure_spread: Optional[float] = None
    """Spread (max - min) of the per-image median luminance."""
    pose_residual_px: Optional[float] = None
    pose_reliable: Optional[bool] = None
    """The front end's verdict on its poses (``quality.reliable``); None when not assessed."""
    pose_unreliable_reasons: List[str] = field(default_factory=list)
    only_training_blind: bool = False
    """The verdict's only doubts are ones refinement in training cannot resolve (two focal basins, views
    that barely turn; ``quality.only_training_blind_doubts``,
    :data:`~sparsepose_method.refinement_rules.TRAINING_BLIND_RULES`)."""
    focal_reliable: Optional[bool] = None
    """Whether the front end's matches pinned the focal length (``quality.focal_reliable``)."""
    depth_source: Optional[str] = None
    """Where the depth prior comes from: the backend that made it (``sensor``: the dataset's own depth
    files, ``given``: the plane sweep on the dataset's poses, ``classical``, ``mast3r``, ...); None
    without a depth prior."""


@dataclass
class PlanDecision:
    name: str
    """The model option decided (its config field name)."""
    value: Any
    reason: str
    overridden: bool = False


@dataclass
class ScenePlan:
    facts: SceneFacts
    decisions: List[PlanDecision] = field(default_factory=list)
    scene_box: Optional[List[List[float]]] = None
    """``[[xmin, ymin, zmin], [xmax, ymax, zmax]]`` when the scene is bounded, else None."""

    def value(self, name: str) -> Any:
        for decision in self.decisions:
            if decision.name == name:
                return decision.value
        raise KeyError(name)

    def to_dict(self) -> Dict[str, Any]:
        return {"facts": asdict(self.facts), "decisions": [asdict(d) for d in self.decisions], "scene_box": self.scene_box}

    @classmethod
    def from_dict(cls, data: Dict[str, Any]) -> "ScenePlan":
        return cls(
            facts=SceneFacts(**data["facts"]),
            decisions=[PlanDecision(**d) for d in data["decisions"]],
            scene_box=data.get("scene_box"),
        )

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1, default=float)

    def table(self) -> str:
        """Short plain-text table, one decision per line."""
        rows = [("option", "value", "why")]
        for d in self.decisions:
            rows.append((d.name, str(d.value), ("override: set on the command line. " if d.overridden else "") + d.reason))
        width = [max(len(r[i]) for r in rows) for i in range(2)]
        return "\n".join(f"{r[0]:<{width[0]}}  {r[1]:<{width[1]}}  {r[2]}" for r in rows)


# --------------------------------------------------------------------------------------- measuring


def classify_scene(cam_to_world: np.ndarray, points: Optional[np.ndarray] = None) -> Tuple[str, str, float]:
    """Forward-facing, object-centric (bounded) or unbounded, from camera axes and the cloud.

    Args:
        cam_to_world: ``(N, 4, 4)`` OpenCV camera-to-world (normalized frame).
        points: optional ``(M, 3)`` normalized cloud.

    Returns:
        ``(kind, evidence, max_axis_angle_deg)``.

    Convention:
        The optical axes' largest pairwise angle below 30 degrees is forward-facing (one camera too).
        Otherwise the rig is object-centric when the point nearest to all optical axes lies in front
        of every camera and (if there is a cloud) 90% of the cloud lies within 0.9 of the nearest
        camera's distance from that point; else unbounded.
    """
    axes = cam_to_world[:, :3, 2]
    centers = cam_to_world[:, :3, 3]
    cosines = np.clip(axes @ axes.T, -1.0, 1.0)
    max_angle = float(np.degrees(np.arccos(cosines.min())))
    if max_angle < FORWARD_FACING_MAX_ANGLE_DEG:
        return "forward-facing", f"optical axes within {max_angle:.0f} deg of each other (< {FORWARD_FACING_MAX_ANGLE_DEG:.0f})", max_angle
    projector = np.eye(3)[None] - axes[:, :, None] * axes[:, None, :]
    focus = np.linalg.lstsq(projector.sum(0), np.einsum("nij,nj->i", projector, centers), rcond=None)[0]
    depth_along_axes = ((focus - centers) * axes).sum(1)
    if (depth_along_axes <= 0).any():
        return "unbounded", f"cameras {max_angle:.0f} deg apart but their axes do not converge in front of all of them", max_angle
    camera_distance = float(np.linalg.norm(centers - focus, axis=1).min())
    if points is not None and len(points) > 0:
        radius = float(np.quantile(np.linalg.norm(points - focus, axis=1), 0.9))
        if radius > BOUNDED_CLOUD_RADIUS_FRACTION * camera_distance:
            return (
                "unbounded",
                f"cameras look inward ({max_angle:.0f} deg apart) but 10% of the cloud lies beyond "
                f"{radius:.2f} from their focus, cameras at {camera_distance:.2f}",
                max_angle,
            )
        return (
            "object-centric",
            f"cameras {max_angle:.0f} deg apart look at one point; 90% of the cloud within {radius:.2f} of it, "
            f"cameras at {camera_distance:.2f}",
            max_angle,
        )
    return "object-centric", f"cameras {max_angle:.0f} deg apart look at one point in front of all of them", max_angle


def background_colour_fractions(pixels: torch.Tensor) -> Dict[str, float]:
    """Shares of ``(K, 3)`` pixels in [0, 1] within 0.05 of pure white and of pure black on every channel.

    Convention: ``K = 0`` gives 0 for both.
    """
    pixels = pixels.float().reshape(-1, 3)
    if len(pixels) == 0:
        return {"white": 0.0, "black": 0.0}
    return {
        "white": float((pixels > 1.0 - BACKGROUND_TOLERANCE).all(dim=-1).float().mean()),
        "black": float((pixels < BACKGROUND_TOLERANCE).all(dim=-1).float().mean()),
    }


def uniform_background(border_pixels: torch.Tensor) -> Tuple[Optional[str], str]:
    """``"white"``, ``"black"`` or None from image border pixels ``(K, 3)`` in [0, 1].

    At least 90% of the border within 0.05 of pure white (or black) on every channel counts as uniform.
    """
    if border_pixels.numel() == 0:
        return None, "no border pixels"
    fractions = background_colour_fractions(border_pixels)
    colour = max(fractions, key=fractions.get)
    evidence = f"{100 * fractions[colour]:.0f}% of image border pixels are {colour}"
    return (colour if fractions[colour] >= BACKGROUND_BORDER_FRACTION else None), evidence


def border_pixels(image: torch.Tensor, width: int = 2, used: Optional[torch.Tensor] = None) -> torch.Tensor:
    """The ``width``-pixel frame of an ``(H, W, 3)`` image as ``(K, 3)``; with ``used`` (``(H, W)`` or
    ``(H, W, 1)`` bool, a nerfstudio mask) only its True pixels of the frame."""
    height, w = image.shape[:2]
    mask = torch.zeros(height, w, dtype=torch.bool)
    mask[:width], mask[-width:], mask[:, :width], mask[:, -width:] = True, True, True, True
    if used is not None:
        mask &= used.reshape(height, w).bool()
    return image[..., :3][mask]


def median_luminance(image: torch.Tensor, used: Optional[torch.Tensor] = None) -> float:
    """Median of the Rec. 601 luma of an ``(H, W, 3)`` image in [0, 1], over the True pixels of ``used``
    (``(H, W)`` or ``(H, W, 1)`` bool) when given. Convention: no pixel used gives NaN."""
    luma = image[..., 0] * 0.299 + image[..., 1] * 0.587 + image[..., 2] * 0.114
    if used is not None:
        luma = luma[used.reshape(luma.shape).bool()]
    return float(luma.median()) if luma.numel() else float("nan")




def scene_facts(
    cam_to_world: np.ndarray,
    points: Optional[np.ndarray],
    scene_format: str,
    prior_backend: Optional[str],
    has_depth_prior: bool,
    image_borders: Sequence[torch.Tensor],
    median_lumas: Sequence[float],
    low_frequency_fraction: Optional[float],
    pose_residual_px: Optional[float] = None,
    pose_reliable: Optional[bool] = None,
    pose_unreliable_reasons: Optional[Sequence[str]] = None,
    focal_reliable: Optional[bool] = None,
    only_training_blind: bool = False,
    frustum_points: Optional[np.ndarray] = None,
    patch_region_fraction: Optional[float] = None,
    patch_region_colours: Optional[Dict[str, float]] = None,
) -> SceneFacts:
    """Measure a scene for :func:`make_plan` (inputs: normalized OpenCV cameras and cloud, per-image stats)."""
    kind, evidence, angle = classify_scene(cam_to_world, points)
    background, bg_evidence = uniform_background(torch.cat([b.reshape(-1, 3) for b in image_borders]))
    cloud_bounds = None
    if points is not None and len(points) > 0:
        cloud_bounds = np.quantile(points, [0.005, 0.995], axis=0).astype(float).tolist()
    frustum_bounds = None
    if frustum_points is not None and len(frustum_points) > 0:
        frustum_bounds = [frustum_points.min(0).astype(float).tolist(), frustum_points.max(0).astype(float).tolist()]
    pose_source = "dataset" if scene_format != "prior" else f"prior:{prior_backend or 'unknown'}"
    return SceneFacts(
        num_views=int(len(cam_to_world)),
        scene_format=scene_format,
        pose_source=pose_source,
        has_depth_prior=has_depth_prior,
        scene_kind=kind,
        scene_kind_evidence=evidence,
        max_axis_angle_deg=angle,
        cloud_bounds=cloud_bounds,
        frustum_bounds=frustum_bounds,
        background=background,
        background_evidence=bg_evidence,
        low_frequency_fraction=low_frequency_fraction,
        patch_region_fraction=patch_region_fraction,
        patch_region_colours=patch_region_colours,
        exposure_spread=float(max(median_lumas) - min(median_lumas)) if median_lumas else None,
        pose_residual_px=pose_residual_px,
        pose_reliable=pose_reliable,
        pose_unreliable_reasons=list(pose_unreliable_reasons or []),
        only_training_blind=bool(only_training_blind),
        focal_reliable=focal_reliable,
        depth_source=(prior_backend or "unknown") if has_depth_prior else None,
    )


# --------------------------------------------------------------------------------------- deciding


def _decide(name: str, explicit: Any, auto_value: Any, reason: str) -> PlanDecision:
    if explicit is not None:
        return PlanDecision(name, explicit, f"(automatic choice would be {auto_value}: {reason})", overridden=True)
    return PlanDecision(name, auto_value, reason)


def depth_source_reason(depth_source: Optional[str]) -> str:
    """Why the depth prior is what it is, for the plan's ``depth_prior`` line (``depth_source`` as in
    :class:`SceneFacts`)."""
    if depth_source is None:
        return "no depth prior: none asked for (--depth-prior none) or none could be made"
    if depth_source == "sensor":
        return ("the dataset's sensor depth (transforms.json depth_file_path), with its own confidence, "
                "instead of the plane sweep")
    if depth_source == "given":
        return "dense depth by plane sweep on the dataset's poses (no sensor depth read: none in the dataset, or --sensor-depth ignore)"
    return f"dense depth from the {depth_source} front end"


def make_plan(facts: SceneFacts, model_config) -> ScenePlan:
    """Decisions for every auto option of a :class:`SparsePoseModelConfig` (``None`` = decide)."""
    cfg = model_config
    decisions: List[PlanDecision] = []
    decisions.append(
        PlanDecision(
            "pose_source",
            facts.pose_source,
            "poses read from the dataset: pose estimation skipped"
            if facts.pose_source == "dataset"
            else f"poses estimated by the {facts.pose_source.split(':', 1)[1]} front end",
        )
    )
    decisions.append(PlanDecision("depth_prior", facts.depth_source or "none", depth_source_reason(facts.depth_source)))
    if facts.has_depth_prior:
        lf = facts.low_frequency_fraction or 0.0
        region = facts.patch_region_fraction if facts.patch_region_fraction is not None else lf
        described = f"{100 * lf:.1f}% of training pixels are textureless"
        if abs(region - lf) > 1e-9:
            described += f", {100 * region:.1f}% with a prior confident enough for depth patches"
        colours = facts.patch_region_colours or {}
        colour = max(colours, key=colours.get) if colours else None
        if region >= MIN_LOW_FREQUENCY_FRACTION and colour is not None and colours[colour] >= MAX_PATCH_REGION_ON_BACKGROUND:
            lf_value, lf_reason = False, (
                f"{described}, but {100 * colours[colour]:.0f}% of them are plain {colour} "
                f"(>= {100 * MAX_PATCH_REGION_ON_BACKGROUND:.0f}%): background, with no surface for a depth patch to shape"
            )
        elif region >= MIN_LOW_FREQUENCY_FRACTION:
            lf_value, lf_reason = True, f"{described} (>= {100 * MIN_LOW_FREQUENCY_FRACTION:.0f}%)"
        else:
            lf_value, lf_reason = False, f"{described} (< {100 * MIN_LOW_FREQUENCY_FRACTION:.0f}%): no patches worth sampling"
        decisions.append(_decide("low_frequency_regularization", cfg.low_frequency_regularization, lf_value, lf_reason))
        decisions.append(_decide("confidence_depth_loss", cfg.confidence_depth_loss, True, "a depth prior with confidence is available"))
    else:
        reason = "no depth prior: L_U, L_M and the patch sampler have nothing to supervise with"
        decisions.append(_decide("low_frequency_regularization", cfg.low_frequency_regularization, False, reason))
        decisions.append(_decide("confidence_depth_loss", cfg.confidence_depth_loss, False, reason))

    kind = facts.scene_kind
    contraction = kind == "unbounded"
    decisions.append(
        _decide(
            "scene_contraction",
            cfg.scene_contraction,
            contraction,
            f"{kind} ({facts.scene_kind_evidence})"
            + ("" if contraction else ": sampling stays inside the prior's near/far and a box around the scene"),
        )
    )
    sampler = {"forward-facing": "disparity", "object-centric": "uniform", "unbounded": "piecewise"}[kind]
    decisions.append(_decide("initial_sampler", cfg.initial_sampler, sampler, f"{kind} scene"))

    if facts.background is not None:
        bg, bg_reason = facts.background, f"uniform background ({facts.background_evidence})"
    else:
        bg, bg_reason = "last_sample", f"no uniform background ({facts.background_evidence})"
    decisions.append(_decide("background_color", cfg.background_color, bg, bg_reason))

    if facts.num_views < APPEARANCE_MIN_VIEWS:
        app, app_reason = False, f"{facts.num_views} views (< {APPEARANCE_MIN_VIEWS}): too few to learn per-image appearance"
    elif facts.exposure_spread is not None and facts.exposure_spread <= EXPOSURE_MAX_SPREAD:
        app, app_reason = False, f"exposure is uniform across views (median luminance spread {facts.exposure_spread:.3f})"
    else:
        app, app_reason = True, f"exposure differs between views (median luminance spread {facts.exposure_spread:.3f})"
    decisions.append(_decide("appearance_embedding", cfg.appearance_embedding, app, app_reason))

    cam, cam_reason = camera_refinement_rule(facts.pose_source, facts.pose_reliable, facts.only_training_blind,
                                             facts.pose_unreliable_reasons, facts.pose_residual_px)
    decisions.append(_decide("camera_refinement", cfg.camera_refinement, cam, cam_reason))
    focal, focal_reason = focal_refinement_rule(facts.pose_source, facts.focal_reliable, facts.only_training_blind)
    decisions.append(_decide("focal_refinement", cfg.focal_refinement, focal, focal_reason))

    plan = ScenePlan(facts=facts, decisions=decisions)
    if not plan.value("scene_contraction"):
        plan.scene_box = bounded_scene_box(facts)
    return plan


def bounded_scene_box(facts: SceneFacts) -> List[List[float]]:
    """Box the field is confined to when there is no contraction.

    Object-centric: the cloud's box plus 10% (the unit cube without a cloud: normalization put the
    region of interest there). Forward-facing: the union of the cloud's box and the training frusta
    between near and far, plus 5%, so that no training ray leaves the box before its far bound.
    """
    boxes = []
    if facts.cloud_bounds is not None:
        boxes.append(np.asarray(facts.cloud_bounds))
    if facts.scene_kind != "object-centric" and facts.frustum_bounds is not None:
        boxes.append(np.asarray(facts.frustum_bounds))
    if not boxes:
        boxes.append(np.array([[-1.0] * 3, [1.0] * 3]))
    low = np.min([b[0] for b in boxes], axis=0)
    high = np.max([b[1] for b in boxes], axis=0)
    pad = (0.1 if facts.scene_kind == "object-centric" else 0.05) * (high - low) / 2
    return [(low - pad).astype(float).tolist(), (high + pad).astype(float).tolist()]


def frustum_corners(
    cam_to_world: np.ndarray, intrinsics: np.ndarray, image_sizes: np.ndarray, near_far: np.ndarray
) -> np.ndarray:
    """``(8 N, 3)`` corners of each camera's view frustum between its near and far z-depths.

    Args:
        cam_to_world: ``(N, 4, 4)`` OpenCV; intrinsics ``(N, 3, 3)``; image_sizes ``(N, 2)`` (width,
        height); near_far ``(N, 2)``.
    """
    corners = []
    for c2w, k, (width, height), bounds in zip(cam_to_world, intrinsics, image_sizes, near_far):
        pixels = np.array([[0, 0, 1], [width, 0, 1], [0, height, 1], [width, height, 1]], dtype=np.float64)
        rays = pixels @ np.linalg.inv(k).T  # z = 1
        for depth in bounds:
            corners.append((rays * depth) @ c2w[:3, :3].T + c2w[:3, 3])
    return np.concatenate(corners).reshape(-1, 3)


PLANNED_OPTIONS = (
    "low_frequency_regularization",
    "confidence_depth_loss",
    "scene_contraction",
    "initial_sampler",
    "background_color",
    "appearance_embedding",
    "camera_refinement",
    "focal_refinement",
)


def apply_plan(plan: ScenePlan, model_config) -> None:
    """Write the plan's decisions into ``model_config`` (in place), so the saved config holds them."""
    for name in PLANNED_OPTIONS:
        if any(d.name == name for d in plan.decisions):  # plans saved before an option existed lack it
            setattr(model_config, name, plan.value(name))
    model_config.camera_optimizer.mode = "SO3xR3" if plan.value("camera_refinement") else "off"
