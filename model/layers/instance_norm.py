"""Affine instance normalisation that also accepts a single spatial element.

Conventions: input (B, C, *spatial), channels first. Statistics are the mean and the biased
variance over all spatial positions of one channel of one sample, exactly as
``nn.InstanceNorm1d/2d(C, affine=True)`` (eps 1e-5, no running statistics). Parameters: weight
and bias of C each (2C), as the authors count.

It runs the native group-norm kernel with one group per channel, called directly: both
``nn.InstanceNorm*`` (in training) and ``F.group_norm`` (always, at batch 1) refuse a map with a
single element per channel, which the last Pixelformer stage produces for a 32 x 32 crop. With
one element the normalised value is 0 and the output is the bias.

``TokenInstanceNorm`` is the same on token-major point features (B, N, C) (the point branch's layout), with
the statistics over the points.
"""

from __future__ import annotations

import torch
from torch import nn


class InstanceNorm(nn.GroupNorm):
    """Per-sample, per-channel normalisation with a learned scale and shift: (B, C, ...) -> same."""

    def __init__(self, channels: int, eps: float = 1e-5) -> None:
        super().__init__(num_groups=channels, num_channels=channels, eps=eps, affine=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() < 3 or x.shape[1] != self.num_channels:
            raise ValueError(f"InstanceNorm: expected (B, {self.num_channels}, ...), got {tuple(x.shape)}")
        return torch.group_norm(x, self.num_groups, self.weight, self.bias, self.eps, False)


class TokenInstanceNorm(InstanceNorm):
    """The same normalisation on token-major point features: (B, N, C) -> same, statistics over the N points of
    each channel of each sample (``InstanceNorm`` of the (B, C, N) transpose; the same parameters)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() != 3 or x.shape[2] != self.num_channels:
            raise ValueError(f"TokenInstanceNorm: expected (B, N, {self.num_channels}), got {tuple(x.shape)}")
        # two passes, centred first (as robust as the kernel's); var_mean over the middle axis is slower
        centred = x - x.mean(1, keepdim=True)  # (B, N, C)
        var = (centred * centred).mean(1, keepdim=True)  # (B, 1, C), biased
        return torch.addcmul(self.bias, centred, self.weight * torch.rsqrt(var + self.eps))
