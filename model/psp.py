"""SPD's PSPNet, the baseline RGB branch (paper Table V, "PSP").

Conventions: crops (B, 3, S, S) with S divisible by 32 (8 suffices for the arithmetic; 32 keeps
every backbone interchangeable), maps (B, C, H, W); output (B, out_dim, S, S) (out_dim 32).

Dilated ResNet-18 trunk without BatchNorm (output stride 8) -> pyramid pooling (bins 1, 2, 3, 6;
512 -> 1024 channels) -> three upsampling steps (bilinear x2 with align_corners=True, 3x3 conv
with bias, single-parameter PReLU) 1024 -> 256 -> 64 -> 64 with Dropout2d(0.15) after the first
two -> 1x1 conv -> 32. ``PSP_PAPER`` has 13,975,139 parameters, as SPD's.

``PSP_LITE`` (CPU) halves the trunk (widths 32, 64, 128, 256), so the pyramid gives 512
channels, and upsamples 512 -> 128 -> 32 -> 32.

Dropout draws from torch's global generator (``nn.Dropout2d`` takes none): seed it in the
training loop for repeatable runs; evaluation mode has no randomness.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from model.checks import check_crop
from model.layers.pyramid_pooling import PyramidPooling
from model.layers.resnet import DilatedResNet


@dataclass(frozen=True)
class PSPSpec:
    widths: tuple[int, ...] = (64, 128, 256, 512)
    blocks: tuple[int, ...] = (2, 2, 2, 2)
    bins: tuple[int, ...] = (1, 2, 3, 6)
    up_dims: tuple[int, ...] = (256, 64, 64)
    dropout: float = 0.15
    out_dim: int = 32


PSP_PAPER = PSPSpec()
PSP_LITE = PSPSpec(widths=(32, 64, 128, 256), up_dims=(128, 32, 32))


class PSPUpsample(nn.Module):
    """Bilinear x2, 3x3 conv (bias), PReLU: (B, C_in, H, W) -> (B, C_out, 2H, 2W)."""

    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out, 3, padding=1)
        self.act = nn.PReLU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=True)
        return self.act(self.conv(x))


class PSPNet(nn.Module):
    """(B, 3, S, S) -> (B, spec.out_dim, S, S)."""

    def __init__(self, spec: PSPSpec = PSP_PAPER) -> None:
        super().__init__()
        if len(spec.up_dims) != 3:
            raise ValueError(f"PSPNet: up_dims must have 3 entries (S/8 -> S), got {spec.up_dims}")
        self.spec = spec
        self.out_channels = spec.out_dim
        self.trunk = DilatedResNet(spec.widths, spec.blocks)
        self.ppm = PyramidPooling(spec.widths[-1], spec.bins)
        dims = [self.ppm.out_channels, *spec.up_dims]
        self.ups = nn.ModuleList(PSPUpsample(a, b) for a, b in zip(dims[:-1], dims[1:], strict=True))
        self.drop = nn.Dropout2d(spec.dropout)
        self.final = nn.Conv2d(dims[-1], spec.out_dim, 1)

    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        check_crop(rgb, "PSPNet")
        x = self.ppm(self.trunk(rgb))  # (B, 2C, S/8, S/8)
        for i, up in enumerate(self.ups):
            x = up(x)
            if i < len(self.ups) - 1:
                x = self.drop(x)
        return self.final(x)  # (B, 32, S, S)
