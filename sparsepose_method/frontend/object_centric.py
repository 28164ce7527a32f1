"""Object-centric pose fallback: camera poses of a few wide-baseline views of one object from silhouettes.

Where feature matching has nothing to offer (views 90-180 degrees apart around an object on a plain
background: NeRF-synthetic renders, turntable captures), the outline of the object still constrains
the cameras. This module estimates the poses of ``N`` such views under an *orbit prior*:

- every camera looks at the object centre (the principal point sees it) from the same distance;
- cameras are upright about one world "up" axis: their roll is a shared multiple of 90 degrees
  (landscape, portrait or upside-down photos), refined afterwards per camera;
- one shared pinhole focal length, the principal point at the image centre.

A camera is then ``(azimuth, elevation)`` on a sphere around the object (:func:`orbit_cameras`).
Hypotheses are scored by silhouette consistency:

- *epipolar tangency* (:func:`tangency_errors`): the outer epipolar tangents of one silhouette must
  map onto those of the other (frontier points). It needs only convex hulls, so an exhaustive
  orbit grid of three views (pair errors on 3-D grids, summed over the pairs for every 5-D cell)
  costs under a second;
- *silhouette coherence* (:func:`silhouette_coherence`, Hernandez, Schmitt & Cipolla 2007): the
  fraction of each silhouette whose viewing ray meets the other views' cones at one depth -- the
  visual hull of the others must explain it. Tangency alone has many near-perfect wrong solutions
  (two constraints per pair) and is sharp near the true cameras, which a grid cell misses by a few
  degrees; a coarse coherence screens the grid's best cells down to the few that are hill-climbed,
  the full one ranks the climbed ones and drives the final refinement (per-camera roll, off-centre
  tilt and distance, shared focal).

When features do verify a pair (e.g. two neighbouring views of three), that pair anchors the
search (:func:`_anchored_hypotheses`): its relative pose at each focal of a grid, the other views
placed around it by silhouettes, and its matches' Sampson error added to the score.

Limits (measured on lego/temple, see ``benchmarks/results/frontend_object_centric.md``): three
silhouettes of a smooth or box-like object can be explained by more than one camera set, so a
placed result can be wrong with a good score -- on lego's standard views the true cameras score
worse than a wrong set 110 degrees away, so what a search returns there is chance; the focal length
is weakly constrained.

Convention: the world frame of the result is centred on the object, ``z`` is the up axis, the
cameras are at unit distance (the scale of a reconstruction without correspondences is arbitrary).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import List, Optional, Sequence, Tuple

import numpy as np
import torch
import torch.nn.functional as F

from sparsepose_method.frontend.parallel import ForkedSlices, map_forked, usable_cpus

# ------------------------------------------------------------------------------------- silhouettes


def otsu_threshold(values: np.ndarray, bins: int = 256) -> float:
    """Otsu's threshold of a 1-D sample (maximizes the between-class variance).

    Convention: a constant sample gives its value; tied maxima (an empty gap between the classes)
    give the middle of the gap.
    """
    values = np.asarray(values, dtype=np.float64).ravel()
    lo, hi = float(values.min()), float(values.max())
    if hi <= lo:
        return lo
    hist, edges = np.histogram(values, bins=bins, range=(lo, hi))
    centres = (edges[:-1] + edges[1:]) / 2
    w0 = np.cumsum(hist).astype(np.float64)
    m0 = np.cumsum(hist * centres)
    total, mean_total = w0[-1], m0[-1]
    w1 = total - w0
    ok = (w0 > 0) & (w1 > 0)
    between = np.zeros_like(centres)
    between[ok] = (mean_total * w0[ok] / total - m0[ok]) ** 2 / (w0[ok] * w1[ok])
    # Thresholds in an empty gap between the classes tie: take the middle of the tied run.
    ties = np.flatnonzero(between >= between.max() * (1 - 1e-12))
    return float(centres[ties].mean())


@dataclass
class Silhouette:
    """Foreground mask of one view and how trustworthy it is as an object outline.

    Attributes:
        mask: ``(H, W)`` bool, holes filled.
        border_fraction: fraction of the image border covered by the mask (an object cut by the
            image frame has no complete outline).
        area_fraction: mask area / image area.
        contrast: median colour distance of the mask from the background over the background's own
            spread (high for a clean backdrop).
    """

    mask: np.ndarray
    border_fraction: float
    area_fraction: float
    contrast: float

    @property
    def usable(self) -> bool:
        return self.border_fraction < 0.02 and 0.01 < self.area_fraction < 0.8 and self.contrast > 3.0


def foreground_silhouette(rgb: np.ndarray, alpha: Optional[np.ndarray] = None) -> Silhouette:
    """Silhouette of an object photographed on a near-uniform background.

    With ``alpha`` (``(H, W)`` uint8, e.g. NeRF-synthetic renders) the mask is ``alpha > 127``.
    Otherwise the background colour is the median of the image border and the mask is the pixels
    whose RGB distance from it exceeds Otsu's threshold. Both are cleaned by a 2-pixel opening,
    components smaller than 5% of the largest are dropped and holes are filled (a filled silhouette
    is a superset of the true one, which keeps the visual hull conservative).

    Convention: an image with no foreground gives an empty mask with ``usable`` False.
    """
    from scipy import ndimage

    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"rgb must be (H, W, 3), got {rgb.shape}")
    x = rgb.astype(np.float32)
    border = np.concatenate([x[0], x[-1], x[:, 0], x[:, -1]])
    background = np.median(border, axis=0)
    diff = x - background
    dist = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))  # (np.linalg.norm: 4x the time)
    if alpha is not None:
        mask = np.asarray(alpha) > 127
    else:
        mask = dist > otsu_threshold(dist)
    mask = ndimage.binary_opening(mask, iterations=2)
    labels, count = ndimage.label(mask)
    if count:
        sizes = ndimage.sum(mask, labels, range(1, count + 1))
        mask = np.isin(labels, np.flatnonzero(sizes >= 0.05 * sizes.max()) + 1)
    mask = ndimage.binary_fill_holes(mask)
    edge = np.concatenate([mask[0], mask[-1], mask[:, 0], mask[:, -1]])
    bg_dist = np.linalg.norm(border - background, axis=-1)
    spread = max(float(np.percentile(bg_dist, 90)), 1.0)
    contrast = float(np.median(dist[mask]) / spread) if mask.any() else 0.0
    return Silhouette(mask=mask, border_fraction=float(edge.mean()), area_fraction=float(mask.mean()), contrast=contrast)


# ------------------------------------------------------------------------------------ orbit cameras


def orbit_cameras(azimuth, elevation, roll, distance=1.0) -> torch.Tensor:
    r"""OpenCV camera-to-world matrices of cameras on a sphere looking at the origin, ``z`` up.

    The centre is :math:`d(\cos e \cos a, \cos e \sin a, \sin e)`; with ``roll = 0`` the image x axis
    is horizontal and the image y axis points down (world up appears up in the image); ``roll``
    turns the camera about its optical axis (image content turns by ``-roll``).

    Args: broadcastable tensors (radians); returns ``(..., 4, 4)`` float64.
    Convention: at ``|elevation| = 90`` degrees the azimuth fixes the image axes (no singularity).
    """
    zero = torch.zeros((), dtype=torch.float64)
    return _camera_matrices(*_orbit_frames(azimuth, elevation, roll, zero, zero, distance))


def _orbit_frames(azimuth, elevation, roll, tilt_x, tilt_y, distance) -> Tuple[torch.Tensor, torch.Tensor]:
    """Rotations ``(..., 3, 3)`` and centres ``(..., 3)`` of orbit cameras (:func:`orbit_cameras`) turned
    by ``tilt_x`` then ``tilt_y`` about their own x and y axes (off-centre aim); broadcastable float64."""
    angles = torch.stack(torch.broadcast_tensors(*(torch.as_tensor(v, dtype=torch.float64) for v in (
        azimuth, elevation, roll, tilt_x, tilt_y))))
    (ca, ce, cr, cx, cy), (sa, se, sr, sx, sy) = torch.cos(angles), torch.sin(angles)
    zero = torch.zeros_like(ca)
    # Columns: image right (horizontal), image down, optical axis (towards the origin).
    base = torch.stack([torch.stack([-sa, se * ca, -ce * ca], -1), torch.stack([ca, se * sa, -ce * sa], -1),
                        torch.stack([zero, -ce, -se], -1)], -2)
    # Roll about the optical axis, then the tilts: Rz(roll) Rx(tilt_x) Ry(tilt_y), multiplied out.
    turn = torch.stack([
        torch.stack([cr * cy - sr * sx * sy, -sr * cx, cr * sy + sr * sx * cy], -1),
        torch.stack([sr * cy + cr * sx * sy, cr * cx, sr * sy - cr * sx * cy], -1),
        torch.stack([-cx * sy, sx, cx * cy], -1)], -2)
    centre = torch.stack([ce * ca, ce * sa, se], -1) * torch.as_tensor(distance, dtype=torch.float64)[..., None]
    return base @ turn, centre


def _camera_matrices(rotation: torch.Tensor, centre: torch.Tensor) -> torch.Tensor:
    """``(..., 4, 4)`` camera-to-world from ``(..., 3, 3)`` rotations and ``(..., 3)`` centres."""
    # (numpy's: torch.broadcast_shapes imports sympy on first use, 0.4 s)
    shape = tuple(np.broadcast_shapes(rotation.shape[:-2], centre.shape[:-1]))
    out = torch.zeros(shape + (4, 4), dtype=torch.float64)
    out[..., :3, :3] = rotation
    out[..., :3, 3] = centre
    out[..., 3, 3] = 1.0
    return out


# --------------------------------------------------------------------------- silhouette set (scoring)


@dataclass
class SilhouetteSet:
    """Silhouettes of ``V`` views prepared for batched scoring.

    Attributes:
        sizes: ``(V, 2)`` full image (width, height).
        hulls: per view ``(n, 2)`` convex-hull vertices (full-resolution pixels).
        sdf: ``(V, 1, h, w)`` signed distance to the outline at the scoring resolution (pixels,
            positive inside).
        scale: scoring resolution / full resolution.
        samples: per view ``(P, 2)`` full-resolution pixels inside the silhouette (a fixed random
            subset, half of them within 2 pixels of the outline where coherence is decided).
    """

    sizes: np.ndarray
    hulls: List[np.ndarray]
    sdf: torch.Tensor
    scale: float
    samples: List[np.ndarray]

    @classmethod
    def from_masks(cls, masks: Sequence[np.ndarray], long_side: int = 128, num_samples: int = 300, seed: int = 0) -> "SilhouetteSet":
        from PIL import Image
        from scipy import ndimage
        from scipy.spatial import ConvexHull

        rng = np.random.default_rng(seed)
        height, width = masks[0].shape
        if any(m.shape != (height, width) for m in masks):
            raise ValueError("all silhouettes must have the same size")
        scale = long_side / max(height, width)
        h, w = max(int(round(height * scale)), 8), max(int(round(width * scale)), 8)
        sdf, hulls, samples = [], [], []
        for mask in masks:
            if np.count_nonzero(mask) < 3:
                raise ValueError("a silhouette is empty")
            # The hull of the pixel squares: a pixel between a row's first and last lies on the segment
            # between them, so those two per row (and their corners) give the same hull.
            rows = np.flatnonzero(mask.any(axis=1))
            first = mask[rows].argmax(axis=1)
            last = mask.shape[1] - 1 - mask[rows, ::-1].argmax(axis=1)
            pts = np.concatenate([np.stack([first, rows], 1), np.stack([last, rows], 1)]).astype(np.float64) + 0.5
            corners = np.concatenate([pts + [dx, dy] for dx in (-0.5, 0.5) for dy in (-0.5, 0.5)])
            hull = ConvexHull(corners)
            hulls.append(corners[hull.vertices])
            small = np.asarray(Image.fromarray(mask.astype(np.uint8) * 255).resize((w, h), Image.BILINEAR)) > 127
            inside = ndimage.distance_transform_edt(small)
            outside = ndimage.distance_transform_edt(~small)
            sdf.append(np.where(small, inside - 0.5, 0.5 - outside))
            sy, sx = np.nonzero(small)
            near = inside[sy, sx] <= 2.0
            picks = []
            for group, count in ((np.flatnonzero(near), num_samples // 2), (np.flatnonzero(~near), num_samples - num_samples // 2)):
                if len(group):
                    picks.append(rng.choice(group, min(count, len(group)), replace=False))
            idx = np.concatenate(picks)
            samples.append((np.stack([sx[idx], sy[idx]], 1) + 0.5) / scale)
        return cls(
            sizes=np.array([(width, height)] * len(masks)), hulls=hulls,
            sdf=torch.tensor(np.stack(sdf), dtype=torch.float32)[:, None], scale=scale, samples=samples,
        )

    def __len__(self) -> int:
        return len(self.hulls)

    def subset(self, views: Sequence[int]) -> "SilhouetteSet":
        views = list(views)
        return SilhouetteSet(
            sizes=self.sizes[views], hulls=[self.hulls[v] for v in views], sdf=self.sdf[views], scale=self.scale,
            samples=[self.samples[v] for v in views],
        )

    def signed_distance(self, view: int, uv: torch.Tensor) -> torch.Tensor:
        """Signed distance (scoring-resolution pixels) at full-resolution pixels ``(..., 2)``;
        outside the image it continues the border value (background there)."""
        _, _, h, w = self.sdf.shape
        grid = torch.stack([uv[..., 0] * self.scale / w * 2 - 1, uv[..., 1] * self.scale / h * 2 - 1], -1).float()
        shape = grid.shape[:-1]
        out = F.grid_sample(self.sdf[view : view + 1], grid.reshape(1, -1, 1, 2), mode="bilinear", padding_mode="border", align_corners=False)
        return out.reshape(shape)


def _intrinsics(focal: torch.Tensor, size: Sequence[float], principal: Optional[Sequence[float]] = None) -> torch.Tensor:
    """``(B,)`` focal in pixels -> ``(B, 3, 3)``; principal point ``principal`` or the image centre."""
    k = torch.zeros(focal.shape + (3, 3), dtype=torch.float64)
    k[..., 0, 0] = focal
    k[..., 1, 1] = focal
    k[..., 0, 2] = size[0] / 2.0 if principal is None else principal[0]
    k[..., 1, 2] = size[1] / 2.0 if principal is None else principal[1]
    k[..., 2, 2] = 1.0
    return k


def _outer_tangents(hull: torch.Tensor, epipole: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Touching points of the two lines through ``epipole`` ``(B, 3)`` (homogeneous) tangent to a
    convex polygon ``(n, 2)``: ``(B, 2)`` each, and ``(B,)`` bool, True where the epipole is inside
    (every line through it meets the silhouette: no tangent)."""
    n = len(hull)
    w, e = epipole[:, 2:3], epipole[:, :2]
    # Directions from the epipole scaled by its homogeneous weight, w * vertex - e (valid at infinity
    # too; a negative weight flips every direction, which swaps the two extremes but not the pair).
    # Their dot and cross products with the direction to the centre are linear in the vertices, so
    # one (B, 2) @ (2, 2n) product gives them without forming the (B, n, 2) directions.
    to_centre = hull.mean(dim=0)[None] * w - e
    basis = torch.cat([hull.T, torch.stack([hull[:, 1], -hull[:, 0]])], dim=1)
    prod = to_centre @ basis
    dot = w * prod[:, :n] - (to_centre * e).sum(-1, keepdim=True)
    cross = w * prod[:, n:] - (to_centre[:, :1] * e[:, 1:] - to_centre[:, 1:] * e[:, :1])
    angle = torch.atan2(cross, dot)
    lo_val, lo = angle.min(dim=1)
    hi_val, hi = angle.max(dim=1)
    return hull[lo], hull[hi], (hi_val - lo_val) > np.pi * 0.999


