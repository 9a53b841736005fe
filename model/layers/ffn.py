"""Pointwise feed-forward networks: Pointformer's FFN and PVT's MLP.

- ``PointFFN`` (Pointformer, channels-first (B, C, N)): 1x1 conv C -> hidden, 1x1 conv
  hidden -> hidden, GELU, 1x1 conv hidden -> C, all with bias. It is the C-FFN with the 3x3 conv
  replaced by a 1x1 one, so the first two layers meet without an activation, as in the paper's
  equations.
- ``TokenMLP`` (PVT v1, tokens (B, N, C)): Linear C -> hidden, GELU, Linear hidden -> C.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class PointFFN(nn.Module):
    """(B, C, N) -> (B, C, N)."""

    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Conv1d(dim, hidden, 1)
        self.fc2 = nn.Conv1d(hidden, hidden, 1)
        self.fc3 = nn.Conv1d(hidden, dim, 1)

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
