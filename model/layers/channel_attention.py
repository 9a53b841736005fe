"""Channel-wise multi-head attention (Pointformer's CWMHA).

Conventions: point features token-major (B, N, C). Q = W_q x and K, V = split(W_kv x) are
(B, N, C); the affinity between channels is Q^T K summed over the points, (B, C, C), scaled by
(C / heads)^-1/2 and soft-maxed over its last axis; the output is V affinity^T (each point's
channels mixed by the affinity), then a 1x1 output projection. As in the authors' code the heads
enter only through the scale, and no projection has a bias (4 C^2 parameters). Summing over
points makes the affinity invariant and the output equivariant to a permutation of the points.

The attention is two batched matrix products around a softmax over a (B, C, C) matrix (C <= 256),
which costs O(C^2 N) and never holds anything of size N^2. ``F.scaled_dot_product_attention``
computes the same formula (channels as its sequence, points as its embedding) but on this CPU its
kernel is slower for that shape (1.2-2x, forward and backward, measured at C = 32..256, N = 1024),
so it is not used here; the pixel attention, with long sequences and short heads, does use it.
Summing over the points makes the logits large and the softmax nearly one-hot; it is computed by
``flushed_softmax`` so that its subnormal tail does not slow the products down.
"""

from __future__ import annotations

import torch
from torch import nn

from model.layers.flushed_softmax import flushed_softmax
from model.layers.pointwise import PointwiseConv


class ChannelWiseAttention(nn.Module):
    """(B, N, C) -> (B, N, C)."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"ChannelWiseAttention: dim {dim} is not divisible by heads {heads}")
        self.dim = dim
        self.scale = (dim / heads) ** -0.5
        self.q = PointwiseConv(dim, dim, bias=False)
        self.kv = PointwiseConv(dim, 2 * dim, bias=False)
        self.proj = PointwiseConv(dim, dim, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        c = x.shape[2]
        q = self.q(x)  # (B, N, C)
        k, v = self.kv(x).split(c, dim=2)  # (B, N, C) each
        affinity = flushed_softmax(torch.bmm(q.transpose(1, 2), k) * self.scale, dim=-1)  # (B, C, C)
        return self.proj(torch.bmm(v, affinity.transpose(1, 2)))  # (B, N, C)