TANGENCY_CAP = 0.05
"""Largest point-line distance (fraction of the longer image side) a tangency error counts."""


def _centred_hulls(sils: SilhouetteSet, principal: Optional[Sequence[float]] = None,
                   dtype: torch.dtype = torch.float64) -> List[torch.Tensor]:
    """Each view's hull in pixels relative to the principal point (``principal``, or the image centre),
    as :func:`_pair_tangency` reads them."""
    centre = np.asarray(sils.sizes[0], dtype=np.float64) / 2.0 if principal is None else np.asarray(principal, dtype=np.float64)
    return [torch.as_tensor(h - centre, dtype=dtype) for h in sils.hulls]


def _pair_geometry(cam_to_world: torch.Tensor, first: Sequence[int], second: Sequence[int]):
    r"""Epipolar geometry of the ``P`` view pairs ``(first[p], second[p])`` of ``(B, V, 4, 4)``
    camera-to-world hypotheses, all pairs in one batch, in normalized camera coordinates (no
    intrinsics): ``(B, P, 3, 3)`` essential matrices :math:`E = R_j^T [c_i - c_j]_\times R_i`
    (:math:`x_j^T E x_i = 0`), ``(B, P, 3)`` epipoles in ``i`` and in ``j`` (the other centre in
    camera coordinates), and ``(B, P)`` True where the centres nearly coincide (baseline under 0.15
    of the distance to the object), which leaves E undetermined. No matrix is inverted: a
    camera-to-world rotation's transpose is its inverse."""
    rot, centre = cam_to_world[..., :3, :3], cam_to_world[..., :3, 3]
    r_i, r_j, c_i, c_j = rot[:, first], rot[:, second], centre[:, first], centre[:, second]
    base = c_i - c_j
    # [b]x R_i holds b x (each column of R_i).
    ess = r_j.transpose(-1, -2) @ torch.linalg.cross(base[..., :, None].expand_as(r_i), r_i, dim=-2)
    e_i = -(base[..., None, :] @ r_i)[..., 0, :]
    e_j = (base[..., None, :] @ r_j)[..., 0, :]
    # Squared lengths (torch's norm is slow on 3-vectors): |b| < 0.15 max(|c_i|, |c_j|).
    reach_sq = torch.maximum((c_i * c_i).sum(-1), (c_j * c_j).sum(-1))
    return ess, e_i, e_j, (base * base).sum(-1) < 0.0225 * reach_sq


def _pair_tangency(ess: torch.Tensor, e_i: torch.Tensor, e_j: torch.Tensor, focal: torch.Tensor,
                   hulls: Sequence[torch.Tensor], pairs: Sequence[Tuple[int, int]], longer: float, cap: float,
                   geometry_index: Optional[Sequence[int]] = None):
    r"""Tangency errors ``(B, P)`` (see :func:`tangency_errors`) of ``P`` pairs from their
    :func:`_pair_geometry` (``ess`` ``(B, G, 3, 3)``, epipoles ``(B, G, 3)``; pair ``k`` uses column
    ``geometry_index[k]``, by default ``k``), ``(B,)`` focal lengths (pixels) and per-view hulls in
    pixels relative to the principal point; also ``(B, P)`` True where an epipole is inside its silhouette.

    A pixel ``x`` (relative to the principal point) is the homogeneous ``(x, f)``: :math:`K^{-1}` up to
    scale, so the pixel epipolar line of ``t`` is ``E (t, f)`` up to scale and the pixel distance of ``u``
    from it is :math:`|(u, f)^T E (t, f)| / \|(E (t, f))_{xy}\|`. The pixel epipole is ``(f e_x, f e_y, e_z)``.
    """
    b, p, g_count = ess.shape[0], len(pairs), e_i.shape[1]
    columns = list(range(p)) if geometry_index is None else list(geometry_index)
    # Pixel epipoles relative to the principal point, column g + side * G (side 0: in i, 1: in j).
    epipoles = torch.cat([e_i, e_j], 1)
    epipoles = torch.cat([epipoles[..., :2] * focal[:, None, None], epipoles[..., 2:]], -1)
    slot_of, ones, twos, insides = {}, [], [], []
    # One tangent search per view, over every epipole it has (pairs sharing a geometry share it).
    for view in sorted({v for pair in pairs for v in pair}):
        slots = sorted({(columns[k], side) for k, pair in enumerate(pairs) for side in (0, 1) if pair[side] == view})
        one, two, inside = _outer_tangents(hulls[view], epipoles[:, [g + side * g_count for g, side in slots]].reshape(-1, 3))
        for g, side in slots:
            slot_of[(view, g, side)] = len(slot_of)
        ones.append(one.reshape(b, len(slots), 2))
        twos.append(two.reshape(b, len(slots), 2))
        insides.append(inside.reshape(b, len(slots)))
    # (B, S, 3, 2): each slot's two touching points as columns (x, y, f).
    points = torch.stack([torch.cat(ones, 1), torch.cat(twos, 1)], -1)
    points = torch.cat([points, focal[:, None, None, None].expand(b, points.shape[1], 1, 2)], -2)
    inside = torch.cat(insides, 1)
    slot_i = [slot_of[(pairs[k][0], columns[k], 0)] for k in range(p)]
    slot_j = [slot_of[(pairs[k][1], columns[k], 1)] for k in range(p)]
    pts_i, pts_j = points[:, slot_i], points[:, slot_j]  # (B, P, 3, 2)
    inside = inside[:, slot_i] | inside[:, slot_j]
    ess = ess if columns == list(range(ess.shape[1])) else ess[:, columns]
    lines_j = ess @ pts_i  # epipolar lines in j of t1, t2
    lines_i = ess.transpose(-1, -2) @ pts_j  # in i of u1, u2
    # num[b, a] = u_b^T E t_a, shared by the line of t_a in j and that of u_b in i.
    num = (pts_j.transpose(-1, -2) @ lines_j).abs()  # (B, P, 2, 2)
    norm_j = torch.hypot(lines_j[..., 0, :], lines_j[..., 1, :]).clamp(min=1e-12)  # (B, P, 2) over a
    norm_i = torch.hypot(lines_i[..., 0, :], lines_i[..., 1, :]).clamp(min=1e-12)  # over b
    dist = ((num / norm_j[..., None, :] / longer).clamp(max=cap) + (num / norm_i[..., :, None] / longer).clamp(max=cap))
    straight = dist[..., 0, 0] + dist[..., 1, 1]
    crossed = dist[..., 0, 1] + dist[..., 1, 0]
    return torch.minimum(straight, crossed) / 4.0, inside


