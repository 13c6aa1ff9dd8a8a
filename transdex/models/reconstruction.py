"""The TransDex pre-training network: masked hand-object cloud -> object occupancy of query points.

Paper, Method, "Pre-training Based on Point Cloud Reconstruction", in its order: grouping (FPS
centres + KNN patches), random patch masking, a mini-PointNet pre-encoder to tokens, a learnable cls
token, a Transformer encoder over the *visible* patches only, a query encoder, a Transformer decoder
whose queries cross-attend to the encoder output (and never to each other), and a binary head.
Loss = classification of the queries (BCE, or focal) + lambda * contrastive loss on the cls feature.

No leak of masked patches: the visible patches are gathered out of the grouped cloud *before* the
pre-encoder, so no point, centre or embedding of a masked patch enters any layer
(``tests/transdex/models/test_reconstruction_model.py`` moves masked points and checks nothing changes).
The grouping itself runs on the whole input, as the mask is defined on its patches.

Inputs are clouds normalised to the unit sphere (``unit_sphere_normalize``); ``ReconstructionEncoder``
is the part the policy keeps (``encoder.pt``).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import torch
import torch.distributed as dist
import torch.nn as nn
import torch.nn.functional as F

from formats.errors import ConfigError
from transdex.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from transdex.config import config_from_dict, config_to_dict
from transdex.geometry.grouping import gather_points, group_patches
from transdex.models.attention import Block

ENCODER_KIND = "reconstruction_encoder"


@dataclass(frozen=True)
class ReconstructionConfig:
    """Sizes and loss settings of the pre-training network (defaults: the authors' code, docs/sources.md)."""

    num_points: int = 1024  # points of the input cloud after the loader's FPS
    num_groups: int = 64  # c, FPS centres
    group_size: int = 32  # k, points per KNN patch
    embed_dim: int = 384
    depth: int = 12  # encoder blocks
    num_heads: int = 6
    mlp_ratio: float = 4.0
    decoder_depth: int = 1  # cross-attention blocks; queries do not attend to each other
    query_frequencies: int = 0  # octaves of sin/cos features of the query xyz; 0 = xyz alone (authors)
    pre_encoder_width: int = 256  # mini-PointNet hidden width (first layer half of it)
    mask_ratio: float | None = None  # fixed training ratio; None draws U[mask_ratio_range] per step
    mask_ratio_range: tuple[float, float] = (0.20, 0.75)  # authors
    eval_mask_ratio: float = 0.70  # authors; the paper reports CD-L2 at 70% masking
    focal: bool = False  # plain BCE (paper: "classification loss"); the authors use focal
    focal_alpha: float = 0.25
    focal_gamma: float = 2.0
    contrastive: Literal["ntxent", "moco", "none"] = "ntxent"  # docs/pretraining.md explains the default
    contrastive_weight: float = 0.01  # lambda; authors 0.01
    temperature: float = 0.07  # authors
    projection_dim: int = 128  # cls -> contrastive space
    moco_queue: int = 16384  # authors
    moco_momentum: float = 0.999  # authors

    def __post_init__(self) -> None:
        if self.embed_dim % self.num_heads:
            raise ConfigError("embed_dim", f"{self.embed_dim} not divisible by num_heads={self.num_heads}")
        if not 1 <= self.group_size <= self.num_points:
            raise ConfigError(
                "group_size", f"{self.group_size}, expected in [1, num_points={self.num_points}]"
            )
        if not 2 <= self.num_groups <= self.num_points:
            raise ConfigError(
                "num_groups", f"{self.num_groups}, expected in [2, num_points={self.num_points}]"
            )
        low, high = self.mask_ratio_range
        if not 0.0 <= low <= high < 1.0:
            raise ConfigError("mask_ratio_range", f"{self.mask_ratio_range}, expected 0 <= low <= high < 1")
        for name in ("mask_ratio", "eval_mask_ratio"):
            value = getattr(self, name)
            if value is not None and not 0.0 <= value < 1.0:
                raise ConfigError(name, f"{value}, expected in [0, 1)")
        if self.query_frequencies < 0:
            raise ConfigError("query_frequencies", f"{self.query_frequencies}, expected >= 0")
        if self.temperature <= 0:
            raise ConfigError("temperature", f"{self.temperature}, expected > 0")
        if not 0.0 <= self.moco_momentum < 1.0:
            raise ConfigError("moco_momentum", f"{self.moco_momentum}, expected in [0, 1)")


def paper() -> ReconstructionConfig:
    """The authors' sizes and losses: 384-d, 12 blocks, focal BCE, MoCo (docs/sources.md)."""
    return ReconstructionConfig(focal=True, contrastive="moco")


def cpu() -> ReconstructionConfig:
    """Small enough to train in about an hour on 2 CPU cores (benchmarks/pretrain.py).

    lambda 0.1, not the authors' 0.01: with in-batch NT-Xent over 16 samples and 0.01 the cls feature
    collapsed to a constant (pairwise cosine 0.9997, docs/pretraining.md); 0.1 with pretrain.cpu()'s
    learning rate keeps it informative at the same CD-L2.
    """
    return ReconstructionConfig(
        num_groups=32,
        group_size=32,
        embed_dim=192,
        depth=4,
        num_heads=4,
        pre_encoder_width=128,
        contrastive_weight=0.1,
    )


def unit_sphere_normalize(points: torch.Tensor) -> torch.Tensor:
    """Clouds (B, N, 3) moved to their centroid and scaled by their largest radius (the loader's frame)."""
    centred = points - points.mean(dim=1, keepdim=True)
    radius = centred.norm(dim=-1).amax(dim=1).clamp_min(1e-9)  # (B,)
    return centred / radius[:, None, None]


# ---------------------------------------------------------------- grouping and random masking


def num_visible(num_groups: int, mask_ratio: float) -> int:
    """Visible patches at ``mask_ratio``: round(c * (1 - R_mask)), at least one."""
    return max(1, int(round(num_groups * (1.0 - mask_ratio))))


def random_visible(
    batch: int, num_groups: int, mask_ratio: float, generator: torch.Generator | None, device: torch.device
) -> torch.Tensor:
    """Indices (B, V) long of the visible patches of each cloud, a uniform random subset, sorted."""
    scores = torch.rand(batch, num_groups, generator=generator)  # CPU generator: same masks on any device
    keep = scores.argsort(dim=1)[:, : num_visible(num_groups, mask_ratio)]
    return keep.sort(dim=1).values.to(device)


# ---------------------------------------------------------------- layers


class MLP(nn.Module):
    def __init__(self, dims: list[int]):
        super().__init__()
        layers: list[nn.Module] = []
        for i, (a, b) in enumerate(zip(dims[:-1], dims[1:])):
            layers.append(nn.Linear(a, b))
            if i < len(dims) - 2:
                layers.append(nn.GELU())
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class MiniPointNet(nn.Module):
    """Pre-encoder: a centred patch (k, 3) -> one token (D), PointNet with a global-feature concat.

    LayerNorm rather than the usual BatchNorm: a sample's token then depends on that sample alone
    (no batch statistics across clouds, no train/eval switch, nothing to sync under DDP).
    """

    def __init__(self, width: int, embed_dim: int):
        super().__init__()
        self.first = nn.Sequential(
            nn.Linear(3, width // 2), nn.LayerNorm(width // 2), nn.GELU(), nn.Linear(width // 2, width)
        )
        self.second = nn.Sequential(
            nn.Linear(2 * width, 2 * width),
            nn.LayerNorm(2 * width),
            nn.GELU(),
            nn.Linear(2 * width, embed_dim),
        )

    def forward(self, patches: torch.Tensor) -> torch.Tensor:
        # patches: (B, V, k, 3) -> tokens (B, V, D)
        local = self.first(patches)  # (B, V, k, W)
        pooled = local.amax(dim=2, keepdim=True).expand_as(local)  # (B, V, k, W)
        return self.second(torch.cat([local, pooled], dim=-1)).amax(dim=2)


# ---------------------------------------------------------------- encoder (exported to the policy)


@dataclass
class EncoderOutput:
    """cls (B, D) = F_[cls]; tokens (B, V, D) of the visible patches; centers (B, V, 3)."""

    cls: torch.Tensor
    tokens: torch.Tensor
    centers: torch.Tensor


class ReconstructionEncoder(nn.Module):
    """Grouping + mini-PointNet pre-encoder + centre positional MLP + cls token + Transformer encoder."""

    def __init__(self, config: ReconstructionConfig):
        super().__init__()
        self.config = config
        D = config.embed_dim
        self.pre_encoder = MiniPointNet(config.pre_encoder_width, D)
        self.pos_embed = MLP([3, 128, D])  # positional embedding of the patch centres
        self.cls_token = nn.Parameter(torch.zeros(1, 1, D))
        self.cls_pos = nn.Parameter(torch.zeros(1, 1, D))
        self.blocks = nn.ModuleList(
            [Block(D, config.num_heads, int(D * config.mlp_ratio)) for _ in range(config.depth)]
        )
        self.norm = nn.LayerNorm(D)

    def group(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """patches (B, c, k, 3) centred, centers (B, c, 3) of clouds (B, N, 3)."""
        return group_patches(points, self.config.num_groups, self.config.group_size)

    def forward(self, patches: torch.Tensor, centers: torch.Tensor) -> EncoderOutput:
        """Encode the given (visible) patches (B, V, k, 3) with their centres (B, V, 3)."""
        B = patches.shape[0]
        tokens = self.pre_encoder(patches) + self.pos_embed(centers)  # (B, V, D)
        cls = (self.cls_token + self.cls_pos).expand(B, -1, -1)  # (B, 1, D)
        x = torch.cat([cls, tokens], dim=1)  # (B, 1 + V, D)
        for block in self.blocks:
            x = block(x)
        x = self.norm(x)
        return EncoderOutput(cls=x[:, 0], tokens=x[:, 1:], centers=centers)

    def encode(self, points: torch.Tensor, normalize: bool = True) -> EncoderOutput:
        """Encode whole clouds (B, n, 3) with nothing masked; the policy's entry point.

        ``normalize`` applies ``unit_sphere_normalize`` first (the training frame); pass False only
        for clouds already normalised that way.
        """
        if normalize:
            points = unit_sphere_normalize(points)
        patches, centers = self.group(points)
        return self(patches, centers)

    def save(self, path: str | Path) -> None:
        """Write ``encoder.pt``: weights + network config + format version (atomic)."""
        save_checkpoint(
            path,
            Checkpoint(kind=ENCODER_KIND, config=config_to_dict(self.config), state_dict=self.state_dict()),
        )

    @staticmethod
    def read_config(path: str | Path) -> ReconstructionConfig:
        """The network config of an ``encoder.pt``: the architecture a policy builds its encoder with."""
        return config_from_dict(ReconstructionConfig, load_checkpoint(path, kind=ENCODER_KIND).config)

    @classmethod
    def load(cls, path: str | Path, device: str | torch.device = "cpu") -> ReconstructionEncoder:
        """Rebuild an encoder from ``encoder.pt`` (loaded with weights_only=True)."""
        checkpoint = load_checkpoint(path, kind=ENCODER_KIND, map_location=device)
        encoder = cls(config_from_dict(ReconstructionConfig, checkpoint.config))
        encoder.load_state_dict(checkpoint.state_dict)
        return encoder.to(device)


# ---------------------------------------------------------------- decoder and the whole network


def fourier_features(points: torch.Tensor, octaves: int) -> torch.Tensor:
    """(..., 3) -> (..., 3 + 6 * octaves): xyz, then sin and cos of 2^k * pi * xyz for k < octaves."""
    if octaves == 0:
        return points
    scales = torch.pi * 2.0 ** torch.arange(octaves, dtype=points.dtype, device=points.device)
    angles = (points[..., None, :] * scales[:, None]).flatten(-2)  # (..., 3 * octaves)
    return torch.cat([points, angles.sin(), angles.cos()], dim=-1)


class QueryDecoder(nn.Module):
    """Query encoder (MLP on xyz, optionally its Fourier features) + cross-attention decoder + binary
    head -> one logit per query.

    An MLP on raw xyz can only draw smooth occupancy (its spectral bias): the kept queries form a
    shell several point spacings thick. Sin/cos features of the query let it place a sharp boundary.
    """

    def __init__(self, config: ReconstructionConfig):
        super().__init__()
        D = config.embed_dim
        self.octaves = config.query_frequencies
        self.query_embed = MLP([3 + 6 * self.octaves, 128, D])
        self.blocks = nn.ModuleList(
            [
                Block(D, config.num_heads, int(D * config.mlp_ratio), cross=True)
                for _ in range(config.decoder_depth)
            ]
        )
        self.norm = nn.LayerNorm(D)
        self.head = nn.Linear(D, 1)

    def forward(self, queries: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
        # queries (B, Q, 3), memory (B, 1 + V, D) -> logits (B, Q)
        q = self.query_embed(fourier_features(queries, self.octaves))
        for block in self.blocks:
            q = block(q, memory)
        return self.head(self.norm(q)).squeeze(-1)


@dataclass
class ReconstructionOutput:
    """logits (B, Q); cls (B, D); loss terms (scalars) when labels were given."""

    logits: torch.Tensor
    cls: torch.Tensor
    loss: torch.Tensor | None = None
    recon_loss: torch.Tensor | None = None
    contrastive_loss: torch.Tensor | None = None


def classification_loss(
    logits: torch.Tensor, labels: torch.Tensor, config: ReconstructionConfig
) -> torch.Tensor:
    """Mean BCE (or focal BCE) over the queries whose label is not -1."""
    valid = labels >= 0
    target = labels.clamp_min(0).to(logits.dtype)
    bce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    if config.focal:
        p_t = torch.exp(-bce)  # probability given to the true class
        alpha_t = config.focal_alpha * target + (1 - config.focal_alpha) * (1 - target)
        bce = alpha_t * (1 - p_t) ** config.focal_gamma * bce
    return (bce * valid).sum() / valid.sum().clamp_min(1)


def nt_xent(z1: torch.Tensor, z2: torch.Tensor, temperature: float) -> torch.Tensor:
    """In-batch NT-Xent: (B, P) unit vectors of two views; view i's positive is the other view of i."""
    B = z1.shape[0]
    z = torch.cat([z1, z2])  # (2B, P)
    sim = z @ z.T / temperature  # (2B, 2B)
    sim = sim.masked_fill(torch.eye(2 * B, dtype=torch.bool, device=z.device), float("-inf"))
    target = torch.cat([torch.arange(B, 2 * B), torch.arange(B)]).to(z.device)
    return F.cross_entropy(sim, target)


class ReconstructionNetwork(nn.Module):
    """Encoder + query decoder + contrastive head (+ MoCo momentum encoder and queue if chosen)."""

    def __init__(self, config: ReconstructionConfig, generator: torch.Generator | None = None):
        super().__init__()
        self.config = config
        self.encoder = ReconstructionEncoder(config)
        self.decoder = QueryDecoder(config)
        D, P = config.embed_dim, config.projection_dim
        if config.contrastive != "none":
            self.projection = MLP([D, D, P])
        self.apply(lambda m: _init_weights(m, generator))
        for p in (self.encoder.cls_token, self.encoder.cls_pos):
            nn.init.normal_(p, std=0.02, generator=generator)
        if config.contrastive == "moco":
            self.key_encoder = copy.deepcopy(self.encoder).requires_grad_(False)
            self.key_projection = copy.deepcopy(self.projection).requires_grad_(False)
            self.register_buffer("queue", torch.zeros(config.moco_queue, P))
            self.register_buffer("queue_filled", torch.zeros((), dtype=torch.long))
            self.register_buffer("queue_ptr", torch.zeros((), dtype=torch.long))

    def training_mask_ratio(self, generator: torch.Generator | None) -> float:
        """The fixed ratio, or one draw of U[mask_ratio_range] (one ratio per step: rectangular batches)."""
        if self.config.mask_ratio is not None:
            return self.config.mask_ratio
        low, high = self.config.mask_ratio_range
        return low + (high - low) * float(torch.rand((), generator=generator))

    def forward(
        self,
        points: torch.Tensor,
        queries: torch.Tensor,
        labels: torch.Tensor | None = None,
        mask_ratio: float | None = None,
        generator: torch.Generator | None = None,
    ) -> ReconstructionOutput:
        """Group, mask, encode, decode. points (B, n, 3) and queries (B, Q, 3) in the unit-sphere frame.

        ``mask_ratio`` None: the training draw (``training_mask_ratio``); the random masks and the
        ratio come from ``generator`` only. With labels (B, Q) int in {1, 0, -1} the loss is computed.
        """
        ratio = self.training_mask_ratio(generator) if mask_ratio is None else mask_ratio
        patches, centers = self.encoder.group(points)
        B, c = centers.shape[:2]
        visible = random_visible(B, c, ratio, generator, points.device)
        second = None
        if labels is not None and self.config.contrastive != "none":
            second = random_visible(B, c, ratio, generator, points.device)
        return self.forward_patches(patches, centers, visible, queries, labels, second)

    def forward_patches(
        self,
        patches: torch.Tensor,
        centers: torch.Tensor,
        visible: torch.Tensor,
        queries: torch.Tensor,
        labels: torch.Tensor | None = None,
        second_visible: torch.Tensor | None = None,
    ) -> ReconstructionOutput:
        """The network after grouping: patches (B, c, k, 3), centers (B, c, 3), visible (B, V) indices.

        Only the visible rows are gathered; the rest of ``patches``/``centers`` is never read.
        ``second_visible`` is the second masked view for the contrastive loss.
        """
        encoded = self.encoder(
            gather_points(patches.flatten(2), visible).unflatten(-1, patches.shape[2:]),
            gather_points(centers, visible),
        )
        memory = torch.cat([encoded.cls.unsqueeze(1), encoded.tokens], dim=1)  # (B, 1 + V, D)
        logits = self.decoder(queries, memory)
        if labels is None:
            return ReconstructionOutput(logits=logits, cls=encoded.cls)
        recon = classification_loss(logits, labels, self.config)
        contrast = torch.zeros((), device=logits.device)
        if second_visible is not None:
            view2 = (
                gather_points(patches.flatten(2), second_visible).unflatten(-1, patches.shape[2:]),
                gather_points(centers, second_visible),
            )
            z1 = F.normalize(self.projection(encoded.cls), dim=-1)
            if self.config.contrastive == "ntxent":
                z2 = F.normalize(self.projection(self.encoder(*view2).cls), dim=-1)
                contrast = nt_xent(z1, z2, self.config.temperature)
            else:
                contrast = self._moco_loss(z1, view2)
        loss = recon + self.config.contrastive_weight * contrast
        return ReconstructionOutput(
            logits=logits,
            cls=encoded.cls,
            loss=loss,
            recon_loss=recon.detach(),
            contrastive_loss=contrast.detach(),
        )

    def decode(
        self,
        points: torch.Tensor,
        queries: torch.Tensor,
        mask_ratio: float,
        generator: torch.Generator | None = None,
        chunk: int = 16384,
    ) -> torch.Tensor:
        """Logits (B, Q) of many queries, decoded in chunks (queries are independent of each other)."""
        patches, centers = self.encoder.group(points)
        visible = random_visible(points.shape[0], centers.shape[1], mask_ratio, generator, points.device)
        encoded = self.encoder(
            gather_points(patches.flatten(2), visible).unflatten(-1, patches.shape[2:]),
            gather_points(centers, visible),
        )
        memory = torch.cat([encoded.cls.unsqueeze(1), encoded.tokens], dim=1)
        return torch.cat([self.decoder(q, memory) for q in queries.split(chunk, dim=1)], dim=1)

    @torch.no_grad()
    def _momentum_update(self) -> None:
        m = self.config.moco_momentum
        for online, key in ((self.encoder, self.key_encoder), (self.projection, self.key_projection)):
            for p, k in zip(online.parameters(), key.parameters()):
                k.mul_(m).add_(p.detach(), alpha=1 - m)

    def _moco_loss(self, z1: torch.Tensor, view2: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
        """MoCo: the key of the same sample (momentum encoder, second view) vs the queue of past keys."""
        with torch.no_grad():
            if self.training:
                self._momentum_update()
            keys = F.normalize(self.key_projection(self.key_encoder(*view2).cls), dim=-1)  # (B, P)
        positive = (z1 * keys).sum(-1, keepdim=True)  # (B, 1)
        negative = z1 @ self.queue[: int(self.queue_filled)].clone().T  # (B, filled); clone: enqueued below
        logits = torch.cat([positive, negative], dim=1) / self.config.temperature
        loss = F.cross_entropy(logits, torch.zeros(len(z1), dtype=torch.long, device=z1.device))
        if self.training:
            self._enqueue(keys)
        return loss

    @torch.no_grad()
    def _enqueue(self, keys: torch.Tensor) -> None:
        if dist.is_available() and dist.is_initialized():
            gathered = [torch.empty_like(keys) for _ in range(dist.get_world_size())]
            dist.all_gather(gathered, keys)
            keys = torch.cat(gathered)
        size = self.queue.shape[0]
        keys = keys[-size:]
        slots = (int(self.queue_ptr) + torch.arange(len(keys), device=keys.device)) % size
        self.queue[slots] = keys
        self.queue_ptr.fill_((int(self.queue_ptr) + len(keys)) % size)
        self.queue_filled.fill_(min(size, int(self.queue_filled) + len(keys)))


def _init_weights(module: nn.Module, generator: torch.Generator | None) -> None:
    """nanoGPT-style init from an explicit generator: N(0, 0.02) weights, zero biases, unit norms."""
    if isinstance(module, nn.Linear):
        nn.init.normal_(module.weight, std=0.02, generator=generator)
        nn.init.zeros_(module.bias)
    elif isinstance(module, nn.LayerNorm):
        nn.init.ones_(module.weight)
        nn.init.zeros_(module.bias)
