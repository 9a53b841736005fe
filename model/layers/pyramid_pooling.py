"""Pyramid pooling module of PSPNet, as in SPD.

Conventions: maps (B, C, H, W). For each bin b: adaptive average pool to b x b, 1x1 conv
C -> C / len(bins) without bias, ReLU, bilinear resize back to H x W (align_corners=True, as
SPD); the results are concatenated after the input: (B, C, H, W) -> (B, 2C, H, W).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn


class PyramidPooling(nn.Module):
    """(B, C, H, W) -> (B, C + len(bins) * (C // len(bins)), H, W)."""

    def __init__(self, channels: int, bins: Sequence[int] = (1, 2, 3, 6)) -> None:
        super().__init__()
        reduced = channels // len(bins)
        self.bins = tuple(bins)
        self.convs = nn.ModuleList(nn.Conv2d(channels, reduced, 1, bias=False) for _ in bins)
        self.out_channels = channels + reduced * len(bins)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        outs = [x]
        for b, conv in zip(self.bins, self.convs, strict=True):
            y = F.relu(conv(F.adaptive_avg_pool2d(x, b)))  # (B, C / len(bins), b, b)
            outs.append(F.interpolate(y, size=(h, w), mode="bilinear", align_corners=True))
        return torch.cat(outs, dim=1)