def _tangency_of(geometry, focal: torch.Tensor, hulls: Sequence[torch.Tensor], pairs: Sequence[Tuple[int, int]],
                 longer: float, cap: float, geometry_index: Optional[Sequence[int]] = None) -> torch.Tensor:
    """``(B, P)`` :func:`tangency_errors` of pairs from their :func:`_pair_geometry` and the hulls
    (``geometry_index``: see :func:`_pair_tangency`)."""
    ess, e_i, e_j, coincident = geometry
    err, inside = _pair_tangency(ess, e_i, e_j, focal, hulls, pairs, longer, cap, geometry_index)
    columns = list(range(len(pairs))) if geometry_index is None else list(geometry_index)
    coincident = coincident if columns == list(range(coincident.shape[1])) else coincident[:, columns]
    return torch.where(inside | coincident, torch.full_like(err, cap / 2), err)


def fundamental_tangency_error(fmat: np.ndarray, sils: SilhouetteSet, i: int, j: int, cap: float = TANGENCY_CAP) -> float:
    """Epipolar-tangency error (fraction of the longer side) of views ``i, j`` under a fundamental
    matrix (``x_j^T F x_i = 0``), epipoles from its null spaces: a matched pair's geometry must also
    explain the two outlines. Convention: an epipole inside a silhouette gives ``cap / 2``."""
    f = torch.as_tensor(fmat, dtype=torch.float64)
    e_i = torch.linalg.svd(f).Vh[-1]  # F e_i = 0
    e_j = torch.linalg.svd(f.T).Vh[-1]
    hulls = [torch.as_tensor(sils.hulls[v], dtype=torch.float64) for v in (i, j)]
    # Pixels as they are: the "camera" whose intrinsics are the identity, focal 1.
    err, inside = _pair_tangency(f[None, None], e_i[None, None], e_j[None, None], torch.ones(1, dtype=torch.float64),
                                 hulls, [(0, 1)], float(max(sils.sizes[0])), cap)
    return float(cap / 2) if bool(inside) else float(err)


def tangency_errors(
    sils: SilhouetteSet, cam_to_world: torch.Tensor, focal: torch.Tensor, cap: float = TANGENCY_CAP,
    principal: Optional[Sequence[float]] = None, pairs: Optional[Sequence[Tuple[int, int]]] = None,
) -> torch.Tensor:
    r"""Epipolar-tangency error of every view pair (``i < j`` in order, or only ``pairs``), ``(B, P)``
    for ``(B, V, 4, 4)`` hypotheses.

    For the pair ``(i, j)`` the outer tangents from the epipole to silhouette ``i`` touch it at
    :math:`t_1, t_2`; their epipolar lines :math:`F t_k` in view ``j`` must pass through the
    touching points :math:`u_1, u_2` of silhouette ``j`` (frontier points). The error is the mean
    point-line distance, symmetric in ``i, j``, best of the two pairings, as a fraction of the longer
    image side, each distance capped at ``cap``. Convention: a pair whose epipole lies inside a
    silhouette has no outer tangents, or whose centres nearly coincide (baseline under 0.15 of the
    distance to the object, about 9 degrees), gets ``cap / 2`` (neither evidence for nor against).
    """
    v = cam_to_world.shape[1]
    hulls = _centred_hulls(sils, principal)
    pairs = list(pairs) if pairs is not None else [(i, j) for i in range(v) for j in range(i + 1, v)]
    geometry = _pair_geometry(cam_to_world, [i for i, _ in pairs], [j for _, j in pairs])
    return _tangency_of(geometry, focal, hulls, pairs, float(max(sils.sizes[0])), cap)


def silhouette_coherence(
    sils: SilhouetteSet, cam_to_world: torch.Tensor, focal: torch.Tensor, radius: float, num_depths: int = 48,
    margin_px: float = 1.0, softness_px: float = 0.5, principal: Optional[Sequence[float]] = None,
) -> torch.Tensor:
    r"""Silhouette coherence of ``(B, V, 4, 4)`` hypotheses: ``(B, V)`` in [0, 1].

    For each sample pixel of silhouette ``i`` the viewing ray is sampled at ``num_depths`` depths
    within ``radius`` of the object centre (the origin); a sample is inside the other views' cones
    with softness :math:`\sigma((d_j + m) / s)` (``d_j`` signed distance to silhouette ``j`` in
    scoring pixels, margin ``m`` absorbs segmentation and discretization error), a ray is explained
    by its best sample (the minimum over the other views, maximum along the ray), and the score of
    view ``i`` is the mean over its samples. 1 means the visual hull of the other views explains
    the whole silhouette.
    """
    b, v = cam_to_world.shape[:2]
    w2c = torch.linalg.inv(cam_to_world).float()
    c2w = cam_to_world.float()
    size = sils.sizes[0]
    k = _intrinsics(focal, size, principal).float()
    _, _, h, w = sils.sdf.shape
    # Pixel -> grid_sample coordinate of the scoring map, folded into the projection: u = x / z * a + c.
    a_u, c_u = k[:, 0, 0] * (2 * sils.scale / w), k[:, 0, 2] * (2 * sils.scale / w) - 1
    a_v, c_v = k[:, 1, 1] * (2 * sils.scale / h), k[:, 1, 2] * (2 * sils.scale / h) - 1
    out = torch.zeros(b, v)
    steps = torch.linspace(-1.0, 1.0, num_depths)
    for i in range(v):
        pix = torch.as_tensor(sils.samples[i], dtype=torch.float32)
        rays = torch.cat([pix, torch.ones(len(pix), 1)], 1)  # (P, 3)
        rays = rays @ torch.linalg.inv(k).transpose(-1, -2)  # (B, P, 3)
        dist = c2w[:, i, :3, 3].norm(dim=-1)  # (B,)
        depth = (dist[:, None] + radius * steps[None]).clamp(min=1e-3)[:, None, :]  # (B, 1, S)
        ray_world = rays @ c2w[:, i, :3, :3].transpose(-1, -2)  # (B, P, 3)
        deepest = None  # (B, P, S): signed distance to the nearest-outside other silhouette
        for j in range(v):
            if j == i:
                continue
            # A ray point o + d r in camera j is o_j + d r_j: the (B, P, S, 3) points are never formed.
            ray_j = ray_world @ w2c[:, j, :3, :3].transpose(-1, -2)  # (B, P, 3)
            origin_j = (w2c[:, j, :3, :3] @ c2w[:, i, :3, 3, None])[..., 0] + w2c[:, j, :3, 3]  # (B, 3)
            x, y, z = (origin_j[:, None, None, c] + depth * ray_j[:, :, None, c] for c in range(3))
            inv_z = 1.0 / z.clamp(min=1e-6)
            grid = torch.stack([x * inv_z * a_u[:, None, None] + c_u[:, None, None], y * inv_z * a_v[:, None, None] + c_v[:, None, None]], -1)
            sd = F.grid_sample(sils.sdf[j : j + 1], grid.reshape(1, -1, 1, 2), mode="bilinear", padding_mode="border",
                               align_corners=False).reshape(z.shape)
            sd = torch.where(z > 1e-6, sd, torch.full_like(sd, -float("inf")))  # behind camera j: outside
            deepest = sd if deepest is None else torch.minimum(deepest, sd)
        # The soft inside test is monotone in the signed distance, so it is applied after the minimum
        # over views and the maximum along the ray (the same value, on (B, P) instead of (B, P, S)).
        out[:, i] = torch.sigmoid((deepest.max(dim=-1).values + margin_px) / softness_px).mean(dim=-1)
    return out


# ------------------------------------------------------------------------------------------ search


@dataclass
class ObjectCentricSettings:
    """Options of :func:`estimate_orbit_poses`."""

    grid_step_deg: float = 7.5
    """Step of the exhaustive azimuth/elevation grid of the first three views."""
    elevation_range_deg: Tuple[float, float] = (-45.0, 85.0)
    """Elevations searched (relative to the shared up axis; symmetric about 0 when a feature pair
    anchors the search, whose up axis has no sign)."""
    focal_starts: Tuple[float, ...] = (0.9, 1.4, 2.2)
    """Focal lengths of the grid, units of the longer image side (refined afterwards); an anchored
    search tries 17 from 0.6 to 4.0 instead, since the anchor pair's pose depends on it."""
    grid_keep: int = 1500
    """Best orbit-grid cells (by epipolar tangency) that the coarse coherence screen scores."""
    anchored_keep: int = 600
    """Best placements of an anchored search (by tangency and the anchor's geometry) that the screen scores."""
    screen_keep: int = 60
    """Best hypotheses after the screen (tangency + ``screen_weight`` (1 - coarse coherence)); they are
    hill-climbed and ranked by coherence. On a 7.5-degree grid the true cameras are up to 4 degrees
    off, where tangency is already poor (sharp near the solution, and many wrong camera sets fit it
    as well): on lego's object splits the cells nearest the truth ranked 12-1034 of the grid's best
    by tangency, 1-283 after the screen."""
    screen_weight: float = 0.2
    """Weight of (1 - coarse coherence) in the screen."""
    screen_samples: int = 60
    """Silhouette samples per view of the coarse coherence (of :class:`SilhouetteSet`'s 300)."""
    screen_depths: int = 16
    """Depth samples per ray of the coarse coherence."""
    screen_margin_px: float = 5.0
    """Margin (scoring pixels) of the coarse coherence: a grid cell's cameras are a few degrees off."""
    climb_iterations: int = 100
    """Iterations of each of the two tangency hill climbs (orbit angles, then with roll, tilt and
    distance) of every kept grid hypothesis."""
    candidates: int = 3
    """Distinct best hypotheses after the coherence ranking that are refined with coherence."""
    refine_iterations: int = 25
    """Iterations of the refinement (per-camera roll, off-axis tilt, distance, focal)."""
    coherence_weight: float = 0.05
    """Weight of (1 - coherence) against the tangency error (fraction of the longer side)."""
    feature_weight: float = 1.0
    """Weight of the mean Sampson error (fraction of the longer side) of feature inliers of pairs
    registered by matching, when some are given."""
    seed: int = 0
    """Seed of the random proposals (results are reproducible)."""
    extend_keep: int = 100
    """With more than 3 views: best triples after the screen (instead of ``screen_keep``) around which
    each further view is placed by its own grid."""
    keep_debug: bool = False
    """Keep every ranked hypothesis in ``OrbitEstimate.details`` (analysis)."""
    workers: Optional[int] = None
    """Forked processes beside this one that share the batched evaluations (None: one per further
    usable CPU; 0: none). The result does not depend on it."""

    def processes(self) -> int:
        """This process and its :attr:`workers`."""
        return usable_cpus() if self.workers is None else self.workers + 1


