"""SPD's point branch: a shared MLP 3 -> 64 -> 64 -> 64 (Conv1d + ReLU each).

Conventions: points (B, N, 3) -> per-point features (B, N, 64) (token-major); pointwise, so the output
permutes with the points. Being SPD's whole point branch (its "instance geometry"), all of it
counts as the point backbone. The lite variant uses it unchanged (8,576 parameters).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from model.checks import check_points
from model.layers.shared_mlp import SharedMLP


@dataclass(frozen=True)
class PointMLPSpec:
    dims: tuple[int, ...] = (3, 64, 64, 64)


POINT_MLP_PAPER = PointMLPSpec()
POINT_MLP_LITE = PointMLPSpec()


class PointMLP(nn.Module):
    """(B, N, 3) -> (B, N, dims[-1])."""

    def __init__(self, spec: PointMLPSpec = POINT_MLP_PAPER) -> None:
        super().__init__()
        if spec.dims[0] != 3:
            raise ValueError(f"PointMLP: the first dim must be 3 (xyz), got {spec.dims}")
        self.spec = spec
        self.out_channels = spec.dims[-1]
        self.mlp = SharedMLP(spec.dims)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        check_points(points, "PointMLP")
        return self.mlp(points)  # (B, N, 64)
