"""SparsePoseField: density + view-dependent colour on an annealed position encoding."""

from __future__ import annotations

from typing import Dict, Literal, Optional, Tuple

import torch
from nerfstudio.cameras.rays import RaySamples
from nerfstudio.data.scene_box import SceneBox
from nerfstudio.field_components.activations import trunc_exp
from nerfstudio.field_components.embedding import Embedding
from nerfstudio.field_components.encodings import SHEncoding
from nerfstudio.field_components.field_heads import FieldHeadNames
from nerfstudio.field_components.mlp import MLP
from nerfstudio.field_components.spatial_distortions import SpatialDistortion
from nerfstudio.fields.base_field import Field, get_normalized_directions
from torch import Tensor, nn

from sparsepose_method.model.encodings import AnnealedHashEncoding, AnnealedPositionalEncoding, make_hash_grid
from sparsepose_method.model.schedules import AnnealingWindow


def normalize_positions(
    positions: Tensor, aabb: Tensor, spatial_distortion: Optional[SpatialDistortion] = None
) -> Tuple[Tensor, Tensor]:
    """World positions ``(..., 3)`` to encoding coordinates in [0, 1]^3 and an ``(...,)`` inside-mask.

    With a spatial distortion (scene contraction to [-2, 2]^3) every point is inside; otherwise the
    scene box ``aabb`` ``(2, 3)`` is mapped to the unit cube and points outside it are marked.
    """
    if spatial_distortion is not None:
        unit = (spatial_distortion(positions) + 2.0) / 4.0
    else:
        unit = SceneBox.get_normalized_positions(positions, aabb)
    inside = ((unit > 0.0) & (unit < 1.0)).all(dim=-1)
    return unit.clamp(0.0, 1.0), inside


class SparsePoseField(Field):
    """Radiance field for sparse views.

    Positions are mapped to [0, 1]^3 (scene contraction when ``spatial_distortion`` is set, else the
    scene box, outside of which density is 0), encoded by an annealed hash grid or positional
    encoding, and decoded by a density MLP and a colour MLP on spherical-harmonic directions (plus an
    optional per-image appearance embedding).

    Args:
        aabb: ``(2, 3)`` scene box used when there is no spatial distortion.
        encoding: ``"hash"`` (Instant-NGP grid) or ``"positional"`` (NeRF sin/cos).
        num_images: training images (for the appearance embedding).
        appearance_embedding_dim: 0 turns the embedding off.
    """

    def __init__(
        self,
        aabb: Tensor,
        encoding: Literal["hash", "positional"] = "hash",
        num_levels: int = 16,
        base_res: int = 16,
        max_res: int = 2048,
        log2_hashmap_size: int = 19,
        features_per_level: int = 2,
        num_frequencies: int = 10,
        hidden_dim: int = 64,
        num_layers: int = 2,
        geo_feat_dim: int = 15,
        hidden_dim_color: int = 64,
        num_layers_color: int = 3,
        direction_sh_levels: int = 4,
        num_images: int = 1,
        appearance_embedding_dim: int = 0,
        average_init_density: float = 1.0,
        spatial_distortion: Optional[SpatialDistortion] = None,
        implementation: Literal["tcnn", "torch"] = "torch",
    ) -> None:
        super().__init__()
        self.register_buffer("aabb", aabb.clone().float())
        self.spatial_distortion = spatial_distortion
        self.geo_feat_dim = geo_feat_dim
        self.average_init_density = average_init_density
        if encoding == "hash":
            self.position_encoding: nn.Module = AnnealedHashEncoding(
                num_levels=num_levels,
                min_res=base_res,
                max_res=max_res,
                log2_hashmap_size=log2_hashmap_size,
                features_per_level=features_per_level,
                implementation=implementation,
            )
        elif encoding == "positional":
            self.position_encoding = AnnealedPositionalEncoding(in_dim=3, num_frequencies=num_frequencies)
        else:
            raise ValueError(f"encoding must be 'hash' or 'positional', got {encoding!r}")
        self.direction_encoding = SHEncoding(levels=direction_sh_levels, implementation="torch")
        self.appearance_embedding_dim = appearance_embedding_dim
        self.embedding_appearance = (
            Embedding(num_images, appearance_embedding_dim) if appearance_embedding_dim > 0 else None
        )
        self.mlp_density = MLP(
            in_dim=self.position_encoding.get_out_dim(),
            num_layers=num_layers,
            layer_width=hidden_dim,
            out_dim=1 + geo_feat_dim,
            activation=nn.ReLU(),
            out_activation=None,
            implementation="torch",
        )
        self.mlp_color = MLP(
            in_dim=self.direction_encoding.get_out_dim() + geo_feat_dim + appearance_embedding_dim,
            num_layers=num_layers_color,
            layer_width=hidden_dim_color,
            out_dim=3,
            activation=nn.ReLU(),
            out_activation=nn.Sigmoid(),
            implementation="torch",
        )

    @property
    def num_bands(self) -> int:
        return self.position_encoding.num_bands

    def set_active_bands(self, alpha: float, window: AnnealingWindow) -> None:
        """Anneal the position encoding to ``alpha`` active bands (stored in the checkpoint)."""
        self.position_encoding.set_active_bands(alpha, window)

    def get_density(self, ray_samples: RaySamples) -> Tuple[Tensor, Tensor]:
        unit, inside = normalize_positions(ray_samples.frustums.get_positions(), self.aabb, self.spatial_distortion)
        flat = unit.view(-1, 3)
        hidden = self.mlp_density(self.position_encoding(flat)).view(*unit.shape[:-1], -1)
        density_logit, geo_features = torch.split(hidden, [1, self.geo_feat_dim], dim=-1)
        density = self.average_init_density * trunc_exp(density_logit.to(unit))
        density = density * inside[..., None].to(density)
        return density, geo_features

    def get_outputs(self, ray_samples: RaySamples, density_embedding: Optional[Tensor] = None) -> Dict:
        assert density_embedding is not None
        directions = get_normalized_directions(ray_samples.frustums.directions)
        batch_shape = directions.shape[:-1]
        inputs = [self.direction_encoding(directions.reshape(-1, 3)), density_embedding.reshape(-1, self.geo_feat_dim)]
        if self.embedding_appearance is not None:
            if ray_samples.camera_indices is None:
                raise ValueError("ray samples need camera_indices for the appearance embedding")
            camera_indices = ray_samples.camera_indices.squeeze(-1)
            if self.training:
                embedded = self.embedding_appearance(camera_indices)
            else:
                # Unseen cameras (test views, the viewer) get the mean training appearance.
                embedded = self.embedding_appearance.mean(dim=0).expand(*batch_shape, -1)
            inputs.append(embedded.reshape(-1, self.appearance_embedding_dim))
        rgb = self.mlp_color(torch.cat(inputs, dim=-1)).view(*batch_shape, 3)
        return {FieldHeadNames.RGB: rgb}