@dataclass
class OrbitHypotheses:
    """A batch of ``B`` object-centric hypotheses of ``V`` cameras (angles in radians).

    ``azimuth``/``elevation``/``roll`` ``(B, V)`` orbit angles (``azimuth[:, 0] = 0`` is the gauge),
    ``tilt`` ``(B, V, 2)`` small turns about the camera x and y axes (off-centre aim), ``log_distance``
    ``(B, V)`` (``[:, 0] = 0``: unit distance of the first camera), ``log_focal`` ``(B,)`` focal in
    units of the longer image side.
    """

    azimuth: torch.Tensor
    elevation: torch.Tensor
    roll: torch.Tensor
    tilt: torch.Tensor
    log_distance: torch.Tensor
    log_focal: torch.Tensor

    def cameras(self) -> torch.Tensor:
        return _camera_matrices(*_orbit_frames(self.azimuth, self.elevation, self.roll, self.tilt[..., 0],
                                               self.tilt[..., 1], torch.exp(self.log_distance)))

    def focal_px(self, longer: float) -> torch.Tensor:
        return torch.exp(self.log_focal) * longer

    def select(self, idx) -> "OrbitHypotheses":
        return OrbitHypotheses(*(getattr(self, n)[idx] for n in _FIELDS))

    @staticmethod
    def cat(items: Sequence["OrbitHypotheses"]) -> "OrbitHypotheses":
        return OrbitHypotheses(*(torch.cat([getattr(h, n) for h in items]) for n in _FIELDS))

    def perturbed(self, sigma_angle: float, sigma_log: float, full: bool, gen: torch.Generator,
                  rows: Optional[Tuple[int, int]] = None) -> "OrbitHypotheses":
        """A random neighbour of every hypothesis; ``full`` also moves roll, tilt and distance.

        ``rows`` ``(start, total)``: these hypotheses are rows ``start, start + B`` of a batch of
        ``total``, and get that batch's draws, so a batch climbed in slices moves as it would whole."""
        b, v = self.azimuth.shape
        start, total = (0, b) if rows is None else rows

        def noise(*shape):
            return torch.randn(total, *shape[1:], generator=gen, dtype=torch.float64)[start : start + b]

        az = self.azimuth + sigma_angle * noise(b, v)
        az[:, 0] = 0.0
        el = (self.elevation + sigma_angle * noise(b, v)).clamp(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3)
        roll, tilt, logd = self.roll, self.tilt, self.log_distance
        if full:
            roll = roll + 0.3 * sigma_angle * noise(b, v)
            tilt = tilt + 0.2 * sigma_angle * noise(b, v, 2)
            logd = logd + 0.3 * sigma_log * noise(b, v)
            logd[:, 0] = 0.0
        logf = self.log_focal + sigma_log * noise(b)
        out = OrbitHypotheses(az, el, roll, tilt, logd, logf)
        if full:
            # Half of the proposals move a single view (or only the focal): in 5V + 1 dimensions a
            # joint move is rarely an improvement near the optimum.
            single = torch.rand(total, generator=gen)[start : start + b] < 0.5
            chosen = torch.randint(v + 1, (total,), generator=gen)[start : start + b]
            for name in ("azimuth", "elevation", "roll", "tilt", "log_distance"):
                new_val, old_val = getattr(out, name), getattr(self, name)
                keep = single[:, None] & (torch.arange(v)[None, :] != chosen[:, None])
                if new_val.dim() == 3:
                    keep = keep[..., None]
                setattr(out, name, torch.where(keep, old_val, new_val))
            out.log_focal = torch.where(single & (chosen != v), self.log_focal, out.log_focal)
        return out


_FIELDS = ("azimuth", "elevation", "roll", "tilt", "log_distance", "log_focal")


def _hypotheses_of(arrays: Sequence[np.ndarray]) -> OrbitHypotheses:
    """:class:`OrbitHypotheses` from its fields as arrays (in the order of ``_FIELDS``), sharing memory."""
    return OrbitHypotheses(*(torch.from_numpy(a) for a in arrays))


@dataclass
class FeatureConstraint:
    """Inlier matches of a view pair registered by feature matching: ``(M, 2)`` pixels each, and
    their fundamental matrix (``x_j^T F x_i = 0``) when known."""

    i: int
    j: int
    x_i: np.ndarray
    x_j: np.ndarray
    fmat: Optional[np.ndarray] = None


def verified_pairs(
    features: Sequence, matches: dict, size: Sequence[int], max_error: float = 0.004, min_inliers: int = 30,
    max_log_nfa: float = -10.0, guided_epipolar: float = 0.006, seed: int = 0,
) -> List[FeatureConstraint]:
    """Pairs whose putative matches hold a significant fundamental-matrix consensus, as constraints.

    LO-RANSAC fundamental matrix (threshold ``max_error`` of the longer side; the a-contrario test
    of :mod:`.sfm`), then guided re-matching along its epipolar lines (``guided_epipolar`` of the
    longer side) and a second estimate on those matches. The fundamental matrix needs no focal
    length, which is still unknown here. ``features``: :class:`~.features.ImageFeatures` per view.
    """
    import pycolmap

    from sparsepose_method.frontend.features import guided_matches
    from sparsepose_method.frontend.sfm import log10_nfa

    longer = float(max(size))
    out = []
    opts = pycolmap.RANSACOptions(max_error=max_error * longer, random_seed=seed, max_num_trials=5000, min_num_trials=100)
    for (i, j), m in matches.items():
        if len(m) < min_inliers:
            continue
        est = pycolmap.estimate_fundamental_matrix(features[i].keypoints[m[:, 0]], features[j].keypoints[m[:, 1]], opts)
        if est is None or est["num_inliers"] < min_inliers:
            continue
        # 7-point model: two more degrees of freedom than the essential matrix the NFA bound assumes.
        if log10_nfa(len(m), est["num_inliers"] - 2, max_error * longer, size) > max_log_nfa:
            continue
        guided = guided_matches(features[i], features[j], np.asarray(est["F"]), guided_epipolar * longer, 0.9)
        if len(guided) > len(m):
            again = pycolmap.estimate_fundamental_matrix(features[i].keypoints[guided[:, 0]], features[j].keypoints[guided[:, 1]], opts)
            if again is not None and again["num_inliers"] > est["num_inliers"]:
                est, m = again, guided
        mask = np.asarray(est["inlier_mask"], dtype=bool)
        out.append(FeatureConstraint(i, j, features[i].keypoints[m[mask, 0]], features[j].keypoints[m[mask, 1]], np.asarray(est["F"])))
    return out


def relative_pose_at_focal(x_i: np.ndarray, x_j: np.ndarray, focal: float, size: Sequence[int], max_error: float = 0.004,
                           seed: int = 0) -> Optional[np.ndarray]:
    """``(4, 4)`` pose of camera ``j`` relative to ``i`` (``x_j = R x_i + t``, unit ``t``) from
    matches, for a shared pinhole camera of focal ``focal`` px with the principal point at the image
    centre (pycolmap's LO-RANSAC essential matrix, refined on its inliers). None if it fails."""
    import pycolmap

    from sparsepose_method.frontend.sfm import _camera, _rigid_to_w2c

    longer = float(max(size))
    cam = _camera(focal / longer, size)
    opts = pycolmap.RANSACOptions(max_error=max_error * longer, random_seed=seed, max_num_trials=2000, min_num_trials=50)
    est = pycolmap.estimate_essential_matrix(x_i, x_j, cam, cam, opts)
    if est is None or est["num_inliers"] < max(8, 0.5 * len(x_i)):
        return None
    return _rigid_to_w2c(est["cam2_from_cam1"])


def sampson_errors(constraint: FeatureConstraint, cam_to_world: torch.Tensor, focal: torch.Tensor, size, cap: float) -> torch.Tensor:
    r"""``(B,)`` mean Sampson distance of a pair's matches under each hypothesis, as a fraction of the
    longer image side, each match capped at ``cap``: :math:`\frac{(x_j^T F x_i)^2}{(Fx_i)_1^2 + (Fx_i)_2^2
    + (F^Tx_j)_1^2 + (F^Tx_j)_2^2}` (square-rooted)."""
    ess = _pair_geometry(cam_to_world, [constraint.i], [constraint.j])[0][:, 0]
    # Pixels relative to the image centre, (x, 1): the fundamental matrix is diag(1, 1, f) E diag(1, 1, f)
    # up to scale, and the Sampson distance does not depend on the scale.
    scale = torch.ones(len(focal), 3, dtype=torch.float64)
    scale[:, 2] = focal
    fmat = scale[:, :, None] * ess * scale[:, None, :]
    centre = np.asarray(size, dtype=np.float64) / 2.0
    xi = torch.cat([torch.as_tensor(constraint.x_i - centre), torch.ones(len(constraint.x_i), 1, dtype=torch.float64)], 1)
    xj = torch.cat([torch.as_tensor(constraint.x_j - centre), torch.ones(len(constraint.x_j), 1, dtype=torch.float64)], 1)
    # Every term is linear in F, so each is one (B, k) @ (k, M) product: x_j^T F x_i = vec(F) . vec(x_j x_i^T).
    num = fmat.reshape(-1, 9) @ (xj[:, :, None] * xi[:, None, :]).reshape(-1, 9).T  # (B, M)
    den = ((fmat[:, 0] @ xi.T) ** 2 + (fmat[:, 1] @ xi.T) ** 2  # (F x_i)_1,2
           + (fmat[:, :, 0] @ xj.T) ** 2 + (fmat[:, :, 1] @ xj.T) ** 2)  # (F^T x_j)_1,2
    dist = num.abs() / den.clamp(min=1e-18).sqrt() / float(max(size))
    return dist.clamp(max=cap).mean(dim=-1)


def _fast_cost(hyp: OrbitHypotheses, sils: SilhouetteSet, longer: float, features: Sequence[FeatureConstraint],
               settings: ObjectCentricSettings) -> torch.Tensor:
    c2w = hyp.cameras()
    focal = hyp.focal_px(longer)
    cost = tangency_errors(sils, c2w, focal).mean(dim=1)
    for fc in features:
        cost = cost + settings.feature_weight * sampson_errors(fc, c2w, focal, sils.sizes[0], cap=0.02)
    # Weak priors of the orbit model: off-axis aim and unequal distances are allowed, not favoured.
    cost = cost + 0.01 * (hyp.tilt ** 2).sum(dim=(1, 2)) + 0.01 * (hyp.log_distance ** 2).sum(dim=1)
    return cost


