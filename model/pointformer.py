"""Pointformer, 6D-ViT's point branch (paper Section III-C, Table II).

Conventions: points (B, N, 3) in, per-point geometric features (B, N, out_dim) out (out_dim 64);
inside, features are token-major (B, N, C) (``model.layers.pointwise``). Every operation is pointwise
or sums over the points, so the output permutes with the input points.

- ``stem``: shared MLP 3 -> 64 -> 64 (Conv1d + ReLU), "before the main network starts". The
  authors count it with the instance geometry, outside this branch; ``model.registry``'s counts
  follow them (point backbone = everything but ``stem``).
- Cascaded encoder: stage i embeds the previous stage's output with a 1x1 conv (64 -> 32 -> 64
  -> 160 -> 256, bias), then ``depths[i]`` blocks
    x = x + CWMHA(IN(x));  x = x + FFN(IN(x))
  with affine instance norms over the points, channel-wise attention and the pointwise FFN
  (1x1 -> 1x1 -> GELU -> 1x1). All N points are kept at every stage.
- Decoder: ``PointMLPDecoder`` (1x1 -> 64 per stage, concat, 1x1 -> 64).

``POINTFORMER_PAPER`` is Table II (6,083,904 parameters without the stem, the authors' count).
``POINTFORMER_LITE`` (CPU) halves the stage channels (16, 32, 80, 128; same heads, so each head
is half as wide), halves the FFN expansion (4, 4, 2, 2) and has one block a stage instead of two;
the stem and the output stay 64 wide.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from model.checks import check_points
from model.layers.channel_attention import ChannelWiseAttention
from model.layers.ffn import PointFFN
from model.layers.instance_norm import TokenInstanceNorm
from model.layers.mlp_decoder import PointMLPDecoder
from model.layers.pointwise import PointwiseConv
from model.layers.shared_mlp import SharedMLP


@dataclass(frozen=True)
class PointformerSpec:
    """Hyper-parameters of a Pointformer; one entry per stage."""

    stem: tuple[int, ...] = (3, 64, 64)
    channels: tuple[int, ...] = (32, 64, 160, 256)
    heads: tuple[int, ...] = (1, 2, 5, 8)
    ffn_ratios: tuple[int, ...] = (8, 8, 4, 4)
    depths: tuple[int, ...] = (2, 2, 2, 2)
    out_dim: int = 64


POINTFORMER_PAPER = PointformerSpec()
POINTFORMER_LITE = PointformerSpec(channels=(16, 32, 80, 128), ffn_ratios=(4, 4, 2, 2), depths=(1, 1, 1, 1))


class PointformerBlock(nn.Module):
    """Pre-norm channel-wise attention and FFN with residuals: (B, N, C) -> same."""

    def __init__(self, dim: int, heads: int, hidden: int) -> None:
        super().__init__()
        self.norm1 = TokenInstanceNorm(dim)
        self.attn = ChannelWiseAttention(dim, heads)
        self.norm2 = TokenInstanceNorm(dim)
        self.ffn = PointFFN(dim, hidden)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.norm1(x))
        return x + self.ffn(self.norm2(x))


class Pointformer(nn.Module):
    """(B, N, 3) -> (B, N, spec.out_dim)."""

    def __init__(self, spec: PointformerSpec = POINTFORMER_PAPER) -> None:
        super().__init__()
        self.spec = spec
        self.out_channels = spec.out_dim
        self.stem = SharedMLP(spec.stem)
        self.embeds = nn.ModuleList()
        self.stages = nn.ModuleList()
        c_in = spec.stem[-1]
        for i, c in enumerate(spec.channels):
            self.embeds.append(PointwiseConv(c_in, c))
            self.stages.append(nn.Sequential(*[PointformerBlock(c, spec.heads[i], c * spec.ffn_ratios[i])
                                               for _ in range(spec.depths[i])]))
            c_in = c
        self.decoder = PointMLPDecoder(spec.channels, spec.out_dim)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        check_points(points, "Pointformer")
        x = self.stem(points)  # (B, N, 64)
        feats = []
        for embed, stage in zip(self.embeds, self.stages, strict=True):
            x = stage(embed(x))  # (B, N, C_i)
            feats.append(x)
        return self.decoder(feats)  # (B, N, 64)

