"""Pyramid Vision Transformer v1 with Table I's settings, the "PVT" RGB branch of the ablation.

Conventions: crops (B, 3, S, S) with S divisible by 32; tokens (B, H*W, C) row-major inside a
stage, maps (B, C, H, W) between stages; output (B, out_dim, S, S) (out_dim 32).

As in PVT v1 (Wang et al. 2021): non-overlapping patch embedding (patch 4, then 2, 2, 2; conv
with bias + LayerNorm), a learned positional embedding per stage added after it, then blocks
  x = x + Attn(LN(x));  x = x + MLP(LN(x))
with spatial-reduction attention (conv RxR + LayerNorm on keys/values, biases everywhere) and
the plain MLP FFN (Linear, GELU, Linear); a LayerNorm closes the last stage. Settings are Table
I's (channels 32, 64, 160, 256; heads 1, 2, 5, 8; expansion 8, 8, 4, 4; ratios 8, 4, 2, 1; two
blocks a stage), which the paper says PVT-tiny shares. No class token: this is the dense-
prediction form. The stage maps go through the same MLP decoder as Pixelformer's, so the two
RGB branches differ only in their encoders.

Positional embeddings are built for ``img_size``; another crop size (divisible by 32) gets them
bilinearly resized to its grid. They start from N(0, 0.02^2) truncated at +-2 (PVT's init).
``PVT_LITE`` keeps the encoder (its FFN is already pointwise) and uses decoder width 128.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from model.checks import check_crop
from model.layers.ffn import TokenMLP
from model.layers.mlp_decoder import PixelMLPDecoder
from model.layers.patch_embed import PatchEmbed
from model.layers.sr_attention import PVTAttention


@dataclass(frozen=True)
class PVTSpec:
    channels: tuple[int, ...] = (32, 64, 160, 256)
    heads: tuple[int, ...] = (1, 2, 5, 8)
    mlp_ratios: tuple[int, ...] = (8, 8, 4, 4)
    sr_ratios: tuple[int, ...] = (8, 4, 2, 1)
    depths: tuple[int, ...] = (2, 2, 2, 2)
    patches: tuple[int, ...] = (4, 2, 2, 2)
    decoder_dim: int = 256
    up_dims: tuple[int, int] = (64, 64)
    out_dim: int = 32


PVT_PAPER = PVTSpec()
PVT_LITE = PVTSpec(decoder_dim=128)


class PVTBlock(nn.Module):
    """(B, N, C) tokens on a grid -> same."""

    def __init__(self, dim: int, heads: int, sr_ratio: int, hidden: int) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = PVTAttention(dim, heads, sr_ratio)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = TokenMLP(dim, hidden)

    def forward(self, x: torch.Tensor, grid: tuple[int, int]) -> torch.Tensor:
        x = x + self.attn(self.norm1(x), grid)
        return x + self.mlp(self.norm2(x))


class PVT(nn.Module):
    """(B, 3, S, S) -> (B, spec.out_dim, S, S); positional embeddings sized for ``img_size``."""

    def __init__(self, spec: PVTSpec = PVT_PAPER, img_size: int = 256) -> None:
        super().__init__()
        if img_size % 32:
            raise ValueError(f"PVT: img_size must be divisible by 32, got {img_size}")
        self.spec = spec
        self.img_size = img_size
        self.out_channels = spec.out_dim
        self.embeds = nn.ModuleList()
        self.stages = nn.ModuleList()
        c_in, grid = 3, img_size
        for i, c in enumerate(spec.channels):
            grid //= spec.patches[i]
            self.embeds.append(PatchEmbed(c_in, c, spec.patches[i]))
            pos = nn.Parameter(nn.init.trunc_normal_(torch.empty(1, grid * grid, c), std=0.02))
            self.register_parameter(f"pos_embed{i + 1}", pos)
            hidden = c * spec.mlp_ratios[i]
            self.stages.append(nn.ModuleList(
                PVTBlock(c, spec.heads[i], spec.sr_ratios[i], hidden) for _ in range(spec.depths[i])))
            c_in = c
        self.norm = nn.LayerNorm(spec.channels[-1])
        self.decoder = PixelMLPDecoder(spec.channels, spec.decoder_dim, spec.up_dims, spec.out_dim)

    def init_own_parameters(self, generator: torch.Generator) -> None:
        """Initialiser hook of ``model.init``: the positional embeddings (PVT's truncated normal)."""
        for p in self.pos_embeds():
            nn.init.trunc_normal_(p, std=0.02, generator=generator)

    def pos_embeds(self) -> list[nn.Parameter]:
        """The four positional embeddings [(1, g_i * g_i, C_i)], grids for ``img_size``."""
        return [getattr(self, f"pos_embed{i + 1}") for i in range(len(self.stages))]

    @staticmethod
    def _pos(pos: torch.Tensor, grid: tuple[int, int]) -> torch.Tensor:
        """(1, g*g, C) built for a square grid -> (1, H*W, C) for ``grid``."""
        n, c = pos.shape[1:]
        g = int(round(n ** 0.5))
        if (g, g) == grid:
            return pos
        pos = pos.transpose(1, 2).reshape(1, c, g, g)
        pos = F.interpolate(pos, size=grid, mode="bilinear", align_corners=False)  # (1, C, H, W)
        return pos.flatten(2).transpose(1, 2)

    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        check_crop(rgb, "PVT")
        return self.decoder(self.encode(rgb))  # (B, 32, S, S)

    def features_at(self, rgb: torch.Tensor, choose: torch.Tensor) -> torch.Tensor:
        """``forward(rgb)`` at the pixels ``choose`` (B, N) only: (B, 32, N), without full-size maps."""
        check_crop(rgb, "PVT")
        return self.decoder.forward_at(self.encode(rgb), choose)

    def encode(self, rgb: torch.Tensor) -> list[torch.Tensor]:
        """(B, 3, S, S) -> the four stage maps [(B, C_i, S / 2^(i+2), ...)]."""
        b = rgb.shape[0]
        feats = []
        x = rgb
        stages = zip(self.embeds, self.stages, self.pos_embeds(), strict=True)
        for i, (embed, blocks, pos) in enumerate(stages):
            tokens, grid = embed(x)  # (B, H*W, C)
            tokens = tokens + self._pos(pos, grid)
            for blk in blocks:
                tokens = blk(tokens, grid)
            if i == len(self.stages) - 1:
                tokens = self.norm(tokens)
            x = tokens.transpose(1, 2).reshape(b, -1, *grid)  # (B, C, H, W)
            feats.append(x)
        return feats
