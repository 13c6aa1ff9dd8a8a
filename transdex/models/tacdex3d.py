"""The 3DTacDex-P-style baseline (Wu et al. 2025): a graph over the taxels + the global cloud -> whole-action diffusion.

3DTacDex represents array tactile data as a graph whose nodes are taxels. Here each of the 660 taxels is a node
with features [normalised 3-D force, position] (position: the taxel in the robot base frame, by forward
kinematics, in m); edges join each taxel to its k nearest taxels (recomputed per frame, as the fingers move);
a few message-passing layers h_i <- h_i + MLP([h_i, max_j (h_j - h_i)]) refine the nodes, and max + mean pooling
gives the tactile feature. As in the TransDex paper the RGB image is replaced by the global cloud (xyz + rgb)
through the DP3-style point encoder. The two features and the state condition one diffusion head (DP3's body).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import torch
from torch import nn

from formats.errors import ConfigError
from transdex import keys
from transdex.models.blocks import PointCloudEncoder, mlp
from transdex.models.dp3 import CPU_DOWN_DIMS, TINY_SIZES, DP3Config, DP3Policy
from transdex.models.normalizer import Mode


@dataclass(frozen=True)
class TacDex3DConfig(DP3Config):
    point_channels: int = 6  # the global cloud with colour, as TransDex sees it
    graph_k: int = 8  # neighbours per taxel: a taxel and its 3 x 3 grid neighbours, roughly
    graph_dim: int = 64  # node feature width
    graph_layers: int = 3  # message-passing layers (3DTacDex: a few)
    tactile_feature_dim: int = 64  # after max + mean pooling and projection

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.graph_k < 1:
            raise ConfigError("graph_k", f"{self.graph_k}, expected >= 1")

    @property
    def observation_keys(self) -> tuple[str, ...]:
        """The global cloud, s, and every taxel's force and position (the graph's nodes)."""
        return tuple(sorted((keys.GLOBAL_CLOUD_ZARR, keys.STATE, keys.TACTILE_FORCES, keys.TAXEL_POSITIONS)))


def paper() -> TacDex3DConfig:
    return TacDex3DConfig()


def cpu() -> TacDex3DConfig:
    """DP3's ``cpu`` sizes with the tactile graph encoder."""
    return TacDex3DConfig(down_dims=CPU_DOWN_DIMS)


def tiny() -> TacDex3DConfig:
    return TacDex3DConfig(
        **TINY_SIZES,
        encoder_dims=(16, 32),
        point_feature_dim=16,
        graph_dim=16,
        graph_layers=2,
        tactile_feature_dim=16,
    )


class EdgeLayer(nn.Module):
    """h_i <- h_i + MLP([h_i, max_{j in kNN(i)} (h_j - h_i)]) over (B, N, C) node features."""

    def __init__(self, dim: int):
        super().__init__()
        self.mlp = nn.Sequential(mlp((2 * dim, dim, dim)), nn.LayerNorm(dim))

    def forward(self, h: torch.Tensor, neighbours: torch.Tensor) -> torch.Tensor:
        """``neighbours``: (B * N * k,) rows of ``h.reshape(B * N, C)``, k per node, node-major."""
        B, N, C = h.shape
        gathered = h.reshape(B * N, C).index_select(0, neighbours).reshape(B, N, -1, C)  # (B, N, k, C)
        # max_j (h_j - h_i) = max_j h_j - h_i, the same bits (subtracting h_i keeps the order): the (B, N, k, C)
        # difference and amax's mask backward were two thirds of a training step (now 1.47x the samples/s).
        message = gathered.max(dim=2).values - h  # (B, N, C)
        return h + torch.relu(self.mlp(torch.cat([h, message], dim=-1)))


class TaxelGraphEncoder(nn.Module):
    """Taxel forces (B, N, 3) + positions (B, N, 3) -> k-NN graph -> message passing -> pooled (B, F)."""

    def __init__(self, config: TacDex3DConfig):
        super().__init__()
        self.k = config.graph_k
        self.embed = mlp((6, config.graph_dim, config.graph_dim))
        self.layers = nn.ModuleList([EdgeLayer(config.graph_dim) for _ in range(config.graph_layers)])
        self.projection = nn.Sequential(
            nn.Linear(2 * config.graph_dim, config.tactile_feature_dim),
            nn.LayerNorm(config.tactile_feature_dim),
        )

    def forward(self, forces: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
        B, N, _ = positions.shape
        distances = torch.cdist(positions, positions)  # (B, N, N)
        neighbours = distances.topk(self.k + 1, dim=-1, largest=False).indices[
            ..., 1:
        ]  # (B, N, k), self left out
        rows = (neighbours + N * torch.arange(B, device=positions.device)[:, None, None]).reshape(-1)
        h = self.embed(torch.cat([forces, positions], dim=-1))  # (B, N, C)
        for layer in self.layers:
            h = layer(h, rows)
        return self.projection(torch.cat([h.max(dim=1).values, h.mean(dim=1)], dim=-1))  # (B, F)


class TacDexPointEncoder(nn.Module):
    def __init__(self, config: TacDex3DConfig):
        super().__init__()
        self.cloud = PointCloudEncoder(config.point_channels, config.encoder_dims, config.point_feature_dim)
        self.graph = TaxelGraphEncoder(config)


class TacDex3DPolicy(DP3Policy):
    """DP3Policy whose per-frame feature is [global cloud feature, taxel graph feature]."""

    def build_point_encoder(self, fields: dict[str, tuple[int, Mode]]) -> TacDexPointEncoder:
        fields[keys.TACTILE_FORCES] = (3, "min_max")
        return TacDexPointEncoder(self.config)

    def frame_feature_dim(self) -> int:
        return self.config.point_feature_dim + self.config.tactile_feature_dim

    def encode_points(self, flat: Mapping[str, torch.Tensor]) -> torch.Tensor:
        forces = self.normalizer.normalize(keys.TACTILE_FORCES, flat[keys.TACTILE_FORCES])  # (B*T, 660, 3)
        return torch.cat(
            [
                self.point_encoder.cloud(flat[keys.GLOBAL_CLOUD_ZARR]),
                self.point_encoder.graph(forces, flat[keys.TAXEL_POSITIONS]),
            ],
            dim=-1,
        )  # (B*T, F)