class ProposalDensityField(Field):
    """Small density-only hash-grid field that proposes where the radiance field should sample.

    Same arguments as nerfstudio's ``HashMLPDensityField`` (``use_linear`` replaces the MLP with one
    linear layer), on :class:`~sparsepose_method.model.encodings.HashGrid`.
    """

    def __init__(
        self,
        aabb: Tensor,
        num_layers: int = 2,
        hidden_dim: int = 64,
        spatial_distortion: Optional[SpatialDistortion] = None,
        use_linear: bool = False,
        num_levels: int = 8,
        max_res: int = 1024,
        base_res: int = 16,
        log2_hashmap_size: int = 18,
        features_per_level: int = 2,
        average_init_density: float = 1.0,
        implementation: Literal["tcnn", "torch"] = "torch",
    ) -> None:
        super().__init__()
        self.register_buffer("aabb", aabb.clone().float())
        self.spatial_distortion = spatial_distortion
        self.average_init_density = average_init_density
        self.encoding = make_hash_grid(num_levels, base_res, max_res, log2_hashmap_size, features_per_level, implementation)
        in_dim = num_levels * features_per_level
        self.head = (
            nn.Linear(in_dim, 1)
            if use_linear
            else MLP(in_dim=in_dim, num_layers=num_layers, layer_width=hidden_dim, out_dim=1, activation=nn.ReLU(), implementation="torch")
        )

    def get_density(self, ray_samples: RaySamples) -> Tuple[Tensor, None]:
        unit, inside = normalize_positions(ray_samples.frustums.get_positions(), self.aabb, self.spatial_distortion)
        logit = self.head(self.encoding(unit.reshape(-1, 3))).reshape(*unit.shape[:-1], 1)
        density = self.average_init_density * trunc_exp(logit.to(unit))
        return density * inside[..., None].to(density), None

    def get_outputs(self, ray_samples: RaySamples, density_embedding: Optional[Tensor] = None) -> Dict:
        return {}
