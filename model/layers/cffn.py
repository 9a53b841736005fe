"""Convolutional feed-forward network (Pixelformer's C-FFN).

Conventions: maps (B, C, H, W). 1x1 conv C -> hidden, 3x3 conv hidden -> hidden (padding 1),
GELU, 1x1 conv hidden -> C; every conv has a bias. The paper's 3x3 conv is a full convolution
(9 hidden^2 weights, most of Pixelformer's parameters); ``depthwise=True`` makes it a depthwise
one (9 hidden weights, SegFormer's Mix-FFN), which the lite variant uses.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class ConvFFN(nn.Module):
    """(B, C, H, W) -> (B, C, H, W)."""

    def __init__(self, dim: int, hidden: int, depthwise: bool = False) -> None:
        super().__init__()
        self.fc1 = nn.Conv2d(dim, hidden, 1)
        self.conv = nn.Conv2d(hidden, hidden, 3, padding=1, groups=hidden if depthwise else 1)
        self.fc2 = nn.Conv2d(hidden, dim, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(F.gelu(self.conv(self.fc1(x))))
