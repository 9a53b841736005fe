"""Patch embeddings that open each stage of the pyramid encoders.

Conventions: images and feature maps are (B, C, H, W); token sequences are (B, H*W, C) in
row-major pixel order.

- ``OverlapPatchEmbed`` (Pixelformer, after SegFormer): a KxK convolution of stride S and padding
  P with bias; no norm after it (the authors' code writes it as unfold + 1x1 conv, which has the
  same parameters). Map in, map out.
- ``PatchEmbed`` (PVT v1): non-overlapping p x p patches (kernel = stride = p, bias), then
  LayerNorm over channels. Map in, tokens out.
"""

from __future__ import annotations

import torch
from torch import nn


class OverlapPatchEmbed(nn.Module):
    """(B, C_in, H, W) -> (B, C_out, (H + 2P - K) // S + 1, ...)."""

    def __init__(self, in_channels: int, out_channels: int, kernel: int, stride: int, padding: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(in_channels, out_channels, kernel, stride=stride, padding=padding)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.proj(x)


class PatchEmbed(nn.Module):
    """(B, C_in, H, W) -> tokens (B, (H/p)*(W/p), C_out) and the grid (H/p, W/p)."""

    def __init__(self, in_channels: int, out_channels: int, patch: int) -> None:
        super().__init__()
        self.patch = patch
        self.proj = nn.Conv2d(in_channels, out_channels, patch, stride=patch)
        self.norm = nn.LayerNorm(out_channels)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, tuple[int, int]]:
        _, _, h, w = x.shape
        if h % self.patch or w % self.patch:
            raise ValueError(f"PatchEmbed: map (B, C, {h}, {w}) is not divisible by the patch {self.patch}")
        x = self.proj(x)  # (B, C, h, w)
        gh, gw = x.shape[-2:]
        x = self.norm(x.flatten(2).transpose(1, 2))  # (B, h*w, C)
        return x, (gh, gw)
