"""Multi-head attention and the pre-norm Transformer block shared by the pre-training network and the policy."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class Attention(nn.Module):
    """Multi-head attention of queries x (B, Nq, D) over context (B, Nk, D) (x itself for self-attention)."""

    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        B, Nq, D = x.shape
        hs = D // self.heads
        q = self.q(x).reshape(B, Nq, self.heads, hs).transpose(1, 2)  # (B, nh, Nq, hs)
        k, v = (
            self.kv(context).reshape(B, -1, 2, self.heads, hs).permute(2, 0, 3, 1, 4)
        )  # 2 x (B, nh, Nk, hs)
        y = F.scaled_dot_product_attention(q, k, v)  # (B, nh, Nq, hs)
        return self.proj(y.transpose(1, 2).reshape(B, Nq, D))


class Block(nn.Module):
    """Pre-norm Transformer block: x += Attn(LN(x), LN(context)); x += FFN(LN(x)).

    Built with ``cross=False`` it is a self-attention block (``block(x)``); with ``cross=True`` the
    queries x cross-attend to ``block(x, context)`` and never to each other.
    """

    def __init__(self, dim: int, heads: int, hidden_dim: int, cross: bool = False):
        super().__init__()
        self.norm_x = nn.LayerNorm(dim)
        self.norm_context = nn.LayerNorm(dim) if cross else None
        self.attention = Attention(dim, heads)
        self.norm_ffn = nn.LayerNorm(dim)
        self.ffn = nn.Sequential(nn.Linear(dim, hidden_dim), nn.GELU(), nn.Linear(hidden_dim, dim))

    def forward(self, x: torch.Tensor, context: torch.Tensor | None = None) -> torch.Tensor:
        h = self.norm_x(x)
        if self.norm_context is None:
            assert context is None, "a self-attention Block takes no context"
            x = x + self.attention(h, h)
        else:
            assert context is not None, "a cross-attention Block needs a context"
            x = x + self.attention(h, self.norm_context(context))
        return x + self.ffn(self.norm_ffn(x))