def _climb(hyp: OrbitHypotheses, cost_fn, iterations: int, sigma: Tuple[float, float], full: bool, gen: torch.Generator,
           frozen_views: Sequence[int] = (), freeze_focal: bool = False, rows: Optional[Tuple[int, int]] = None):
    """Batched (1+1) hill climbing with a geometrically annealed step; returns (hypotheses, costs).
    ``frozen_views`` and (with ``freeze_focal``) the focal keep their values; ``rows``: see
    :meth:`OrbitHypotheses.perturbed` (each hypothesis climbs alone, so a slice climbs as in the whole)."""
    cost = cost_fn(hyp)
    frozen = list(frozen_views)
    for it in range(iterations):
        frac = it / max(iterations - 1, 1)
        s_angle = sigma[0] * (sigma[1] / sigma[0]) ** frac
        proposal = hyp.perturbed(s_angle, 0.6 * s_angle, full, gen, rows)
        if frozen:
            for name in ("azimuth", "elevation", "roll", "tilt", "log_distance"):
                getattr(proposal, name)[:, frozen] = getattr(hyp, name)[:, frozen]
        if freeze_focal:
            proposal.log_focal = hyp.log_focal.clone()
        new_cost = cost_fn(proposal)
        better = new_cost < cost
        if better.any():
            idx = torch.where(better)[0]
            for name in ("azimuth", "elevation", "roll", "tilt", "log_distance", "log_focal"):
                getattr(hyp, name)[idx] = getattr(proposal, name)[idx]
            cost = torch.where(better, new_cost, cost)
    return hyp, cost


