"""Spatial-reduction multi-head attention (PVT), in Pixelformer's and in PVT v1's form.

Queries come from every position; keys and values from a map shrunk by a convolution of
kernel = stride = R, so the attention costs N * N / R^2 instead of N^2. The product is computed
by ``F.scaled_dot_product_attention`` (fused; scale 1 / sqrt(C / heads)).

- ``SpatialReductionAttention`` (Pixelformer): works on maps (B, C, H, W). Query: 1x1 conv
  C -> C; keys and values: one RxR, stride-R conv C -> 2C (for R = 1 a 1x1 conv); output 1x1
  conv C -> C; none has a bias (the authors' code; 4C^2 + 2 R^2 C^2 parameters). H and W must
  be divisible by R.
- ``PVTAttention`` (PVT v1): works on tokens (B, N, C). Linear query with bias; for R > 1 an RxR
  stride-R conv with bias then LayerNorm shrink the map before a linear key/value projection
  C -> 2C with bias; linear output projection with bias.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def _split_heads(x: torch.Tensor, heads: int) -> torch.Tensor:
    """(B, C, L) channels-first -> (B, heads, L, C / heads)."""
    b, c, length = x.shape
    return x.view(b, heads, c // heads, length).transpose(-1, -2)


class SpatialReductionAttention(nn.Module):
    """Pixelformer's SRMA: (B, C, H, W) -> (B, C, H, W)."""

    def __init__(self, dim: int, heads: int, sr_ratio: int) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"SpatialReductionAttention: dim {dim} is not divisible by heads {heads}")
        self.heads = heads
        self.sr_ratio = sr_ratio
        self.q = nn.Conv2d(dim, dim, 1, bias=False)
        self.kv = nn.Conv2d(dim, 2 * dim, sr_ratio, stride=sr_ratio, bias=False)
        self.proj = nn.Conv2d(dim, dim, 1, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        if h % self.sr_ratio or w % self.sr_ratio:
            raise ValueError(f"SpatialReductionAttention: map (B, C, {h}, {w}) is not divisible by "
                             f"the reduction ratio {self.sr_ratio}")
        q = _split_heads(self.q(x).flatten(2), self.heads)  # (B, heads, H*W, d)
        kv = self.kv(x).flatten(2)  # (B, 2C, H*W / R^2)
        k = _split_heads(kv[:, :c], self.heads)  # (B, heads, M, d)
        v = _split_heads(kv[:, c:], self.heads)
        out = F.scaled_dot_product_attention(q, k, v)  # (B, heads, H*W, d)
        out = out.transpose(-1, -2).reshape(b, c, h, w)
        return self.proj(out)


class PVTAttention(nn.Module):
    """PVT v1 attention on tokens: (B, H*W, C) with grid (H, W) -> (B, H*W, C)."""

    def __init__(self, dim: int, heads: int, sr_ratio: int) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"PVTAttention: dim {dim} is not divisible by heads {heads}")
        self.heads = heads
        self.sr_ratio = sr_ratio
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.proj = nn.Linear(dim, dim)
        if sr_ratio > 1:
            self.sr = nn.Conv2d(dim, dim, sr_ratio, stride=sr_ratio)
            self.norm = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor, grid: tuple[int, int]) -> torch.Tensor:
        b, n, c = x.shape
        h, w = grid
        if h * w != n:
            raise ValueError(f"PVTAttention: {n} tokens do not fill the grid {h}x{w}")
        d = c // self.heads
        q = self.q(x).view(b, n, self.heads, d).transpose(1, 2)  # (B, heads, N, d)
        if self.sr_ratio > 1:
            if h % self.sr_ratio or w % self.sr_ratio:
                raise ValueError(f"PVTAttention: grid {h}x{w} is not divisible by the ratio {self.sr_ratio}")
            y = self.sr(x.transpose(1, 2).reshape(b, c, h, w))  # (B, C, H/R, W/R)
            y = self.norm(y.flatten(2).transpose(1, 2))  # (B, M, C)
        else:
            y = x
        kv = self.kv(y).view(b, -1, 2, self.heads, d).permute(2, 0, 3, 1, 4)  # (2, B, heads, M, d)
        out = F.scaled_dot_product_attention(q, kv[0], kv[1])  # (B, heads, N, d)
        return self.proj(out.transpose(1, 2).reshape(b, n, c))
