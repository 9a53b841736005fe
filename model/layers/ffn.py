"""Pointwise feed-forward networks: Pointformer's FFN and PVT's MLP.

- ``PointFFN`` (Pointformer, token-major (B, N, C)): 1x1 conv C -> hidden, 1x1 conv
  hidden -> hidden, GELU, 1x1 conv hidden -> C, all with bias. It is the C-FFN with the 3x3 conv
  replaced by a 1x1 one, so the first two layers meet without an activation, as in the paper's
  equations, and run as their product where it pays (``model.layers.composed``): W2 W1 (hidden x C)
  and W2 b1 + b2, C hidden multiply-adds a point instead of (C + hidden) hidden; composing costs
  hidden^2 (C + 1). ``forward_reference`` evaluates the three layers one after the other.
- ``TokenMLP`` (PVT v1, tokens (B, N, C)): Linear C -> hidden, GELU, Linear hidden -> C.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from model.layers.composed import KeptComposition, composition_pays, reusable
from model.layers.pointwise import PointwiseConv, pointwise


class PointFFN(nn.Module):
    """(B, N, C) -> (B, N, C)."""

    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.dim, self.hidden = dim, hidden
        self.fc1 = PointwiseConv(dim, hidden)
        self.fc2 = PointwiseConv(hidden, hidden)
        self.fc3 = PointwiseConv(hidden, dim)
        self._kept = KeptComposition()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() != 3 or x.shape[2] != self.dim:
            raise ValueError(f"PointFFN: expected (B, N, {self.dim}), got {tuple(x.shape)}")
        params = (self.fc1.weight, self.fc1.bias, self.fc2.weight, self.fc2.bias)
        reused = reusable(params)
        if self.composes(x.shape[0] * x.shape[1], reused):
            y = pointwise(x, *self._kept.get(params, (), self._compose, reused))  # (B, N, hidden)
        else:
            y = self.fc2(self.fc1(x))
        return self.fc3(F.gelu(y))

    def composes(self, positions: int, reused: bool) -> bool:
        """Whether the forward runs fc2 . fc1 as one layer at ``positions`` = B * N."""
        c, k = self.dim, self.hidden
        return composition_pays(positions, k * (c + k), k * c, k * k * (c + 1), reused)

    def forward_reference(self, x: torch.Tensor) -> torch.Tensor:
        """The same function with the three layers one after the other."""
        return self.fc3(F.gelu(self.fc2(self.fc1(x))))

    def _compose(self) -> tuple[torch.Tensor, torch.Tensor]:
        """W2 W1 (hidden, C) and W2 b1 + b2 (hidden,)."""
        w2 = self.fc2.weight[:, :, 0]  # (hidden, hidden)
        return w2 @ self.fc1.weight[:, :, 0], torch.addmv(self.fc2.bias, w2, self.fc1.bias)


class TokenMLP(nn.Module):
    """(B, N, C) -> (B, N, C)."""

    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(F.gelu(self.fc1(x)))
