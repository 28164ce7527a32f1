"""Virtual cameras between and around the training cameras, whose patches regularize the views no photo
covers (RegNeRF's unseen-view depth smoothness; the per-view study found the held-out error grows with
the distance from the training cameras).

Cameras here are nerfstudio's: ``(N, 3, 4)`` camera-to-world, OpenGL axes (x right, y up, the camera
looks down -z).
"""

from __future__ import annotations

from typing import Tuple

import torch


def focus_points(cam_to_world: torch.Tensor, focus_distances: torch.Tensor) -> torch.Tensor:
    """The point each camera looks at, ``focus_distances`` ahead of it along its optical axis.

    Args:
        cam_to_world: ``(N, 3, 4)``.
        focus_distances: ``(N,)`` distances along the axis (same units as the centres).

    Returns:
        ``(N, 3)``.
    """
    if cam_to_world.ndim != 3 or cam_to_world.shape[1:] != (3, 4):
        raise ValueError(f"cam_to_world must be (N, 3, 4), got {tuple(cam_to_world.shape)}")
    if focus_distances.shape != cam_to_world.shape[:1]:
        raise ValueError(f"focus_distances must be (N,) = ({cam_to_world.shape[0]},), got {tuple(focus_distances.shape)}")
    return cam_to_world[:, :, 3] - focus_distances[:, None] * cam_to_world[:, :, 2]


def look_at(centres: torch.Tensor, targets: torch.Tensor, up: torch.Tensor, fallback: torch.Tensor) -> torch.Tensor:
    """Rotations of cameras at ``centres`` looking at ``targets`` with ``up`` as close to their y axis as
    the view direction allows.

    Args:
        centres, targets, up: ``(M, 3)``.
        fallback: ``(M, 3, 3)`` rotation used where the look-at is undefined.

    Returns:
        ``(M, 3, 3)`` camera-to-world rotations (columns x, y, z; the camera looks down -z).

    Convention:
        Where a target coincides with its centre, or ``up`` is parallel to the view direction (or
        zero), the rotation is ``fallback``'s.
    """
    forward = targets - centres
    forward_norm = forward.norm(dim=-1, keepdim=True)
    z = -forward / forward_norm.clamp(min=torch.finfo(forward.dtype).tiny)
    x = torch.linalg.cross(up, z, dim=-1)
    x_norm = x.norm(dim=-1, keepdim=True)
    x = x / x_norm.clamp(min=torch.finfo(x.dtype).tiny)
    y = torch.linalg.cross(z, x, dim=-1)
    rotation = torch.stack([x, y, z], dim=-1)
    scale = torch.maximum(centres.norm(dim=-1, keepdim=True), targets.norm(dim=-1, keepdim=True)).clamp(min=1.0)
    up_norm = up.norm(dim=-1, keepdim=True)
    defined = (forward_norm > 1e-6 * scale) & (up_norm > 0) & (x_norm > 1e-6 * up_norm)
    return torch.where(defined[..., None], rotation, fallback)


def sample_unseen_poses(
    cam_to_world: torch.Tensor,
    focus_distances: torch.Tensor,
    num: int,
    generator: torch.Generator,
    spread: float = 0.5,
) -> Tuple[torch.Tensor, torch.Tensor]:
    r"""``num`` virtual cameras around the training rig, each with the training camera nearest to it.

    A virtual camera mixes the training cameras with random convex weights :math:`w` (uniform on the
    simplex): its centre is :math:`\sum_i w_i c_i` plus a Gaussian offset of standard deviation
    ``spread`` times the rig's spread (RMS distance of the centres from their mean), so that it also
    leaves the cameras' hull, where held-out views are; it looks at :math:`\sum_i w_i f_i`, the same mix
    of the cameras' focus points (:func:`focus_points`), with the mixed up vector. On a forward-facing
    rig that keeps the common viewing direction; on a rig around an object it looks at the object.

    Args:
        cam_to_world: ``(N, 3, 4)`` training cameras.
        focus_distances: ``(N,)`` how far ahead each camera's subject is (e.g. its median prior depth).
        num: cameras to draw (``M``).
        generator: the draws' generator.
        spread: offset scale, in rig spreads.

    Returns:
        ``(M, 3, 4)`` virtual cameras and ``(M,)`` long index of the nearest training camera (by centre).

    Convention:
        One training camera (or all at one centre) has zero spread: the virtual cameras are its copies.
        Where the look-at is undefined (see :func:`look_at`) the nearest camera's rotation is kept.
        ``num = 0`` gives empty tensors.
    """
    if num < 0:
        raise ValueError(f"num must be >= 0, got {num}")
    if spread < 0:
        raise ValueError(f"spread must be >= 0, got {spread}")
    targets = focus_points(cam_to_world, focus_distances)
    count = cam_to_world.shape[0]
    if count == 0:
        raise ValueError("sample_unseen_poses needs at least one training camera")
    dtype = cam_to_world.dtype
    centres = cam_to_world[:, :, 3]
    rig_spread = (centres - centres.mean(dim=0)).norm(dim=-1).pow(2).mean().sqrt()
    # Normalized exponentials are uniform on the simplex (Dirichlet(1, ..., 1)).
    weights = -torch.log(torch.rand(num, count, generator=generator, dtype=dtype).clamp(min=1e-12))
    weights = weights / weights.sum(dim=1, keepdim=True)
    offsets = torch.randn(num, 3, generator=generator, dtype=dtype) * spread * rig_spread
    new_centres = weights @ centres + offsets
    nearest = torch.cdist(new_centres, centres).argmin(dim=1)
    up = weights @ cam_to_world[:, :, 1]
    rotation = look_at(new_centres, weights @ targets, up, cam_to_world[nearest, :, :3])
    return torch.cat([rotation, new_centres[:, :, None]], dim=2), nearest
