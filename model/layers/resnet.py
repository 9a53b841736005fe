"""SPD's dilated ResNet-18 trunk without BatchNorm (the PSPNet encoder).

Conventions: maps (B, C, H, W). Stem: 7x7 stride-2 conv (no bias), ReLU, 3x3 stride-2 max-pool.
Four layers of two ``BasicBlock``s (3x3 conv, ReLU, 3x3 conv, + shortcut, ReLU); no conv has a
bias and there is no normalisation, as in SPD's code. Layers 3 and 4 keep stride 1 and dilate
their convs by 2 and 4 instead (padding = dilation), so the output stride is 8:
(B, 3, S, S) -> (B, widths[-1], S/8, S/8). A block whose shape changes gets a 1x1 conv shortcut.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn


def _conv3x3(c_in: int, c_out: int, stride: int = 1, dilation: int = 1) -> nn.Conv2d:
    return nn.Conv2d(c_in, c_out, 3, stride=stride, padding=dilation, dilation=dilation, bias=False)


class BasicBlock(nn.Module):
    """(B, C_in, H, W) -> (B, C_out, H / stride, W / stride)."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1, dilation: int = 1) -> None:
        super().__init__()
        self.conv1 = _conv3x3(c_in, c_out, stride, dilation)
        self.conv2 = _conv3x3(c_out, c_out, 1, dilation)
        self.downsample = (nn.Conv2d(c_in, c_out, 1, stride=stride, bias=False)
                           if stride != 1 or c_in != c_out else None)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.conv2(F.relu(self.conv1(x)))
        return F.relu(out + identity)


class DilatedResNet(nn.Module):
    """(B, 3, S, S) -> (B, widths[-1], S/8, S/8). Paper: widths (64, 128, 256, 512), blocks (2, 2, 2, 2)."""

    def __init__(self, widths: Sequence[int] = (64, 128, 256, 512),
                 blocks: Sequence[int] = (2, 2, 2, 2)) -> None:
        super().__init__()
        if len(widths) != 4 or len(blocks) != 4:
            raise ValueError(f"DilatedResNet: expected 4 widths and 4 block counts, got {widths}, {blocks}")
        self.conv1 = nn.Conv2d(3, widths[0], 7, stride=2, padding=3, bias=False)
        strides = (1, 2, 1, 1)
        dilations = (1, 1, 2, 4)
        layers = []
        c_in = widths[0]
        for c_out, n, s, d in zip(widths, blocks, strides, dilations, strict=True):
            layer = [BasicBlock(c_in, c_out, s, d)] + [BasicBlock(c_out, c_out, 1, d) for _ in range(n - 1)]
            layers.append(nn.Sequential(*layer))
            c_in = c_out
        self.layers = nn.Sequential(*layers)
        self.out_channels = widths[-1]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.max_pool2d(F.relu(self.conv1(x)), 3, stride=2, padding=1)  # (B, C0, S/4, S/4)
        return self.layers(x)  # (B, C3, S/8, S/8)
