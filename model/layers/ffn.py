"""Pointwise feed-forward networks: Pointformer's FFN and PVT's MLP.

- ``PointFFN`` (Pointformer, token-major (B, N, C)): 1x1 conv C -> hidden, 1x1 conv
  hidden -> hidden, GELU, 1x1 conv hidden -> C, all with bias. It is the C-FFN with the 3x3 conv
  replaced by a 1x1 one, so the first two layers meet without an activation, as in the paper's
  equations.
- ``TokenMLP`` (PVT v1, tokens (B, N, C)): Linear C -> hidden, GELU, Linear hidden -> C.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from model.layers.pointwise import PointwiseConv


class PointFFN(nn.Module):
    """(B, N, C) -> (B, N, C)."""

    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = PointwiseConv(dim, hidden)
        self.fc2 = PointwiseConv(hidden, hidden)
        self.fc3 = PointwiseConv(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc3(F.gelu(self.fc2(self.fc1(x))))


class TokenMLP(nn.Module):
    """(B, N, C) -> (B, N, C)."""

    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(F.gelu(self.fc1(x)))
