"""Refining the shared focal length of the training cameras during training.

nerfstudio's camera optimizer corrects poses only; where the front end could not pin the focal
length (``quality.focal_reliable`` false), the scene plan turns this on and the model learns one
log scale of the focal shared by all training views, applied to each training ray before the pose
correction.
"""

from __future__ import annotations

import torch


def scale_ray_focal(directions: torch.Tensor, rotations: torch.Tensor, log_scale: torch.Tensor) -> torch.Tensor:
    r"""Ray directions of pinhole cameras whose focal length is multiplied by :math:`s = e^{\ell}`.

    A pixel's camera-frame direction is :math:`((u - c_x)/f, (v - c_y)/f, \pm 1)`, so scaling the
    focal by ``s`` divides its first two camera-frame components by ``s``: the direction is rotated into
    the camera frame, its x and y are divided by ``s``, and it is rotated back and renormalized.

    Args:
        directions: ``(R, 3)`` world-frame unit directions.
        rotations: ``(R, 3, 3)`` camera-to-world rotations of each ray's camera (any axis convention
            whose optical axis is the camera-frame z, e.g. nerfstudio's OpenGL one).
        log_scale: scalar tensor :math:`\ell` (differentiable).

    Returns:
        ``(R, 3)`` unit directions. Convention: ``log_scale = 0`` returns the directions unchanged (up
        to rounding); a ray along the optical axis never changes.
    """
    cam = torch.einsum("rji,rj->ri", rotations, directions)  # R^T d
    factor = torch.exp(-log_scale)
    cam = torch.stack([cam[:, 0] * factor, cam[:, 1] * factor, cam[:, 2]], dim=-1)
    world = torch.einsum("rij,rj->ri", rotations, cam)
    return world / world.norm(dim=-1, keepdim=True).clamp(min=1e-12)
