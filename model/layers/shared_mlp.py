"""Shared (pointwise) MLPs on point features, SPD's building block.

Conventions: features are token-major (B, N, C); each layer is a 1x1 ``Conv1d`` with bias (its parameters,
applied as ``PointwiseConv``) followed by ReLU, as in SPD's DeformNet (the activation follows every layer, the
last included).
"""

from __future__ import annotations

from collections.abc import Sequence

from torch import nn

from model.layers.pointwise import PointwiseConv


class SharedMLP(nn.Sequential):
    """``dims = (c0, ..., ck)``: k layers ``Conv1d(c_i, c_{i+1}, 1) -> ReLU``: (B, N, c0) -> (B, N, ck)."""

    def __init__(self, dims: Sequence[int]) -> None:
        if len(dims) < 2:
            raise ValueError(f"SharedMLP needs at least two dims (in, out), got {tuple(dims)}")
        layers: list[nn.Module] = []
        for c_in, c_out in zip(dims[:-1], dims[1:], strict=True):
            layers += [PointwiseConv(c_in, c_out), nn.ReLU(inplace=True)]
        super().__init__(*layers)
        self.in_channels = dims[0]
        self.out_channels = dims[-1]
