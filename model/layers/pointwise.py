"""The pointwise (1x1) layer of the point branch and the heads, on token-major features.

Conventions: features (B, N, C), a point's channels contiguous. ``PointwiseConv`` holds SPD's ``Conv1d(C_in,
C_out, 1)`` parameters (weight (C_out, C_in, 1), bias (C_out,); the same names, shapes, count and
initialisation, so SPD-layout checkpoints load) and applies them as one GEMM over all B * N points:
(B * N, C_in) @ (C_in, C_out). On the CPU, batch 32, 256-1024 points, 64-1024 channels, forward and backward
took 0.5-1.5 x the time of ``Conv1d`` on channels-first (B, C, N) maps, most layer shapes faster (a training
step of the demo's network 0.88 x, of the paper's 0.94 x), and the features need no transposes between layers.

The (B * N, C_out) GEMM result is reshaped to (B, N, C_out) as a new tensor for autograd (``_unsafe_view``, as
``torch.matmul`` does), so the in-place ReLU after it stays cheap: on a plain view autograd copies the slices
into a zero-filled buffer, and an out-of-place ReLU allocates a fresh buffer a call; at the paper's sizes both
made the ReLUs several times slower (``bench/model_profile.py``).
"""

from __future__ import annotations

import torch
from torch import nn


class PointwiseConv(nn.Conv1d):
    """(B, N, C_in) -> (B, N, C_out): ``Conv1d(C_in, C_out, 1)`` applied to token-major features."""

    def __init__(self, in_channels: int, out_channels: int, bias: bool = True) -> None:
        super().__init__(in_channels, out_channels, 1, bias=bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() != 3 or x.shape[-1] != self.in_channels:
            raise ValueError(f"PointwiseConv: expected (B, N, {self.in_channels}), got {tuple(x.shape)}")
        return pointwise(x, self.weight.squeeze(2), self.bias)


def pointwise(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    """x (B, N, C_in), weight (C_out, C_in), bias (C_out,) or None -> (B, N, C_out), one GEMM over the points."""
    b, n, c = x.shape
    flat = x.reshape(b * n, c)
    w = weight.t()  # (C_in, C_out), a view: its backward copies nothing
    y = torch.mm(flat, w) if bias is None else torch.addmm(bias, flat, w)  # (B * N, C_out)
    return torch.ops.aten._unsafe_view(y, (b, n, weight.shape[0]))