def _rotation_distance_deg(c2w_a: torch.Tensor, c2w_b: torch.Tensor) -> torch.Tensor:
    """Largest relative-rotation difference over views between two hypotheses' cameras ``(V, 4, 4)``."""
    rel_a = c2w_a[:, :3, :3].transpose(-1, -2) @ c2w_a[0, :3, :3]
    rel_b = c2w_b[:, :3, :3].transpose(-1, -2) @ c2w_b[0, :3, :3]
    diff = rel_a @ rel_b.transpose(-1, -2)
    cos = ((diff.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1)
    return torch.rad2deg(torch.arccos(cos)).max()


def _distinct_best(score: torch.Tensor, cams: torch.Tensor, count: int) -> List[int]:
    """Indices of the ``count`` best-scoring hypotheses (lowest first) whose cameras ``(B, V, 4, 4)``
    differ from every better one kept by more than 10 degrees (:func:`_rotation_distance_deg`).
    Convention: non-finite scores (hypotheses not scored) are never kept."""
    keep: List[int] = []
    for idx in torch.argsort(score).tolist():
        if not torch.isfinite(score[idx]):
            break
        if all(_rotation_distance_deg(cams[idx], cams[k]) > 10.0 for k in keep):
            keep.append(idx)
        if len(keep) >= count:
            break
    return keep


def _rank_by_coherence(fast_cost: torch.Tensor, coherence_score, cams: torch.Tensor, count: int,
                       chunk: int = 64) -> List[int]:
    """:func:`_distinct_best` of ``coherence_score(indices) -> (K,)`` over all ``(B,)`` hypotheses, scoring
    only as many as it takes: they are scored in chunks in order of ``fast_cost``, and a score is
    ``fast_cost`` plus ``coherence_weight * (1 - coherence)`` with coherence in [0, 1], so never below
    ``fast_cost``; once the ``count`` distinct best are found and the next unscored ``fast_cost`` is above
    the last one's score, no unscored hypothesis could come before it. So the same hypotheses are kept
    as when all are scored (on lego's and the temple's object splits 108-575 of about 600 were needed;
    scoring all was 40% of the search's time).

    Convention: requires scores >= ``fast_cost`` (a non-negative coherence weight)."""
    order = torch.argsort(fast_cost)
    score = torch.full_like(fast_cost, float("inf"))
    done = 0
    while done < len(order):
        take = order[done : done + chunk]
        score[take] = coherence_score(take)
        done += len(take)
        keep = _distinct_best(score, cams, count)
        if len(keep) >= count and done < len(order) and fast_cost[order[done]] > score[keep[-1]]:
            return keep
    return _distinct_best(score, cams, count)


@dataclass
class OrbitEstimate:
    """Result of :func:`estimate_orbit_poses`.

    ``cam_to_world`` ``(V, 4, 4)`` (object at the origin, first camera at unit distance),
    ``focal_px``, ``coherence`` ``(V,)``, ``tangency`` mean pair error (fraction of the longer side),
    ``candidates`` how many distinct hypotheses were compared, ``runner_up_gap``: cost difference
    to the best hypothesis that differs by more than 15 degrees (small = ambiguous).
    """

    cam_to_world: np.ndarray
    focal_px: float
    coherence: np.ndarray
    tangency: float
    candidates: int
    runner_up_gap: float
    seconds: float = 0.0
    details: dict = field(default_factory=dict)


def _grid_setup(sils: SilhouetteSet, settings: ObjectCentricSettings, focal_px: Optional[float]) -> dict:
    """What every job of :func:`_grid_triple` reads: the grid's angles, the pair cameras' angles, the hulls."""
    step = np.radians(settings.grid_step_deg)
    lo, hi = np.radians(settings.elevation_range_deg)
    els = torch.arange(lo, hi + 1e-9, step, dtype=torch.float64)
    azs = torch.arange(0.0, 2 * np.pi - 1e-9, step, dtype=torch.float64)
    n_el, n_az = len(els), len(azs)
    longer = float(max(sils.sizes[0]))
    e1, e2, da = torch.meshgrid(els, els, azs, indexing="ij")
    focals = [focal_px / longer] if focal_px is not None else list(settings.focal_starts)
    return {
        "els": els, "azs": azs, "longer": longer,
        "pair_az": torch.stack([torch.zeros_like(da), da], -1).reshape(-1, 2), "pair_el": torch.stack([e1, e2], -1).reshape(-1, 2),
        "diff": (torch.arange(n_az)[None, :] - torch.arange(n_az)[:, None]) % n_az,  # [a1, a2] -> a2 - a1
        "per_chunk": max(1, settings.grid_keep // n_el),
        "hulls": _centred_hulls(sils, dtype=torch.float32),
        "jobs": [(roll, f_rel) for roll in (0.0, np.pi / 2, np.pi, -np.pi / 2) for f_rel in focals],
    }


def _grid_cells(setup: dict, job: Tuple[float, float]) -> Tuple[torch.Tensor, torch.Tensor]:
    """Costs and ``(e0, e1, e2, a1, a2)`` grid indices of the best cells of one shared roll and focal start."""
    roll, f_rel = job
    els, azs, longer, per_chunk, diff = setup["els"], setup["azs"], setup["longer"], setup["per_chunk"], setup["diff"]
    n_el, n_az = len(els), len(azs)
    cams = orbit_cameras(setup["pair_az"], setup["pair_el"], roll, 1.0)
    # Every pair of views sees the same two-camera geometry; only the outlines differ.
    # In float32: the cells are ranked in float32 anyway, and it halves the time (on lego's views the
    # errors moved by at most 4e-7 of the longer side).
    geometry = tuple(g.float() if g.is_floating_point() else g for g in _pair_geometry(cams, [0], [1]))
    focal = torch.full((len(cams),), f_rel * longer, dtype=torch.float32)
    errors = _tangency_of(geometry, focal, setup["hulls"], ((0, 1), (0, 2), (1, 2)), longer, TANGENCY_CAP, [0, 0, 0])
    c01, c02, c12 = (errors[:, k].reshape(n_el, n_el, n_az) for k in range(3))
    c12 = c12[:, :, diff]  # (el_1, el_2, az_1, az_2)
    costs, cells = [], []
    for e0 in range(n_el):
        # Rows (e1, e2, a1) over a2: the pair (0, 1) term is constant along a row, so it is added to
        # the row minima, not to every cell (a broadcast over inner dimensions is slow).
        rows = (c12 + c02[e0][None, :, None, :]).reshape(-1, n_az)
        first = c01[e0][:, None, :].expand(n_el, n_el, n_az).reshape(-1)
        # The per_chunk best cells lie in the per_chunk rows of smallest minimum: a row holding one of
        # them has its minimum at most that cell's cost, and at most per_chunk rows can.
        best_rows = torch.topk(torch.amin(rows, dim=1) + first, min(per_chunk, len(rows)), largest=False).indices
        vals, flat = torch.topk((rows[best_rows] + first[best_rows, None]).reshape(-1), per_chunk, largest=False)
        row, a2 = best_rows[flat // n_az], flat % n_az
        costs.append(vals)
        cells.append(torch.stack([torch.full_like(row, e0), row // (n_el * n_az), (row // n_az) % n_el, row % n_az, a2], 1))
    return torch.cat(costs), torch.cat(cells)


def _grid_triple(sils: SilhouetteSet, settings: ObjectCentricSettings, focal_px: Optional[float],
                 slices: Optional["_SearchWorkers"] = None) -> OrbitHypotheses:
    """Exhaustive orbit grid of views 0-2: pair tangency errors on ``(el_i, el_j, d_azimuth)`` grids,
    summed over the three pairs for every ``(el_0, el_1, el_2, az_1, az_2)``, per shared roll and
    focal start; the ``grid_keep`` best are returned. The jobs are shared with ``slices``' workers."""
    setup = _grid_setup(sils, settings, focal_px) if slices is None else slices.grid_setup()
    jobs = setup["jobs"]
    if slices is None:
        found = [_grid_cells(setup, job) for job in jobs]
    else:
        shares = [list(range(k, len(jobs), slices.parts)) for k in range(slices.parts)]
        done = slices.map([("grid", share) for share in shares if share])
        found = [None] * len(jobs)
        for share, results in zip(shares, done):
            for k, result in zip(share, results):
                found[k] = result
    costs = torch.cat([c for c, _ in found])
    cells = torch.cat([x for _, x in found])
    job_of = torch.cat([torch.full((len(c),), k) for k, (c, _) in enumerate(found)])
    best = torch.sort(costs, stable=True).indices[: settings.grid_keep]
    cells, job_of = cells[best], job_of[best]
    n, els, azs = len(best), setup["els"], setup["azs"]
    az = torch.stack([torch.zeros(n, dtype=torch.float64), azs[cells[:, 3]], azs[cells[:, 4]]], 1)
    el = els[cells[:, :3]]
    roll = torch.tensor([jobs[k][0] for k in job_of.tolist()], dtype=torch.float64)[:, None].expand(n, 3).clone()
    log_focal = torch.log(torch.tensor([jobs[k][1] for k in job_of.tolist()], dtype=torch.float64))
    return OrbitHypotheses(az, el, roll, torch.zeros(n, 3, 2, dtype=torch.float64), torch.zeros(n, 3, dtype=torch.float64), log_focal)


def _extend_view(hyp: OrbitHypotheses, sils: SilhouetteSet, settings: ObjectCentricSettings) -> OrbitHypotheses:
    """Add the next view to every hypothesis: best ``(az, el)`` on the grid by its tangency with the
    views already placed (shared roll and focal)."""
    v = hyp.azimuth.shape[1]
    step = np.radians(settings.grid_step_deg)
    lo, hi = np.radians(settings.elevation_range_deg)
    els = torch.arange(lo, hi + 1e-9, step, dtype=torch.float64)
    azs = torch.arange(0.0, 2 * np.pi - 1e-9, step, dtype=torch.float64)
    ge, ga = torch.meshgrid(els, azs, indexing="ij")
    ge, ga = ge.reshape(-1), ga.reshape(-1)
    longer = float(max(sils.sizes[0]))
    sub = sils.subset(list(range(v + 1)))
    out = []
    for b in range(len(hyp.azimuth)):
        m = len(ge)
        az = torch.cat([hyp.azimuth[b].expand(m, v), ga[:, None]], 1)
        el = torch.cat([hyp.elevation[b].expand(m, v), ge[:, None]], 1)
        roll = torch.cat([hyp.roll[b].expand(m, v), hyp.roll[b, :1].expand(m, 1)], 1)
        trial = OrbitHypotheses(az, el, roll, torch.zeros(m, v + 1, 2, dtype=torch.float64), torch.zeros(m, v + 1, dtype=torch.float64),
                                hyp.log_focal[b].expand(m))
        err = tangency_errors(sub, trial.cameras(), trial.focal_px(longer), pairs=[(i, v) for i in range(v)])  # only these change
        best = int(torch.argmin(err.mean(dim=1)))
        out.append(trial.select(slice(best, best + 1)))
    return OrbitHypotheses.cat(out)


def camera_orbit_parameters(cam_to_world: np.ndarray, up: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Inverse of :meth:`OrbitHypotheses.cameras` for cameras around the origin: ``(N, 6)`` azimuth,
    elevation, roll, tilt x, tilt y (radians) and log distance, in the frame whose ``z`` is ``up``
    (x: a fixed perpendicular), and the ``(3, 3)`` matrix mapping world into that frame. Optical axes
    need not pass through the origin: the aim offset is the tilt."""
    from scipy.spatial.transform import Rotation

    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    helper = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    ex = np.cross(helper, up)
    ex /= np.linalg.norm(ex)
    frame = np.stack([ex, np.cross(up, ex), up])
    out = []
    for c2w in np.asarray(cam_to_world, dtype=np.float64):
        c = frame @ c2w[:3, 3]
        d = float(np.linalg.norm(c))
        az, el = float(np.arctan2(c[1], c[0])), float(np.arcsin(np.clip(c[2] / d, -1, 1)))
        base = orbit_cameras(az, el, 0.0, 1.0).numpy()[:3, :3]
        roll, tx, ty = Rotation.from_matrix(base.T @ frame @ c2w[:3, :3]).as_euler("ZXY")
        out.append((az, el, roll, tx, ty, np.log(d)))
    return np.array(out), frame


def _hypotheses_from_parameters(params: torch.Tensor, log_focal: torch.Tensor) -> OrbitHypotheses:
    """``(B, V, 6)`` parameters (see :func:`camera_orbit_parameters`) -> hypotheses in the gauge of
    view 0 (azimuth 0, unit distance)."""
    p = params.clone()
    p[..., 0] = p[..., 0] - p[:, :1, 0]
    p[..., 5] = p[..., 5] - p[:, :1, 5]
    return OrbitHypotheses(p[..., 0], p[..., 1], p[..., 2], p[..., 3:5].clone(), p[..., 5], log_focal)


def _anchored_hypotheses(
    sils: SilhouetteSet, anchor: FeatureConstraint, settings: ObjectCentricSettings, focal_px: Optional[float]
) -> OrbitHypotheses:
    """Hypotheses in which the views of a feature-registered pair keep their relative pose and the
    other views are placed by silhouettes.

    The relative pose of the pair depends on the unknown focal (when the optical axes nearly meet,
    as around an object, the focal is not observable from the pair), so it is estimated at every
    focal of a log-spaced grid. For each, the object centre is where the two optical
    axes come closest, and the up axis is perpendicular to both cameras' horizontal image axis
    (their x axes for landscape, y axes for portrait shots; both signs). Every other view is then
    tried on the orbit grid at the pair's mean distance and roll, scored by the tangency of the
    pairs it forms; the ``grid_keep`` best complete hypotheses are returned.
    """
    v = len(sils)
    size = sils.sizes[0]
    longer = float(max(size))
    step = np.radians(settings.grid_step_deg)
    lo, hi = np.radians(settings.elevation_range_deg)
    lo, hi = -max(abs(lo), abs(hi)), max(abs(lo), abs(hi))  # the up axis of the pair has an arbitrary sign
    els = torch.arange(lo, hi + 1e-9, step, dtype=torch.float64)
    azs = torch.arange(-np.pi, np.pi - 1e-9, step, dtype=torch.float64)
    grid_el, grid_az = (t.reshape(-1) for t in torch.meshgrid(els, azs, indexing="ij"))
    focals = [focal_px] if focal_px is not None else list(np.geomspace(0.6, 4.0, 17) * longer)
    a, b = anchor.i, anchor.j
    processes = settings.processes()
    partial = []  # (params (V, 6) with NaN rows for unplaced views, log focal)
    for f in focals:
        rel = relative_pose_at_focal(anchor.x_i, anchor.x_j, f, size)
        if rel is None:
            continue
        c2w = np.stack([np.eye(4), np.linalg.inv(rel)])
        lhs, rhs = np.zeros((3, 3)), np.zeros(3)
        for m in c2w:
            proj = np.eye(3) - np.outer(m[:3, 2], m[:3, 2])
            lhs += proj
            rhs += proj @ m[:3, 3]
        if np.linalg.cond(lhs) > 1e6:
            continue
        centre = np.linalg.solve(lhs, rhs)
        if any((centre - m[:3, 3]) @ m[:3, 2] <= 0 for m in c2w):
            continue
        c2w[:, :3, 3] -= centre
        for axis in (0, 1):
            up = np.cross(c2w[0, :3, axis], c2w[1, :3, axis])
            if np.linalg.norm(up) < 0.1:
                continue
            # -up describes the same cameras (elevations negated): one sign suffices.
            params, _ = camera_orbit_parameters(c2w, up)
            full = np.full((v, 6), np.nan)
            full[a], full[b] = params[0], params[1]
            partial.append((full, float(np.log(f / longer))))
    if not partial:
        raise ValueError("the feature-registered pair gives no camera pair that looks at a common point")
    params = torch.as_tensor(np.stack([p for p, _ in partial]))
    log_focal = torch.as_tensor([lf for _, lf in partial], dtype=torch.float64)
    for view in [u for u in range(v) if u not in (a, b)]:
        placed = [u for u in range(v) if torch.isfinite(params[0, u, 0])]
        sub = sils.subset(placed + [view])
        new_pairs = [(i, len(placed)) for i in range(len(placed))]  # the pairs that the new view forms
        placed_p = params[:, placed]
        roll = torch.atan2(torch.sin(placed_p[..., 2]).mean(1), torch.cos(placed_p[..., 2]).mean(1))
        logd = placed_p[..., 5].mean(1)

        def score(src: torch.Tensor, az: torch.Tensor, el: torch.Tensor, rl: torch.Tensor) -> torch.Tensor:
            trial = params[src][:, placed + [view]].clone()
            trial[:, -1, 0], trial[:, -1, 1], trial[:, -1, 2] = az, el, rl
            trial[:, -1, 3:5] = 0.0
            trial[:, -1, 5] = logd[src]
            hyp = OrbitHypotheses(trial[..., 0], trial[..., 1], trial[..., 2], trial[..., 3:5], trial[..., 5], log_focal[src])
            return tangency_errors(sub, hyp.cameras(), hyp.focal_px(longer), pairs=new_pairs).mean(dim=1)

        def split_score(*args: torch.Tensor) -> torch.Tensor:  # score() in forked processes, one part each
            parts = [tuple(a[idx] for a in args) for idx in torch.tensor_split(torch.arange(len(args[0])), processes)]
            return torch.cat(map_forked(lambda part: score(*part), parts, processes))

        # Coarse orbit grid, then a local grid (azimuth, elevation and roll) around the best cells:
        # near the true pose tangency is sharp, so a cell centre 4 degrees off can rank badly.
        n_b, n_g = len(params), len(grid_el)
        src = torch.arange(n_b).repeat_interleave(n_g)
        coarse = split_score(src, grid_az.repeat(n_b), grid_el.repeat(n_b), roll[src]).reshape(n_b, n_g)
        per_source = max(1, settings.anchored_keep // n_b)
        cells = torch.topk(-coarse, min(per_source, n_g), dim=1).indices.reshape(-1)
        src = torch.arange(n_b).repeat_interleave(cells.numel() // n_b)
        offs = torch.tensor(np.radians([-5.0, -2.5, 0.0, 2.5, 5.0]), dtype=torch.float64)
        roll_offs = torch.tensor(np.radians([-6.0, -3.0, 0.0, 3.0, 6.0]), dtype=torch.float64)
        d_az, d_el, d_rl = (t.reshape(-1) for t in torch.meshgrid(offs, offs, roll_offs, indexing="ij"))
        m = len(d_az)
        fine_src = src.repeat_interleave(m)
        f_az = grid_az[cells].repeat_interleave(m) + d_az.repeat(len(cells))
        f_el = (grid_el[cells].repeat_interleave(m) + d_el.repeat(len(cells))).clamp(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3)
        f_rl = roll[src].repeat_interleave(m) + d_rl.repeat(len(cells))
        fine = split_score(fine_src, f_az, f_el, f_rl).reshape(len(cells), m)
        pick = fine.argmin(dim=1) + torch.arange(len(cells)) * m
        params = params[src].clone()
        params[:, view, 0], params[:, view, 1], params[:, view, 2] = f_az[pick], f_el[pick], f_rl[pick]
        params[:, view, 3:5] = 0.0
        params[:, view, 5] = logd[src]
        log_focal = log_focal[src]
    return _hypotheses_from_parameters(params, log_focal)


def _coarse_silhouettes(sils: SilhouetteSet, settings: ObjectCentricSettings) -> SilhouetteSet:
    """``sils`` with ``settings.screen_samples`` evenly spaced samples per view (for the screen)."""
    import dataclasses

    return dataclasses.replace(sils, samples=[s[np.linspace(0, len(s) - 1, min(len(s), settings.screen_samples)).astype(int)]
                                              for s in sils.samples])


def _screen_scores(sils: SilhouetteSet, features: Sequence[FeatureConstraint], settings: ObjectCentricSettings,
                   hyp: OrbitHypotheses, radius: float) -> torch.Tensor:
    """``(B,)`` screen scores: :func:`_fast_cost` + ``screen_weight`` (1 - coarse coherence)."""
    longer = float(max(sils.sizes[0]))
    cams, focal = hyp.cameras(), hyp.focal_px(longer)
    coh = silhouette_coherence(_coarse_silhouettes(sils, settings), cams, focal, radius, num_depths=settings.screen_depths,
                               margin_px=settings.screen_margin_px, softness_px=settings.screen_margin_px / 3)
    return _fast_cost(hyp, sils, longer, features, settings) + settings.screen_weight * (1 - coh.mean(dim=1))


def _screen_by_coherence(hyp: OrbitHypotheses, sils: SilhouetteSet, features: Sequence[FeatureConstraint],
                         settings: ObjectCentricSettings, keep: int, slices: Optional["_SearchWorkers"] = None,
                         views: Optional[Sequence[int]] = None) -> OrbitHypotheses:
    """The ``keep`` hypotheses of lowest climbing cost (:func:`_fast_cost`: tangency and the features'
    Sampson error) + ``screen_weight`` (1 - coarse coherence), best first: :func:`silhouette_coherence`
    on an evenly spaced subset of the samples, at few depths and with a wide margin (grid cells are a
    few degrees off). With ``slices``, shared with its workers, which read ``views`` of their own
    silhouettes (``sils`` must be those) and their features where ``features`` are given.

    Convention: with at most ``keep`` hypotheses all are kept, in their order."""
    if len(hyp.log_focal) <= keep:
        return hyp
    radius = _hypotheses_radius(sils, hyp)
    if slices is None:
        scores = _screen_scores(sils, features, settings, hyp, radius)
    else:
        spans = torch.tensor_split(torch.arange(len(hyp.log_focal)), slices.parts)
        scores = torch.from_numpy(np.concatenate(slices.map([
            ("screen", list(views), bool(features), _arrays_of(hyp.select(span)), radius) for span in spans])))
    # (A stable sort: equal scores keep the grid's order.)
    return hyp.select(torch.sort(scores, stable=True).indices[:keep])


def _arrays_of(hyp: OrbitHypotheses) -> List[np.ndarray]:
    """The fields of hypotheses as arrays, in the order of ``_FIELDS`` (inverse of :func:`_hypotheses_of`)."""
    return [getattr(hyp, n).numpy() for n in _FIELDS]


def _with_focal(hyp: OrbitHypotheses, log_focal: Optional[float]) -> OrbitHypotheses:
    """``hyp`` with its focal set (in place) to a known one, if any."""
    if log_focal is not None:
        hyp.log_focal[:] = log_focal
    return hyp


def _generator(state: torch.Tensor) -> torch.Generator:
    gen = torch.Generator()
    gen.set_state(state)
    return gen


def _tangency_climbs(hyp: OrbitHypotheses, rows: Tuple[int, int], state: torch.Tensor, frozen: Sequence[int],
                     sils: SilhouetteSet, features: Sequence[FeatureConstraint], settings: ObjectCentricSettings,
                     log_focal: Optional[float]) -> list:
    """Both tangency climbs of hypotheses that are rows ``rows[0]...`` of a batch of ``rows[1]``, from
    the random state ``state``: their fields, climbed costs, fixed-focal costs and the state after."""
    gen = _generator(state)
    longer = float(max(sils.sizes[0]))

    def fast(h):
        return _fast_cost(_with_focal(h, log_focal), sils, longer, features, settings)

    # The focal (and, in the first climb, the anchored views) stays at its grid value here: moving
    # it alone breaks the anchor pair's feature geometry, so the ranking compares the grid's focals.
    hyp, _ = _climb(hyp, fast, settings.climb_iterations, (np.radians(6.0), np.radians(0.5)), False, gen, frozen, bool(frozen), rows)
    hyp, cost = _climb(hyp, fast, settings.climb_iterations, (np.radians(3.0), np.radians(0.3)), True, gen, (), bool(frozen), rows)
    final = fast(hyp)  # (a known focal is set on the hypotheses here)
    return _arrays_of(hyp) + [cost.numpy(), final.numpy(), gen.get_state()]


def _full_cost(hyp: OrbitHypotheses, sils: SilhouetteSet, features: Sequence[FeatureConstraint],
               settings: ObjectCentricSettings, radius: float) -> Tuple[torch.Tensor, torch.Tensor]:
    """``(B,)`` ranking cost (tangency, features, priors and coherence) and ``(B, V)`` coherence."""
    longer = float(max(sils.sizes[0]))
    coh = silhouette_coherence(sils, hyp.cameras(), hyp.focal_px(longer), radius)
    return _fast_cost(hyp, sils, longer, features, settings) + settings.coherence_weight * (1 - coh.mean(dim=1)), coh


def _refinement(hyp: OrbitHypotheses, rows: Tuple[int, int], state: torch.Tensor, radius: float, sils: SilhouetteSet,
                features: Sequence[FeatureConstraint], settings: ObjectCentricSettings, log_focal: Optional[float]) -> list:
    """The refinement climb on :func:`_full_cost` (``rows``, ``state``: as :func:`_tangency_climbs`): the
    fields, costs and coherence of the refined hypotheses and the random state after."""
    gen = _generator(state)
    hyp, final = _climb(hyp, lambda h: _full_cost(_with_focal(h, log_focal), sils, features, settings, radius)[0],
                        settings.refine_iterations, (np.radians(3.0), np.radians(0.2)), True, gen, rows=rows)
    return _arrays_of(hyp) + [final.numpy(), _full_cost(hyp, sils, features, settings, radius)[1].numpy(), gen.get_state()]


class _SearchWorkers(ForkedSlices):
    """:class:`~.parallel.ForkedSlices` for one :func:`estimate_orbit_poses`: forked once, its workers
    hold the search's inputs and run its tasks (grid jobs, screen scores, climbs, coherence ranking,
    refinement) on the small arrays the tasks carry. Each hypothesis is scored and climbed alone, and
    a climb's every slice draws the whole batch's proposals from the random state it is given, so no
    result depends on how the work is split (or on ``settings.workers``)."""

    def __init__(self, sils: SilhouetteSet, features: Sequence[FeatureConstraint], settings: ObjectCentricSettings,
                 focal_px: Optional[float]):
        self.sils, self.features, self.settings, self.focal_px = sils, list(features), settings, focal_px
        longer = float(max(sils.sizes[0]))
        self.log_focal = None if focal_px is None else float(np.log(focal_px / longer))
        self._grid: Optional[dict] = None
        super().__init__(self._run, settings.workers)

    def _run(self, task):
        kind, args = task[0], task[1:]
        if kind == "grid":
            setup = self.grid_setup()
            return [_grid_cells(setup, setup["jobs"][k]) for k in args[0]]
        if kind == "screen":
            views, with_features, arrays, radius = args
            return _screen_scores(self.sils.subset(views), self.features if with_features else (), self.settings,
                                  _hypotheses_of(arrays), radius).numpy()
        if kind == "climb":
            arrays, rows, state, frozen = args
            return _tangency_climbs(_hypotheses_of(arrays), rows, state, frozen, self.sils, self.features, self.settings, self.log_focal)
        if kind == "ranked":
            arrays, fast_cost, radius = args
            hyp = _hypotheses_of(arrays)
            coh = silhouette_coherence(self.sils, hyp.cameras(), hyp.focal_px(float(max(self.sils.sizes[0]))), radius)
            return (torch.from_numpy(fast_cost) + self.settings.coherence_weight * (1 - coh.mean(dim=1))).numpy()
        if kind == "refined":
            arrays, rows, state, radius = args
            return _refinement(_hypotheses_of(arrays), rows, state, radius, self.sils, self.features, self.settings, self.log_focal)
        raise ValueError(f"unknown search task {kind!r}")

    def grid_setup(self) -> dict:
        """:func:`_grid_setup` of the search's inputs, made once per process."""
        if self._grid is None:
            self._grid = _grid_setup(self.sils, self.settings, self.focal_px)
        return self._grid

    def climb(self, kind: str, hyp: OrbitHypotheses, gen: torch.Generator, extra: tuple, min_part: int = 1) -> list:
        """``kind`` ("climb" or "refined") of all hypotheses in contiguous slices of at least ``min_part``,
        from ``gen``'s state, which is then advanced as one climb of the whole batch would; the slices'
        results concatenated (fields, then the task's other arrays)."""
        total = len(hyp.log_focal)
        spans = torch.tensor_split(torch.arange(total), max(1, min(self.parts, total // min_part)))
        state = gen.get_state()
        parts = self.map([(kind, _arrays_of(hyp.select(span)), (int(span[0]), total), state, *extra) for span in spans])
        gen.set_state(parts[0][-1])
        return [np.concatenate([p[k] for p in parts]) for k in range(len(parts[0]) - 1)]


def estimate_orbit_poses(
    sils: SilhouetteSet, settings: Optional[ObjectCentricSettings] = None, features: Sequence[FeatureConstraint] = (),
    focal_px: Optional[float] = None,
) -> OrbitEstimate:
    """Poses of ``V >= 3`` views of one object from its silhouettes (module docstring).

    1. exhaustive orbit grid of the first three views scored by :func:`tangency_errors`, its
       ``grid_keep`` best -- or, when ``features`` hold a pair with a fundamental matrix, that pair
       placed at a grid of focal lengths and the other views around it (:func:`_anchored_hypotheses`);
    2. screened by a coarse coherence (:func:`_screen_by_coherence`) to the ``screen_keep`` best
       (``extend_keep`` triples with more views, each further view then added by its own grid search);
    3. those hill-climbed on tangency (plus the Sampson error of ``features``), then re-ranked by
       tangency + ``coherence_weight`` (1 - :func:`silhouette_coherence`);
    4. the ``candidates`` best distinct ones refined on that score in the full model (per-camera
       roll, off-centre tilt, distance, shared focal), the best returned.

    ``focal_px``, when known, fixes the focal length. The work is shared with forked workers
    (``settings.workers``; :class:`_SearchWorkers`), which changes no result.
    """
    import time

    settings = settings or ObjectCentricSettings()
    if settings.coherence_weight < 0:
        raise ValueError(f"coherence_weight must be at least 0, got {settings.coherence_weight}")
    if len(sils) < 3:
        raise ValueError(f"the object-centric search needs at least 3 silhouettes, got {len(sils)}")
    t0 = time.perf_counter()
    v = len(sils)
    longer = float(max(sils.sizes[0]))
    gen = torch.Generator().manual_seed(settings.seed)
    anchors = [fc for fc in features if fc.fmat is not None]
    frozen: List[int] = []
    with _SearchWorkers(sils, features, settings, focal_px) as slices:
        if anchors:
            anchor = max(anchors, key=lambda fc: len(fc.x_i))
            frozen = [anchor.i, anchor.j]
            hyp = _screen_by_coherence(_anchored_hypotheses(sils, anchor, settings, focal_px), sils, features, settings,
                                       settings.screen_keep, slices, list(range(v)))
        else:
            # With further views, more triples are kept: each is placed around by its own grid.
            keep = settings.screen_keep if v == 3 else settings.extend_keep
            hyp = _screen_by_coherence(_grid_triple(sils, settings, focal_px, slices), sils.subset([0, 1, 2]), (), settings,
                                       keep, slices, [0, 1, 2])
            for _ in range(3, v):  # further views are placed one at a time around the best triples
                hyp = _extend_view(hyp, sils, settings)
        t_grid = time.perf_counter() - t0
        climbed = slices.climb("climb", hyp, gen, (frozen,), min_part=16)
        hyp = _hypotheses_of(climbed[: len(_FIELDS)])
        cost, fast_cost = (torch.from_numpy(a) for a in climbed[len(_FIELDS):])
        t_climb = time.perf_counter() - t0 - t_grid

        radius = _hypotheses_radius(sils, hyp)
        cams = hyp.cameras()
        focals = hyp.focal_px(longer)

        def coherence_score(idx: torch.Tensor) -> torch.Tensor:
            parts = [("ranked", _arrays_of(hyp.select(part)), fast_cost[part].numpy(), radius)
                     for part in torch.tensor_split(idx, slices.parts) if len(part)]
            return torch.from_numpy(np.concatenate(slices.map(parts)))

        if settings.keep_debug:
            score = coherence_score(torch.arange(len(fast_cost)))
            keep = _distinct_best(score, cams, settings.candidates)
            debug = {"grid_cameras": cams.numpy(), "grid_scores": score.numpy(), "grid_fast": cost.numpy(),
                     "grid_focal": focals.numpy(), "grid_hypotheses": hyp}
        else:
            keep, debug = _rank_by_coherence(fast_cost, coherence_score, cams, settings.candidates), {}
        t_rank = time.perf_counter() - t0 - t_grid - t_climb
        refined = slices.climb("refined", hyp.select(torch.as_tensor(keep)), gen, (radius,))
    final = torch.from_numpy(refined[len(_FIELDS)])
    coh = torch.from_numpy(refined[len(_FIELDS) + 1]).float()
    refined = _hypotheses_of(refined[: len(_FIELDS)])
    best = int(torch.argmin(final))
    cams_ref = refined.cameras()
    others = [float(final[k] - final[best]) for k in range(len(final)) if k != best and _rotation_distance_deg(cams_ref[k], cams_ref[best]) > 15.0]
    focal_best = refined.focal_px(longer)[best : best + 1]
    return OrbitEstimate(
        cam_to_world=cams_ref[best].numpy(), focal_px=float(focal_best), coherence=coh[best].numpy(),
        tangency=float(tangency_errors(sils, cams_ref[best : best + 1], focal_best).mean()),
        candidates=len(keep), runner_up_gap=min(others) if others else float("inf"), seconds=time.perf_counter() - t0,
        details={"grid_s": t_grid, "climb_s": t_climb, "rank_s": t_rank, "final_scores": final.tolist(),
                 "candidate_cameras": cams_ref.numpy(), **debug},
    )


def _object_radius(sils: SilhouetteSet, focal_px: float, max_distance: float) -> float:
    """Radius around the origin that holds the object: the widest silhouette extent from the image
    centre, back-projected at ``max_distance`` with the focal ``focal_px``, with a 30% margin."""
    centre = sils.sizes[0] / 2.0
    extent = max(float(np.linalg.norm(h - centre, axis=1).max()) for h in sils.hulls)
    return 1.3 * extent / focal_px * max_distance


def _hypotheses_radius(sils: SilhouetteSet, hyp: OrbitHypotheses) -> float:
    """:func:`_object_radius` for every hypothesis at once (shortest focal, farthest camera)."""
    longer = float(max(sils.sizes[0]))
    return _object_radius(sils, float(torch.exp(hyp.log_focal).min()) * longer, float(torch.exp(hyp.log_distance).max()))


# ------------------------------------------------------------------------------ front-end fallback


def load_alpha(path, size: Optional[Tuple[int, int]] = None) -> Optional[np.ndarray]:
    """``(H, W)`` uint8 alpha channel of an image file (the shared decoder: EXIF orientation
    applied), resized to ``size = (width, height)`` when given, or None without transparency."""
    from sparsepose_method.image_files import load_image_uint8

    image = load_image_uint8(Path(path), size=size, keep_alpha=True)
    return image[..., 3].copy() if image.shape[-1] == 4 else None


def visual_hull_points(sils: SilhouetteSet, cam_to_world: np.ndarray, focal_px: float, radius: float, resolution: int = 40) -> np.ndarray:
    """``(M, 3)`` centres of the voxels (cube of side ``2 radius`` about the origin) inside every
    silhouette cone: the object's extent, for the depth ranges of the dense stage."""
    axis = torch.linspace(-radius, radius, resolution, dtype=torch.float64)
    grid = torch.stack(torch.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    w2c = torch.linalg.inv(torch.as_tensor(cam_to_world, dtype=torch.float64))
    k = _intrinsics(torch.tensor(float(focal_px), dtype=torch.float64), sils.sizes[0])
    inside = torch.ones(len(grid), dtype=torch.bool)
    for v in range(len(sils)):
        cam = grid @ w2c[v, :3, :3].T + w2c[v, :3, 3]
        uv = cam[:, :2] / cam[:, 2:3].clamp(min=1e-9) * k[0, 0] + k[:2, 2]
        inside &= (cam[:, 2] > 0) & (sils.signed_distance(v, uv) > 0)
    return grid[inside].numpy()


@dataclass
class ObjectCentricResult:
    """Poses from :func:`register_object_centric`: ``intrinsics`` ``(V, 3, 3)``, ``cam_to_world``
    ``(V, 4, 4)``, ``points`` ``(M, 3)`` (visual-hull voxels and feature points triangulated with these
    poses), the :class:`OrbitEstimate`, and ``seconds``."""

    intrinsics: np.ndarray
    cam_to_world: np.ndarray
    points: np.ndarray
    estimate: OrbitEstimate
    seconds: float


def register_object_centric(
    image_paths: Sequence, images: Sequence[np.ndarray], features: Sequence, matches: dict,
    settings: Optional[ObjectCentricSettings] = None, min_coherence: float = 0.9, max_tangency: float = 0.006,
    focal_px: Optional[float] = None, max_pair_tangency: float = 0.004,
) -> Tuple[Optional[ObjectCentricResult], str]:
    """Object-centric registration of all views, for when feature matching cannot place them.

    Runs only when every view shows one whole object on a clean background (:class:`Silhouette`
    ``usable``) and all images have one size; verified feature pairs (:func:`verified_pairs`) whose
    fundamental matrix also fits the outlines (:func:`fundamental_tangency_error` at most
    ``max_pair_tangency`` of the longer side) anchor the search. The result is accepted when every view's silhouette coherence is at least
    ``min_coherence`` and the mean tangency error at most ``max_tangency`` (fraction of the longer
    side). ``focal_px``: a known focal length (pixels), else it is estimated. Returns ``(result or
    None, message)``, the message saying what was done or why not.
    """
    import time

    t0 = time.perf_counter()
    sizes = {img.shape[:2] for img in images}
    if len(sizes) != 1:
        return None, "object-centric fallback skipped: the images differ in size"
    # (In a row: side by side in forked processes, about 70 ms each at 800 x 800 would save what the forks cost.)
    sil = [foreground_silhouette(img, load_alpha(p, (img.shape[1], img.shape[0]))) for p, img in zip(image_paths, images)]
    bad = [getattr(p, "name", str(p)) for p, s in zip(image_paths, sil) if not s.usable]
    if bad:
        return None, f"object-centric fallback skipped: no clean object silhouette in {', '.join(bad)}"
    silset = SilhouetteSet.from_masks([s.mask for s in sil])
    size = silset.sizes[0]
    # Repetitive texture (e.g. Lego studs) can give hundreds of consistent wrong matches: keep a
    # pair only if its fundamental matrix also explains the two outlines (measured: wrong pairs 5-21
    # px, right ones 0.5-1.3 px).
    constraints, dropped = [], []
    for fc in verified_pairs(features, matches, size):
        ok = fundamental_tangency_error(fc.fmat, silset, fc.i, fc.j) <= max_pair_tangency
        (constraints if ok else dropped).append(fc)
    est = estimate_orbit_poses(silset, settings, features=constraints, focal_px=focal_px)
    if est.coherence.min() < min_coherence or est.tangency > max_tangency:
        return None, (f"object-centric fallback rejected its best hypothesis (silhouette coherence "
                      f"{est.coherence.min():.3f} < {min_coherence} or tangency {est.tangency:.4f} > {max_tangency})")
    k = _intrinsics(torch.tensor(est.focal_px, dtype=torch.float64), size).numpy()
    intrinsics = np.stack([k] * len(images))
    radius = _object_radius(silset, est.focal_px, float(np.linalg.norm(est.cam_to_world[:, :3, 3], axis=1).max()))
    points = [visual_hull_points(silset, est.cam_to_world, est.focal_px, radius)]
    if constraints:
        from sparsepose_method.frontend.sfm import triangulate_with_poses

        pair_matches = {}
        for fc in constraints:
            tree_i = {tuple(x): n for n, x in enumerate(features[fc.i].keypoints)}
            tree_j = {tuple(x): n for n, x in enumerate(features[fc.j].keypoints)}
            pair_matches[(fc.i, fc.j)] = np.array([(tree_i[tuple(a)], tree_j[tuple(b)]) for a, b in zip(fc.x_i, fc.x_j)], dtype=np.int64)
        tri, _ = triangulate_with_poses(features, pair_matches, intrinsics, est.cam_to_world, max_epipolar_px=4.0, max_reprojection_px=4.0)
        points.append(tri)
    anchored = ", ".join(f"{fc.i}-{fc.j} ({len(fc.x_i)} matches)" for fc in constraints) or "none"
    if dropped:
        anchored += "; ignored, their geometry contradicts the outlines: " + ", ".join(f"{fc.i}-{fc.j}" for fc in dropped)
    best = min(est.details["final_scores"])
    rival = f"{100 * est.runner_up_gap / best:.0f}% worse" if np.isfinite(est.runner_up_gap) and best > 0 else "none"
    message = (f"object-centric fallback: {len(images)} views placed from silhouettes (coherence "
               f"{', '.join(f'{c:.3f}' for c in est.coherence)}, tangency {est.tangency * max(size):.1f} px, focal "
               f"{est.focal_px / max(size):.2f} x longer side, feature-anchored pairs: {anchored}; best different "
               f"camera set: {rival}) in {time.perf_counter() - t0:.1f} s. Silhouettes of few views can fit more than "
               "one camera set: check these poses")
    return ObjectCentricResult(intrinsics, est.cam_to_world, np.concatenate(points), est, time.perf_counter() - t0), message
