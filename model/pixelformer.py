"""Pixelformer, 6D-ViT's RGB branch (paper Section III-B, Table I).

Conventions: crops (B, 3, S, S) with S divisible by 32, features channels-first; output
(B, out_dim, S, S) per-pixel appearance features (out_dim 32).

Encoder: 4 stages at S/4, S/8, S/16, S/32. Each opens with an overlapped patch embedding
(K, S, P) = (7, 4, 3) then (3, 2, 1), followed by ``depths[i]`` blocks
  x = x + SRMA(IN(x));  x = x + C-FFN(IN(x))
with affine instance norms, spatial-reduction attention (ratio R_i) and the convolutional FFN;
no positional embedding, no norm after the patch embedding or at a stage's end.
Decoder: ``PixelMLPDecoder`` (1x1 -> E per stage, upsample to S/4, fuse 4E -> E, then two
x2 / 1x1 / PReLU steps E -> 64 -> 64, then 1x1 -> 32). ``features_at`` evaluates the output at
chosen pixels only (what the network uses), skipping the full-resolution tail.

``PIXELFORMER_PAPER`` is Table I (36,264,962 parameters, the authors' count).
``PIXELFORMER_LITE`` is the CPU variant: same stages, channels, heads, ratios and depths, but the
C-FFN's 3x3 conv is depthwise (SegFormer's Mix-FFN; the full 3x3 conv holds 32.1 M of the 36.3 M
parameters and most of the FLOPs) and the decoder width E is 128 instead of 256.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from model.checks import check_crop
from model.layers.cffn import ConvFFN
from model.layers.instance_norm import InstanceNorm
from model.layers.mlp_decoder import PixelMLPDecoder
from model.layers.patch_embed import OverlapPatchEmbed
from model.layers.sr_attention import SpatialReductionAttention


@dataclass(frozen=True)
class PixelformerSpec:
    """Hyper-parameters of a Pixelformer; one entry per stage."""

    channels: tuple[int, ...] = (32, 64, 160, 256)
    heads: tuple[int, ...] = (1, 2, 5, 8)
    ffn_ratios: tuple[int, ...] = (8, 8, 4, 4)
    sr_ratios: tuple[int, ...] = (8, 4, 2, 1)
    depths: tuple[int, ...] = (2, 2, 2, 2)
    patch: tuple[tuple[int, int, int], ...] = ((7, 4, 3), (3, 2, 1), (3, 2, 1), (3, 2, 1))
    depthwise_ffn: bool = False
    decoder_dim: int = 256
    up_dims: tuple[int, int] = (64, 64)
    out_dim: int = 32


PIXELFORMER_PAPER = PixelformerSpec()
PIXELFORMER_LITE = PixelformerSpec(depthwise_ffn=True, decoder_dim=128)


class PixelformerBlock(nn.Module):
    """Pre-norm SRMA and C-FFN with residuals: (B, C, H, W) -> same."""

    def __init__(self, dim: int, heads: int, sr_ratio: int, hidden: int, depthwise: bool) -> None:
        super().__init__()
        self.norm1 = InstanceNorm(dim)
        self.attn = SpatialReductionAttention(dim, heads, sr_ratio)
        self.norm2 = InstanceNorm(dim)
        self.ffn = ConvFFN(dim, hidden, depthwise)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.norm1(x))
        return x + self.ffn(self.norm2(x))


class Pixelformer(nn.Module):
    """(B, 3, S, S) -> (B, spec.out_dim, S, S), S divisible by 32."""

    def __init__(self, spec: PixelformerSpec = PIXELFORMER_PAPER) -> None:
        super().__init__()
        self.spec = spec
        self.out_channels = spec.out_dim
        c_in = 3
        self.embeds = nn.ModuleList()
        self.stages = nn.ModuleList()
        for i, c in enumerate(spec.channels):
            k, s, p = spec.patch[i]
            self.embeds.append(OverlapPatchEmbed(c_in, c, k, s, p))
            hidden = c * spec.ffn_ratios[i]
            self.stages.append(nn.Sequential(*[
                PixelformerBlock(c, spec.heads[i], spec.sr_ratios[i], hidden, spec.depthwise_ffn)
                for _ in range(spec.depths[i])]))
            c_in = c
        self.decoder = PixelMLPDecoder(spec.channels, spec.decoder_dim, spec.up_dims, spec.out_dim)

    def encode(self, rgb: torch.Tensor) -> list[torch.Tensor]:
        """(B, 3, S, S) -> the four stage maps [(B, C_i, S / 2^(i+2), ...)]."""
        feats = []
        x = rgb
        for embed, stage in zip(self.embeds, self.stages, strict=True):
            x = stage(embed(x))
            feats.append(x)
        return feats

    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        check_crop(rgb, "Pixelformer")
        return self.decoder(self.encode(rgb))  # (B, 32, S, S)

    def features_at(self, rgb: torch.Tensor, choose: torch.Tensor) -> torch.Tensor:
        """``forward(rgb)`` at the pixels ``choose`` (B, N) only: (B, 32, N), without full-size maps."""
        check_crop(rgb, "Pixelformer")
        return self.decoder.forward_at(self.encode(rgb), choose)

